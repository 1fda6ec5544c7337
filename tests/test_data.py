import json
import subprocess
import sys

import numpy as np
import pytest
from killrun import frequent_commit_config, kill_mid_run_then_resume

from jaxho import reference as ref
from jaxho.data import Store, StoreError, generate, load, solve_attempt
from jaxho.tasks import sample_task

SEED, N = 3, 12


@pytest.fixture(scope="module")
def killed_and_resumed(tmp_path_factory):
    """Generate N missions with 2 workers, SIGKILL the process group mid-run, then resume."""
    tmp = tmp_path_factory.mktemp("gen")
    cfg_path, cfg = frequent_commit_config(tmp)
    out = tmp / "store"
    cmd = [sys.executable, "-m", "jaxho.cli", "generate", "--n", str(N), "--seed", str(SEED), "--workers", "2",
           "--out", str(out), "--config", str(cfg_path)]
    before, rerun = kill_mid_run_then_resume(cmd, out, wait=240)
    state = {"committed": before.committed, "successes": before.successes, "rerun_stderr": rerun.stderr}
    return out, cfg, cfg_path, state


def test_kill_mid_run_then_resume_gives_exactly_n_gap_free(killed_and_resumed):
    out, cfg, _, before = killed_and_resumed
    assert 0 < before["successes"] < N, "the kill should land mid-run"
    ds = load(out)
    assert ds.n_success == N
    np.testing.assert_array_equal(ds.task_index, np.arange(len(ds)))  # unique and gap-free
    assert ds.success[-1], "generation stops at the n-th success"
    for i in range(len(ds)):
        np.testing.assert_array_equal(ds.tasks[i], sample_task(SEED, i, cfg))
    assert ds.seed == SEED and ds.config.fingerprint() == cfg.fingerprint()
    assert np.all(np.isfinite(ds.lam_x)) and np.all(np.isfinite(ds.lam_g))  # duals for every attempt
    assert np.any(ds.lam_g != 0)


def test_the_rerun_after_a_kill_takes_the_dead_writers_lock_over_and_says_so(killed_and_resumed):
    out, _, _, before = killed_and_resumed
    said = [line for line in before["rerun_stderr"].replace("\r", "\n").splitlines() if "took over" in line]
    assert len(said) == 1 and said[0].startswith(f"took over the writer lock of {out}: its holder, pid "), said
    assert "ended without releasing it" in said[0]
    from jaxho.data.lock import WriterLock

    assert WriterLock(out).holder() is None  # and the rerun, ending normally, released it


def test_stored_trajectories_satisfy_the_dynamics(killed_and_resumed):
    out, cfg, _, _ = killed_and_resumed
    ds = load(out)
    import jaxho

    ua, ug = jaxho.discrete_steps(cfg)
    ok = ds.success.astype(bool)
    da = jaxho.batch_defects(ua)(ds.x_uav[ok], ds.u_uav[ok], ds.dt[ok])
    dg = jaxho.batch_defects(ug)(ds.x_ugv[ok], ds.u_ugv[ok], ds.dt[ok])
    assert float(np.abs(da).max()) < 1e-6 and float(np.abs(dg).max()) < 1e-6
    i = int(np.flatnonzero(ok)[-1])  # and the independent implementation agrees
    for k in range(cfg.nlp.horizon):
        assert np.abs(ref.uav_rk2_np(ds.x_uav[i, k], ds.u_uav[i, k], ds.dt[i, k], cfg) - ds.x_uav[i, k + 1]).max() < 1e-6


def test_resumed_attempts_equal_fresh_solves(killed_and_resumed):
    out, cfg, _, before = killed_and_resumed
    ds = load(out)
    for i in (0, len(ds) - 1):  # one from before the kill, one after
        rec = solve_attempt(cfg.to_dict(), SEED, i)
        assert rec["iterations"] == ds.iterations[i] and rec["success"] == ds.success[i]
        np.testing.assert_allclose(rec["x_uav"], ds.x_uav[i], atol=1e-9)


def test_rerun_on_a_complete_store_is_a_no_op_and_mismatches_are_refused(killed_and_resumed):
    out, cfg, cfg_path, _ = killed_and_resumed
    n_before = len(load(out))
    generate(out, cfg, n=N, seed=SEED, workers=1, progress=False)
    assert len(load(out)) == n_before
    with pytest.raises(StoreError, match="seed 3, not 4"):
        generate(out, cfg, n=N, seed=4, progress=False)
    with pytest.raises(StoreError, match=r"nlp\.delta_c"):
        generate(out, cfg.replace(nlp={"delta_c": 0.0}), n=N, seed=SEED, progress=False)
    r = subprocess.run([sys.executable, "-m", "jaxho.cli", "generate", "--n", str(N), "--seed", "9", "--out", str(out),
                        "--config", str(cfg_path)], capture_output=True, text=True)
    assert r.returncode == 2 and "seed" in r.stderr


def test_split_is_deterministic_disjoint_and_covers_the_successes(killed_and_resumed):
    out, *_ = killed_and_resumed
    a, b = load(out).split(), load(out).split()
    for k in a:
        np.testing.assert_array_equal(a[k], b[k])
    allidx = np.concatenate([a["train"], a["val"], a["test"]])
    assert len(np.unique(allidx)) == len(allidx) == N
    ds = load(out)
    assert np.all(ds.success[allidx])
    assert len(a["train"]) == round(0.8 * N) and len(a["val"]) == round(0.1 * N)


def test_dask_cluster_gives_the_same_tasks_as_the_local_pool(killed_and_resumed, tmp_path):
    from distributed import Client, LocalCluster

    out, cfg, _, _ = killed_and_resumed
    local = load(out)
    with LocalCluster(n_workers=2, threads_per_worker=1, processes=True, dashboard_address=None) as cluster, \
            Client(cluster) as client:
        store = generate(tmp_path / "dask", cfg, n=3, seed=SEED, scheduler=client, progress=False)
    ds = load(store.path)
    m = len(ds)
    np.testing.assert_array_equal(ds.tasks, local.tasks[:m])
    np.testing.assert_array_equal(ds.iterations, local.iterations[:m])
    np.testing.assert_array_equal(ds.success, local.success[:m])


def test_missing_and_damaged_stores_are_clear_errors(tmp_path, killed_and_resumed, cfg):
    with pytest.raises(StoreError, match="no expert store"):
        load(tmp_path / "nothing")
    (tmp_path / "other").mkdir()
    (tmp_path / "other" / "notes.txt").write_text("mine")
    with pytest.raises(StoreError, match="not an expert store"):
        generate(tmp_path / "other", cfg, n=1, seed=0, progress=False)
    import shutil

    out, *_ = killed_and_resumed
    bad = tmp_path / "bad"
    shutil.copytree(out, bad)
    (bad / "zarr.json").write_text("{ not json")
    with pytest.raises(StoreError, match="cannot read"):
        load(bad)
    meta = json.loads((out / "zarr.json").read_text())
    meta["attributes"] = {}
    (bad / "zarr.json").write_text(json.dumps(meta))
    with pytest.raises(StoreError, match="not a complete"):
        load(bad)
    shutil.rmtree(bad)
    shutil.copytree(out, bad)
    shutil.rmtree(bad / "lam_g")
    with pytest.raises(StoreError, match="lam_g"):
        load(bad)


def test_stores_of_one_problem_read_as_one_dataset_each_keeping_its_split(killed_and_resumed, small_store, cfg, tmp_path):
    out, *_ = killed_and_resumed
    a, b = load(out), load(small_store)
    ab = load([out, small_store])
    assert len(ab) == len(a) + len(b) and [s for _, s, _ in ab.parts] == [SEED, b.seed]
    np.testing.assert_array_equal(ab.tasks, np.concatenate([a.tasks, b.tasks]))
    np.testing.assert_array_equal(ab.lam_g, np.concatenate([a.lam_g, b.lam_g]))
    sa, sb, sab = a.split(), b.split(), ab.split()
    for k in sab:  # each store keeps its own split: its test missions never move into training
        np.testing.assert_array_equal(sab[k], np.concatenate([sa[k], sb[k] + len(a)]))
    assert ab.fingerprint() not in (a.fingerprint(), b.fingerprint())
    assert load([out]).fingerprint() == a.fingerprint()
    with pytest.raises(StoreError, match="same tasks"):
        load([out, out])
    other = Store.open(tmp_path / "other", cfg=cfg.replace(nlp={"w_time": 5.0}), seed=99, create=True)
    with pytest.raises(StoreError, match="different problems.*w_time"):
        load([small_store, other.path])
    resplit = Store.open(tmp_path / "resplit", cfg=cfg.replace(data={"split_seed": cfg.data.split_seed + 1}), seed=98,
                         create=True)
    with pytest.raises(StoreError, match="split differently"):
        load([small_store, resplit.path])
    with pytest.raises(ValueError, match="no expert store"):
        load([])


def test_data_summary_cli(killed_and_resumed, tmp_path, capsys):
    from jaxho.cli import main

    out, *_ = killed_and_resumed
    png = tmp_path / "s.png"
    assert main(["data-summary", str(out), "--plot", str(png)]) == 0
    text = capsys.readouterr().out
    assert f"successes:    {N}" in text and "handover index" in text and "split:" in text
    assert png.stat().st_size > 5000


def test_a_commit_writes_both_counters_in_one_metadata_write(tmp_path, cfg, monkeypatch):
    """A kill between two writes of the group's metadata must not leave ``committed`` and ``successes`` apart."""
    import zarr

    rec = solve_attempt(cfg.to_dict(), SEED, 0)
    store = Store.open(tmp_path / "s", cfg, SEED, create=True)
    writes = []
    real = zarr.Group.update_attributes

    def counted(self, new):
        writes.append(dict(new))
        return real(self, new)

    monkeypatch.setattr(zarr.Group, "update_attributes", counted)
    monkeypatch.setattr(zarr.core.attributes.Attributes, "__setitem__",
                        lambda *a: pytest.fail("a counter was written on its own"))
    store.commit([rec])
    assert writes == [{"committed": 1, "successes": int(rec["success"])}]
    again = Store.open(tmp_path / "s")
    assert (again.committed, again.successes) == (1, int(rec["success"]))


def _made_up_store(path, cfg, successes: int, attempts: int):
    """A store of ``attempts`` made-up attempts (no solves), the first ``successes`` of them successes: attempt
    ``i`` took ``10 + i`` iterations and ``0.5 + i`` s, its mission 40 steps of 0.1 s."""
    store = Store.open(path, cfg, 1, create=True)
    recs = []
    for i in range(attempts):
        rec = {k: np.zeros(shape, dtype) for k, (shape, dtype) in store.spec.items()}
        rec.update(task_index=i, success=i < successes, status=0 if i < successes else 2, iterations=10 + i,
                   solve_time=0.5 + i, dt=np.full(cfg.nlp.horizon, 0.1), handover_index=7)
        recs.append(rec)
    store.commit(recs)
    return path


@pytest.mark.parametrize("successes, expect", [
    (3, ["iterations    mean 11.000  min 10.000  q25 10.500  median 11.000  q75 11.500  max 12.000",
         "mission time  mean 4.000 s"]),  # as before
    (1, ["iterations    10.000", "solve time s  0.500", "mission time  4.000 s"]),
    (0, ["iterations    none (no successes)", "solve time s  none (no successes)"]),
])
def test_the_data_summary_of_one_success_is_its_figures_and_of_none_says_so(successes, expect, tmp_path, cfg, capsys):
    import re

    from jaxho.cli import main

    path = _made_up_store(tmp_path / "store", cfg, successes, attempts=4)
    assert main(["data-summary", str(path)]) == 0
    lines = capsys.readouterr().out.splitlines()
    for start in expect:
        assert any(ln == start or ln.startswith(start + ";") for ln in lines), (start, lines)
    text = "\n".join(lines)
    assert not re.search(r"\b(nan|inf)\b", text.lower()), text
    if successes < 2:
        assert "median" not in text and "q25" not in text
