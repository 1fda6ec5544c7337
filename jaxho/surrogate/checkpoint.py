"""Checkpoints with Orbax: training state (resumable) and shippable models (weights + metadata).

A training checkpoint ``DIR/ckpt/<epoch>/`` holds both networks' weights, their optimizer and
plateau states, and a JSON of metadata (normalisation statistics, config, dataset fingerprint, the
metric history). A model directory holds only what inference needs: ``weights/`` (Orbax) and
``meta.json``. Orbax writes atomically (a temporary directory renamed when complete), so a killed
save leaves the previous checkpoint intact. Loading checks every array's shape against the model it
goes into and says which one differs.
"""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

import jax
import numpy as np
from flax import nnx

from ..errors import JaxhoError

FORMAT = "jaxho-surrogate/1"


class CheckpointError(JaxhoError, ValueError):
    """A missing, damaged or mismatched checkpoint (or model directory)."""


def _ocp():
    import orbax.checkpoint as ocp

    return ocp


def _flat(tree) -> dict[str, Any]:
    leaves, _ = jax.tree_util.tree_flatten_with_path(tree)
    return {"/".join(_key(k) for k in path): leaf for path, leaf in leaves}


def _key(k) -> str:
    for attr in ("key", "idx", "name"):
        if hasattr(k, attr):
            return str(getattr(k, attr))
    return str(k)


def pure(obj) -> dict:
    """A module's or optimizer's state as a pure nested dict of arrays."""
    return nnx.to_pure_dict(nnx.state(obj)) if not isinstance(obj, dict) else obj


def _dtype(leaf):
    """The dtype of a state leaf: an array, or an abstract one (``jax.ShapeDtypeStruct`` of ``nnx.eval_shape``)."""
    return leaf.dtype if hasattr(leaf, "dtype") else np.asarray(leaf).dtype


def assign(obj, restored: dict, what: str) -> None:
    """Write a restored pure dict into ``obj`` (a module or optimizer, concrete or abstract as
    :func:`jaxho.surrogate.model.abstract_models` makes it), checking paths and shapes."""
    state = nnx.state(obj)
    target = nnx.to_pure_dict(state)
    got, want = _flat(restored), _flat(target)
    missing, extra = sorted(set(want) - set(got)), sorted(set(got) - set(want))
    if missing or extra:
        raise CheckpointError(f"{what}: checkpoint does not fit the model (missing {missing[:4]}, unexpected {extra[:4]})")
    for path, leaf in want.items():
        g = np.asarray(got[path])
        if g.shape != np.shape(leaf):
            raise CheckpointError(f"{what}: array {path!r} has shape {g.shape} in the checkpoint, "
                                  f"the model expects {np.shape(leaf)} (was it trained with another [surrogate] config?)")
    leaves, treedef = jax.tree_util.tree_flatten_with_path(target)
    new = [np.asarray(got["/".join(_key(k) for k in path)]).astype(_dtype(leaf)) for path, leaf in leaves]
    nnx.replace_by_pure_dict(state, jax.tree_util.tree_unflatten(treedef, new))
    nnx.update(obj, state)


# ------------------------------------------------------------------ training checkpoints

class TrainingCheckpoints:
    """``DIR``: the last few epochs' full training state of one run."""

    def __init__(self, directory: str | Path, keep: int = 2):
        ocp = _ocp()
        self.dir = Path(directory).resolve()
        self.mngr = ocp.CheckpointManager(self.dir, options=ocp.CheckpointManagerOptions(max_to_keep=keep, create=True))

    def latest(self) -> int | None:
        return self.mngr.latest_step()

    def epochs(self) -> list[int]:
        """The epochs kept, oldest first."""
        return sorted(self.mngr.all_steps())

    def save(self, epoch: int, state: dict, meta: dict) -> None:
        ocp = _ocp()
        self.mngr.save(epoch, args=ocp.args.Composite(state=ocp.args.StandardSave(state),
                                                      meta=ocp.args.JsonSave({"format": FORMAT, **meta})))
        self.mngr.wait_until_finished()

    def restore(self, epoch: int) -> tuple[dict, dict]:
        ocp = _ocp()
        try:
            out = self.mngr.restore(epoch, args=ocp.args.Composite(state=ocp.args.StandardRestore(),
                                                                   meta=ocp.args.JsonRestore()))
        except Exception as e:  # Orbax raises many types for a damaged directory
            raise CheckpointError(self._damaged(epoch, e)) from None
        meta = dict(out["meta"])
        if meta.get("format") != FORMAT:
            raise CheckpointError(f"{self.dir / str(epoch)} is not a jaxho training checkpoint")
        return out["state"], meta

    def _damaged(self, epoch: int, error: Exception) -> str:
        """The sentence for a checkpoint that cannot be restored: its epoch, the file at fault where one can be named
        (a JSON record missing or unreadable; else Orbax's own first line, which names the data file), and what to do.
        Nothing is removed: the other epochs stay as they are."""
        d = self.dir / str(epoch)
        why = f"{type(error).__name__}: {str(error).splitlines()[0][:300] if str(error) else ''}"
        for rel in _RECORDS:
            f = d / rel
            if not f.is_file():
                why = f"{rel} is missing"
                break
            try:
                json.loads(f.read_text())
            except (UnicodeDecodeError, json.JSONDecodeError) as e:
                why = f"{rel} is truncated or not JSON ({e})"
                break
        others = [k for k in self.epochs() if k != epoch]
        keep = (f"the other epochs kept here: {others}; move {d} aside to resume from epoch {others[-1]}" if others else
                f"no other epoch is kept here; move {self.dir} aside to start the run again")
        return f"training checkpoint {d} (epoch {epoch}) is damaged: {why}; {keep}"

    def close(self) -> None:
        self.mngr.close()


#: the JSON records of a training checkpoint, relative to its epoch directory (Orbax's layout)
_RECORDS = ("meta/metadata", "state/_METADATA")


# ------------------------------------------------------------------ shippable models

def save_model(path: str | Path, weights: dict, meta: dict) -> Path:
    """Write ``weights`` (a pure dict of arrays per network) and ``meta`` to a model directory."""
    ocp = _ocp()
    path = Path(path).resolve()
    path.mkdir(parents=True, exist_ok=True)
    ckptr = ocp.StandardCheckpointer()
    target = path / "weights"
    if target.exists():
        import shutil

        shutil.rmtree(target)
    ckptr.save(target, jax.tree.map(np.asarray, weights))
    ckptr.wait_until_finished()
    tmp = path / "meta.json.tmp"
    tmp.write_text(json.dumps({"format": FORMAT, **meta}, indent=1))
    tmp.replace(path / "meta.json")
    return path


def weights_fingerprint(weights: dict) -> str:
    """A short hash of a model's weights (every array's path, dtype, shape and values): which model made a result."""
    import hashlib

    h = hashlib.sha256()
    for path, leaf in sorted(_flat(weights).items()):
        a = np.ascontiguousarray(np.asarray(leaf))
        h.update(f"{path}:{a.dtype}:{a.shape};".encode())
        h.update(a.tobytes())
    return h.hexdigest()[:16]


def load_model(path: str | Path) -> tuple[dict, dict]:
    """``(weights, meta)`` of a model directory; a clear error if it is missing or damaged."""
    ocp = _ocp()
    path = Path(path).resolve()
    meta_file = path / "meta.json"
    if not meta_file.is_file() or not (path / "weights").is_dir():
        raise CheckpointError(f"no surrogate model at {path} (needs meta.json and weights/)")
    try:
        meta = json.loads(meta_file.read_text())
    except json.JSONDecodeError as e:
        raise CheckpointError(f"{meta_file} is damaged: {e}") from e
    if meta.get("format") != FORMAT:
        raise CheckpointError(f"{path} is not a jaxho surrogate model (format {meta.get('format')!r})")
    try:
        weights = ocp.StandardCheckpointer().restore(path / "weights")
    except Exception as e:
        raise CheckpointError(f"cannot read the weights in {path / 'weights'}: {e}") from e
    return weights, meta
