"""Dynamically consistent starts: a prediction projected onto the RK2 model, and multipliers that fit it
(docs/formulation.md §5.1).

A surrogate's trajectories do not obey the dynamics the NLP holds them to: its states, the inputs fitted to
them and its steps leave one-step defects of millimetres to centimetres. :func:`repair` moves them as little
as little as possible onto the model, with the task's start and goal held and, where the prediction misses it,
the handover row at its bound: Newton's method on the rows from the prediction, each step the least weighted move
onto the linearised rows,

    dz = argmin |dz|_W^2   s.t.   c(z) + J(z) dz = 0,

``c`` the RK2 gaps ``x_k+1 - f_RK(x_k, u_k, h_k)`` of both robots (the same :mod:`jaxho.dynamics` steps the
NLP is made of), the step length carried as a node state ``h_k`` (``h_k+1 = h_k`` within a phase) and the
handover distance at its node. Each iteration solves one linearised projection; its normal matrix
``J W^-1 J^T`` is block tridiagonal in the stages (a row block per stage: 16 gaps, the step's continuity, the
handover), so a block Cholesky sweep (``jax.lax.scan``) solves it in ``O(N)`` small factorisations. Inputs and steps that
leave their box are clipped and held there from the next iteration on. Everything is ``jax.numpy``, jitted once per
config and vectorised over a batch of tasks.

:func:`least_squares_duals` fits the rows' multipliers to a point (least squares on the Lagrangian's
stationarity over the variables strictly inside their bounds, the same block solve), and the bounds'
multipliers from what remains on the variables at a bound.
"""

from __future__ import annotations

from dataclasses import dataclass
from functools import lru_cache

import jax
import jax.numpy as jnp
import numpy as np

from .config import Config
from .dynamics import discrete_steps
from .handover import distance_sq
from .layout import NU_UAV, NU_UGV, NX_UAV, NX_UGV
from .tasks import SLICES

NX = NX_UAV + NX_UGV  # the robots' states at a node
NZ = NX + 1  # ... and the node's step length h_k
NU = NU_UAV + NU_UGV
ROWS = NX + 2  # a stage's row block: the gaps, the step's continuity, the handover (each masked where absent)


@dataclass(frozen=True)
class Repaired:
    """Trajectories on the RK2 model (per task of a batch: ``x_uav (B, N+1, 12)``, ``x_ugv (B, N+1, 4)``,
    ``u_uav (B, N, 4)``, ``u_ugv (B, N, 2)``, ``dt (B, N)``) and how far from it they still are:
    ``defect (B,)`` the largest one-step gap of either robot (m, m/s, rad), ``handover (B,)`` how far the
    handover distance is outside its bound (m^2, 0 inside), ``moved (B,)`` the UAV positions' RMS move from
    the prediction (m)."""

    x_uav: np.ndarray
    x_ugv: np.ndarray
    u_uav: np.ndarray
    u_ugv: np.ndarray
    dt: np.ndarray
    defect: np.ndarray
    handover: np.ndarray
    moved: np.ndarray


@dataclass(frozen=True)
class Structure:
    """What the projection needs to know of a formulation's mesh (its
    :meth:`~jaxho.formulation.Formulation.step_groups`): which nodes begin a new step length (``breaks``: node
    ``k + 1`` in it means ``h_k+1`` is free of ``h_k``) and the handover node (``None``: no handover row, e.g. the
    per-node mesh, whose handover variables are not projected)."""

    breaks: tuple[int, ...]
    handover_node: int | None


def _blocks_solve(D, E, b):
    """Solve ``M y = b`` for the symmetric positive definite block-tridiagonal ``M`` with diagonal blocks
    ``D (K, R, R)`` and super-diagonal blocks ``E (K-1, R, R)`` (``M[k, k+1] = E[k]``): a block Cholesky sweep."""

    R = D.shape[-1]
    zero = jnp.zeros((R, R), D.dtype)
    E_prev = jnp.concatenate([zero[None], E], axis=0)  # E_{k-1} for k = 0..K-1 (none before the first)

    def step(carry, inp):
        (S_prev, y_prev) = carry
        Dk, Ekm1, bk = inp
        # S_k = D_k - E_{k-1}^T S_{k-1}^-1 E_{k-1};  y~_k = b_k - E_{k-1}^T S_{k-1}^-1 y~_{k-1}
        X = jnp.linalg.solve(S_prev, jnp.concatenate([Ekm1, y_prev[:, None]], axis=1))
        Sk = Dk - Ekm1.T @ X[:, :R]
        yk = bk - Ekm1.T @ X[:, R]
        return (Sk, yk), (Sk, yk)

    eye = jnp.eye(R, dtype=D.dtype)
    _, (S, yt) = jax.lax.scan(step, (eye, jnp.zeros(R, D.dtype)), (D, E_prev, b))

    def back(y_next, inp):
        Sk, ytk, Ek = inp
        yk = jnp.linalg.solve(Sk, ytk - Ek @ y_next)
        return yk, yk

    E_next = jnp.concatenate([E, zero[None]], axis=0)  # E_k for k = 0..K-1 (none after the last)
    _, y = jax.lax.scan(back, jnp.zeros(R, D.dtype), (S, yt, E_next), reverse=True)
    return y


@lru_cache(maxsize=8)
def _programs(cfg: Config, st: Structure):
    """The jitted batch projection and dual fit for ``cfg`` and its mesh ``st`` (one per config and process)."""
    from .cost import cost_terms

    N, nlp = cfg.nlp.horizon, cfg.nlp
    fa, fg = discrete_steps(cfg)
    cont = np.array([0.0 if (k + 1) in st.breaks else 1.0 for k in range(N)])  # stage k carries h on to k+1
    hand = np.zeros(N)
    if st.handover_node is not None:
        hand[st.handover_node] = 1.0  # the handover row sits in the block of the stage that starts at its node
    lo_u = np.r_[np.full(NU_UAV, cfg.uav.thrust_min), cfg.ugv.force_min, cfg.ugv.zeta_min]
    hi_u = np.r_[np.full(NU_UAV, cfg.uav.thrust_max), cfg.ugv.force_max, cfg.ugv.zeta_max]
    lo_h, hi_h = nlp.dt_min, nlp.dt_max
    lift = nlp.handover_height

    def step(z, u):  # one stage's next node state from [x_uav, x_ugv, h] and [u_uav, u_ugv]
        h = z[NX]
        return jnp.concatenate([fa(z[:NX_UAV], u[:NU_UAV], h), fg(z[NX_UAV:NX], u[NU_UAV:], h)])

    def dist(z):
        return distance_sq(z[:NX_UAV], z[NX_UAV:NX], lift)

    def rows(Z, U, active):
        """Row blocks ``(N, ROWS)``: gaps, continuity, handover (its bound as an equality where ``active``)."""
        gaps = Z[1:, :NX] - jax.vmap(step)(Z[:-1], U)
        carry = (Z[1:, NX] - Z[:-1, NX]) * cont
        hrow = (jax.vmap(dist)(Z[:-1]) - nlp.nu_max) * hand * active
        return jnp.concatenate([gaps, carry[:, None], hrow[:, None]], axis=1)

    def jacobians(Z, U):
        """Per stage: the row block's Jacobians with respect to its node ``Z_k``, input ``U_k`` and next node ``Z_k+1``."""
        Ax, Au = jax.vmap(jax.jacfwd(step, argnums=(0, 1)))(Z[:-1], U)  # (N, 16, 17), (N, 16, 6)
        Jz = jnp.zeros((N, ROWS, NZ)).at[:, :NX, :].set(-Ax)
        Jz = Jz.at[:, NX, NX].set(-cont)
        Jz = Jz.at[:, NX + 1, :].set(jax.vmap(jax.grad(dist))(Z[:-1]) * hand[:, None])
        Ju = jnp.zeros((N, ROWS, NU)).at[:, :NX, :].set(-Au)
        Jn = jnp.zeros((N, ROWS, NZ)).at[:, :NX, :NX].set(jnp.broadcast_to(jnp.eye(NX), (N, NX, NX)))
        Jn = Jn.at[:, NX, NX].set(cont)
        return Jz, Ju, Jn

    def masked(Jz, Ju, Jn, active):
        """Rows that are absent (no continuity across a break, the handover elsewhere or inactive): zero rows."""
        m = jnp.concatenate([jnp.ones((N, NX)), cont[:, None], (hand * active)[:, None]], axis=1)
        return Jz * m[..., None], Ju * m[..., None], Jn * m[..., None], m

    def normal(Jz, Ju, Jn, m, wz, wu):
        """The blocks of ``J W^-1 J^T`` (``wz (N+1, 17)``, ``wu (N, 6)``: inverse weights, 0 = held), absent rows
        given a unit diagonal so the system stays definite."""
        D = (jnp.einsum("kiz,kz,kjz->kij", Jz, wz[:-1], Jz) + jnp.einsum("kiu,ku,kju->kij", Ju, wu, Ju)
             + jnp.einsum("kiz,kz,kjz->kij", Jn, wz[1:], Jn))
        D = D + jax.vmap(jnp.diag)(1.0 - m)
        E = jnp.einsum("kiz,kz,kjz->kij", Jn[:-1], wz[1:-1], Jz[1:])  # block k and k+1 share node k+1
        return D, E

    def apply_J(Jz, Ju, Jn, dZ, dU):
        return (jnp.einsum("kiz,kz->ki", Jz, dZ[:-1]) + jnp.einsum("kiu,ku->ki", Ju, dU)
                + jnp.einsum("kiz,kz->ki", Jn, dZ[1:]))

    def apply_JT(Jz, Ju, Jn, y):
        dZ = jnp.zeros((N + 1, NZ))
        dZ = dZ.at[:-1].add(jnp.einsum("kiz,ki->kz", Jz, y)).at[1:].add(jnp.einsum("kiz,ki->kz", Jn, y))
        return dZ, jnp.einsum("kiu,ki->ku", Ju, y)

    def project(Z0, U0, weights_z, weights_u, iterations):
        """One task: ``Z0 (N+1, 17)``, ``U0 (N, 6)`` (node 0 and N states held) -> the projected ``Z, U``."""
        held_z = jnp.zeros((N + 1, NZ)).at[0, :NX].set(1.0).at[N, :NX].set(1.0)
        active = (dist(Z0[st.handover_node if st.handover_node is not None else 0]) > nlp.nu_max).astype(Z0.dtype)

        def it(carry, _):
            Z, U, held_u, held_h = carry
            held = held_z.at[:, NX].set(held_h)
            wz = (1.0 - held) / weights_z
            wu = (1.0 - held_u) / weights_u
            Jz, Ju, Jn = jacobians(Z, U)
            Jz, Ju, Jn, m = masked(Jz, Ju, Jn, active)
            c = rows(Z, U, active) * m
            # the least weighted step onto the linearised rows, J dz = -c: dz = -W^-1 J^T (J W^-1 J^T)^-1 c (a
            # Newton step from where the iterate is; pulled back to the prediction each time, it would not converge)
            D, E = normal(Jz, Ju, Jn, m, wz, wu)
            y = _blocks_solve(D, E, c)
            gZ, gU = apply_JT(Jz, Ju, Jn, y)
            Z = Z - wz * gZ
            U = U - wu * gU
            out = (U < lo_u) | (U > hi_u)
            out_h = (Z[:, NX] < lo_h) | (Z[:, NX] > hi_h)
            U = jnp.clip(U, lo_u, hi_u)
            Z = Z.at[:, NX].set(jnp.clip(Z[:, NX], lo_h, hi_h))
            return (Z, U, jnp.maximum(held_u, out.astype(U.dtype)), jnp.maximum(held_h, out_h.astype(Z.dtype))), None

        start = (Z0, U0, jnp.zeros_like(U0), jnp.zeros(N + 1, Z0.dtype))
        (Z, U, _, _), _ = jax.lax.scan(it, start, None, length=iterations)
        r = rows(Z, U, jnp.ones(()))
        defect = jnp.max(jnp.abs(r[:, :NX]))
        hand_out = jnp.maximum(jnp.max(r[:, NX + 1]), 0.0) if st.handover_node is not None else jnp.zeros(())
        return Z, U, defect, hand_out

    def duals(Z, U, lbz, ubz, lbu, ubu):
        """One task's row multipliers ``(N, ROWS)`` by least squares on the Lagrangian's stationarity over the
        variables strictly inside their bounds, and the gradient of the Lagrangian left on every variable
        (``(N+1, 17)``, ``(N, 6)``: the bounds' multipliers where a variable is at a bound, with the sign of CasADi's
        ``lam_x``)."""
        kappa = jnp.asarray(np.arange(N + 1) <= (st.handover_node if st.handover_node is not None else N), Z.dtype)

        def f(Z):
            return jnp.sum(cost_terms(Z[:, :NX_UAV], kappa, Z[:-1, NX], nlp))

        gz = jax.grad(f)(Z)
        gu = jnp.zeros_like(U)
        tight = 1e-7
        free_z = ((Z > lbz + tight) & (Z < ubz - tight)).astype(Z.dtype)
        free_u = ((U > lbu + tight) & (U < ubu - tight)).astype(U.dtype)
        active = (dist(Z[st.handover_node]) > nlp.nu_max - 1e-6).astype(Z.dtype) if st.handover_node is not None else 0.0
        Jz, Ju, Jn = jacobians(Z, U)
        Jz, Ju, Jn, m = masked(Jz, Ju, Jn, jnp.asarray(active, Z.dtype))
        D, E = normal(Jz, Ju, Jn, m, free_z, free_u)
        D = D + 1e-9 * jnp.eye(ROWS)  # rows that the free variables do not reach (all at bounds): their least norm
        y = -_blocks_solve(D, E, apply_J(Jz, Ju, Jn, gz * free_z, gu * free_u))
        rz, ru = apply_JT(Jz, Ju, Jn, y)
        return y * m, gz + rz, gu + ru

    batch_project = jax.jit(jax.vmap(project, in_axes=(0, 0, None, None, None)), static_argnums=(4,))
    batch_duals = jax.jit(jax.vmap(duals))
    return batch_project, batch_duals


def _nodes(x_uav, x_ugv, dt) -> np.ndarray:
    """``(B, N+1, 17)``: both robots' states and the step length of each node (the last node repeats the last step)."""
    h = np.concatenate([dt, dt[:, -1:]], axis=1)
    return np.concatenate([x_uav, x_ugv, h[..., None]], axis=-1)


def weights(cfg: Config) -> tuple[np.ndarray, np.ndarray]:
    """The projection's weights per node variable ``(17,)`` and input ``(6,)`` (``[warm] repair_weights``):
    how dear a move of each is relative to a metre of position."""
    w = dict(cfg.warm.repair_weights)
    wz = np.r_[np.full(3, w["position"]), np.full(3, w["attitude"]), np.full(3, w["velocity"]), np.full(3, w["rate"]),
               np.full(2, w["position"]), np.full(2, w["velocity"]), w["step"]]
    wu = np.r_[np.full(NU_UAV, w["thrust"]), w["force"], w["heading"]]
    return wz, wu


def repair(tasks, x_uav, x_ugv, dt, u_uav, u_ugv, cfg: Config, structure: Structure, iterations: int | None = None) -> Repaired:
    """Project a batch of trajectories onto the RK2 model (the module's docstring) of the mesh ``structure`` (the
    formulation's, e.g. ``Structure(*jaxho.formulation.formulation(cfg).step_groups())``): ``tasks (B, 32)``, states
    ``(B, N+1, 12)``, ``(B, N+1, 4)``, steps ``(B, N)`` and inputs ``(B, N, 4)``, ``(B, N, 2)`` (e.g. the
    inputs :func:`jaxho.guess.fit_inputs` gives); the task's start and goal states are put at nodes 0 and ``N``
    and held. ``iterations`` (default ``[warm] repair_iterations``) Gauss-Newton steps."""
    tasks = np.atleast_2d(np.asarray(tasks, dtype=np.float64))
    xa, xg = np.array(x_uav, dtype=np.float64), np.array(x_ugv, dtype=np.float64)
    dt = np.asarray(dt, dtype=np.float64)
    B, N = xa.shape[0], cfg.nlp.horizon
    if xa.shape != (B, N + 1, NX_UAV) or xg.shape != (B, N + 1, NX_UGV) or dt.shape != (B, N) or len(tasks) != B:
        raise ValueError(f"repair needs ({B}, 32) tasks, states ({B}, {N + 1}, 12) and ({B}, {N + 1}, 4), steps ({B}, {N}); "
                         f"got {tasks.shape}, {xa.shape}, {xg.shape}, {dt.shape}")
    xa[:, 0], xa[:, N] = tasks[:, SLICES["uav_start"]], tasks[:, SLICES["uav_goal"]]
    xg[:, 0], xg[:, N] = tasks[:, SLICES["ugv_start"]], tasks[:, SLICES["ugv_goal"]]
    Z0 = _nodes(xa, xg, dt)
    U0 = np.concatenate([np.asarray(u_uav, dtype=np.float64), np.asarray(u_ugv, dtype=np.float64)], axis=-1)
    project, _ = _programs(cfg, structure)
    wz, wu = weights(cfg)
    its = cfg.warm.repair_iterations if iterations is None else int(iterations)
    Z, U, defect, hand = (np.asarray(a) for a in project(Z0, U0, wz, wu, its))
    moved = np.sqrt(np.mean(np.sum((Z[..., :3] - Z0[..., :3]) ** 2, axis=-1), axis=-1))
    return Repaired(Z[..., :NX_UAV], Z[..., NX_UAV:NX], U[..., :NU_UAV], U[..., NU_UAV:], Z[:, :-1, NX], defect, hand, moved)


def least_squares_duals(x_uav, x_ugv, dt, u_uav, u_ugv, lbw_nodes, ubw_nodes, lbw_inputs, ubw_inputs, cfg: Config,
                        structure: Structure):
    """Multipliers for a batch of points (:func:`_programs`' ``duals``): the row blocks' ``(B, N, 18)`` and the
    variables' ``(B, N+1, 17)``, ``(B, N, 6)`` (CasADi's ``lam_x``: nonzero only at a bound). The bounds are given
    per node variable and input like the points."""
    _, duals = _programs(cfg, structure)
    Z = _nodes(np.asarray(x_uav), np.asarray(x_ugv), np.asarray(dt))
    U = np.concatenate([np.asarray(u_uav), np.asarray(u_ugv)], axis=-1)
    y, rz, ru = (np.asarray(a) for a in duals(Z, U, lbw_nodes, ubw_nodes, lbw_inputs, ubw_inputs))
    tight = 1e-7
    at_z = (Z <= lbw_nodes + tight) | (Z >= ubw_nodes - tight)
    at_u = (U <= lbw_inputs + tight) | (U >= ubw_inputs - tight)
    return y, -rz * at_z, -ru * at_u
