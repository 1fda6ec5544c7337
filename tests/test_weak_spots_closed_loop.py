"""The closed loop held to independent recomputations (issue 37): the plant and the tracker of a flight recomputed
step by step in numpy over jaxho.reference's ODEs, and a scene flown by :func:`jaxho.simulate` whose collision,
clearance, skipped replans and obstacle estimates are recomputed from its own record (its public behaviour only)."""

import numpy as np
import pytest
from scipy.linalg import solve_continuous_are

from jaxho import reference as ref
from jaxho.tracking import Plan


def _odes(cfg):
    return (lambda x, u: ref.uav_ode_np(x, u, cfg)), (lambda x, u: ref.ugv_ode_np(x, u, cfg))


def _hover_lqr(cfg):
    """The LQR gain about hover from the reference ODE, its Jacobians by complex steps (exact to rounding)."""
    P = ref.params(cfg)[0]
    u0 = np.full(4, cfg.uav.mass * cfg.uav.g / 4)

    def jac(f, x0):
        cols = []
        for j in range(len(x0)):
            d = np.zeros(len(x0), complex)
            d[j] = 1e-30j
            cols.append(np.imag(np.array(f(x0.astype(complex) + d))) / 1e-30)
        return np.stack(cols, axis=1)

    A = jac(lambda x: ref._uav_rhs(x, u0.astype(complex), P, np), np.zeros(12))
    B = jac(lambda u: ref._uav_rhs(np.zeros(12, complex), u, P, np), u0)
    Q, R = np.diag(cfg.closed_loop.uav_q), cfg.closed_loop.uav_r * np.eye(4)
    return np.linalg.solve(R, B.T @ solve_continuous_are(A, B, Q, R))


def test_simulate_refuses_a_negative_compare_cold(cfg):
    from jaxho.closed_loop import simulate
    from jaxho.tasks import sample_task

    with pytest.raises(ValueError, match=r"compare_cold must be a bool or a positive int, got -1"):
        simulate(sample_task(0, 0, cfg), compare_cold=-1, planner=object(), surrogate=None)


@pytest.fixture(scope="module")
def plan(solved):
    return solved[0][1]


@pytest.mark.slow
def test_the_plant_flies_a_plans_inputs_to_where_an_independent_integration_ends(cfg, plan):
    """Without feedback or disturbance: the whole end state of both robots, against numpy RK4 over the reference
    ODEs on the flight's own samples (measured: 4e-15) and on the fidelity check's grid (50 RK4 steps per plan
    step; measured: 3e-9, two discretisations of one flow), not only the end point's distance from the goal."""
    from jaxho.closed_loop import fly

    f = fly(plan, cfg, feedback=False, disturbances=False)
    uav, ugv = _odes(cfg)
    times = Plan.of(plan).times
    xa, xg = plan.x_uav[0].copy(), plan.x_ugv[0].copy()
    for i in range(len(f.t) - 1):  # the plan's input of the step each sample interval lies in
        k = min(int(np.searchsorted(times, f.t[i], side="right")) - 1, len(plan.dt) - 1)
        xa = ref.rk4_np(uav, xa, plan.u_uav[k], f.t[i + 1] - f.t[i])
        xg = ref.rk4_np(ugv, xg, plan.u_ugv[k], f.t[i + 1] - f.t[i])
    np.testing.assert_allclose(f.x_uav[-1], xa, rtol=0, atol=1e-12)
    np.testing.assert_allclose(f.x_ugv[-1], xg, rtol=0, atol=1e-12)
    xa = plan.x_uav[0].copy()
    for k in range(len(plan.dt)):
        xa = ref.rk4_np(uav, xa, plan.u_uav[k], plan.dt[k], cfg.fidelity.substeps)
    np.testing.assert_allclose(f.x_uav[-1], xa, rtol=0, atol=3e-8)
    assert np.linalg.norm(f.x_uav[-1, :3] - plan.x_uav[-1, :3]) == pytest.approx(plan.fidelity.open_loop_uav, abs=3e-8)


@pytest.mark.slow
def test_every_input_and_plant_step_of_a_tracked_flight_is_the_feedback_law_recomputed(cfg, plan):
    """With feedback, calm: each sample's inputs are the law of docs/formulation.md §10 recomputed here (the
    reference flown from the step's node by RK4 of ``reference_substeps``, the LQR gain from complex-step
    Jacobians of the reference ODE, the UGV's PD force), and each plant step is one RK4 step of the reference
    ODE with those inputs. Measured: inputs to 3e-14, steps to 2e-16."""
    from jaxho.closed_loop import fly

    f = fly(plan, cfg, disturbances=False)
    uav, ugv = _odes(cfg)
    K, c, g = _hover_lqr(cfg), cfg.closed_loop, cfg.ugv
    times = Plan.of(plan).times
    inside = 0
    for i in range(len(f.t) - 1):
        h = f.t[i + 1] - f.t[i]
        np.testing.assert_allclose(f.x_uav[i + 1], ref.rk4_np(uav, f.x_uav[i], f.u_uav[i], h), rtol=0, atol=1e-12)
        np.testing.assert_allclose(f.x_ugv[i + 1], ref.rk4_np(ugv, f.x_ugv[i], f.u_ugv[i], h), rtol=0, atol=1e-12)
        if f.t[i] >= times[-1]:
            continue
        inside += 1
        k = min(int(np.searchsorted(times, f.t[i], side="right")) - 1, len(plan.dt) - 1)
        tau = f.t[i] - times[k]
        xa = ref.rk4_np(uav, plan.x_uav[k], plan.u_uav[k], tau, c.reference_substeps)
        xg = ref.rk4_np(ugv, plan.x_ugv[k], plan.u_ugv[k], tau, c.reference_substeps)
        e = f.x_uav[i] - xa
        e[5] = (e[5] + np.pi) % (2 * np.pi) - np.pi
        np.testing.assert_allclose(f.u_uav[i], np.clip(plan.u_uav[k] - K @ e, cfg.uav.thrust_min, cfg.uav.thrust_max),
                                   rtol=0, atol=1e-11)
        f_ff, zeta = plan.u_ugv[k]
        F = g.mass * (f_ff * np.array([np.cos(zeta), np.sin(zeta)]) / g.mass + c.ugv_kp * (xg[:2] - f.x_ugv[i, :2])
                      + c.ugv_kd * (xg[2:] - f.x_ugv[i, 2:]))
        assert f.u_ugv[i, 0] == pytest.approx(np.clip(np.hypot(*F), g.force_min, g.force_max), abs=1e-11)
        if np.hypot(*F) > 1e-6:
            assert np.cos(f.u_ugv[i, 1] - np.arctan2(F[1], F[0])) == pytest.approx(1.0, abs=1e-12)
    assert inside > 100


class _Blind:
    """The replan planner, blind to the obstacles (it solves every replan obstacle-free), recording what it is
    told: ``calls`` holds each solve's obstacle rows."""

    def __init__(self, planner):
        self.planner, self.layout, self.cfg, self.calls = planner, planner.layout, planner.cfg, []

    def solve(self, task, init=None, obstacles=None, **kw):
        self.calls.append(None if obstacles is None else np.array(obstacles, copy=True))
        return self.planner.solve(task, init=init, **kw)


def _task(g0, a0, gN, aN):
    t = np.zeros(32)
    t[0:2], t[4:7], t[16:18], t[20:23] = g0, a0, gN, aN
    return t


@pytest.fixture(scope="module")
def blind_flight(cfg):
    """A mission whose UGV drives 3 m along y = 1 through a standing obstacle of radius 0.35 m at its midpoint,
    flown with a planner that does not see it and without the safety filter; a second obstacle moves far away, turning
    at random (2 events a second). No wind, no force noise; the idealised loop (each replan adopted when posed, from
    the states then)."""
    from jaxho.closed_loop import replan_planner, simulate

    task = _task((0.5, 1.0), (1.0, 0.5, 1.0), (3.5, 1.0), (3.5, 2.5, 1.0))
    obs = np.array([[2.0, 1.0, 0.35, 0.0, 0.0], [7.5, -2.5, 0.3, 0.0, 0.3]])
    blind = _Blind(replan_planner(cfg))
    r = simulate(task, obs, seed=3, planner=blind, wind_std=[0.0, 0.0, 0.0], ugv_force_noise=0.0, obstacle_change_rate=2.0,
                 latency="none", safety=False, obstacle_range=0.0)  # no filter to save it; every obstacle's rows posed
    return task, obs, blind, r


def _surface_distance(cfg, r, centres):
    """``(samples, robots, obstacles)``: each robot's x-y distance from each obstacle's surface, its radius included."""
    out = []
    for x, rho in ((r.x_uav, cfg.obstacles.uav_radius), (r.x_ugv, cfg.obstacles.ugv_radius)):
        out.append(np.linalg.norm(x[:, None, :2] - centres, axis=-1) - r.radii[None] - rho)
    return np.stack(out, axis=1)


@pytest.mark.slow
def test_a_flight_through_an_obstacle_is_a_collision_recomputed_from_its_record(cfg, blind_flight):
    """The collision flag, the clearance and the success are those of the flown path: recomputed here from the
    record's states, the standing obstacle's true (fixed) centre and the moving one's recorded centres.
    Measured: the clearance agrees exactly (one formula, the same samples)."""
    task, obs, _, r = blind_flight
    np.testing.assert_array_equal(r.obstacles[:, 0], np.broadcast_to(obs[0, :2], (len(r.t), 2)))  # standing: it stays
    np.testing.assert_array_equal(r.radii, obs[:, 2])
    d = _surface_distance(cfg, r, r.obstacles)
    assert r.clearance == pytest.approx(float(d.min()), abs=1e-12)
    assert d.min() < -0.1 and d[:, 1].min() == d.min()  # the UGV drove into it ...
    assert r.collision and not r.success  # ... and that is a collision, whatever else went right
    assert np.isfinite(r.handover_time) and r.goal_error <= cfg.closed_loop.goal_tolerance


@pytest.mark.slow
def test_replans_are_skipped_exactly_while_a_robot_or_a_goal_is_within_a_centimetre_of_an_obstacle(cfg, blind_flight):
    """docs/formulation.md §10: a robot within 1 cm of an obstacle's true surface (or a standing obstacle there on
    a goal) leaves no NLP to pose, and the plan is kept ("skipped"); nearer than the margin but further than
    that, the obstacle is shrunk and the replan made. Recomputed from the record at each replan's time (a sample
    of the flight), the UGV's goal after the handover being where it stops braking from its state at the first
    replan after it (``ugv_stop_decel``); the last leg's "clear" replans come first and are left out. (No replan is
    "committed" to a handover ending the step in progress here: the default's handover is node N1 of every start,
    never the shifted start's node 1, so that rule of the idealised loop is the per-node mesh's; the replans that
    are neither skipped nor clear are solved.)"""
    _, obs, _, r = blind_flight
    d = _surface_distance(cfg, r, r.obstacles).min(axis=(1, 2))
    statuses = [p.status for p in r.replans]
    assert "skipped" in statuses and "clear" in statuses and "Solve_Succeeded" in statuses[1:]
    first = next(p for p in r.replans if p.handed_over)
    x = r.x_ugv[int(np.flatnonzero(np.isclose(r.t, first.t, rtol=0, atol=1e-9))[-1])]
    stop = x[:2] + x[2:] * np.linalg.norm(x[2:]) / (2 * cfg.closed_loop.ugv_stop_decel)
    goal_gap = np.linalg.norm(stop - obs[0, :2]) - obs[0, 2] - cfg.obstacles.ugv_radius  # the standing obstacle
    reasons = set()
    for p in r.replans[1:]:
        if p.status == "clear":
            continue
        i = int(np.flatnonzero(np.isclose(r.t, p.t, rtol=0, atol=1e-9))[-1])
        start_hit, goal_hit = d[i] < 0.01, p.handed_over and goal_gap < 0.01
        assert (p.status == "skipped") == (start_hit or goal_hit), (p.t, p.status, d[i], goal_gap)
        if p.status == "skipped":
            assert p.source == "none" and p.iterations == 0 and "kept the plan" in p.note
            reason = "start" if start_hit else "goal"
            assert f"'s {reason}: it is" in p.note, p.note
            reasons.add(reason)
    assert "start" in reasons  # the robots drove into the obstacle (and here the UGV's braking goal lies in it too)
    clear = [p for p in r.replans if p.status == "clear"]  # the last leg, after the handover: the plan in force kept
    assert all(p.t > r.handover_time and p.handed_over and p.iterations == 0 for p in clear)
    assert r.replans[-1].status == "clear"


@pytest.mark.parametrize("robot, where, moving", [("ugv", "start", False), ("uav", "start", True), ("ugv", "goal", False),
                                                   ("uav", "goal", False)])
def test_the_skip_rule_is_a_centimetre_of_the_true_surface(cfg, robot, where, moving):
    """The rule each replan of :func:`jaxho.simulate` applies (docs/formulation.md §10), at gaps around its
    threshold that the flown scene above may not sample: the estimates shrunk where a robot is within the margin
    (``_within_margins``), then validated; refused (a "skipped" replan) exactly where the robot's start (or, for a
    standing obstacle, its goal) is nearer than 1 cm to the true surface, its own radius included."""
    from jaxho.closed_loop import _within_margins, replan_planner
    from jaxho.obstacles import ObstacleError, robot_radius, validate_obstacles
    from jaxho.tasks import SLICES

    pcfg = replan_planner(cfg).cfg
    points = {"ugv_start": (0.0, 0.0), "uav_start": (5.0, 0.0), "ugv_goal": (0.0, 5.0), "uav_goal": (5.0, 5.0)}
    task = _task(points["ugv_start"], (*points["uav_start"], 1.0), points["ugv_goal"], (*points["uav_goal"], 1.0))
    p = task[SLICES[f"{robot}_{where}"]][:2]
    radius = 0.35
    for gap in (0.0, 0.005, 0.009, 0.011, 0.02, 0.04, 0.1, 0.5):
        centre = p + np.array([1.0, 1.0]) / np.sqrt(2) * (radius + robot_radius(cfg, robot) + gap) * (1 if p[1] < 2 else -1)
        obs = np.array([[*centre, radius, *((0.2, 0.0) if moving else (0.0, 0.0))]])
        rows, _ = _within_margins(obs, task, pcfg)
        try:
            validate_obstacles(rows, task, pcfg)
            refused = False
        except ObstacleError:
            refused = True
        assert refused == (gap < 0.01), (robot, where, gap, rows)
        assert 0 < rows[0, 2] <= radius


@pytest.mark.slow
def test_every_replan_is_told_the_obstacles_where_they_are_then(cfg, blind_flight):
    """The obstacles a replan is posed with are their true centres and velocities at its time (the moving one turned
    since the start), radii at most the true ones (shrunk where a robot is within the margin). Each solve call is
    matched to its replan by the replans' attempts, in order; the velocity against the displacement to the next
    sample or from the previous one (a turn falls inside at most one of those 5 ms intervals)."""
    _, obs, blind, r = blind_flight
    calls = iter(blind.calls)
    turned = False
    for p in r.replans:
        i = int(np.flatnonzero(np.isclose(r.t, p.t, rtol=0, atol=1e-9))[-1])
        ahead = (r.obstacles[i + 1] - r.obstacles[i]) / (r.t[i + 1] - r.t[i])
        behind = (r.obstacles[i] - r.obstacles[i - 1]) / (r.t[i] - r.t[i - 1]) if i else ahead
        for _ in p.attempts:
            got = next(calls)
            np.testing.assert_allclose(got[:, :2], r.obstacles[i], rtol=0, atol=1e-12)
            err = np.minimum(np.abs(got[:, 3:5] - ahead).max(axis=1), np.abs(got[:, 3:5] - behind).max(axis=1))
            assert np.all(err <= 1e-9), (p.t, got[:, 3:5], ahead, behind)
            assert np.all(got[:, 2] <= obs[:, 2]) and np.all(got[:, 2] > 0)
            turned |= not np.allclose(got[1, 3:5], obs[1, 3:5])
    assert next(calls, "done") == "done" and turned
