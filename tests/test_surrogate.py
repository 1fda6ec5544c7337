import dataclasses
import json
import shutil

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from flax import nnx

from jaxho.data import load
from jaxho.surrogate import CheckpointError, Surrogate, loss_weights, p_tf, train
from jaxho.surrogate.features import Normalizer, anchor, make_targets, split_targets, tasks_from_relative, tasks_to_relative
from jaxho.surrogate.model import ROBOTS, SubNet, build_models
from jaxho.surrogate.train import export, fit_normalizers, make_tx, prepare, train_step
from jaxho.tasks import sample_tasks


def test_p_tf_schedule(cfg):
    paper = cfg.replace(training={"p_tf_decay": 0.75, "epochs": 200}).training  # the schedule of docs/formulation.md §4
    assert [p_tf(K, paper) for K in (0, 75, 150, 200)] == pytest.approx([1.0, 0.5, 0.1, 0.1])
    assert p_tf(30, paper) == pytest.approx(0.8)
    t = cfg.replace(training={"epochs": 200}).training  # the shipped decay: the floor at 0.25 K_max
    assert [p_tf(K, t) for K in (0, 25, 45, 50, 200)] == pytest.approx([1.0, 0.5, 0.1, 0.1, 0.1])


def test_loss_weights(cfg):
    w = loss_weights(10, 40, cfg.training)[0]
    expected = np.ones(40)
    expected[0], expected[39] = 5, 10
    expected[8:13] = 35
    np.testing.assert_array_equal(w, expected)
    w = loss_weights([1, 39], 40, cfg.training)
    assert w[0, 0] == 35 and w[0, 3] == 35 and w[0, 4] == 1 and w[0, 39] == 10  # the window wins at the ends
    assert w[1, 37] == 35 and w[1, 39] == 35 and w[1, 0] == 5


def test_relative_frame_round_trips(cfg):
    tasks = sample_tasks(6, 3, cfg)
    rel = tasks_to_relative(tasks)
    np.testing.assert_allclose(rel[:, 4:6], 0.0)  # the UAV starts at the anchor
    np.testing.assert_array_equal(rel[:, [6, 22]], tasks[:, [6, 22]])  # altitude stays absolute
    np.testing.assert_allclose(rel[:, 0:2], tasks[:, 0:2] - tasks[:, 4:6])
    np.testing.assert_allclose(tasks_from_relative(rel, anchor(tasks)), tasks, atol=1e-15)
    rng = np.random.default_rng(0)
    xa, xg, dt = rng.normal(size=(6, 41, 12)), rng.normal(size=(6, 41, 4)), rng.uniform(0.02, 0.5, (6, 40))
    Y = make_targets(xa, xg, dt, anchor(tasks))
    assert Y.shape == (6, 40, 17)
    np.testing.assert_allclose(Y[:, :, 12:14], xg[:, :40, :2] - tasks[:, None, 4:6])
    a, g, d = split_targets(Y, anchor(tasks))
    np.testing.assert_allclose(a, xa[:, :40], atol=1e-14)
    np.testing.assert_allclose(g, xg[:, :40], atol=1e-14)
    np.testing.assert_allclose(d, dt)


def test_normalizer_round_trip_and_floor():
    rng = np.random.default_rng(1)
    x = rng.normal(3.0, 2.0, size=(500, 4))
    x[:, 2] = 7.0  # a constant feature
    n = Normalizer.fit(x, floor=1e-3)
    assert n.std[2] == 1e-3 and np.all(np.isfinite(n(x)))
    np.testing.assert_allclose(n.invert(n(x)), x, atol=1e-12)
    z = n(x)
    np.testing.assert_allclose(z[:, [0, 1, 3]].mean(0), 0, atol=1e-12)
    np.testing.assert_allclose(z[:, [0, 1, 3]].std(0), 1, atol=1e-12)
    m = Normalizer.from_dict(json.loads(json.dumps(n.to_dict())))
    np.testing.assert_array_equal(m.mean, n.mean)
    with pytest.raises(ValueError, match="normalisation statistics are malformed"):
        Normalizer.from_dict({"mean": [0.0, 1.0], "std": [1.0, 0.0]})


def _toy(d_out=5, B=3, N=6, seed=0):
    model = SubNet(d_out, hidden=8, layers=2, encoder_hidden=8, rngs=nnx.Rngs(seed))
    rng = np.random.default_rng(seed)
    tau = jnp.asarray(rng.normal(size=(B, 32)), jnp.float32)
    in0 = jnp.asarray(rng.normal(size=(B, d_out)), jnp.float32)
    teacher = jnp.asarray(rng.normal(size=(B, N, d_out)), jnp.float32)
    return model, tau, in0, teacher


@pytest.mark.slow
def test_teacher_forcing_and_free_running_match_a_hand_unrolled_decoder():
    model, tau, in0, teacher = _toy()
    key = jax.random.key(3)
    for p, use_teacher in ((1.0, True), (0.0, False)):
        out = model(tau, in0, teacher, p, key)
        carry, inp, manual = model.encode(tau), in0, []
        for k in range(teacher.shape[1]):
            carry, y = model.step(carry, inp)
            manual.append(y)
            inp = teacher[:, k] if use_teacher else y
        np.testing.assert_allclose(out, jnp.stack(manual, 1), rtol=1e-5, atol=1e-6)
    # in between, each sample and step draws its own choice: the outputs differ from both extremes
    mid = model(tau, in0, teacher, 0.5, key)
    assert not np.allclose(mid, model(tau, in0, teacher, 1.0, key))
    assert not np.allclose(mid, model(tau, in0, teacher, 0.0, key))


def test_tiny_model_overfits_16_missions(small_store, tiny_cfg):
    ds = load(small_store)
    ok = np.flatnonzero(ds.success)[:16]
    nt, ny = fit_normalizers(ds.tasks[ok], ds.x_uav[ok], ds.x_ugv[ok], ds.dt[ok], 1e-3, tiny_cfg.nlp)
    d = prepare(ds.tasks[ok], ds.x_uav[ok], ds.x_ugv[ok], ds.dt[ok], ds.handover_index[ok], nt, ny, tiny_cfg.nlp)
    cols = ROBOTS["ugv"]
    model = SubNet(len(cols), hidden=32, layers=2, encoder_hidden=32, rngs=nnx.Rngs(0))
    opt = nnx.Optimizer(model, make_tx(tiny_cfg.replace(training={"learning_rate": 3e-3}).training), wrt=nnx.Param)
    w = loss_weights(d.g, 40, tiny_cfg.training).astype(np.float32)
    losses = [float(train_step(model, opt, d.tau, d.in0[:, cols], d.y[:, :, cols], w, 1.0, jax.random.key(i), 1.0))
              for i in range(400)]
    assert losses[-1] < losses[0] / 20, (losses[0], losses[-1])


def test_train_resumes_exactly_and_exports_a_loadable_model(small_store, tiny_cfg, tmp_path):
    straight = train(small_store, tmp_path / "a", cfg=tiny_cfg, progress=False)
    assert straight["finished"] and [h["epoch"] for h in straight["history"]["uav"]] == [1, 2]
    first = train(small_store, tmp_path / "b", cfg=tiny_cfg, progress=False, stop_after=1)
    assert not first["finished"] and len(first["history"]["ugv"]) == 1
    # the networks separately, as two processes would: the second to finish exports the model
    alone = train(small_store, tmp_path / "b", cfg=tiny_cfg, progress=False, robots=["ugv"])
    assert not alone["finished"] and [h["epoch"] for h in alone["history"]["ugv"]] == [1, 2]
    resumed = train(small_store, tmp_path / "b", cfg=tiny_cfg, progress=False, robots=["uav"])
    assert resumed["finished"] and [h["epoch"] for h in resumed["history"]["uav"]] == [1, 2]
    for r, hist in (("uav", resumed["history"]["uav"]), ("ugv", alone["history"]["ugv"])):
        for key in ("train", "val"):
            assert hist[-1][key] == pytest.approx(straight["history"][r][-1][key], rel=1e-6)
    sur = Surrogate.load(straight["model"])
    pred = sur.predict(load(small_store).tasks[:3])
    assert pred.x_uav.shape == (3, 41, 12) and pred.x_ugv.shape == (3, 41, 4) and pred.dt.shape == (3, 40)
    # a run directory refuses another training config
    with pytest.raises(CheckpointError, match="other"):
        train(small_store, tmp_path / "b", cfg=tiny_cfg.replace(training={"learning_rate": 1e-2}), progress=False)


def test_a_finished_run_extends_to_more_epochs_one_network_at_a_time(small_store, tiny_cfg, tmp_path):
    from jaxho.surrogate.checkpoint import load_model

    run = tmp_path / "run"
    base = train(small_store, run, cfg=tiny_cfg, progress=False)
    assert base["finished"]
    with pytest.raises(CheckpointError, match="shorten"):
        train(small_store, run, cfg=tiny_cfg, epochs=1, progress=False)
    # the UAV network alone goes on from its epoch 2; the UGV network is finished at its own run's 2 epochs
    ext = train(small_store, run, cfg=tiny_cfg, epochs=4, progress=False, robots=["uav"])
    assert ext["finished"] and [h["epoch"] for h in ext["history"]["uav"]] == [1, 2, 3, 4]
    assert ext["history"]["uav"][:2] == base["history"]["uav"]
    # P_tf is at its floor from epoch 1 under both K_max, so the extension is the straight 4-epoch run
    straight = train(small_store, tmp_path / "straight", cfg=tiny_cfg, epochs=4, progress=False, robots=["uav"])
    for got, want in zip(ext["history"]["uav"], straight["history"]["uav"]):
        assert got["p_tf"] == want["p_tf"]
        assert got["train"] == pytest.approx(want["train"], rel=1e-6) and got["val"] == pytest.approx(want["val"], rel=1e-6)
    _, meta = load_model(run / "model")
    assert meta["epochs"] == {"uav": 4, "ugv": 2} and meta["config"]["training"]["epochs"] == 4
    # an unfinished run is finished first, not stretched mid-schedule
    train(small_store, tmp_path / "part", cfg=tiny_cfg, progress=False, stop_after=1, robots=["uav"])
    with pytest.raises(CheckpointError, match="stopped at epoch 1 of its 2"):
        train(small_store, tmp_path / "part", cfg=tiny_cfg, epochs=3, progress=False, robots=["uav"])


def test_export_takes_each_network_at_its_lowest_validation_position_error(small_store, tiny_cfg, tmp_path):
    from jaxho.surrogate.checkpoint import TrainingCheckpoints, load_model

    cfg = tiny_cfg.replace(training={"epochs": 3, "learning_rate": 3e-2})  # a large step: the error is not monotone
    run = tmp_path / "run"
    snaps = {r: {} for r in ROBOTS}  # each epoch's weights, read back from the training checkpoints
    for K in range(1, 4):
        res = train(small_store, run, cfg=cfg, progress=False, stop_after=1)
        for r in ROBOTS:
            ck = TrainingCheckpoints(run / f"ckpt-{r}")
            snaps[r][ck.latest()] = ck.restore(ck.latest())[0]["model"]
            ck.close()
        if K == 2:  # a copy as if begun before best weights were kept
            shutil.copytree(run, tmp_path / "old", ignore=shutil.ignore_patterns("best-*"))
    assert res["finished"]
    val = {r: [h["val_position_m"] for h in res["history"][r]] for r in ROBOTS}
    best = {r: 1 + int(np.argmin(val[r])) for r in ROBOTS}
    assert res["exported_epoch"] == best and any(b != 3 for b in best.values()), val
    # resuming it, the best of the epochs it kept (1 and 2, not only its last) seeds the best weights
    old = train(small_store, tmp_path / "old", cfg=cfg, progress=False)
    assert old["exported_epoch"] == best
    weights, meta = load_model(run / "model")
    assert {r: meta["exported"][r]["epoch"] for r in ROBOTS} == best
    assert {r: meta["final"][r]["epoch"] for r in ROBOTS} == {r: 3 for r in ROBOTS}
    for r in ROBOTS:
        got, want = jax.tree.leaves(weights[r]), jax.tree.leaves(snaps[r][best[r]])
        assert len(got) == len(want) and all(np.array_equal(a, b) for a, b in zip(got, want))
    # what is exported is not part of the run's identity: the finished run re-exports its last epoch
    last = train(small_store, run, cfg=cfg.replace(training={"restore_best": False}), progress=False)
    assert last["exported_epoch"] == {r: 3 for r in ROBOTS}
    weights, _ = load_model(run / "model")
    for r in ROBOTS:
        assert all(np.array_equal(a, b) for a, b in zip(jax.tree.leaves(weights[r]), jax.tree.leaves(snaps[r][3])))


def _export_tiny(path, cfg):
    models = build_models(cfg, 0)
    tasks = sample_tasks(50, 0, cfg)
    rng = np.random.default_rng(0)
    xa = np.repeat(np.linspace(0, 1, 41)[None, :, None], 50, 0) * np.ones((1, 1, 12)) + rng.normal(0, .1, (50, 41, 12))
    xg, dt = rng.normal(size=(50, 41, 4)), rng.uniform(0.02, 0.5, (50, 40))
    nt, ny = fit_normalizers(tasks, xa, xg, dt, 1e-3, cfg.nlp)
    export(path, models, cfg, nt, ny, "fp", {r: [{"epoch": 1, "time": 0.0}] for r in models})
    return models, nt, ny


def test_save_then_load_predicts_identically(tiny_cfg, tmp_path):
    models, nt, ny = _export_tiny(tmp_path / "m", tiny_cfg)
    direct = Surrogate(models, nt, ny, tiny_cfg, {})
    loaded = Surrogate.load(tmp_path / "m")
    tasks = sample_tasks(5, 9, tiny_cfg)
    a, b = direct.predict(tasks), loaded.predict(tasks)
    for f in ("x_uav", "x_ugv", "dt", "handover_index"):
        np.testing.assert_array_equal(getattr(a, f), getattr(b, f))
    np.testing.assert_array_equal(a.x_uav[:, 40], tasks[:, 20:32])  # node N is the goal
    np.testing.assert_array_equal(a.x_uav[:, 0], tasks[:, 4:16])  # node 0 is the start
    np.testing.assert_array_equal(a.x_ugv[:, 0], tasks[:, 0:4])
    np.testing.assert_array_equal(b.x_ugv[:, 40], tasks[:, 16:20])
    assert np.all(a.dt >= tiny_cfg.nlp.dt_min) and np.all(a.dt <= tiny_cfg.nlp.dt_max)
    with pytest.raises(ValueError, match=r"tasks\[1\].*x_uav\(0\)\.z"):
        bad = tasks.copy()
        bad[1, 6] = 10.0
        loaded.predict(bad)


@pytest.mark.slow
def test_mismatched_missing_or_damaged_checkpoints_are_refused(tiny_cfg, tmp_path):
    _export_tiny(tmp_path / "m", tiny_cfg)
    meta = json.loads((tmp_path / "m" / "meta.json").read_text())
    meta["config"]["surrogate"]["hidden"] = 24
    shutil.copytree(tmp_path / "m", tmp_path / "wrong")
    (tmp_path / "wrong" / "meta.json").write_text(json.dumps(meta))
    with pytest.raises(CheckpointError, match=r"shape .* in the checkpoint, the model expects"):
        Surrogate.load(tmp_path / "wrong")
    with pytest.raises(CheckpointError, match="no surrogate model"):
        Surrogate.load(tmp_path / "absent")
    shutil.copytree(tmp_path / "m", tmp_path / "broken")
    (tmp_path / "broken" / "meta.json").write_text("{oops")
    with pytest.raises(CheckpointError, match="damaged"):
        Surrogate.load(tmp_path / "broken")


def test_mirror_y_is_an_involution_about_the_anchor(small_store, cfg):
    from jaxho.data import load
    from jaxho.surrogate.features import anchor, mirror_y, tasks_to_relative

    ds = load(small_store)
    t, xa, xg = ds.tasks, ds.x_uav, ds.x_ugv
    mt, ma, mg = mirror_y(t, xa, xg)
    np.testing.assert_allclose(anchor(mt), anchor(t))
    rel, mrel = tasks_to_relative(t), tasks_to_relative(mt)
    np.testing.assert_allclose(mrel[:, [1, 5, 17, 21]], -rel[:, [1, 5, 17, 21]], atol=1e-12)
    np.testing.assert_allclose(ma[..., 2], xa[..., 2])  # altitude kept
    np.testing.assert_allclose(ma[..., 3], -xa[..., 3])  # roll flips
    np.testing.assert_allclose(ma[..., 4], xa[..., 4])  # pitch kept
    back = mirror_y(mt, ma, mg)
    for a, b in zip(back, (t, xa, xg)):
        np.testing.assert_allclose(a, b, atol=1e-12)


@pytest.mark.parametrize("axis", ["x", "y"])
def test_reflections_are_exact_symmetries_of_the_dynamics(cfg, axis):
    """With its rotors permuted, the reflected quadrotor obeys the reflected ODE (yaw torque included),
    and the UGV with its heading reflected; so the mirror images the surrogate averages over are real."""
    from jaxho.dynamics import uav_ode, ugv_ode
    from jaxho.surrogate.features import MIRRORS

    _, s_uav, s_ugv, perm = MIRRORS[axis]
    rng = np.random.default_rng(3)
    for _ in range(5):
        xa = rng.uniform(-1, 1, 12) * np.r_[3, 3, 3, 0.7, 0.7, 3, 2, 2, 1, 4, 4, 2]
        ua = rng.uniform(0, cfg.uav.thrust_max, 4)
        xg, f, zeta = rng.uniform(-1, 1, 4), rng.uniform(0, 25), rng.uniform(-np.pi, np.pi)
        np.testing.assert_allclose(uav_ode(xa * s_uav, ua[perm], cfg.uav), np.asarray(uav_ode(xa, ua, cfg.uav)) * s_uav,
                                   atol=1e-12)
        zeta_m = -zeta if axis == "y" else np.pi - zeta
        np.testing.assert_allclose(ugv_ode(xg * s_ugv, np.array([f, zeta_m]), cfg.ugv),
                                   np.asarray(ugv_ode(xg, np.array([f, zeta]), cfg.ugv)) * s_ugv, atol=1e-12)
    # and the permutation is not the identity: the unpermuted rotors break the identity
    xa, ua = np.zeros(12), np.array([1.0, 2.0, 3.0, 5.0])
    assert not np.allclose(uav_ode(xa * s_uav, ua, cfg.uav), np.asarray(uav_ode(xa, ua, cfg.uav)) * s_uav)


def _centred_tasks(n, cfg, seed):
    """Tasks whose mirror images about the anchor stay inside the boxes (anchor at the box centre)."""
    t = sample_tasks(n, seed, cfg)
    for c in (4, 5):  # the UAV start x, y; the other x-y are shifted along so the task stays the same
        d = 2.0 - t[:, c]
        for col in (c - 4, c, c + 12, c + 16):
            t[:, col] += d
    return np.clip(t, -1.9, 5.9)


def test_symmetrised_prediction_is_the_average_of_the_reflected_predictions(tiny_cfg, tmp_path):
    from jaxho.surrogate.features import reflect

    models, nt, ny = _export_tiny(tmp_path / "m", tiny_cfg)
    sur = Surrogate(models, nt, ny, tiny_cfg, {})
    t = _centred_tasks(3, tiny_cfg, 21)
    # the networks' own outputs (no fusion: it is not linear in the averaged steps)
    plain, mirrored = sur.predict(t, reflections=(), fuse=0), sur.predict(reflect(t, axis="y"), reflections=(), fuse=0)
    _, xa_back, xg_back = reflect(reflect(t, axis="y"), mirrored.x_uav, mirrored.x_ugv, axis="y")
    sym = sur.predict(t, reflections=("y",), fuse=0)
    np.testing.assert_allclose(sym.x_uav[:, 1:40], 0.5 * (plain.x_uav + xa_back)[:, 1:40], atol=1e-5)
    np.testing.assert_allclose(sym.x_ugv[:, 1:40], 0.5 * (plain.x_ugv + xg_back)[:, 1:40], atol=1e-5)
    np.testing.assert_allclose(sym.dt, np.clip(0.5 * (plain.dt_uav + plain.dt_ugv + mirrored.dt_uav + mirrored.dt_ugv) / 2,
                                               tiny_cfg.nlp.dt_min, tiny_cfg.nlp.dt_max), atol=1e-6)
    assert not np.allclose(plain.x_uav, sym.x_uav, atol=1e-3)  # the untrained network is not symmetric
    # over the whole group the prediction is exactly equivariant: predict(mirror) = mirror(predict),
    # with the configured position fusion too (it commutes with the reflections)
    assert min(lam for _, lam in tiny_cfg.inference.fuse) > 0
    for axis in ("x", "y"):
        p, q = sur.predict(t, reflections=("x", "y")), sur.predict(reflect(t, axis=axis), reflections=("x", "y"))
        _, qa, qg = reflect(reflect(t, axis=axis), q.x_uav, q.x_ugv, axis=axis)
        np.testing.assert_allclose(qa, p.x_uav, atol=1e-5)
        np.testing.assert_allclose(qg, p.x_ugv, atol=1e-5)
        np.testing.assert_allclose(q.dt, p.dt, atol=1e-6)
    with pytest.raises(ValueError, match=r"distinct names from \['x', 'y'\], got \['z'\]"):
        sur.predict(t, reflections=("z",))
    with pytest.raises(ValueError, match=r"got \['x', 'x'\]"):
        sur.predict(t, reflections=("x", "x"))
    with pytest.raises(ValueError, match=r"\[inference\]"):
        tiny_cfg.replace(inference={"reflections": ["y", "q"]})


def test_reflections_set_per_network_use_each_networks_own_images(tiny_cfg, tmp_path):
    from jaxho.config import REFLECTION_AXES, SURROGATE_ROBOTS
    from jaxho.surrogate.features import MIRRORS

    assert REFLECTION_AXES == tuple(sorted(MIRRORS)) and SURROGATE_ROBOTS == tuple(ROBOTS)
    models, nt, ny = _export_tiny(tmp_path / "m", tiny_cfg)
    cfg = tiny_cfg.replace(inference={"reflections": {"uav": ["x", "y"], "ugv": []}})
    assert cfg.inference.reflections_of("uav") == ("x", "y") and cfg.inference.reflections_of("ugv") == ()
    sur = Surrogate(models, nt, ny, cfg, {})
    t = _centred_tasks(5, tiny_cfg, 8)
    # the networks' own outputs: a fused UAV path also depends on the UGV's steps (dt is their mean)
    both, alone, mixed = sur.predict(t, ("x", "y"), fuse=0), sur.predict(t, (), fuse=0), sur.predict(t, fuse=0)  # the configured mix
    np.testing.assert_allclose(mixed.x_uav, both.x_uav, atol=1e-6)
    np.testing.assert_allclose(mixed.dt_uav, both.dt_uav, atol=1e-7)
    np.testing.assert_allclose(mixed.x_ugv, alone.x_ugv, atol=1e-6)
    np.testing.assert_allclose(mixed.dt_ugv, alone.dt_ugv, atol=1e-7)
    assert not np.allclose(both.x_ugv, alone.x_ugv, atol=1e-3)  # so the UGV's images would have changed it
    # a mapping naming one network keeps the configured images of the other
    swapped = sur.predict(t, {"ugv": ["x", "y"]}, fuse=0)
    np.testing.assert_allclose(swapped.x_ugv, both.x_ugv, atol=1e-6)
    np.testing.assert_allclose(swapped.x_uav, both.x_uav, atol=1e-6)
    with pytest.raises(ValueError, match="unknown network"):
        sur.predict(t, {"boat": ["x"]})
    with pytest.raises(ValueError, match="string 'xy'"):
        sur.predict(t, "xy")
    with pytest.raises(ValueError, match=r"\[inference\]: reflections must name each of \['uav', 'ugv'\]"):
        tiny_cfg.replace(inference={"reflections": {"uav": ["x"]}})
    # the stored form (pairs) reads back to the same config
    assert tiny_cfg.replace(inference={"reflections": cfg.to_dict()["inference"]["reflections"]}) \
        .inference.reflections == cfg.inference.reflections


def test_predict_fuses_each_networks_positions_with_its_velocities(tiny_cfg, tmp_path):
    from jaxho.handover import distance_sq
    from jaxho.states import COLUMNS
    from jaxho.surrogate.fuse import fuse_positions

    models, nt, ny = _export_tiny(tmp_path / "m", tiny_cfg)
    cfg = tiny_cfg.replace(inference={"fuse": {"uav": 20.0, "ugv": 100.0}})
    assert cfg.inference.fuse_of("uav") == 20.0 and cfg.inference.fuse_of("ugv") == 100.0
    sur = Surrogate(models, nt, ny, cfg, {})
    t = _centred_tasks(5, tiny_cfg, 8)
    raw, fused, one = sur.predict(t, fuse=0), sur.predict(t), sur.predict(t, fuse={"ugv": 0})
    np.testing.assert_array_equal(fused.dt, raw.dt)
    for robot, lam in (("uav", 20.0), ("ugv", 100.0)):
        pos, vel = COLUMNS[robot]["position"], COLUMNS[robot]["velocity"]
        x_raw, x_fused = getattr(raw, f"x_{robot}"), getattr(fused, f"x_{robot}")
        np.testing.assert_allclose(x_fused[..., pos], fuse_positions(x_raw[..., pos], x_raw[..., vel], raw.dt, lam), atol=1e-12)
        np.testing.assert_array_equal(np.delete(x_fused, pos, axis=-1), np.delete(x_raw, pos, axis=-1))  # only positions move
        assert not np.allclose(x_fused[:, 1:-1, pos], x_raw[:, 1:-1, pos], atol=1e-3)
    np.testing.assert_array_equal(fused.x_uav[:, 0], t[:, 4:16])  # the task's start and goal are held
    np.testing.assert_array_equal(fused.x_ugv[:, -1], t[:, 16:20])
    d = np.asarray(distance_sq(fused.x_uav[:, :-1], fused.x_ugv[:, :-1], cfg.nlp.handover_height))
    np.testing.assert_allclose(fused.distance_sq, d)  # the handover follows the fused positions
    np.testing.assert_array_equal(fused.handover_index, np.argmin(d, axis=1))
    np.testing.assert_array_equal(one.x_uav, fused.x_uav)  # a mapping naming one network keeps the other's
    np.testing.assert_array_equal(one.x_ugv, raw.x_ugv)
    with pytest.raises(ValueError, match="unknown network"):
        sur.predict(t, fuse={"boat": 1.0})
    with pytest.raises(ValueError, match="uav's weight"):
        sur.predict(t, fuse=-1.0)


def test_bfloat16_products_and_chunked_batches_agree_with_float32_in_one_call(tiny_cfg, tmp_path):
    models, nt, ny = _export_tiny(tmp_path / "m", tiny_cfg)
    t = _centred_tasks(40, tiny_cfg, 5)
    whole = Surrogate(models, nt, ny, tiny_cfg.replace(inference={"chunk": 1024}), {})
    ref = whole.predict(t, reflections=("x", "y"), matmul="float32")  # 4 x 64 rows in one call
    # float32 in chunks of 16 rows: the same numbers
    chunked = Surrogate(models, nt, ny, tiny_cfg.replace(inference={"chunk": 16}), {})
    got = chunked.predict(t, reflections=("x", "y"), matmul="float32")
    np.testing.assert_allclose(got.x_uav, ref.x_uav, atol=1e-5)
    np.testing.assert_allclose(got.dt, ref.dt, atol=1e-6)
    # bfloat16 operands: close to float32 (8 significant bits per operand, float32 sums), not equal
    bf = chunked.predict(t, reflections=("x", "y"), matmul="bfloat16")
    span = np.ptp(ref.x_uav, axis=(0, 1))
    err = np.abs(bf.x_uav - ref.x_uav).max(axis=(0, 1)) / np.maximum(span, 1e-9)
    assert 0 < err.max() < 0.02, err
    np.testing.assert_allclose(bf.dt, ref.dt, rtol=0.02)
    with pytest.raises(ValueError, match="matmul = 'float16'"):
        whole.predict(t, matmul="float16")
    with pytest.raises(ValueError, match=r"\[inference\].*matmul"):
        tiny_cfg.replace(inference={"matmul": "int8"})
    with pytest.raises(ValueError, match=r"\[inference\].*power of two"):
        tiny_cfg.replace(inference={"chunk": 1000})


@pytest.mark.slow
def test_loading_and_predicting_never_import_training():
    import subprocess
    import sys

    code = ("import sys, jaxho\n"
            "pred = jaxho.Surrogate.load().predict(jaxho.sample_tasks(1, seed=0))\n"
            "assert pred.x_uav.shape[0] == 1\n"
            "assert 'jaxho.surrogate.train' not in sys.modules, 'predicting imported jaxho.surrogate.train'\n")
    run = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=300)
    assert run.returncode == 0, run.stderr[-3000:]


def test_the_training_names_load_on_first_access():
    import jaxho.surrogate as pkg
    from jaxho.surrogate import train as train_fn
    from jaxho.surrogate.train import train as the_function

    assert train_fn is the_function and pkg.train is the_function  # the function, not its module
    assert pkg.loss_weights is loss_weights and pkg.p_tf is p_tf
    with pytest.raises(AttributeError):
        pkg.no_such_name  # noqa: B018


# ------------------------------------------------------------------ the paper's literal objective (issue 15)

def _literal(cfg):
    from jaxho.config import load_config
    from jaxho.resources import config_dir

    lit = load_config(config_dir() / "paper-literal.toml")
    return lit.replace(surrogate=dataclasses.asdict(cfg.surrogate), training=dataclasses.asdict(cfg.training) | {"mirror_y": False})


def test_the_literal_objective_breaks_translation_and_mirror_symmetry_the_cost_confirms(cfg):
    from jaxho.cost import cost_terms, symmetric_axes, translation_invariant
    from jaxho.surrogate.features import reflect

    lit = _literal(cfg)
    assert symmetric_axes(cfg.nlp) == ("x", "y") and translation_invariant(cfg.nlp)
    assert symmetric_axes(lit.nlp) == () and not translation_invariant(lit.nlp)
    assert symmetric_axes(lit.replace(nlp={"state_weight": [0, 1] + [1] * 10}).nlp) == ("x",)
    # against the cost itself: a random UAV path moved by (1.5, -0.7) m, and reflected about its start's line y = y0
    rng = np.random.default_rng(3)
    xa, kappa, dt = rng.normal(size=(41, 12)), rng.uniform(0, 1, 41), rng.uniform(0.05, 0.3, 40)
    moved = xa.copy()
    moved[:, :2] += [1.5, -0.7]
    task = np.zeros((1, 32))
    task[0, 4:16] = xa[0]
    _, mirrored, _ = reflect(task, xa[None], np.zeros((1, 41, 4)), "y")
    for c, invariant in ((cfg, True), (lit, False)):
        base = float(np.sum(cost_terms(xa, kappa, dt, c.nlp)))
        for other in (moved, mirrored[0]):
            assert (float(np.sum(cost_terms(other, kappa, dt, c.nlp))) == pytest.approx(base, rel=1e-12)) == invariant


def test_a_literal_model_reads_the_anchor_and_refuses_mirror_images(tiny_cfg, tmp_path):
    lit = _literal(tiny_cfg)
    _export_tiny(tmp_path / "lit", lit)
    _export_tiny(tmp_path / "def", tiny_cfg)
    literal, default = Surrogate.load(tmp_path / "lit"), Surrogate.load(tmp_path / "def")
    assert literal.norm_tau.mean.shape == (34,) and default.norm_tau.mean.shape == (32,)
    tasks = sample_tasks(4, 5, tiny_cfg)
    xy = [[0, 4, 16, 20], [1, 5, 17, 21]]  # the x and y columns of both robots' starts and goals
    for cols in xy:
        tasks[:, cols] = np.clip(tasks[:, cols], -1.5, 5.5)
    moved = tasks.copy()
    shift = np.array([0.4, -0.3])  # the same missions, both robots moved together
    moved[:, xy[0]] += shift[0]
    moved[:, xy[1]] += shift[1]
    for sur, follows in ((default, True), (literal, False)):
        a, b = sur.predict(tasks, reflections=[]), sur.predict(moved, reflections=[])
        # a translation-invariant model moves its prediction with the task; the literal one sees where it is
        off = np.max(np.abs(b.x_uav[:, 1:40, :2] - a.x_uav[:, 1:40, :2] - shift))
        assert (off < 1e-5) if follows else (off > 1e-4), off
    literal.predict(tasks)  # the configured images are cut to the objective's symmetries: none
    assert literal.reflections == {"uav": (), "ugv": ()} and default.reflections == dict(tiny_cfg.inference.reflections)
    with pytest.raises(ValueError, match=r"cannot average mirror images \['y'\].*symmetric axes: \[\]"):
        literal.predict(tasks, reflections={"uav": ["y"]})
    # a model's input width follows its objective: a checkpoint of the other is refused
    meta = json.loads((tmp_path / "def" / "meta.json").read_text())
    meta["config"]["nlp"]["state_weight"] = [1.0] * 12
    shutil.copytree(tmp_path / "def", tmp_path / "swapped")
    (tmp_path / "swapped" / "meta.json").write_text(json.dumps(meta))
    with pytest.raises(CheckpointError, match=r"expected \(34,\)"):
        Surrogate.load(tmp_path / "swapped")


def test_a_planner_refuses_a_literal_model_and_training_refuses_mirrors_or_another_objective(small_store, tiny_cfg,
                                                                                             planner, per_node_planner,
                                                                                             tmp_path):
    from jaxho.errors import ConfigError

    lit = _literal(tiny_cfg)  # the paper's Q = I on the per-node formulation (configs/paper-literal.toml)
    _export_tiny(tmp_path / "lit", lit)
    task = sample_tasks(1, 0, tiny_cfg)[0]
    with pytest.raises(ConfigError, match="another objective"):  # the per-node planner: its formulation, not its objective
        per_node_planner.solve(task, init=Surrogate.load(tmp_path / "lit"))
    with pytest.raises(ConfigError, match="another formulation"):  # the default planner: not even its formulation
        planner.solve(task, init=Surrogate.load(tmp_path / "lit"))
    with pytest.raises(ConfigError, match=r"mirror_y = true.*state_weight\[1\] = 1\.0"):
        train(small_store, tmp_path / "m", cfg=lit.replace(training={"mirror_y": True}), progress=False)
    with pytest.raises(ConfigError, match="another objective"):  # the store holds the default formulation's optima
        train(small_store, tmp_path / "m", cfg=lit, progress=False)
    assert not (tmp_path / "m").exists()
