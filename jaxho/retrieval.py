"""Nearest-neighbour warm starts: the stored mission whose task is closest, moved to the new task.

The baseline a learned warm start has to beat. Tasks are compared in the surrogate's UAV-anchored
relative frame (docs/formulation.md §4), where every entry is a position in metres or a zero velocity, so the
Euclidean distance needs no scaling (where the objective is not translation-invariant the anchor's
absolute position is a key too, as it is the surrogate's input); the neighbour's trajectories are shifted from its anchor to the
new task's. Its multipliers come along as a dual guess, so the same object serves primal and
primal-dual warm starts through ``planner.solve(task, init=nearest)``.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from .config import Config
from .states import DT_COL, UAV_DIM, UGV_DIM
from .surrogate.features import anchor, encoder_input, make_targets
from .surrogate.predict import Prediction, prediction_from_targets
from .tasks import validate_tasks


class NearestMission:
    """A bank of solved missions queried by task distance.

    >>> nearest = NearestMission.from_store("data/expert")       # the training split
    >>> planner.solve(task, init=nearest)                        # primal (and dual) warm start
    """

    source = "nearest"

    def __init__(self, tasks, x_uav, x_ugv, dt, lam_x, lam_g, cfg: Config, indices=None, obstacles=None):
        """``obstacles (n, max, 5)``: the missions' scenes (zero rows pad); then the bank's keys hold
        ``obstacles.max`` obstacle slots (:func:`~jaxho.surrogate.features.obstacle_features`: metres and
        m/s, like the task's) and a query is a scene."""
        self.cfg = cfg
        self.obstacle_slots = 0 if obstacles is None else int(cfg.obstacles.max)
        self.tasks = np.asarray(tasks, dtype=np.float64)
        n, N = len(self.tasks), cfg.nlp.horizon
        if n == 0:
            raise ValueError("a nearest-mission bank needs at least one mission")
        shapes = {"x_uav": (n, N + 1, UAV_DIM), "x_ugv": (n, N + 1, UGV_DIM), "dt": (n, N)}
        for name, arr in (("x_uav", x_uav), ("x_ugv", x_ugv), ("dt", dt)):
            if np.shape(arr) != shapes[name]:
                raise ValueError(f"{name} has shape {np.shape(arr)}, expected {shapes[name]}")
        self.Y = make_targets(np.asarray(x_uav), np.asarray(x_ugv), np.asarray(dt), anchor(self.tasks))
        self.lam_x = None if lam_x is None else np.asarray(lam_x, dtype=np.float64)
        self.lam_g = None if lam_g is None else np.asarray(lam_g, dtype=np.float64)
        self.keys = encoder_input(self.tasks, cfg.nlp, obstacles, self.obstacle_slots)
        self._keys_sq = np.sum(self.keys ** 2, axis=1)
        self.indices = np.arange(n) if indices is None else np.asarray(indices)
        from .guess import prepare

        prepare(cfg)  # the guess built from a retrieved mission: compiled now, not in the first warm start

    @classmethod
    def from_store(cls, path: str | Path | list, split: str = "train") -> NearestMission:
        """The missions of one split (``"train"``, ``"val"``, ``"test"`` or ``"all"``) of a store (or of
        several, as :func:`jaxho.data.load` reads them)."""
        from .data import load

        return cls.from_dataset(load(path), split)

    @classmethod
    def from_dataset(cls, ds, split: str = "train") -> NearestMission:
        """The missions of one split of a loaded :class:`jaxho.data.Dataset`."""
        sp = ds.split()
        if split == "all":
            idx = np.sort(np.concatenate([sp[k] for k in ("train", "val", "test")]))
        elif split in sp:
            idx = sp[split]
        else:
            raise ValueError(f"split must be one of {sorted(sp)} or 'all', got {split!r}")
        return cls(ds.tasks[idx], ds.x_uav[idx], ds.x_ugv[idx], ds.dt[idx], ds.lam_x[idx], ds.lam_g[idx],
                   ds.config, indices=idx, obstacles=ds.obstacles[idx] if ds.has_obstacles else None)

    def primal_only(self) -> NearestMission:
        """The same bank without multipliers: primal warm starts only."""
        import copy

        other = copy.copy(self)
        other.lam_x = other.lam_g = None
        return other

    def __len__(self) -> int:
        return len(self.tasks)

    def query(self, tasks, obstacles=None) -> tuple[np.ndarray, np.ndarray]:
        """Bank positions and relative-frame distances (m) of the nearest mission to each task (scene)."""
        return self._nearest(self._validated(tasks), obstacles)

    def _validated(self, tasks) -> np.ndarray:
        return validate_tasks(np.atleast_2d(np.asarray(tasks, dtype=np.float64)), self.cfg)

    def _nearest(self, tasks: np.ndarray, obstacles=None) -> tuple[np.ndarray, np.ndarray]:
        if obstacles is not None and not self.obstacle_slots:
            raise ValueError("this bank holds obstacle-free missions; query it without obstacles")
        q = encoder_input(tasks, self.cfg.nlp, obstacles, self.obstacle_slots)
        # |q - k|^2 = |q|^2 - 2 q.k + |k|^2 finds the nearest, in blocks so that 10^4 x 10^4 queries stay
        # small; its distance is then computed directly (the expansion cancels: ~1e-7 for an exact match)
        kk = self._keys_sq
        best = np.empty(len(q), dtype=np.int64)
        for s in range(0, len(q), 1024):
            qb = q[s:s + 1024]
            d2 = np.sum(qb ** 2, axis=1)[:, None] - 2.0 * qb @ self.keys.T + kk[None]
            best[s:s + 1024] = np.argmin(d2, axis=1)
        return best, np.linalg.norm(q - self.keys[best], axis=1)

    def predict(self, tasks, obstacles=None) -> Prediction:
        """The nearest missions' trajectories moved to ``tasks`` (with ``obstacles``, to the scenes), with
        their multipliers (those of the obstacle-free NLP's rows)."""
        tasks = self._validated(tasks)
        best, _ = self._nearest(tasks, obstacles)
        Y = self.Y[best]
        lam_x = None if self.lam_x is None else self.lam_x[best]
        lam_g = None if self.lam_g is None else self.lam_g[best]
        return prediction_from_targets(tasks, Y, Y[..., DT_COL], Y[..., DT_COL], self.cfg, lam_x, lam_g)


class WithMultipliers:
    """A primal source (e.g. the surrogate) with the multipliers of the nearest stored mission.

    >>> planner.solve(task, init=WithMultipliers(sur, nearest))   # primal-dual warm start
    """

    def __init__(self, primal, duals: NearestMission):
        if duals.lam_x is None or duals.lam_g is None:
            raise ValueError("the dual source holds no multipliers (a primal_only() bank?)")
        self.primal, self.duals = primal, duals
        self.cfg = getattr(primal, "cfg", None)  # the planner refuses a source of another formulation by it
        self.source = f"{getattr(primal, 'source', 'surrogate')}+duals"

    def predict(self, tasks) -> Prediction:
        pred = self.primal.predict(tasks)  # validates the tasks
        best, _ = self.duals._nearest(pred.tasks)
        pred.lam_x, pred.lam_g = self.duals.lam_x[best], self.duals.lam_g[best]
        return pred
