"""The handover coupling: where the parcel changes hands and when progress may be made.

``d_k = |p_uav,k - (p_ugv,k, h)|^2`` is the squared distance from the UAV to the handover point at
height ``h`` above the UGV. Progress ``kappa_{k+1} = kappa_k - eps_k`` (from 1 to 0) is only allowed
where the robots meet, through the relaxed complementarity ``0 <= eps_k (d_k - nu_k) <= delta_c``
with ``0 <= nu_k <= nu_max``: ``eps_k > 0`` forces ``d_k <= nu_max + delta_c / eps_k``.
"""

from __future__ import annotations

import jax
import numpy as np

Array = jax.Array


def distance_sq(x_uav: Array, x_ugv: Array, height: float) -> Array:
    """Squared distance from the UAV to the UGV's handover point, ``(..., 12), (..., 4) -> (...)``."""
    dx = x_uav[..., 0] - x_ugv[..., 0]
    dy = x_uav[..., 1] - x_ugv[..., 1]
    dz = x_uav[..., 2] - height
    return dx * dx + dy * dy + dz * dz


def complementarity(x_uav: Array, x_ugv: Array, eps: Array, nu: Array, height: float) -> Array:
    """``eps_k (d_k - nu_k)``; the NLP keeps it in ``[0, delta_c]``."""
    return eps * (distance_sq(x_uav, x_ugv, height) - nu)


def progress_gap(kappa: Array, kappa_next: Array, eps: Array) -> Array:
    """``kappa_{k+1} - (kappa_k - eps_k)``; zero on a feasible trajectory."""
    return kappa_next - (kappa - eps)


def handover_index(eps) -> np.ndarray:
    """``g = argmax_k eps_k`` over the last axis."""
    return np.argmax(np.asarray(eps), axis=-1)
