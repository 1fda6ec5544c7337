"""Time in the closed loop (issue 33, docs/formulation.md §10): a replan posed at ``t`` from the states predicted at
``t + L``, the robots flying the plan in force meanwhile, the new plan taking over at ``t + L`` only if it was solved
by its deadline; ``latency="none"`` the idealised loop. The flights are calm (no wind, no force noise) and short, so
that the world is deterministic and every segment of a flight can be flown again here and compared exactly."""

import dataclasses

import numpy as np
import pytest

from jaxho.closed_loop import Latency, Simulator, simulate
from jaxho.errors import ConfigError

CALM = {"wind_std": [0.0, 0.0, 0.0], "ugv_force_noise": 0.0, "obstacle_change_rate": 0.0}


def test_the_default_latency_is_the_replan_period_on_the_measured_clock_and_bad_ones_are_refused(cfg):
    assert Latency.of(None, cfg) == Latency(cfg.closed_loop.replan_period, "measured")
    assert Latency.of("none", cfg).seconds == 0.0 and Latency.of("none", cfg).clock == "none"
    fixed = Latency.of(0.15, cfg.replace(closed_loop={"deadline_iterations": 40}))
    assert (fixed.seconds, fixed.clock, fixed.iterations) == (0.15, "iterations", 40)
    assert not fixed.late(99.0, 40) and fixed.late(0.0, 41)  # a fixed latency's deadline ignores the wall clock
    assert Latency.of(0.15, cfg).late(99.0, 10_000) is False  # no budget: in time unless it fails
    measured = Latency.of("period", cfg)
    assert measured.late(cfg.closed_loop.replan_period + 1e-3, 0) and not measured.late(0.5 * cfg.closed_loop.replan_period, 10_000)
    for bad, why in ((-0.1, "negative"), ("soon", "is not one"), (True, "is not one"), (float("nan"), "is not one")):
        with pytest.raises(ConfigError, match=f"latency = .* {why}"):
            Latency.of(bad, cfg)
        with pytest.raises(ConfigError, match="latency"):
            cfg.replace(closed_loop={"latency": bad})
    with pytest.raises(ConfigError, match="deadline_iterations"):
        cfg.replace(closed_loop={"deadline_iterations": -1})
    with pytest.raises(ConfigError, match="latency = -1"):  # refused before anything is built or solved
        simulate(np.zeros(32), latency=-1, planner=object(), surrogate=None)


def _index(r, t):
    """The last sample of the flight at time ``t`` (a segment's end is a sample)."""
    i = np.flatnonzero(np.isclose(r.t, t, rtol=0, atol=1e-9))
    assert len(i), t
    return int(i[-1])


def _flown_again(cfg, plan, r, t0, t1):
    """The flight's samples over ``[t0, t1]`` flown again from its state at ``t0`` following ``plan`` (calm)."""
    i = _index(r, t0)
    seg = Simulator(cfg, 0, disturbances=False).advance(plan, t0, t1 - t0, r.x_uav[i], r.x_ugv[i])
    return seg, r.x_uav[i:i + len(seg.t)], r.t[i:i + len(seg.t)]


@pytest.fixture(scope="module")
def delayed(cfg, solved, planner):
    """The calm mission of tests/test_closed_loop.py, a fixed latency of 0.15 s (shorter than the 0.2 s period, so
    each cycle flies 0.05 s, poses, then flies 0.15 s), no iteration budget."""
    from jaxho.closed_loop import replan_planner

    task = solved[0][0]
    return task, simulate(task, planner=replan_planner(cfg), max_time=1.0, latency=0.15, **CALM)


@pytest.mark.slow
def test_with_a_fixed_latency_the_old_plan_is_flown_for_exactly_that_long_then_the_new_one(cfg, delayed):
    _, r = delayed
    L, P = 0.15, cfg.closed_loop.replan_period
    assert r.latency == L and r.clock == "iterations" and len(r.plans) >= 3
    adopted = [p for p in r.replans[1:] if p.adopted_at is not None]
    assert len(adopted) == len(r.plans) - 1 and not any(p.missed for p in r.replans)
    np.testing.assert_allclose([p.t for p in r.replans[1:]], P - L + P * np.arange(len(r.replans) - 1), atol=1e-9)
    for k, rec in enumerate(adopted):
        old, new = r.plans[k], r.plans[k + 1]
        assert new.t0 == pytest.approx(rec.t + L, abs=1e-9) == rec.adopted_at
        # from the posing to the adoption the robots flew the old plan: the flight is that plan flown again exactly
        seg, flown, ts = _flown_again(cfg, old, r, rec.t, rec.adopted_at)
        np.testing.assert_array_equal(seg.t, ts)
        np.testing.assert_allclose(seg.x_uav, flown, rtol=0, atol=1e-12)
        # the new plan starts where the world then was (calm: the prediction from the posing time is exact; a state
        # just outside its box is clipped into it for the NLP) ...
        there = np.clip(r.x_uav[_index(r, new.t0)], cfg.uav.state_min, cfg.uav.state_max)
        np.testing.assert_allclose(new.x_uav[0], there, atol=1e-9)
        # ... and from its adoption to the next posing the flight is the new plan's, not the old one's any more
        if k + 1 == len(adopted):
            continue  # the last plan is flown to its end in one segment (another sampling grid)
        end = adopted[k + 1].t
        seg, flown, _ = _flown_again(cfg, new, r, new.t0, end)
        np.testing.assert_allclose(seg.x_uav, flown, rtol=0, atol=1e-12)
        stale, _, _ = _flown_again(cfg, old, r, new.t0, end)
        assert np.abs(stale.x_uav[-1] - flown[-1]).max() > 1e-9


@pytest.mark.slow
def test_zero_latency_and_no_disturbance_is_the_idealised_loop_and_reproduces_the_plan(per_node_cfg, per_node_solved):
    """On the per-node mesh, whose model error (centimetres on steps up to 0.5 s) is what the flight's deviation from
    its plan is made of (tests/test_closed_loop.py keeps its tracking test there too). On the default's uniform
    0.08-0.11 s steps the model error is 1.2 mm a step and the tracker's own lag behind the plan is larger: measured
    3.9 mm at most on this task, 3.2x the model error; that lag is the tracker's flying each plan alone (the same to
    2e-6 m), no bound independent of the flight itself."""
    from jaxho.closed_loop import replan_planner

    cfg = per_node_cfg
    task, sol = per_node_solved[0]
    rp = replan_planner(cfg)
    ideal = simulate(task, planner=rp, cfg=cfg, max_time=1.0, latency="none", **CALM)
    zero = simulate(task, planner=rp, cfg=cfg, max_time=1.0, latency=0.0, **CALM)
    np.testing.assert_array_equal(zero.t, ideal.t)
    np.testing.assert_array_equal(zero.x_uav, ideal.x_uav)  # bit for bit: no time passes between posing and adoption
    assert [p.adopted_at for p in zero.replans] == [p.t if p.source != "none" else None for p in ideal.replans]
    assert ideal.clock == "none" and "latency" not in ideal.summary().splitlines()[-1]
    # every replan adopted at the instant it was posed, from the state flown there: the flight keeps to the plan in
    # force within the RK2 model's error (tests/test_closed_loop.py: a plan flown calm), and reaches its goal
    ends = [p.t0 for p in ideal.plans[1:]] + [np.inf]
    for plan, until in zip(ideal.plans, ends):
        nodes = plan.times[(plan.times <= min(until, ideal.t[-1]) + 1e-9)]
        i = np.searchsorted(ideal.t, nodes - 1e-9)
        err = np.linalg.norm(ideal.x_uav[i, :3] - plan.x_uav[:len(i), :3], axis=1)
        assert err.max() <= 2.0 * sol.fidelity.max_step_uav
    assert ideal.success and ideal.goal_error <= 0.02


class _Clocked:
    """The replan planner with a fake clock, so that the measured deadline does not depend on this machine's speed:
    after the mission's first plan, the solves named in ``slow`` (call numbers) report ``seconds``, every other one
    ``fast``, and those in ``fail`` fail."""

    def __init__(self, planner, slow=(), fail=(), seconds=10.0, fast=1e-3):
        self.planner, self.layout, self.cfg = planner, planner.layout, planner.cfg
        self.slow, self.fail, self.seconds, self.fast, self.calls = set(slow), set(fail), seconds, fast, 0

    def solve(self, task, init=None, **kw):
        self.calls += 1
        sol = self.planner.solve(task, init=init, **kw)
        if self.calls in self.fail:
            sol = dataclasses.replace(sol, success=False, status="Forced_Failure")
        if self.calls > 1:
            sol = dataclasses.replace(sol, solve_time=self.seconds if self.calls in self.slow else self.fast, init_time=0.0)
        return sol


@pytest.mark.slow
def test_a_replan_that_misses_its_deadline_keeps_the_plan_in_force(cfg, solved):
    """The measured clock (the default mode): solve 2 (the first replan's shifted start) fails slowly, so the
    surrogate and cold starts are not tried; solve 3 (the next replan's) succeeds, too late; solve 4 is in time.
    Every call is counted: nothing else is solved."""
    from jaxho.closed_loop import replan_planner

    task = solved[0][0]
    clocked = _Clocked(replan_planner(cfg), slow={2, 3}, fail={2})
    # the solves run to their end (judged on the fake clock), not stopped at the real one's deadline
    r = simulate(task, planner=clocked, max_time=1.0, stop_at_deadline=False, **CALM)
    P = cfg.closed_loop.replan_period
    assert r.clock == "measured" and r.latency == P
    first, miss_failed, miss_late, ok = r.replans[:4]
    assert first.adopted_at == 0.0 and not first.missed
    assert [a[0] for a in miss_failed.attempts] == ["shifted"] and miss_failed.missed and miss_failed.adopted_at is None
    assert [a[0] for a in miss_late.attempts] == ["shifted"] and miss_late.attempts[0][1] == "Solve_Succeeded"
    assert miss_late.missed and miss_late.adopted_at is None and miss_late.source == "none" and "deadline" in miss_late.note
    assert not ok.missed and ok.adopted_at == pytest.approx(ok.t + P) and ok.source == "shifted"
    # the plan in force after both misses is still the first one: the flight up to the third replan's adoption is it
    assert r.plans[1].t0 == pytest.approx(ok.adopted_at)
    sim, xa, xg = Simulator(cfg, 0, disturbances=False), r.x_uav[0], r.x_ugv[0]
    knots = [first.t, miss_failed.t, miss_late.t, ok.t, ok.adopted_at]  # the world's segments (the loop's sampling)
    for a, b in zip(knots[:-1], knots[1:]):
        if b > a:
            seg = sim.advance(r.plans[0], a, b - a, xa, xg)
            xa, xg = seg.x_uav[-1], seg.x_ugv[-1]
    np.testing.assert_allclose(xa, r.x_uav[_index(r, ok.adopted_at)], rtol=0, atol=1e-12)
    assert "2 missed the deadline" in r.summary() and "MISSED" in r.timeline()


@pytest.mark.slow
def test_an_iteration_budget_misses_every_replan_that_needs_more_and_the_first_plan_is_flown(cfg, solved):
    from jaxho.closed_loop import fly, replan_planner

    task = solved[0][0]
    r = simulate(task, planner=replan_planner(cfg), max_time=1.0, latency=0.2, deadline_iterations=1,
                 stop_at_deadline=False, **CALM)
    solved_ = [p for p in r.replans[1:] if p.attempts]
    assert solved_ and all(p.missed and p.iterations > 1 and p.adopted_at is None for p in solved_)
    assert len(r.plans) == 1  # nothing took over: the robots flew the mission's first plan throughout
    f = fly(r.plans[0], cfg, duration=r.t[-1], disturbances=False)
    np.testing.assert_allclose(r.x_uav[-1], f.x_uav[-1], atol=1e-6)


@pytest.mark.slow
def test_each_start_is_stopped_at_the_deadline(cfg, solved):
    """The default: each start's solve ends at the deadline, here a budget of 1 IPOPT iteration, which every replan
    exceeds (the test above). (With 2, the default's first replan, from its re-meshed shifted start, meets the
    replans' termination in 2 iterations: a solve that ends by itself, not at the deadline.)"""
    from jaxho.closed_loop import STOPPED, replan_planner

    r = simulate(solved[0][0], planner=replan_planner(cfg), max_time=1.0, latency=0.2, deadline_iterations=1, **CALM)
    tries = [a for p in r.replans[1:] for a in p.attempts]
    assert tries and all(a[2] <= 1 for a in tries)
    assert all(a[1] in STOPPED or a[1].startswith("feasible at the deadline") for a in tries)


class _Stopped(_Clocked):
    """Every replan's solve reported as stopped at its limit, its rows ``violation`` from holding."""

    def __init__(self, planner, violation):
        super().__init__(planner)
        self.violation = violation

    def solve(self, task, init=None, **kw):
        sol = super().solve(task, init=init, **kw)
        if self.calls > 1:
            sol = dataclasses.replace(sol, success=False, status="Maximum_WallTime_Exceeded",
                                      info={**sol.info, "violation": self.violation})
        return sol


@pytest.mark.slow
def test_a_solve_stopped_at_the_deadline_on_a_plan_that_holds_is_adopted_else_missed(cfg, solved):
    from jaxho.closed_loop import replan_planner

    task, planner = solved[0][0], replan_planner(cfg)
    tol = dict(cfg.closed_loop.termination)["constr_viol_tol"]
    held = simulate(task, planner=_Stopped(planner, 0.5 * tol), max_time=1.0, **CALM)
    posed = [p for p in held.replans[1:] if p.attempts]
    assert posed and all(not p.missed and p.status == "feasible at the deadline (Maximum_WallTime_Exceeded)" for p in posed)
    assert all(p.adopted_at == pytest.approx(p.t + cfg.closed_loop.replan_period) for p in posed)
    assert len(held.plans) == 1 + len(posed) and all(len(p.attempts) == 1 for p in posed)
    for violation, over in ((2 * tol, {}), (0.5 * tol, {"accept_feasible_at_deadline": False})):
        r = simulate(task, planner=_Stopped(planner, violation), max_time=1.0, **CALM, **over)
        posed = [p for p in r.replans[1:] if p.attempts]
        # stopped at the deadline itself: a miss, and no other start is begun after it
        assert posed and all(p.missed and p.adopted_at is None and len(p.attempts) == 1 for p in posed), over
        assert len(r.plans) == 1


def test_the_deadline_becomes_ipopts_limit(cfg):
    P, margin = cfg.closed_loop.replan_period, cfg.closed_loop.stop_margin
    assert Latency.of("period", cfg).stop(cfg) == {"max_wall_time": pytest.approx(P - margin)}
    assert Latency.of(0.15, cfg.replace(closed_loop={"deadline_iterations": 7})).stop(cfg) == {"max_iter": 7}
    assert Latency.of(0.15, cfg).stop(cfg) == {} and Latency.of("none", cfg).stop(cfg) == {}
    assert Latency.of("period", cfg).stop(cfg.replace(closed_loop={"stop_at_deadline": False})) == {}


@pytest.mark.slow
def test_a_stopped_solve_returns_its_last_iterate_and_how_far_its_rows_are_from_holding(planner, solved):
    task = solved[0][0]
    s = planner.solve(task, stop={"max_iter": 3})
    assert not s.success and s.status == "Maximum_Iterations_Exceeded" and s.iterations == 3
    assert np.all(np.isfinite(s.w)) and s.info["violation"] > 0
    assert planner.solve(task).iterations > 3  # the limit was what stopped it


@pytest.mark.slow
def test_a_replan_is_told_the_obstacles_as_known_when_posed_moved_on_to_its_adoption(cfg):
    """A moving obstacle, turning at random (2 events a second), far from the robots; a planner that records what it
    is told. The first plan sees the obstacle where it starts; every replan posed at ``t`` sees it at its true centre
    at ``t`` moved on ``L`` at its velocity then (the planner knows no more), not where it is at ``t``."""
    from test_weak_spots_closed_loop import _Blind, _task

    from jaxho.closed_loop import replan_planner

    task = _task((0.5, 1.0), (1.0, 0.5, 1.0), (3.5, 1.0), (3.5, 2.5, 1.0))
    obs = np.array([[7.5, -2.5, 0.3, 0.0, 0.3]])
    blind = _Blind(replan_planner(cfg))
    L = 0.2
    r = simulate(task, obs, seed=3, planner=blind, latency=L, max_time=1.5, obstacle_range=0.0,  # every obstacle posed
                 **{**CALM, "obstacle_change_rate": 2.0})
    calls = iter(blind.calls)
    np.testing.assert_allclose(next(calls), obs)  # the first plan (its one start), before the mission
    posed = 0
    for p in r.replans[1:]:
        i = _index(r, p.t)
        ahead = (r.obstacles[i + 1] - r.obstacles[i]) / (r.t[i + 1] - r.t[i])
        behind = (r.obstacles[i] - r.obstacles[i - 1]) / (r.t[i] - r.t[i - 1]) if i else ahead
        for _ in p.attempts:
            got = next(calls)
            np.testing.assert_allclose(got[:, :2], r.obstacles[i] + L * got[:, 3:5], rtol=0, atol=1e-12)
            # its velocity at t: the flight's displacement over the sample after t or the one before (a turn falls
            # inside at most one of those 5 ms intervals)
            assert min(np.abs(got[0, 3:5] - ahead[0]).max(), np.abs(got[0, 3:5] - behind[0]).max()) <= 1e-9
            assert np.linalg.norm(got[0, :2] - r.obstacles[i, 0]) == pytest.approx(L * np.hypot(*got[0, 3:5]))
            posed += 1
    assert posed >= 3 and next(calls, "done") == "done"


@pytest.mark.slow
def test_after_the_handover_a_replan_can_hold_the_ugv_on_its_start_and_plan_the_uav_alone(cfg, planner, solved):
    task, sol = solved[0]
    start = sol.as_guess()
    own = planner.nlp.lbg.copy(), planner.nlp.ubg.copy()
    held = planner.solve(task, init=start, handed_over=True, hold_ugv=True, fallback=False)
    assert held.success and held.info["ugv_held"]
    f = planner.formulation.trajectories(start.w0)
    # fixed variables: the start's (clipped into their boxes: IPOPT's optimum may lie 1e-8 outside)
    np.testing.assert_allclose(held.x_ugv, f["x_ugv"], rtol=1e-7, atol=1e-7)
    np.testing.assert_allclose(held.u_ugv, f["u_ugv"], rtol=1e-7, atol=1e-7)
    free = planner.solve(task, init=start, handed_over=True, fallback=False)
    assert free.success and "ugv_held" not in free.info
    assert np.max(np.abs(free.x_ugv - f["x_ugv"])) > 1e-6  # planned as usual, the UGV moves off its start
    np.testing.assert_array_equal(planner.nlp.lbg, own[0])  # the NLP's own row bounds untouched
    np.testing.assert_array_equal(planner.nlp.ubg, own[1])
    # an obstacle on the start's UGV path: the UGV is planned as usual
    def far_node(s):  # the UGV's node farthest from every start and goal (which an obstacle may not hold)
        p, a = s.x_ugv[:, :2], s.x_uav[:, :2]
        d = np.min(np.linalg.norm(p[:, None] - np.stack([p[0], p[-1], a[0], a[-1]])[None], axis=2), axis=1)
        return float(d.max()), p[int(np.argmax(d))]

    (_, at), (task, sol) = max(((far_node(s), (t, s)) for t, s in solved), key=lambda x: x[0][0])
    obstacle = np.array([[*at, 0.1, 0.0, 0.0]])
    blocked = planner.solve(task, init=sol.as_guess(), handed_over=True, hold_ugv=True, fallback=False, obstacles=obstacle)
    assert blocked.info["ugv_held"] is False
