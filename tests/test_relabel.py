"""``jaxho relabel``: self-consistent labels (docs/formulation.md §3.4)."""

import subprocess
import sys

import numpy as np
import pytest
from killrun import frequent_commit_config, kill_mid_run_then_resume

import jaxho
from jaxho.cost import cost_dict
from jaxho.data import Store, StoreError, load
from jaxho.relabel import KEPT_COST, KEPT_FAILED, NOT_A_SUCCESS, REPLACED, merge, out_paths, relabel, relabel_attempt, summary
from jaxho.surrogate import CheckpointError, Surrogate

pytestmark = pytest.mark.slow


@pytest.fixture(scope="module")
def relabelled(tmp_path_factory, small_store):
    """``jaxho relabel`` of the small store with the shipped model, 2 workers, SIGKILLed mid-run, then resumed."""
    tmp = tmp_path_factory.mktemp("relabel")
    cfg_path, cfg = frequent_commit_config(tmp)  # commits every 2 attempts
    out = tmp / "relabelled"
    cmd = [sys.executable, "-m", "jaxho.cli", "relabel", "--data", str(small_store), "--out", str(out),
           "--workers", "2", "--config", str(cfg_path)]
    before, rc = kill_mid_run_then_resume(cmd, out)
    at_kill = before.committed
    return out, cfg, cfg_path, at_kill, rc.stdout


def test_kill_then_resume_gives_every_attempt_once_with_its_split(relabelled, small_store):
    out, _, _, at_kill, stdout = relabelled
    src, new = Store.open(small_store), Store.open(out)
    assert 0 < at_kill < src.committed  # really killed mid-run
    assert new.committed == src.committed and new.successes == src.successes
    a, b = load(small_store), load(out)
    np.testing.assert_array_equal(b.task_index, np.arange(src.committed))
    np.testing.assert_array_equal(b.tasks, a.tasks)
    np.testing.assert_array_equal(b.success, a.success)
    for k in ("train", "val", "test"):
        np.testing.assert_array_equal(b.split()[k], a.split()[k])
    prov, shipped = new.attrs["provenance"], Surrogate.load()
    assert prov["round"] == shipped.relabel_round + 1 and prov["source_seed"] == src.seed
    assert prov["model_fingerprint"] == shipped.fingerprint
    assert f"round {prov['round']}" in stdout and "replaced" in stdout


def test_sigterm_during_relabel_stops_in_one_line_and_resumes_to_the_same_store(relabelled, small_store, tmp_path):
    """``kill PID`` (SIGTERM to the main process alone): its workers are ended, the commits kept, the resume equal."""
    import signal

    from test_interrupts import _committed, assert_same_store, assert_stopped, signal_mid_run

    ref, _, cfg_path, *_ = relabelled
    out = tmp_path / "again"
    cmd = [sys.executable, "-m", "jaxho.cli", "relabel", "--data", str(small_store), "--out", str(out),
           "--workers", "2", "--config", str(cfg_path)]
    run, children = signal_mid_run(cmd, lambda _: _committed(out) >= 2, signal.SIGTERM, group=False)
    line = assert_stopped(run, "relabel", signal.SIGTERM, children)
    kept, src = Store.open(out), Store.open(small_store)
    assert 2 <= kept.committed < src.committed
    assert line == (f"jaxho relabel: stopped by SIGTERM; {out} keeps {kept.committed} of {src.committed} attempts; "
                    "rerun the same command to resume")
    again = subprocess.run(cmd, capture_output=True, text=True, timeout=600)
    assert again.returncode == 0, again.stderr[-2000:]
    assert_same_store(out, ref)


def test_relabelled_trajectories_satisfy_the_dynamics(relabelled):
    out, cfg, *_ = relabelled
    ds = load(out)
    ok = ds.success.astype(bool)
    ua, ug = jaxho.discrete_steps(cfg)
    da = jaxho.batch_defects(ua)(ds.x_uav[ok], ds.u_uav[ok], ds.dt[ok])
    dg = jaxho.batch_defects(ug)(ds.x_ugv[ok], ds.u_ugv[ok], ds.dt[ok])
    assert float(np.abs(da).max()) < 1e-6 and float(np.abs(dg).max()) < 1e-6


def test_labels_follow_the_rule_and_the_outcome_is_recorded(relabelled, small_store):
    out, cfg, *_ = relabelled
    src, new = load(small_store), Store.open(out)
    ds = load(out)
    label = new.read("label")
    assert set(np.unique(label[~src.success.astype(bool)])) <= {NOT_A_SUCCESS}
    rep = label == REPLACED
    assert rep.sum() >= 1  # the shipped model's starts reach other optima than the cold ones on some tasks
    tol = cfg.relabel.cost_tolerance
    for i in np.flatnonzero(src.success):
        # the stored cost is the label's own (recomputed from its trajectories)
        c = cost_dict(ds.x_uav[i], ds.kappa[i], ds.dt[i], cfg.nlp)
        assert c["total"] == pytest.approx(ds.cost[i].sum(), rel=1e-9)
        if label[i] == REPLACED:
            assert ds.cost[i].sum() <= src.cost[i].sum() * (1 + tol)
            np.testing.assert_allclose(new.read("warm_cost")[i], ds.cost[i])
            assert ds.iterations[i] == new.read("warm_iterations")[i]
        else:
            np.testing.assert_array_equal(ds.x_uav[i], src.x_uav[i])
            np.testing.assert_array_equal(ds.lam_g[i], src.lam_g[i])
    d = new.read("start_distance")[src.success.astype(bool)]
    assert np.all(np.isfinite(d)) and np.all(d >= 0)
    s = summary(new)
    assert s["counts"]["replaced"] == rep.sum() and s["replaced_share"] == pytest.approx(rep.sum() / src.success.sum())


def test_a_relabelled_attempt_equals_a_fresh_warm_solve(relabelled, small_store):
    out, cfg, *_ = relabelled
    ds, new = load(out), Store.open(out)
    i = int(np.flatnonzero(ds.success)[-1])  # solved after the kill
    rec = relabel_attempt(cfg.to_dict(), str(Surrogate.load().path), i, ds.tasks[i])
    assert rec["iterations"] == new.read("warm_iterations")[i]
    np.testing.assert_allclose(rec["start_distance"], new.read("start_distance")[i], atol=1e-9)


def test_rerun_is_a_no_op_and_other_relabellings_are_refused(relabelled, small_store, cfg):
    out, tcfg, cfg_path, *_ = relabelled
    before = Store.open(out).committed
    relabel(small_store, None, out, cfg=tcfg, progress=False)
    assert Store.open(out).committed == before
    with pytest.raises(StoreError, match="cost_tolerance"):
        relabel(small_store, None, out, cfg=tcfg.replace(relabel={"cost_tolerance": 0.05}), progress=False)
    with pytest.raises(StoreError, match=r"nlp\.delta_c"):
        relabel(small_store, None, out, cfg=tcfg.replace(nlp={"delta_c": 0.0}), progress=False)
    with pytest.raises(StoreError, match="not a relabelled one"):
        relabel(small_store, None, small_store, cfg=tcfg, progress=False)
    r = subprocess.run([sys.executable, "-m", "jaxho.cli", "relabel", "--data", str(small_store), "--out", str(out),
                        "--model", str(out)], capture_output=True, text=True)
    assert r.returncode == 2 and "no surrogate model" in r.stderr


def test_fine_tuning_from_a_model_records_the_round_and_its_start(relabelled, tmp_path, cfg):
    from jaxho.surrogate import train
    from jaxho.surrogate.checkpoint import load_model

    out, *_ = relabelled
    tune = cfg.replace(training={"epochs": 1, "batch_size": 16})
    res = train(out, tmp_path / "ft", cfg=tune, progress=False, init="default")
    assert res["finished"]
    _, meta = load_model(res["model"])
    shipped = Surrogate.load()
    assert meta["relabel_round"] == shipped.relabel_round + 1 and meta["init"]["fingerprint"] == shipped.fingerprint
    assert meta["init"]["relabel_round"] == shipped.relabel_round
    assert meta["norm_y"] == shipped.meta["norm_y"]  # the start's statistics are kept
    assert Surrogate.load(res["model"]).relabel_round == shipped.relabel_round + 1
    with pytest.raises(CheckpointError, match="started from another model"):
        train(out, tmp_path / "ft", cfg=tune, progress=False)
    # refit_statistics: this store's own statistics, and (no step taken) still the start model's predictions
    frozen = tune.replace(training={"refit_statistics": True, "learning_rate": 0.0})
    refit = Surrogate.load(train(out, tmp_path / "refit", cfg=frozen, progress=False, init="default")["model"])
    assert refit.meta["norm_y"] != shipped.meta["norm_y"]
    tasks = jaxho.sample_tasks(3, seed=5)
    # float32 products: the re-expression is exact arithmetic; bfloat16 operands ("auto" where the CPU has
    # the units) round the two weight sets differently (up to 2 cm here) and would test the rounding instead
    a, b = shipped.predict(tasks, matmul="float32"), refit.predict(tasks, matmul="float32")
    np.testing.assert_allclose(b.x_uav, a.x_uav, atol=2e-3)
    np.testing.assert_allclose(b.x_ugv, a.x_ugv, atol=2e-3)
    np.testing.assert_allclose(b.dt, a.dt, atol=1e-4)
    with pytest.raises(CheckpointError, match=r"\[surrogate\]"):
        train(out, tmp_path / "other", cfg=tune.replace(surrogate={"hidden": 16}), progress=False, init="default")


# ------------------------------------------------------------------ the label rule, without solves

def _row(cost):
    return {"task_index": 0, "success": True, "status": 0, "iterations": 100, "solve_time": 1.0,
            "cost": np.asarray(cost, float), "handover_index": 20, "x_uav": np.zeros((41, 12)), "x_ugv": np.zeros((41, 4)),
            "u_uav": np.zeros((40, 4)), "u_ugv": np.zeros((40, 2)), "eps": np.zeros(40), "kappa": np.zeros(41),
            "nu": np.zeros(40), "dt": np.full(40, 0.1), "lam_x": np.zeros(5), "lam_g": np.zeros(7), "task": np.zeros(32)}


def _warm(cost, success=True):
    w = _row(cost)
    w.update(success=success, iterations=30, x_uav=np.ones((41, 12)), lam_g=np.ones(7), start_distance=np.array([0.05, 0.02]))
    return w


def test_merge_replaces_only_a_successful_solve_within_the_cost_tolerance():
    src = _row([1.0, 0.5, 0.5])  # total 2.0
    assert merge(src, None, 1e-3)["label"] == NOT_A_SUCCESS
    failed = merge(src, _warm([1.0, 0.5, 0.5], success=False), 1e-3)
    assert failed["label"] == KEPT_FAILED and failed["iterations"] == 100 and np.isnan(failed["warm_shift"]).all()
    dearer = merge(src, _warm([1.0, 0.5, 0.503]), 1e-3)  # +0.15 %
    assert dearer["label"] == KEPT_COST and dearer["x_uav"].sum() == 0 and dearer["warm_iterations"] == 30
    assert dearer["warm_shift"][0] == pytest.approx(np.sqrt(3.0))  # UAV position moved by (1, 1, 1)
    ok = merge(src, _warm([1.0, 0.5, 0.5019]), 1e-3)  # +0.095 %
    assert ok["label"] == REPLACED and ok["x_uav"].sum() > 0 and ok["lam_g"].sum() == 7 and ok["iterations"] == 30
    np.testing.assert_array_equal(ok["source_cost"], [1.0, 0.5, 0.5])


def test_several_sources_go_to_one_store_each(tmp_path):
    assert out_paths([tmp_path / "a"], tmp_path / "new") == [(tmp_path / "new").resolve()]
    assert out_paths([tmp_path / "a", tmp_path / "b"], tmp_path / "new") == [(tmp_path / "new" / n).resolve() for n in "ab"]
    with pytest.raises(StoreError, match="same name"):
        out_paths([tmp_path / "x" / "a", tmp_path / "y" / "a"], tmp_path / "new")


def test_data_summary_reports_the_relabelling(relabelled, capsys):
    from jaxho.cli import main

    out, *_ = relabelled
    assert main(["data-summary", str(out)]) == 0
    text = capsys.readouterr().out
    n = int(np.sum(Store.open(out).read("label") == REPLACED))
    assert f"relabel round {Surrogate.load().relabel_round + 1}" in text and f"replaced {n} of" in text


@pytest.mark.parametrize("labels, says, not_said", [
    ([REPLACED, REPLACED, KEPT_COST], ["median shift of the replaced UAV labels 0.125 m",
                                       "prediction to warm optimum, UAV median / p90 0.200 / 0.280 m"], []),
    ([REPLACED, KEPT_FAILED, NOT_A_SUCCESS], ["; shift of the replaced UAV label 0.100 m;",
                                              "prediction to warm optimum, UAV median / p90 0.150 / 0.190 m"], ["median shift"]),
    ([KEPT_FAILED, NOT_A_SUCCESS], ["(higher cost); prediction to warm optimum, UAV 0.100 m"], ["shift", "median"]),
    ([NOT_A_SUCCESS, NOT_A_SUCCESS], ["prediction to warm optimum, no warm solve to measure it by"], ["shift", "median"]),
])
def test_the_relabelling_line_gives_one_attempts_figure_alone_and_says_when_there_is_none(labels, says, not_said, tmp_path,
                                                                                          cfg, capsys):
    """A relabelled store made up here (no solves): attempt ``i``'s prediction ended ``0.1 (i + 1)`` m from its warm
    optimum and a replaced label moved ``0.05 (i + 2)`` m; data-summary's relabelling line, never nan."""
    import re

    from jaxho.cli import main
    from jaxho.relabel import EXTRA

    prov = {"kind": "relabel", "round": 1, "model": "default"}
    store = Store.open(tmp_path / "relabelled", cfg, 1, create=True, extra=EXTRA, attrs={"provenance": prov})
    recs = []
    for i, label in enumerate(labels):
        rec = {k: np.full(shape, np.nan) if k in ("start_distance", "warm_shift") else np.zeros(shape, dtype)
               for k, (shape, dtype) in store.spec.items()}
        rec.update(task_index=i, success=label != NOT_A_SUCCESS, label=label, dt=np.full(cfg.nlp.horizon, 0.1))
        if label != NOT_A_SUCCESS:
            rec["start_distance"] = np.array([0.1 * (i + 1), 0.0])
        if label in (REPLACED, KEPT_COST):
            rec["warm_shift"] = np.array([0.05 * (i + 2), 0.0])
        recs.append(rec)
    store.commit(recs)
    assert main(["data-summary", str(store.path)]) == 0
    line = capsys.readouterr().out.splitlines()[-1]
    assert line.startswith("relabel round 1 (model default)") and not re.search(r"\bnan\b", line), line
    assert all(s in line for s in says) and not any(s in line for s in not_said), line
