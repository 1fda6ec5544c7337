"""Numbers in the text a reader meets (summaries, the command line's lines, the benchmark's tables).

A statistic over no values is said in words, never printed as ``nan`` (``np.median([])``); over one value
it is that value alone ("solve time 0.123 s", not "median 0.123 s, p95 0.123 s, max 0.123 s"); a NaN or
``None`` that stands for "no data" is a dash in a table. Imports numpy only.
"""

from __future__ import annotations

import math
import re

import numpy as np


def _statistic(name: str, x: np.ndarray) -> float:
    """``name`` of ``x``: ``mean``, ``min``, ``max``, ``median``, or a percentile ``pNN`` / ``qNN``."""
    if name in ("mean", "min", "max", "median"):
        return float(getattr(np, name)(x))
    m = re.fullmatch(r"[pq](\d+(?:\.\d+)?)", name)
    if m is None:
        raise ValueError(f"unknown statistic {name!r}")
    return float(np.percentile(x, float(m.group(1))))


def spread(values, stats=("median", "p95", "max"), unit: str = " s", digits: int = 3, none: str = "none",
           sep: str = ", ") -> str:
    """The ``stats`` of the finite ``values`` (NaN: not measured) as ``"median 0.1 s, p95 0.2 s, max 0.3 s"``;
    one value: that value alone (``"0.123 s"``); none: ``none``. ``unit`` is written right after each number."""
    x = np.asarray(values, dtype=float).ravel()
    x = x[np.isfinite(x)]
    if x.size == 0:
        return none
    if x.size == 1:
        return f"{x[0]:.{digits}f}{unit}"
    return sep.join(f"{name} {_statistic(name, x):.{digits}f}{unit}" for name in stats)


def cell(value, spec: str = ".3f", none: str = "-") -> str:
    """``value`` formatted by ``spec`` (e.g. ``".3f"``, ``"+.2f"``, ``".1e"``); ``none`` for ``None`` or NaN (no data)."""
    if value is None or (isinstance(value, (float, np.floating)) and math.isnan(value)):
        return none
    return format(value, spec)
