"""Batch feasibility checks of predicted (or any) trajectories, docs/formulation.md §6: one jitted, vmapped call.

:func:`check`: for each trajectory, the worst RK2 defect of every step (the model's step, with
``nlp.substeps`` sub-steps; with given inputs, or the inputs derived by finite-difference inverse
dynamics refined by Gauss-Newton on each RK2 step), the worst violation of the state, input and ``dt``
boxes, the handover distance at the handover index, and the start and goal errors against the task.

:func:`fidelity`: how far a plan is from the continuous dynamics it stands for. Per step, the distance
between node ``k+1``'s position and that of the continuous ODE integrated from node ``k`` with ``u_k``
held over ``dt_k`` (fine RK4); and the distance of the open-loop end (the plan's inputs flown from node
0) from node ``N``.

:func:`clearance`: how far a plan keeps both robots from a scene's obstacles (docs/formulation.md §2.1),
densely: each step is flown from its node with its input held (fine RK4, ``fidelity.substeps``
sub-steps), and every sub-step's x-y position is compared with every obstacle at that time.
"""

from __future__ import annotations

from dataclasses import dataclass, fields
from functools import lru_cache

import jax
import jax.numpy as jnp
import numpy as np

from .config import Config, load_config
from .dynamics import (
    discrete_steps,
    refine_inputs,
    rk4,
    uav_inputs_from_states,
    uav_ode,
    ugv_inputs_from_states,
    ugv_ode,
)
from .handover import distance_sq
from .layout import NU_UAV, NU_UGV
from .states import COLUMNS, TASK_DIM, UAV_DIM, UGV_DIM
from .tasks import SLICES


@dataclass
class Report:
    """Per-trajectory results of :func:`check`, each ``(B,)``; every figure is >= 0, 0 where it holds exactly.
    Units (also :data:`UNITS`):

    - ``defect_uav``, ``defect_ugv``: the largest ``|x_{k+1} - f_RK(x_k, u_k, dt_k)|`` over the steps and the state's
      entries, in that entry's unit: m (position), rad (attitude), m/s (velocity), rad/s (body rates).
    - ``state_violation``: how far the furthest state entry lies outside its box, in the entry's unit (as above).
    - ``input_violation``: how far the furthest input lies outside its box: N for a rotor thrust
      (``[0, uav.thrust_max]``) or the UGV's force, rad for the UGV's heading ``zeta``. Without given inputs they are
      derived from the states (unclipped), so this is the thrust (N) beyond the rotors' limit that the trajectory
      would need: a figure of tens of newtons says that its accelerations are far from flyable.
    - ``dt_violation``: s, how far the furthest step lies outside ``[nlp.dt_min, nlp.dt_max]``.
    - ``handover_distance``: m, the UAV's distance from the point ``nlp.handover_height`` above the UGV at the
      handover node ``handover_index`` (a node index, no unit).
    - ``start_error``, ``goal_error``: the largest ``|x - task|`` over both robots' start (node 0) or goal (node N)
      entries, in the entry's unit (as for the defects).
    """

    defect_uav: np.ndarray
    defect_ugv: np.ndarray
    state_violation: np.ndarray
    input_violation: np.ndarray
    dt_violation: np.ndarray
    handover_distance: np.ndarray
    handover_index: np.ndarray
    start_error: np.ndarray
    goal_error: np.ndarray

    #: each field's unit (see the class's docstring)
    UNITS = {"defect_uav": "the state entry's: m, rad, m/s or rad/s", "defect_ugv": "the state entry's: m or m/s",
             "state_violation": "the state entry's: m, rad, m/s or rad/s",
             "input_violation": "N (rotor thrust, UGV force) or rad (UGV heading zeta)", "dt_violation": "s",
             "handover_distance": "m", "handover_index": "node index", "start_error": "the state entry's: m, rad, m/s or rad/s",
             "goal_error": "the state entry's: m, rad, m/s or rad/s"}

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
    step_a, step_g = discrete_steps(cfg)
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


def _validated(expect: dict) -> None:
    """Each ``name: (array, shape)`` has that shape and finite entries; else ``ValueError`` naming it."""
    for name, (arr, shape) in expect.items():
        if arr.shape != shape:
            raise ValueError(f"{name} has shape {arr.shape}, expected {shape}")
        if not np.all(np.isfinite(arr)):
            raise ValueError(f"{name} contains NaN or inf")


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
    _validated(expect)
    k = np.full(B, -1, dtype=np.int64) if handover_index is None else np.asarray(handover_index, dtype=np.int64)
    if k.shape != (B,) or np.any(k >= N) or (handover_index is not None and np.any(k < 0)):
        raise ValueError(f"handover_index needs shape ({B},) with values in [0, {N - 1}]")
    outs = _checker(cfg, derive)(tasks, xa, xg, dt, ua, ug, k)
    return Report(*(np.asarray(o) for o in outs))


# ----------------------------------------------------------------------------- plan fidelity

@dataclass
class Fidelity:
    """How far ``B`` plans are from the continuous dynamics (docs/formulation.md §6), positions in metres.

    ``step_uav (B, N)``, ``step_ugv (B, N)``: per step ``k``, ``|p(Phi(x_k, u_k, dt_k)) - p(x_{k+1})|_2``
    with ``Phi`` the continuous ODE integrated over ``dt_k`` with ``u_k`` held (RK4,
    ``fidelity.substeps`` sub-steps) and ``p`` the position (UAV 3-D, UGV 2-D).
    ``open_loop_uav (B,)``, ``open_loop_ugv (B,)``: ``|p(x^ol_N) - p(x_N)|_2`` with ``x^ol_0 = x_0``,
    ``x^ol_{k+1} = Phi(x^ol_k, u_k, dt_k)``: where the plan's inputs, flown without feedback, end.
    ``tolerance``: the one-step error (m) :meth:`faithful` allows by default (``fidelity.tolerance``).
    """

    step_uav: np.ndarray
    step_ugv: np.ndarray
    open_loop_uav: np.ndarray
    open_loop_ugv: np.ndarray
    tolerance: float

    def __len__(self) -> int:
        return len(self.step_uav)

    @property
    def max_step_uav(self) -> np.ndarray:
        """``(B,)``: the largest one-step UAV position error of each plan."""
        return np.max(self.step_uav, axis=1)

    @property
    def max_step_ugv(self) -> np.ndarray:
        """``(B,)``: the largest one-step UGV position error of each plan."""
        return np.max(self.step_ugv, axis=1)

    @property
    def max_step(self) -> np.ndarray:
        """``(B,)``: the largest one-step position error of either robot."""
        return np.maximum(self.max_step_uav, self.max_step_ugv)

    def faithful(self, tol: float | None = None) -> np.ndarray:
        """``(B,)`` bool: every one-step position error of both robots at most ``tol`` (default
        :attr:`tolerance`). The open-loop error is reported, not thresholded: it grows with the
        horizon for any plan of an unstable robot flown without feedback."""
        return self.max_step <= (self.tolerance if tol is None else tol)

    def summary(self) -> str:
        """One line per plan set: max one-step errors per robot and the open-loop end errors (the worst
        plan's if ``B > 1``), in centimetres."""
        return (f"max one-step error UAV {100 * np.max(self.max_step_uav):.2f} cm, UGV "
                f"{100 * np.max(self.max_step_ugv):.2f} cm; open-loop end error UAV "
                f"{100 * np.max(self.open_loop_uav):.1f} cm, UGV {100 * np.max(self.open_loop_ugv):.1f} cm")

    @classmethod
    def undefined(cls, B: int, N: int, tolerance: float) -> Fidelity:
        """NaN everywhere: the fidelity of plans that have no finite values (a solve that crashed)."""
        nan = np.full((B, N), np.nan)
        return cls(nan, nan.copy(), np.full(B, np.nan), np.full(B, np.nan), tolerance)

    def plan(self, i: int) -> PlanFidelity:
        """Plan ``i``'s figures, as numbers (:class:`PlanFidelity`)."""
        return PlanFidelity(self.step_uav[i].copy(), self.step_ugv[i].copy(), float(self.open_loop_uav[i]),
                            float(self.open_loop_ugv[i]), self.tolerance)


@dataclass
class PlanFidelity:
    """One plan's :class:`Fidelity` (what ``Solution.fidelity`` holds), its figures as numbers, in metres:
    ``step_uav (N,)``, ``step_ugv (N,)`` the one-step position errors, ``open_loop_uav``, ``open_loop_ugv`` the
    open-loop end errors (floats), and the largest one-step errors :attr:`max_step_uav`, :attr:`max_step_ugv`
    (floats). NaN for a plan without finite values."""

    step_uav: np.ndarray
    step_ugv: np.ndarray
    open_loop_uav: float
    open_loop_ugv: float
    tolerance: float

    @property
    def max_step_uav(self) -> float:
        """The largest one-step UAV position error (m)."""
        return float(np.max(self.step_uav))

    @property
    def max_step_ugv(self) -> float:
        """The largest one-step UGV position error (m)."""
        return float(np.max(self.step_ugv))

    @property
    def max_step(self) -> float:
        """The largest one-step position error of either robot (m)."""
        return max(self.max_step_uav, self.max_step_ugv) if np.isfinite(self.max_step_uav + self.max_step_ugv) \
            else float("nan")

    def faithful(self, tol: float | None = None) -> bool:
        """Every one-step position error at most ``tol`` (default :attr:`tolerance`), as :meth:`Fidelity.faithful`."""
        return bool(self.max_step <= (self.tolerance if tol is None else tol))

    def summary(self) -> str:
        """The one line of :meth:`Fidelity.summary`; for a plan without finite values (a solve that ended in an
        error) that there is none to check, not NaN."""
        if not np.isfinite(self.max_step_uav + self.max_step_ugv + self.open_loop_uav + self.open_loop_ugv):
            return "undefined (the plan has no finite values)"
        return (f"max one-step error UAV {100 * self.max_step_uav:.2f} cm, UGV {100 * self.max_step_ugv:.2f} cm; "
                f"open-loop end error UAV {100 * self.open_loop_uav:.1f} cm, UGV {100 * self.open_loop_ugv:.1f} cm")


@lru_cache(maxsize=8)
def _fidelity_checker(cfg: Config):
    fine_a = rk4(lambda x, u: uav_ode(x, u, cfg.uav), cfg.fidelity.substeps)
    fine_g = rk4(lambda x, u: ugv_ode(x, u, cfg.ugv), cfg.fidelity.substeps)
    pa, pg = COLUMNS["uav"]["position"], COLUMNS["ugv"]["position"]

    def robot(fine, pos, xs, us, dt):
        one = jnp.linalg.norm(jax.vmap(fine)(xs[:-1], us, dt)[:, pos] - xs[1:, pos], axis=-1)  # (N,)
        end, _ = jax.lax.scan(lambda x, inp: (fine(x, *inp), None), xs[0], (us, dt))
        return one, jnp.linalg.norm(end[pos] - xs[-1, pos])

    def one(xa, xg, ua, ug, dt):
        sa, ea = robot(fine_a, pa, xa, ua, dt)
        sg, eg = robot(fine_g, pg, xg, ug, dt)
        return sa, sg, ea, eg

    return jax.jit(jax.vmap(one))


def fidelity(x_uav, x_ugv, u_uav, u_ugv, dt, cfg: Config | None = None) -> Fidelity:
    """The fidelity of ``B`` plans at once (one jitted, vmapped call; :class:`Fidelity`).

    ``x_uav (B, N+1, 12)``, ``x_ugv (B, N+1, 4)``, ``u_uav (B, N, 4)``, ``u_ugv (B, N, 2)``, ``dt (B, N)``;
    the fine integration and the default tolerance are ``cfg.fidelity``'s. Wrong shapes or non-finite
    entries raise ``ValueError`` naming the argument.
    """
    cfg = cfg or load_config()
    N = cfg.nlp.horizon
    xa, xg, ua, ug, dt = (np.asarray(v, dtype=np.float64) for v in (x_uav, x_ugv, u_uav, u_ugv, dt))
    B = len(xa) if xa.ndim else 0
    _validated({"x_uav": (xa, (B, N + 1, UAV_DIM)), "x_ugv": (xg, (B, N + 1, UGV_DIM)),
                "u_uav": (ua, (B, N, NU_UAV)), "u_ugv": (ug, (B, N, NU_UGV)), "dt": (dt, (B, N))})
    outs = _fidelity_checker(cfg)(xa, xg, ua, ug, dt)
    return Fidelity(*(np.asarray(o) for o in outs), tolerance=cfg.fidelity.tolerance)


# ----------------------------------------------------------------------------- obstacle clearance

@dataclass
class Clearance:
    """How far ``B`` plans keep each robot from their obstacles, densely (docs/formulation.md §2.1), in
    metres: ``uav (B,)``, ``ugv (B,)`` the smallest ``|p(t) - c_j(t)| - radius_j - robot radius`` over
    every fine sub-step of every step and every obstacle (``inf`` without obstacles; negative = inside),
    and ``time_uav``, ``time_ugv (B,)`` the mission times where they occur."""

    uav: np.ndarray
    ugv: np.ndarray
    time_uav: np.ndarray
    time_ugv: np.ndarray

    def __len__(self) -> int:
        return len(self.uav)

    @property
    def worst(self) -> np.ndarray:
        """``(B,)``: the smaller of the two robots' clearances."""
        return np.minimum(self.uav, self.ugv)

    def clear(self, tol: float = 0.01) -> np.ndarray:
        """``(B,)`` bool: neither robot closer than ``tol`` inside an obstacle."""
        return self.worst >= -tol

    def plan(self, i: int) -> PlanClearance:
        """Plan ``i``'s figures, as numbers (:class:`PlanClearance`)."""
        return PlanClearance(float(self.uav[i]), float(self.ugv[i]), float(self.time_uav[i]), float(self.time_ugv[i]))


@dataclass
class PlanClearance:
    """One plan's :class:`Clearance` (what ``Solution.clearance`` holds), its figures as numbers: ``uav``, ``ugv``
    each robot's smallest clearance (m; ``inf`` without obstacles, negative = inside), ``time_uav``, ``time_ugv``
    the mission times where they occur (s) and :attr:`worst` the smaller clearance. NaN for a plan without
    finite values."""

    uav: float
    ugv: float
    time_uav: float
    time_ugv: float

    @property
    def worst(self) -> float:
        """The smaller of the two robots' clearances (m; NaN if either is)."""
        return float(np.minimum(self.uav, self.ugv))

    def clear(self, tol: float = 0.01) -> bool:
        """Neither robot closer than ``tol`` inside an obstacle, as :meth:`Clearance.clear`."""
        return bool(self.worst >= -tol)


@lru_cache(maxsize=8)
def _clearance_checker(cfg: Config):
    s = cfg.fidelity.substeps
    pa, pg = COLUMNS["uav"]["position"], COLUMNS["ugv"]["position"]
    odes = {"uav": lambda x, u: uav_ode(x, u, cfg.uav), "ugv": lambda x, u: ugv_ode(x, u, cfg.ugv)}

    def dense(ode, pos, xs, us, dt):
        """``(N, s+1, 2)`` x-y positions and ``(N, s+1)`` times: each step flown from its node, u held."""
        t0 = jnp.concatenate([jnp.zeros(1), jnp.cumsum(dt)[:-1]])

        def step(x, u, h):
            def sub(x, _):
                k1 = ode(x, u)
                k2 = ode(x + 0.5 * h * k1, u)
                k3 = ode(x + 0.5 * h * k2, u)
                k4 = ode(x + h * k3, u)
                x = x + (h / 6.0) * (k1 + 2.0 * k2 + 2.0 * k3 + k4)
                return x, x[pos][:2]

            _, path = jax.lax.scan(sub, x, None, length=s)
            return jnp.concatenate([x[pos][:2][None], path])

        paths = jax.vmap(step)(xs[:-1], us, dt / s)
        times = t0[:, None] + dt[:, None] * jnp.arange(s + 1)[None] / s
        return paths, times

    def robot_clearance(paths, times, obs, mask, rho):
        c = obs[:, None, None, :2] + times[None, :, :, None] * obs[:, None, None, 3:5]  # (m, N, s+1, 2)
        gap = jnp.linalg.norm(paths[None] - c, axis=-1) - obs[:, 2, None, None] - rho
        gap = jnp.where(mask[:, None, None], gap, jnp.inf)
        i = jnp.argmin(gap)
        return gap.reshape(-1)[i], jnp.broadcast_to(times[None], gap.shape).reshape(-1)[i]

    def one(xa, xg, ua, ug, dt, obs, mask):
        out = []
        for robot, pos, xs, us in (("uav", pa, xa, ua), ("ugv", pg, xg, ug)):
            paths, times = dense(odes[robot], pos, xs, us, dt)
            rho = cfg.obstacles.uav_radius if robot == "uav" else cfg.obstacles.ugv_radius
            out.append(robot_clearance(paths, times, obs, mask, rho))
        return out[0][0], out[1][0], out[0][1], out[1][1]

    return jax.jit(jax.vmap(one))


def clearance(x_uav, x_ugv, u_uav, u_ugv, dt, obstacles, mask=None, cfg: Config | None = None) -> Clearance:
    """The dense obstacle clearance of ``B`` plans at once (one jitted, vmapped call; :class:`Clearance`).

    Plans as for :func:`fidelity`; ``obstacles (B, m, 5)`` rows ``[x, y, radius, vx, vy]``, ``mask (B, m)``
    which of them are present (default all; plans of different scenes pad to one ``m``). Wrong shapes or
    non-finite entries raise ``ValueError`` naming the argument.
    """
    cfg = cfg or load_config()
    N = cfg.nlp.horizon
    xa, xg, ua, ug, dt = (np.asarray(v, dtype=np.float64) for v in (x_uav, x_ugv, u_uav, u_ugv, dt))
    ob = np.asarray(obstacles, dtype=np.float64)
    B = len(xa) if xa.ndim else 0
    m = ob.shape[1] if ob.ndim == 3 else -1
    mk = np.ones((B, max(m, 0)), dtype=bool) if mask is None else np.asarray(mask, dtype=bool)
    _validated({"x_uav": (xa, (B, N + 1, UAV_DIM)), "x_ugv": (xg, (B, N + 1, UGV_DIM)),
                "u_uav": (ua, (B, N, NU_UAV)), "u_ugv": (ug, (B, N, NU_UGV)), "dt": (dt, (B, N)),
                "obstacles": (ob, (B, max(m, 0), 5))})
    if mk.shape != (B, m):
        raise ValueError(f"mask has shape {mk.shape}, expected {(B, m)}")
    if m == 0:
        inf = np.full(B, np.inf)
        return Clearance(inf, inf.copy(), np.full(B, np.nan), np.full(B, np.nan))
    outs = _clearance_checker(cfg)(xa, xg, ua, ug, dt, ob, mk)
    return Clearance(*(np.asarray(o) for o in outs))
