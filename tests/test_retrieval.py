"""Nearest-mission retrieval, the primal-dual warm start and the out-of-distribution task set."""

import numpy as np
import pytest

from jaxho.data import load
from jaxho.retrieval import NearestMission
from jaxho.tasks import in_distribution, sample_ood_tasks, sample_tasks


@pytest.fixture(scope="module")
def bank(small_store):
    return NearestMission.from_store(small_store, split="all")


def test_query_agrees_with_brute_force_and_finds_stored_tasks(bank, cfg):
    from jaxho.surrogate.features import tasks_to_relative

    q = sample_tasks(50, 99, cfg)
    best, dist = bank.query(q)
    d = np.linalg.norm(tasks_to_relative(q)[:, None] - tasks_to_relative(bank.tasks)[None], axis=-1)
    assert np.array_equal(best, d.argmin(1))
    assert dist == pytest.approx(d.min(1), abs=1e-9)
    best, dist = bank.query(bank.tasks)
    assert np.array_equal(best, np.arange(len(bank))) and np.all(dist < 1e-9)


def test_prediction_is_the_neighbour_moved_to_the_new_anchor(bank, small_store, cfg):
    ds = load(small_store)
    i = int(bank.indices[3])
    task = ds.tasks[i].copy()
    shift = np.array([0.7, -0.4])
    for s in (slice(0, 2), slice(4, 6), slice(16, 18), slice(20, 22)):  # every x, y of both robots
        task[s] += shift
    pred = bank.predict(task)
    assert bank.query(task)[1][0] < 1e-9  # the same task in the relative frame
    np.testing.assert_allclose(pred.x_uav[0, :, :2], ds.x_uav[i, :, :2] + shift, atol=1e-12)
    np.testing.assert_allclose(pred.x_uav[0, :, 2:], ds.x_uav[i, :, 2:], atol=1e-12)
    np.testing.assert_allclose(pred.x_ugv[0, :, :2], ds.x_ugv[i, :, :2] + shift, atol=1e-12)
    np.testing.assert_allclose(pred.dt[0], ds.dt[i], atol=1e-12)
    np.testing.assert_array_equal(pred.lam_x[0], ds.lam_x[i])
    assert bank.primal_only().predict(task).lam_x is None and bank.lam_x is not None


def test_a_bank_starts_primal_dual_with_its_multipliers_and_primal_without(bank, small_store, cfg, planner):
    """The default's store: its missions' multipliers carried to the solve, under the dual preset unless told (the
    per-node mesh's restart stays at its optimum, the next test; the default's does not: from this mission, 52
    iterations cold, dual5 takes 87 and ends 1.6e-4 cheaper 4 cm away, its optimum on a flat valley)."""
    ds = load(small_store)
    i = int(bank.indices[0])
    warm = planner.solve(ds.tasks[i], init=bank, preset="dual5")
    assert warm.init_source == "nearest" and warm.info["preset"] == "dual5"
    assert warm.success and warm.cost["total"] <= ds.cost[i].sum() * (1 + 1e-6)
    default = planner.solve(ds.tasks[i], init=bank)
    assert default.success and default.info["preset"] == cfg.warm.dual_preset
    primal = planner.solve(ds.tasks[i], init=bank.primal_only())
    assert primal.success and primal.info["preset"] == cfg.warm.preset
    with pytest.raises(KeyError, match="nonesuch"):
        planner.solve(ds.tasks[i], init=bank, preset="nonesuch")


def test_primal_dual_warm_start_from_the_optimum_stays_there(per_node_small_store, per_node_planner):
    """On the per-node mesh (a store of its own: small_store's first tasks, seed 11), whose restarts from an
    optimum stay there (measured: 28 of the cold 233 iterations, the cost within 5e-9)."""
    ds = load(per_node_small_store)
    bank = NearestMission.from_store(per_node_small_store, split="all")
    i = int(bank.indices[0])
    # its own optimum with its own multipliers, and options that trust them: a few iterations, same cost
    warm = per_node_planner.solve(ds.tasks[i], init=bank, preset="dual5")
    assert warm.init_source == "nearest" and warm.info["preset"] == "dual5"
    assert warm.success and warm.iterations < ds.iterations[i] / 3
    assert warm.cost["total"] == pytest.approx(ds.cost[i].sum(), rel=1e-4)


def test_bad_banks_and_queries_are_refused(bank, cfg, small_store):
    with pytest.raises(ValueError, match="x_uav"):
        NearestMission(bank.tasks, bank.Y[:, :, :12], bank.Y[:, :, :4], bank.Y[..., 16], None, None, cfg)
    with pytest.raises(ValueError, match="split"):
        NearestMission.from_store(small_store, split="nonesuch")
    bad = bank.tasks[:1].copy()
    bad[0, 5] = np.nan
    with pytest.raises(ValueError, match="finite"):
        bank.query(bad)


def test_ood_tasks_lie_outside_the_training_box_and_inside_the_wide_one(cfg):
    t = sample_ood_tasks(200, 5, cfg)
    assert t.shape == (200, 32) and not in_distribution(t, cfg).any()
    assert in_distribution(sample_tasks(50, 5, cfg), cfg).all()
    lo, hi = cfg.benchmark.ood_xy
    xy = t[:, [0, 1, 4, 5, 16, 17, 20, 21]]
    assert xy.min() >= lo and xy.max() <= hi and xy.min() < 0 and xy.max() > 4
    np.testing.assert_array_equal(t, sample_ood_tasks(200, 5, cfg))


def test_with_multipliers_puts_the_neighbours_duals_on_another_prediction(bank, cfg):
    from jaxho.retrieval import WithMultipliers

    tasks = sample_tasks(3, 21, cfg)
    both = WithMultipliers(bank.primal_only(), bank)
    pred = both.predict(tasks)
    best, _ = bank.query(tasks)
    np.testing.assert_array_equal(pred.lam_x, bank.lam_x[best])
    np.testing.assert_array_equal(pred.lam_g, bank.lam_g[best])
    assert pred.x_uav.shape == (3, 41, 12) and both.source == "nearest+duals"
    with pytest.raises(ValueError, match="multipliers"):
        WithMultipliers(bank, bank.primal_only())
