"""Shared by the NLP tests: random points of an NLP's variable box, and the check that a translated NLP equals a
hand-written one of jaxho.reference (rows, cost and bounds, to round-off)."""

from __future__ import annotations

import numpy as np

from jaxho.formulation import variable_bounds
from jaxho.tasks import sample_tasks


def random_points(cfg, layout, n, seed):
    """``n`` points drawn uniformly in the variable box of task 0 of ``seed`` (clipped to +-3)."""
    rng = np.random.default_rng(seed)
    lo, hi = variable_bounds(sample_tasks(1, seed, cfg)[0], cfg, layout)
    lo, hi = np.clip(lo, -3, 3), np.clip(hi, -3, 3)
    return [rng.uniform(lo, hi) for _ in range(n)]


def assert_equals_reference(nlp, hand, cfg):
    """``nlp`` (jaxho's) and ``hand`` (a jaxho.reference NLP) agree on 3 random points in cost and rows, and in
    their row and variable bounds exactly."""
    F = nlp.functions()
    p = sample_tasks(1, 0, cfg)[0]
    for w in random_points(cfg, nlp.layout, 3, 2):
        f, g = F(w, p)
        fr, gr = hand.fun(w)
        np.testing.assert_allclose(float(f), float(fr), rtol=1e-12)
        np.testing.assert_allclose(np.asarray(g).ravel(), np.asarray(gr).ravel(), rtol=1e-11, atol=1e-12)
    np.testing.assert_array_equal(nlp.lbg, hand.lbg)
    np.testing.assert_array_equal(nlp.ubg, hand.ubg)
    lo, hi = variable_bounds(p, cfg, nlp.layout)
    lr, hr = hand.bounds(p)
    np.testing.assert_array_equal(lo, lr)
    np.testing.assert_array_equal(hi, hr)
