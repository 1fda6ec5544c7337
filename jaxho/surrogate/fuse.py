"""Fusing a predicted path's positions with the increments its velocities and steps imply.

A network predicts positions ``p_k`` and velocities ``v_k`` at every node and the steps ``dt_k``
separately; the dynamics tie them (``p' = v``: ``p_{k+1} - p_k ≈ dt_k (v_k + v_{k+1}) / 2``).
Two estimates of one path, with errors that are far from identical, so their least-squares
compromise is better than either (``benchmarks/surrogate.py``):

    q = argmin  sum_{0<k<N} |q_k - p_k|²  +  lam  sum_{k<N} |q_{k+1} - q_k - dt_k (v_k + v_{k+1}) / 2|²

with ``q_0 = p_0`` (the start) and ``q_N = p_N`` (the goal) held. ``lam = 0`` returns ``p``; as
``lam`` grows, ``q`` tends to the integrated velocities with their drift shared equally by the
steps. The normal equations are tridiagonal, one system per path shared by the coordinates.
"""

from __future__ import annotations

import numpy as np


def increments(v: np.ndarray, dt: np.ndarray) -> np.ndarray:
    """``v (n, N+1, d)``, ``dt (n, N)`` -> the trapezoid position increments ``(n, N, d)``."""
    return dt[..., None] * 0.5 * (v[:, :-1] + v[:, 1:])


def fuse_positions(p: np.ndarray, v: np.ndarray, dt: np.ndarray, lam: float) -> np.ndarray:
    """Fused positions ``(n, N+1, d)`` of predicted positions ``p``, velocities ``v`` (same shape) and steps ``dt (n, N)``.

    Node 0 and node N keep ``p``'s values; ``lam`` (``>= 0``) weighs the kinematic term.
    """
    p, v, dt = (np.asarray(a, dtype=np.float64) for a in (p, v, dt))
    if p.ndim != 3 or v.shape != p.shape or dt.shape != (p.shape[0], p.shape[1] - 1):
        raise ValueError(f"fuse_positions: need p, v (n, N+1, d) and dt (n, N); got {p.shape}, {v.shape}, {dt.shape}")
    if not np.isfinite(lam) or lam < 0:
        raise ValueError(f"fuse_positions: lam = {lam!r} must be a finite number >= 0")
    n, N1, _ = p.shape
    N = N1 - 1
    if lam == 0 or N < 2:
        return p.copy()
    inc = increments(v, dt)
    # interior nodes k = 1..N-1: (1 + 2 lam) q_k - lam q_{k-1} - lam q_{k+1} = p_k + lam (inc_{k-1} - inc_k)
    b = p[:, 1:N] + lam * (inc[:, :-1] - inc[:, 1:])
    b[:, 0] += lam * p[:, 0]
    b[:, -1] += lam * p[:, N]
    m = N - 1
    A = np.diag(np.full(m, 1 + 2 * lam)) - lam * (np.eye(m, k=1) + np.eye(m, k=-1))
    q = np.linalg.solve(A, b.transpose(1, 0, 2).reshape(m, -1)).reshape(m, n, -1).transpose(1, 0, 2)
    return np.concatenate([p[:, :1], q, p[:, N:]], axis=1)
