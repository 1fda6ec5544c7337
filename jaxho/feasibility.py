"""Batch feasibility checks of predicted (or any) trajectories, docs/formulation.md §6: one jitted, vmapped call.

For each trajectory: the worst RK2 defect of every step (with given inputs, or the inputs derived by
finite-difference inverse dynamics refined by Gauss-Newton on each RK2 step), the worst violation of the state, input and ``dt`` boxes, the
handover distance at the handover index, and the start and goal errors against the task.
"""

from __future__ import annotations

from dataclasses import dataclass, fields
from functools import lru_cache

import jax
import jax.numpy as jnp
import numpy as np

from .config import Config, load_config
from .dynamics import (
    refine_inputs,
    uav_inputs_from_states,
    uav_step,
    ugv_inputs_from_states,
    ugv_step,
)
from .handover import distance_sq
from .layout import NU_UAV, NU_UGV
from .states import TASK_DIM, UAV_DIM, UGV_DIM
from .tasks import SLICES


@dataclass
class Report:
    """Per-trajectory results, each ``(B,)``."""

    defect_uav: np.ndarray
    defect_ugv: np.ndarray
    state_violation: np.ndarray
    input_violation: np.ndarray
    dt_violation: np.ndarray
    handover_distance: np.ndarray
    handover_index: np.ndarray
    start_error: np.ndarray
    goal_error: np.ndarray

    def __len__(self) -> int:
        return len(self.defect_uav)

    @property
    def worst(self) -> np.ndarray:
        """Per trajectory, the largest RK2 defect, box violation or start/goal error."""
        return np.max(np.stack([self.defect_uav, self.defect_ugv, self.state_violation, self.input_violation,
                                self.dt_violation, self.start_error, self.goal_error]), axis=0)

    def feasible(self, tol: float = 1e-6, handover_radius: float | None = None) -> np.ndarray:
        """Dynamics, boxes, start and goal within ``tol`` (and, if given, the handover distance within
        ``handover_radius``; the NLP's is ``sqrt(nu_max + delta_c)`` with the relaxed complementarity)."""
        ok = self.worst <= tol
        if handover_radius is not None:
            ok &= self.handover_distance <= handover_radius + tol
        return ok

    def summary(self, tol: float = 1e-6) -> dict[str, dict[str, float]]:
        out = {}
        for f in fields(self):
            if f.name == "handover_index":
                continue
            v = getattr(self, f.name)
            out[f.name] = {"mean": float(np.mean(v)), "median": float(np.median(v)), "max": float(np.max(v))}
        out["feasible_fraction"] = {"value": float(np.mean(self.feasible(tol)))}
        return out


def _box_violation(x, lo, hi):
    return jnp.max(jnp.maximum(jnp.maximum(lo - x, x - hi), 0.0))


@lru_cache(maxsize=8)
def _checker(cfg: Config, derive: bool):
    u, g, n = cfg.uav, cfg.ugv, cfg.nlp
    step_a, step_g = uav_step(u), ugv_step(g)
    lo_a, hi_a = jnp.array(u.state_min), jnp.array(u.state_max)
    lo_g, hi_g = jnp.array(g.state_min), jnp.array(g.state_max)
    lo_ug = jnp.array([g.force_min, g.zeta_min])
    hi_ug = jnp.array([g.force_max, g.zeta_max])

    def one(task, xa, xg, dt, ua, ug, k):
        if derive:
            ua = refine_inputs(step_a, xa, uav_inputs_from_states(xa, dt, u), dt)
            ug = refine_inputs(step_g, xg, ugv_inputs_from_states(xg, dt, g), dt)
        da = xa[1:] - jax.vmap(step_a)(xa[:-1], ua, dt)
        dg = xg[1:] - jax.vmap(step_g)(xg[:-1], ug, dt)
        d = distance_sq(xa[:-1], xg[:-1], n.handover_height)
        k = jnp.where(k < 0, jnp.argmin(d), k)
        start = jnp.concatenate([xg[0] - task[SLICES["ugv_start"]], xa[0] - task[SLICES["uav_start"]]])
        goal = jnp.concatenate([xg[-1] - task[SLICES["ugv_goal"]], xa[-1] - task[SLICES["uav_goal"]]])
        return (jnp.max(jnp.abs(da)), jnp.max(jnp.abs(dg)),
                jnp.maximum(_box_violation(xa, lo_a, hi_a), _box_violation(xg, lo_g, hi_g)),
                jnp.maximum(_box_violation(ua, u.thrust_min, u.thrust_max), _box_violation(ug, lo_ug, hi_ug)),
                _box_violation(dt, n.dt_min, n.dt_max), jnp.sqrt(d[k]), k,
                jnp.max(jnp.abs(start)), jnp.max(jnp.abs(goal)))

    return jax.jit(jax.vmap(one))


def check(tasks, x_uav, x_ugv, dt, u_uav=None, u_ugv=None, handover_index=None, cfg: Config | None = None) -> Report:
    """Check ``B`` trajectories at once.

    ``tasks (B, 32)``, ``x_uav (B, N+1, 12)``, ``x_ugv (B, N+1, 4)``, ``dt (B, N)``; ``u_uav (B, N, 4)`` and
    ``u_ugv (B, N, 2)`` optional (both or neither; derived from the states when absent);
    ``handover_index (B,)`` optional (default ``argmin_k d_k``).
    """
    cfg = cfg or load_config()
    N = cfg.nlp.horizon
    tasks = np.asarray(tasks, dtype=np.float64)
    xa, xg, dt = (np.asarray(v, dtype=np.float64) for v in (x_uav, x_ugv, dt))
    B = len(tasks)
    expect = {"tasks": (tasks, (B, TASK_DIM)), "x_uav": (xa, (B, N + 1, UAV_DIM)), "x_ugv": (xg, (B, N + 1, UGV_DIM)),
              "dt": (dt, (B, N))}
    if (u_uav is None) != (u_ugv is None):
        raise ValueError("give both u_uav and u_ugv, or neither (then they are derived from the states)")
    derive = u_uav is None
    ua = np.zeros((B, N, NU_UAV)) if derive else np.asarray(u_uav, dtype=np.float64)
    ug = np.zeros((B, N, NU_UGV)) if derive else np.asarray(u_ugv, dtype=np.float64)
    expect.update({"u_uav": (ua, (B, N, NU_UAV)), "u_ugv": (ug, (B, N, NU_UGV))})
    for name, (arr, shape) in expect.items():
        if arr.shape != shape:
            raise ValueError(f"{name} has shape {arr.shape}, expected {shape}")
        if not np.all(np.isfinite(arr)):
            raise ValueError(f"{name} contains NaN or inf")
    k = np.full(B, -1, dtype=np.int64) if handover_index is None else np.asarray(handover_index, dtype=np.int64)
    if k.shape != (B,) or np.any(k >= N) or (handover_index is not None and np.any(k < 0)):
        raise ValueError(f"handover_index needs shape ({B},) with values in [0, {N - 1}]")
    outs = _checker(cfg, derive)(tasks, xa, xg, dt, ua, ug, k)
    return Report(*(np.asarray(o) for o in outs))
