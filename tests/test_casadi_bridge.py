import casadi as ca
import jax
import jax.numpy as jnp
import numpy as np
import pytest

from jaxho import dynamics as d
from jaxho.casadi_bridge import JaxCallback, UnsupportedPrimitiveError, to_casadi


def _eval(F, *args):
    out = F(*args)
    return np.asarray(out if not isinstance(out, (list, tuple)) else out[0]).squeeze()


@pytest.mark.parametrize("substeps", [1, 2])
@pytest.mark.parametrize("robot", ["uav", "ugv"])
def test_translated_step_equals_jax_with_equal_jacobians(cfg, robot, substeps):
    step = d.uav_step(cfg.uav, substeps) if robot == "uav" else d.ugv_step(cfg.ugv, substeps)
    nx, nu = (12, 4) if robot == "uav" else (4, 2)
    F = to_casadi(step, [np.zeros(nx), np.zeros(nu), 0.0], robot)
    x, u, dt = ca.SX.sym("x", nx), ca.SX.sym("u", nu), ca.SX.sym("dt")
    z = ca.vertcat(x, u, dt)
    Jf = ca.Function("J", [x, u, dt], [ca.jacobian(F(x, u, dt), z)])
    jac_jax = jax.jit(jax.jacfwd(lambda zz: step(zz[:nx], zz[nx:nx + nu], zz[-1])))
    rng = np.random.default_rng(0)
    for _ in range(20):
        xv = rng.uniform(-1, 1, nx)
        uv = rng.uniform(0, 8, nu)
        dtv = rng.uniform(0.02, 0.5)
        np.testing.assert_allclose(_eval(F, xv, uv, dtv), step(xv, uv, dtv), rtol=1e-12, atol=1e-12)
        np.testing.assert_allclose(np.asarray(Jf(xv, uv, dtv)), jac_jax(np.r_[xv, uv, dtv]), rtol=1e-12, atol=1e-12)


def test_translation_covers_nested_jit_movement_and_select():
    @jax.jit
    def inner(a, b):
        return jnp.tanh(a) * b**3 + jnp.maximum(a, b)

    def f(x, M):
        y = inner(x[:3], x[1:4])
        z = jnp.where(x[0] > x[1], jnp.exp(x[2]), jnp.sqrt(x[3] ** 2 + 1.0))
        g = x[jnp.array([3, 0, 2])]  # gather
        v = M @ x  # dot_general
        w = jnp.pad(x[::2], (1, 2), constant_values=0.5)  # pad + strided slice
        s = jnp.sum(jnp.outer(x, x).T.reshape(-1)[::5])
        return jnp.concatenate([y, z[None], g, v, w, s[None], jnp.atleast_1d(jnp.linalg.norm(x)),
                                jnp.clip(x, -0.5, 0.5), jnp.arctan2(x[:2], x[2:4])])

    F = to_casadi(f, [np.zeros(5), np.zeros((4, 5))], "f")
    rng = np.random.default_rng(1)
    for _ in range(10):
        x, M = rng.normal(size=5), rng.normal(size=(4, 5))
        np.testing.assert_allclose(_eval(F, x, M), f(x, M), rtol=1e-12, atol=1e-12)


def test_unsupported_primitive_is_named():
    with pytest.raises(UnsupportedPrimitiveError, match="cumsum"):
        to_casadi(lambda x: jnp.cumsum(x), [np.zeros(3)])

    def loop(x):
        return jax.lax.while_loop(lambda c: c[0] < 3.0, lambda c: c + 1.0, x)

    with pytest.raises(UnsupportedPrimitiveError, match="while"):
        to_casadi(loop, [np.zeros(2)])


@pytest.mark.slow
def test_callback_matches_translation_in_values_jacobians_and_hessians(cfg):
    K = 4
    step = d.uav_step(cfg.uav)
    cb = JaxCallback("cb", lambda x, u, dt: (step(x, u, dt[0]),), [12, 4, 1], [12], K)
    F = to_casadi(step, [np.zeros(12), np.zeros(4), 0.0], "uav").map(K)
    X, U, T = ca.MX.sym("X", 12, K), ca.MX.sym("U", 4, K), ca.MX.sym("T", 1, K)
    lam = ca.MX.sym("lam", 12 * K)
    z = ca.vertcat(ca.vec(X), ca.vec(U), ca.vec(T))
    outs = []
    for Y in (cb(X, U, T), F(X, U, T)):
        L = ca.dot(lam, ca.vec(Y))
        outs.append(ca.Function("f", [X, U, T, lam], [Y, ca.jacobian(ca.vec(Y), z), ca.hessian(L, z)[0]]))
    rng = np.random.default_rng(2)
    args = (rng.uniform(-0.5, 0.5, (12, K)), rng.uniform(0, 8, (4, K)), rng.uniform(0.02, 0.5, (1, K)), rng.normal(size=12 * K))
    a, b = outs[0](*args), outs[1](*args)
    for va, vb in zip(a, b):
        np.testing.assert_allclose(np.asarray(va.full()), np.asarray(vb.full()), rtol=1e-11, atol=1e-11)
    # the declared block sparsity is what CasADi uses: 12x17 dense blocks per stage, nothing across
    assert a[1].nnz() == K * 12 * 17
