"""Expert data: generation (:func:`generate`), the store, and loading with splits (:func:`load`)."""

from __future__ import annotations

import hashlib
from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from ..config import Config
from .generate import generate, solve_attempt
from .store import IDENTITY_SECTIONS, STATUSES, Store, StoreError, _diff

__all__ = ["STATUSES", "Dataset", "Store", "StoreError", "check_combinable", "generate", "load", "solve_attempt"]

ARRAYS = ("task", "task_index", "success", "status", "iterations", "solve_time", "cost", "handover_index",
          "x_uav", "x_ugv", "u_uav", "u_ugv", "eps", "kappa", "nu", "dt", "lam_x", "lam_g")
#: a scene store's own arrays (:func:`~jaxho.data.generate.scene_fields`); an obstacle-free store read
#: with scene stores gets them empty (no obstacles, clearance inf)
SCENE_ARRAYS = ("obstacles", "n_obstacles", "lam_scene", "clearance")


@dataclass
class Dataset:
    """All committed attempts of one store, or of several stores of one problem, as numpy arrays
    (first axis = attempt).

    ``tasks`` is an alias of ``task``; ``status`` holds IPOPT status codes, ``status_names`` the
    strings. :meth:`split` gives the deterministic train/validation/test split over the successes.
    ``parts`` lists ``(path, seed, attempts)`` of every store in the order of the arrays; ``path``
    and ``seed`` are the first store's.
    """

    path: Path
    config: Config
    seed: int
    arrays: dict[str, np.ndarray] = field(repr=False)
    parts: tuple[tuple[Path, int, int], ...] = ()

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

    @property
    def has_obstacles(self) -> bool:
        """Whether the arrays include scenes' obstacles (``obstacles (n, max, 5)``, ``n_obstacles (n,)``)."""
        return "obstacles" in self.arrays

    @property
    def paths(self) -> list[Path]:
        return [p for p, _, _ in self.parts] or [self.path]

    def split(self) -> dict[str, np.ndarray]:
        """Attempt positions of ``train``, ``val`` and ``test``: successes only, by task, fixed by
        ``config.data.split_seed`` and the attempt indices (not by the order of generation).

        Several stores are split each on its own and the parts joined, so a store's test missions
        stay test missions whatever it is combined with."""
        parts = self.parts or ((self.path, self.seed, len(self)),)
        out: dict[str, list[np.ndarray]] = {"train": [], "val": [], "test": []}
        start = 0
        for _, _, n in parts:
            for k, v in _split(self.arrays["success"][start:start + n], self.arrays["task_index"][start:start + n],
                               self.config).items():
                out[k].append(v + start)
            start += n
        return {k: np.concatenate(v) for k, v in out.items()}

    def fingerprint(self) -> str:
        """A hash of the stored tasks and trajectories of the successes (what a model is trained on)."""
        h = hashlib.sha256()
        ok = self.arrays["success"]
        for name in ("task_index", "task", "x_uav", "x_ugv", "dt", "eps") + (("obstacles",) if self.has_obstacles else ()):
            h.update(np.ascontiguousarray(self.arrays[name][ok]).tobytes())
        return h.hexdigest()[:16]


def _key(seed: int, index: int) -> int:
    return int.from_bytes(hashlib.sha256(f"{seed}:{index}".encode()).digest()[:8], "little")


def _split(success: np.ndarray, task_index: np.ndarray, cfg: Config) -> dict[str, np.ndarray]:
    ok = np.flatnonzero(success)
    # each success gets a key from (split_seed, attempt index): a split that only depends on which
    # tasks are in the store
    keys = np.array([_key(cfg.data.split_seed, int(i)) for i in task_index[ok]])
    order = ok[np.argsort(keys, kind="stable")]
    f_train, f_val, _ = cfg.data.split
    n_train = int(round(f_train * len(order)))
    n_val = int(round(f_val * len(order)))
    return {"train": np.sort(order[:n_train]), "val": np.sort(order[n_train:n_train + n_val]),
            "test": np.sort(order[n_train + n_val:])}


def load(path: str | Path | Sequence[str | Path]) -> Dataset:
    """Read every committed attempt of the store at ``path``.

    A sequence of paths reads several stores as one dataset: they must hold the same problem (the
    config sections a store is identified by) and come from different seeds (the same seed is the
    same tasks); each keeps its own split (:meth:`Dataset.split`).
    """
    paths = [path] if isinstance(path, (str, Path)) else list(path)
    if not paths:
        raise ValueError("no expert store given")
    stores = [Store.open(p) for p in paths]
    check_combinable(stores)
    scenes = any(s.is_scenes for s in stores)
    reads = [{name: s.read(name) for name in ARRAYS} for s in stores]
    if scenes:
        from .generate import scene_fields

        spec = scene_fields(next(s for s in stores if s.is_scenes).cfg)
        for s, r in zip(stores, reads):
            n = len(r["task_index"])
            if s.is_scenes:
                r.update({name: s.read(name) for name in SCENE_ARRAYS})
            else:
                r.update({name: np.zeros((n,) + shape, dtype) for name, (shape, dtype) in spec.items()})
                r["clearance"][:] = np.inf
    names = ARRAYS + (SCENE_ARRAYS if scenes else ())
    arrays = reads[0] if len(reads) == 1 else {n: np.concatenate([r[n] for r in reads]) for n in names}
    parts = tuple((s.path, s.seed, len(r["task_index"])) for s, r in zip(stores, reads))
    first = stores[0]
    return Dataset(first.path, first.cfg, first.seed, arrays, parts)


def check_combinable(stores: Sequence[Store]) -> None:
    """Refuse stores that cannot be read as one dataset: another problem, another split, the same seed."""
    first = stores[0]
    for i, s in enumerate(stores[1:], 1):
        if s.cfg.fingerprint(IDENTITY_SECTIONS) != first.cfg.fingerprint(IDENTITY_SECTIONS):
            diff = _diff(first.cfg.to_dict(), s.cfg.to_dict())
            raise StoreError(f"{s.path} and {first.path} hold different problems (differ in {diff}); "
                             "they cannot be read as one dataset")
        scene = [t for t in stores[:i] if t.is_scenes]
        if s.is_scenes and scene and s.cfg.obstacles != scene[0].cfg.obstacles:
            raise StoreError(f"{s.path} and {scene[0].path} are scene stores of different [obstacles] settings; "
                             "they cannot be read as one dataset")
        if (s.cfg.data.split_seed, s.cfg.data.split) != (first.cfg.data.split_seed, first.cfg.data.split):
            raise StoreError(f"{s.path} and {first.path} are split differently (data.split_seed, data.split: "
                             f"{s.cfg.data.split_seed}, {s.cfg.data.split} vs {first.cfg.data.split_seed}, "
                             f"{first.cfg.data.split}); read as one they would move missions between splits")
        for t in stores[:i]:
            if s.seed == t.seed:
                raise StoreError(f"{s.path} and {t.path} were both made with seed {s.seed}, so they hold the "
                                 "same tasks; combine stores of different seeds")
