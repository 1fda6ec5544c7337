import casadi as ca
import numpy as np
import pytest
from refcheck import assert_equals_reference, random_points

from jaxho import reference as ref
from jaxho.formulation import build_nlp, cold_start, variable_bounds
from jaxho.layout import FIELDS, Layout
from jaxho.tasks import sample_tasks


def test_layout_sizes_round_trip_and_cover_every_entry():
    L = Layout(40)
    assert L.n_w == 1057 and L.n_g == 40 * 18
    seen = np.concatenate([L.index(n).ravel() for n in FIELDS])
    assert np.array_equal(np.sort(seen), np.arange(L.n_w))  # disjoint and complete
    rng = np.random.default_rng(0)
    fields = {n: rng.normal(size=L.shape(n)) for n in FIELDS}
    back = L.unpack(L.pack(fields))
    for n in FIELDS:
        np.testing.assert_array_equal(back[n], fields[n])
    # stage-wise order: stage k's states, then its controls
    assert L.index("x_uav")[1, 0] == 26 and L.index("kappa")[0] == 16 and L.index("dt")[0] == 25
    assert L.index("x_uav")[40, 0] == 26 * 40
    with pytest.raises(ValueError, match="x_uav"):
        L.pack({"x_uav": np.zeros((40, 12))})
    with pytest.raises(ValueError, match="1057"):
        L.unpack(np.zeros(10))


def test_callback_and_translation_give_the_same_nlp(cfg):
    a, b = build_nlp(cfg, "translate"), build_nlp(cfg, "callback")
    fa, fb = a.functions(), b.functions()
    ga = ca.Function("ga", [a.w, a.p], [ca.gradient(a.f, a.w), ca.jacobian(a.g, a.w)])
    gb = ca.Function("gb", [b.w, b.p], [ca.gradient(b.f, b.w), ca.jacobian(b.g, b.w)])
    p = sample_tasks(1, 0, cfg)[0]
    for w in random_points(cfg, a.layout, 3, 1):
        for x, y in zip(fa(w, p) + ga(w, p), fb(w, p) + gb(w, p)):
            np.testing.assert_allclose(np.asarray(x.full()), np.asarray(y.full()), rtol=1e-12, atol=1e-12)
    np.testing.assert_array_equal(a.lbg, b.lbg)
    np.testing.assert_array_equal(a.ubg, b.ubg)


@pytest.mark.parametrize("variant", ["per-node", "paper-literal"])
def test_translated_nlp_equals_handwritten_reference(variant):
    """The per-node formulation (configs/per-node.toml) and the paper's literal Q = I on it
    (configs/paper-literal.toml) against jaxho.reference.HandwrittenNLP."""
    from jaxho.config import load_config

    cfg = load_config(variant)
    assert cfg.nlp.mesh == "per-node"
    nlp, hand = build_nlp(cfg), ref.HandwrittenNLP(cfg)
    assert_equals_reference(nlp, hand, cfg)


def test_the_default_nlp_equals_its_handwritten_reference(cfg):
    """The default formulation (the uniform phases, configs/default.toml) against
    jaxho.reference.HandwrittenPhasesNLP."""
    assert cfg.nlp.mesh == "phases"
    nlp, hand = build_nlp(cfg), ref.HandwrittenPhasesNLP(cfg)
    assert nlp.layout.n_w == 937 and nlp.layout.n_g == 680
    assert_equals_reference(nlp, hand, cfg)


def test_exact_complementarity_and_equality_boundary_options(per_node_cfg):
    cfg = per_node_cfg
    exact = build_nlp(cfg.replace(nlp={"delta_c": 0.0}))
    comp = exact.layout.complementarity_index()
    assert np.all(exact.ubg[comp] == 0.0) and np.all(exact.lbg[comp] == 0.0)
    eq = build_nlp(cfg.replace(nlp={"boundary": "equalities"}))
    assert eq.layout.n_g == 40 * 18 + 32
    task = sample_tasks(1, 0, cfg)[0]
    lo, hi = variable_bounds(task, cfg, eq.layout)
    assert np.all(lo[eq.layout.index("x_uav")[0]] < hi[eq.layout.index("x_uav")[0]])  # free, p pins them
    # at a point whose start/goal equal the task, the 32 boundary rows vanish
    w = cold_start(task, cfg, eq.layout).w0
    g = np.asarray(eq.functions()(w, task)[1]).ravel()
    np.testing.assert_allclose(g[-32:], 0.0, atol=1e-14)
    g_other = np.asarray(eq.functions()(w, task + 0.1)[1]).ravel()
    np.testing.assert_allclose(np.abs(g_other[-32:]), 0.1, atol=1e-12)


def test_the_defaults_equality_boundary_rows_vanish_where_start_and_goal_are_the_tasks(cfg):
    eq = build_nlp(cfg.replace(nlp={"boundary": "equalities"}))
    assert eq.layout.n_g == build_nlp(cfg).layout.n_g + 32 == 680 + 32
    task = sample_tasks(1, 0, cfg)[0]
    lo, hi = variable_bounds(task, cfg, eq.layout)
    assert np.all(lo[eq.layout.index("x_uav")[0]] < hi[eq.layout.index("x_uav")[0]])  # free, p pins them
    w = cold_start(task, cfg).w0
    g = np.asarray(eq.functions()(w, task)[1]).ravel()
    np.testing.assert_allclose(g[-32:], 0.0, atol=1e-14)
    g_other = np.asarray(eq.functions()(w, task + 0.1)[1]).ravel()
    np.testing.assert_allclose(np.abs(g_other[-32:]), 0.1, atol=1e-12)


def test_cold_start_is_inside_the_boxes_and_matches_the_task(per_node_cfg):
    """The per-node formulation's straight-line cold start (the default's: tests/test_formulation.py)."""
    cfg = per_node_cfg
    L = Layout(cfg.nlp.horizon)
    for task in sample_tasks(5, 7, cfg):
        w0 = cold_start(task, cfg, L).w0
        lo, hi = variable_bounds(task, cfg, L)
        assert np.all(w0 >= lo) and np.all(w0 <= hi)
        f = L.unpack(w0)
        np.testing.assert_array_equal(f["x_uav"][0], task[4:16])
        np.testing.assert_array_equal(f["x_ugv"][-1], task[16:20])
        assert f["kappa"][20] == 1 and f["kappa"][21] == 0 and f["eps"][20] == 1
        np.testing.assert_allclose(f["u_uav"], cfg.uav.hover_thrust)
        T0 = max(np.linalg.norm(task[20:23] - task[4:7]), np.linalg.norm(task[16:18] - task[0:2])) / 0.5
        np.testing.assert_allclose(f["dt"].sum(), np.clip(T0, 0.8, 20.0))
