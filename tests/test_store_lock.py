"""One writer per store (issue 35): atomic creation under a race, the writer lock (refused, waited for, taken
over from a dead holder), and readers that see a committed prefix while a writer runs. Real processes."""

import json
import os
import socket
import subprocess
import sys
import threading
import time
from pathlib import Path

import numpy as np
import pytest
from killrun import frequent_commit_config

from jaxho.data import Store, StoreError, load
from jaxho.data.lock import LOCK_NAME, StoreLockedError, WriterLock
from jaxho.tasks import sample_task

#: each process opens (creating) the stores argv[2:] at the wall-clock times it is given, and says how it went
RACE = r"""
import json, sys, time
from jaxho.config import load_config
from jaxho.data import Store, StoreError
cfg = load_config()
seed, plan = int(sys.argv[1]), json.loads(sys.argv[2])
for path, t in plan:
    time.sleep(max(0.0, t - time.time()))
    try:
        s = Store.open(path, cfg, seed, create=True)
        print(json.dumps(["ok", path, s.seed]))
    except StoreError as e:
        print(json.dumps(["refused", path, str(e)]))
"""


def test_many_processes_creating_one_store_at_once_leave_one_store_and_name_the_seed(tmp_path):
    """Four processes create each of three new stores at the same instant, with two seeds: every store is whole, no
    temporary directory stays, and those of the other seed are refused by name (no traceback)."""
    start = time.time() + 6.0  # after every process has imported jaxho
    paths = [str(tmp_path / f"store{k}") for k in range(3)]
    plan = json.dumps([[p, start + 0.7 * k] for k, p in enumerate(paths)])
    procs = [subprocess.Popen([sys.executable, "-c", RACE, str(seed), plan], stdout=subprocess.PIPE,
                              stderr=subprocess.PIPE, text=True) for seed in (1, 1, 2, 2)]
    outs = [p.communicate(timeout=120) for p in procs]
    for p, (_, err) in zip(procs, outs):
        assert p.returncode == 0 and "Traceback" not in err, err[-2000:]
    results = [json.loads(line) for out, _ in outs for line in out.splitlines()]
    assert len(results) == 12
    assert sorted(os.listdir(tmp_path)) == ["store0", "store1", "store2"]  # no .storeK.creating-PID left
    for path in paths:
        seed = Store.open(path).seed
        for kind, _, what in (r for r in results if r[1] == path):
            if kind == "ok":
                assert what == seed
            else:
                assert f"made with seed {seed}, not {3 - seed}" in what, what


HOLD = r"""
import sys, time
from jaxho.data.lock import WriterLock
lock = WriterLock(sys.argv[1], command="the test's holder").acquire()
print("held", flush=True)
time.sleep(600)
"""


def _holder(path: Path) -> subprocess.Popen:
    proc = subprocess.Popen([sys.executable, "-c", HOLD, str(path)], stdout=subprocess.PIPE, text=True)
    assert proc.stdout.readline().strip() == "held"
    return proc


def test_a_second_writer_is_refused_naming_the_holder_waits_with_wait_and_takes_over_a_dead_ones_lock(tmp_path, cfg):
    store = Store.open(tmp_path / "s", cfg, 0, create=True)
    holder = _holder(store.path)
    try:
        with pytest.raises(StoreLockedError, match=rf"being written by pid {holder.pid} on {socket.gethostname()} "
                                                   r"\(the test's holder\).*--wait"):
            WriterLock(store.path).acquire()
        assert WriterLock(store.path).holder()["pid"] == holder.pid
    finally:
        holder.kill()  # as kill -9: the lock is released by the OS, its record stays
        holder.wait()
    said = []
    lock = WriterLock(store.path, command="the next").acquire(say=said.append)
    assert lock.took_over["pid"] == holder.pid
    assert len(said) == 1 and f"pid {holder.pid}" in said[0] and "took over" in said[0]
    lock.release()
    assert WriterLock(store.path).holder() is None  # a clean release leaves no record
    again = []
    with WriterLock(store.path).acquire(say=again.append):  # nobody to take over from
        pass
    assert again == []

    holder = _holder(store.path)  # --wait: blocks until the holder ends, then goes on
    said = []
    try:
        t = time.monotonic()
        threading.Timer(2.0, holder.kill).start()
        with WriterLock(store.path).acquire(wait=True, say=said.append) as lock:
            assert lock.held and time.monotonic() - t > 1.0
    finally:
        holder.wait()
    assert said[0].startswith(f"waiting for the writer of {store.path}: pid {holder.pid}")
    assert (store.path / LOCK_NAME).is_file() and Store.open(store.path).committed == 0  # the lock is no array


def _generate(out: Path, cfg_path: Path, n: int, seed: int, *extra: str) -> list[str]:
    return [sys.executable, "-m", "jaxho.cli", "generate", "--n", str(n), "--seed", str(seed), "--workers", "1",
            "--out", str(out), "--config", str(cfg_path), *extra]


def _one_line_refusal(run: subprocess.CompletedProcess, needle: str) -> None:
    assert run.returncode == 2, run.stderr[-2000:]
    lines = [line for line in run.stderr.replace("\r", "\n").splitlines() if line.startswith("jaxho generate:")]
    assert len(lines) == 1 and needle in lines[0] and "Traceback" not in run.stderr, run.stderr[-2000:]


def _check_store(out: Path, cfg, seed: int, n: int) -> None:
    ds = load(out)
    assert ds.n_success == n and ds.seed == seed and ds.success[-1]
    np.testing.assert_array_equal(ds.task_index, np.arange(len(ds)))
    for i in range(len(ds)):
        np.testing.assert_array_equal(ds.tasks[i], sample_task(seed, i, cfg))


@pytest.mark.slow
@pytest.mark.parametrize("seeds", [(5, 5), (5, 6)], ids=["same seed", "another seed"])
def test_two_generate_runs_creating_one_store_leave_one_correct_store_and_one_refusal(tmp_path, seeds):
    cfg_path, cfg = frequent_commit_config(tmp_path)
    out = tmp_path / "data" / "store"
    procs = [subprocess.Popen(_generate(out, cfg_path, 2, s), stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
             for s in seeds]
    runs = [subprocess.CompletedProcess(p.args, p.wait(timeout=600), *p.communicate()) for p in procs]
    done = [r for r in runs if r.returncode == 0]
    assert len(done) == 1, [r.stderr[-1500:] for r in runs]
    refused = next(r for r in runs if r.returncode != 0)
    winner = seeds[runs.index(done[0])]
    _one_line_refusal(refused, "being written by pid" if seeds[0] == seeds[1] else "")
    if seeds[0] != seeds[1] and "being written" not in refused.stderr:  # it lost the race to create: refused by the seed
        assert f"made with seed {winner}" in refused.stderr
    assert os.listdir(out.parent) == ["store"]
    _check_store(out, cfg, winner, 2)


@pytest.mark.slow
def test_on_an_existing_store_a_second_writer_is_refused_or_waits_and_readers_see_whole_commits(tmp_path):
    cfg_path, cfg = frequent_commit_config(tmp_path)
    out = tmp_path / "store"
    # the first writer makes 9 missions: long enough that both others (each a few seconds of start-up, started
    # together once it has committed) meet it still holding the lock, even on a fast machine
    first = subprocess.Popen(_generate(out, cfg_path, 9, 7), stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    seen = []
    try:
        while not (out / "zarr.json").is_file() or Store.open(out).committed < 1:
            assert first.poll() is None, first.communicate()[1][-2000:]
            time.sleep(0.2)
        waiting = subprocess.Popen(_generate(out, cfg_path, 10, 7, "--wait"), stdout=subprocess.PIPE,
                                   stderr=subprocess.PIPE, text=True)
        refused = subprocess.run(_generate(out, cfg_path, 9, 7), capture_output=True, text=True, timeout=300)
        _one_line_refusal(refused, f"being written by pid {first.pid}")
        assert first.poll() is None, "the first writer ended before the others met its lock: make it longer"
        while first.poll() is None:  # a reader while the writer commits: every read is a whole committed prefix
            st = Store.open(out)
            n, ok, tasks = st.committed, st.read("success"), st.read("task")
            seen.append(n)
            assert len(ok) == n and int(ok.sum()) == st.successes  # the counters and the arrays agree
            np.testing.assert_array_equal(st.read("task_index"), np.arange(n))
            for i in range(n):
                np.testing.assert_array_equal(tasks[i], sample_task(7, i, cfg))
            assert np.all(st.read("iterations")[ok.astype(bool)] > 0)
            assert len(load(out)) >= n
        assert first.returncode == 0, first.communicate()[1][-2000:]
        out_w, err_w = waiting.communicate(timeout=600)
    finally:
        for p in (first,):
            if p.poll() is None:
                p.kill()
    assert waiting.returncode == 0, err_w[-2000:]
    assert f"waiting for the writer of {out}: pid {first.pid}" in err_w and "took over" not in err_w
    assert len(set(seen)) >= 2, seen  # the reader did see the store grow
    _check_store(out, cfg, 7, 10)
    assert WriterLock(out).holder() is None


def test_readers_open_a_store_without_the_lock(tmp_path, cfg):
    store = Store.open(tmp_path / "s", cfg, 0, create=True)
    with WriterLock(store.path).acquire():
        assert len(load(store.path)) == 0 and Store.open(store.path).committed == 0
    with pytest.raises(StoreError, match="cannot open the writer lock"):
        WriterLock(tmp_path / "absent").acquire()
