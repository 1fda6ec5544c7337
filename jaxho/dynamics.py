"""The robots' dynamics and their discretisation, written once in ``jax.numpy``.

Pure functions ``f(x, u, params) -> x_dot``; the RK2 integrator (with ``nlp.substeps`` sub-steps per
interval, :func:`discrete_steps`) wraps any of them; rollouts are
``lax.scan`` over steps and ``vmap`` over trajectories. The NLP reaches these same functions through
:mod:`jaxho.casadi_bridge`.

UAV state ``[p (3), xi = (phi, theta, psi) (3), v (3), w_B (3)]``, input ``[f1, f2, f3, f4]`` (N).
UGV state ``[x, y, vx, vy]``, input ``[f_ugv, zeta]``.
"""

from __future__ import annotations

import numbers
from collections.abc import Callable

import jax
import jax.numpy as jnp

from .config import Config, UAVParams, UGVParams

Array = jax.Array
ODE = Callable[[Array, Array], Array]


def rotation(xi: Array) -> Array:
    """``R = Rz(psi) Ry(theta) Rx(phi)``, body to inertial, ``(3,) -> (3, 3)``."""
    phi, theta, psi = xi[0], xi[1], xi[2]
    cf, sf = jnp.cos(phi), jnp.sin(phi)
    ct, st = jnp.cos(theta), jnp.sin(theta)
    cp, sp = jnp.cos(psi), jnp.sin(psi)
    return jnp.array(
        [
            [cp * ct, cp * st * sf - sp * cf, cp * st * cf + sp * sf],
            [sp * ct, sp * st * sf + cp * cf, sp * st * cf - cp * sf],
            [-st, ct * sf, ct * cf],
        ]
    )


def euler_rate_matrix(xi: Array) -> Array:
    """``T(xi)`` with ``xi' = T(xi) w_B`` for ZYX Euler angles, ``(3,) -> (3, 3)``."""
    phi, theta = xi[0], xi[1]
    cf, sf = jnp.cos(phi), jnp.sin(phi)
    ct, tt = jnp.cos(theta), jnp.tan(theta)
    zero, one = jnp.zeros_like(phi), jnp.ones_like(phi)
    return jnp.array(
        [
            [one, sf * tt, cf * tt],
            [zero, cf, -sf],
            [zero, sf / ct, cf / ct],
        ]
    )


def rotor_torque(u: Array, p: UAVParams) -> Array:
    """Body torque of the X layout (1 front-right, 2 rear-left, 3 front-left, 4 rear-right)."""
    f1, f2, f3, f4 = u[0], u[1], u[2], u[3]
    return jnp.array(
        [
            p.arm * (-f1 + f2 + f3 - f4),
            p.arm * (-f1 + f2 - f3 + f4),
            p.c_tau * (f1 + f2 - f3 - f4),
        ]
    )


def uav_ode(x: Array, u: Array, p: UAVParams) -> Array:
    """Quadrotor ODE ``x' = f(x, u)``, ``(12,), (4,) -> (12,)``.

    ``p' = v``, ``xi' = T(xi) w``, ``v' = R(xi) [0, 0, sum f] / m - [0, 0, g]``,
    ``w' = J^-1 (tau - w x J w)``.
    """
    xi, v, w = x[3:6], x[6:9], x[9:12]
    J = jnp.array(p.inertia)
    thrust = u[0] + u[1] + u[2] + u[3]
    acc = rotation(xi)[:, 2] * (thrust / p.mass) - jnp.array([0.0, 0.0, p.g])
    wdot = (rotor_torque(u, p) - jnp.cross(w, J * w)) / J
    return jnp.concatenate([v, euler_rate_matrix(xi) @ w, acc, wdot])


def ugv_ode(x: Array, u: Array, p: UGVParams) -> Array:
    """Omnidirectional platform ODE, ``(4,), (2,) -> (4,)``."""
    f, zeta = u[0], u[1]
    return jnp.stack([x[2], x[3], f * jnp.cos(zeta) / p.mass, f * jnp.sin(zeta) / p.mass])


def _count(substeps) -> int:
    """A number of sub-steps: an integer >= 1 (``ValueError`` otherwise)."""
    if isinstance(substeps, bool) or not isinstance(substeps, numbers.Integral) or substeps < 1:
        raise ValueError(f"substeps must be an integer >= 1, got {substeps!r}")
    return int(substeps)


def rk2(ode: ODE, substeps: int = 1) -> Callable[[Array, Array, Array], Array]:
    """Explicit midpoint rule with zero-order-hold input, ``s = substeps`` sub-steps of ``h = dt / s``.

    One sub-step is ``x + h f(x + h/2 f(x, u), u)``; the step is that map applied ``s`` times with the
    same ``u`` (docs/formulation.md §1): ``x_{k+1} = RK2^s(x_k, u_k, dt_k / s)``. ``s = 1`` is the paper's
    formulation. The loop is unrolled, so the step translates to CasADi like any other expression.
    """
    substeps = _count(substeps)

    def step(x: Array, u: Array, dt: Array) -> Array:
        h = dt if substeps == 1 else dt / substeps
        for _ in range(substeps):
            x = x + h * ode(x + 0.5 * h * ode(x, u), u)
        return x

    return step


def rk4(ode: ODE, substeps: int) -> Callable[[Array, Array, Array], Array]:
    """Classical RK4 with zero-order-hold input, ``s = substeps`` sub-steps of ``h = dt / s``:
    ``(x (nx,), u (nu,), dt ()) -> x (nx,)``. A fine integration of the continuous ODE (a ``fori_loop``,
    for JAX only: the plan-fidelity check of docs/formulation.md §6, not the NLP)."""
    substeps = _count(substeps)

    def step(x: Array, u: Array, dt: Array) -> Array:
        h = dt / substeps

        def body(_, x):
            k1 = ode(x, u)
            k2 = ode(x + 0.5 * h * k1, u)
            k3 = ode(x + 0.5 * h * k2, u)
            k4 = ode(x + h * k3, u)
            return x + (h / 6.0) * (k1 + 2.0 * k2 + 2.0 * k3 + k4)

        return jax.lax.fori_loop(0, substeps, body, x)

    return step


def uav_step(p: UAVParams, substeps: int = 1) -> Callable[[Array, Array, Array], Array]:
    """RK2 step of the UAV with its parameters bound: ``(x (12), u (4), dt ()) -> x_next`` (``substeps``: see :func:`rk2`)."""
    return rk2(lambda x, u: uav_ode(x, u, p), substeps)


def ugv_step(p: UGVParams, substeps: int = 1) -> Callable[[Array, Array, Array], Array]:
    """RK2 step of the UGV with its parameters bound: ``(x (4), u (2), dt ()) -> x_next`` (``substeps``: see :func:`rk2`)."""
    return rk2(lambda x, u: ugv_ode(x, u, p), substeps)


def discrete_steps(cfg: Config) -> tuple[Callable[[Array, Array, Array], Array], Callable[[Array, Array, Array], Array]]:
    """The model's discrete steps ``(uav_step, ugv_step)`` with ``cfg.nlp.substeps`` RK2 sub-steps: the one
    definition of ``x_{k+1} = f_RK(x_k, u_k, dt_k)`` that the NLP, the rollouts, the guesses and the checks use."""
    s = cfg.nlp.substeps
    return uav_step(cfg.uav, s), ugv_step(cfg.ugv, s)


def rollout(step: Callable, x0: Array, us: Array, dts: Array) -> Array:
    """States ``(K+1, nx)`` from ``x0 (nx,)``, inputs ``(K, nu)`` and steps ``(K,)``."""

    def body(x, inp):
        u, dt = inp
        nxt = step(x, u, dt)
        return nxt, nxt

    _, xs = jax.lax.scan(body, x0, (us, dts))
    return jnp.concatenate([x0[None], xs], axis=0)


def defects(step: Callable, xs: Array, us: Array, dts: Array) -> Array:
    """One-step defects ``x_{k+1} - step(x_k, u_k, dt_k)``, ``(K, nx)``."""
    return xs[1:] - jax.vmap(step)(xs[:-1], us, dts)


def batch_rollout(step: Callable) -> Callable[[Array, Array, Array], Array]:
    """Jitted rollout of many trajectories at once: ``(B, nx), (B, K, nu), (B, K) -> (B, K+1, nx)``."""
    return jax.jit(jax.vmap(lambda x0, us, dts: rollout(step, x0, us, dts)))


def batch_defects(step: Callable) -> Callable[[Array, Array, Array], Array]:
    """Jitted one-step defects of many trajectories: ``(B, K+1, nx), (B, K, nu), (B, K) -> (B, K, nx)``."""
    return jax.jit(jax.vmap(lambda xs, us, dts: defects(step, xs, us, dts)))


# ----------------------------------------------------------------------------- inverse dynamics

def mixer(p: UAVParams) -> Array:
    """``[sum f, tau_x, tau_y, tau_z] = M f`` for the X layout."""
    a, c = p.arm, p.c_tau
    return jnp.array([[1.0, 1.0, 1.0, 1.0], [-a, a, a, -a], [-a, a, -a, a], [c, c, -c, -c]])


def uav_inputs_from_states(xs: Array, dts: Array, p: UAVParams) -> Array:
    """Rotor thrusts that move the UAV from ``x_k`` towards ``x_{k+1}``: ``(K+1, 12), (K,) -> (K, 4)``.

    Finite differences give the accelerations; the collective thrust is the required specific force
    along the body z axis at ``x_k``, the torques come from Euler's equation, and the mixer is inverted.
    Not clipped: the caller decides what to do with thrusts outside their box.
    """
    x, xn = xs[:-1], xs[1:]
    dt = dts[:, None]
    acc = (xn[:, 6:9] - x[:, 6:9]) / dt + jnp.array([0.0, 0.0, p.g])
    z_body = jax.vmap(lambda xi: rotation(xi)[:, 2])(x[:, 3:6])
    thrust = p.mass * jnp.sum(acc * z_body, axis=-1)
    J = jnp.array(p.inertia)
    w = x[:, 9:12]
    tau = J * (xn[:, 9:12] - w) / dt + jnp.cross(w, J * w)
    rhs = jnp.concatenate([thrust[:, None], tau], axis=1)
    return jnp.linalg.solve(mixer(p), rhs.T).T


def ugv_inputs_from_states(xs: Array, dts: Array, p: UGVParams) -> Array:
    """``[f_ugv, zeta]`` from finite-difference accelerations: ``(K+1, 4), (K,) -> (K, 2)``."""
    acc = (xs[1:, 2:4] - xs[:-1, 2:4]) / dts[:, None]
    f = p.mass * jnp.sqrt(jnp.sum(acc * acc, axis=-1) + 1e-300)
    return jnp.stack([f, jnp.arctan2(acc[:, 1], acc[:, 0])], axis=-1)


def refine_inputs(step: Callable, xs: Array, us: Array, dts: Array, iters: int = 4, damping: float = 1e-9) -> Array:
    """Gauss-Newton on ``min_u |step(x_k, u, dt_k) - x_{k+1}|^2`` per step, from ``us``: ``(K, nu)``.

    Turns the finite-difference inputs into the ones that best reproduce each RK2 step; on a
    trajectory that satisfies the dynamics it recovers the inputs exactly.
    """

    def one(x, xn, u, dt):
        def body(u, _):
            r = step(x, u, dt) - xn
            J = jax.jacfwd(lambda v: step(x, v, dt))(u)
            H = J.T @ J + damping * jnp.eye(u.shape[0])
            return u - jnp.linalg.solve(H, J.T @ r), None

        u, _ = jax.lax.scan(body, u, None, length=iters)
        return u

    return jax.vmap(one)(xs[:-1], xs[1:], us, dts)
