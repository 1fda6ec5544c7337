import numpy as np
import pytest

from jaxho.config import per_robot_weights
from jaxho.surrogate.fuse import fuse_positions, increments


def _random(n=3, N=6, d=2, seed=0):
    rng = np.random.default_rng(seed)
    return rng.normal(size=(n, N + 1, d)), rng.normal(size=(n, N + 1, d)), rng.uniform(0.02, 0.5, (n, N))


def test_a_path_that_its_velocities_explain_is_a_fixed_point():
    _, v, dt = _random(N=8, d=3)
    p0 = np.random.default_rng(1).normal(size=(3, 1, 3))
    p = np.concatenate([p0, p0 + np.cumsum(increments(v, dt), axis=1)], axis=1)
    for lam in (0.5, 20.0, 1e4):
        np.testing.assert_allclose(fuse_positions(p, v, dt, lam), p, atol=1e-9)


def test_fusion_is_the_least_squares_solution_and_holds_the_ends():
    p, v, dt = _random()
    lam = 7.0
    q = fuse_positions(p, v, dt, lam)
    np.testing.assert_array_equal(q[:, 0], p[:, 0])
    np.testing.assert_array_equal(q[:, -1], p[:, -1])
    inc = increments(v, dt)
    N = dt.shape[1]
    for i in range(len(p)):  # the stacked system, one coordinate at a time, by a general solver
        for c in range(p.shape[-1]):
            rows, rhs = [], []
            for k in range(1, N):  # |q_k - p_k|
                r = np.zeros(N - 1)
                r[k - 1] = 1.0
                rows.append(r)
                rhs.append(p[i, k, c])
            for k in range(N):  # sqrt(lam) |q_{k+1} - q_k - inc_k|, the held ends moved to the right
                r, b = np.zeros(N - 1), inc[i, k, c]
                if k + 1 < N:
                    r[k] += 1.0
                else:
                    b -= p[i, N, c]
                if k > 0:
                    r[k - 1] -= 1.0
                else:
                    b += p[i, 0, c]
                rows.append(np.sqrt(lam) * r)
                rhs.append(np.sqrt(lam) * b)
            want = np.linalg.lstsq(np.array(rows), np.array(rhs), rcond=None)[0]
            np.testing.assert_allclose(q[i, 1:N, c], want, atol=1e-10)


def test_the_limits_zero_and_large_weight():
    p, v, dt = _random()
    np.testing.assert_array_equal(fuse_positions(p, v, dt, 0.0), p)
    q = fuse_positions(p, v, dt, 1e9)
    drift = np.diff(q, axis=1) - increments(v, dt)  # the integrated path's misfit, shared equally by the steps
    np.testing.assert_allclose(drift, drift[:, :1].repeat(drift.shape[1], axis=1), atol=1e-6)


def test_bad_input_is_refused():
    p, v, dt = _random()
    with pytest.raises(ValueError, match="need p, v"):
        fuse_positions(p, v[:, :-1], dt, 1.0)
    with pytest.raises(ValueError, match="need p, v"):
        fuse_positions(p, v, dt[:, :-1], 1.0)
    with pytest.raises(ValueError, match="lam = -1"):
        fuse_positions(p, v, dt, -1.0)
    assert per_robot_weights(3) == (("uav", 3.0), ("ugv", 3.0))
    assert per_robot_weights({"ugv": 1, "uav": 2.5}) == (("uav", 2.5), ("ugv", 1.0))
    assert per_robot_weights((("uav", 2.5), ("ugv", 1.0))) == (("uav", 2.5), ("ugv", 1.0))  # the stored form
    for bad, match in (({"uav": 1}, "must name each"), (-2, "uav's weight"), ({"uav": 1, "ugv": float("nan")}, "ugv's weight"),
                       (True, "uav's weight"), ("20", "uav's weight")):
        with pytest.raises(ValueError, match=match):
            per_robot_weights(bad)
