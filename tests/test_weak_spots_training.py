"""Training resumed where it matters (issue 37): across learning-rate reductions of the plateau schedule, after a
real process was SIGKILLed in the middle of an Orbax save, and refusing damaged checkpoints and models by name."""

import json
import os
import shutil
import signal
import subprocess
import sys
import time
from pathlib import Path

import jax
import numpy as np
import pytest

from jaxho.surrogate import CheckpointError, Surrogate, train
from jaxho.surrogate.checkpoint import TrainingCheckpoints, load_model

#: a schedule that halves the step after each epoch without a 50 % improvement: 4 epochs see 2-3 reductions
PLATEAU = {"epochs": 4, "plateau_patience": 1, "plateau_rtol": 0.5, "plateau_factor": 0.5}


@pytest.fixture(scope="module")
def plateau_cfg(tiny_cfg):
    return tiny_cfg.replace(training=PLATEAU)


@pytest.fixture(scope="module")
def straight(small_store, plateau_cfg, tmp_path_factory):
    """The uninterrupted 4-epoch run."""
    out = tmp_path_factory.mktemp("straight") / "run"
    res = train(small_store, out, cfg=plateau_cfg, progress=False)
    assert res["finished"]
    return out, res


def _leaves(tree):
    return [np.asarray(a) for a in jax.tree.leaves(tree)]


def _same_run(out, res, want_out, want):
    """Same history (losses, P_tf, lr scale), the same exported (best) weights and the same last-epoch state as
    the uninterrupted run. Measured: identical to the last bit (one process or several, CPU)."""
    def untimed(history):
        return [{k: v for k, v in h.items() if k != "time"} for h in history]

    assert set(res["history"]) == {"uav", "ugv"}
    for r in ("uav", "ugv"):
        assert untimed(res["history"][r]) == untimed(want["history"][r]), r
    assert res["exported_epoch"] == want["exported_epoch"]
    a, _ = load_model(out / "model")
    b, _ = load_model(want_out / "model")
    for r in ("uav", "ugv"):
        assert all(np.array_equal(x, y) for x, y in zip(_leaves(a[r]), _leaves(b[r]), strict=True)), r
        ca, cb = TrainingCheckpoints(out / f"ckpt-{r}"), TrainingCheckpoints(want_out / f"ckpt-{r}")
        try:
            assert ca.latest() == cb.latest() == PLATEAU["epochs"]
            sa, sb = ca.restore(ca.latest())[0], cb.restore(cb.latest())[0]
            assert all(np.array_equal(x, y) for x, y in zip(_leaves(sa), _leaves(sb), strict=True)), r
        finally:
            ca.close(), cb.close()


def test_the_plateau_schedule_reduces_the_step_within_the_run(straight):
    """The premise of the resume tests below: the run is longer than the patience, the step is reduced by the end
    of epoch 2 (where the runs below are cut) and again after it."""
    _, res = straight
    for r in ("uav", "ugv"):
        scale = [h["lr_scale"] for h in res["history"][r]]
        assert scale[1] < 1.0 and scale[-1] < scale[1], scale


def test_a_run_stopped_mid_plateau_resumes_to_the_uninterrupted_weights(small_store, plateau_cfg, straight, tmp_path):
    """Stopped after 2 epochs (the step already reduced, the best loss so far held by the schedule), resumed to 4:
    the same run."""
    out = tmp_path / "run"
    first = train(small_store, out, cfg=plateau_cfg, progress=False, stop_after=2)
    assert not first["finished"] and first["history"]["uav"][-1]["lr_scale"] < 1.0
    res = train(small_store, out, cfg=plateau_cfg, progress=False)
    assert res["finished"]
    _same_run(out, res, *straight)


#: run in a child process: trains, and blocks forever inside the Orbax finalize (the rename that commits a save)
#: of the checkpoint whose final path ends in argv[4], after writing argv[5]; the parent SIGKILLs it there
CHILD = r"""
import json, sys, time
from pathlib import Path
import orbax.checkpoint._src.path.atomicity as atomicity
from jaxho.config import config_from_stored
from jaxho.surrogate import train

store, out, cfg_file, target, marker = sys.argv[1:6]
for cls in (atomicity.AtomicRenameTemporaryPath, atomicity.CommitFileTemporaryPath):
    real = cls.finalize

    async def finalize(self, *a, real=real, **kw):
        final = Path(str(self.get_final()))
        if final.parts[-2:] == tuple(target.split("/")):
            Path(marker).write_text(str(self.get()))
            while True:
                time.sleep(1)
        return await real(self, *a, **kw)

    cls.finalize = finalize
train(store, out, cfg=config_from_stored(json.loads(Path(cfg_file).read_text())), progress=False)
"""


def _kill_during_save(small_store, out, cfg_file, target, tmp_path):
    """Run the training in a child killed (SIGKILL, its whole process group) while Orbax commits ``target``
    (``ckpt-uav/3``, say); the temporary directory it left, which must exist."""
    marker = tmp_path / f"marker-{target.replace('/', '-')}"
    proc = subprocess.Popen([sys.executable, "-c", CHILD, str(small_store), str(out), str(cfg_file), target, str(marker)],
                            start_new_session=True, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE)
    while not marker.exists() and proc.poll() is None:  # it blocks in the save (or ends, never reaching it)
        time.sleep(0.1)
    os.killpg(proc.pid, signal.SIGKILL)
    _, err = proc.communicate()
    assert marker.exists(), f"the child never reached the save of {target}: {err.decode()[-3000:]}"
    tmp = Path(marker.read_text())
    assert tmp.is_dir() and tmp != out / target and not (out / target).exists()  # killed before the commit
    return tmp


def test_a_run_killed_during_orbax_saves_resumes_to_the_uninterrupted_weights(small_store, plateau_cfg, straight, tmp_path):
    """A real training process SIGKILLed inside Orbax's commit of a save (epoch 3's full state, the step reduced by
    then, after epoch 3's best weights were kept), resumed by a new call: the uncommitted directory is ignored,
    epoch 3 is repeated from epoch 2's state, and the run ends with the uninterrupted run's history, exported
    weights and last state, bit for bit."""
    out = tmp_path / "run"
    cfg_file = tmp_path / "cfg.json"
    cfg_file.write_text(json.dumps(plateau_cfg.to_dict()))
    tmp = _kill_during_save(small_store, out, cfg_file, "ckpt-uav/3", tmp_path)
    ck = TrainingCheckpoints(out / "ckpt-uav")
    try:
        assert ck.latest() == 2  # what the kill left: epoch 2's state, epoch 3's in a directory never committed
    finally:
        ck.close()
    assert tmp.parent == out / "ckpt-uav" and not (out / "ckpt-ugv").exists()
    res = train(small_store, out, cfg=plateau_cfg, progress=False)
    assert res["finished"]
    _same_run(out, res, *straight)


# ------------------------------------------------------------------ damaged checkpoints and models

def test_damaged_training_checkpoints_are_refused_by_name(small_store, plateau_cfg, tmp_path):
    """A run's last checkpoint with its arrays gone, or its metadata of another format: the resume names it."""
    out = tmp_path / "run"
    train(small_store, out, cfg=plateau_cfg, progress=False, stop_after=1, robots=["uav"])
    meta = out / "ckpt-uav" / "1" / "meta" / "metadata"
    kept = json.loads(meta.read_text())
    meta.write_text(json.dumps({**kept, "format": "someone-else/1"}))
    with pytest.raises(CheckpointError, match=r"ckpt-uav/1 is not a jaxho training checkpoint"):
        train(small_store, out, cfg=plateau_cfg, progress=False, robots=["uav"])
    meta.write_text(json.dumps(kept))
    for f in [f for f in (out / "ckpt-uav" / "1" / "state").rglob("*") if f.is_file()]:  # the arrays and their index
        f.unlink()
    with pytest.raises(CheckpointError, match=r"training checkpoint .*ckpt-uav/1 \(epoch 1\) is damaged: .*no other epoch is kept here"):
        train(small_store, out, cfg=plateau_cfg, progress=False, robots=["uav"])


def test_damaged_or_foreign_model_directories_are_refused_by_name(tiny_cfg, tmp_path):
    from test_surrogate import _export_tiny

    _export_tiny(tmp_path / "m", tiny_cfg)
    meta = json.loads((tmp_path / "m" / "meta.json").read_text())

    def variant(name, change=None, weights=None):
        d = tmp_path / name
        shutil.copytree(tmp_path / "m", d)
        if change is not None:
            (d / "meta.json").write_text(json.dumps(change(dict(meta))))
        if weights is not None:
            weights(d / "weights")
        return d

    with pytest.raises(CheckpointError, match=r"is not a jaxho surrogate model \(format 'other/2'\)"):
        Surrogate.load(variant("format", lambda m: {**m, "format": "other/2"}))
    with pytest.raises(CheckpointError, match=r"meta.json is incomplete or malformed: 'norm_tau'"):
        Surrogate.load(variant("nostats", lambda m: {k: v for k, v in m.items() if k != "norm_tau"}))
    with pytest.raises(CheckpointError, match=r"normalisation statistics have shapes \(3,\)"):
        Surrogate.load(variant("short", lambda m: {**m, "norm_tau": {"mean": [0.0] * 3, "std": [1.0] * 3}}))

    def wipe(w):  # the directory is there, its arrays and their index are not
        for f in [f for f in w.rglob("*") if f.is_file()]:
            f.unlink()

    with pytest.raises(CheckpointError, match=r"cannot read the weights in .*unreadable/weights"):
        Surrogate.load(variant("unreadable", weights=wipe))


def test_weights_that_do_not_fit_the_model_are_refused_naming_the_paths(tiny_cfg):
    from jaxho.surrogate.checkpoint import assign, pure
    from jaxho.surrogate.model import build_models

    model = build_models(tiny_cfg, 0)["uav"]
    weights = pure(model)
    extra = {**weights, "stray": {"kernel": np.zeros(3)}}
    with pytest.raises(CheckpointError, match=r"uav weights: checkpoint does not fit the model \(missing \[\], unexpected \['stray/kernel'\]\)"):
        assign(model, extra, "uav weights")
    missing = dict(weights)
    gone = sorted(missing)[0]
    missing.pop(gone)
    with pytest.raises(CheckpointError, match=rf"checkpoint does not fit the model \(missing \['{gone}"):
        assign(model, missing, "uav weights")


@pytest.mark.slow
def test_a_run_finished_early_exports_its_best_so_far_and_can_still_go_on(small_store, plateau_cfg, straight, tmp_path):
    """``finish``: a run stopped on purpose at epoch 2 of 4 exports the best of its 2 epochs (the uninterrupted run's
    numbers: the runs are deterministic), trains nothing, and taken on to 4 afterwards is the uninterrupted run."""
    want_out, want = straight
    out = tmp_path / "run"
    with pytest.raises(CheckpointError, match="holds no finished epoch: there is no run to finish"):
        train(small_store, out, cfg=plateau_cfg, progress=False, finish=True)
    assert not train(small_store, out, cfg=plateau_cfg, progress=False, stop_after=2)["finished"]
    res = train(small_store, out, cfg=plateau_cfg, progress=False, finish=True)
    assert res["finished"]
    _, meta = load_model(res["model"])
    assert meta["finished_early"] == {"uav": 2, "ugv": 2}
    for r in ("uav", "ugv"):
        first_two = want["history"][r][:2]
        best = min(first_two, key=lambda h: h["val_position_m"])["epoch"]
        assert res["exported_epoch"][r] == best and len(res["history"][r]) == 2, r
    assert Surrogate.load(res["model"]).predict(np.asarray(_task(plateau_cfg))).x_uav.shape[1] == 41
    _same_run(out, train(small_store, out, cfg=plateau_cfg, progress=False), want_out, want)


def _task(cfg):
    from jaxho.tasks import sample_tasks

    return sample_tasks(1, 3, cfg)[0]
