import jax.numpy as jnp
import numpy as np
import pytest

from jaxho import dynamics as d
from jaxho import reference as ref


def _state(**kw):
    x = np.zeros(12)
    for name, val in kw.items():
        sl = {"p": slice(0, 3), "xi": slice(3, 6), "v": slice(6, 9), "w": slice(9, 12)}[name]
        x[sl] = val
    return jnp.asarray(x)


@pytest.mark.parametrize("psi", [0.0, 0.7, -2.5])
def test_hover_thrust_gives_zero_acceleration(cfg, psi):
    u = jnp.full(4, cfg.uav.hover_thrust)
    xdot = d.uav_ode(_state(p=[1.0, 2.0, 3.0], xi=[0.0, 0.0, psi]), u, cfg.uav)
    np.testing.assert_allclose(xdot, np.zeros(12), atol=1e-12)


def test_free_fall_and_rk2_exact_for_constant_acceleration(cfg):
    x0 = _state(p=[0.0, 0.0, 3.0], v=[0.5, -0.2, 0.1])
    xdot = d.uav_ode(x0, jnp.zeros(4), cfg.uav)
    np.testing.assert_allclose(xdot[6:9], [0.0, 0.0, -cfg.uav.g], atol=1e-12)
    dt = 0.3
    x1 = d.uav_step(cfg.uav)(x0, jnp.zeros(4), dt)
    p_exact = np.array([0.0, 0.0, 3.0]) + np.array([0.5, -0.2, 0.1]) * dt - np.array([0, 0, cfg.uav.g]) * dt**2 / 2
    np.testing.assert_allclose(x1[0:3], p_exact, atol=1e-12)  # midpoint rule is exact for quadratics


def test_pure_yaw_torque_spins_only_yaw(cfg):
    a = 0.5
    u = jnp.asarray(cfg.uav.hover_thrust + np.array([a, a, -a, -a]))
    xdot = d.uav_ode(_state(), u, cfg.uav)
    expected = np.zeros(12)
    expected[11] = cfg.uav.c_tau * 4 * a / cfg.uav.inertia[2]
    np.testing.assert_allclose(xdot, expected, atol=1e-12)
    # a roll-only differential spins only roll
    u = jnp.asarray(cfg.uav.hover_thrust + np.array([-a, a, a, -a]))
    wdot = d.uav_ode(_state(), u, cfg.uav)[9:12]
    np.testing.assert_allclose(wdot, [4 * a * cfg.uav.arm / cfg.uav.inertia[0], 0, 0], atol=1e-12)


def test_euler_rate_map_matches_finite_differences_of_R():
    rng = np.random.default_rng(0)
    h = 1e-6
    for _ in range(5):
        xi = rng.uniform(-0.7, 0.7, 3)
        w = rng.normal(size=3)
        T = np.asarray(d.euler_rate_matrix(jnp.asarray(xi)))
        xi_dot = T @ w
        Rp = np.asarray(d.rotation(jnp.asarray(xi + h * xi_dot)))
        Rm = np.asarray(d.rotation(jnp.asarray(xi - h * xi_dot)))
        R_dot = (Rp - Rm) / (2 * h)
        R = np.asarray(d.rotation(jnp.asarray(xi)))
        skew = np.array([[0, -w[2], w[1]], [w[2], 0, -w[0]], [-w[1], w[0], 0]])
        np.testing.assert_allclose(R_dot, R @ skew, atol=1e-8)  # R' = R [w]x for body rates
        np.testing.assert_allclose(R.T @ R, np.eye(3), atol=1e-12)


def test_rk2_global_error_shrinks_fourfold_when_dt_halves(cfg):
    rng = np.random.default_rng(1)
    x0 = _state(p=[1, 1, 2], xi=[0.1, -0.1, 0.3], v=[0.5, 0.2, 0.0], w=[0.3, -0.2, 0.4])
    u = cfg.uav.hover_thrust + rng.uniform(-0.3, 0.3, 4)
    step, T = d.uav_step(cfg.uav), 1.0

    def integrate(n):
        us = jnp.tile(jnp.asarray(u), (n, 1))
        return np.asarray(d.rollout(step, x0, us, jnp.full(n, T / n))[-1])

    exact = integrate(4096)
    errs = [np.linalg.norm(integrate(n) - exact) for n in (20, 40, 80)]
    for coarse, fine in zip(errs, errs[1:]):
        assert 3.5 < coarse / fine < 4.5


def test_dynamics_agree_with_independent_reference(cfg):
    rng = np.random.default_rng(2)
    for _ in range(10):
        x = rng.uniform(cfg.uav.state_min, cfg.uav.state_max)
        u = rng.uniform(0, cfg.uav.thrust_max, 4)
        dt = rng.uniform(0.02, 0.5)
        np.testing.assert_allclose(d.uav_ode(x, u, cfg.uav), ref.uav_ode_np(x, u, cfg), rtol=1e-13, atol=1e-12)
        np.testing.assert_allclose(d.uav_step(cfg.uav)(x, u, dt), ref.uav_rk2_np(x, u, dt, cfg), rtol=1e-13, atol=1e-12)
        xg = rng.uniform(cfg.ugv.state_min, cfg.ugv.state_max)
        ug = np.array([rng.uniform(0, 25), rng.uniform(-6, 6)])
        np.testing.assert_allclose(d.ugv_step(cfg.ugv)(xg, ug, dt), ref.ugv_rk2_np(xg, ug, dt, cfg), atol=1e-12)


def test_batch_rollout_and_defects(cfg):
    rng = np.random.default_rng(3)
    B, K = 7, 40
    step = d.uav_step(cfg.uav)
    x0 = jnp.asarray(np.tile(np.r_[1.0, 1.0, 2.0, np.zeros(9)], (B, 1)))
    us = jnp.asarray(cfg.uav.hover_thrust + rng.uniform(-0.2, 0.2, (B, K, 4)))
    dts = jnp.asarray(rng.uniform(0.02, 0.1, (B, K)))
    xs = d.batch_rollout(step)(x0, us, dts)
    assert xs.shape == (B, K + 1, 12)
    # a rollout has zero defects; the loop version agrees
    np.testing.assert_allclose(d.batch_defects(step)(xs, us, dts), 0.0, atol=1e-12)
    x = np.asarray(x0[3])
    for k in range(K):
        x = ref.uav_rk2_np(x, us[3, k], dts[3, k], cfg)
    np.testing.assert_allclose(xs[3, -1], x, atol=1e-10)
    # perturbing one state shows up as that step's defect
    bad = xs.at[2, 10, 0].add(1e-3)
    dd = np.asarray(d.batch_defects(step)(bad, us, dts))
    assert abs(dd[2, 9, 0] - 1e-3) < 1e-12 and np.abs(dd[2, :9]).max() < 1e-12
