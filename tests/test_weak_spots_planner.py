"""The planner's verdicts and warm starts at the tolerances they reach, and the named errors of the NLP's pieces
that no other test raises (issue 37)."""

import types

import numpy as np
import pytest

from jaxho.formulation import from_trajectories
from jaxho.guess import Guess
from jaxho.planner import HandoverPlanner
from jaxho.tasks import sample_tasks

ACCEPTABLE = "Solved_To_Acceptable_Level"


@pytest.fixture(scope="module")
def acceptable(cfg):
    """A planner that stops at IPOPT's acceptable level: tol unreachable (1e-14), acceptable after one iteration
    within 1e-2."""
    return HandoverPlanner(cfg, ipopt={"tol": 1e-14, "acceptable_tol": 1e-2, "acceptable_iter": 1,
                                       "acceptable_constr_viol_tol": 1e-2})


@pytest.mark.slow
def test_a_solve_stopped_at_the_acceptable_level_is_reported_and_is_no_success(cfg, acceptable, solved):
    """docs/formulation.md §2: only Solve_Succeeded counts. A real Solved_To_Acceptable_Level result: no success,
    in the Solution, in a benchmark's record, and a warm start that ends so is retried cold."""
    from jaxho.benchmark import record

    task, optimum = solved[0]
    sol = acceptable.solve(task)
    assert sol.status == ACCEPTABLE and not sol.success and sol.iterations > 0
    assert np.all(np.isfinite(sol.w))
    assert not record(0, sol).success
    warm = acceptable.solve(task, init=optimum)  # the optimum as a start, under the same options
    assert warm.status == ACCEPTABLE and not warm.success
    assert warm.init_source == "solution+cold" and warm.info["fallback"]["warm_status"] == ACCEPTABLE


@pytest.mark.slow
def test_a_start_at_the_optimum_returns_to_it(cfg, planner, solved):
    """A solution's own trajectories, completed as a warm start (inverse dynamics, docs/formulation.md §5), lead
    IPOPT back to that optimum's handover node and cost (measured on these 3 tasks: within 9.5e-6 relative, local
    optima that close; repeated cold runs agree exactly); with its multipliers (``dual3``), to an optimum as close
    in fewer iterations than cold. (On the default the restart with its multipliers is no tighter than without:
    measured 9.5e-6, 5e-9 and 1.3e-7 relative in 22, 21 and 62 of the cold 50, 68 and 89 iterations, the third
    moving the UAV 10 cm along a flat valley; the per-node mesh's returns to 1e-7 in a third: the next test.)"""
    for task, sol in solved:
        g = from_trajectories(task, sol.x_uav, sol.x_ugv, sol.dt, cfg, planner.layout)
        warm = planner.solve(task, init=g)
        assert warm.success and warm.init_source == "trajectory" and warm.info["preset"] == cfg.warm.preset
        assert warm.handover_index == sol.handover_index
        assert warm.cost["total"] == pytest.approx(sol.cost["total"], rel=1e-3)
        dual = planner.solve(task, init=sol.as_guess(with_duals=True))
        assert dual.success and dual.info["preset"] == cfg.warm.dual_preset
        assert dual.handover_index == sol.handover_index
        assert dual.cost["total"] == pytest.approx(sol.cost["total"], rel=1e-3)
        assert dual.iterations < sol.iterations
    again = planner.solve(solved[0][0])  # the same cold solve again: the same numbers, bit for bit
    assert again.cost == solved[0][1].cost and again.iterations == solved[0][1].iterations


@pytest.mark.slow
def test_a_per_node_start_at_the_optimum_with_its_multipliers_returns_to_it_in_a_third_of_the_cold_iterations(
        per_node_cfg, per_node_planner, per_node_solved):
    """On the per-node mesh a solution's own trajectories lead back to its handover node and cost (measured on these
    3 tasks: within 2.6e-4 relative), and with its multipliers (``dual3``) to its cost within 6.4e-9 relative in a
    fraction of the cold iterations (15, 13 and 54 of 203, 214 and 205)."""
    cfg, planner = per_node_cfg, per_node_planner
    for task, sol in per_node_solved:
        g = from_trajectories(task, sol.x_uav, sol.x_ugv, sol.dt, cfg, planner.layout)
        warm = planner.solve(task, init=g)
        assert warm.success and warm.handover_index == sol.handover_index
        assert warm.cost["total"] == pytest.approx(sol.cost["total"], rel=1e-3)
        dual = planner.solve(task, init=sol.as_guess(with_duals=True))
        assert dual.success and dual.info["preset"] == cfg.warm.dual_preset
        assert dual.cost["total"] == pytest.approx(sol.cost["total"], rel=1e-7)
        assert dual.iterations < sol.iterations / 3


# ------------------------------------------------------------------ named errors

def test_a_start_of_any_other_kind_is_refused_naming_what_it_takes(planner, cfg):
    task = sample_tasks(1, 0, cfg)[0]
    with pytest.raises(TypeError, match=r"init must be None, a Guess, a Solution, a surrogate or a prediction, got str"):
        planner.solve(task, init="cold")


def test_a_prediction_of_several_tasks_is_refused(planner, cfg):
    task = sample_tasks(1, 0, cfg)[0]
    pred = types.SimpleNamespace(x_uav=np.zeros((2, 41, 12)), x_ugv=np.zeros((2, 41, 4)), dt=np.full((2, 40), 0.1))
    with pytest.raises(ValueError, match="a prediction for one task is needed, got 2"):
        planner.guess(task, pred)


def test_multipliers_of_the_wrong_size_are_refused(planner, cfg):
    task = sample_tasks(1, 0, cfg)[0]
    w0 = planner.cold_start(task).w0
    n_w, n_g = planner.layout.n_w, planner.layout.n_g
    with pytest.raises(ValueError, match=rf"lam_x0 has 5 entries, expected {n_w}"):
        planner.solve(task, init=Guess(w0, lam_x0=np.zeros(5), lam_g0=np.zeros(n_g)))
    with pytest.raises(ValueError, match=rf"lam_g0 has 7 entries, expected {n_g}"):
        planner.solve(task, init=Guess(w0, lam_x0=np.zeros(n_w), lam_g0=np.zeros(7)))


def test_an_unknown_layout_field_and_an_unknown_backend_are_refused(cfg):
    from jaxho.formulation import build_nlp
    from jaxho.layout import Layout

    with pytest.raises(KeyError, match=r"unknown NLP field 'speed'; fields: \['x_uav'"):
        Layout(cfg.nlp.horizon).index("speed")
    with pytest.raises(ValueError, match=r"backend must be one of \('translate', 'callback'\), got 'numba'"):
        build_nlp(cfg, "numba")


def test_the_checks_refuse_a_handover_index_or_a_mask_of_the_wrong_shape(cfg, solved):
    from jaxho.feasibility import check, clearance

    task, sol = solved[0]
    plan = (sol.x_uav[None], sol.x_ugv[None], sol.u_uav[None], sol.u_ugv[None], sol.dt[None])
    args = (task[None], sol.x_uav[None], sol.x_ugv[None], sol.dt[None], sol.u_uav[None], sol.u_ugv[None])
    N = cfg.nlp.horizon
    for bad in (np.zeros(2, int), np.array([N]), np.array([-1])):
        with pytest.raises(ValueError, match=rf"handover_index needs shape \(1,\) with values in \[0, {N - 1}\]"):
            check(*args, handover_index=bad, cfg=cfg)
    assert check(*args, handover_index=np.array([sol.handover_index]), cfg=cfg).handover_index[0] == sol.handover_index
    obs = np.array([[[1.0, 1.0, 0.3, 0.0, 0.0], [3.0, 3.0, 0.3, 0.0, 0.0]]])
    with pytest.raises(ValueError, match=r"mask has shape \(1, 3\), expected \(1, 2\)"):
        clearance(*plan, obs, mask=np.ones((1, 3), bool), cfg=cfg)


def test_bad_normalisation_statistics_are_refused_by_name():
    from jaxho.surrogate.features import Normalizer

    with pytest.raises(ValueError, match="normalisation statistics are malformed"):
        Normalizer.from_dict({"mean": [0.0, 1.0], "std": [1.0, 0.0]})


def test_auto_follows_the_hardware_facts_not_a_restatement(monkeypatch):
    """``matmul = "auto"`` reads the machine (faked here: the default device and the CPU's flags): bfloat16 on a CPU
    whose flags name AMX-BF16 and on a GPU of compute capability >= 8, float32 on other CPUs (AVX512-BF16 alone
    included) and older GPUs, whose CPU flags are not read; cached per process, recomputed when the facts change."""
    import jax

    from jaxho import runtime

    cases = [("cpu", None, {"avx2", "amx_bf16", "amx_tile"}, "bfloat16"), ("cpu", None, {"avx2", "avx512_bf16"}, "float32"),
             ("cpu", None, set(), "float32"), ("gpu", "8.6", set(), "bfloat16"), ("gpu", "7.5", {"amx_bf16"}, "float32")]
    try:
        for platform, cc, flags, want in cases:
            dev = types.SimpleNamespace(platform=platform, **({"compute_capability": cc} if cc else {}))
            monkeypatch.setattr(jax, "devices", lambda *a, dev=dev: [dev])
            monkeypatch.setattr(runtime, "_cpu_flags", lambda flags=flags: set(flags))
            runtime.native_bfloat16.cache_clear()
            assert runtime.resolve_matmul("auto") == want, (platform, cc, flags)
    finally:
        monkeypatch.undo()
        runtime.native_bfloat16.cache_clear()
