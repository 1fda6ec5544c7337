"""Expert data: generation (:func:`generate`), the store, and loading with splits (:func:`load`)."""

from __future__ import annotations

import hashlib
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from ..config import Config
from .generate import generate, solve_attempt
from .store import STATUSES, Store, StoreError

__all__ = ["STATUSES", "Dataset", "Store", "StoreError", "generate", "load", "solve_attempt"]

ARRAYS = ("task", "task_index", "success", "status", "iterations", "solve_time", "cost", "handover_index",
          "x_uav", "x_ugv", "u_uav", "u_ugv", "eps", "kappa", "nu", "dt", "lam_x", "lam_g")


@dataclass
class Dataset:
    """All committed attempts of a store as numpy arrays (first axis = attempt).

    ``tasks`` is an alias of ``task``; ``status`` holds IPOPT status codes, ``status_names`` the
    strings. :meth:`split` gives the deterministic train/validation/test split over the successes.
    """

    path: Path
    config: Config
    seed: int
    arrays: dict[str, np.ndarray] = field(repr=False)

    def __getattr__(self, name):
        arrays = self.__dict__.get("arrays", {})
        if name in arrays:
            return arrays[name]
        if name == "tasks":
            return arrays["task"]
        raise AttributeError(name)

    def __len__(self) -> int:
        return len(self.arrays["task_index"])

    @property
    def status_names(self) -> np.ndarray:
        return np.asarray(STATUSES, dtype=object)[self.arrays["status"].astype(int)]

    @property
    def n_success(self) -> int:
        return int(self.arrays["success"].sum())

    def split(self) -> dict[str, np.ndarray]:
        """Attempt positions of ``train``, ``val`` and ``test``: successes only, by task, fixed by
        ``config.data.split_seed`` and the attempt indices (not by the order of generation)."""
        ok = np.flatnonzero(self.arrays["success"])
        idx = self.arrays["task_index"][ok]
        # each success gets a key from (split_seed, attempt index): a split that only depends on which
        # tasks are in the store
        keys = np.array([_key(self.config.data.split_seed, int(i)) for i in idx])
        order = ok[np.argsort(keys, kind="stable")]
        f_train, f_val, _ = self.config.data.split
        n_train = int(round(f_train * len(order)))
        n_val = int(round(f_val * len(order)))
        return {"train": np.sort(order[:n_train]), "val": np.sort(order[n_train:n_train + n_val]),
                "test": np.sort(order[n_train + n_val:])}

    def fingerprint(self) -> str:
        """A hash of the stored tasks and trajectories of the successes (what a model is trained on)."""
        h = hashlib.sha256()
        ok = self.arrays["success"]
        for name in ("task_index", "task", "x_uav", "x_ugv", "dt", "eps"):
            h.update(np.ascontiguousarray(self.arrays[name][ok]).tobytes())
        return h.hexdigest()[:16]


def _key(seed: int, index: int) -> int:
    return int.from_bytes(hashlib.sha256(f"{seed}:{index}".encode()).digest()[:8], "little")


def load(path: str | Path) -> Dataset:
    """Read every committed attempt of the store at ``path``."""
    store = Store.open(path)
    return Dataset(store.path, store.cfg, store.seed, {name: store.read(name) for name in ARRAYS})
