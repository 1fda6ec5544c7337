"""Data processing for the surrogate (docs/formulation.md §4): the UAV-anchored relative frame and z-scores.

Anchor ``a = [x_uav(0), y_uav(0)]``; the x and y of both robots in every state are shifted by
``-a``, altitudes stay absolute. Inputs are the relative tasks ``tau_rel (32)``, followed by the anchor itself
(34) where the objective is not translation-invariant (:func:`jaxho.cost.translation_invariant`: the
paper's literal ``Q = I`` weights the UAV's absolute position); targets ``Y (N, 17)`` with
``y_k = [x_uav,k rel (12), x_ugv,k rel (4), dt_k]``, ``k = 0 .. N-1``.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ..config import NLPConfig
from ..cost import translation_invariant
from ..states import DT_COL, HORIZONTAL, TASK_DIM, Y_STATES, Y_XY
from ..tasks import SLICES, TASK_XY

_UAV0 = SLICES["uav_start"].start
#: the columns of the UAV's start x, y in a task
ANCHOR = slice(_UAV0 + HORIZONTAL.start, _UAV0 + HORIZONTAL.stop)


def anchor(tasks: np.ndarray) -> np.ndarray:
    """``(..., 32) -> (..., 2)``: the UAV's start x, y."""
    return np.asarray(tasks)[..., ANCHOR]


def _shift(arr: np.ndarray, cols: np.ndarray, a: np.ndarray, sign: float) -> np.ndarray:
    out = np.array(arr, dtype=np.float64, copy=True)
    reps = len(cols) // 2
    shift = np.tile(a, reps)
    if out.ndim == a.ndim + 1:  # a time axis between batch and features
        shift = shift[..., None, :]
    out[..., cols] += sign * shift
    return out


def tasks_to_relative(tasks: np.ndarray) -> np.ndarray:
    return _shift(tasks, TASK_XY, anchor(tasks), -1.0)


def input_dim(nlp: NLPConfig) -> int:
    """The width of the networks' input for the objective of ``nlp``: 32, or 34 with the anchor."""
    return TASK_DIM + (0 if translation_invariant(nlp) else ANCHOR.stop - ANCHOR.start)


def encoder_input(tasks: np.ndarray, nlp: NLPConfig) -> np.ndarray:
    """``(n, 32) -> (n, input_dim(nlp))``: the relative tasks, and the anchor where the objective of
    ``nlp`` depends on where in the world the mission is (:func:`jaxho.cost.translation_invariant`)."""
    rel = tasks_to_relative(tasks)
    return rel if translation_invariant(nlp) else np.concatenate([rel, anchor(tasks)], axis=-1)


def tasks_from_relative(tasks_rel: np.ndarray, a: np.ndarray) -> np.ndarray:
    return _shift(tasks_rel, TASK_XY, a, +1.0)


def make_targets(x_uav: np.ndarray, x_ugv: np.ndarray, dt: np.ndarray, a: np.ndarray) -> np.ndarray:
    """``Y (n, N, 17)`` from absolute ``x_uav (n, N+1, 12)``, ``x_ugv (n, N+1, 4)``, ``dt (n, N)``."""
    N = dt.shape[-1]
    Y = np.concatenate([x_uav[..., :N, :], x_ugv[..., :N, :], dt[..., None]], axis=-1)
    return _shift(Y, Y_XY, a, -1.0)


def split_targets(Y: np.ndarray, a: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Absolute ``x_uav (n, N, 12)``, ``x_ugv (n, N, 4)`` and ``dt (n, N)`` from relative targets."""
    Yabs = _shift(Y, Y_XY, a, +1.0)
    return Yabs[..., Y_STATES["uav"]], Yabs[..., Y_STATES["ugv"]], Yabs[..., DT_COL]


@dataclass(frozen=True)
class Normalizer:
    """Per-feature z-score ``(x - mean) / std`` with ``std >= floor``."""

    mean: np.ndarray
    std: np.ndarray

    @classmethod
    def fit(cls, x: np.ndarray, floor: float) -> Normalizer:
        flat = np.asarray(x, dtype=np.float64).reshape(-1, np.shape(x)[-1])
        return cls(flat.mean(0), np.maximum(flat.std(0), floor))

    def __call__(self, x):
        return (x - self.mean) / self.std

    def invert(self, z):
        return z * self.std + self.mean

    def to_dict(self) -> dict:
        return {"mean": self.mean.tolist(), "std": self.std.tolist()}

    @classmethod
    def from_dict(cls, d: dict) -> Normalizer:
        mean, std = np.asarray(d["mean"], dtype=np.float64), np.asarray(d["std"], dtype=np.float64)
        if mean.shape != std.shape or mean.ndim != 1 or np.any(std <= 0) or not np.all(np.isfinite(mean)):
            raise ValueError("normalisation statistics are malformed")
        return cls(mean, std)


def first_token(tasks: np.ndarray, norm_y: Normalizer) -> np.ndarray:
    """``in_0 (n, 17)``: the relative start states ``[x_uav(0) rel, x_ugv(0) rel, dt = 0]``, standardised like the targets."""
    rel = tasks_to_relative(tasks)
    raw = np.concatenate([rel[:, SLICES["uav_start"]], rel[:, SLICES["ugv_start"]], np.zeros((len(rel), 1))], axis=1)
    return norm_y(raw)


#: sign of each state entry under the reflection y -> -y: UAV [p, (roll, pitch, yaw), v, w_B], UGV [x, y, vx, vy]
UAV_MIRROR = np.array([1, -1, 1, -1, 1, -1, 1, -1, 1, -1, 1, -1], dtype=float)
UGV_MIRROR = np.array([1, -1, 1, -1], dtype=float)
#: ... and under x -> -x
UAV_MIRROR_X = np.array([-1, 1, 1, 1, -1, -1, -1, 1, 1, 1, -1, -1], dtype=float)
UGV_MIRROR_X = np.array([-1, 1, -1, 1], dtype=float)

#: axis name -> (coordinate, UAV signs, UGV signs, rotor permutation). With its rotors permuted so,
#: the reflected quadrotor obeys the reflected dynamics exactly (the yaw torque included), and the
#: NLP's cost and boxes are symmetric except the absolute x-y box: a reflected optimum is an optimum
#: of the reflected task wherever it stays inside that box.
MIRRORS = {
    "x": (0, UAV_MIRROR_X, UGV_MIRROR_X, np.array([3, 2, 1, 0])),
    "y": (1, UAV_MIRROR, UGV_MIRROR, np.array([2, 3, 0, 1])),
}


def reflect(tasks: np.ndarray, x_uav: np.ndarray | None = None, x_ugv: np.ndarray | None = None, axis: str = "y"):
    """Tasks (and, if given, trajectories) reflected about the anchor's line ``x = x_uav,0``
    (``axis="x"``) or ``y = y_uav,0`` (``"y"``); an involution. Returns the tasks alone when no
    trajectories are given, else ``(tasks, x_uav, x_ugv)``."""
    if axis not in MIRRORS:
        raise ValueError(f"unknown reflection {axis!r}; known: {sorted(MIRRORS)}")
    i, s_uav, s_ugv, _ = MIRRORS[axis]
    c = anchor(tasks)[:, i]

    def flip(x, signs, c):  # signs, then the coordinate -> 2 c - coordinate
        out = np.asarray(x, dtype=np.float64) * signs
        out[..., i] += 2.0 * c
        return out

    t = np.array(tasks, dtype=np.float64, copy=True)
    for name, sl in SLICES.items():
        t[:, sl] = flip(tasks[:, sl], s_uav if name.startswith("uav") else s_ugv, c)
    if x_uav is None and x_ugv is None:
        return t
    return t, flip(x_uav, s_uav, c[:, None]), flip(x_ugv, s_ugv, c[:, None])


def target_signs(axis: str) -> np.ndarray:
    """``(17,)``: how a relative-frame target vector changes under the reflection (dt does not)."""
    _, s_uav, s_ugv, _ = MIRRORS[axis]
    return np.concatenate([s_uav, s_ugv, [1.0]])


def reflection_group(axes) -> list[tuple[str, ...]]:
    """Every combination of ``axes`` (the group they generate): ``["x", "y"] -> [(), (x,), (y,), (x, y)]``."""
    axes = tuple(axes)
    for a in axes:
        if a not in MIRRORS:
            raise ValueError(f"unknown reflection {a!r}; known: {sorted(MIRRORS)}")
    if len(set(axes)) != len(axes):
        raise ValueError(f"reflections repeat: {list(axes)}")
    return [tuple(a for j, a in enumerate(axes) if m >> j & 1) for m in range(1 << len(axes))]


def mirror_y(tasks: np.ndarray, x_uav: np.ndarray, x_ugv: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """The missions reflected about the line ``y = y_uav,0`` (their anchor's): ``y, roll, yaw, v_y,
    w_x, w_z`` of the UAV and ``y, v_y`` of the UGV change sign about it; dt is unchanged.

    The NLP is symmetric under this reflection (see :data:`MIRRORS`), so a mirrored optimum is an
    optimum of the mirrored task: extra training data at no solver cost.
    """
    return reflect(tasks, x_uav, x_ugv, "y")
