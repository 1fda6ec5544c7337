"""Scene stores (``jaxho generate --scenes``) and the scenes model trained on them."""

import numpy as np
import pytest

import jaxho
from jaxho.data import Store, StoreError, generate, load
from jaxho.errors import ConfigError

SCENE_CFG = {"data": {"scene_empty_fraction": 0.34, "split": [0.5, 0.25, 0.25]}}


@pytest.fixture(scope="module")
def ds(scene_store):
    return load(scene_store)


def test_a_scene_store_holds_the_sampled_scenes_and_clear_feasible_plans(ds, cfg, planner):
    assert ds.has_obstacles and ds.n_success >= 4
    scene_cfg = cfg.replace(**SCENE_CFG)
    kinds = set()
    for i in range(len(ds)):
        m = int(ds.n_obstacles[i])
        kinds.add(m > 0)
        if m:
            task, rows = jaxho.sample_scene(13, int(ds.task_index[i]), scene_cfg, planner)
            np.testing.assert_array_equal(ds.task[i], task)
            np.testing.assert_array_equal(ds.obstacles[i, :m], rows)
        else:
            np.testing.assert_array_equal(ds.task[i], jaxho.sample_task(13, int(ds.task_index[i]), scene_cfg))
            assert np.isinf(ds.clearance[i])
        np.testing.assert_array_equal(ds.obstacles[i, m:], 0.0)
    ok = ds.success.astype(bool)
    assert np.all(ds.clearance[ok] >= -0.01)
    # the stored clearance is the plan's own, recomputed densely
    sc = ok & (ds.n_obstacles > 0)
    mask = np.arange(cfg.obstacles.max)[None] < ds.n_obstacles[sc][:, None]
    c = jaxho.feasibility.clearance(ds.x_uav[sc], ds.x_ugv[sc], ds.u_uav[sc], ds.u_ugv[sc], ds.dt[sc],
                                    ds.obstacles[sc], mask, cfg=cfg)
    np.testing.assert_allclose(c.worst, ds.clearance[sc], atol=1e-9)
    ua, ug = jaxho.discrete_steps(cfg)
    assert float(np.abs(jaxho.batch_defects(ua)(ds.x_uav[ok], ds.u_uav[ok], ds.dt[ok])).max()) < 1e-6
    assert float(np.abs(jaxho.batch_defects(ug)(ds.x_ugv[ok], ds.u_ugv[ok], ds.dt[ok])).max()) < 1e-6


def test_a_scene_store_refuses_the_other_kind_and_other_obstacle_settings(scene_store, cfg, small_store, tmp_path):
    scene_cfg = cfg.replace(**SCENE_CFG)
    with pytest.raises(StoreError, match="is a scene store; drop --scenes"):
        generate(scene_store, scene_cfg, n=4, seed=13, progress=False)
    with pytest.raises(StoreError, match="an obstacle-free store; add --scenes"):
        generate(small_store, cfg, n=16, seed=11, progress=False, scenes=True)
    with pytest.raises(StoreError, match="another config .*obstacles.margin"):
        Store.open(scene_store, scene_cfg.replace(obstacles={"margin": 0.2}), 13)
    free = generate(tmp_path / "free", scene_cfg, n=1, seed=14, progress=False).path
    both = load([scene_store, free])  # an obstacle-free store reads as empty worlds
    n_free = len(load(free))
    assert both.has_obstacles and np.all(both.n_obstacles[-n_free:] == 0)
    assert np.all(both.obstacles[-n_free:] == 0) and np.all(np.isinf(both.clearance[-n_free:]))


def test_the_scenes_model_starts_from_the_obstacle_free_one_and_sees_the_obstacles(scene_store, cfg, tmp_path, monkeypatch):
    from jaxho.surrogate import Surrogate, train
    from jaxho.surrogate.features import SLOT

    with pytest.raises(ConfigError, match="obstacle_slots = 0"):
        train(scene_store, tmp_path / "blind", cfg=cfg.replace(**SCENE_CFG), progress=False)
    from jaxho.surrogate.train import _initial

    scfg = cfg.replace(surrogate={"obstacle_slots": cfg.obstacles.max}, **SCENE_CFG)
    start, free = _initial("default", scfg), Surrogate.load()  # the obstacle-free model, widened to start it
    k = start["weights"]["uav"]["enc_h"]["l1"]["kernel"]
    assert k.shape == (32 + SLOT * cfg.obstacles.max, cfg.surrogate.encoder_hidden) and np.all(k[32:] == 0)
    tiny = scfg.replace(surrogate={"hidden": 16, "encoder_hidden": 16}, training={"epochs": 1, "batch_size": 4})
    res = train(scene_store, tmp_path / "run", cfg=tiny, progress=False)
    assert res["finished"]
    sur = Surrogate.load(res["model"])
    assert sur.obstacle_slots == cfg.obstacles.max
    assert sur.norm_tau.mean.size == 32 + SLOT * cfg.obstacles.max
    ds = load(scene_store)
    i = int(np.flatnonzero(ds.n_obstacles > 0)[0])
    task, rows = ds.task[i], ds.obstacles[i, :ds.n_obstacles[i]]
    seen = sur.predict(task, obstacles=rows)
    assert not np.allclose(seen.x_uav, sur.predict(task).x_uav)  # the obstacles change the prediction
    with pytest.raises(ValueError, match="holds the UAV's start"):
        sur.predict(task, obstacles=[[*task[4:6], 0.3, 0.0, 0.0]])
    # the planner hands the scene's obstacles to a scenes model, and not to an obstacle-free one
    calls = []
    for model in (sur, free):
        real = model.predict
        monkeypatch.setattr(model, "predict", lambda t, _real=real, **kw: calls.append(kw) or _real(t, **kw))
    planner = jaxho.HandoverPlanner(cfg)
    g = planner.guess(task, sur, rows)
    planner.guess(task, free, rows)
    assert calls[0]["obstacles"] is rows and "obstacles" not in calls[1]
    # and moves the prediction's nodes out of the obstacles (read through the formulation: the default's steps are h)
    f = planner.formulation.trajectories(g.w0)
    t = jaxho.obstacles.node_times(f["dt"])
    for x, y, r, vx, vy in rows:
        d = np.hypot(f["x_uav"][1:-1, 0] - x - vx * t[1:-1], f["x_uav"][1:-1, 1] - y - vy * t[1:-1])
        assert np.all(d >= r + cfg.obstacles.uav_radius + cfg.obstacles.margin - 1e-9)


def test_a_scene_store_is_relabelled_scene_by_scene_keeping_its_obstacles(per_node_scene_store, per_node_cfg, tmp_path):
    """``jaxho relabel`` of a scene store with the shipped scenes model: the same attempts, obstacles and
    split; each success's label the optimum reached from the prediction (seeing the obstacles) where the rule
    takes it, every stored plan clear and feasible, and an attempt solved again gives the same solve. The one
    shipped scenes model is the per-node formulation's (models/per-node-scenes; the default ships none), so its
    store is the per-node one of the same scenes, relabelled with that formulation's config (its runtime sections:
    the model's [inference] weights)."""
    from jaxho.relabel import KEPT_COST, NOT_A_SUCCESS, REPLACED, relabel, relabel_attempt
    from jaxho.surrogate import Surrogate

    cfg, scene_store = per_node_cfg, per_node_scene_store
    ds, model = load(scene_store), cfg.warm.scene_model
    assert model == "per-node-scenes"
    (new,) = relabel(scene_store, model, tmp_path / "relabelled", cfg=cfg.replace(**SCENE_CFG), progress=False)
    b = load(new.path)
    assert new.is_scenes and b.has_obstacles and new.committed == Store.open(scene_store).committed
    for name in ("task", "success", "obstacles", "n_obstacles"):
        np.testing.assert_array_equal(getattr(b, name), getattr(ds, name), err_msg=name)
    for k in ("train", "val", "test"):
        np.testing.assert_array_equal(b.split()[k], ds.split()[k])
    label, tol = new.read("label"), new.cfg.relabel.cost_tolerance
    ok = ds.success.astype(bool)
    np.testing.assert_array_equal(label == NOT_A_SUCCESS, ~ok)
    warm, src = new.read("warm_cost").sum(1), ds.cost.sum(1)
    for i in np.flatnonzero(ok):
        if label[i] == REPLACED:
            assert warm[i] <= src[i] * (1 + tol) and b.iterations[i] == new.read("warm_iterations")[i]
        else:
            np.testing.assert_array_equal(b.x_uav[i], ds.x_uav[i])
            assert label[i] != KEPT_COST or warm[i] > src[i] * (1 + tol)
    assert np.all(b.clearance[ok] >= -0.01)
    sc = ok & (b.n_obstacles > 0)
    mask = np.arange(cfg.obstacles.max)[None] < b.n_obstacles[sc][:, None]
    c = jaxho.feasibility.clearance(b.x_uav[sc], b.x_ugv[sc], b.u_uav[sc], b.u_ugv[sc], b.dt[sc], b.obstacles[sc],
                                    mask, cfg=cfg)
    np.testing.assert_allclose(c.worst, b.clearance[sc], atol=1e-9)  # the stored clearance is the new plan's
    ua, ug = jaxho.discrete_steps(cfg)
    assert float(np.abs(jaxho.batch_defects(ua)(b.x_uav[ok], b.u_uav[ok], b.dt[ok])).max()) < 1e-6
    assert float(np.abs(jaxho.batch_defects(ug)(b.x_ugv[ok], b.u_ugv[ok], b.dt[ok])).max()) < 1e-6
    i = int(np.flatnonzero(sc)[0])
    m = int(b.n_obstacles[i])
    rec = relabel_attempt(new.cfg.to_dict(), str(Surrogate.load(model).path), i, b.task[i], b.obstacles[i, :m], True)
    assert rec["iterations"] == new.read("warm_iterations")[i] and rec["lam_scene"].shape == b.lam_scene[i].shape


def test_a_scenes_model_told_the_sides_trains_and_predicts_with_and_without_obstacles(scene_store, cfg, tmp_path):
    """``[surrogate] obstacle_sides``: each slot holds the corridor's windings (two more inputs), started from the
    obstacle-free model (zero weights for every new input); it predicts an empty world too, and the sides change the
    prediction."""
    from jaxho.surrogate import Surrogate, train
    from jaxho.surrogate.features import SIDES, SLOT, with_windings

    scfg = cfg.replace(surrogate={"obstacle_slots": cfg.obstacles.max, "obstacle_sides": True,
                                  "hidden": 16, "encoder_hidden": 16},
                       training={"epochs": 1, "batch_size": 4}, **SCENE_CFG)
    res = train(scene_store, tmp_path / "sides", cfg=scfg, progress=False)
    sur = Surrogate.load(res["model"])
    assert sur.cfg.surrogate.obstacle_sides and sur.norm_tau.mean.size == 32 + (SLOT + SIDES) * cfg.obstacles.max
    ds = load(scene_store)
    i = int(np.flatnonzero(ds.n_obstacles > 0)[0])
    task, rows = ds.task[i], ds.obstacles[i, :ds.n_obstacles[i]]
    seen, empty = sur.predict(task, obstacles=rows), sur.predict(task)
    assert np.all(np.isfinite(seen.x_uav)) and np.all(np.isfinite(empty.x_uav))
    w = with_windings(task[None], rows[None], scfg)[0]
    assert w.shape == (len(rows), 7) and np.allclose(w[:, :5], rows)
    # the windings are inputs: the same rows with the sides flipped are another input
    from jaxho.surrogate.features import encoder_input

    a = encoder_input(task[None], cfg.nlp, w[None], cfg.obstacles.max)
    flipped = w.copy()
    flipped[:, 5:] *= -1
    b = encoder_input(task[None], cfg.nlp, flipped[None], cfg.obstacles.max)
    assert a.shape == b.shape == (1, 32 + (SLOT + SIDES) * cfg.obstacles.max)
    assert np.abs(w[:, 5:]).max() > 0.3  # the first obstacle sits on a robot's path: the corridor goes around it
    assert not np.allclose(a, b)
