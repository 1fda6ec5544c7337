"""The formulations (jaxho.formulation): the uniform phases' NLP against an independent one, their cold start,
points and trajectories, and the refusal of a model or a store of another formulation."""

import numpy as np
import pytest
from refcheck import assert_equals_reference, random_points

from jaxho import reference as ref
from jaxho.formulation import PerNode, Phases, build_nlp, formulation, mismatch
from jaxho.handover import distance_sq
from jaxho.tasks import SLICES, sample_tasks

TOL = 1e-6  # IPOPT's optima hold their rows to its tolerance (tol 1e-8, constraint violation well below 1e-6)


@pytest.fixture(scope="module")
def phases_cfg(cfg):
    """The uniform phases as configs/default.toml has them, spelled out (so these tests stay the phases' own)."""
    return cfg.replace(nlp={"mesh": "phases", "handover_node": 20, "phase_breaks": [], "cost_weighting": "time"})


def test_the_mesh_picks_the_formulation(phases_cfg, per_node_cfg):
    assert isinstance(formulation(phases_cfg), Phases) and isinstance(formulation(per_node_cfg), PerNode)
    L = formulation(phases_cfg).layout()
    # 40 stages of [x_uav 12, x_ugv 4, h | u_uav 4, u_ugv 2] and the last node's 17; 16 gaps a stage, 39 step
    # continuities (none into node 20, where the second phase begins) and the one handover row
    assert L.n_w == 40 * 23 + 17 and L.n_g == 40 * 16 + 39 + 1
    assert L.index("h")[0] == 16 and L.index("u_uav")[0, 0] == 17 and L.index("x_uav")[1, 0] == 23
    assert L.rows[19] == 16 and L.rows[20] == 18 and L.rows[0] == 17
    assert formulation(phases_cfg.replace(nlp={"phase_breaks": [30]})).layout().n_g == 40 * 16 + 38 + 1


@pytest.mark.parametrize("changes", [{}, {"cost_weighting": "nodes"}, {"phase_breaks": [30]}, {"handover_node": 12},
                                     {"boundary": "bounds", "substeps": 2}])
def test_phases_nlp_equals_the_handwritten_reference(phases_cfg, changes):
    """Rows, cost and bounds against jaxho.reference.HandwrittenPhasesNLP (typed out apart), to round-off."""
    cfg = phases_cfg.replace(nlp=changes)
    nlp, hand = build_nlp(cfg), ref.HandwrittenPhasesNLP(cfg)
    assert_equals_reference(nlp, hand, cfg)


def test_time_weighted_cost_is_the_quadrature_of_the_reference(per_node_cfg):
    """The per-node NLP under cost_weighting = "time": its objective is jaxho.reference.cost_np's quadrature."""
    cfg = per_node_cfg.replace(nlp={"cost_weighting": "time"})
    nlp, form = build_nlp(cfg), formulation(cfg)
    p = sample_tasks(1, 0, cfg)[0]
    for w in random_points(cfg, nlp.layout, 3, 4):
        f = form.trajectories(w)
        r = ref.cost_np(f["x_uav"], f["kappa"], f["dt"], cfg)
        np.testing.assert_allclose(float(nlp.functions()(w, p)[0]), sum(r.values()), rtol=1e-12)
    # kappa = 1 up to node g, 0 after: the handover term is the time of node g, exactly
    dt = np.linspace(0.05, 0.3, 40)
    kappa = (np.arange(41) <= 13).astype(float)
    assert ref.cost_np(np.zeros((41, 12)), kappa, dt, cfg)["kappa"] == pytest.approx(cfg.nlp.w_kappa * dt[:13].sum(), rel=1e-14)


def test_points_and_trajectories_round_trip(phases_cfg):
    form = formulation(phases_cfg)
    rng = np.random.default_rng(0)
    dt = form.project_steps(rng.uniform(0.02, 0.5, 40))
    np.testing.assert_allclose(dt[:20], dt[0]) and np.testing.assert_allclose(dt[20:], dt[20])
    f = {"x_uav": rng.normal(size=(41, 12)), "x_ugv": rng.normal(size=(41, 4)), "u_uav": rng.normal(size=(40, 4)),
         "u_ugv": rng.normal(size=(40, 2)), "dt": dt}
    back = form.trajectories(form.point(f))
    for k, v in f.items():
        np.testing.assert_array_equal(back[k], v)
    assert back["eps"][20] == 1 and back["eps"].sum() == 1 and back["kappa"][20] == 1 and back["kappa"][21] == 0
    d = float(distance_sq(f["x_uav"][20], f["x_ugv"][20], phases_cfg.nlp.handover_height))
    assert back["nu"][20] == pytest.approx(min(d, phases_cfg.nlp.nu_max))
    # the projection keeps each phase's duration
    raw = rng.uniform(0.02, 0.5, 40)
    proj = form.project_steps(raw)
    assert proj[:20].sum() == pytest.approx(raw[:20].sum()) and proj[20:].sum() == pytest.approx(raw[20:].sum())


def test_phases_cold_start_meets_at_node_n1_at_a_time_both_can_reach(phases_cfg):
    form = formulation(phases_cfg)
    nlp = phases_cfg.nlp
    vA, vG = nlp.meet_speeds
    for task in sample_tasks(8, 7, phases_cfg):
        guess = form.cold_start(task)
        lo, hi = form.bounds(task, form.layout())
        assert np.all(guess.w0 >= lo) and np.all(guess.w0 <= hi)
        f = form.trajectories(guess.w0)
        np.testing.assert_array_equal(f["x_uav"][0], task[SLICES["uav_start"]])
        np.testing.assert_array_equal(f["x_ugv"][-1], task[SLICES["ugv_goal"]])
        # the UAV at the handover point above the UGV at node N1, both at rest there
        assert float(distance_sq(f["x_uav"][20], f["x_ugv"][20], nlp.handover_height)) < 1e-20
        assert np.abs(f["x_uav"][20, 6:9]).max() < 1e-12 and np.abs(f["x_ugv"][20, 2:4]).max() < 1e-12
        # uniform steps per phase, and the first leg no faster than either robot's nominal speed
        t1 = f["dt"][:20].sum()
        assert np.ptp(f["dt"][:20]) < 1e-15 and np.ptp(f["dt"][20:]) < 1e-15
        meet = f["x_uav"][20, :3]
        assert t1 >= np.linalg.norm(meet - task[SLICES["uav_start"]][:3]) / vA - 1e-9
        assert t1 >= np.linalg.norm(meet[:2] - task[SLICES["ugv_start"]][:2]) / vG - 1e-9


def test_a_model_or_store_of_another_formulation_is_refused(phases_cfg, per_node_cfg, tmp_path):
    from jaxho.data.store import Store, StoreError
    from jaxho.errors import ConfigError
    from jaxho.planner import HandoverPlanner
    from jaxho.surrogate import Surrogate

    assert mismatch(per_node_cfg, per_node_cfg) is None
    line = mismatch(phases_cfg, per_node_cfg)
    assert "nlp.mesh 'per-node' (model) vs 'phases' (planner)" in line and "cost_weighting" in line
    sur = Surrogate.load("per-node")  # trained on the per-node formulation's optima
    task = sample_tasks(1, 0, phases_cfg)[0]
    with pytest.raises(ConfigError, match=r"another formulation \(nlp\.mesh 'per-node' \(model\) vs 'phases'"):
        HandoverPlanner(phases_cfg).solve(task, init=sur)
    Store.open(tmp_path / "s", per_node_cfg, seed=0, create=True)
    with pytest.raises(StoreError, match="mesh"):
        Store.open(tmp_path / "s", phases_cfg, seed=0)
    assert Store.open(tmp_path / "s").cfg.nlp.mesh == "per-node"  # read with its own config


def test_bad_formulation_settings_are_named(cfg):
    from jaxho.errors import ConfigError

    with pytest.raises(ConfigError, match="mesh must be one of"):
        cfg.replace(nlp={"mesh": "uniform"})
    with pytest.raises(ConfigError, match="handover_node = 40 must lie inside"):
        cfg.replace(nlp={"handover_node": 40})
    with pytest.raises(ConfigError, match="phase_breaks"):
        cfg.replace(nlp={"phase_breaks": [20]})  # the handover node itself
    with pytest.raises(ConfigError, match="phase_breaks"):
        cfg.replace(nlp={"phase_breaks": [2.5]})
    with pytest.raises(ConfigError, match="cost_weighting"):
        cfg.replace(nlp={"cost_weighting": "seconds"})


@pytest.fixture(scope="module")
def phases_solved(phases_cfg):
    from jaxho.planner import HandoverPlanner

    planner = HandoverPlanner(phases_cfg)
    tasks = sample_tasks(3, 12345, phases_cfg)
    return planner, [(t, planner.solve(t)) for t in tasks]


@pytest.mark.slow
def test_phases_optima_keep_their_rows_and_are_faithful(phases_cfg, phases_solved):
    _, solved = phases_solved
    n = phases_cfg.nlp
    for task, sol in solved:
        assert sol.success, sol.status
        assert sol.lam_x.shape == (937,) and sol.lam_g.shape == (680,) and sol.handover_index == 20
        for k in range(40):  # the dynamics, by an implementation that shares no code with jaxho
            assert np.abs(ref.uav_rk2_np(sol.x_uav[k], sol.u_uav[k], sol.dt[k], phases_cfg) - sol.x_uav[k + 1]).max() < TOL
            assert np.abs(ref.ugv_rk2_np(sol.x_ugv[k], sol.u_ugv[k], sol.dt[k], phases_cfg) - sol.x_ugv[k + 1]).max() < TOL
        assert np.ptp(sol.dt[:20]) < TOL and np.ptp(sol.dt[20:]) < TOL
        assert np.all(sol.dt >= n.dt_min - TOL) and np.all(sol.dt <= n.dt_max + TOL)
        dist = np.linalg.norm(sol.x_uav[20, :3] - np.r_[sol.x_ugv[20, :2], n.handover_height])
        assert dist <= np.sqrt(n.nu_max) + TOL
        np.testing.assert_allclose(sol.x_uav[0], task[SLICES["uav_start"]], atol=TOL)
        np.testing.assert_allclose(sol.x_ugv[-1], task[SLICES["ugv_goal"]], atol=TOL)
        r = ref.cost_np(sol.x_uav, sol.kappa, sol.dt, phases_cfg)
        assert sol.cost["total"] == pytest.approx(sum(r.values()), rel=1e-12)
        # uniform steps keep every step close to the continuous dynamics (docs/formulation.md §2.2: ~0.1-0.4 cm)
        assert sol.fidelity.max_step_uav < 0.01


@pytest.mark.slow
def test_phases_warm_and_handed_over_solves(phases_cfg, phases_solved):
    planner, solved = phases_solved
    task, sol = solved[0]
    again = planner.solve(task, init=sol)  # from its own optimum: a few iterations to the same point
    assert again.success and again.iterations < sol.iterations
    # the cost does not see the UGV's path between its start, the meeting and its goal: optima are flat along it, and
    # two solves of one task agree to ~1e-5 in cost (measured: 41.74257 from the optimum 41.74296 reached cold)
    assert again.cost["total"] == pytest.approx(sol.cost["total"], rel=1e-4)
    # a trajectory start (as a prediction would be) reaches the same optimum
    start = planner.formulation.start(task, sol.x_uav, sol.x_ugv, sol.dt)
    assert np.allclose(planner.formulation.trajectories(start.w0)["x_uav"], sol.x_uav, atol=1e-12)
    # handed over: only the handover row is lifted, so the robots need not meet (the optimum is no dearer)
    row = planner.formulation.handover_row
    lbg, ubg = planner.formulation.row_bounds(planner.nlp.lbg, planner.nlp.ubg, handed_over=True)
    assert ubg[row] == np.inf and planner.nlp.ubg[row] == phases_cfg.nlp.nu_max
    np.testing.assert_array_equal(np.delete(ubg, row), np.delete(planner.nlp.ubg, row))
    np.testing.assert_array_equal(lbg, planner.nlp.lbg)
    free = planner.solve(task, handed_over=True)
    assert free.success and free.cost["total"] <= sol.cost["total"] + 1e-6
    d = np.linalg.norm(free.x_uav[20, :3] - np.r_[free.x_ugv[20, :2], phases_cfg.nlp.handover_height])
    assert d > np.sqrt(phases_cfg.nlp.nu_max) + 1e-3  # they do not meet where they are not made to


@pytest.mark.parametrize("mesh", ["per-node", "phases"])
def test_a_failed_solve_says_why(cfg, mesh):
    """A solve stopped early reports the row furthest from holding, by name, beside IPOPT's status."""
    from jaxho.planner import HandoverPlanner

    c = cfg.replace(nlp={"mesh": mesh, "cost_weighting": "time" if mesh == "phases" else "nodes"}, ipopt={"max_iter": 3})
    planner = HandoverPlanner(c)
    sol = planner.solve(sample_tasks(1, 0, c)[0])
    assert not sol.success and sol.status == "Maximum_Iterations_Exceeded"
    assert sol.info["why"].startswith("Maximum_Iterations_Exceeded after 3 iterations; worst row stage ")
    assert ("gap" in sol.info["why"] or "handover" in sol.info["why"] or "complementarity" in sol.info["why"])
    assert "why: " in sol.summary()
    names = planner.formulation.row_names(planner.layout)
    assert len(names) == (680 if mesh == "phases" else 720) and len(set(names)) == len(names)


@pytest.mark.slow
def test_the_shipped_default_config_and_model_plan_together(per_node_cfg):
    """configs/default.toml (the uniform phases) and models/default: the model predicts its own formulation's
    missions (its positions within 0.15 m of the optimum it leads to, median over the nodes), the warm solve
    succeeds in fewer iterations than cold to the same optimum; the per-node planner refuses the model."""
    import jaxho
    from jaxho.errors import ConfigError
    from jaxho.surrogate import Surrogate

    cfg = jaxho.load_config()
    assert cfg.nlp.mesh == "phases" and cfg.nlp.handover_node == 20 and cfg.warm.model == "default"
    sur = Surrogate.load("default")
    assert mismatch(sur.cfg, cfg) is None
    planner = jaxho.HandoverPlanner(cfg)
    task = sample_tasks(3, 2026, cfg)[1]
    cold = planner.solve(task)
    warm = planner.solve(task, init=sur)
    assert cold.success and warm.success and warm.info.get("fallback") is None
    assert warm.iterations < cold.iterations
    assert warm.cost["total"] == pytest.approx(cold.cost["total"], rel=1e-3)
    pred = sur.predict(task)
    assert np.median(np.linalg.norm(pred.x_uav[0, :, :3] - warm.x_uav[:, :3], axis=1)) < 0.15
    with pytest.raises(ConfigError, match="another formulation"):
        jaxho.HandoverPlanner(per_node_cfg).solve(task, init=sur)


def test_a_shipped_config_loads_by_name(tmp_path, monkeypatch):
    import jaxho
    from jaxho.errors import ConfigError

    assert jaxho.load_config("per-node") == jaxho.load_config(jaxho.resources.config_dir() / "per-node.toml")
    assert jaxho.load_config("per-node").nlp.mesh == "per-node" and jaxho.load_config("default").nlp.mesh == "phases"
    with pytest.raises(ConfigError, match=r"no config file nope and no shipped config of that name \(shipped: .*per-node"):
        jaxho.load_config("nope")
    monkeypatch.chdir(tmp_path)  # a file of that name here wins over the shipped one
    (tmp_path / "per-node").write_text("[nlp]\nhorizon = 30\n")
    assert jaxho.load_config("per-node").nlp.horizon == 30
