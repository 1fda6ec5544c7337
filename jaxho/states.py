"""The state vectors: names and column groups of the UAV (12) and UGV (4) states, the task (32), the surrogate's target (17).

One table for every module that slices these vectors (docs/formulation.md §1, §3, §4)::

    x_uav = [x, y, z, phi, theta, psi, vx, vy, vz, wx, wy, wz]     (12)  position, attitude, velocity, body rates
    x_ugv = [x, y, vx, vy]                                          (4)   position, velocity
    tau   = [x_ugv(0) (4), x_uav(0) (12), x_ugv(N) (4), x_uav(N) (12)]   (32)  the task, the paper's order
    y_k   = [x_uav,k (12), x_ugv,k (4), dt_k]                        (17)  the surrogate's target, k = 0 .. N-1

Either robot's state starts with its horizontal position ``x, y`` (:data:`HORIZONTAL`); the UAV's third
entry is its altitude (:data:`UAV_Z`). ``p' = v`` holds between each robot's ``position`` and ``velocity``.
"""

from __future__ import annotations

import numpy as np

UAV_NAMES: tuple[str, ...] = ("x", "y", "z", "phi", "theta", "psi", "vx", "vy", "vz", "wx", "wy", "wz")
UGV_NAMES: tuple[str, ...] = ("x", "y", "vx", "vy")
UAV_DIM = len(UAV_NAMES)  # 12
UGV_DIM = len(UGV_NAMES)  # 4
#: per robot, its state's entries and their number
STATE_NAMES = {"uav": UAV_NAMES, "ugv": UGV_NAMES}
STATE_DIMS = {"uav": UAV_DIM, "ugv": UGV_DIM}
#: per robot, its state's column groups
COLUMNS: dict[str, dict[str, slice]] = {
    "uav": {"position": slice(0, 3), "attitude": slice(3, 6), "velocity": slice(6, 9), "body_rates": slice(9, 12)},
    "ugv": {"position": slice(0, 2), "velocity": slice(2, 4)},
}
#: the horizontal position ``x, y`` in either robot's state
HORIZONTAL = slice(0, 2)
#: the UAV's altitude in its state
UAV_Z = UAV_NAMES.index("z")

#: the task's four states in order: (name, robot)
TASK_PARTS: tuple[tuple[str, str], ...] = (("ugv_start", "ugv"), ("uav_start", "uav"), ("ugv_goal", "ugv"),
                                           ("uav_goal", "uav"))
TASK_DIM = sum(STATE_DIMS[robot] for _, robot in TASK_PARTS)  # 32

#: the target vector ``y_k``: each robot's state, then the step
Y_STATES = {"uav": slice(0, UAV_DIM), "ugv": slice(UAV_DIM, UAV_DIM + UGV_DIM)}
DT_COL = UAV_DIM + UGV_DIM  # 16
D_Y = DT_COL + 1  # 17
#: the target columns each subnetwork predicts: its robot's state and dt
UAV_Y = np.r_[Y_STATES["uav"], DT_COL]
UGV_Y = np.r_[Y_STATES["ugv"], DT_COL]
#: the x, y of both robots in a target vector
Y_XY = np.concatenate([np.arange(D_Y)[Y_STATES[r]][HORIZONTAL] for r in ("uav", "ugv")])


def rms(a, b) -> np.ndarray:
    """Root mean square over the nodes (axis -2) of the Euclidean error (axis -1)."""
    return np.sqrt(np.mean(np.sum((np.asarray(a) - np.asarray(b)) ** 2, axis=-1), axis=-1))


def position_rmse(x, x_ref, robot: str) -> np.ndarray:
    """Per trajectory, the :func:`rms` of ``robot``'s position error: 3-D for the UAV (``x (..., N+1, 12)``),
    2-D for the UGV (``(..., N+1, 4)``)."""
    pos = COLUMNS[robot]["position"]
    return rms(np.asarray(x)[..., pos], np.asarray(x_ref)[..., pos])
