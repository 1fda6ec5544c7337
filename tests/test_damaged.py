"""Damaged files, named (issue 35): a store with a missing or truncated chunk, a training checkpoint with a missing or
truncated file, a model whose config does not fit its weights. Each is a JaxhoError naming the file and the entry,
and nothing that is stored is changed."""

import hashlib
import json
import shutil
from pathlib import Path

import numpy as np
import pytest

from jaxho.cli import main
from jaxho.data import Store, StoreError, generate, load
from jaxho.errors import JaxhoError
from jaxho.surrogate import CheckpointError
from jaxho.surrogate.checkpoint import TrainingCheckpoints


def _fake_store(path: Path, cfg, attempts: int = 6) -> Store:
    """A store of ``attempts`` made-up attempts (no solves) in chunks of 4; half of the statuses are 0, as IPOPT's
    success is, so a chunk of them is all zeros (the fill value)."""
    cfg = cfg.replace(data={"chunk": 4})
    store = Store.open(path, cfg, 1, create=True)
    recs = []
    for i in range(attempts):
        rec = {k: np.zeros(shape) for k, (shape, _) in store.spec.items()}
        rec.update(task_index=i, task=np.full(32, 0.5 + i), success=True, status=0, iterations=10 + i,
                   x_uav=np.random.default_rng(i).normal(size=store.spec["x_uav"][0]))
        recs.append(rec)
    store.commit(recs)
    return Store.open(path)


def _digest(root: Path) -> dict:
    return {str(p.relative_to(root)): hashlib.sha256(p.read_bytes()).hexdigest() for p in sorted(root.rglob("*")) if p.is_file()}


def test_a_store_writes_every_chunk_so_a_missing_one_is_named(tmp_path, cfg):
    store = _fake_store(tmp_path / "s", cfg)
    assert (store.path / "status" / "c" / "1").is_file()  # a chunk of zeros is written too
    assert load(store.path).iterations.tolist() == [10, 11, 12, 13, 14, 15]
    bad = tmp_path / "missing"
    shutil.copytree(store.path, bad)
    (bad / "status" / "c" / "1").unlink()
    before = _digest(bad)
    with pytest.raises(StoreError, match=r"missing: array 'status' has no chunk file status/c/1 \(attempts 4-5\); "
                                         "the store is damaged"):
        load(bad)
    with pytest.raises(StoreError, match="status/c/1"):  # a writer refuses it too: it adds nothing after damage
        generate(bad, cfg.replace(data={"chunk": 4}), n=10, seed=1, progress=False)
    assert _digest(bad) == before


def test_a_truncated_chunk_is_named_with_its_attempts(tmp_path, cfg, capsys):
    store = _fake_store(tmp_path / "s", cfg)
    f = store.path / "x_uav" / "c" / "1" / "0" / "0"
    f.write_bytes(f.read_bytes()[:len(f.read_bytes()) // 2])
    before = _digest(store.path)
    with pytest.raises(StoreError, match=r"chunk file x_uav/c/1/0/0 of array 'x_uav' \(attempts 4-5\) cannot be read"):
        load(store.path)
    assert main(["data-summary", str(store.path)]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "x_uav/c/1/0/0" in err[0] and "Traceback" not in err[0]
    assert _digest(store.path) == before


def test_an_older_store_without_every_chunk_is_still_read(tmp_path, cfg):
    """A store made before every chunk was written may lack its all-zero chunks: only its tasks are checked."""
    store = _fake_store(tmp_path / "s", cfg)
    meta = json.loads((store.path / "zarr.json").read_text())
    del meta["attributes"]["every_chunk_written"]
    (store.path / "zarr.json").write_text(json.dumps(meta))
    (store.path / "status" / "c" / "1").unlink()  # as zarr left an all-zero chunk unwritten
    assert load(store.path).status.tolist() == [0] * 6
    (store.path / "task" / "c" / "1" / "0").unlink()
    with pytest.raises(StoreError, match="array 'task' has no chunk file"):
        load(store.path)


def _checkpoints(path: Path) -> TrainingCheckpoints:
    ck = TrainingCheckpoints(path)
    for epoch in (1, 2):
        ck.save(epoch, {"model": {"w": np.arange(12.0).reshape(3, 4) * epoch}}, {"history": list(range(epoch))})
    ck.close()
    return TrainingCheckpoints(path)


@pytest.mark.parametrize("damage, named", [
    (lambda d: (d / "meta" / "metadata").unlink(), "meta/metadata is missing"),
    (lambda d: (d / "meta" / "metadata").write_text('{"hist'), "meta/metadata is truncated or not JSON"),
    (lambda d: (d / "state" / "_METADATA").unlink(), "state/_METADATA is missing"),
    (lambda d: [f.write_bytes(f.read_bytes()[:10]) for f in (d / "state" / "d").iterdir()], "OCDBT"),
    (lambda d: (d / "state" / "manifest.ocdbt").unlink(), "model.w"),
], ids=["metadata missing", "metadata truncated", "array metadata missing", "data truncated", "manifest missing"])
def test_a_damaged_training_checkpoint_names_its_epoch_and_file_and_keeps_the_others(tmp_path, damage, named):
    ck = _checkpoints(tmp_path / "ckpt-uav")
    damage(tmp_path / "ckpt-uav" / "2")
    before = _digest(tmp_path / "ckpt-uav")
    with pytest.raises(CheckpointError) as e:
        ck.restore(ck.latest())
    msg = str(e.value)
    assert f"training checkpoint {tmp_path / 'ckpt-uav' / '2'} (epoch 2) is damaged" in msg and named in msg, msg
    assert "the other epochs kept here: [1]; move" in msg and "to resume from epoch 1" in msg
    state, meta = ck.restore(1)  # the epoch before is whole, and nothing was removed
    np.testing.assert_array_equal(state["model"]["w"], np.arange(12.0).reshape(3, 4))
    ck.close()
    assert _digest(tmp_path / "ckpt-uav") == before


def test_a_model_whose_config_does_not_fit_its_weights_or_whose_weights_are_damaged_is_named(tiny_cfg, tmp_path):
    from test_surrogate import _export_tiny

    from jaxho.surrogate import Surrogate

    _export_tiny(tmp_path / "m", tiny_cfg)
    shutil.copytree(tmp_path / "m", tmp_path / "wider")
    meta = json.loads((tmp_path / "wider" / "meta.json").read_text())
    meta["config"]["surrogate"]["encoder_hidden"] = 20
    (tmp_path / "wider" / "meta.json").write_text(json.dumps(meta))
    with pytest.raises(CheckpointError, match=r"wider: the config in meta.json does not fit weights/ \(uav network\): "
                                              r"array '.*' has shape"):
        Surrogate.load(tmp_path / "wider")
    shutil.copytree(tmp_path / "m", tmp_path / "cut")
    for f in (tmp_path / "cut" / "weights").rglob("*"):
        if f.is_file() and f.parent.name == "d":
            f.write_bytes(f.read_bytes()[:8])
    with pytest.raises(JaxhoError, match=rf"cannot read the weights in {tmp_path / 'cut' / 'weights'}"):
        Surrogate.load(tmp_path / "cut")
    shutil.copytree(tmp_path / "m", tmp_path / "gone")
    shutil.rmtree(tmp_path / "gone" / "weights")
    with pytest.raises(JaxhoError, match="needs meta.json and weights/"):
        Surrogate.load(tmp_path / "gone")
