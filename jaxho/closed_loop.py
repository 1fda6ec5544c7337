"""Flying plans in the simulated world (docs/formulation.md §10): the plant of :mod:`jaxho.plant`
driven by the feedback of :mod:`jaxho.tracking`.

:func:`fly` follows one plan without replanning (the building block, and the check that the simulator
reproduces a plan). :func:`simulate` flies a mission closed loop: every ``replan_period`` the planner of
:func:`replan_planner` solves again from the measured states and the obstacles' current estimates, from
the previous plan moved on node for node (:func:`shifted_start`), then the surrogate, then the cold start;
the plan is kept when every start fails, next to an obstacle, and while a handover that flying the plan
meets ends the current step. After the handover the UAV flies on to its goal while the UGV brakes to rest.

Time passes while a replan is solved (:class:`Latency`, ``closed_loop.latency``): a replan posed at ``t`` starts
from the states predicted at ``t + L`` (the plan in force flown on calm), the robots fly the plan in force
meanwhile, and the new plan takes over at ``t + L`` only if it was solved by its deadline (else a miss: the plan
in force is kept). ``latency="none"`` is the idealised loop, each replan adopted at the instant it is posed.
The loop's pieces are :class:`_Mission`'s methods: the world step, the decision to replan, the replan, the record.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from .config import Config, load_config
from .plant import ObstacleWorld, Wind, plant_steps  # noqa: F401  (ObstacleWorld: re-exported)
from .text import spread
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
    active: np.ndarray | None = None  # (K, 2): per step the safety filter's active rows for the UAV and the UGV (None: no filter)
    barrier: np.ndarray | None = None  # (K, 2): the smallest barrier value (m) over the obstacles in range (inf: none)

    def at(self, times) -> tuple[np.ndarray, np.ndarray]:
        """The states at the flight's samples nearest to ``times`` (a plan's node times are samples)."""
        i = np.clip(np.searchsorted(self.t, np.asarray(times) - 1e-9), 0, len(self.t) - 1)
        return self.x_uav[i], self.x_ugv[i]


class Simulator:
    """The plant, its disturbances and the tracker, stepped forward plan segment by plan segment; the wind
    and the random stream persist across segments (a flight is a function of its seed). ``safety``: a
    :class:`~jaxho.safety.SafetyFilter` between the tracker and the plant, fed the obstacles of the world that
    :meth:`advance` is given, as they are at each step."""

    def __init__(self, cfg: Config, seed: int = 0, disturbances: bool = True, feedback: bool = True, safety=None):
        c = cfg.closed_loop
        self.cfg, self.disturbances, self.feedback, self.safety = cfg, disturbances, feedback, safety
        self.rng = np.random.default_rng(seed)
        self.wind = Wind(np.asarray(c.wind_std) * disturbances, c.wind_tau, self.rng)
        self.steps = plant_steps(cfg)
        self.tracker = Tracker(cfg)

    def advance(self, plan: Plan, t0: float, duration: float, x_uav, x_ugv, world=None) -> Flight:
        """Follow ``plan`` from time ``t0`` and the states ``x_uav``, ``x_ugv`` for ``duration`` seconds, among the
        obstacles of ``world`` (an :class:`ObstacleWorld`; for the safety filter, which sees them as they are)."""
        c = self.cfg.closed_loop
        ts = _grid(plan, duration, c.rate, t0)
        step_a, step_g = self.steps
        xa, xg = np.array(x_uav, dtype=np.float64), np.array(x_ugv, dtype=np.float64)
        XA, XG, UA, UG, W = [xa], [xg], [], [], []
        guard = self.safety is not None and world is not None and len(world) > 0
        active, barrier = [], []
        for k in range(len(ts) - 1):
            h = ts[k + 1] - ts[k]
            ua, ug = self.tracker.control(plan, ts[k], xa, xg, self.feedback)
            if guard:
                ua, ug, recs = self.safety.filter(ua, ug, xa, xg, world.observe(float(ts[k])))
                active.append([r.active for r in recs]), barrier.append([r.h for r in recs])
            force = self.wind.force.copy()
            noise = c.ugv_force_noise * self.disturbances * self.rng.standard_normal(2)  # a force added in the plant
            xa = np.asarray(step_a(xa, ua, force, h))
            xg = np.asarray(step_g(xg, ug, noise, h))
            self.wind.advance(h)
            XA.append(xa), XG.append(xg), UA.append(ua), UG.append(ug), W.append(force)
        return Flight(ts, np.array(XA), np.array(XG), np.array(UA).reshape(-1, 4), np.array(UG).reshape(-1, 2),
                      np.array(W).reshape(-1, 3), np.array(active, dtype=int).reshape(-1, 2) if guard else None,
                      np.array(barrier, dtype=np.float64).reshape(-1, 2) if guard else None)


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


def flown(sol, cfg: Config | None = None, disturbances: bool = False) -> dict[str, float]:
    """A plan as flown by the tracker (:func:`fly`, no disturbances by default), for a plan's fidelity in the
    world rather than in its model: ``handover_error`` (m, the UAV's distance from the handover point above the
    UGV at the plan's handover time), ``goal_error`` (m, the UAV's distance from its goal at the plan's end),
    ``time_to_goal`` (s, from which on the UAV stays within ``closed_loop.goal_tolerance`` of its goal, the goal
    held ``closed_loop.settle_time`` after the end; inf if it never does) and the plan's own ``mission_time``."""
    cfg = cfg or load_config()
    c = cfg.closed_loop
    plan = Plan.of(sol)
    T = float(plan.times[-1] - plan.t0)
    flight = fly(plan, cfg, duration=T + c.settle_time, disturbances=disturbances)
    goal = np.asarray(sol.x_uav[-1, :3], dtype=np.float64)
    k = int(sol.handover_index)
    xa, xg = flight.at([plan.times[k], plan.times[-1]])
    lift = np.array([0.0, 0.0, cfg.nlp.handover_height])
    away = np.linalg.norm(flight.x_uav[:, :3] - goal, axis=1) > c.goal_tolerance
    last = np.flatnonzero(away)
    reach = 0.0 if not len(last) else (np.inf if last[-1] == len(away) - 1 else float(flight.t[last[-1] + 1]))
    return {"handover_error": float(_gap(xa[:1], xg[:1], lift)[0]), "goal_error": float(np.linalg.norm(xa[1, :3] - goal)),
            "time_to_goal": reach, "mission_time": T}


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
    """One replan: when it was posed (``t``), which start succeeded (``"shifted"``, ``"surrogate"``, ``"cold"``;
    ``"none"``: the previous plan is kept, ``status`` saying why: ``"committed"`` (its handover ends the current
    step, or falls within the latency, and flying it meets the tolerance), ``"clear"`` (the last leg of a scene,
    and the plan stays clear of the obstacles), ``"skipped"`` (a robot touching an obstacle), ``"missed"`` (the
    solve passed its deadline, ``missed``) or the last failed start's), the attempts' total iterations and solve
    time, ``adopted_at`` (when the new plan took over: ``t`` plus the latency; ``None``: the plan in force kept),
    and with ``compare_cold`` the cold solve's on the same states."""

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
    adopted_at: float | None = None
    missed: bool = False
    fallback: str = ""  # the fallback taken at the adoption time of a replan that missed or failed, and why ("" none)


@dataclass
class ClosedLoop:
    """A mission flown closed loop (:func:`simulate`): ``plans`` are the plans flown, in order (each adopted
    replan's, and a fallback's braking plan)."""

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
    latency: float = 0.0  # s: from a replan's posing to its adoption (0: the idealised loop)
    clock: str = "none"  # how a replan's deadline was judged: "measured", "iterations", "none" (Latency)
    filter_active: np.ndarray | None = None  # (len(t) - 1, 2): the safety filter's active rows per step (UAV, UGV); None: off
    filter_barrier: np.ndarray | None = None  # (len(t) - 1, 2): its smallest barrier value per step (m; inf: none in range)

    @property
    def fallbacks(self) -> list[Replan]:
        """The replans at whose adoption time a fallback was taken (``Replan.fallback``)."""
        return [r for r in self.replans if r.fallback]

    def summary(self) -> str:
        """The outcome (handover, goal, clearance, mission time), the replans (how many, from which starts, the
        warm solve times; with ``compare_cold`` the cold ones and the cold-to-warm ratio) and, with a latency,
        the deadline's record: two or three lines. What has no data is said in words (no handover, no obstacles,
        no replan solved, no replan solved both ways), never printed as NaN; a statistic of one value is that value
        (:func:`jaxho.text.spread`)."""
        warm = [r.solve_time for r in self.replans if r.source != "none"]
        src = {s: sum(r.source == s for r in self.replans) for s in ("shifted", "surrogate", "cold", "none")}
        handover = ("no handover" if np.isnan(self.handover_time) else
                    f"handover error {self.handover_error:.3f} m at {self.handover_time:.2f} s")
        clear = "no obstacles" if len(self.radii) == 0 else f"clearance {self.clearance:+.3f} m"
        line = (f"{'success' if self.success else 'FAILED'}: {handover}, goal error {self.goal_error:.3f} m, {clear}"
                f"{' COLLISION' if self.collision else ''}, mission {self.t[-1]:.2f} s\n{len(self.replans)} replans "
                f"{src}; {f'solve time {spread(warm)}' if warm else 'no replan solved'}")
        cold = [r.cold_solve_time for r in self.replans if np.isfinite(r.cold_solve_time)]
        if cold:
            ratios = [r.cold_solve_time / r.solve_time for r in self.replans
                      if np.isfinite(r.cold_solve_time) and r.source != "none"]
            ratio = (f"median ratio {np.median(ratios):.1f}x" if len(ratios) > 1 else
                     f"ratio {ratios[0]:.1f}x" if ratios else "no replan solved both ways")
            line += f"; cold on the same states: {spread(cold, ('median',))} ({ratio})"
        if self.filter_active is not None and len(self.radii):
            on = self.filter_active > 0
            line += (f"\nsafety filter: changed the UAV's command in {100 * on[:, 0].mean():.1f} % of the steps, the UGV's in "
                     f"{100 * on[:, 1].mean():.1f} %; {len(self.fallbacks)} fallback(s)")
        elif len(self.radii):
            line += f"\nsafety filter off; {len(self.fallbacks)} fallback(s)"
        if self.clock != "none":
            posed = [r.solve_time for r in self.replans[1:] if r.attempts]
            missed = sum(r.missed for r in self.replans[1:] if r.attempts)
            adopted = sum(r.adopted_at is not None for r in self.replans[1:])
            line += (f"\nlatency {self.latency:g} s ({self.clock}): {len(posed)} replans solved, {adopted} adopted "
                     f"{self.latency:g} s after posing, {missed} missed the deadline")
            if posed:
                line += (f" ({100 * missed / len(posed):.0f} %); {'their solve times' if len(posed) > 1 else 'its solve time'}"
                         f", misses included: {spread(posed, ('median', 'p95'))}")
        return line

    def timeline(self) -> str:
        """One line per replan: posed at, adopted at (or why the plan in force was kept), solve time, iterations.
        It starts with a newline, so that its header is a line of its own whatever is printed before it
        (``print(flight.summary(), flight.timeline())``)."""
        lines = ["", f"{'posed':>7} {'adopted':>8} {'solve':>8} {'it':>5}  outcome"]
        for r in self.replans:
            adopted = f"{r.adopted_at:8.2f}" if r.adopted_at is not None else f"{'-':>8}"
            what = (f"MISSED ({missed_why(r, self.latency, self.clock)}), plan kept" if r.missed else
                    (r.source if r.source != "none" else f"kept ({r.status})"))
            what += f"; fallback: {r.fallback}" if r.fallback else ""
            lines.append(f"{r.t:7.2f} {adopted} {r.solve_time:7.3f}s {r.iterations:5d}  {what}")
        return "\n".join(lines)

    def __str__(self) -> str:
        """The :meth:`summary` and the :meth:`timeline` below it (``print(flight)``)."""
        return self.summary() + self.timeline()


def missed_why(r: Replan, latency: float, clock: str) -> str:
    """Why a replan missed its deadline, in words: the deadline, then whether its solve was stopped there before its
    rows held, finished after it, or failed in time."""
    deadline = f"{latency:g} s deadline" + (", measured" if clock == "measured" else ", iteration budget" if clock == "iterations" else "")
    last = r.attempts[-1][1] if r.attempts else ""
    if last in STOPPED:
        return f"{deadline}: stopped at it after {r.iterations} iterations, its rows not yet holding"
    if "Succeeded" in last or "Acceptable" in last:
        return f"{deadline}: solved after it ({r.solve_time:.3f} s, {r.iterations} iterations)"
    return f"{deadline}: every start failed ({last})"


def shifted_start(sol, elapsed: float, task: np.ndarray, cfg: Config, layout=None, obstacles=None, duals: bool = False,
                  new_handover: bool = False):
    """A replan's start: the previous solution ``sol`` moved ``elapsed`` seconds on, by the formulation of
    ``cfg`` (:meth:`jaxho.formulation.Formulation.shifted`: node for node on the per-node mesh, re-meshed onto
    the phases that remain on the uniform one). ``layout`` is accepted for older callers."""
    from .formulation import formulation

    return formulation(cfg).shifted(sol, elapsed, task, obstacles, duals, new_handover)


def replan_planner(cfg: Config | None = None):
    """The closed loop's planner: the NLP of ``cfg`` with ``closed_loop.termination`` laid over its IPOPT
    options, for every replan and its cold comparison alike, and ``closed_loop.obstacle_margin`` as the
    obstacles' margin (the flight strays from an RK2 plan by its model error, ~9-25 cm a step)."""
    from .planner import HandoverPlanner

    cfg = cfg or load_config()
    c = cfg.closed_loop
    return HandoverPlanner(cfg.replace(obstacles={"margin": c.obstacle_margin}), ipopt=dict(c.termination))


def _gaps(times, x_uav, x_ugv, t: float, until: float, obs: np.ndarray, cfg: Config, step: float):
    """Each robot's path (node ``times``, positions in ``x_uav``, ``x_ugv``; nodes joined by straight lines, the last
    held) sampled every ``step`` s from ``t`` to ``until``, against the obstacles ``obs`` (rows at ``t``, moving on at
    their velocities): ``(sample times, {robot: (samples, m) distance from each obstacle's radius + robot radius})``."""
    from .obstacles import robot_radius

    ts = np.append(np.arange(t, until, step), until)
    centres = obs[None, :, :2] + (ts - t)[:, None, None] * obs[None, :, 3:5]
    out = {}
    for robot, x in (("uav", x_uav), ("ugv", x_ugv)):
        p = np.stack([np.interp(ts, times, x[:, i]) for i in (0, 1)], axis=1)
        out[robot] = np.hypot(*(p[:, None, :] - centres).transpose(2, 0, 1)) - obs[None, :, 2] - robot_radius(cfg, robot)
    return ts, out


def _clear(plan: Plan, t: float, until: float, obs: np.ndarray, cfg: Config, step: float = 0.05) -> bool:
    """Whether both robots' plan from ``t`` to ``until`` (its goal held after its end; nodes joined by straight
    lines, sampled every ``step`` s) keeps every obstacle's NLP margin, the obstacles ``obs`` (rows at ``t``)
    moving on at their estimated velocities. A replan in the last leg is made only where it does not."""
    _, gaps = _gaps(plan.times, plan.x_uav, plan.x_ugv, t, until, obs, cfg, step)
    return all(not np.any(d < cfg.obstacles.margin) for d in gaps.values())


def _near(guess, obs: np.ndarray, cfg: Config, reach: float, step: float = 0.05) -> np.ndarray:
    """Which obstacles (rows at the start's time 0, moving on at their velocities) come within ``reach`` (m, beyond
    radius + robot radius) of either robot's path in the start ``guess`` (nodes joined by straight lines, sampled
    every ``step`` s): the rows a replan is posed with (``closed_loop.obstacle_range``)."""
    from .formulation import formulation
    from .obstacles import node_times

    f = formulation(cfg).trajectories(guess.w0)
    times = node_times(f["dt"])
    _, gaps = _gaps(times, f["x_uav"], f["x_ugv"], 0.0, float(times[-1]), obs, cfg, step)
    return (gaps["uav"].min(axis=0) <= reach) | (gaps["ugv"].min(axis=0) <= reach)


def _first_conflict(plan: Plan, t: float, until: float, obs: np.ndarray, cfg: Config, step: float = 0.02) -> str | None:
    """Where ``plan`` flown from ``t`` to ``until`` (nodes joined by straight lines, its goal held after its end) first
    comes within the safety filter's distance (radius + robot radius + ``safety.margin``) of an obstacle of ``obs``
    (rows at ``t``, moving on at their velocities), in words; ``None`` if it stays clear."""
    ts, gaps = _gaps(plan.times, plan.x_uav, plan.x_ugv, t, until, obs, cfg, step)
    first = None
    for robot, d in gaps.items():
        hit = np.argwhere(d < cfg.safety.margin)
        if len(hit) and (first is None or hit[0, 0] < first[0]):
            first = (int(hit[0, 0]), robot, int(hit[0, 1]))
    if first is None:
        return None
    k, robot, j = first
    return f"the plan in force takes the {robot.upper()} into obstacle {j}'s keep-out circle {ts[k] - t:.2f} s on"


def braking_plan(x_uav, x_ugv, t: float, cfg: Config) -> Plan:
    """A fallback's plan from time ``t``: each robot brakes to rest from its state at a constant deceleration along
    its velocity (the UAV at ``safety.uav_brake`` in three dimensions, its thrust tilted against its velocity and its
    yaw held; the UGV at ``safety.ugv_brake``), then holds where it stopped. Exact for both robots' models: the UAV's
    reference is its node flown with equal rotor forces at that tilt (no torque), the UGV's a constant force; a plan of
    two steps (the robot that stops first holds at rest in the second), whose end the tracker holds."""
    from .safety import thrust_attitude

    s, p, g = cfg.safety, cfg.uav, cfg.ugv
    xa, xg = np.array(x_uav, dtype=np.float64), np.array(x_ugv, dtype=np.float64)
    va, vg = xa[6:9], xg[2:4]
    ta, tg = float(np.linalg.norm(va)) / s.uav_brake, float(np.linalg.norm(vg)) / s.ugv_brake

    def uav_at(tau):  # the UAV's braking state after tau s, and the rotor forces that brake it
        e = va / max(np.linalg.norm(va), 1e-12)
        tau = min(tau, ta)
        x = np.zeros(12)
        x[:3], x[6:9], x[5] = xa[:3] + va * tau - 0.5 * s.uav_brake * e * tau ** 2, va - s.uav_brake * e * tau, xa[5]
        if tau < ta:  # still braking: the attitude whose thrust gives -b e against gravity
            x[3], x[4], thrust = thrust_attitude(-s.uav_brake * e + np.array([0.0, 0.0, p.g]), xa[5], p.mass)
            return x, np.full(4, thrust / 4.0)
        return x, np.full(4, p.mass * p.g / 4.0)

    def ugv_at(tau):
        e = vg / max(np.linalg.norm(vg), 1e-12)
        tau = min(tau, tg)
        x = np.concatenate([xg[:2] + vg * tau - 0.5 * s.ugv_brake * e * tau ** 2, vg - s.ugv_brake * e * tau])
        u = [g.mass * s.ugv_brake, float(np.arctan2(-e[1], -e[0]))] if tau < tg else [0.0, 0.0]
        return x, np.array(u)

    knots = sorted({0.0, min(ta, tg), max(ta, tg, 1e-3)})
    knots = knots if len(knots) > 2 else [0.0, knots[-1] / 2, knots[-1]]
    A, G = [uav_at(k) for k in knots], [ugv_at(k) for k in knots]
    return Plan(float(t), np.stack([a[0] for a in A]), np.stack([q[0] for q in G]), np.stack([a[1] for a in A[:-1]]),
                np.stack([q[1] for q in G[:-1]]), np.diff(knots))


def _within_margins(obs: np.ndarray, task: np.ndarray, cfg: Config) -> tuple[np.ndarray, str]:
    """The obstacle estimates a replan is posed with: where a robot's start (or, for a standing obstacle, its
    goal) lies within an obstacle's NLP margin (radius + robot radius + ``obstacles.margin``; the rows would
    fail at the fixed node 0 or N), that obstacle's
    radius is shrunk to leave the robot 1 cm outside it, so the plan leads away instead of the replan being
    skipped; a robot within 1 cm of the true surface (its own radius included) is left for the validation
    to refuse (the plan is kept). The collision check always uses the true radii. Returns the rows and a note."""
    from .obstacles import robot_radius
    from .tasks import SLICES

    out, notes = np.array(obs, dtype=np.float64, copy=True), []
    margin = cfg.obstacles.margin
    for i, row in enumerate(out):
        standing = row[3] == 0 and row[4] == 0  # a standing obstacle must keep the goals too (validate_obstacles)
        r0 = row[2]  # the estimate's own radius: shrunk by at most the margin, whichever robot asks
        for robot in ("uav", "ugv"):
            for where in ("start", "goal") if standing else ("start",):
                d = float(np.hypot(*(task[SLICES[f"{robot}_{where}"]][:2] - row[:2])))
                room = d - robot_radius(cfg, robot) - margin - 0.01
                if room < row[2] and room >= r0 - margin and room > 0:
                    notes.append(f"obstacles[{i}] radius {row[2]:.3f} -> {room:.3f} m ({robot.upper()}'s {where} within its margin)")
                    row[2] = room
    return out, "; ".join(notes)


def _last_leg_end(until: float | None, plan_end: float, near_end: bool, settle_time: float) -> float | None:
    """When a scene's last leg (after the handover) ends: entered once the plan's end is near, it lasts until
    the goal has been held ``settle_time`` after the end of the plan in force, and every plan adopted in it
    (a replan near an obstacle) moves that end on; ``None`` while the leg has not begun."""
    if until is None:
        return plan_end + settle_time if near_end else None
    return max(until, plan_end + settle_time)


def _relaxed(obs: np.ndarray, by: float) -> np.ndarray:
    """The obstacle rows with each radius less ``by`` (kept above 1 cm): the replans' larger margin
    (``closed_loop.obstacle_margin``) brought back to a plan's (``obstacles.margin``) where it leaves no way through."""
    out = np.array(obs, dtype=np.float64, copy=True)
    out[:, 2] = np.maximum(out[:, 2] - by, 0.01)
    return out


def _gap(x_uav: np.ndarray, x_ugv: np.ndarray, lift: np.ndarray) -> np.ndarray:
    """Per sample, the UAV's distance (m) from the handover point ``lift`` above the UGV."""
    return np.linalg.norm(x_uav[:, :3] - (np.pad(x_ugv[:, :2], ((0, 0), (0, 1))) + lift), axis=1)


def _stop(x_ugv: np.ndarray, decel: float) -> np.ndarray:
    """Where the UGV comes to rest braking at ``decel`` from its state ``[x, y, vx, vy]`` (its goal after the handover)."""
    v = np.asarray(x_ugv[2:], dtype=np.float64)
    return np.concatenate([x_ugv[:2] + v * np.linalg.norm(v) / (2 * decel), [0.0, 0.0]])


def _braking(guess, x_ugv: np.ndarray, decel: float, cfg: Config, layout):
    """``guess`` with the UGV braking at ``decel`` along its velocity to :func:`_stop`'s point, then at rest:
    exact for its double integrator but where a step straddles the stop."""
    import dataclasses

    from .formulation import formulation
    from .obstacles import node_times

    form = formulation(cfg)
    f = form.trajectories(guess.w0)
    t = node_times(f["dt"])
    v = np.asarray(x_ugv[2:], dtype=np.float64)
    speed = float(np.linalg.norm(v))
    if speed == 0.0:
        return guess
    e, t_stop = v / speed, speed / decel
    tau = np.minimum(t, t_stop)[:, None]
    f["x_ugv"] = np.concatenate([x_ugv[:2] + e * (speed * tau - 0.5 * decel * tau ** 2), e * (speed - decel * tau)], axis=1)
    f["u_ugv"] = np.stack([np.where(t[:-1] < t_stop, cfg.ugv.mass * decel, 0.0), np.full(form.N, np.arctan2(-e[1], -e[0]))], axis=1)
    return dataclasses.replace(guess, w0=form.point(f))


def _clip_task(task: np.ndarray, cfg: Config) -> tuple[np.ndarray, bool]:
    from .tasks import task_box

    lo, hi = task_box(cfg)
    clipped = np.clip(task, lo, hi)
    return clipped, bool(np.any(clipped != task))


#: IPOPT's statuses of a solve stopped at a limit (a deadline) rather than by failing
STOPPED = ("Maximum_WallTime_Exceeded", "Maximum_Iterations_Exceeded", "Maximum_CpuTime_Exceeded")


@dataclass(frozen=True)
class Latency:
    """Time in the loop (docs/formulation.md §10): a replan posed at ``t`` is adopted at ``t + seconds`` if it is
    solved by then. ``clock``: how "by then" is judged: ``"measured"`` (the attempts' measured wall time, init
    included, against ``seconds``; the default ``latency = "period"``), ``"iterations"`` (a fixed latency: their
    IPOPT iterations against ``iterations``, 0 = no budget, in time unless every start fails: deterministic) or
    ``"none"`` (the idealised loop: ``seconds = 0``, adopted at once, nothing judged)."""

    seconds: float
    clock: str
    iterations: int = 0

    @classmethod
    def of(cls, latency, cfg: Config) -> Latency:
        """From ``latency`` (``None``: ``closed_loop.latency``; see :func:`jaxho.config.latency_value`)."""
        from .config import latency_value

        c = cfg.closed_loop
        v = latency_value(c.latency if latency is None else latency)
        if v == "none":
            return cls(0.0, "none")
        if v == "period":
            return cls(float(c.replan_period), "measured")
        return cls(float(v), "iterations", int(c.deadline_iterations))

    def stop(self, cfg: Config) -> dict:
        """IPOPT's limits for each start of a replan: the deadline itself (``max_wall_time = seconds`` measured,
        ``max_iter`` = the iteration budget), so that a solve ends by it (``closed_loop.stop_at_deadline``); none in
        the idealised loop or without a budget."""
        if not cfg.closed_loop.stop_at_deadline:
            return {}
        if self.clock == "measured":
            return {"max_wall_time": max(self.seconds - cfg.closed_loop.stop_margin, 1e-3)}
        return {"max_iter": self.iterations} if self.clock == "iterations" and self.iterations > 0 else {}

    def late(self, time: float, iterations: int) -> bool:
        """Whether attempts that took ``time`` s and ``iterations`` have passed the deadline."""
        if self.clock == "measured":
            return time > self.seconds
        return self.clock == "iterations" and self.iterations > 0 and iterations > self.iterations

    @property
    def note(self) -> str:
        return {"measured": f"latency {self.seconds:g} s, measured solve times",
                "iterations": f"latency {self.seconds:g} s fixed, " + (f"a budget of {self.iterations} iterations"
                                                                     if self.iterations else "no iteration budget"),
                "none": "no latency (idealised)"}[self.clock]


@dataclass
class _Pose:
    """A replan as posed: at ``t`` for adoption at ``at``, from the states there (measured, or predicted by flying
    the plan in force calm), the task, the obstacle estimates and the start made of the previous plan."""

    t: float
    at: float
    task: np.ndarray
    obs: np.ndarray | None
    guess: object
    note: str


class _Mission:
    """One closed-loop flight of :func:`simulate` in its pieces: the world step (:meth:`fly`), the decision to
    replan (:meth:`final_duration`, :meth:`pose`), the replan itself (:meth:`replan`, :meth:`attempts`) and the
    record (:meth:`adopt`, :meth:`result`). Its attributes are the loop's state."""

    def __init__(self, task, obstacles, seed, surrogate, planner, compare_cold, cfg: Config, max_time, latency: Latency,
                 safety: bool = True):
        from .obstacles import validate_obstacles
        from .tasks import SLICES, validate_task

        c, N = cfg.closed_loop, cfg.nlp.horizon
        self.cfg, self.c, self.N, self.latency = cfg, c, N, latency
        self.task = task = validate_task(task, cfg)
        self.every = int(compare_cold)
        if self.every < 0:
            raise ValueError(f"compare_cold must be a bool or a positive int, got {compare_cold!r}")
        self.planner = planner or replan_planner(cfg)
        if isinstance(surrogate, str):
            from .surrogate import Surrogate

            surrogate = Surrogate.load(surrogate, cfg=cfg)
        self.surrogate = surrogate
        self.max_time = 2 * N * cfg.nlp.dt_max if max_time is None else float(max_time)
        self.pcfg = getattr(self.planner, "cfg", cfg)  # its obstacle margin (closed_loop.obstacle_margin for replan_planner's)
        self.rows0 = None if obstacles is None or not len(obstacles) else validate_obstacles(obstacles, task, cfg)
        self.world = ObstacleWorld(self.rows0, cfg, np.random.default_rng([seed, 1]), self.max_time + c.settle_time + 1.0)
        self.sim = Simulator(cfg, seed)
        self.guard = None
        if safety:  # under the tracker, with its LQR gain
            from .safety import SafetyFilter

            self.guard = self.sim.safety = SafetyFilter(cfg, self.sim.tracker.K)
        self.active, self.barrier = [], []  # the filter's record per plant step
        self.braking = ""  # why the plan in force is a fallback's braking plan ("": it is a solved plan)
        self.calm = Simulator(cfg, seed, disturbances=False)  # a plan flown ahead without disturbance
        self.goal_uav = task[SLICES["uav_goal"]]
        self.replans: list[Replan] = []
        self.feasible_tol = float(dict(c.termination).get("constr_viol_tol", 0.0)) if c.accept_feasible_at_deadline else -1.0
        self.lift = np.array([0.0, 0.0, cfg.nlp.handover_height])
        self._first_plan()
        self.xa, self.xg = task[SLICES["uav_start"]].copy(), task[SLICES["ugv_start"]].copy()
        self.t, self.handed, self.h_err, self.h_time, self.ugv_rest = 0.0, False, float("nan"), float("nan"), None
        self.T, self.XA, self.XG = [np.array([0.0])], [self.xa[None]], [self.xg[None]]
        self.min_d = np.inf
        self.settle_until = None  # a scene's last leg: replanning goes on (moving obstacles may cross the goal) until then

    def _first_plan(self) -> None:
        """The mission's first plan, solved before it starts (the robots wait at their starts: no latency)."""
        cfg, pcfg, rows0 = self.cfg, self.pcfg, self.rows0
        first = None if rows0 is None else _within_margins(rows0, self.task, pcfg)[0]
        sol, source, tries, _ = self.attempts(self.task, first, False, None, budget=False)
        self.relax, note = 0.0, ""  # m taken off every obstacle estimate's radius for the whole mission
        if not sol.success and first is not None and pcfg.obstacles.margin > cfg.obstacles.margin:
            # no plan keeps the replans' margin (a passage narrower than it): the mission is flown with a plan's own
            # margin, every replan's obstacle estimates shrunk alike (recorded in the first replan's note)
            self.relax = pcfg.obstacles.margin - cfg.obstacles.margin
            sol, source, more, _ = self.attempts(self.task, _within_margins(_relaxed(rows0, self.relax), self.task, pcfg)[0],
                                                 False, None, budget=False)
            tries, note = tries + more, f"obstacles' margin {cfg.obstacles.margin:g} m for the mission (none keeps {pcfg.obstacles.margin:g} m)"
        if not sol.success:
            raise RuntimeError(f"no first plan for the mission: {tries}")  # nothing to fly
        self.plan, self.last = Plan.of(sol, 0.0), sol
        self.solved = self.plan  # the last solved plan (the plan in force but after a fallback)
        self.plans = [self.plan]
        self.replans.append(Replan(0.0, source, sum(t[2] for t in tries), sum(t[3] for t in tries), sol.status, False,
                                   tries, note=note, adopted_at=0.0))

    def attempts(self, task_now, obs, handed, guess_from, budget: bool = True, spent: list | None = None):
        """Shifted plan, then the surrogate, then cold: the first success (or the last failure), as ``(solution,
        source, tries, late)``. A scene's elastic retry (always from the cold start) is made once, after the cold
        start's hard rows fail. With ``budget``, no start is tried once the deadline has passed, and ``late`` says
        whether it passed before a success (:meth:`Latency.late`)."""
        c, cfg, lat = self.c, self.cfg, self.latency
        tries = list(spent or [])  # (earlier tries of the same replan count against its deadline)
        starts = ([("shifted", guess_from)] if guess_from is not None else []) + \
                 ([("surrogate", self.surrogate)] if self.surrogate is not None else []) + [("cold", None)]
        sol, stop = None, (lat.stop(cfg) if budget else None)
        for name, init in starts:
            if budget and tries and lat.late(sum(x[3] for x in tries), sum(x[2] for x in tries)):
                return sol, "none", tries, True  # stopped at the deadline: the starts left are not tried
            preset = (c.preset if guess_from.lam_x0 is None else cfg.warm.dual_preset) if name == "shifted" else None
            sol = self.planner.solve(task_now, init=init, obstacles=obs, handed_over=handed, fallback=False, preset=preset,
                                     elastic=name == "cold", stop=stop,
                                     hold_ugv=handed and c.hold_ugv and name == "shifted")
            if not sol.success and sol.status in STOPPED and sol.info.get("violation", np.inf) <= self.feasible_tol:
                sol.success = True  # stopped at the deadline on a plan that holds: a feasible plan, if not yet optimal
                sol.status = f"feasible at the deadline ({sol.status})"
            tries.append((name, sol.status, sol.iterations, sol.total_time))
            if stop and not sol.success and sol.status in STOPPED:  # stopped at the deadline itself
                return sol, "none", tries, True
            if sol.success:
                late = budget and lat.late(sum(x[3] for x in tries), sum(x[2] for x in tries))
                return sol, name, tries, late
        late = budget and lat.late(sum(x[3] for x in tries), sum(x[2] for x in tries))
        return sol, "none", tries, late

    def final_duration(self, cycle: float) -> float | None:
        """How long the last flight lasts if the mission's last cycle has come (the plan's end is near, or the
        last leg's end or ``max_time`` falls within the cycle), else ``None``."""
        c, plan, t = self.c, self.solved, self.t
        remaining = plan.end - t
        near_end = remaining <= self.N * self.cfg.nlp.dt_min + cycle
        if self.handed and len(self.world):  # entering the last leg, or a plan adopted in it (a dodge moves the arrival)
            self.settle_until = _last_leg_end(self.settle_until, plan.end, near_end, c.settle_time)
        su = self.settle_until
        final = (near_end and su is None) or t + cycle > self.max_time or (su is not None and t + cycle > su)
        if self.braking:  # braking to rest in a fallback: the mission goes on with the next replan
            final = t + cycle > self.max_time
        if not final:
            return None
        return max(remaining, 0.0) + c.settle_time if su is None else max(su - t, 0.0)

    def fly(self, duration: float) -> None:
        """The world step: the robots fly the plan in force for ``duration`` s (disturbed), recorded, with the
        obstacles' clearance and the handover detected on the way."""
        from .obstacles import robot_radius

        seg = self.sim.advance(self.plan, self.t, duration, self.xa, self.xg, self.world)
        self.T.append(seg.t[1:]), self.XA.append(seg.x_uav[1:]), self.XG.append(seg.x_ugv[1:])
        if seg.active is not None:
            self.active.append(seg.active), self.barrier.append(seg.barrier)
        elif self.guard is not None:  # no obstacles: the filter had nothing to do
            self.active.append(np.zeros((len(seg.t) - 1, 2), dtype=int))
            self.barrier.append(np.full((len(seg.t) - 1, 2), np.inf))
        if len(self.world):
            centres = self.world.centres(seg.t)
            for robot, x in (("uav", seg.x_uav), ("ugv", seg.x_ugv)):
                d = np.hypot(*(x[:, None, :2] - centres).transpose(2, 0, 1)) - self.world.rows[:, 2] - robot_radius(self.cfg, robot)
                self.min_d = min(self.min_d, float(d.min()))
        if not self.handed:
            gap = _gap(seg.x_uav, seg.x_ugv, self.lift)
            i = int(np.argmin(gap))
            if gap[i] <= self.c.handover_tolerance:
                self.handed, self.h_err, self.h_time = True, float(gap[i]), float(seg.t[i])
        self.xa, self.xg, self.t = seg.x_uav[-1], seg.x_ugv[-1], float(seg.t[-1])

    def pose(self) -> _Pose | Replan:
        """The decision to replan, at the current time for adoption ``latency.seconds`` later: the states there
        (the plan in force flown on calm from the measured ones, as the tracker would; measured, without latency),
        the task and the obstacles as estimated now, moved on at their velocities. A kept plan's record where no
        replan is made (a handover within the latency or ending the step, a clear last leg, a robot in an obstacle)."""
        from .formulation import formulation
        from .obstacles import ObstacleError, validate_obstacles
        from .tasks import SLICES

        c, pcfg, plan, t, L = self.c, self.pcfg, self.plan, self.t, self.latency.seconds
        at = t + L
        xa, xg = self.xa, self.xg
        if L > 0:
            ahead = self.calm.advance(plan, t, L, xa, xg)
            xa, xg = ahead.x_uav[-1], ahead.x_ugv[-1]
            if not self.handed:
                miss = float(np.min(_gap(ahead.x_uav, ahead.x_ugv, self.lift)))
                if miss <= c.handover_tolerance:
                    return Replan(t, "none", 0, 0.0, "committed", self.handed, [],
                                  note=f"kept the plan: its handover falls within the latency, {miss:.3f} m flown calm")
        fresh = self.handed and self.ugv_rest is None  # the first replan after the handover: the UGV's goal is where it can stop
        if fresh:
            self.ugv_rest = _stop(xg, c.ugv_stop_decel)
        ugv_goal = self.ugv_rest if self.handed else self.task[SLICES["ugv_goal"]]
        task_now, clipped = _clip_task(np.concatenate([xg, xa, ugv_goal, self.goal_uav]), self.cfg)
        obs = None
        if len(self.world):
            obs = self.world.observe(t)
            if L > 0:  # what is known at t, predicted to the adoption: constant velocities
                obs[:, :2] += L * obs[:, 3:5]
            obs = _relaxed(obs, self.relax) if self.relax else obs
        shrunk = ""
        if obs is not None:  # (before the last leg's check too: a goal within a standing obstacle's margin is kept to)
            obs, shrunk = _within_margins(obs, task_now, pcfg)
        if self.settle_until is not None and obs is not None and not self.braking and _clear(plan, at, self.settle_until, obs, pcfg):
            return Replan(t, "none", 0, 0.0, "clear", self.handed, [],
                          note="kept the plan: the last leg stays clear of the obstacles as now estimated")
        try:
            if obs is not None:
                validate_obstacles(obs, task_now, pcfg)
        except ObstacleError as e:  # a robot (nearly) inside an obstacle, or a goal held: no NLP to pose
            return Replan(t, "none", 0, 0.0, "skipped", self.handed, [], note=f"kept the plan: {e}")
        guess = shifted_start(self.last, at - self.solved.t0, task_now, pcfg, self.planner.layout, obs, c.shift_duals)
        if not self.handed and int(np.argmax(formulation(pcfg).trajectories(guess.w0)["eps"])) == 1:
            guess = self._handover_in_step(t, at, xa, xg, task_now, obs)
            if isinstance(guess, Replan):
                return guess
        if fresh:
            guess = _braking(guess, xg, c.ugv_stop_decel, self.cfg, self.planner.layout)
        note = "; ".join(n for n in ("states clipped to the boxes" if clipped else "", shrunk) if n)
        return _Pose(t, at, task_now, obs, guess, note)

    def _handover_in_step(self, t: float, at: float, xa, xg, task_now, obs):
        """The handover ends the step in progress at ``at``: one RK2 step from the states there cannot steer
        sideways, so the plan is kept (a record) if flying it on (no disturbance) meets the tolerance, and else
        the start plans a new handover (returned)."""
        c, plan = self.c, self.solved
        t_h = float(plan.times[int(np.argmax(self.last.eps))])
        ahead = self.calm.advance(plan, at, max(t_h - at, 0.0) + 0.5 * c.replan_period, xa, xg)
        miss = float(np.min(_gap(ahead.x_uav, ahead.x_ugv, self.lift)))
        if miss <= c.handover_tolerance:
            return Replan(t, "none", 0, 0.0, "committed", self.handed, [],
                          note=f"kept the plan: its handover ends the current step, {miss:.3f} m flown calm")
        return shifted_start(self.last, at - self.solved.t0, task_now, self.pcfg, self.planner.layout, obs, c.shift_duals,
                             new_handover=True)

    def replan(self, pose: _Pose):
        """The replan itself: its starts tried against the deadline, and the cold comparison on the same states
        where asked. Returns ``(solution or None, record)``: ``None`` for a failure or a miss."""
        c, obs, left_out = self.c, pose.obs, None
        if obs is not None and c.obstacle_range > 0:  # the rows of obstacles far from the start's paths left out
            near = _near(pose.guess, obs, self.pcfg, c.obstacle_range)
            if not near.all():
                obs, left_out = (obs[near] if near.any() else None), obs[~near]
        new, source, tries, late = self.attempts(pose.task, obs, self.handed, pose.guess)
        note = pose.note
        if left_out is not None and new is not None and new.success and not late:
            plan = Plan.of(new, pose.at)
            if not _clear(plan, pose.at, plan.end, left_out, self.pcfg):  # it strayed to one left out: all rows
                new, source, tries, late = self.attempts(pose.task, pose.obs, self.handed, pose.guess, spent=tries)
                note = "; ".join(n for n in (note, "the plan without the far obstacles came near one: solved with all") if n)
        if late:
            spent, its = sum(x[3] for x in tries), sum(x[2] for x in tries)
            note = "; ".join(n for n in (note, f"missed the deadline: {len(tries)} start(s), {its} iterations, "
                                               f"{spent:.3f} s ({self.latency.note}); kept the plan") if n)
        rec = Replan(pose.t, "none" if late else source, sum(x[2] for x in tries), sum(x[3] for x in tries),
                     "missed" if late else new.status, self.handed, tries, note=note, missed=late)
        if self.every and len(self.replans) % self.every == 0:
            cold = self.planner.solve(pose.task, obstacles=pose.obs, handed_over=self.handed, fallback=False)
            rec.cold_solve_time, rec.cold_iterations, rec.cold_status = cold.solve_time, cold.iterations, cold.status
        return (new if new.success and not late else None), rec

    def adopt(self, new, rec: Replan, at: float) -> None:
        """The record kept; a new plan takes over at ``at`` (its posing time plus the latency)."""
        self.replans.append(rec)
        if new is not None:
            rec.adopted_at = at
            self.plan, self.last = Plan.of(new, at), new
            self.solved, self.braking = self.plan, ""
            self.plans.append(self.plan)
        elif (rec.missed or rec.attempts) and len(self.world) and not self.braking:
            self.fallback(rec)

    def fallback(self, rec: Replan) -> None:
        """At the adoption time of a replan that missed (or failed): if the plan in force, flown on, comes within the
        safety filter's distance of an obstacle (moving on as now observed) within ``safety.fallback_horizon``, the
        fallback of ``safety.fallback``: ``"brake"``, both robots brake to rest where they are (:func:`braking_plan`;
        the filter under it), recorded in ``rec.fallback``; ``"filter"``: the plan flown on under the filter, recorded."""
        s = self.cfg.safety
        hit = _first_conflict(self.plan, self.t, self.t + s.fallback_horizon, self.world.observe(self.t), self.cfg)
        if hit is None:
            return
        if s.fallback == "brake":
            self.plan, self.braking = braking_plan(self.xa, self.xg, self.t, self.cfg), hit
            self.plans.append(self.plan)
            rec.fallback = f"brake to rest ({hit})"
        else:
            rec.fallback = f"plan flown on under the safety filter ({hit})"

    def recovering(self, lat: Latency) -> Latency:
        """The deadline of the next replan: ``lat``, or while a fallback's braking plan is in force (the robots braking
        to rest, the filter under them) ``safety.recovery_time`` (an iteration budget scaled alike): a replan from a
        stale start needs more than a period, and at rest the robots can wait for it."""
        if not self.braking or lat.clock == "none" or lat.seconds >= self.cfg.safety.recovery_time:
            return lat
        R = self.cfg.safety.recovery_time
        return Latency(R, lat.clock, int(np.ceil(lat.iterations * R / lat.seconds)) if lat.iterations else 0)


    def result(self) -> ClosedLoop:
        t_all, xa_all, xg_all = np.concatenate(self.T), np.concatenate(self.XA), np.concatenate(self.XG)
        centres = self.world.centres(t_all) if len(self.world) else np.zeros((len(t_all), 0, 2))  # the true obstacles
        goal_err = float(np.linalg.norm(self.xa[:3] - self.goal_uav[:3]))
        collision = self.min_d < 0.0
        success = self.handed and goal_err <= self.c.goal_tolerance and not collision
        filt = (np.concatenate(self.active), np.concatenate(self.barrier)) if self.guard is not None else (None, None)
        return ClosedLoop(success, collision, self.h_err, self.h_time, goal_err, self.min_d, t_all, xa_all, xg_all,
                          self.replans, self.plans, centres, self.world.rows[:, 2].copy(), self.latency.seconds,
                          self.latency.clock, *filt)


def simulate(task, obstacles=None, seed: int = 0, surrogate="auto", planner=None, compare_cold: bool | int = False,
             cfg: Config | None = None, max_time: float | None = None, latency=None, safety: bool | None = None,
             **overrides) -> ClosedLoop:
    """Fly the mission ``task`` closed loop among ``obstacles`` (rows at ``t = 0``, moving as
    :class:`~jaxho.plant.ObstacleWorld` says) with the disturbances of ``[closed_loop]`` (``overrides``
    replace its keys, e.g. ``wind_std=[0, 0, 0]``, and those of ``[safety]``), replanning as the module's docstring
    says, with the safety filter of :mod:`jaxho.safety` under the tracker (``safety``: default ``safety.enabled``)
    and, at a replan that misses while the plan in force is no longer clear, the fallback of ``safety.fallback``.

    ``latency`` (default ``closed_loop.latency``, ``"period"``): a replan posed at ``t`` starts from the states
    predicted at ``t + L`` and takes over then if solved in time, the robots flying the plan in force meanwhile;
    one that is not (its deadline: :class:`Latency`) is a miss and the plan in force is kept. ``"period"``: ``L``
    = the replan period, the attempts' measured wall time the clock; a number: a fixed ``L`` in seconds, the
    deadline ``closed_loop.deadline_iterations`` (deterministic); ``"none"``: the idealised loop, every replan
    adopted at the instant it is posed. No start is begun once the deadline has passed, and a solve that ends
    after it is not used: the world is the one in which it was stopped at the deadline (only its compute is
    spent, and its full time recorded). A replan is posed every ``max(replan_period, L)`` s (one solver), ``L``
    before its adoption; the first plan is solved before the mission starts.

    ``surrogate``: a model (or its name) for the first plan and the fallback; ``None``: none; ``"auto"``: the config's
    shipped one for the case (:meth:`jaxho.config.WarmConfig.source`: ``[warm] model``, or ``scene_model`` among
    obstacles, where none beats the default formulation's cold start). ``planner``:
    a :class:`~jaxho.HandoverPlanner` of ``cfg`` to reuse (default :func:`replan_planner`; a given one
    solves with its own options). ``compare_cold``: also solve every replan cold
    on the same states (``Replan.cold_solve_time``); an int ``k``: every ``k``-th replan. ``max_time`` (default ``2 N dt_max``) ends a
    mission that has not finished.
    """
    cfg = cfg or load_config()
    if overrides:  # each key to its section: [closed_loop]'s, or [safety]'s
        from .config import SafetyConfig

        safe = {k: v for k, v in overrides.items() if k in SafetyConfig.__dataclass_fields__}
        loop = {k: v for k, v in overrides.items() if k not in safe}
        cfg = cfg.replace(**({"closed_loop": loop} if loop else {}), **({"safety": safe} if safe else {}))
    lat = Latency.of(latency, cfg)
    if isinstance(surrogate, str) and surrogate == "auto":
        surrogate = cfg.warm.source(obstacles is not None and len(obstacles) > 0)
    if planner is None and lat.clock == "measured":  # a deadline on the measured clock is judged on the compiled NLP
        from .compiled import waiting

        planner = replan_planner(waiting(cfg))
    m = _Mission(task, obstacles, seed, surrogate, planner, compare_cold, cfg, max_time, lat,
                 cfg.safety.enabled if safety is None else bool(safety))
    while True:
        m.latency = m.recovering(lat)  # braking in a fallback: a replan may take longer (the robots come to rest)
        L = m.latency.seconds
        cycle = max(cfg.closed_loop.replan_period, L)
        final = m.final_duration(cycle)
        if final is not None:
            m.fly(final)
            break
        if cycle - L > 0:
            m.fly(cycle - L)  # to the posing time (the idealised loop: the whole period)
        pose = m.pose()
        new, rec = (None, pose) if isinstance(pose, Replan) else m.replan(pose)
        if L > 0:
            m.fly(L)  # the robots fly the plan in force while the replan is solved
        m.adopt(new, rec, m.t)
    m.latency = lat
    return m.result()


__all__ = ["ClosedLoop", "Flight", "Latency", "ObstacleWorld", "Replan", "Simulator", "fly", "replan_planner", "shifted_start", "simulate"]
