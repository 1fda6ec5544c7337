"""The mission cost, three terms: mission time, time to the handover, state penalty (docs/formulation.md §2).

``nlp.cost_weighting = "nodes"`` (the paper's) sums over nodes::

    J = w1 sum_{k<N} dt_k + w2 sum_{k<=N} kappa_k + w3 sum_{k<=N} q_k,        q_k = x_uav,k^T Q x_uav,k

``"time"`` makes each term a quadrature over the mission's time (a node is weighted by the time it stands for)::

    J = w1 sum_{k<N} dt_k + w2 sum_{k<N} kappa_{k+1} dt_k + w3 sum_{k<N} dt_k (q_k + q_{k+1}) / 2

the time term is ``T`` either way; ``sum kappa_{k+1} dt_k`` is exactly the handover time ``t_g`` for a
``kappa`` that is 1 up to node ``g`` and 0 after, and the state term is the trapezoid of ``int x'Qx dt``.
One ``jax.numpy`` function serves the NLP (translated to CasADi) and every recomputation.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np

from .config import NLPConfig

Array = jax.Array
TERMS = ("time", "kappa", "state")
#: the [nlp] keys that define the objective: a model trained on optima of one objective is no start for another
OBJECTIVE_KEYS = ("w_time", "w_kappa", "w_state", "state_weight", "cost_weighting")


def objective(nlp: NLPConfig) -> dict[str, object]:
    """The objective's weights of ``nlp`` (:data:`OBJECTIVE_KEYS`), to compare two configs by."""
    return {k: getattr(nlp, k) for k in OBJECTIVE_KEYS}


#: reflection axis -> the UAV state entry whose weight breaks that mirror symmetry (its position about the world origin)
_MIRROR_ENTRY = {"x": 0, "y": 1}


def symmetric_axes(nlp: NLPConfig) -> tuple[str, ...]:
    """The mirror images (axis names of :data:`jaxho.surrogate.features.MIRRORS`) under which the
    objective of ``nlp`` is invariant: a reflection about the anchor's line keeps every squared term
    but that of the UAV's position along its axis, so an axis whose position weight is non-zero breaks it."""
    return tuple(a for a, i in _MIRROR_ENTRY.items() if nlp.w_state == 0 or nlp.state_weight[i] == 0)


def translation_invariant(nlp: NLPConfig) -> bool:
    """Whether the objective of ``nlp`` is unchanged when both robots are moved together in x-y: true
    unless the UAV's horizontal position is weighted (the paper's literal ``Q = I``). Where it is not,
    an optimum depends on the absolute anchor, which the surrogate then takes as an input."""
    return len(symmetric_axes(nlp)) == len(_MIRROR_ENTRY)


def cost_terms(x_uav: Array, kappa: Array, dt: Array, nlp: NLPConfig) -> Array:
    """Weighted terms ``[time, kappa, state]`` from ``x_uav (N+1, 12)``, ``kappa (N+1,)``, ``dt (N,)``, by
    ``nlp.cost_weighting`` (the module's docstring)."""
    q = jnp.sum(x_uav * x_uav * jnp.asarray(nlp.state_weight), axis=-1)  # (N+1,)
    if nlp.cost_weighting == "time":
        handover, state = jnp.sum(kappa[1:] * dt), jnp.sum(dt * (q[:-1] + q[1:])) / 2
    else:
        handover, state = jnp.sum(kappa), jnp.sum(q)
    return jnp.stack([nlp.w_time * jnp.sum(dt), nlp.w_kappa * handover, nlp.w_state * state])


def cost_dict(x_uav, kappa, dt, nlp: NLPConfig) -> dict[str, float]:
    """The terms by name plus ``total``, as floats."""
    vals = np.asarray(cost_terms(jnp.asarray(x_uav), jnp.asarray(kappa), jnp.asarray(dt), nlp), dtype=np.float64)
    out = {name: float(v) for name, v in zip(TERMS, vals)}
    out["total"] = float(vals.sum())
    return out
