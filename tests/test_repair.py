"""jaxho.repair: predictions projected onto the RK2 model (their gaps checked against the independent hand-written
NLP of jaxho.reference), an optimum left where it is, and multipliers fitted to a point against IPOPT's own."""

import numpy as np
import pytest

from jaxho import repair as R
from jaxho.guess import fit_inputs
from jaxho.reference import HandwrittenNLP, HandwrittenPhasesNLP
from jaxho.tasks import SLICES, sample_tasks


@pytest.fixture(scope="module")
def surrogate():
    from jaxho.surrogate import Surrogate

    return Surrogate.load()


def _inputs(pred, cfg):
    fits = [fit_inputs(pred.x_uav[i], pred.x_ugv[i], pred.dt[i], cfg) for i in range(len(pred.dt))]
    return np.stack([f[0] for f in fits]), np.stack([f[1] for f in fits])


def _steps(pred, cfg):
    from jaxho.formulation import formulation

    form = formulation(cfg)
    return np.stack([form.project_steps(np.clip(d, cfg.nlp.dt_min, cfg.nlp.dt_max)) for d in pred.dt])


def test_a_repaired_optimum_is_that_optimum(cfg, solved):
    tasks = np.stack([t for t, _ in solved])
    sols = [s for _, s in solved]
    assert all(s.success for s in sols)
    r = R.repair(tasks, *(np.stack([getattr(s, f) for s in sols]) for f in ("x_uav", "x_ugv", "dt", "u_uav", "u_ugv")), cfg)
    for i, s in enumerate(sols):
        np.testing.assert_allclose(r.x_uav[i], s.x_uav, atol=1e-6)
        np.testing.assert_allclose(r.x_ugv[i], s.x_ugv, atol=1e-6)
        np.testing.assert_allclose(r.dt[i], s.dt, atol=1e-9)
        np.testing.assert_allclose(r.u_uav[i], s.u_uav, atol=1e-5)
    assert np.all(r.defect < 1e-9) and np.all(r.moved < 1e-6)


def test_a_repaired_prediction_meets_the_independent_dynamics_the_handover_and_the_task(cfg, surrogate):
    """The surrogate's trajectories have gaps of centimetres; repaired, every row of the hand-written phases NLP
    (RK2 gaps of both robots, the step carried on, the handover at node 20) holds to 1e-6 at the packed point."""
    from jaxho.formulation import formulation

    tasks = sample_tasks(3, seed=4242, cfg=cfg)
    pred = surrogate.predict(tasks)
    ua, ug = _inputs(pred, cfg)
    r = R.repair(tasks, pred.x_uav, pred.x_ugv, _steps(pred, cfg), ua, ug, cfg)
    form, hand = formulation(cfg), HandwrittenPhasesNLP(cfg)
    N1 = cfg.nlp.handover_node
    for i, task in enumerate(tasks):
        fields = {"x_uav": r.x_uav[i], "x_ugv": r.x_ugv[i], "u_uav": r.u_uav[i], "u_ugv": r.u_ugv[i], "dt": r.dt[i]}
        w = form.point(fields)
        before = form.point({"x_uav": pred.x_uav[i], "x_ugv": pred.x_ugv[i], "u_uav": ua[i], "u_ugv": ug[i],
                             "dt": _steps(pred, cfg)[i]})
        g = np.asarray(hand.fun(w)[1]).ravel()
        g0 = np.asarray(hand.fun(before)[1]).ravel()
        viol = np.maximum(np.maximum(hand.lbg - g, g - hand.ubg), 0.0)
        viol0 = np.maximum(np.maximum(hand.lbg - g0, g0 - hand.ubg), 0.0)
        assert viol.max() <= 1e-6 < viol0.max(), (viol.max(), viol0.max())  # the prediction did not hold; the repair does
        lo, hi = hand.bounds(task)
        assert np.all(w[lo == hi] == lo[lo == hi])  # start and goal are the task's
        assert np.all(r.u_uav[i] >= cfg.uav.thrust_min) and np.all(r.u_uav[i] <= cfg.uav.thrust_max)
        assert np.all(r.dt[i][:N1] == r.dt[i][0]) and np.all(r.dt[i][N1:] == r.dt[i][N1])  # uniform within each phase
        np.testing.assert_array_equal(r.x_uav[i, 0], task[SLICES["uav_start"]])
    # the handover's distance on its bound (nu_max = 0.01 m^2) to rounding: measured 0, 0 and 7e-18 m^2 (4 ulp)
    assert np.all(r.defect <= 1e-6) and np.all(r.handover <= 1e-15)
    assert np.all(r.moved < 0.2)  # a projection, not a new plan: the UAV moves centimetres


def test_a_batch_is_repaired_as_each_of_its_tasks_alone(cfg, surrogate):
    tasks = sample_tasks(3, seed=99, cfg=cfg)
    pred = surrogate.predict(tasks)
    ua, ug, dt = *_inputs(pred, cfg), _steps(pred, cfg)
    both = R.repair(tasks, pred.x_uav, pred.x_ugv, dt, ua, ug, cfg)
    one = R.repair(tasks[1:2], pred.x_uav[1:2], pred.x_ugv[1:2], dt[1:2], ua[1:2], ug[1:2], cfg)
    np.testing.assert_allclose(both.x_uav[1], one.x_uav[0], atol=1e-12)
    np.testing.assert_allclose(both.u_ugv[1], one.u_ugv[0], atol=1e-12)


def test_the_per_node_mesh_is_repaired_onto_its_own_rows(per_node_cfg, per_node_planner):
    """Every step its own length, no handover row: the hand-written per-node NLP's gaps hold at the repaired states."""
    from jaxho.surrogate import Surrogate

    tasks = sample_tasks(2, seed=4242, cfg=per_node_cfg)
    pred = Surrogate.load("per-node").predict(tasks)
    ua, ug = _inputs(pred, per_node_cfg)
    dt = np.clip(pred.dt, per_node_cfg.nlp.dt_min, per_node_cfg.nlp.dt_max)
    r = R.repair(tasks, pred.x_uav, pred.x_ugv, dt, ua, ug, per_node_cfg)
    assert np.all(r.defect <= 1e-6)
    hand, form = HandwrittenNLP(per_node_cfg), per_node_planner.formulation
    for i in range(len(tasks)):
        xa, xg = r.x_uav[i], r.x_ugv[i]
        w = form.point({"x_uav": xa, "x_ugv": xg, "u_uav": r.u_uav[i], "u_ugv": r.u_ugv[i], "dt": r.dt[i],
                        **form.handover(xa, xg)})
        g = np.asarray(hand.fun(w, tasks[i])[1]).ravel().reshape(per_node_cfg.nlp.horizon, -1)
        assert np.abs(g[:, :16]).max() <= 1e-6  # both robots' gaps of every stage


def test_multipliers_fitted_at_an_optimum_are_close_to_ipopts(cfg, planner, solved):
    """Least squares on the stationarity over the variables off their bounds (1e-7): IPOPT's own optimum sits that
    close to a bound only where its multiplier is large, so the fit misses those within 1e-7..1e-5 of one (their
    multipliers ~1e-3): 1-14 % on these tasks; a wrong row order, sign or active set is off by the whole."""
    for task, sol in solved:
        lam_x, lam_g = planner.formulation.duals(task, sol.w)
        assert lam_g.shape == sol.lam_g.shape and lam_x.shape == sol.lam_x.shape
        assert np.linalg.norm(lam_g - sol.lam_g) <= 0.2 * np.linalg.norm(sol.lam_g)
        h = planner.formulation.handover_row
        assert lam_g[h] >= 0.0 and np.sign(lam_g[h]) == np.sign(sol.lam_g[h])


def test_bad_shapes_are_refused(cfg):
    N = cfg.nlp.horizon
    tasks = sample_tasks(1, seed=0, cfg=cfg)
    with pytest.raises(ValueError, match="repair needs"):
        R.repair(tasks, np.zeros((1, N, 12)), np.zeros((1, N + 1, 4)), np.zeros((1, N)), np.zeros((1, N, 4)),
                 np.zeros((1, N, 2)), cfg)
