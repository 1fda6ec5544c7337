"""Data processing for the surrogate (docs/formulation.md §4): the UAV-anchored relative frame and z-scores.

Anchor ``a = [x_uav(0), y_uav(0)]``; the x and y of both robots in every state are shifted by
``-a``, altitudes stay absolute. Inputs are the relative tasks ``tau_rel (32)``, followed by the anchor itself
(34) where the objective is not translation-invariant (:func:`jaxho.cost.translation_invariant`: the
paper's literal ``Q = I`` weights the UAV's absolute position), followed, for a scenes model
(``[surrogate] obstacle_slots = M > 0``), by ``M`` obstacle slots of 6 (:func:`obstacle_features`); targets ``Y (N, 17)`` with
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


#: per obstacle slot: [x - a_x, y - a_y, radius, vx, vy, present]
SLOT = 6
#: ... and, for a model told the sides (``[surrogate] obstacle_sides``), the UAV's and the UGV's winding about it
#: (:func:`jaxho.corridor.windings`), carried as two more columns of the obstacle rows
SIDES = 2


def input_dim(nlp: NLPConfig, slots: int = 0, sides: bool = False) -> int:
    """The width of the networks' input for the objective of ``nlp``: 32, or 34 with the anchor, plus
    ``SLOT`` (``+ SIDES`` with ``sides``) per obstacle slot."""
    return TASK_DIM + (0 if translation_invariant(nlp) else ANCHOR.stop - ANCHOR.start) + (SLOT + SIDES * sides) * slots


def with_windings(tasks: np.ndarray, obstacles: np.ndarray, cfg) -> np.ndarray:
    """Padded obstacle rows ``(n, slots, 5)`` with each real row's windings appended (``(n, slots, 7)``): the sides
    the cold start's corridor passes it on, UAV then UGV (:func:`jaxho.corridor.windings`); padding stays zeros."""
    from ..corridor import windings

    obstacles = np.asarray(obstacles, dtype=np.float64)
    out = np.concatenate([obstacles, np.zeros(obstacles.shape[:-1] + (SIDES,))], axis=-1)
    for i, (task, ob) in enumerate(zip(tasks, obstacles)):
        real = ob[:, 2] > 0
        if real.any():
            out[i, real, 5:] = windings(task, ob[real], cfg)
    return out


def obstacle_features(tasks: np.ndarray, obstacles, slots: int) -> np.ndarray:
    """``(n, slots * 6)``: each task's obstacles in its relative frame, nearest to the anchor first.

    A fixed list of padded slots rather than a set encoder: a scene has at most ``obstacles.max`` (4)
    obstacles, so ``slots`` rows of ``[x - a_x, y - a_y, radius, vx, vy, 1]`` (zeros for an empty slot,
    whose last entry says it is empty) give the encoder every obstacle at a small fixed width, and the
    order (by distance from the UAV's start at t = 0) makes the input independent of the order the user
    lists them in. ``obstacles``: ``None`` (empty worlds), one ``(m, 5)`` array for every task, an
    ``(n, m, 5)`` array, or a sequence of ``n`` arrays ``(m_i, 5)``; rows of zeros radius are padding.
    More obstacles than slots is a ``ValueError``."""
    tasks = np.asarray(tasks, dtype=np.float64)
    n = len(tasks)
    width = 5 if obstacles is None else int(np.shape(obstacles[0] if not isinstance(obstacles, np.ndarray) else obstacles)[-1])
    slot = SLOT + width - 5  # rows with windings (7 columns) fill slots of SLOT + SIDES
    out = np.zeros((n, slots, slot))
    if obstacles is None or slots == 0:
        if obstacles is not None and _count(obstacles, n).max(initial=0) > 0:
            raise ValueError("this model sees no obstacles (obstacle_slots = 0); predict without them")
        return out.reshape(n, slots * slot)
    per = _per_task(obstacles, n, width)
    a = anchor(tasks)
    for i, ob in enumerate(per):
        ob = ob[ob[:, 2] > 0]  # padding rows (radius 0) are no obstacles
        if len(ob) > slots:
            raise ValueError(f"task {i} has {len(ob)} obstacles, more than this model's {slots} slots")
        rel = ob.copy()
        rel[:, :2] -= a[i]
        rel = rel[np.argsort(np.hypot(rel[:, 0], rel[:, 1]), kind="stable")]
        out[i, :len(rel), :5] = rel[:, :5]
        out[i, :len(rel), 5] = 1.0
        out[i, :len(rel), 6:] = rel[:, 5:]
    return out.reshape(n, slots * slot)


def _per_task(obstacles, n: int, width: int = 5) -> list[np.ndarray]:
    if isinstance(obstacles, np.ndarray) and obstacles.ndim == 2 or (
            not isinstance(obstacles, np.ndarray) and len(obstacles) and np.ndim(obstacles[0]) == 1):
        ob = np.asarray(obstacles, dtype=np.float64).reshape(-1, width)
        return [ob] * n
    per = [np.asarray(o, dtype=np.float64).reshape(-1, width) for o in obstacles]
    if len(per) != n:
        raise ValueError(f"obstacles for {len(per)} tasks, but {n} tasks")
    return per


def _count(obstacles, n: int) -> np.ndarray:
    width = int(np.shape(obstacles[0] if not isinstance(obstacles, np.ndarray) else obstacles)[-1])
    return np.array([int(np.sum(o[:, 2] > 0)) for o in _per_task(obstacles, n, width)])


def encoder_input(tasks: np.ndarray, nlp: NLPConfig, obstacles=None, slots: int = 0) -> np.ndarray:
    """``(n, 32) -> (n, input_dim(nlp, slots))``: the relative tasks, the anchor where the objective of
    ``nlp`` depends on where in the world the mission is (:func:`jaxho.cost.translation_invariant`),
    and ``slots`` obstacle slots (:func:`obstacle_features`)."""
    rel = tasks_to_relative(tasks)
    parts = [rel] if translation_invariant(nlp) else [rel, anchor(tasks)]
    if slots:
        parts.append(obstacle_features(tasks, obstacles, slots))
    elif obstacles is not None:
        obstacle_features(tasks, obstacles, 0)  # raises where there are obstacles
    return np.concatenate(parts, axis=-1)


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


def reflect_obstacles(tasks: np.ndarray, obstacles: np.ndarray, axis: str = "y") -> np.ndarray:
    """Obstacles ``(n, m, 5)`` of ``tasks`` reflected like :func:`reflect` reflects the tasks (about the
    anchor's line): the coordinate and its velocity change sign about it, and so do windings (rows of 7); padding rows
    stay padding."""
    i = MIRRORS[axis][0]
    c = anchor(tasks)[:, i]
    out = np.array(obstacles, dtype=np.float64, copy=True)
    real = out[..., 2] > 0
    out[..., i] = np.where(real, 2.0 * c[:, None] - out[..., i], 0.0)
    out[..., 3 + i] = -out[..., 3 + i]
    out[..., 5:] = -out[..., 5:]  # windings: a mirror image passes each obstacle on the other side
    return out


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
