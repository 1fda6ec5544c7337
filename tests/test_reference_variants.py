"""The ``nlp.boundary = "equalities"`` and the handed-over (``kappa_0 = 0``, docs/formulation.md §10) variants of
the per-node NLP (configs/per-node.toml) against the independent hand-written one (jaxho.reference.HandwrittenNLP):
their rows and bounds, and their optima as KKT points of the reference, not only against themselves. The default's
(uniform phases) hand-written NLP has neither variant: its handed-over bounds are its own."""

import types

import numpy as np
import pytest
from kkt import kkt

from jaxho import reference as ref
from jaxho.formulation import build_nlp, variable_bounds
from jaxho.layout import Layout
from jaxho.tasks import sample_tasks


@pytest.fixture(scope="module")
def eq_cfg(per_node_cfg):
    return per_node_cfg.replace(nlp={"boundary": "equalities"})


def test_the_equality_boundary_nlp_equals_the_handwritten_one_row_for_row(eq_cfg):
    """At random points and a task unrelated to them (so the 32 boundary rows are far from 0), the cost and
    every row, the 32 equalities in the task's order (x_ugv(0), x_uav(0), x_ugv(N), x_uav(N)); and the bounds
    (start and goal free). Measured: the rows agree to 1e-15 relative, the cost exactly."""
    nlp, hand = build_nlp(eq_cfg), ref.HandwrittenNLP(eq_cfg)
    assert nlp.layout.n_g == hand.g.numel() == 40 * 18 + 32
    F = nlp.functions()
    rng = np.random.default_rng(8)
    for task in sample_tasks(3, 8, eq_cfg):
        lo, hi = variable_bounds(task, eq_cfg, nlp.layout)
        lr, hr = hand.bounds(task)
        np.testing.assert_array_equal(lo, lr)
        np.testing.assert_array_equal(hi, hr)
        w = rng.uniform(np.clip(lo, -3, 3), np.clip(hi, -3, 3))
        f, g = F(w, task)
        fr, gr = hand.fun(w, task)
        g, gr = np.asarray(g).ravel(), np.asarray(gr).ravel()
        assert float(f) == pytest.approx(float(fr), rel=1e-13)
        np.testing.assert_allclose(g, gr, rtol=1e-12, atol=1e-12)
        assert np.min(np.abs(gr[-32:])) > 0  # the boundary rows are compared where they do not vanish
    np.testing.assert_array_equal(nlp.lbg, hand.lbg)
    np.testing.assert_array_equal(nlp.ubg, hand.ubg)


@pytest.mark.parametrize("boundary, m", [("bounds", 0), ("equalities", 0), ("bounds", 2)])
def test_the_handed_over_bounds_equal_the_handwritten_ones(per_node_cfg, boundary, m):
    """``handed_over``: the same NLP with kappa_0 = 0 and everything else as before (the UGV's start and goal
    still fixed, in every variant)."""
    c = per_node_cfg.replace(nlp={"boundary": boundary})
    hand = ref.HandwrittenNLP(c, obstacles=m)
    layout = Layout(c.nlp.horizon, equalities=boundary == "equalities", obstacles=m)
    for task in sample_tasks(2, 9, c):
        for handed in (False, True):
            lo, hi = variable_bounds(task, c, layout, handed_over=handed)
            lr, hr = hand.bounds(task, handed_over=handed)
            np.testing.assert_array_equal(lo, lr)
            np.testing.assert_array_equal(hi, hr)
        assert lr[16] == hr[16] == 0.0


def test_the_defaults_handed_over_bounds_are_its_handwritten_ones(cfg):
    """The default (uniform phases) has no kappa: handed over, its variables keep the hand-written NLP's bounds (only
    the handover row is lifted: tests/test_formulation.py)."""
    hand = ref.HandwrittenPhasesNLP(cfg)
    layout = build_nlp(cfg).layout
    for task in sample_tasks(2, 9, cfg):
        lr, hr = hand.bounds(task)
        for handed in (False, True):
            lo, hi = variable_bounds(task, cfg, layout, handed_over=handed)
            np.testing.assert_array_equal(lo, lr)
            np.testing.assert_array_equal(hi, hr)


def _check_kkt(hand, sol, task, lo, hi):
    """Measured on the optima below: rows and boxes within IPOPT's bound relaxation, stationarity 7e-15 to 2e-10,
    complementarity (|multiplier| x the distance to its bound) 8e-8 to 4.8e-7, nothing on an infinite bound; the
    tolerances allow 10x that (a dropped or misplaced row or bound moves them by orders of magnitude)."""
    res = kkt(hand, sol.w, task, sol.lam_x, sol.lam_g, lo, hi)
    assert res["rows"] <= 1e-9 and res["bounds"] <= 1e-9, res
    assert res["stationarity"] <= 1e-7 and res["complementarity"] <= 5e-6 and res["sign"] <= 1e-9, res


@pytest.mark.slow
def test_an_equality_boundary_optimum_is_the_references_and_one_of_the_same_problem(eq_cfg, per_node_solved):
    """The same task with start and goal as equalities: the planner's optimum is a KKT point of the hand-written
    equalities NLP, and IPOPT on that NLP from the cold start reaches it (measured: the same cost to 2e-16).
    One problem, two statements: the default (bounds) planner's optimum is a KKT point of the equalities NLP too,
    its start and goal bounds' multipliers becoming the 32 rows' (the two formulations' IPOPT paths end at
    different local optima on this task, 61.08 and 62.06)."""
    from jaxho.formulation import cold_start
    from jaxho.planner import HandoverPlanner

    task, bounds_sol = per_node_solved[0]
    planner = HandoverPlanner(eq_cfg)
    sol = planner.solve(task)
    assert sol.success and sol.lam_g.size == 752
    hand = ref.HandwrittenNLP(eq_cfg)
    lo, hi = hand.bounds(task)
    _check_kkt(hand, sol, task, lo, hi)
    S = hand.solver({"print_time": False, "ipopt.sb": "yes", **eq_cfg.ipopt.options()})
    res = S(x0=cold_start(task, eq_cfg, planner.layout).w0, p=task, lbx=lo, ubx=hi, lbg=hand.lbg, ubg=hand.ubg)
    assert S.stats()["return_status"] == "Solve_Succeeded"
    assert float(res["f"]) == pytest.approx(sol.cost["total"], rel=1e-7)
    last = 26 * planner.layout.N  # the fixed states in the task's order: x_ugv(0), x_uav(0), x_ugv(N), x_uav(N)
    fixed = np.r_[12:16, 0:12, last + 12:last + 16, last:last + 12]
    lam_x = bounds_sol.lam_x.copy()
    lam_g = np.concatenate([bounds_sol.lam_g, lam_x[fixed]])
    lam_x[fixed] = 0.0
    _check_kkt(hand, types.SimpleNamespace(w=bounds_sol.w, lam_x=lam_x, lam_g=lam_g), task, lo, hi)


@pytest.mark.slow
def test_a_handed_over_optimum_is_a_kkt_point_of_the_handwritten_nlp(per_node_cfg, per_node_planner, per_node_solved):
    """After the handover (kappa_0 = 0): the planner's optimum, with its multipliers, is a KKT point of the
    hand-written NLP with the handed-over bounds; IPOPT on the hand-written NLP from the same start reaches it
    (measured: the same cost, exactly)."""
    cfg, planner = per_node_cfg, per_node_planner
    task, _ = per_node_solved[0]
    sol = planner.solve(task, handed_over=True)
    assert sol.success
    hand = ref.HandwrittenNLP(cfg)
    lo, hi = hand.bounds(task, handed_over=True)
    _check_kkt(hand, sol, task, lo, hi)
    w0 = planner.layout.unpack(planner.cold_start(task).w0)
    for k in ("kappa", "eps", "nu"):  # the start the planner solves from: no handover left
        w0[k] = np.zeros_like(w0[k])
    S = hand.solver({"print_time": False, "ipopt.sb": "yes", **cfg.ipopt.options()})
    res = S(x0=planner.layout.pack(w0), p=task, lbx=lo, ubx=hi, lbg=hand.lbg, ubg=hand.ubg)
    assert S.stats()["return_status"] == "Solve_Succeeded"
    assert float(res["f"]) == pytest.approx(sol.cost["total"], rel=1e-7)
