import json

import numpy as np
import pytest

from jaxho import dynamics as d
from jaxho import reference as ref
from jaxho.guess import Guess
from jaxho.handover import distance_sq
from jaxho.planner import HandoverPlanner
from jaxho.tasks import sample_tasks

TOL = 1e-6


def test_fixed_tasks_solve(solved):
    for _task, sol in solved:
        assert sol.success, sol.status
        assert sol.status == "Solve_Succeeded" and 0 < sol.iterations < 3000
        assert sol.solve_time > 0 and sol.init_time > 0.0  # the cold start's own time, counted
        assert sol.x_uav.shape == (41, 12) and sol.x_ugv.shape == (41, 4) and sol.u_uav.shape == (40, 4)
        assert sol.u_ugv.shape == (40, 2) and sol.eps.shape == (40,) and sol.kappa.shape == (41,)
        assert sol.nu.shape == (40,) and sol.dt.shape == (40,)
        assert sol.lam_x.shape == (937,) and sol.lam_g.shape == (680,)  # the default's (uniform phases) NLP


def test_solution_satisfies_the_jax_and_independent_dynamics(cfg, solved):
    for _task, sol in solved:
        ua, ug = d.discrete_steps(cfg)
        assert np.abs(d.defects(ua, sol.x_uav, sol.u_uav, sol.dt)).max() < TOL
        assert np.abs(d.defects(ug, sol.x_ugv, sol.u_ugv, sol.dt)).max() < TOL
        # the JAX rollout from the start reproduces the states
        np.testing.assert_allclose(d.rollout(ua, sol.x_uav[0], sol.u_uav, sol.dt), sol.x_uav, atol=TOL)
        np.testing.assert_allclose(d.rollout(ug, sol.x_ugv[0], sol.u_ugv, sol.dt), sol.x_ugv, atol=TOL)
        for k in range(40):  # and an implementation that shares no code with jaxho agrees
            assert np.abs(ref.uav_rk2_np(sol.x_uav[k], sol.u_uav[k], sol.dt[k], cfg) - sol.x_uav[k + 1]).max() < TOL
            assert np.abs(ref.ugv_rk2_np(sol.x_ugv[k], sol.u_ugv[k], sol.dt[k], cfg) - sol.x_ugv[k + 1]).max() < TOL


def test_solution_respects_boxes_start_goal_and_progress(cfg, solved):
    u, g, n = cfg.uav, cfg.ugv, cfg.nlp
    for task, sol in solved:
        assert np.all(sol.x_uav >= np.array(u.state_min) - TOL) and np.all(sol.x_uav <= np.array(u.state_max) + TOL)
        assert np.all(sol.x_ugv >= np.array(g.state_min) - TOL) and np.all(sol.x_ugv <= np.array(g.state_max) + TOL)
        assert np.all(sol.u_uav >= u.thrust_min - TOL) and np.all(sol.u_uav <= u.thrust_max + TOL)
        assert np.all(sol.u_ugv[:, 0] >= -TOL) and np.all(sol.u_ugv[:, 0] <= g.force_max + TOL)
        assert np.all(np.abs(sol.u_ugv[:, 1]) <= g.zeta_max + TOL)
        assert np.all(sol.dt >= n.dt_min - TOL) and np.all(sol.dt <= n.dt_max + TOL)
        assert np.all(sol.nu >= -TOL) and np.all(sol.nu <= n.nu_max + TOL)
        assert np.all(sol.eps >= -TOL) and np.all(sol.eps <= 1 + TOL)
        np.testing.assert_allclose(sol.x_ugv[0], task[0:4], atol=TOL)
        np.testing.assert_allclose(sol.x_uav[0], task[4:16], atol=TOL)
        np.testing.assert_allclose(sol.x_ugv[-1], task[16:20], atol=TOL)
        np.testing.assert_allclose(sol.x_uav[-1], task[20:32], atol=TOL)
        assert abs(sol.kappa[0] - 1) < TOL and abs(sol.kappa[-1]) < TOL
        np.testing.assert_allclose(sol.kappa[1:], sol.kappa[:-1] - sol.eps, atol=TOL)
        c = sol.eps * (np.asarray(distance_sq(sol.x_uav[:-1], sol.x_ugv[:-1], n.handover_height)) - sol.nu)
        assert np.all(c >= -TOL) and np.all(c <= n.delta_c + TOL)


def test_handover_distance_at_handover_index(cfg, solved):
    n = cfg.nlp
    for _task, sol in solved:
        k = sol.handover_index
        assert sol.eps[k] == sol.eps.max() and sol.eps[k] > 0.2
        dist = np.sqrt(np.sum((sol.x_uav[k, :3] - np.r_[sol.x_ugv[k, :2], n.handover_height]) ** 2))
        # the relaxed complementarity allows d <= nu_max + delta_c / eps_g (exactly sqrt(nu_max) at delta_c = 0)
        assert dist <= np.sqrt(n.nu_max + n.delta_c / sol.eps[k]) + TOL
        assert dist <= np.sqrt(n.nu_max) * 1.01


def test_reported_cost_equals_an_independent_recomputation(cfg, solved):
    for _task, sol in solved:
        r = ref.cost_np(sol.x_uav, sol.kappa, sol.dt, cfg)
        for key in ("time", "kappa", "state"):
            assert sol.cost[key] == pytest.approx(r[key], rel=1e-12, abs=1e-12)
        assert sol.cost["total"] == pytest.approx(sum(r.values()), rel=1e-12)


def test_handwritten_reference_nlp_reaches_the_same_optimum(per_node_cfg, per_node_solved):
    cfg = per_node_cfg
    hand = ref.HandwrittenNLP(cfg)
    solver = hand.solver({"print_time": False, "ipopt.sb": "yes", **cfg.ipopt.options()})
    from jaxho.formulation import cold_start
    from jaxho.layout import Layout

    task, sol = per_node_solved[0]
    lo, hi = hand.bounds(task)
    res = solver(x0=cold_start(task, cfg, Layout(40)).w0, lbx=lo, ubx=hi, lbg=hand.lbg, ubg=hand.ubg)
    assert solver.stats()["return_status"] == "Solve_Succeeded"
    assert float(res["f"]) == pytest.approx(sol.cost["total"], rel=1e-6)
    # the same NLP: rounding differs (other operation order), so iterate counts may differ a little
    assert abs(solver.stats()["iter_count"] - sol.iterations) <= 0.2 * sol.iterations


def test_the_defaults_handwritten_reference_nlp_reaches_the_same_optimum(cfg, solved):
    """The default formulation (uniform phases) typed out apart (jaxho.reference.HandwrittenPhasesNLP), solved by
    IPOPT from the default's cold start: the planner's optimum."""
    import casadi as ca

    from jaxho.formulation import cold_start

    hand = ref.HandwrittenPhasesNLP(cfg)
    solver = ca.nlpsol("ref", "ipopt", {"x": hand.w, "f": hand.f, "g": hand.g},
                       {"print_time": False, "ipopt.sb": "yes", **cfg.ipopt.options()})
    task, sol = solved[0]
    lo, hi = hand.bounds(task)
    res = solver(x0=cold_start(task, cfg).w0, lbx=lo, ubx=hi, lbg=hand.lbg, ubg=hand.ubg)
    assert solver.stats()["return_status"] == "Solve_Succeeded"
    assert float(res["f"]) == pytest.approx(sol.cost["total"], rel=1e-6)
    assert abs(solver.stats()["iter_count"] - sol.iterations) <= 0.2 * sol.iterations


def test_failed_solve_is_a_result_not_an_exception(cfg):
    planner = HandoverPlanner(cfg, ipopt={"max_iter": 3})
    sol = planner.solve(sample_tasks(1, 0, cfg)[0])
    assert not sol.success and sol.status == "Maximum_Iterations_Exceeded" and sol.iterations == 3
    assert np.all(np.isfinite(sol.w))


def test_acceptable_level_is_reported_but_not_success(planner, solved):
    from jaxho.planner import SUCCESS

    assert SUCCESS == "Solve_Succeeded"
    assert all(s.success == (s.status == SUCCESS) for _, s in solved)


@pytest.mark.parametrize(
    "mutate, match",
    [
        (lambda t: t[:31], r"shape \(32,\)"),
        (lambda t: np.r_[t, 0.0].reshape(1, 33), r"shape \(32,\)"),
        (lambda t: _set(t, 6, np.nan), r"task\[6\] \(x_uav\(0\)\.z\) is nan"),
        (lambda t: _set(t, 17, np.inf), r"task\[17\] \(x_ugv\(N\)\.y\) is inf"),
        (lambda t: _set(t, 22, 7.0), r"task\[22\] \(x_uav\(N\)\.z\) = 7 is outside its state box \[0.2, 6\]"),
        (lambda t: _set(t, 2, 1.5), r"task\[2\] \(x_ugv\(0\)\.vx\) = 1.5 is outside its state box"),
        (lambda t: _set(t, 7, 1.0), r"x_uav\(0\)\.phi"),
    ],
)
def test_bad_tasks_raise_value_errors_naming_the_entry(planner, cfg, mutate, match):
    task = sample_tasks(1, 0, cfg)[0]
    with pytest.raises(ValueError, match=match):
        planner.solve(mutate(task))


def _set(t, i, v):
    t = t.copy()
    t[i] = v
    return t


def test_bad_guesses_raise(planner, cfg):
    task = sample_tasks(1, 0, cfg)[0]
    with pytest.raises(ValueError, match="the NLP has 937"):
        planner.solve(task, init=Guess(np.zeros(5)))
    w = planner.cold_start(task).w0.copy()
    w[3] = np.nan
    with pytest.raises(ValueError, match="entry 3"):
        planner.solve(task, init=Guess(w))
    with pytest.raises(TypeError, match="init must be None, a Guess, a Solution, a surrogate or a prediction, got str"):
        planner.solve(task, init="cold")


def test_any_solution_is_a_valid_start(planner, solved):
    task, sol = solved[1]
    again = planner.solve(task, init=sol)
    # with default options IPOPT pushes the start off its bounds and re-opens the barrier, so it may
    # move to another local optimum; for this fixed task it finds one no worse than the cold one
    assert again.success and again.init_source == "solution"
    assert again.cost["total"] <= sol.cost["total"] * 1.02
    # the start-to-optimum distance is recorded and agrees with one computed here from the two trajectories
    from jaxho.benchmark import record
    from jaxho.states import position_rmse

    d = again.info["start_distance"]
    assert d["uav"] == pytest.approx(float(position_rmse(sol.x_uav, again.x_uav, "uav")), abs=1e-12)
    cold_d = sol.info["start_distance"]["uav"]  # from the cold start: metres, not centimetres
    assert cold_d > 0.1 and d["uav"] < cold_d
    run = record(0, again)
    assert run.start_uav == d["uav"] and run.start_ugv == d["ugv"]


def test_cli_solve_prints_and_plots(tmp_path, capsys):
    from jaxho.cli import main

    out = tmp_path / "mission.png"
    js = tmp_path / "sol.json"
    assert main(["solve", "--seed", "5", "--plot", str(out), "--json", str(js)]) == 0
    text = capsys.readouterr().out
    assert "Solve_Succeeded" in text and "iterations:" in text and "kappa" in text
    assert "fidelity:" in text and "max one-step error UAV" in text and "open-loop end error" in text
    assert out.stat().st_size > 10_000
    data = json.loads(js.read_text())
    assert np.asarray(data["x_uav"]).shape == (41, 12)
    assert len(data["fidelity"]["step_uav"]) == 40 and data["fidelity"]["max_step_uav"] == max(data["fidelity"]["step_uav"])
    # a task file with a bad entry is refused with the entry named
    bad = tmp_path / "task.json"
    t = data["task"]
    t[6] = 9.0
    bad.write_text(json.dumps({"task": t}))
    assert main(["solve", "--task", str(bad)]) == 2
    assert "task[6]" in capsys.readouterr().err
