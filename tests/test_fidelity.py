"""Plan fidelity (docs/formulation.md §6) and RK2 sub-steps (``nlp.substeps``, §1)."""

import copy
import json

import jax.numpy as jnp
import numpy as np
import pytest

from jaxho import dynamics as d
from jaxho import reference as ref
from jaxho.errors import ConfigError
from jaxho.feasibility import check, fidelity
from jaxho.tasks import sample_tasks


def _plan(sol):
    return sol.x_uav[None], sol.x_ugv[None], sol.u_uav[None], sol.u_ugv[None], sol.dt[None]


def _independent_fidelity(sol, cfg):
    """Per-step position errors and open-loop end errors of one plan, recomputed in numpy over
    jaxho.reference's ODEs."""
    n = cfg.fidelity.substeps
    out = {}
    for robot, rhs, xs, us, npos in (("uav", lambda x, u: ref.uav_ode_np(x, u, cfg), sol.x_uav, sol.u_uav, 3),
                                     ("ugv", lambda x, u: ref.ugv_ode_np(x, u, cfg), sol.x_ugv, sol.u_ugv, 2)):
        step = [np.linalg.norm(ref.rk4_np(rhs, xs[k], us[k], sol.dt[k], n)[:npos] - xs[k + 1, :npos])
                for k in range(len(sol.dt))]
        x = xs[0]
        for k in range(len(sol.dt)):
            x = ref.rk4_np(rhs, x, us[k], sol.dt[k], n)
        out[robot] = (np.array(step), np.linalg.norm(x[:npos] - xs[-1, :npos]))
    return out


# ----------------------------------------------------------------------------- sub-steps

def test_rk2_with_substeps_is_the_half_steps_composed(cfg):
    rng = np.random.default_rng(0)
    ode = lambda x, u: d.uav_ode(x, u, cfg.uav)
    one, two, three = d.rk2(ode), d.rk2(ode, 2), d.rk2(ode, 3)
    for _ in range(5):
        x = rng.uniform(cfg.uav.state_min, cfg.uav.state_max) * 0.5
        u = rng.uniform(0, cfg.uav.thrust_max, 4)
        dt = rng.uniform(0.02, 0.5)
        np.testing.assert_allclose(two(x, u, dt), one(one(x, u, dt / 2), u, dt / 2), rtol=1e-14, atol=1e-14)
        np.testing.assert_allclose(three(x, u, dt), one(one(one(x, u, dt / 3), u, dt / 3), u, dt / 3),
                                   rtol=1e-14, atol=1e-14)
        # the independent reference's own sub-step loop agrees
        np.testing.assert_allclose(d.uav_step(cfg.uav, 2)(x, u, dt), ref.uav_rk2_np(x, u, dt, cfg, substeps=2),
                                   rtol=1e-13, atol=1e-12)
    # more sub-steps come closer to the continuous flow
    x, u, dt = np.r_[1.0, 1.0, 2.0, 0.2, -0.1, 0.3, 0.5, 0.2, 0.0, 0.5, -0.4, 0.3], np.array([3.0, 5.0, 4.0, 4.5]), 0.5
    fine = d.rk4(ode, 200)(x, u, dt)
    errs = [np.linalg.norm(d.rk2(ode, s)(x, u, dt) - fine) for s in (1, 2, 4)]
    assert errs[0] > 3 * errs[1] > 9 * errs[2]


def test_substeps_are_checked(cfg):
    with pytest.raises(ValueError, match="substeps"):
        d.rk2(lambda x, u: x, 0)
    with pytest.raises(ConfigError, match=r"\[nlp\].*substeps"):
        cfg.replace(nlp={"substeps": 0})
    with pytest.raises(ConfigError, match=r"\[fidelity\].*tolerance"):
        cfg.replace(fidelity={"tolerance": 0.0})
    with pytest.raises(ConfigError, match="substeps"):
        cfg.replace(nlp={"substeps": 1.5})


def test_discrete_steps_follow_the_config(cfg):
    cfg2 = cfg.replace(nlp={"substeps": 2})
    ua, ug = d.discrete_steps(cfg2)
    x, u, dt = np.r_[0, 0, 1.0, 0.1, 0.2, 0.0, 0.3, 0, 0, 0.5, 0, 0.2], np.full(4, 4.5), 0.4
    np.testing.assert_array_equal(ua(x, u, dt), d.uav_step(cfg.uav, 2)(x, u, dt))
    xg, ugv = np.r_[1.0, 2.0, 0.3, -0.2], np.array([10.0, 1.0])
    np.testing.assert_array_equal(ug(xg, ugv, dt), d.ugv_step(cfg.ugv, 2)(xg, ugv, dt))
    np.testing.assert_array_equal(d.discrete_steps(cfg)[0](x, u, dt), d.uav_step(cfg.uav)(x, u, dt))


def test_stored_configs_without_substeps_keep_loading_and_their_fingerprint(cfg, per_node_cfg):
    from jaxho.config import _OPTIONAL, RUNTIME_SECTIONS, config_from_stored

    # a config stored before nlp.substeps (and the formulation's keys, added later still) is the per-node one's
    old = per_node_cfg.to_dict()
    old["nlp"] = {k: v for k, v in old["nlp"].items() if k not in _OPTIONAL["nlp"]}
    old.pop("fidelity")
    got = config_from_stored(old)
    assert got.nlp.substeps == 1 and got.nlp == per_node_cfg.nlp and got.fidelity == cfg.fidelity
    stored = {k: v for k, v in got.to_dict().items() if k not in RUNTIME_SECTIONS}  # the runtime ones are today's
    assert stored == {k: v for k, v in per_node_cfg.to_dict().items() if k not in RUNTIME_SECTIONS}
    assert config_from_stored(cfg.to_dict()) == cfg  # the default (phases), stored with every key, comes back
    # a store's fingerprint made before the key existed is still the fingerprint of substeps = 1 ...
    import hashlib

    before = hashlib.sha256(json.dumps({"nlp": old["nlp"]}, sort_keys=True).encode()).hexdigest()[:16]
    assert per_node_cfg.fingerprint(("nlp",)) == before
    # ... and any other number of sub-steps is another config, as is another formulation
    assert per_node_cfg.replace(nlp={"substeps": 2}).fingerprint(("nlp",)) != before
    assert cfg.fingerprint(("nlp",)) != before
    # a stored [fidelity] is a runtime setting: today's defaults win
    got = config_from_stored({**cfg.to_dict(), "fidelity": {"substeps": 3, "tolerance": 1.0}})
    assert got.fidelity == cfg.fidelity


def test_shipped_model_still_loads(cfg):
    from jaxho.surrogate import Surrogate

    sur = Surrogate.load("default")
    assert sur.cfg.nlp.substeps == 1 and sur.cfg.fidelity == cfg.fidelity


# ----------------------------------------------------------------------------- fidelity

def test_fidelity_agrees_with_an_independent_fine_integration(cfg, solved):
    for _, sol in solved[:2]:
        f = fidelity(*_plan(sol), cfg=cfg)
        ind = _independent_fidelity(sol, cfg)
        np.testing.assert_allclose(f.step_uav[0], ind["uav"][0], rtol=0, atol=1e-9)
        np.testing.assert_allclose(f.step_ugv[0], ind["ugv"][0], rtol=0, atol=1e-9)
        np.testing.assert_allclose(f.open_loop_uav[0], ind["uav"][1], rtol=0, atol=1e-9)
        np.testing.assert_allclose(f.open_loop_ugv[0], ind["ugv"][1], rtol=0, atol=1e-9)
        # the fine integration has converged: the numbers are the plan's, not the integrator's
        fine = fidelity(*_plan(sol), cfg=cfg.replace(fidelity={"substeps": 2 * cfg.fidelity.substeps}))
        np.testing.assert_allclose(fine.step_uav, f.step_uav, atol=1e-6)
        # a plan satisfies RK2, not the continuous dynamics: errors of millimetres on the default's uniform steps
        # (centimetres on the per-node mesh's)
        assert 1e-3 < f.max_step_uav[0] < 1.0 and f.max_step_ugv[0] < 1e-6


def test_batched_fidelity_is_per_plan(cfg, solved):
    plans = [_plan(sol) for _, sol in solved]
    batch = fidelity(*(np.concatenate(parts) for parts in zip(*plans)), cfg=cfg)
    assert batch.step_uav.shape == (len(solved), cfg.nlp.horizon) and batch.open_loop_uav.shape == (len(solved),)
    for i, p in enumerate(plans):
        one = fidelity(*p, cfg=cfg)
        np.testing.assert_allclose(batch.step_uav[i], one.step_uav[0], atol=1e-12)
        np.testing.assert_allclose(batch.open_loop_ugv[i], one.open_loop_ugv[0], atol=1e-12)
    assert len(batch) == len(solved) and batch.faithful().shape == (len(solved),)


def test_a_perturbed_input_is_reported_unfaithful_at_its_step(cfg, solved):
    _, sol = solved[0]
    # a plan that is faithful by construction: its states are the continuous flow of its own inputs
    fine = d.rk4(lambda x, u: d.uav_ode(x, u, cfg.uav), cfg.fidelity.substeps)
    fine_g = d.rk4(lambda x, u: d.ugv_ode(x, u, cfg.ugv), cfg.fidelity.substeps)
    xa = np.asarray(d.rollout(fine, jnp.asarray(sol.x_uav[0]), sol.u_uav, sol.dt))
    xg = np.asarray(d.rollout(fine_g, jnp.asarray(sol.x_ugv[0]), sol.u_ugv, sol.dt))
    ua, ug, dt = sol.u_uav.copy(), sol.u_ugv.copy(), sol.dt.copy()
    good = fidelity(xa[None], xg[None], ua[None], ug[None], dt[None], cfg=cfg)
    assert good.faithful()[0] and good.max_step[0] < 1e-9 and good.open_loop_uav[0] < 1e-9
    k = int(np.argmax(dt))
    # more thrust on every rotor over one step, enough to move the UAV about three tolerances in it
    # (0.5 (4 du / m) dt_k^2 = 3 tol: 3.8 N on the default's 0.11 s, where 1 N moves it 1.6 cm; 0.2 N on a 0.5 s step)
    du = 3 * cfg.fidelity.tolerance * cfg.uav.mass / (2 * dt[k] ** 2)
    ua[k] += du
    bad = fidelity(xa[None], xg[None], ua[None], ug[None], dt[None], cfg=cfg)
    assert not bad.faithful()[0] and int(np.argmax(bad.step_uav[0])) == k
    assert bad.step_uav[0, k] > cfg.fidelity.tolerance
    assert np.all(np.delete(bad.step_uav[0], k) < 1e-9)  # the other steps are untouched
    assert bad.open_loop_uav[0] > bad.step_uav[0, k]  # the offset carries on open loop
    ug[k, 0] += 20.0  # the UGV likewise
    bad = fidelity(xa[None], xg[None], ua[None], ug[None], dt[None], cfg=cfg)
    assert int(np.argmax(bad.step_ugv[0])) == k and bad.step_ugv[0, k] > 1e-3
    # on a solved plan the perturbed step's error changes, the others stay as they were
    s = copy.deepcopy(sol)
    before = s.fidelity.step_uav.copy()
    s.u_uav[k] += du
    after = s.fidelity.step_uav  # the cache follows the plan's arrays
    assert abs(after[k] - before[k]) > 1e-2
    np.testing.assert_array_equal(np.delete(after, k), np.delete(before, k))


@pytest.mark.parametrize("name, mutate, match", [
    ("x_uav", lambda a: a.__setitem__(0, a[0][:, :-1]), "x_uav has shape"),
    ("x_ugv", lambda a: a.__setitem__(1, a[1][:, :5]), "x_ugv has shape"),
    ("u_uav", lambda a: a[2].__setitem__((0, 3, 1), np.nan), "u_uav contains NaN"),
    ("u_ugv", lambda a: a.__setitem__(3, a[3][:, :, :1]), "u_ugv has shape"),
    ("dt", lambda a: a[4].__setitem__((0, 0), np.inf), "dt contains NaN"),
])
def test_bad_input_is_named(cfg, solved, name, mutate, match):
    args = [a.copy() for a in _plan(solved[0][1])]
    mutate(args)
    with pytest.raises(ValueError, match=match):
        fidelity(*args, cfg=cfg)


def test_every_solution_carries_its_fidelity(cfg, solved):
    _, sol = solved[0]
    f = sol.fidelity
    assert f is sol.fidelity  # computed once
    np.testing.assert_array_equal(f.step_uav, fidelity(*_plan(sol), cfg=cfg).step_uav[0])
    for name in ("max_step_uav", "max_step_ugv", "max_step", "open_loop_uav", "open_loop_ugv"):  # one plan: numbers
        assert type(getattr(f, name)) is float, name
    assert f.max_step_uav == float(np.max(f.step_uav)) and type(f.faithful()) is bool
    assert f.step_uav.shape == (cfg.nlp.horizon,)
    text = sol.summary()
    assert "fidelity:" in text and "max one-step error UAV" in text and "open-loop end error" in text
    nan = copy.deepcopy(sol)
    nan.x_uav[:] = np.nan
    assert np.all(np.isnan(nan.fidelity.step_uav)) and not nan.fidelity.faithful() and np.isnan(nan.fidelity.max_step)


def test_the_benchmark_records_fidelity(cfg, solved):
    from jaxho import benchmark as bm

    runs = [bm.record(i, sol, cfg=cfg) for i, (_, sol) in enumerate(solved)]
    for r, (_, sol) in zip(runs, solved):
        assert r.fidelity_uav == pytest.approx(sol.fidelity.max_step_uav, abs=0)
        assert r.open_loop_uav == pytest.approx(sol.fidelity.open_loop_uav, abs=0)
    S = bm.summary(runs)
    steps = [r.fidelity_uav for r in runs]
    assert S["fidelity_uav_median"] == pytest.approx(np.median(steps)) and S["fidelity_uav_max"] == max(steps)
    assert S["open_loop_uav_median"] == pytest.approx(np.median([r.open_loop_uav for r in runs]))
    res = {"table": {"cold": S}, "sources": {"x": {"warm": S, "fallbacks": 0, "speedup_ratio_of_means": 1.0,
                                                   "speedup_median_of_ratios": 1.0, "median_cost_change": 0.0,
                                                   "same_handover": 1.0}},
           "presets": {}, "source_presets": {"x": "cold"}}
    assert f"{100 * S['fidelity_uav_max']:.1f} |" in bm.sources_markdown(res)


# ----------------------------------------------------------------------------- the NLP with sub-steps

@pytest.mark.parametrize("name, reference", [("per-node", "HandwrittenNLP"), ("default", "HandwrittenPhasesNLP")])
def test_translated_substep_nlp_equals_the_reference(name, reference):
    """Two RK2 sub-steps in each formulation's NLP against its hand-written one (jaxho.reference)."""
    from jaxho.config import load_config
    from jaxho.formulation import build_nlp, variable_bounds

    cfg = load_config(name)
    Hand = getattr(ref, reference)
    cfg2 = cfg.replace(nlp={"substeps": 2})
    nlp, hand = build_nlp(cfg2), Hand(cfg2)
    F = nlp.functions()
    p = sample_tasks(1, 0, cfg)[0]
    rng = np.random.default_rng(4)
    lo, hi = variable_bounds(p, cfg2, nlp.layout)
    lo, hi = np.clip(lo, -3, 3), np.clip(hi, -3, 3)
    one_step = Hand(cfg).fun
    for _ in range(3):
        w = rng.uniform(lo, hi)
        f, g = F(w, p)
        fr, gr = hand.fun(w)
        np.testing.assert_allclose(float(f), float(fr), rtol=1e-12)
        np.testing.assert_allclose(np.asarray(g).ravel(), np.asarray(gr).ravel(), rtol=1e-11, atol=1e-12)
        assert np.max(np.abs(np.asarray(g).ravel() - np.asarray(one_step(w)[1]).ravel())) > 1e-3  # not the 1-step NLP


@pytest.mark.slow
@pytest.mark.parametrize("planner_fixture", ["planner", "per_node_planner"])
def test_two_substeps_solve_with_the_same_api_and_come_within_centimetres(request, planner_fixture):
    from jaxho.planner import HandoverPlanner

    planner = request.getfixturevalue(planner_fixture)  # the default (uniform phases) or the per-node formulation
    cfg = planner.cfg
    cfg2 = cfg.replace(nlp={"substeps": 2})
    planner2 = HandoverPlanner(cfg2)
    worst = []
    for task in sample_tasks(2, 777, cfg):
        sol = planner2.solve(task)
        assert sol.success, sol.status
        one = planner.solve(task).fidelity.max_step_uav  # the one-step NLP on the same task
        worst.append(sol.fidelity.max_step_uav)
        # per-node, benchmarks/studies/substeps.py, 20 tasks: median 2.0 cm, max 3.7 cm (3 of 20 above 3 cm); one step
        # 9.2 / 24.7 cm. The default's uniform steps are within millimetres with one sub-step already.
        assert worst[-1] <= 0.04 and worst[-1] < one / 3 and sol.fidelity.max_step_ugv < 1e-6
        # the checks use the same discrete step: the plan satisfies it, not the one-step RK2
        r = check(task[None], *_plan(sol)[:2], sol.dt[None], *_plan(sol)[2:4], cfg=cfg2)
        assert r.worst[0] < 1e-6
        assert check(task[None], *_plan(sol)[:2], sol.dt[None], *_plan(sol)[2:4], cfg=cfg).defect_uav[0] > 1e-4
    assert np.median(worst) <= 0.03
    # a guess from states alone (a prediction) fits its inputs to the sub-stepped model: on this
    # optimum's states they reproduce every step
    from types import SimpleNamespace

    pred = SimpleNamespace(x_uav=sol.x_uav, x_ugv=sol.x_ugv, dt=sol.dt)
    f = planner2.formulation.trajectories(planner2.guess(task, init=pred).w0)
    r = check(task[None], f["x_uav"][None], f["x_ugv"][None], f["dt"][None], f["u_uav"][None], f["u_ugv"][None], cfg=cfg2)
    assert r.defect_uav[0] < 1e-6 and r.defect_ugv[0] < 1e-6
    one_step = check(task[None], f["x_uav"][None], f["x_ugv"][None], f["dt"][None], f["u_uav"][None], f["u_ugv"][None],
                     cfg=cfg)
    assert one_step.defect_uav[0] > 100 * r.defect_uav[0]  # fitted to the sub-stepped model, not the paper's
    assert planner2.solve(task, init=pred).success
