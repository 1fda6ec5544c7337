"""The handover NLP (docs/formulation.md §2), built once as CasADi expressions of ``(w, p)``.

The dynamics, the handover coupling and the cost are the ``jax.numpy`` functions of
:mod:`jaxho.dynamics`, :mod:`jaxho.handover` and :mod:`jaxho.cost`, reaching CasADi through
:mod:`jaxho.casadi_bridge`: translated to SX by default (``backend="translate"``), or, for the
dynamics, as one :class:`~jaxho.casadi_bridge.JaxCallback` over all stages (``backend="callback"``,
an MX graph). The task ``p`` is the NLP parameter, so one built solver serves every task; its start
and goal states enter either as fixed bounds (``nlp.boundary = "bounds"``) or as equalities on ``p``.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any

import casadi as ca
import numpy as np

from . import cost, dynamics, handover
from .casadi_bridge import JaxCallback, to_casadi
from .config import Config
from .layout import NU_UAV, NU_UGV, NX_UAV, NX_UGV, Layout

BACKENDS = ("translate", "callback")


@dataclass
class NLP:
    """The symbolic problem and its task-independent constraint bounds."""

    layout: Layout
    cfg: Config
    backend: str
    w: Any
    p: Any
    f: Any
    g: Any
    lbg: np.ndarray
    ubg: np.ndarray
    keep: list = field(default_factory=list)  # CasADi callbacks must outlive the graph

    def problem(self) -> dict[str, Any]:
        return {"x": self.w, "p": self.p, "f": self.f, "g": self.g}

    def functions(self) -> ca.Function:
        """``(w, p) -> (f, g)`` as one CasADi function, for evaluation and tests."""
        return ca.Function("nlp", [self.w, self.p], [self.f, self.g], ["w", "p"], ["f", "g"])


def stage_functions(cfg: Config) -> dict[str, ca.Function]:
    """The translated JAX pieces: the RK2 steps (``nlp.substeps`` sub-steps, :func:`jaxho.dynamics.discrete_steps`),
    the handover distance, the complementarity and the cost, as SX functions."""
    N, h = cfg.nlp.horizon, cfg.nlp.handover_height
    zx_uav, zx_ugv = np.zeros(NX_UAV), np.zeros(NX_UGV)
    uav, ugv = dynamics.discrete_steps(cfg)
    return {
        "uav_step": to_casadi(uav, [zx_uav, np.zeros(NU_UAV), 0.0], "uav_step", ["x", "u", "dt"], ["x_next"]),
        "ugv_step": to_casadi(ugv, [zx_ugv, np.zeros(NU_UGV), 0.0], "ugv_step", ["x", "u", "dt"], ["x_next"]),
        "distance": to_casadi(lambda xa, xg: handover.distance_sq(xa, xg, h), [zx_uav, zx_ugv], "distance",
                              ["x_uav", "x_ugv"], ["d"]),
        "complementarity": to_casadi(lambda xa, xg, e, n: handover.complementarity(xa, xg, e, n, h),
                                     [zx_uav, zx_ugv, 0.0, 0.0], "complementarity",
                                     ["x_uav", "x_ugv", "eps", "nu"], ["c"]),
        "cost": to_casadi(lambda xa, ka, dt: cost.cost_terms(xa, ka, dt, cfg.nlp),
                          [np.zeros((N + 1, NX_UAV)), np.zeros(N + 1), np.zeros(N)], "cost",
                          ["x_uav", "kappa", "dt"], ["terms"]),
    }


def _dynamics_callback(cfg: Config) -> JaxCallback:
    uav, ugv = dynamics.discrete_steps(cfg)

    def stage(xa, xg, ua, ug, dt):
        return uav(xa, ua, dt[0]), ugv(xg, ug, dt[0])

    return JaxCallback("dynamics_cb", stage, [NX_UAV, NX_UGV, NU_UAV, NU_UGV, 1], [NX_UAV, NX_UGV],
                       cfg.nlp.horizon)


def dynamics_gaps(cfg: Config, backend: str, s: dict[str, Any], F: dict, keep: list) -> tuple[Any, Any]:
    """Both robots' RK2 gaps ``x_k+1 - f_RK(x_k, u_k, dt_k)`` as ``(12, N)`` and ``(4, N)`` matrices (column
    ``k``: stage ``k``), from the symbolic trajectories ``s`` (:meth:`jaxho.formulation.Formulation.symbols`):
    the translated steps mapped over the stages, or one :class:`JaxCallback` over all of them (kept alive in
    ``keep``)."""
    N = cfg.nlp.horizon
    xa, xg = s["x_uav"], s["x_ugv"]
    Xa, Xg, Ua, Ug, T = xa[:N, :].T, xg[:N, :].T, s["u_uav"].T, s["u_ugv"].T, s["dt"].T
    if backend == "translate":
        Xa_next = F["uav_step"].map(N)(Xa, Ua, T)
        Xg_next = F["ugv_step"].map(N)(Xg, Ug, T)
    else:
        cb = _dynamics_callback(cfg)
        keep.append(cb)
        Xa_next, Xg_next = cb(Xa, Xg, Ua, Ug, T)
    return xa[1:, :].T - Xa_next, xg[1:, :].T - Xg_next
