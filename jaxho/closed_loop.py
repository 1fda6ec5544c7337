"""Flying plans in the simulated world (docs/formulation.md §10): the plant of :mod:`jaxho.plant`
driven by the feedback of :mod:`jaxho.tracking`.

:func:`fly` follows one plan without replanning (the building block, and the check that the simulator
reproduces a plan); closed-loop replanning around moving obstacles is issue 18's next part.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from .config import Config, load_config
from .plant import ObstacleWorld, Wind, plant_steps  # noqa: F401  (ObstacleWorld: re-exported)
from .tracking import Plan, Tracker


@dataclass
class Flight:
    """A simulated flight at the plant's rate: times ``t (K+1,)``, states ``x_uav (K+1, 12)``,
    ``x_ugv (K+1, 4)``, the inputs applied ``u_uav (K, 4)``, ``u_ugv (K, 2)`` and the wind ``(K, 3)``."""

    t: np.ndarray
    x_uav: np.ndarray
    x_ugv: np.ndarray
    u_uav: np.ndarray
    u_ugv: np.ndarray
    wind: np.ndarray

    def at(self, times) -> tuple[np.ndarray, np.ndarray]:
        """The states at the flight's samples nearest to ``times`` (a plan's node times are samples)."""
        i = np.clip(np.searchsorted(self.t, np.asarray(times) - 1e-9), 0, len(self.t) - 1)
        return self.x_uav[i], self.x_ugv[i]


class Simulator:
    """The plant, its disturbances and the tracker, stepped forward plan segment by plan segment; the wind
    and the random stream persist across segments (a flight is a function of its seed)."""

    def __init__(self, cfg: Config, seed: int = 0, disturbances: bool = True, feedback: bool = True):
        c = cfg.closed_loop
        self.cfg, self.disturbances, self.feedback = cfg, disturbances, feedback
        self.rng = np.random.default_rng(seed)
        self.wind = Wind(np.asarray(c.wind_std) * disturbances, c.wind_tau, self.rng)
        self.steps = plant_steps(cfg)
        self.tracker = Tracker(cfg)

    def advance(self, plan: Plan, t0: float, duration: float, x_uav, x_ugv) -> Flight:
        """Follow ``plan`` from time ``t0`` and the states ``x_uav``, ``x_ugv`` for ``duration`` seconds."""
        c = self.cfg.closed_loop
        ts = _grid(plan, duration, c.rate, t0)
        step_a, step_g = self.steps
        xa, xg = np.array(x_uav, dtype=np.float64), np.array(x_ugv, dtype=np.float64)
        XA, XG, UA, UG, W = [xa], [xg], [], [], []
        for k in range(len(ts) - 1):
            h = ts[k + 1] - ts[k]
            ua, ug = self.tracker.control(plan, ts[k], xa, xg, self.feedback)
            force = self.wind.force.copy()
            noise = c.ugv_force_noise * self.disturbances * self.rng.standard_normal(2)  # a force added in the plant
            xa = np.asarray(step_a(xa, ua, force, h))
            xg = np.asarray(step_g(xg, ug, noise, h))
            self.wind.advance(h)
            XA.append(xa), XG.append(xg), UA.append(ua), UG.append(ug), W.append(force)
        return Flight(ts, np.array(XA), np.array(XG), np.array(UA).reshape(-1, 4), np.array(UG).reshape(-1, 2),
                      np.array(W).reshape(-1, 3))


def fly(plan, cfg: Config | None = None, seed: int = 0, duration: float | None = None, feedback: bool = True,
        disturbances: bool = True, x_uav0=None, x_ugv0=None) -> Flight:
    """Fly ``plan`` (a :class:`~jaxho.tracking.Plan` or a solution) from its start (or ``x_uav0``,
    ``x_ugv0``) for ``duration`` (default: to its end) at ``closed_loop.rate``: the plan's input of each
    step plus feedback (``feedback``), with the configured disturbances (``disturbances``: or none)."""
    cfg = cfg or load_config()
    plan = plan if isinstance(plan, Plan) else Plan.of(plan)
    T = plan.end - plan.t0 if duration is None else float(duration)
    sim = Simulator(cfg, seed, disturbances, feedback)
    return sim.advance(plan, plan.t0, T, plan.x_uav[0] if x_uav0 is None else x_uav0,
                       plan.x_ugv[0] if x_ugv0 is None else x_ugv0)


def _grid(plan: Plan, duration: float, rate: float, t0: float | None = None) -> np.ndarray:
    """The plant's sample times over ``[t0, t0 + duration]`` (``t0`` default the plan's start): steps of at
    most ``1 / rate``, with every node time of the plan a sample, so that its input switches exactly at its nodes."""
    t0 = plan.t0 if t0 is None else float(t0)
    t1 = t0 + duration
    knots = np.unique(np.concatenate([[t0, t1], plan.times[(plan.times > t0) & (plan.times < t1)]]))
    out = [np.array([t0])]
    for a, b in zip(knots[:-1], knots[1:]):
        n = max(1, int(np.ceil((b - a) * rate - 1e-9)))
        out.append(a + (b - a) * np.arange(1, n + 1) / n)
    return np.concatenate(out)



@dataclass
class Replan:
    """One replan: when, which start succeeded (``"shifted"``, ``"surrogate"``, ``"cold"``; ``"none"``:
    every start failed or the replan was skipped and the previous plan is kept), the attempts' total
    iterations and solve time, and with ``compare_cold`` the cold solve's on the same states."""

    t: float
    source: str
    iterations: int
    solve_time: float
    status: str
    handed_over: bool
    attempts: list = field(default_factory=list)  # (source, status, iterations, solve time) of each try
    cold_solve_time: float = float("nan")
    cold_iterations: int = -1
    cold_status: str = ""
    note: str = ""


@dataclass
class ClosedLoop:
    """A mission flown closed loop (:func:`simulate`)."""

    success: bool
    collision: bool
    handover_error: float  # m: the closest approach to the point above the UGV before the handover (NaN: none)
    handover_time: float  # s (NaN: none)
    goal_error: float  # m: the UAV's distance from its goal at the end
    clearance: float  # m: the flown path's smallest distance to an obstacle's surface (inf: no obstacles)
    t: np.ndarray
    x_uav: np.ndarray
    x_ugv: np.ndarray
    replans: list[Replan]
    plans: list[Plan]
    obstacles: np.ndarray  # (len(t), m, 2) the obstacles' true centres at the flight's samples
    radii: np.ndarray  # (m,)

    def summary(self) -> str:
        warm = [r for r in self.replans if r.source != "none"]
        times = np.array([r.solve_time for r in warm]) if warm else np.array([np.nan])
        src = {s: sum(r.source == s for r in self.replans) for s in ("shifted", "surrogate", "cold", "none")}
        line = (f"{'success' if self.success else 'FAILED'}: handover error {self.handover_error:.3f} m at "
                f"{self.handover_time:.2f} s, goal error {self.goal_error:.3f} m, clearance {self.clearance:+.3f} m"
                f"{' COLLISION' if self.collision else ''}, mission {self.t[-1]:.2f} s\n{len(self.replans)} replans "
                f"{src}; solve time median {np.median(times):.3f} s, p95 {np.percentile(times, 95):.3f} s, max {times.max():.3f} s")
        cold = np.array([r.cold_solve_time for r in self.replans if np.isfinite(r.cold_solve_time)])
        if cold.size:
            both = [r for r in self.replans if np.isfinite(r.cold_solve_time) and r.source != "none"]
            ratio = np.median([r.cold_solve_time / r.solve_time for r in both]) if both else np.nan
            line += f"; cold on the same states: median {np.median(cold):.3f} s (median ratio {ratio:.1f}x)"
        return line


def _shifted_duals(sol, s: np.ndarray, layout) -> tuple[np.ndarray, np.ndarray]:
    """A solution's multipliers moved like its plan (:meth:`~jaxho.tracking.Plan.shifted`): each field's
    bound multipliers and each stage's row multipliers taken at the fractional node indices ``s``; rows
    after the stages (a scene's) as they are."""
    from .layout import CONSTRAINTS_PER_STAGE
    from .tracking import resample

    N = layout.N
    fields = layout.unpack(np.asarray(sol.lam_x)[:layout.n_w])
    lam_x = layout.pack({k: resample(v, s[:len(v)]) for k, v in fields.items()})
    g = np.asarray(sol.lam_g, dtype=np.float64)
    n = N * CONSTRAINTS_PER_STAGE
    stages = resample(g[:n].reshape(N, CONSTRAINTS_PER_STAGE), s[:N]).ravel()
    return lam_x, np.concatenate([stages, g[n:]])


def _clip_task(task: np.ndarray, cfg: Config) -> tuple[np.ndarray, bool]:
    from .tasks import task_box

    lo, hi = task_box(cfg)
    clipped = np.clip(task, lo, hi)
    return clipped, bool(np.any(clipped != task))


def simulate(task, obstacles=None, seed: int = 0, surrogate="default", planner=None, compare_cold: bool = False,
             cfg: Config | None = None, max_time: float | None = None, **overrides) -> ClosedLoop:
    """Fly the mission ``task`` closed loop among ``obstacles`` (rows at ``t = 0``, moving as
    :class:`~jaxho.plant.ObstacleWorld` says) with the disturbances of ``[closed_loop]`` (``overrides``
    replace its keys, e.g. ``wind_std=[0, 0, 0]``), replanning as the module's docstring says.

    ``surrogate``: a model (or its name) for the first plan and the fallback; ``None``: none. ``planner``:
    a :class:`~jaxho.HandoverPlanner` of ``cfg`` to reuse. ``compare_cold``: also solve every replan cold
    on the same states (``Replan.cold_solve_time``). ``max_time`` (default ``2 N dt_max``) ends a
    mission that has not finished.
    """
    from .guess import Guess, from_trajectories
    from .obstacles import ObstacleError, robot_radius, validate_obstacles
    from .planner import HandoverPlanner
    from .tasks import SLICES, validate_task

    cfg = cfg or load_config()
    if overrides:
        cfg = cfg.replace(closed_loop=overrides)
    c, N = cfg.closed_loop, cfg.nlp.horizon
    task = validate_task(task, cfg)
    planner = planner or HandoverPlanner(cfg)
    if isinstance(surrogate, str):
        from .surrogate import Surrogate

        surrogate = Surrogate.load(surrogate)
    max_time = 2 * N * cfg.nlp.dt_max if max_time is None else float(max_time)
    rows0 = None if obstacles is None or not len(obstacles) else validate_obstacles(obstacles, task, cfg)
    world = ObstacleWorld(rows0, cfg, np.random.default_rng([seed, 1]), max_time + c.settle_time + 1.0)
    sim = Simulator(cfg, seed)
    goal_uav = task[SLICES["uav_goal"]]
    replans: list[Replan] = []

    def solve(task_now, obs, handed, guess_from):
        """Shifted plan, then the surrogate, then cold: the first success (or the last failure)."""
        tries = []
        starts = ([("shifted", guess_from)] if guess_from is not None else []) + \
                 ([("surrogate", surrogate)] if surrogate is not None else []) + [("cold", None)]
        sol = None
        for name, init in starts:
            preset = (c.preset if guess_from.lam_x0 is None else cfg.warm.dual_preset) if name == "shifted" else None
            sol = planner.solve(task_now, init=init, obstacles=obs, handed_over=handed, fallback=False, preset=preset)
            tries.append((name, sol.status, sol.iterations, sol.total_time))
            if sol.success:
                return sol, name, tries
        return sol, "none", tries

    sol, source, tries = solve(task, rows0, False, None)
    if not sol.success:
        raise RuntimeError(f"no first plan for the mission: {tries}")  # nothing to fly
    plan, last = Plan.of(sol, 0.0), sol
    plans = [plan]
    replans.append(Replan(0.0, source, sum(t[2] for t in tries), sum(t[3] for t in tries), sol.status, False, tries))
    xa, xg = task[SLICES["uav_start"]].copy(), task[SLICES["ugv_start"]].copy()
    t, handed, h_err, h_time = 0.0, False, float("nan"), float("nan")
    T, XA, XG = [np.array([0.0])], [xa[None]], [xg[None]]
    min_d = np.inf
    lift = np.array([0.0, 0.0, cfg.nlp.handover_height])
    while True:
        remaining = plan.end - t
        final = remaining <= N * cfg.nlp.dt_min + c.replan_period or t + c.replan_period > max_time
        seg = sim.advance(plan, t, max(remaining, 0.0) + c.settle_time if final else c.replan_period, xa, xg)
        T.append(seg.t[1:]), XA.append(seg.x_uav[1:]), XG.append(seg.x_ugv[1:])
        if len(world):
            centres = world.centres(seg.t)
            for robot, x in (("uav", seg.x_uav), ("ugv", seg.x_ugv)):
                d = np.hypot(*(x[:, None, :2] - centres).transpose(2, 0, 1)) - world.rows[:, 2] - robot_radius(cfg, robot)
                min_d = min(min_d, float(d.min()))
        if not handed:
            gap = np.linalg.norm(seg.x_uav[:, :3] - (np.pad(seg.x_ugv[:, :2], ((0, 0), (0, 1))) + lift), axis=1)
            i = int(np.argmin(gap))
            if gap[i] <= c.handover_tolerance:
                handed, h_err, h_time = True, float(gap[i]), float(seg.t[i])
        xa, xg, t = seg.x_uav[-1], seg.x_ugv[-1], float(seg.t[-1])
        if final:
            break
        ugv_goal = np.concatenate([xg[:2], [0.0, 0.0]]) if handed else task[SLICES["ugv_goal"]]
        raw = np.concatenate([xg, xa, ugv_goal, goal_uav])
        task_now, clipped = _clip_task(raw, cfg)
        obs = world.observe(t) if len(world) else None
        try:
            if obs is not None:
                validate_obstacles(obs, task_now, cfg)
        except ObstacleError as e:  # a robot within an obstacle's margin: the NLP's rows fail at its start
            replans.append(Replan(t, "none", 0, 0.0, "skipped", handed, [], note=f"kept the plan: {e}"))
            continue
        xs_a, xs_g, dts = plan.shifted(t)
        guess = from_trajectories(task_now, xs_a, xs_g, dts, cfg, planner.layout, source="shifted", obstacles=obs)
        duals = c.shift_duals and np.all(np.isfinite(last.lam_g)) and np.all(np.isfinite(last.lam_x))
        lam_x, lam_g = _shifted_duals(last, plan.node_indices(t), planner.layout) if duals else (None, None)
        guess = Guess(guess.w0, source="shifted", lam_x0=lam_x, lam_g0=lam_g)
        new, source, tries = solve(task_now, obs, handed, guess)
        rec = Replan(t, source, sum(x[2] for x in tries), sum(x[3] for x in tries), new.status, handed, tries,
                     note="states clipped to the boxes" if clipped else "")
        if compare_cold:
            cold = planner.solve(task_now, obstacles=obs, handed_over=handed, fallback=False)
            rec.cold_solve_time, rec.cold_iterations, rec.cold_status = cold.solve_time, cold.iterations, cold.status
        replans.append(rec)
        if new.success:
            plan, last = Plan.of(new, t), new
            plans.append(plan)
    t_all, xa_all, xg_all = np.concatenate(T), np.concatenate(XA), np.concatenate(XG)
    if len(world):  # the whole flight against the true obstacles
        centres = world.centres(t_all)
    else:
        centres = np.zeros((len(t_all), 0, 2))
    goal_err = float(np.linalg.norm(xa[:3] - goal_uav[:3]))
    collision = min_d < 0.0
    success = handed and goal_err <= c.goal_tolerance and not collision
    return ClosedLoop(success, collision, h_err, h_time, goal_err, min_d, t_all, xa_all, xg_all, replans, plans,
                      centres, world.rows[:, 2].copy())


__all__ = ["ClosedLoop", "Flight", "ObstacleWorld", "Replan", "Simulator", "fly", "simulate"]
