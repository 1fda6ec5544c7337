"""Ctrl-C and SIGTERM (issue 35): a real run signalled mid-way stops its workers, keeps what it committed, says so in
one line without a traceback (exit 130 for SIGINT, 143 for SIGTERM), leaves no process behind, and resumes to what an
uninterrupted run makes."""

import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import psutil
import pytest
from killrun import frequent_commit_config

from jaxho.data import Store, generate

pytestmark = pytest.mark.slow

#: the arrays that hold timings: equal runs differ only in them
TIMINGS = {"solve_time", "warm_solve_time"}


def signal_mid_run(cmd: list[str], ready, sig: int, group: bool = True, wait: float = 400):
    """Start ``cmd`` in its own session, send ``sig`` once ``ready(proc)`` (to the whole process group, as a terminal's
    Ctrl-C is, or to the main process alone, as ``kill PID``), and wait for it. Returns the completed process and
    every process the run had started by then (its descendants)."""
    proc = subprocess.Popen(cmd, start_new_session=True, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    deadline = time.time() + wait
    while not ready(proc):
        assert proc.poll() is None, f"the run ended before it was signalled:\n{proc.communicate()[1][-3000:]}"
        assert time.time() < deadline, "the run never got ready"
        time.sleep(0.05)
    children = [c for c in psutil.Process(proc.pid).children(recursive=True) if _name(c)]
    (os.killpg(proc.pid, sig) if group else proc.send_signal(sig))
    out, err = proc.communicate(timeout=120)
    return subprocess.CompletedProcess(cmd, proc.returncode, out, err), children


def assert_stopped(run, command: str, sig: int, children) -> str:
    """The run ended with exit status 128 + ``sig``, one line ``jaxho COMMAND: stopped by ...`` and no traceback, and
    none of its processes is left; returns that line."""
    err = run.stderr.replace("\r", "\n")
    assert run.returncode == 128 + sig, err[-3000:]
    assert "Traceback" not in err and "KeyboardInterrupt" not in err, err[-3000:]
    # the line may follow a progress bar's last redraw on the same terminal line (no newline after it)
    head = f"jaxho {command}:"
    lines = [line[line.index(head):] for line in err.splitlines() if head in line]
    assert len(lines) == 1 and "stopped by" in lines[0], err[-3000:]
    deadline = time.time() + 15  # a worker's end is reported a moment after its owner's
    while any(_alive(c) for c in children) and time.time() < deadline:
        time.sleep(0.1)
    assert not [c.pid for c in children if _alive(c)], "processes left running"
    return lines[0]


def _name(p: psutil.Process) -> str | None:
    """The process's name, read now and kept (``psutil`` reads it again on every call, which fails once it has ended)."""
    try:
        p.saved_name = p.name()
    except psutil.NoSuchProcess:
        return None
    return p.saved_name


def _alive(p: psutil.Process) -> bool:
    try:
        return p.is_running() and p.status() != psutil.STATUS_ZOMBIE
    except psutil.NoSuchProcess:
        return False


def assert_same_store(a: Path, b: Path) -> None:
    """Every array of the two stores equal, the timings aside."""
    sa, sb = Store.open(a), Store.open(b)
    assert (sa.committed, sa.successes) == (sb.committed, sb.successes)
    assert set(sa.spec) == set(sb.spec)
    for name in sorted(set(sa.spec) - TIMINGS):
        np.testing.assert_array_equal(sa.read(name), sb.read(name), err_msg=name)


def _committed(out: Path) -> int:
    try:
        return Store.open(out).committed
    except Exception:  # not created yet
        return 0


SEED, N = 4, 6


def test_ctrl_c_during_generate_keeps_the_commits_and_resumes_to_the_uninterrupted_store(tmp_path):
    cfg_path, cfg = frequent_commit_config(tmp_path)
    ref = generate(tmp_path / "straight", cfg, n=N, seed=SEED, workers=2, progress=False)
    out = tmp_path / "store"
    cmd = [sys.executable, "-m", "jaxho.cli", "generate", "--n", str(N), "--seed", str(SEED), "--workers", "2",
           "--out", str(out), "--config", str(cfg_path)]
    run, children = signal_mid_run(cmd, lambda _: _committed(out) >= 2, signal.SIGINT)
    line = assert_stopped(run, "generate", signal.SIGINT, children)
    kept = Store.open(out)
    assert len([c for c in children if "python" in c.saved_name]) >= 2  # the workers were there, and are gone
    assert 2 <= kept.committed < ref.committed, "the signal should land mid-run"
    assert line == (f"jaxho generate: stopped by Ctrl-C (SIGINT); {out} keeps its {kept.committed} committed attempts "
                    f"({kept.successes} successes); rerun the same command to resume")
    again = subprocess.run(cmd, capture_output=True, text=True, timeout=600)
    assert again.returncode == 0, again.stderr[-2000:]
    assert "took over" not in again.stderr  # a clean stop released the lock
    assert_same_store(out, ref.path)


def _tiny_config(tmp: Path, epochs: int) -> Path:
    path = tmp / "tiny.toml"
    path.write_text(f"[surrogate]\nhidden = 16\nencoder_hidden = 16\n[training]\nepochs = {epochs}\nbatch_size = 8\n")
    return path


def _epochs_saved(run: Path, robot: str) -> int:
    return len([p for p in (run / f"ckpt-{robot}").glob("*") if p.name.isdigit()])


def test_ctrl_c_during_train_keeps_the_checkpoints_and_resumes_to_the_uninterrupted_run(small_store, tiny_cfg, tmp_path):
    from jaxho.surrogate.train import train

    epochs = 12
    straight = train(small_store, tmp_path / "straight", cfg=tiny_cfg.replace(training={"epochs": epochs}), progress=False)
    out = tmp_path / "run"
    cmd = [sys.executable, "-m", "jaxho.cli", "train", "--data", str(small_store), "--out", str(out),
           "--config", str(_tiny_config(tmp_path, epochs))]
    run, children = signal_mid_run(cmd, lambda _: _epochs_saved(out, "uav") >= 1, signal.SIGINT)
    line = assert_stopped(run, "train", signal.SIGINT, children)
    assert f"{out} keeps the checkpoints of uav epoch" in line and line.endswith("rerun the same command to resume")
    assert not (out / "model").exists()
    again = subprocess.run(cmd, capture_output=True, text=True, timeout=600)
    assert again.returncode == 0, again.stderr[-2000:]
    from jaxho.surrogate.checkpoint import TrainingCheckpoints

    for robot in ("uav", "ugv"):
        ck = TrainingCheckpoints(out / f"ckpt-{robot}")
        history = ck.restore(ck.latest())[1]["history"]
        ck.close()
        assert [h["epoch"] for h in history] == list(range(1, epochs + 1))
        for mine, theirs in zip(history, straight["history"][robot]):
            assert mine["train"] == pytest.approx(theirs["train"], rel=1e-6)
            assert mine["val"] == pytest.approx(theirs["val"], rel=1e-6)


def test_ctrl_c_during_a_benchmark_with_workers_ends_them_and_writes_nothing(tmp_path):
    out = tmp_path / "res"
    cmd = [sys.executable, "-m", "jaxho.cli", "benchmark", "--scenes", "--n", "4", "--workers", "2", "--model", "default",
           "--out", str(out)]
    since = []

    def ready(proc):  # both workers started, and solving for a few seconds
        kids = [c for c in psutil.Process(proc.pid).children(recursive=True) if "python" in (_name(c) or "")]
        if len(kids) < 3:  # two workers and multiprocessing's resource tracker
            return False
        since.append(time.time())
        return time.time() - since[0] > 8.0

    run, children = signal_mid_run(cmd, ready, signal.SIGINT)
    line = assert_stopped(run, "benchmark", signal.SIGINT, children)
    assert len([c for c in children if "python" in c.saved_name]) >= 3
    assert line.endswith("nothing was written (the tables are written once every solve is done); rerun the command")
    assert not out.exists() or not list(out.iterdir())


@pytest.mark.parametrize("tty", [True, False])
def test_on_a_terminal_the_stop_line_starts_a_line_of_its_own(monkeypatch, tmp_path, tty):
    """A progress bar (or a worker's) leaves its line unfinished, and a terminal echoes ^C after it: on a terminal
    the stop line ends that line first; in a log or a pipe it is the line alone."""
    import io

    from jaxho import cli

    class Err(io.StringIO):
        def isatty(self):
            return tty

    def interrupted(args):
        sys.stderr.write("expert missions:  40%|####      | 2/5")  # a bar's last redraw, no newline
        raise KeyboardInterrupt

    err = Err()
    monkeypatch.setattr(cli, "cmd_generate", interrupted)
    monkeypatch.setattr(sys, "stderr", err)
    assert cli.main(["generate", "--n", "5", "--out", str(tmp_path / "s")]) == 130
    text = err.getvalue()
    bar = "expert missions:  40%|####      | 2/5"
    line = f"jaxho generate: stopped by Ctrl-C (SIGINT); nothing was stored in {tmp_path / 's'}; rerun the command\n"
    assert text == bar + ("\n" if tty else "") + line
