"""Shared by the reference tests: how far a point and its multipliers are from a KKT point of jaxho.reference's
hand-written NLP (its own gradient and Jacobian, not the translated NLP's)."""

from __future__ import annotations

import casadi as ca
import numpy as np

#: IPOPT's default ``bound_relax_factor``: it relaxes every bound by this times ``max(1, |bound|)``
RELAX = 1e-8


def kkt(hand, w, p, lam_x, lam_g, lbx, ubx, skip=()) -> dict[str, float]:
    """For ``hand`` (a :class:`jaxho.reference.HandwrittenNLP`) at ``w`` with parameter ``p`` and CasADi-signed
    multipliers (``lam < 0``: a lower bound active): ``rows`` and ``bounds``, the largest violation of the
    constraint rows and of the variable boxes, each over IPOPT's relaxation (``RELAX max(1, |bound|)``);
    ``stationarity``, the largest entry of ``grad f + J^T lam_g + lam_x`` (variables in ``skip`` left out);
    ``complementarity``, the largest ``|lam| x`` the distance to the bound it pushes on; ``sign``, the largest
    multiplier pushing on an infinite bound (0 at a KKT point)."""
    fn = ca.Function("kkt", [hand.w, hand.p], [ca.gradient(hand.f, hand.w), ca.jacobian(hand.g, hand.w), hand.g])
    grad, jac, g = (np.asarray(v.full()) for v in fn(w, p))
    g, grad = g.ravel(), grad.ravel()
    r = grad + jac.T @ np.asarray(lam_g) + np.asarray(lam_x)
    keep = np.setdiff1d(np.arange(len(w)), np.asarray(skip, dtype=int))

    def over(v, lo, hi):
        relax = RELAX * np.maximum(1.0, np.abs(np.where(np.isfinite(lo), lo, 0.0)))
        relax_hi = RELAX * np.maximum(1.0, np.abs(np.where(np.isfinite(hi), hi, 0.0)))
        return float(max(np.max(lo - relax - v), np.max(v - hi - relax_hi), 0.0))

    def compl(v, lam, lo, hi):  # the infinite bounds' multipliers are ``sign``'s
        low = np.where((lam < 0) & np.isfinite(lo), -lam * (v - np.where(np.isfinite(lo), lo, 0.0)), 0.0)
        up = np.where((lam > 0) & np.isfinite(hi), lam * (np.where(np.isfinite(hi), hi, 0.0) - v), 0.0)
        return float(max(np.max(np.abs(low)), np.max(np.abs(up))))

    def sign(lam, lo, hi):
        return float(max(np.max(np.where(np.isinf(lo), -np.minimum(lam, 0.0), 0.0)),
                         np.max(np.where(np.isinf(hi), np.maximum(lam, 0.0), 0.0))))

    lam_g, lam_x = np.asarray(lam_g), np.asarray(lam_x)
    return {"rows": over(g, hand.lbg, hand.ubg), "bounds": over(np.asarray(w), lbx, ubx),
            "stationarity": float(np.max(np.abs(r[keep]))),
            "complementarity": max(compl(g, lam_g, hand.lbg, hand.ubg), compl(np.asarray(w)[keep], lam_x[keep], lbx[keep], ubx[keep])),
            "sign": max(sign(lam_g, hand.lbg, hand.ubg), sign(lam_x[keep], lbx[keep], ubx[keep]))}
