import numpy as np
import pytest

from jaxho.data import load
from jaxho.feasibility import check
from jaxho.formulation import from_trajectories, variable_bounds
from jaxho.guess import Guess
from jaxho.planner import HandoverPlanner
from jaxho.tasks import sample_task


def test_feasibility_check_zero_on_solutions_and_exact_on_perturbations(small_store, cfg):
    ds = load(small_store)
    ok = ds.success.astype(bool)
    T, xa, xg, dt, ua, ug = ds.tasks[ok], ds.x_uav[ok], ds.x_ugv[ok], ds.dt[ok], ds.u_uav[ok], ds.u_ugv[ok]
    r = check(T, xa, xg, dt, ua, ug, ds.handover_index[ok], cfg=cfg)
    assert r.defect_uav.max() < 1e-6 and r.defect_ugv.max() < 1e-6
    assert r.state_violation.max() < 1e-6 and r.input_violation.max() < 1e-6 and r.dt_violation.max() < 1e-6
    assert r.start_error.max() == 0 and r.goal_error.max() == 0
    eps_g = ds.eps[ok][np.arange(ok.sum()), ds.handover_index[ok]]
    assert np.all(r.handover_distance <= np.sqrt(cfg.nlp.nu_max + cfg.nlp.delta_c / eps_g) + 1e-6)
    assert r.feasible(1e-6).all()
    # derived inputs (inverse dynamics + Gauss-Newton) reproduce a feasible trajectory too
    assert check(T, xa, xg, dt, cfg=cfg).defect_uav.max() < 1e-6
    bad = xa.copy()
    bad[0, 10, 1] += 1e-3  # one state of one trajectory
    bad[1, 0, 2] += 0.2  # a start error
    bad[2, 5, 3] = 1.0  # roll beyond pi/4
    r = check(T, bad, xg, dt, ua, ug, cfg=cfg)
    assert r.defect_uav[0] == pytest.approx(1e-3, rel=1e-3) and r.defect_uav[3:].max() < 1e-6
    assert r.start_error[1] == pytest.approx(0.2) and r.start_error[0] == 0
    assert r.state_violation[2] == pytest.approx(1.0 - np.pi / 4)
    assert not r.feasible()[:3].any() and r.feasible()[3:].all()
    with pytest.raises(ValueError, match="x_ugv has shape"):
        check(T, xa, xg[:, :10], dt, cfg=cfg)
    with pytest.raises(ValueError, match="both"):
        check(T, xa, xg, dt, u_uav=ua, cfg=cfg)


def test_guess_from_any_trajectory_holds_start_goal_and_boxes(cfg, planner):
    rng = np.random.default_rng(0)
    task = sample_task(0, 0, cfg)
    xa = rng.normal(0, 5, (41, 12))  # garbage far outside the boxes
    xg = rng.normal(0, 5, (41, 4))
    g = from_trajectories(task, xa, xg, rng.normal(0, 1, 40), cfg, planner.layout)
    lo, hi = variable_bounds(task, cfg, planner.layout)
    assert np.all(g.w0 >= lo) and np.all(g.w0 <= hi)
    f = planner.formulation.trajectories(g.w0)
    np.testing.assert_array_equal(f["x_uav"][0], task[4:16])
    np.testing.assert_array_equal(f["x_uav"][40], task[20:32])
    np.testing.assert_array_equal(f["x_ugv"][0], task[0:4])
    np.testing.assert_array_equal(f["x_ugv"][40], task[16:20])
    k = int(np.argmax(f["eps"]))
    assert f["eps"].sum() == 1 and f["kappa"][k] == 1 and f["kappa"][k + 1] == 0


def test_warm_start_from_expert_trajectories_converges_to_the_cold_optimum(small_store, cfg, planner):
    ds = load(small_store)
    agree = 0
    for i in np.flatnonzero(ds.success)[:3]:
        guess = from_trajectories(ds.tasks[i], ds.x_uav[i], ds.x_ugv[i], ds.dt[i], cfg, planner.layout)
        warm = planner.solve(ds.tasks[i], init=guess)
        assert warm.success
        if warm.handover_index == ds.handover_index[i]:
            agree += 1
            assert warm.cost["total"] == pytest.approx(ds.cost[i].sum(), rel=2e-2)
    assert agree >= 2


@pytest.mark.slow
def test_cold_fallback_after_a_failed_warm_start(cfg):
    task = sample_task(0, 2, cfg)  # converges cold in 40 iterations (the per-node mesh: 124), the bad start below in 114
    planner = HandoverPlanner(cfg, ipopt={"max_iter": 60})
    assert planner.solve(task).success
    form = planner.formulation
    f = form.trajectories(planner.cold_start(task).w0)
    f["dt"][:] = cfg.nlp.dt_max
    f["x_uav"][1:40, 0:3] = [5.9, -1.9, 5.9]  # the far corner of the box
    f["u_uav"][:] = 0.0
    bad = Guess(form.point(f), source="custom")
    failed = planner.solve(task, init=bad, fallback=False)
    assert not failed.success
    sol = planner.solve(task, init=bad)
    assert sol.success and sol.init_source == "custom+cold"
    assert sol.info["fallback"]["warm_status"] == failed.status
    assert sol.iterations == failed.iterations + planner.solve(task).iterations


def test_a_prediction_for_another_task_is_refused(tiny_cfg, tmp_path, cfg, planner):
    from test_surrogate import _export_tiny

    from jaxho.surrogate import Surrogate

    _export_tiny(tmp_path / "m", tiny_cfg)
    sur = Surrogate.load(tmp_path / "m")
    a, b = sample_task(1, 0, cfg), sample_task(1, 1, cfg)
    pred = sur.predict(a)
    guess = planner.guess(a, pred)
    assert guess.source == "prediction" and guess.w0.shape == (planner.layout.n_w,)
    with pytest.raises(ValueError, match="another task"):
        planner.guess(b, pred)


def test_a_model_for_another_objective_is_refused(cfg, planner, per_node_cfg, per_node_planner):
    from jaxho.config import load_config
    from jaxho.errors import ConfigError
    from jaxho.planner import HandoverPlanner
    from jaxho.resources import config_dir
    from jaxho.surrogate import Surrogate
    from jaxho.tasks import sample_task

    literal = load_config(config_dir() / "paper-literal.toml")  # the paper's Q = I on the per-node formulation
    assert literal.nlp.state_weight == (1.0,) * 12 and literal.nlp.w_time == cfg.nlp.w_time
    # nothing else changes (but the names of the shipped models that go with it)
    pn = per_node_cfg
    assert literal.replace(nlp={"state_weight": pn.nlp.state_weight}, training={"mirror_y": pn.training.mirror_y},
                           warm={"model": pn.warm.model, "scene_model": pn.warm.scene_model}) == pn
    sur = Surrogate.load("per-node")  # trained for the per-node formulation's default objective
    task = sample_task(0, 0, cfg)
    assert per_node_planner.guess(task, sur).source  # the per-node planner takes it
    with pytest.raises(ConfigError, match=r"another objective \(nlp\.state_weight"):
        HandoverPlanner(literal).solve(task, init=sur)
    default = Surrogate.load()  # the default's: the default planner takes it, the literal one refuses it
    assert planner.guess(task, default).source
    with pytest.raises(ConfigError, match="another formulation"):
        HandoverPlanner(literal).solve(task, init=default)


@pytest.mark.slow
def test_the_shipped_paper_literal_model_serves_its_own_planner_only(cfg, planner, per_node_planner):
    """models/paper-literal (issue 15): trained for Q = I, it reads the anchor, averages no mirror images,
    warm-starts a literal planner in fewer iterations than cold, and the per-node planner (the same formulation,
    another objective) and the default planner (another formulation) refuse it."""
    from jaxho.config import load_config
    from jaxho.errors import ConfigError
    from jaxho.planner import HandoverPlanner
    from jaxho.resources import config_dir, shipped_models
    from jaxho.surrogate import Surrogate
    from jaxho.tasks import sample_tasks

    assert "paper-literal" in shipped_models()
    sur = Surrogate.load("paper-literal")
    literal = load_config(config_dir() / "paper-literal.toml")
    assert sur.cfg.nlp.state_weight == (1.0,) * 12 and sur.norm_tau.mean.shape == (34,)
    assert sur.reflections == {"uav": (), "ugv": ()}
    lit = HandoverPlanner(literal)
    tasks = sample_tasks(3, 2026, literal)
    cold = [lit.solve(t) for t in tasks]
    warm = [lit.solve(t, init=sur) for t in tasks]
    assert all(w.success for w in warm) and all(c.success for c in cold)
    assert sum(w.iterations for w in warm) < sum(c.iterations for c in cold)
    with pytest.raises(ConfigError, match="another objective"):
        per_node_planner.solve(tasks[0], init=sur)
    with pytest.raises(ConfigError, match="another formulation"):
        planner.solve(tasks[0], init=sur)
