"""Obstacles in the NLP (docs/formulation.md §2.1): input checks, the row geometry, the dense clearance, a scene solve."""

import casadi as ca
import numpy as np
import pytest

from jaxho import obstacles as ob
from jaxho import reference as ref
from jaxho.feasibility import check, clearance
from jaxho.formulation import build_nlp, formulation, variable_bounds
from jaxho.tasks import sample_tasks


@pytest.fixture(scope="module")
def task(cfg):
    """The first task of stream 77 whose starts and goals are all more than 1 m apart."""
    from jaxho.tasks import SLICES

    for t in sample_tasks(50, 77, cfg):
        pts = np.array([t[s][:2] for s in SLICES.values()])
        d = np.linalg.norm(pts[:, None] - pts[None], axis=-1)
        if np.all(d[np.triu_indices(4, 1)] > 1.0):
            return t
    raise AssertionError("no such task")


@pytest.mark.parametrize("rows, message", [
    (np.zeros((2, 4)), r"shape \(m, 5\)"),
    (np.tile([[-1.5, -1.5, 0.2, 0, 0]], (5, 1)), "5 obstacle rows, more than obstacles.max = 4"),
    ([[-1.9, -1.9, 0.05, 0, 0], [2.0, np.nan, 0.2, 0, 0]], r"obstacles\[1\]\.y is nan"),
    ([[1.0, 1.0, 0.2, np.inf, 0]], r"obstacles\[0\]\.vx is inf"),
    ([[1.0, 1.0, 0.0, 0, 0]], r"obstacles\[0\]\.radius is 0: it must be > 0"),
    ([[1.0, 1.0, -0.3, 0, 0]], r"obstacles\[0\]\.radius is -0.3"),
])
def test_bad_obstacle_rows_are_refused_naming_row_and_field(cfg, task, rows, message):
    with pytest.raises(ob.ObstacleError, match=message):
        ob.validate_obstacles(rows, task, cfg)


@pytest.mark.parametrize("where, robot", [("start", "uav"), ("start", "ugv"), ("goal", "uav"), ("goal", "ugv")])
def test_an_obstacle_holding_a_start_or_a_standing_one_holding_a_goal_is_refused(cfg, task, where, robot):
    from jaxho.tasks import SLICES

    p = task[SLICES[f"{robot}_{where}"]][:2]
    inside = [[p[0] + 0.05, p[1], 0.05, 0.0, 0.0]]  # 5 cm from the centre, inflated radius 0.05 + rho
    with pytest.raises(ob.ObstacleError, match=rf"holds the {robot.upper()}'s {where}"):
        ob.validate_obstacles(inside, task, cfg)
    if where == "goal":  # a moving obstacle may cross a goal: the robot waits
        moving = [[*inside[0][:3], 0.3, 0.0]]
        assert ob.validate_obstacles(moving, task, cfg).shape == (1, 5)


def test_both_ends_clear_by_the_chord_rule_keep_the_whole_segment_clear():
    """The row |q - c|^2 - R^2 - L^2/4 >= 0 at both ends of a segment of relative length L: every point
    of the chord is at least R from the centre (checked by sampling 201 points of each of 4000 segments)."""
    rng = np.random.default_rng(0)
    a, b = rng.uniform(-2, 2, (4000, 2)), rng.uniform(-2, 2, (4000, 2))
    R = rng.uniform(0.2, 1.0, 4000)
    L2 = np.sum((b - a) ** 2, axis=1)
    ok = (np.sum(a ** 2, axis=1) - R ** 2 - L2 / 4 >= 0) & (np.sum(b ** 2, axis=1) - R ** 2 - L2 / 4 >= 0)
    s = np.linspace(0, 1, 201)[None, :, None]
    dmin = np.min(np.linalg.norm(a[:, None] + s * (b - a)[:, None], axis=-1), axis=1)
    assert ok.sum() > 1000 and np.all(dmin[ok] >= R[ok] - 1e-12)
    assert np.any(dmin[~ok] < R[~ok])  # and the rule is not vacuous: segments it refuses do cut the circle


def test_the_half_time_sample_is_the_ugv_path_at_half_time(cfg):
    """The UGV's acceleration is constant over a step, so its continuous path is the quadratic the
    samples assume: the half-time sample equals the ODE integrated over dt/2 (hand-written RK2, 1000
    sub-steps; RK2 is exact for a constant acceleration)."""
    x0 = np.array([1.0, 2.0, 0.4, -0.3])
    u, dt = np.array([8.0, 0.7]), 0.45
    x1 = ref.ugv_rk2_np(x0, u, dt, cfg, substeps=1)
    half = ref.ugv_rk2_np(x0, u, dt / 2, cfg, substeps=1000)
    p = np.stack([x0[:2], x1[:2]])
    v = np.stack([x0[2:], x1[2:]])
    pts, ts = ob.sample_points(p, v, np.array([0.0, dt]), np.array([dt]))
    np.testing.assert_allclose(np.asarray(pts[1]), half[:2], atol=1e-12)
    assert float(ts[1]) == pytest.approx(dt / 2)


def _resting_plan(cfg, xg, xa=(5.0, 5.0, 1.0)):
    """Both robots at rest for 40 steps of 0.1 s: the UGV at ``xg`` without force, the UAV hovering at ``xa``."""
    N = cfg.nlp.horizon
    x_uav = np.zeros((1, N + 1, 12))
    x_uav[..., :3] = xa
    x_ugv = np.zeros((1, N + 1, 4))
    x_ugv[..., :2] = xg
    hover = cfg.uav.mass * cfg.uav.g / 4
    return x_uav, x_ugv, np.full((1, N, 4), hover), np.zeros((1, N, 2)), np.full((1, N), 0.1)


def test_dense_clearance_of_a_robot_at_rest_and_an_obstacle_passing_it_is_the_closed_form(cfg):
    """An obstacle of radius 0.3 at (0, 0.9) moving at 0.5 m/s along x past a UGV at rest at (1, 0):
    closest at t = 2 s, clearance 0.9 - 0.3 - 0.4 = 0.2 m; the hovering UAV far away keeps its distance."""
    plan = _resting_plan(cfg, (1.0, 0.0))
    obs = np.array([[[0.0, 0.9, 0.3, 0.5, 0.0]]])
    c = clearance(*plan, obs, cfg=cfg)
    assert c.ugv[0] == pytest.approx(0.9 - 0.3 - cfg.obstacles.ugv_radius, abs=1e-9)
    assert c.time_ugv[0] == pytest.approx(2.0, abs=1e-9)
    expect_uav = min(np.hypot(5.0 - (0.5 * t), 5.0 - 0.9) for t in np.linspace(0, 4, 4001)) - 0.3 - cfg.obstacles.uav_radius
    assert c.uav[0] == pytest.approx(expect_uav, abs=1e-6)
    # through the robot: negative; a masked-out row counts for nothing; no obstacles at all: inf
    hit = clearance(*plan, np.array([[[0.0, 0.0, 0.3, 0.5, 0.0]]]), cfg=cfg)
    assert hit.ugv[0] == pytest.approx(-0.7, abs=1e-9) and not hit.clear()[0]
    both = np.concatenate([obs, [[[0.0, 0.0, 0.3, 0.5, 0.0]]]], axis=1)
    assert clearance(*plan, both, mask=[[True, False]], cfg=cfg).ugv[0] == pytest.approx(c.ugv[0])
    assert np.isinf(clearance(*plan, np.zeros((1, 0, 5)), cfg=cfg).worst[0])
    with pytest.raises(ValueError, match="obstacles has shape"):
        clearance(*plan, np.zeros((1, 2, 4)), cfg=cfg)


def test_a_solutions_clearance_is_its_one_plans_numbers_while_a_batch_keeps_its_arrays(cfg):
    """``Solution.clearance`` of one plan holds floats (``sol.clearance.worst`` is a number, not a 1-entry array);
    :func:`clearance` over many plans keeps one entry per plan; a plan without finite values gives NaN."""
    import dataclasses
    import math

    from jaxho.planner import Solution

    xa, xg, ua, ug, dt = (a[0] for a in _resting_plan(cfg, (1.0, 0.0)))
    N = cfg.nlp.horizon
    obs = np.array([[0.0, 0.9, 0.3, 0.5, 0.0]])
    sol = Solution(np.zeros(32), True, "Solve_Succeeded", 0, 0.0, 0.0, {}, xa, xg, ua, ug, np.zeros(N), np.zeros(N + 1),
                   np.zeros(N), dt, 0, np.zeros(1), np.zeros(1), np.zeros(1), obstacles=obs, cfg=cfg)
    c = sol.clearance
    assert all(type(v) is float for v in (c.worst, c.uav, c.ugv, c.time_uav, c.time_ugv)), c
    assert c.ugv == pytest.approx(0.9 - 0.3 - cfg.obstacles.ugv_radius, abs=1e-9) and c.time_ugv == pytest.approx(2.0)
    assert c.worst == min(c.uav, c.ugv) and c.clear() is True and f"{c.worst:+.3f}" == f"{c.ugv:+.3f}"
    many = clearance(*(np.stack([a, a]) for a in (xa, xg, ua, ug, dt)), np.stack([obs, obs]), cfg=cfg)
    assert many.worst.shape == (2,) and many.uav.shape == (2,) and many.clear().shape == (2,)
    assert many.worst[1] == c.worst and many.plan(1) == c
    crashed = dataclasses.replace(sol, x_uav=np.full_like(xa, np.nan)).clearance
    assert math.isnan(crashed.worst) and crashed.clear() is False
    assert dataclasses.replace(sol, obstacles=None).clearance is None


def test_a_scene_nlp_keeps_the_obstacle_free_rows_and_cost(cfg, task):
    free, scene = build_nlp(cfg), build_nlp(cfg, obstacles=2)
    assert scene.layout.n_w == free.layout.n_w + cfg.nlp.horizon + 1
    assert scene.layout.n_g == free.layout.n_g + cfg.nlp.horizon + 2 * 2 * 2 * 2 * cfg.nlp.horizon
    F, S = free.functions(), scene.functions()
    rng = np.random.default_rng(2)
    lo, hi = variable_bounds(task, cfg, free.layout)
    for _ in range(3):
        w = np.where(np.isfinite(lo) & np.isfinite(hi), lo + rng.uniform(size=lo.size) * (hi - lo), rng.normal(size=lo.size))
        f = formulation(cfg).trajectories(w)  # (the default's steps are its variables h_0..h_N-1)
        t = ob.node_times(f["dt"])
        obs = np.array([[1.0, 2.0, 0.3, 0.2, -0.1], [3.0, 0.5, 0.5, 0.0, 0.0]])
        f0, g0 = F(w, task)
        f1, g1 = S(np.concatenate([w, t]), np.concatenate([task, obs.ravel()]))
        g1 = np.asarray(g1).ravel()
        assert float(f1) == float(f0)
        np.testing.assert_array_equal(g1[:free.layout.n_g], np.asarray(g0).ravel())
        np.testing.assert_allclose(g1[free.layout.n_g:free.layout.n_g + cfg.nlp.horizon], 0.0, atol=1e-12)  # times consistent
        rows = np.asarray(ob.scene_rows(f["x_uav"], f["x_ugv"], t, f["dt"], obs, cfg))
        np.testing.assert_allclose(g1[free.layout.n_g + cfg.nlp.horizon:], rows, rtol=1e-12, atol=1e-12)
    assert np.all(scene.ubg[free.layout.n_g + cfg.nlp.horizon:] == np.inf)
    assert isinstance(scene.g, ca.SX)


def _scene(planner, task):
    """The obstacle-free optimum, then the same task with a standing obstacle on the UAV's path at
    k = 20 and one crossing the UGV's path at the time it passes k = 20."""
    free = planner.solve(task)
    t20 = float(np.sum(free.dt[:20]))
    c_uav = free.x_uav[20, :2]
    v = np.array([0.0, 0.4])
    c_ugv = free.x_ugv[20, :2] - v * t20  # where it starts so that it is on the UGV's path at t20
    obs = np.array([[*c_uav, 0.3, 0.0, 0.0], [*c_ugv, 0.25, *v]])
    return free, obs, planner.solve(task, obstacles=obs)


@pytest.fixture(scope="module")
def scene(planner, task):
    """:func:`_scene` in the default formulation."""
    return _scene(planner, task)


@pytest.mark.slow
def test_a_scene_solve_is_feasible_clear_densely_and_goes_around(cfg, scene):
    free, obs, sol = scene
    assert sol.success, sol.status
    assert sol.obstacles.shape == (2, 5) and free.obstacles is None and free.clearance is None
    rep = check(sol.task[None], sol.x_uav[None], sol.x_ugv[None], sol.dt[None], sol.u_uav[None], sol.u_ugv[None], cfg=cfg)
    assert rep.worst[0] <= 1e-6
    c = sol.clearance
    assert c.clear(0.01), (c.uav, c.ugv)
    assert np.min(clearance(free.x_uav[None], free.x_ugv[None], free.u_uav[None], free.u_ugv[None], free.dt[None],
                            obs[None], cfg=cfg).worst) < -0.2  # the obstacle-free plan runs through them
    # every sampled point of both robots keeps radius + robot radius + margin (the rows' own guarantee at the samples)
    t = ob.node_times(sol.dt)
    for robot, x in (("uav", sol.x_uav), ("ugv", sol.x_ugv)):
        pts, ts = ob.sample_points(x[:, :2], x[:, 6:8] if robot == "uav" else x[:, 2:4], t, sol.dt)
        d = np.linalg.norm(np.asarray(pts)[None] - np.asarray(ob.centres(obs, np.asarray(ts))).transpose(1, 0, 2), axis=-1)
        R = obs[:, 2, None] + ob.robot_radius(cfg, robot) + cfg.obstacles.margin
        assert np.all(d >= R - 1e-6)
    assert sol.cost["total"] > free.cost["total"]


@pytest.mark.slow
def test_scene_and_obstacle_free_solves_warm_start_each_other_with_multipliers(cfg, planner, scene):
    free, obs, sol = scene
    again = planner.solve(sol.task, init=sol.as_guess(with_duals=True), obstacles=obs)
    # (on the default this restart from the scene's optimum, 128 iterations cold, takes 49 iterations and ends at a
    # 0.3 % cheaper optimum nearby: not the third of the cold solve the per-node mesh's takes, the next test)
    assert again.success and again.lam_g.size == planner.scene_nlp(2).layout.n_g
    # an obstacle-free guess (multipliers included) starts a scene, and a scene's an obstacle-free solve
    assert planner.solve(sol.task, init=free.as_guess(with_duals=True), obstacles=obs).success
    back = planner.solve(sol.task, init=sol.as_guess(with_duals=True))
    assert back.success and back.lam_g.size == planner.layout.n_g
    with pytest.raises(ValueError, match="a scene NLP has 1 to obstacles.max = 4"):
        planner.scene_nlp(5)


@pytest.mark.slow
def test_a_per_node_scene_restarted_from_its_optimum_and_multipliers_takes_a_third_of_the_cold_iterations(
        per_node_planner, task):
    _, obs, sol = _scene(per_node_planner, task)
    assert sol.success, sol.status
    again = per_node_planner.solve(sol.task, init=sol.as_guess(with_duals=True), obstacles=obs)
    assert again.success and again.iterations < sol.iterations / 3


@pytest.mark.slow
def test_scenes_are_deterministic_valid_and_block_the_obstacle_free_optimum(cfg, planner):
    from jaxho.scenes import sample_scene

    task, obs = sample_scene(3030, 1, cfg, planner)
    again_task, again = sample_scene(3030, 1, cfg, planner)
    np.testing.assert_array_equal(task, again_task)
    np.testing.assert_array_equal(obs, again)
    other = sample_scene(3030, 2, cfg, planner)[1]
    assert obs.shape != other.shape or not np.array_equal(obs, other)
    for o in (obs, other):
        assert 1 <= len(o) <= cfg.obstacles.max
        assert np.all((o[:, 2] >= cfg.obstacles.radius[0]) & (o[:, 2] <= cfg.obstacles.radius[1]))
        assert np.all(np.hypot(o[:, 3], o[:, 4]) <= cfg.obstacles.speed_max + 1e-12)
        ob.validate_obstacles(o, task if o is obs else sample_scene(3030, 2, cfg, planner)[0], cfg)
    free = planner.solve(task)
    first = clearance(free.x_uav[None], free.x_ugv[None], free.u_uav[None], free.u_ugv[None], free.dt[None],
                      obs[None, :1], cfg=cfg)
    assert first.worst[0] < -obs[0, 2]  # the first obstacle sits on a robot's obstacle-free path when it passes


@pytest.mark.slow
def test_elastic_rows_keep_a_feasible_plan_and_report_a_blocked_goal_as_no_success(cfg, scene):
    from jaxho.planner import HandoverPlanner
    from jaxho.tasks import SLICES

    free, obs, sol = scene
    elastic = HandoverPlanner(cfg.replace(obstacles={"slack_weight": 1000.0, "retry_slack_weight": 0.0}))
    assert elastic.scene_nlp(2).layout.n_w == planner_n_w(cfg, 2) + 2 * 2 * 2 * 2 * cfg.nlp.horizon  # a slack per row
    same = elastic.solve(sol.task, init=sol, obstacles=obs)
    assert same.success and same.info["obstacle_slack"] <= cfg.obstacles.slack_tol
    assert sol.cost["total"] * 0.99 <= same.cost["total"] <= sol.cost["total"] * (1 + 1e-6)  # that plan or a nearby optimum
    # an obstacle creeping over the UGV's goal (1 mm/s) holds it for the whole horizon: no plan can arrive
    g = sol.task[SLICES["ugv_goal"]][:2]
    blocked = elastic.solve(sol.task, obstacles=[[g[0], g[1], 0.3, 0.001, 0.0]])
    assert not blocked.success
    assert blocked.status.startswith("Obstacle_Slack") or blocked.status != "Solve_Succeeded"


def planner_n_w(cfg, m):
    """The hard scene NLP's variables: the stages and the node times."""
    return formulation(cfg).layout(obstacles=m).n_w


@pytest.mark.slow
def test_a_scene_that_stops_locally_infeasible_succeeds_in_the_elastic_retry(per_node_cfg, per_node_planner):
    """Scene 49 of seed 0 on the per-node mesh: the hard rows stop IPOPT in a local infeasibility from the cold
    start (and from the obstacle-free optimum); the elastic retry from the cold start finds a plan that keeps every
    row. (The default's cold start, and its scene 49, differ: solved hard.)"""
    from jaxho.feasibility import check
    from jaxho.scenes import sample_scene

    cfg, planner = per_node_cfg, per_node_planner
    task, obs = sample_scene(0, 49, cfg, planner)
    sol = planner.solve(task, obstacles=obs)
    assert sol.success and sol.init_source == "cold+elastic"
    # the failed hard attempt is a result, not an exception, and its iterations count in the total
    assert sol.info["elastic_retry"]["status"] == "Infeasible_Problem_Detected"
    assert 0 < sol.info["elastic_retry"]["iterations"] < sol.iterations
    assert sol.info["obstacle_slack"] <= cfg.obstacles.slack_tol
    assert sol.clearance.worst >= -0.01
    hard = planner.solve(task, obstacles=obs, elastic=False)  # without the retry: the hard attempt alone
    assert not hard.success and hard.status == "Infeasible_Problem_Detected" and hard.init_source == "cold"
    assert hard.iterations == sol.info["elastic_retry"]["iterations"] and "elastic_retry" not in hard.info
    rep = check(task[None], sol.x_uav[None], sol.x_ugv[None], sol.dt[None], sol.u_uav[None], sol.u_ugv[None], cfg=cfg)
    assert rep.worst[0] < 1e-6


def test_a_start_is_timed_to_end_when_no_obstacle_holds_a_goal(cfg):
    """An obstacle passing over the UAV's goal (0.5 m/s along x) holds it for a window of mission times:
    a start whose duration falls in it is stretched past the window by the hold (never squeezed while a
    longer free duration exists); one held to the end of the duration box is shortened to before it; a free
    duration, or a goal held for the whole box, leaves the start as it was."""
    goal = np.array([1.0, 2.0])
    R = 0.3 + ob.robot_radius(cfg, "uav") + cfg.obstacles.margin  # 0.75 m
    row = np.array([[goal[0] - 2.0, goal[1], 0.3, 0.5, 0.0]])  # over the goal from t = (2 - R) / 0.5 to (2 + R) / 0.5
    lo, hi = (2.0 - R) / 0.5, (2.0 + R) / 0.5
    goals = {"uav": goal, "ugv": np.array([-1.5, -1.5])}
    assert ob.goal_free_duration(1.0, goals, row, cfg) == 1.0  # before the obstacle arrives
    for T in (lo + 0.1, hi - 0.2):
        got = ob.goal_free_duration(T, goals, row, cfg)
        assert hi + 0.25 - 1e-9 <= got <= hi + 0.25 + 0.05 + 1e-9, (T, got)
        centre = np.asarray(ob.centres(row, got))[0]
        assert np.hypot(*(centre - goal)) >= R  # independently: the goal is clear at the end
    arriving = np.array([[goal[0] - 1.35, goal[1], 0.3, 0.1, 0.0]])  # holds the goal from 6 s to past N dt_max = 20 s
    got = ob.goal_free_duration(8.0, goals, arriving, cfg)
    assert 6.0 - 0.25 - 0.05 - 1e-9 <= got <= 6.0 - 0.25 + 1e-9, got
    creeping = np.array([[goal[0], goal[1], 0.3, 0.001, 0.0]])  # on the goal throughout: nothing to gain
    assert ob.goal_free_duration(3.0, goals, creeping, cfg) == 3.0
    assert ob.goal_free_duration(3.0, goals, np.zeros((0, 5)), cfg) == 3.0


@pytest.mark.slow
def test_a_scene_whose_goals_are_free_only_late_is_solved_cold(per_node_cfg, per_node_planner):
    """Scene 84 of seed 2028 on the per-node mesh (a scene's first obstacle is placed on the formulation's own
    obstacle-free path: the default's scene 84 is another): an obstacle holds the UAV's goal until 4.2 s and then
    the UGV's until 9.1 s, so every plan lasts about 10 s. Timed as usual (4.3 s), the cold start stopped IPOPT in a
    local infeasibility and the elastic retry too; timed to end when both goals are free, it is solved."""
    from jaxho.formulation import cold_start
    from jaxho.scenes import sample_scene

    cfg, planner = per_node_cfg, per_node_planner
    task, obs = sample_scene(2028, 84, cfg, planner)
    start = planner.formulation.trajectories(planner.cold_start(task, obs).w0)
    untimed = planner.formulation.trajectories(cold_start(task, cfg).w0)
    assert np.sum(untimed["dt"]) < 5.0 and np.sum(start["dt"]) > 9.1
    sol = planner.solve(task, obstacles=obs)
    assert sol.success and sol.init_source == "cold", sol.status
    assert np.sum(sol.dt) > 9.1 and sol.clearance.worst >= -0.01
