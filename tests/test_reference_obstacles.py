"""The obstacle rows (docs/formulation.md §2.1) against an independent computation: jaxho.reference writes them
out sample by sample, sharing no code with jaxho/obstacles.py, and its hand-written scene NLP (node times, their
rows, the obstacle rows, elastic slacks) is held against the translated per-node one (configs/per-node.toml: the
hand-written phases NLP has no scene variant) and against a scene optimum."""

import numpy as np
import pytest
from kkt import kkt

from jaxho import obstacles as ob
from jaxho import reference as ref
from jaxho.formulation import build_nlp, variable_bounds
from jaxho.tasks import sample_tasks


def _random_obstacles(rng, m):
    """``m`` rows anywhere in the box, radius 0.1-0.6 m, velocities up to 0.5 m/s per axis."""
    return np.column_stack([rng.uniform(-2, 6, (m, 2)), rng.uniform(0.1, 0.6, m), rng.uniform(-0.5, 0.5, (m, 2))])


def _random_point(rng, lo, hi, layout):
    """A point in the boxes (infinite or wide ones cut to [-3, 3]), its node times anywhere in [0, 10] s: the rows
    are functions of every variable, consistent or not."""
    w = rng.uniform(np.clip(lo, -3, 3), np.clip(hi, -3, 3))
    w[layout.time_index()] = rng.uniform(0.0, 10.0, layout.N + 1)
    return w


def test_obstacle_rows_equal_the_independent_computation_on_random_scenes(cfg):
    """12 random scenes, 3 of each obstacle count 1-4, at random states, times and steps: every row, in jaxho's
    order. Measured: they agree to 4e-15 relative (rows up to ~150 m^2); dropping the chord term L^2/4 moves them
    by 0.01-1 m^2."""
    rng = np.random.default_rng(37)
    N = cfg.nlp.horizon
    for m in np.repeat(np.arange(1, cfg.obstacles.max + 1), 3):
        xa = rng.uniform(cfg.uav.state_min, cfg.uav.state_max, (N + 1, 12))
        xg = rng.uniform(cfg.ugv.state_min, cfg.ugv.state_max, (N + 1, 4))
        dt = rng.uniform(cfg.nlp.dt_min, cfg.nlp.dt_max, N)
        t = rng.uniform(0.0, 10.0, N + 1)
        obs = _random_obstacles(rng, m)
        got = np.asarray(ob.scene_rows(xa, xg, t, dt, obs, cfg))
        want = np.array(ref.obstacle_rows(xa, xg, t, dt, obs, cfg))
        assert got.shape == want.shape == (2 * m * 2 * 2 * N,)
        np.testing.assert_allclose(got, want, rtol=1e-12, atol=1e-12)


@pytest.mark.parametrize("m, slack_weight", [(1, 0.0), (3, 0.0), (2, 50.0)])
def test_the_scene_nlp_equals_the_handwritten_one(per_node_cfg, m, slack_weight):
    """The translated scene NLP (hard, or elastic with a slack per row) against the hand-written one: cost and
    every row at random points and random obstacles, and the bounds of both. Measured: the rows agree to 4e-15
    relative, the cost exactly."""
    c = per_node_cfg.replace(obstacles={"slack_weight": slack_weight})
    nlp, hand = build_nlp(c, obstacles=m), ref.HandwrittenNLP(c, obstacles=m)
    assert nlp.layout.elastic == (slack_weight > 0)
    F = nlp.functions()
    rng = np.random.default_rng(m)
    task = sample_tasks(1, 5, c)[0]
    lo, hi = variable_bounds(task, c, nlp.layout)
    lr, hr = hand.bounds(task)
    np.testing.assert_array_equal(lo, lr)
    np.testing.assert_array_equal(hi, hr)
    np.testing.assert_array_equal(nlp.lbg, hand.lbg)
    np.testing.assert_array_equal(nlp.ubg, hand.ubg)
    for _ in range(3):
        w = _random_point(rng, lo, hi, nlp.layout)
        p = np.concatenate([task, _random_obstacles(rng, m).ravel()])
        f, g = F(w, p)
        fr, gr = hand.fun(w, p)
        assert float(f) == pytest.approx(float(fr), rel=1e-13)
        np.testing.assert_allclose(np.asarray(g).ravel(), np.asarray(gr).ravel(), rtol=1e-12, atol=1e-12)


@pytest.mark.slow
def test_a_scene_optimum_is_a_kkt_point_of_the_handwritten_scene_nlp(per_node_cfg, per_node_planner):
    """Scene 5 of seed 2028 (two obstacles) solved by the planner: with its multipliers, a KKT point of the
    hand-written scene NLP (the reference's own gradient and Jacobian). Measured on it: rows and boxes within
    IPOPT's bound relaxation (1e-8 max(1, |bound|)), stationarity 1.4e-8, complementarity 3.5e-7, no multiplier on
    an infinite bound (tolerances 10x that; without the chord term the rows are 0.05 m^2 off); obstacle rows active
    (the obstacles shape the plan). The node times' multipliers are not
    returned (0 where their bounds are inactive); t_0's fixed bound is left out of stationarity."""
    from jaxho.scenes import sample_scene

    cfg, planner = per_node_cfg, per_node_planner
    task, obs = sample_scene(2028, 5, cfg, planner)
    sol = planner.solve(task, obstacles=obs)
    assert sol.success and sol.init_source == "cold", sol.status
    m = len(obs)
    hand = ref.HandwrittenNLP(cfg, obstacles=m)
    t = ob.node_times(sol.dt)
    w = np.concatenate([sol.w, t])
    lam_x = np.concatenate([sol.lam_x, np.zeros(len(t))])
    lo, hi = hand.bounds(task)
    res = kkt(hand, w, np.concatenate([task, obs.ravel()]), lam_x, sol.lam_g, lo, hi, skip=[planner.layout.n_w])
    assert res["rows"] <= 1e-9 and res["bounds"] <= 1e-9, res
    assert res["stationarity"] <= 1e-7 and res["complementarity"] <= 5e-6 and res["sign"] <= 1e-9, res
    rows = np.array(ref.obstacle_rows(sol.x_uav, sol.x_ugv, t, sol.dt, obs, cfg))
    assert rows.min() >= -1e-8 and np.sum(rows < 1e-6) >= 1  # feasible, and some rows hold with equality
