"""The safety filter under the tracker (issue 44, jaxho.safety, docs/formulation.md §10.1): its QP against an
independent solver, its barrier's derivative against finite differences, a plan flown into an obstacle kept clear
by it, the unfiltered flight bit for bit where no obstacle is near, and the fallback of a missed replan."""

import numpy as np
import pytest

from jaxho.closed_loop import ObstacleWorld, Simulator, braking_plan, simulate
from jaxho.errors import ConfigError
from jaxho.safety import SafetyFilter, barrier_rows, least_change
from jaxho.tracking import Plan

CALM = {"wind_std": [0.0, 0.0, 0.0], "ugv_force_noise": 0.0, "obstacle_change_rate": 0.0}


def _slsqp(a_nom, G, g, a_max, rng):
    """The QP's optimum by SciPy's SLSQP from several starts (its best feasible point), or None."""
    from scipy.optimize import minimize

    cons = [{"type": "ineq", "fun": lambda x: G @ x - g}, {"type": "ineq", "fun": lambda x: a_max ** 2 - x @ x}]
    best = None
    for x0 in (np.zeros(2), a_nom, *rng.normal(size=(6, 2))):
        r = minimize(lambda x: np.sum((x - a_nom) ** 2), x0, constraints=cons, method="SLSQP", options={"ftol": 1e-12})
        ok = r.success and np.all(G @ r.x >= g - 1e-7) and r.x @ r.x <= a_max ** 2 + 1e-7
        if ok and (best is None or r.fun < best.fun):
            best = r
    return best


def test_the_least_change_is_the_qps_optimum_found_by_an_independent_solver():
    rng = np.random.default_rng(0)
    checked = 0
    for _ in range(200):
        m = int(rng.integers(1, 5))
        G, g, a_nom, a_max = rng.normal(size=(m, 2)), rng.normal(size=m), 3 * rng.normal(size=2), 2.0
        a, feasible = least_change(a_nom, G, g, a_max)
        best = _slsqp(a_nom, G, g, a_max, rng)
        if np.all(G @ a_nom >= g):  # the tracker's command kept: the very same array
            assert feasible and a is a_nom
        elif best is not None:
            assert feasible
            assert np.sum((a - a_nom) ** 2) == pytest.approx(best.fun, rel=1e-5, abs=1e-8)
            assert np.all(G @ a >= g - 1e-8) and np.linalg.norm(a) <= a_max + 1e-8
            checked += 1
    assert checked > 50
    # no point holds both rows within the disc: the least worst violation, and said so
    a, feasible = least_change(np.zeros(2), np.array([[1.0, 0.0], [-1.0, 0.0]]), np.array([1.0, 1.0]), 3.0)
    assert not feasible and abs(a[0]) < 1e-9


def _h_along(p, v, a, c, vo, t, params):
    """The barrier at time ``t`` along p'' = a, the obstacle moving at ``vo``."""
    return barrier_rows(p + v * t + 0.5 * a * t * t, v + a * t, (c + vo * t)[None], vo[None], np.array([0.6]), *params)[0][0]


def test_the_barriers_rows_are_its_derivative_along_the_double_integrator():
    """h' = G a - (g + gamma h) for a robot closing on an obstacle (s > 0), against central differences of h along
    p'' = a with the obstacle moving at constant velocity."""
    rng = np.random.default_rng(1)
    gamma, brake, reaction, dv = 4.0, 3.0, 0.15, 0.5
    params = (brake, reaction, gamma, dv)
    for _ in range(50):
        c, vo = rng.normal(size=2), 0.5 * rng.normal(size=2)
        p = c + rng.uniform(1.0, 3.0) * np.array([1.0, 0.0])
        v = vo + np.array([-rng.uniform(0.2, 2.0), rng.normal()])  # closing
        a = rng.normal(size=2)
        h, G, g = barrier_rows(p, v, c[None], vo[None], np.array([0.6]), *params)
        eps = 1e-5
        fd = (_h_along(p, v, a, c, vo, eps, params) - _h_along(p, v, a, c, vo, -eps, params)) / (2 * eps)
        assert fd == pytest.approx(G[0] @ a - (g[0] + gamma * h[0]), rel=1e-5, abs=1e-7)


def _through(solved, cfg, robot="uav", node=30, approach=0.0):
    """An obstacle of radius 0.3 m on ``robot``'s path at ``node`` of a solved mission at that node's time: standing,
    or coming head-on along the robot's velocity there at ``approach`` m/s."""
    sol = solved[0][1]
    t = np.concatenate([[0.0], np.cumsum(sol.dt)])[node]
    x = (sol.x_uav if robot == "uav" else sol.x_ugv)[node]
    p, v = x[:2], (x[6:8] if robot == "uav" else x[2:4])
    vo = -approach * v / np.linalg.norm(v)
    return sol, np.array([[*(p - vo * t), 0.3, *vo]])


def _fly(cfg, sol, rows, safety: bool):
    from jaxho.obstacles import robot_radius

    c = cfg.replace(closed_loop=CALM)
    plan = Plan.of(sol)
    world = ObstacleWorld(rows, c, np.random.default_rng(0), 30.0)
    sim = Simulator(c, 0, disturbances=False, safety=SafetyFilter(c) if safety else None)
    f = sim.advance(plan, 0.0, plan.end - plan.t0 + 0.5, plan.x_uav[0], plan.x_ugv[0], world)
    centres = world.centres(f.t)
    gaps = {r: np.hypot(*(x[:, None, :2] - centres).transpose(2, 0, 1)) - rows[:, 2] - robot_radius(c, r)
            for r, x in (("uav", f.x_uav), ("ugv", f.x_ugv))}
    return f, {r: float(g.min()) for r, g in gaps.items()}


@pytest.mark.parametrize("robot,node,approach", [("uav", 30, 0.0), ("uav", 30, 0.4), ("ugv", 15, 0.4)])
def test_the_filter_keeps_a_robot_clear_of_an_obstacle_the_plan_in_force_runs_into(cfg, solved, robot, node, approach):
    sol, rows = _through(solved, cfg, robot, node, approach)
    _, bare = _fly(cfg, sol, rows, safety=False)
    assert bare[robot] < -0.2  # the plan goes through it
    flight, kept = _fly(cfg, sol, rows, safety=True)
    assert kept["uav"] >= 0.0 and kept["ugv"] >= 0.0, kept  # both robots stay outside radius + their own radius
    assert flight.active[:, 0 if robot == "uav" else 1].any()  # and the record says which robot the filter steered


def test_with_the_filter_and_no_obstacle_near_the_flight_is_the_unfiltered_one_bit_for_bit(cfg, solved):
    sol = solved[0][1]
    far = np.array([[40.0, 40.0, 0.3, 0.0, 0.0]])  # beyond safety.range of everything the mission flies
    plain, _ = _fly(cfg, sol, far, safety=False)
    guarded, _ = _fly(cfg, sol, far, safety=True)
    for k in ("t", "x_uav", "x_ugv", "u_uav", "u_ugv"):
        assert np.array_equal(getattr(plain, k), getattr(guarded, k)), k
    assert not guarded.active.any() and np.isinf(guarded.barrier).all()
    # in the closed loop without obstacles: the same mission with the filter on and off, bit for bit
    task = solved[0][0]
    on = simulate(task, max_time=1.0, latency="none", surrogate=None, safety=True, **CALM)
    off = simulate(task, max_time=1.0, latency="none", surrogate=None, safety=False, **CALM)
    assert np.array_equal(on.x_uav, off.x_uav) and np.array_equal(on.x_ugv, off.x_ugv)
    assert off.filter_active is None and not on.filter_active.any()


def test_a_braking_plan_stops_each_robot_where_braking_takes_it_and_its_model_flies_it(cfg):
    from jaxho.dynamics import rk4, uav_ode, ugv_ode

    xa = np.zeros(12)
    xa[:3], xa[5], xa[6:9] = [1.0, 2.0, 1.5], 0.3, [1.2, -0.6, 0.3]
    xg = np.array([0.5, 0.5, 0.4, 0.0])
    plan = braking_plan(xa, xg, 2.0, cfg)
    b, bg = cfg.safety.uav_brake, cfg.safety.ugv_brake
    np.testing.assert_allclose(plan.x_uav[-1, :3], xa[:3] + xa[6:9] * np.linalg.norm(xa[6:9]) / (2 * b))
    assert plan.x_uav[-1, 5] == 0.3 and not plan.x_uav[-1, 6:].any()
    np.testing.assert_allclose(plan.x_ugv[-1], [0.5 + 0.16 / (2 * bg), 0.5, 0.0, 0.0])
    assert plan.t0 == 2.0 and plan.end == pytest.approx(2.0 + max(np.linalg.norm(xa[6:9]) / b, 0.4 / bg))
    fa, fg = rk4(lambda x, u: uav_ode(x, u, cfg.uav), 40), rk4(lambda x, u: ugv_ode(x, u, cfg.ugv), 40)
    for k, h in enumerate(plan.dt):  # each step's inputs take its node to the next (the UAV's attitude levels at its stop)
        xa1 = np.asarray(fa(plan.x_uav[k], plan.u_uav[k], h))
        np.testing.assert_allclose(xa1[[0, 1, 2, 6, 7, 8]], plan.x_uav[k + 1, [0, 1, 2, 6, 7, 8]], atol=1e-9)
        np.testing.assert_allclose(np.asarray(fg(plan.x_ugv[k], plan.u_ugv[k], h)), plan.x_ugv[k + 1], atol=1e-9)


class _Turning(ObstacleWorld):
    """The first obstacle moves off the UAV's path as announced, then turns at 0.6 s onto it at 0.5 m/s."""

    target = None

    def __init__(self, obstacles, cfg, rng, horizon):
        super().__init__(obstacles, cfg, rng, horizon)
        times, vels, starts = self.segments[0]
        at = starts[0] + 0.6 * vels[0]
        toward = (self.target - at) / np.linalg.norm(self.target - at)
        self.segments[0] = (np.array([0.0, 0.6]), np.array([vels[0], 0.5 * toward]), np.array([starts[0], at]))


def test_a_missed_replan_near_an_obstacle_takes_the_fallback(cfg, solved, monkeypatch):
    """Every replan misses (an iteration budget of one, a stopped iterate not accepted) while an obstacle turns onto
    the UAV's path, where the UAV will be 2.5 s on: at a miss whose plan in force is no longer clear the robots brake
    (recorded), and nothing collides; without the filter and the fallback the UAV flies into it."""
    import jaxho.closed_loop as cl

    task, sol = solved[0]
    t = np.concatenate([[0.0], np.cumsum(sol.dt)])
    at = [np.array([np.interp(2.5, t, x[:, i]) for i in idx]) for x, idx in ((sol.x_uav, (0, 1, 6, 7)), (sol.x_ugv, (0, 1)))]
    target, v, ugv = at[0][:2], at[0][2:], at[1]
    side = np.array([-v[1], v[0]]) / np.linalg.norm(v)
    side = side if side @ (ugv - target) < 0 else -side  # it comes from away from the UGV
    _Turning.target = target
    monkeypatch.setattr(cl, "ObstacleWorld", _Turning)
    rows = np.array([[*(target + 0.77 * side), 0.2, *(0.3 * side)]])  # at 0.6 s 0.95 m away: on the target at 2.5 s
    kw = dict(surrogate=None, max_time=5.0, latency=0.2, deadline_iterations=1, accept_feasible_at_deadline=False, **CALM)
    r = simulate(task, rows, **kw)
    assert all(x.missed for x in r.replans[1:] if x.attempts)
    assert r.fallbacks and "brake to rest" in r.fallbacks[0].fallback and "obstacle 0" in r.fallbacks[0].fallback
    assert not r.collision and r.clearance >= 0.0
    assert "fallback" in r.timeline() and "1 fallback(s)" in r.summary()
    # braking, the robots wait for a replan: each is given safety.recovery_time, not the period (all still miss here)
    after = [x.t for x in r.replans if x.t > r.fallbacks[0].t]  # (posed, solved or kept by rule)
    assert len(after) >= 2 and np.allclose(np.diff(after), cfg.safety.recovery_time)
    bare = simulate(task, rows, safety=False, fallback="filter", **kw)  # the plan in force flown on, unguarded
    assert bare.collision


def test_bad_safety_settings_are_named(cfg):
    with pytest.raises(ConfigError, match="ugv_brake .* more than the UGV has"):
        SafetyFilter(cfg.replace(safety={"ugv_brake": 2.0}))
    with pytest.raises(ConfigError, match="fallback"):
        cfg.replace(safety={"fallback": "pray"})
    with pytest.raises(ConfigError, match="uav_brake"):
        cfg.replace(safety={"uav_brake": 9.0})


class _Recording:
    """The replan planner, recording the obstacle rows each solve is posed with."""

    def __init__(self, planner):
        self.planner, self.layout, self.cfg, self.posed = planner, planner.layout, planner.cfg, []

    def solve(self, task, init=None, obstacles=None, **kw):
        self.posed.append(None if obstacles is None else np.array(obstacles))
        return self.planner.solve(task, init=init, obstacles=obstacles, **kw)


def test_a_replan_leaves_out_the_rows_of_obstacles_far_from_its_start_and_keeps_those_near(cfg, solved):
    from jaxho.closed_loop import _near, replan_planner, shifted_start

    task, sol = solved[0]
    near, far = _through(solved, cfg, "uav", 30)[1][0], np.array([5.5, -1.5, 0.2, 0.0, 0.0])
    guess = shifted_start(sol, 0.0, task, cfg)
    assert list(_near(guess, np.array([near, far]), cfg, 1.0)) == [True, False]
    assert list(_near(guess, np.array([near, far]), cfg, 50.0)) == [True, True]
    # in the loop: the far obstacle's rows left out of every replan (the first plan has them all), the near one's kept
    rows = np.array([far, [*sol.x_uav[30, :2] + [3.0, 3.0], 0.2, 0.0, 0.0]])
    rec = _Recording(replan_planner(cfg))
    r = simulate(task, rows, planner=rec, surrogate=None, max_time=1.0, latency="none", obstacle_range=0.5, **CALM)
    assert len(rec.posed[0]) == 2 and all(p is None for p in rec.posed[1:]) and len(rec.posed) > 2
    everything = _Recording(replan_planner(cfg))
    simulate(task, rows, planner=everything, surrogate=None, max_time=1.0, latency="none", obstacle_range=0.0, **CALM)
    assert all(len(p) == 2 for p in everything.posed)
    assert not r.collision
