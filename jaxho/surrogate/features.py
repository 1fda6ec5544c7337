"""Data processing for the surrogate (SPEC section 4): the UAV-anchored relative frame and z-scores.

Anchor ``a = [x_uav(0), y_uav(0)]``; the x and y of both robots in every state are shifted by
``-a``, altitudes stay absolute. Inputs are the relative tasks ``tau_rel (32)``; targets
``Y (N, 17)`` with ``y_k = [x_uav,k rel (12), x_ugv,k rel (4), dt_k]``, ``k = 0 .. N-1``.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ..tasks import SLICES, TASK_XY

# positions of the x, y coordinates in a target vector (TASK_XY: in a task)
Y_XY = np.array([0, 1, 12, 13])
UAV_Y = np.r_[0:12, 16]  # the UAV subnetwork's outputs: its state and dt
UGV_Y = np.r_[12:16, 16]  # the UGV subnetwork's outputs
D_Y = 17


def anchor(tasks: np.ndarray) -> np.ndarray:
    """``(..., 32) -> (..., 2)``: the UAV's start x, y."""
    return np.asarray(tasks)[..., 4:6]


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
    return Yabs[..., :12], Yabs[..., 12:16], Yabs[..., 16]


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


#: sign of each state entry under the reflection y -> -y: UAV [p, (roll, pitch, yaw), v, w_B], UGV [x, y, vx, vy]
UAV_MIRROR = np.array([1, -1, 1, -1, 1, -1, 1, -1, 1, -1, 1, -1], dtype=float)
UGV_MIRROR = np.array([1, -1, 1, -1], dtype=float)


def mirror_y(tasks: np.ndarray, x_uav: np.ndarray, x_ugv: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """The missions reflected about the line ``y = y_uav,0`` (their anchor's): ``y, roll, yaw, v_y,
    w_x, w_z`` of the UAV and ``y, v_y`` of the UGV change sign about it; dt is unchanged.

    The NLP is symmetric under this reflection up to the rotor mixer's yaw term, so a mirrored optimum
    is (nearly) an optimum of the mirrored task: extra training data at no solver cost.
    """
    y0 = anchor(tasks)[:, 1]

    def flip(x, signs, c):  # signs, then y -> 2 c - y
        out = x * signs
        out[..., 1] += 2.0 * c
        return out

    t = tasks.copy()
    for name, sl in SLICES.items():
        t[:, sl] = flip(tasks[:, sl], UAV_MIRROR if name.startswith("uav") else UGV_MIRROR, y0)
    return t, flip(x_uav, UAV_MIRROR, y0[:, None]), flip(x_ugv, UGV_MIRROR, y0[:, None])
