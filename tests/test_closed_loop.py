"""The simulated world (jaxho.plant) and the feedback that follows a plan (jaxho.tracking, jaxho.closed_loop.fly)."""

import numpy as np
import pytest

from jaxho.closed_loop import _grid, fly
from jaxho.plant import ObstacleWorld, Wind
from jaxho.tracking import Plan, Tracker, hover_lqr


@pytest.fixture(scope="module")
def plan(solved):
    return solved[0][1]


@pytest.mark.slow
def test_without_feedback_or_disturbance_the_plant_flies_the_plans_inputs_like_the_fidelity_check(cfg, plan):
    f = fly(plan, cfg, feedback=False, disturbances=False)
    fid = plan.fidelity  # the plan's inputs integrated from its start by an independent fine RK4 (§6)
    end_uav = np.linalg.norm(f.x_uav[-1, :3] - plan.x_uav[-1, :3])
    assert end_uav == pytest.approx(fid.open_loop_uav, abs=2e-3)
    np.testing.assert_allclose(f.x_ugv[-1, :2], plan.x_ugv[-1, :2], atol=1e-6)  # RK2 is exact for the UGV
    assert np.all(np.diff(f.t) <= 1 / cfg.closed_loop.rate + 1e-12)
    assert set(np.round(Plan.of(plan).times, 9)) <= set(np.round(f.t, 9))  # inputs switch at the plan's nodes


def test_with_feedback_and_no_disturbance_the_flight_keeps_to_the_plan_within_the_models_own_error(per_node_cfg,
                                                                                                  per_node_solved):
    """On the per-node mesh, whose model error (centimetres on steps up to 0.5 s) is what the tracker has to absorb.
    (On the default's uniform 0.08-0.11 s steps the model error is 1.2 mm a step and the tracker's own lag behind it
    is larger: 3.7 mm at most on this task, 3.1x the model's error.)"""
    cfg, plan = per_node_cfg, per_node_solved[0][1]
    f = fly(plan, cfg, disturbances=False)
    xa, xg = f.at(Plan.of(plan).times)
    step = plan.fidelity.max_step_uav  # the RK2 model's largest one-step error on this plan
    err = np.linalg.norm(xa[:, :3] - plan.x_uav[:, :3], axis=1)
    assert err.max() <= 2.0 * step and err[-1] <= step
    np.testing.assert_allclose(xg[:, :2], plan.x_ugv[:, :2], atol=1e-3)
    assert np.all((f.u_uav >= cfg.uav.thrust_min - 1e-12) & (f.u_uav <= cfg.uav.thrust_max + 1e-12))


@pytest.mark.slow
def test_feedback_pulls_an_offset_start_back_and_wind_pushes_the_flight_off(cfg, plan):
    x0 = plan.x_uav[0].copy()
    x0[:2] += 0.15
    f = fly(plan, cfg, disturbances=False, x_uav0=x0)
    xa, _ = f.at(Plan.of(plan).times)
    err = np.linalg.norm(xa[:, :3] - plan.x_uav[:, :3], axis=1)
    assert err[-1] < 0.5 * err[0]
    calm = fly(plan, cfg, disturbances=False)
    windy = fly(plan, cfg.replace(closed_loop={"wind_std": [2.0, 2.0, 0.5]}), seed=3)
    assert np.abs(windy.wind).max() > 0.5 and np.all(calm.wind == 0)
    assert np.abs(windy.x_uav - calm.x_uav).max() > 0.01


def test_the_hover_lqr_stabilises_the_linearised_quadrotor(cfg):
    import jax
    import jax.numpy as jnp

    from jaxho.dynamics import uav_ode

    K = hover_lqr(cfg)
    u0 = jnp.full(4, cfg.uav.mass * cfg.uav.g / 4)
    A = np.asarray(jax.jacfwd(lambda x: uav_ode(x, u0, cfg.uav))(jnp.zeros(12)))
    B = np.asarray(jax.jacfwd(lambda u: uav_ode(jnp.zeros(12), u, cfg.uav))(u0))
    assert np.max(np.linalg.eigvals(A).real) >= -1e-12  # hover is not stable on its own
    assert np.max(np.linalg.eigvals(A - B @ K).real) < -1e-3
    assert Tracker(cfg).K.shape == (4, 12)


def test_the_wind_is_an_ornstein_uhlenbeck_process_of_the_configured_level():
    rng = np.random.default_rng(0)
    w = Wind(np.array([0.5, 0.5, 0.2]), 1.0, rng)
    h = 0.01
    xs = np.array([w.advance(h).copy() for _ in range(100_000)])  # 1000 correlation times
    np.testing.assert_allclose(xs.std(0), [0.5, 0.5, 0.2], rtol=0.1)
    lag = np.mean(xs[1:, 0] * xs[:-1, 0]) / np.mean(xs[:, 0] ** 2)
    assert lag == pytest.approx(np.exp(-h / 1.0), abs=2e-3)
    assert np.all(Wind(np.zeros(3), 1.0, rng).advance(h) == 0)


def test_obstacles_turn_at_random_times_continuously_and_standing_ones_stay(cfg):
    rows = np.array([[1.0, 2.0, 0.3, 0.4, 0.0], [3.0, 1.0, 0.2, 0.0, 0.0]])
    still = ObstacleWorld(rows, cfg.replace(closed_loop={"obstacle_change_rate": 0.0}), np.random.default_rng(0), 20.0)
    c, v = still.state(5.0)
    np.testing.assert_allclose(c, [[3.0, 2.0], [3.0, 1.0]])
    np.testing.assert_allclose(still.observe(5.0), [[3.0, 2.0, 0.3, 0.4, 0.0], [3.0, 1.0, 0.2, 0.0, 0.0]])
    world = ObstacleWorld(rows, cfg.replace(closed_loop={"obstacle_change_rate": 2.0}), np.random.default_rng(1), 20.0)
    times, vels, _ = world.segments[0]
    assert len(times) > 10 and np.all(np.hypot(*vels[1:].T) <= cfg.obstacles.speed_max + 1e-12)
    for t in times[1:4]:  # the path is continuous at every event
        np.testing.assert_allclose(world.state(t - 1e-9)[0], world.state(t)[0], atol=1e-8)
    assert len(world.segments[1][0]) == 1 and np.all(world.state(17.0)[0][1] == [3.0, 1.0])
    np.testing.assert_allclose(world.observe(0.0), rows)


def test_the_plants_grid_has_every_node_and_no_long_step(plan, cfg):
    p = Plan.of(plan, t0=1.5)
    ts = _grid(p, p.end - p.t0, cfg.closed_loop.rate)
    assert ts[0] == 1.5 and ts[-1] == pytest.approx(p.end)
    assert np.all(np.diff(ts) > 0) and np.max(np.diff(ts)) <= 1 / cfg.closed_loop.rate + 1e-12
    assert np.all(np.min(np.abs(ts[None] - p.times[:, None]), axis=1) < 1e-12)


@pytest.mark.parametrize("formulation", ["default", "per-node"])
def test_after_the_handover_the_uav_flies_to_its_goal_without_one(request, formulation):
    prefix = "" if formulation == "default" else "per_node_"
    planner, solved = request.getfixturevalue(prefix + "planner"), request.getfixturevalue(prefix + "solved")
    task, full = solved[0]
    alone = planner.solve(task, handed_over=True)
    assert alone.success
    if formulation == "per-node":  # no handover left: its variables at 0 (the phases have none; their row is lifted)
        assert np.all(np.abs(alone.kappa) < 1e-6) and np.all(np.abs(alone.eps) < 1e-6)
        assert alone.cost["kappa"] == pytest.approx(0.0, abs=1e-5)
    length = np.sum(np.linalg.norm(np.diff(alone.x_uav[:, :3], axis=0), axis=1))
    straight = np.linalg.norm(task[20:23] - task[4:7])
    assert length < 1.3 * straight < np.sum(np.linalg.norm(np.diff(full.x_uav[:, :3], axis=0), axis=1))
    assert alone.mission_time < full.mission_time
    again = planner.solve(task, init=full, handed_over=True)  # a start with a handover in it is cleared of it
    assert again.success and again.cost["total"] == pytest.approx(alone.cost["total"], rel=0.02)  # an optimum like it


CALM = {"wind_std": [0.0, 0.0, 0.0], "ugv_force_noise": 0.0, "obstacle_change_rate": 0.0}


@pytest.fixture(scope="module")
def calm_flight(cfg, solved):
    from jaxho.closed_loop import replan_planner, simulate

    task = solved[0][0]
    return task, simulate(task, planner=replan_planner(cfg), compare_cold=2, max_time=1.0, latency="none", **CALM)


@pytest.mark.slow
def test_a_calm_mission_flown_closed_loop_hands_over_and_reaches_its_goal(cfg, calm_flight):
    task, r = calm_flight
    assert r.success and not r.collision and np.isinf(r.clearance)
    assert r.handover_error <= cfg.closed_loop.handover_tolerance and r.goal_error <= 0.02
    ts = [p.t for p in r.replans]
    np.testing.assert_allclose(ts, np.arange(len(ts)) * cfg.closed_loop.replan_period, atol=1e-9)
    assert r.replans[0].source == "surrogate" and all(p.source in ("shifted", "none") for p in r.replans[1:])
    kept = [p for p in r.replans if p.source == "none"]  # committed to a handover within the current step, nothing solved
    assert all(p.status == "committed" and p.iterations == 0 and p.t < r.handover_time for p in kept)
    solved_ = [(i, p) for i, p in enumerate(r.replans) if i and p.source != "none"]
    assert solved_ and all(np.isfinite(p.cold_solve_time) == (i % 2 == 0) for i, p in solved_)  # compare_cold=2
    assert all(p.cold_status == "Solve_Succeeded" for _, p in solved_ if np.isfinite(p.cold_solve_time))
    assert np.all(np.diff(r.t) > 0) and r.t[-1] >= r.plans[-1].end + cfg.closed_loop.settle_time - 1e-9
    np.testing.assert_allclose(r.x_uav[0], task[4:16])


class _Failing:
    """A planner whose solves from the named starts fail at once, after the mission's first plan (a
    failure is a result, as a real one is)."""

    def __init__(self, planner, fail, failed):
        self.planner, self.fail, self.failed, self.layout = planner, set(fail), failed, planner.layout
        self.calls, self.elastic = 0, {}

    def solve(self, task, init=None, **kw):
        import dataclasses

        self.calls += 1
        name = "cold" if init is None else ("surrogate" if hasattr(init, "predict") else init.source)
        self.elastic.setdefault(name, set()).add(kw.get("elastic", True))
        if self.calls > 1 and name in self.fail:
            return dataclasses.replace(self.failed, task=task)
        return self.planner.solve(task, init=init, **kw)


@pytest.mark.slow
@pytest.mark.parametrize("fail, expect", [({"shifted"}, "surrogate"), ({"shifted", "surrogate"}, "cold"),
                                          ({"shifted", "surrogate", "cold"}, "none")])
def test_each_fallback_takes_over_when_the_starts_before_it_fail(cfg, planner, solved, fail, expect):
    import dataclasses

    from jaxho.closed_loop import simulate

    task, sol = solved[0]
    failed = dataclasses.replace(sol, success=False, status="Forced_Failure", iterations=7)
    failing = _Failing(planner, fail, failed)
    r = simulate(task, planner=failing, max_time=0.45, latency="none", **CALM)  # (no deadline: tests/test_latency.py)
    later = r.replans[1:]
    # a scene's elastic retry (from the cold start) is asked for once a replan, with the cold start's solve
    assert failing.elastic == {name: {name == "cold"} for name in failing.elastic} and "surrogate" in failing.elastic
    assert later and all(p.source == expect for p in later)
    tried = [s for s in ("shifted", "surrogate", "cold") if s in fail or s == expect]
    assert all([a[0] for a in p.attempts] == tried for p in later)
    assert all(p.iterations >= 7 * len(fail) for p in later)  # the failed attempts count
    if expect == "none":  # every start failed: the first plan is kept and flown to its end
        assert len(r.plans) == 1 and r.success
    else:
        assert len(r.plans) == len(r.replans)


@pytest.mark.slow
def test_a_flight_animates_and_the_simulate_command_flies_a_scene(calm_flight, tmp_path, capsys, monkeypatch):
    from PIL import Image

    import jaxho.closed_loop
    from jaxho.cli import main
    from jaxho.plots import animate_flight

    _, r = calm_flight
    gif = animate_flight(r, tmp_path / "calm.gif", fps=5)
    assert Image.open(gif).n_frames >= int(r.t[-1] * 5) - 1
    # the command's wiring (the flight itself is the calm one above: a full scene flight is a benchmark's job)
    seen = {}

    def fake(task, obstacles, **kw):
        seen.update(task=task, obstacles=obstacles, **kw)
        return r

    monkeypatch.setattr(jaxho.closed_loop, "simulate", fake)
    code = main(["simulate", "--scene-seed", "16", "--index", "0", "--seed", "3", "--compare-cold",
                 "--animate", str(tmp_path / "s.gif"), "--latency", "0.1"])
    out = capsys.readouterr().out
    assert code == 0 and "scene 0 of seed 16, 1 obstacles" in out and out.splitlines()[1].startswith("success")
    assert seen["seed"] == 3 and seen["compare_cold"] and len(seen["obstacles"]) == 1 and (tmp_path / "s.gif").is_file()
    assert seen["latency"] == 0.1 and "posed  adopted" in out  # every replan's posing and adoption times printed
    assert len(out.splitlines()) >= len(r.replans) + 3
    main(["simulate", "--scene-seed", "16", "--index", "0"])
    assert seen["latency"] is None  # the config's (closed_loop.latency)
    with pytest.raises(SystemExit) as e:  # refused by the parser, naming the option
        main(["simulate", "--latency", "-0.1"])
    assert e.value.code == 2 and "--latency" in capsys.readouterr().err


def _step_in_middle(t, dt_min, after=1):
    """A time in the middle of the first step from node ``after`` on that is longer than 3 dt_min."""
    k = next(k for k in range(after, len(t) - 1) if t[k + 1] - t[k] > 3 * dt_min)
    return k, 0.5 * (t[k] + t[k + 1])


def test_the_shifted_start_is_the_old_optimum_moved_node_for_node(per_node_cfg, per_node_planner, per_node_solved):
    """The per-node mesh's shifted start (jaxho.formulation.PerNode.shifted); the default's: the next test."""
    from jaxho.closed_loop import shifted_start
    from jaxho.dynamics import discrete_steps

    cfg, planner = per_node_cfg, per_node_planner
    task, sol = per_node_solved[0]
    L, N, dt_min = planner.layout, planner.layout.N, cfg.nlp.dt_min
    np.testing.assert_array_equal(shifted_start(sol, 0.0, task, cfg, L).w0, sol.w)  # nothing elapsed: the optimum itself
    f = L.unpack(sol.w)
    t = np.concatenate([[0.0], np.cumsum(f["dt"])])
    j, e = _step_in_middle(t, dt_min)
    g = L.unpack(shifted_start(sol, e, task, cfg, L).w0)
    assert g["dt"][0] == pytest.approx(t[j + 1] - e)  # the step in progress is shortened ...
    for k in ("x_uav", "x_ugv", "u_uav", "kappa", "eps"):  # ... every later node keeps its values, moved j places
        np.testing.assert_array_equal(g[k][1:len(g[k]) - j], f[k][j + 1:])
    np.testing.assert_array_equal(g["dt"][1:N - j], f["dt"][j + 1:])
    assert np.all(g["dt"][N - j:] == dt_min)
    if sol.handover_index > j:
        assert int(np.argmax(g["eps"])) == sol.handover_index - j
    uav, ugv = discrete_steps(cfg)  # the steps added at the end rest at the goal, exactly, under the NLP's model
    for k in range(N - j, N):
        np.testing.assert_allclose(np.asarray(uav(g["x_uav"][k], g["u_uav"][k], dt_min)), task[20:32], atol=1e-12)
        np.testing.assert_allclose(np.asarray(ugv(g["x_ugv"][k], g["u_ugv"][k], dt_min)), task[16:20], atol=1e-12)
    h = sol.handover_index  # past the plan's handover with none flown: a handover again, from node 2 on
    _, e = _step_in_middle(t, dt_min, after=h)
    g = L.unpack(shifted_start(sol, e, task, cfg, L).w0)
    k = int(np.argmax(g["eps"]))
    assert k >= 2 and g["eps"].sum() == 1 and np.all(g["kappa"][:k + 1] == 1) and np.all(g["kappa"][k + 1:] == 0)
    e = 0.5 * (t[h - 1] + t[h])  # the handover ends the step in progress: node 1, or moved on from node 2 if asked
    if t[h] - e >= dt_min:
        assert int(np.argmax(L.unpack(shifted_start(sol, e, task, cfg, L).w0)["eps"])) == 1
        assert int(np.argmax(L.unpack(shifted_start(sol, e, task, cfg, L, new_handover=True).w0)["eps"])) >= 2


def test_the_defaults_shifted_start_is_the_old_plan_re_meshed_onto_the_phases_left(cfg, planner, solved):
    """jaxho.formulation.Phases.shifted: the plan sampled at the new node times, node 0 the measured state and node
    N the goal; before the handover the first phase's 20 steps share the time left to it and the second phase keeps
    its duration, after it (or with new_handover) the time left is spread over the whole horizon."""
    from jaxho.closed_loop import shifted_start
    from jaxho.feasibility import check

    task, sol = solved[0]
    form, N, N1 = planner.formulation, cfg.nlp.horizon, cfg.nlp.handover_node
    t = np.concatenate([[0.0], np.cumsum(sol.dt)])

    def start(e, **kw):
        return form.trajectories(shifted_start(sol, e, task, cfg, planner.layout, **kw).w0)

    g = start(0.0)  # nothing elapsed: the optimum's states and steps, inputs fitted to them
    np.testing.assert_allclose(g["dt"], sol.dt, rtol=1e-12)
    np.testing.assert_allclose(g["x_uav"], sol.x_uav, atol=1e-9)
    np.testing.assert_allclose(g["x_ugv"], sol.x_ugv, atol=1e-9)
    r = check(task[None], g["x_uav"][None], g["x_ugv"][None], g["dt"][None], g["u_uav"][None], g["u_ugv"][None], cfg=cfg)
    assert r.defect_uav[0] < 1e-6 and r.defect_ugv[0] < 1e-6

    def sampled(g, e):  # the old plan at the new node times (its goal held after its end), but for node 0 and N
        tn = e + np.concatenate([[0.0], np.cumsum(g["dt"])])
        for name, x in (("x_uav", sol.x_uav), ("x_ugv", sol.x_ugv)):
            want = np.stack([np.interp(tn, t, x[:, i]) for i in range(x.shape[1])], axis=1)
            np.testing.assert_allclose(g[name][1:N], want[1:N], atol=1e-12)
        np.testing.assert_array_equal(g["x_uav"][0], task[4:16])
        np.testing.assert_array_equal(g["x_uav"][N], task[20:32])

    e = 0.5 * t[N1]  # half way to the handover
    g = start(e)
    assert np.ptp(g["dt"][:N1]) < 1e-15 and np.ptp(g["dt"][N1:]) < 1e-15
    assert g["dt"][:N1].sum() == pytest.approx(t[N1] - e) and g["dt"][N1:].sum() == pytest.approx(t[N] - t[N1])
    sampled(g, e)
    for after, kw in ((e, {"new_handover": True}), (t[N1] + 0.1, {})):  # the time left, evenly
        g = start(after, **kw)
        assert np.ptp(g["dt"]) < 1e-15 and g["dt"].sum() == pytest.approx(t[N] - after)
        sampled(g, after)


def test_after_the_handover_the_ugv_is_started_braking_to_where_it_can_stop(cfg, planner, solved):
    from jaxho.closed_loop import _braking, _stop, shifted_start
    from jaxho.dynamics import discrete_steps

    task, sol = solved[0]
    xg = np.array([1.0, 2.0, 0.6, -0.3])
    a = cfg.closed_loop.ugv_stop_decel
    v = np.hypot(0.6, 0.3)
    np.testing.assert_allclose(_stop(xg, a), [1.0 + 0.6 * v / (2 * a), 2.0 - 0.3 * v / (2 * a), 0.0, 0.0])
    g = _braking(shifted_start(sol, 0.0, task, cfg, planner.layout), xg, a, cfg, planner.layout)
    f = planner.formulation.trajectories(g.w0)
    t = np.concatenate([[0.0], np.cumsum(f["dt"])])
    _, ugv = discrete_steps(cfg)
    for k in range(cfg.nlp.horizon):  # RK2 is exact for the UGV under a constant force: every step but the stop's
        if t[k + 1] <= v / a or t[k] >= v / a:
            np.testing.assert_allclose(np.asarray(ugv(f["x_ugv"][k], f["u_ugv"][k], f["dt"][k])), f["x_ugv"][k + 1], atol=1e-9)
    if t[-1] >= v / a:
        np.testing.assert_allclose(f["x_ugv"][-1], _stop(xg, a), atol=1e-12)


def test_replans_stop_at_the_closed_loops_termination_and_a_bad_one_is_refused(cfg):
    from jaxho.closed_loop import replan_planner
    from jaxho.errors import ConfigError

    p = replan_planner(cfg)
    for k, v in cfg.closed_loop.termination:
        assert p.options[f"ipopt.{k}"] == v
    assert dict(cfg.closed_loop.termination)["constr_viol_tol"] <= 1e-3  # a plan holds to a millimetre
    with pytest.raises(ConfigError, match="termination"):
        cfg.replace(closed_loop={"termination": 3})


def test_an_obstacle_a_robot_has_come_within_the_margin_of_is_shrunk_for_the_replan_only_so_far(cfg, solved):
    from jaxho.closed_loop import _within_margins
    from jaxho.obstacles import ObstacleError, robot_radius, validate_obstacles

    task = solved[0][0].copy()
    r_uav, margin = robot_radius(cfg, "uav"), cfg.obstacles.margin
    far = [task[4] + 3.0, task[5] + 3.0, 0.3, 0.0, 0.0]
    near = [task[4] + 0.3 + r_uav + 0.5 * margin, task[5], 0.3, 0.1, 0.0]  # the UAV within the margin, not touching
    touching = [task[4] + 0.3 + r_uav - 0.005, task[5], 0.3, 0.0, 0.1]
    with pytest.raises(ObstacleError):
        validate_obstacles(np.array([far, near]), task, cfg)
    rows, note = _within_margins(np.array([far, near]), task, cfg)
    validate_obstacles(rows, task, cfg)  # the replan can be posed ...
    np.testing.assert_array_equal(rows[0], far)  # ... with the far one untouched and the near one shrunk just enough
    assert rows[1, 2] == pytest.approx(0.3 - 0.5 * margin - 0.01) and "obstacles[1]" in note and "UAV" in note
    np.testing.assert_array_equal(rows[1, [0, 1, 3, 4]], np.array(near)[[0, 1, 3, 4]])
    rows, note = _within_margins(np.array([touching]), task, cfg)  # touching: nothing to shrink, the replan is refused
    assert note == "" and rows[0, 2] == 0.3
    with pytest.raises(ObstacleError):
        validate_obstacles(rows, task, cfg)
    r_ugv = robot_radius(cfg, "ugv")  # a standing obstacle must keep the goals too: one near the UGV's is shrunk
    task[[0, 1, 4, 5, 16, 17, 20, 21]] = [0.0, 0.0, 0.0, 0.5, 3.0, 3.0, 0.5, 3.5]  # starts and goals apart
    by_goal = [3.0 + 0.3 + r_ugv + 0.5 * margin, 3.0, 0.3, 0.0, 0.0]
    rows, note = _within_margins(np.array([by_goal]), task, cfg)
    validate_obstacles(rows, task, cfg)
    assert rows[0, 2] == pytest.approx(0.3 - 0.5 * margin - 0.01) and "UGV's goal" in note
    # both robots within its margin: shrunk for the nearer one's start, never by more than the margin in all
    task[[0, 1, 4, 5]] = [2.0, 2.0 + 0.1 + r_ugv + margin + 0.01, 2.0 + 0.225 + r_uav + margin + 0.01, 2.0]
    rows, note = _within_margins(np.array([[2.0, 2.0, 0.3, 0.0, 0.0]]), task, cfg)
    assert rows[0, 2] == pytest.approx(0.225) and "UGV" not in note  # the UGV would need 0.1 < 0.3 - margin


def test_a_scenes_last_leg_lasts_until_the_goal_of_the_plan_in_force_has_been_held(cfg):
    from jaxho.closed_loop import _last_leg_end

    settle = cfg.closed_loop.settle_time
    assert _last_leg_end(None, 8.0, False, settle) is None  # the plan's end not near yet: no last leg
    until = _last_leg_end(None, 6.0, True, settle)
    assert until == pytest.approx(6.0 + settle)
    # a replan in the leg that moves the arrival on by less than the leg's look-ahead (the flights of 5 of the
    # 50 benchmark scenes ended 0.16-0.77 m short when only a longer plan moved the end) moves the end on
    assert _last_leg_end(until, 6.5, True, settle) == pytest.approx(6.5 + settle)
    assert _last_leg_end(until, 9.0, False, settle) == pytest.approx(9.0 + settle)
    assert _last_leg_end(until, 5.5, True, settle) == until  # never earlier than an end already set


def test_a_mission_without_a_plan_at_the_replans_margin_is_flown_at_a_plans_own(cfg):
    from jaxho.closed_loop import _relaxed, replan_planner
    from jaxho.obstacles import robot_radius

    pcfg = replan_planner(cfg).cfg
    by = pcfg.obstacles.margin - cfg.obstacles.margin
    assert by > 0
    rows = np.array([[1.0, 2.0, 0.5, 0.1, 0.0], [3.0, 0.0, 0.1, 0.0, 0.0]])
    out = _relaxed(rows, by)
    for robot in ("uav", "ugv"):  # the replan NLP's inflated radius is then a plan's own
        inflated = out[0, 2] + robot_radius(cfg, robot) + pcfg.obstacles.margin
        assert inflated == pytest.approx(rows[0, 2] + robot_radius(cfg, robot) + cfg.obstacles.margin)
    assert out[1, 2] == 0.01 and rows[1, 2] == 0.1  # a radius stays positive; the rows given are not changed
    np.testing.assert_array_equal(out[:, [0, 1, 3, 4]], rows[:, [0, 1, 3, 4]])


# ----------------------------------------------------------------------------- the flight's text (no solve: records built here)

def _replan(t, source="shifted", solve=0.1, cold=float("nan"), missed=False):
    """A replan record: solved from ``source`` in ``solve`` s (``"none"``: the plan in force kept, nothing solved)."""
    from jaxho.closed_loop import Replan

    solved = source != "none" or missed
    return Replan(t, source, 10 if solved else 0, solve if solved else 0.0, "Solve_Succeeded" if solved else "committed",
                  False, attempts=[(source, "Solve_Succeeded", 10, solve)] if solved else [], cold_solve_time=cold,
                  adopted_at=None if source == "none" else t, missed=missed)


def _flight(replans, handover=(0.04, 3.2), radii=(0.3,), clock="none"):
    """A :class:`~jaxho.closed_loop.ClosedLoop` of ``replans`` over 5 s (``handover`` NaN: none; ``radii`` empty: no obstacles)."""
    from jaxho.closed_loop import ClosedLoop

    t = np.linspace(0.0, 5.0, 6)
    return ClosedLoop(True, False, *handover, 0.01, 0.42 if radii else np.inf, t, np.zeros((6, 12)), np.zeros((6, 4)),
                      replans, [], np.zeros((6, len(radii), 2)), np.array(radii, dtype=float),
                      0.0 if clock == "none" else 0.2, clock)


def _no_nan_or_inf(text):
    import re

    assert not re.search(r"\b(nan|inf)\b", text.lower()), text


def test_the_summary_and_the_timeline_printed_together_keep_the_timelines_header_on_its_own_line(capsys):
    r = _flight([_replan(0.0, "surrogate", 0.3), _replan(0.2, solve=0.1), _replan(0.4, "none")])
    print(r.summary(), r.timeline())
    lines = capsys.readouterr().out.splitlines()
    header = [ln for ln in lines if "adopted" in ln]
    assert len(header) == 1 and header[0].split() == ["posed", "adopted", "solve", "it", "outcome"], lines
    assert lines[-3:] == r.timeline().splitlines()[-3:] and lines[0] == r.summary().splitlines()[0]
    # print(flight): the summary, then the timeline, every line of both and no other
    print(r)
    out = capsys.readouterr().out.splitlines()
    assert out == r.summary().splitlines() + [ln for ln in r.timeline().splitlines() if ln] and out == str(r).splitlines()


def test_the_solve_time_of_one_replan_is_its_value_and_of_none_is_said_never_nan():
    many = _flight([_replan(0.0, "surrogate", 0.3), _replan(0.2, solve=0.1), _replan(0.4, solve=0.2)]).summary()
    assert "solve time median 0.200 s, p95 0.290 s, max 0.300 s" in many
    one = _flight([_replan(0.0, "surrogate", 0.123)]).summary()
    assert "solve time 0.123 s" in one and "median" not in one and "p95" not in one
    none = _flight([_replan(0.0, "none"), _replan(0.2, "none")]).summary()
    assert "no replan solved" in none and "median" not in none
    for text in (many, one, none):
        _no_nan_or_inf(text)
    # the latency's line likewise: the posed replans' solve times (the first plan is solved before the start)
    lat_one = _flight([_replan(0.0, "surrogate", 0.3), _replan(0.2, solve=0.15)], clock="measured").summary()
    assert "1 replans solved" in lat_one and "its solve time, misses included: 0.150 s" in lat_one and "p95" not in lat_one.splitlines()[-1]
    lat_none = _flight([_replan(0.0, "surrogate", 0.3), _replan(0.2, "none")], clock="measured").summary()
    assert "0 replans solved" in lat_none and "solve times" not in lat_none.splitlines()[-1]
    lat_many = _flight([_replan(0.0, "surrogate"), _replan(0.2, solve=0.1), _replan(0.4, solve=0.3, missed=True)],
                       clock="measured").summary()
    assert "1 missed the deadline (50 %); their solve times, misses included: median 0.200 s, p95 0.290 s" in lat_many
    for text in (lat_one, lat_none, lat_many):
        _no_nan_or_inf(text)


def test_the_cold_to_warm_ratio_is_said_only_of_replans_solved_both_ways():
    neither = _flight([_replan(0.0, "surrogate"), _replan(0.2, "none", cold=0.5)]).summary()
    assert "cold on the same states: 0.500 s (no replan solved both ways)" in neither and "ratio" not in neither
    _no_nan_or_inf(neither)
    one = _flight([_replan(0.0, "surrogate"), _replan(0.2, solve=0.1, cold=0.5)]).summary()
    assert "cold on the same states: 0.500 s (ratio 5.0x)" in one and "median" not in one.split("cold on")[1]
    two = _flight([_replan(0.0, "surrogate"), _replan(0.2, solve=0.1, cold=0.5), _replan(0.4, solve=0.1, cold=0.3)]).summary()
    assert "cold on the same states: median 0.400 s (median ratio 4.0x)" in two
    assert "cold on" not in _flight([_replan(0.0, "surrogate")]).summary()  # no cold comparison asked for


def test_a_flight_without_a_handover_or_without_obstacles_says_so():
    nan = float("nan")
    text = _flight([_replan(0.0, "surrogate")], handover=(nan, nan), radii=()).summary()
    assert "no handover" in text and "no obstacles" in text and "handover error" not in text and "clearance" not in text
    _no_nan_or_inf(text)
    both = _flight([_replan(0.0, "surrogate")]).summary()
    assert "handover error 0.040 m at 3.20 s" in both and "clearance +0.420 m" in both
