"""The one place that knows where everything lives in the NLP's flat vectors.

Decision vector, stage by stage, each stage's states first and then its controls; a formulation
(:mod:`jaxho.formulation`) names its stage's fields and its rows per stage. The default, the uniform phases
(docs/formulation.md §2)::

    w_k = [x_uav,k (12), x_ugv,k (4), h_k | u_uav,k (4), u_ugv,k (2)]                            k < N
    w_N = [x_uav,N (12), x_ugv,N (4), h_N]

the paper's per-node mesh (§2.3)::

    w_k = [x_uav,k (12), x_ugv,k (4), kappa_k | u_uav,k (4), u_ugv,k (2), eps_k, nu_k, dt_k]   k < N
    w_N = [x_uav,N (12), x_ugv,N (4), kappa_N]

Constraint vector: each stage's rows (the formulation's: the dynamics gaps first), then the start/goal
equalities, if any; then, in a scene NLP, the node-time and obstacle rows. The per-node mesh's fields are
also the shapes in which every formulation reports its trajectories (:data:`FIELDS`). The NLP builder, the
guesses, the solutions and the dataset all pack and unpack through :class:`Layout`.
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass

import numpy as np

from .states import TASK_DIM, UAV_DIM, UGV_DIM

NX_UAV, NX_UGV = UAV_DIM, UGV_DIM
NU_UAV, NU_UGV = 4, 2  # rotor thrusts; force magnitude and heading

#: a stage's fields in order, ``(name, per-node width, nodes relative to N: 1 = N+1 nodes, 0 = N)``; the node
#: fields (states) come first. The per-node mesh's (docs/formulation.md §2.3):
PER_NODE_FIELDS: tuple[tuple[str, int, int], ...] = (
    ("x_uav", NX_UAV, 1), ("x_ugv", NX_UGV, 1), ("kappa", 1, 1),
    ("u_uav", NU_UAV, 0), ("u_ugv", NU_UGV, 0), ("eps", 1, 0), ("nu", 1, 0), ("dt", 1, 0),
)
#: the uniform phases' (§2, the default): the step length ``h_k`` is a state carried from node to node
PHASES_FIELDS: tuple[tuple[str, int, int], ...] = (
    ("x_uav", NX_UAV, 1), ("x_ugv", NX_UGV, 1), ("h", 1, 1), ("u_uav", NU_UAV, 0), ("u_ugv", NU_UGV, 0),
)
#: field -> (per-node width, nodes relative to N) of the per-node mesh (the trajectories every formulation reports)
FIELDS: dict[str, tuple[int, int]] = {name: (width, extra) for name, width, extra in PER_NODE_FIELDS}
SCALAR_FIELDS = ("kappa", "eps", "nu", "dt", "h")
STATE_BLOCK = NX_UAV + NX_UGV + 1  # the per-node mesh's x_uav, x_ugv, kappa
CONTROL_BLOCK = NU_UAV + NU_UGV + 3  # u_uav, u_ugv, eps, nu, dt
STAGE = STATE_BLOCK + CONTROL_BLOCK
GAPS = NX_UAV + NX_UGV + 1
CONSTRAINTS_PER_STAGE = GAPS + 1


@dataclass(frozen=True)
class Layout:
    """Index maps of the decision and constraint vectors for horizon ``N``.

    ``fields`` is the stage's variables (:data:`PER_NODE_FIELDS` by default), ``stage_rows`` the number of
    rows of each stage ``k < N`` (``None``: :data:`CONSTRAINTS_PER_STAGE` each, the per-node mesh's)."""

    N: int
    equalities: bool = False  # start/goal as TASK_DIM (32) equality rows after the stage constraints
    obstacles: int = 0  # obstacles of a scene NLP: node times join w, their rows and the obstacle rows come last
    elastic: bool = False  # a scene NLP's obstacle rows have slacks (after the node times), penalised in the cost
    fields: tuple[tuple[str, int, int], ...] = PER_NODE_FIELDS
    stage_rows: tuple[int, ...] | None = None

    def __post_init__(self):
        if self.stage_rows is not None and len(self.stage_rows) != self.N:
            raise ValueError(f"stage_rows needs {self.N} entries, got {len(self.stage_rows)}")
        seen_step = False
        for _, _, extra in self.fields:
            if extra == 0:
                seen_step = True
            elif seen_step:
                raise ValueError("a layout's node fields (states) must come before its step fields (controls)")

    @property
    def names(self) -> tuple[str, ...]:
        return tuple(name for name, _, _ in self.fields)

    @property
    def state_block(self) -> int:
        """Entries of a node's states (the last node holds only these)."""
        return sum(width for _, width, extra in self.fields if extra)

    @property
    def stage(self) -> int:
        """Entries of one stage ``k < N``: its states, then its controls."""
        return sum(width for _, width, _ in self.fields)

    def _offset(self, name: str) -> int:
        off = 0
        for n, width, _ in self.fields:
            if n == name:
                return off
            off += width
        raise KeyError(f"unknown NLP field {name!r}; fields: {list(self.names)}")

    @property
    def n_w_base(self) -> int:
        """The stages' variables: all of ``w`` except a scene NLP's node times."""
        return self.N * self.stage + self.state_block

    @property
    def n_w(self) -> int:
        if not self.obstacles:
            return self.n_w_base
        return self.n_w_base + self.N + 1 + (self.n_obstacle_rows if self.elastic else 0)

    def time_index(self) -> np.ndarray:
        """A scene NLP's node times ``t_0..t_N`` (the ``N + 1`` entries of ``w`` after the stages)."""
        if not self.obstacles:
            raise KeyError("only a scene NLP (obstacles > 0) has node-time variables")
        return np.arange(self.n_w_base, self.n_w_base + self.N + 1)

    def slack_index(self) -> np.ndarray:
        """An elastic scene NLP's slacks, one per obstacle row (the last entries of ``w``)."""
        if not (self.obstacles and self.elastic):
            raise KeyError("only an elastic scene NLP has slack variables")
        return np.arange(self.n_w_base + self.N + 1, self.n_w)

    @property
    def rows(self) -> tuple[int, ...]:
        """The rows of each stage ``k < N``."""
        return self.stage_rows if self.stage_rows is not None else (CONSTRAINTS_PER_STAGE,) * self.N

    def stage_row_slice(self, k: int) -> slice:
        """Stage ``k``'s rows in ``g``."""
        start = int(sum(self.rows[:k]))
        return slice(start, start + self.rows[k])

    @property
    def n_g_stages(self) -> int:
        return int(sum(self.rows))

    @property
    def n_g_base(self) -> int:
        """The obstacle-free NLP's rows: stages, then the start/goal equalities if any."""
        return self.n_g_stages + (TASK_DIM if self.equalities else 0)

    @property
    def n_obstacle_rows(self) -> int:
        return self.obstacles * 2 * 2 * 2 * self.N  # two robots, two ends of 2N segments (jaxho.obstacles)

    @property
    def n_g(self) -> int:
        """All rows; a scene NLP adds ``N`` node-time rows ``t_k+1 - t_k - dt_k = 0``, then the obstacle rows."""
        return self.n_g_base + ((self.N + self.n_obstacle_rows) if self.obstacles else 0)

    def _field(self, name: str) -> tuple[int, int]:
        for n, width, extra in self.fields:
            if n == name:
                return width, extra
        raise KeyError(f"unknown NLP field {name!r}; fields: {list(self.names)}")

    def shape(self, name: str) -> tuple[int, ...]:
        width, extra = self._field(name)
        n = self.N + extra
        return (n,) if name in SCALAR_FIELDS else (n, width)

    def index(self, name: str) -> np.ndarray:
        """Integer positions of ``name`` in ``w``, shaped like the field (``(N+1, 12)`` for x_uav)."""
        width, extra = self._field(name)
        nodes = np.arange(self.N + extra)[:, None] * self.stage + self._offset(name)
        idx = nodes + np.arange(width)[None, :]
        return idx[:, 0] if name in SCALAR_FIELDS else idx

    def pack(self, fields: Mapping[str, np.ndarray], fill: float = np.nan) -> np.ndarray:
        """Flat stage variables ``w`` (``n_w_base`` entries) from named arrays; missing fields are ``fill``
        (NaN shows what was forgotten)."""
        w = np.full(self.n_w_base, fill, dtype=np.float64)
        for name, value in fields.items():
            value = np.asarray(value, dtype=np.float64)
            if value.shape != self.shape(name):
                raise ValueError(f"field {name!r} has shape {value.shape}, expected {self.shape(name)}")
            w[self.index(name)] = value
        return w

    def unpack(self, w: np.ndarray) -> dict[str, np.ndarray]:
        """Named arrays from a flat ``w`` (copies)."""
        w = np.asarray(w, dtype=np.float64).reshape(-1)
        if w.size not in (self.n_w, self.n_w_base):
            raise ValueError(f"decision vector has {w.size} entries, expected {self.n_w}")
        return {name: w[self.index(name)].copy() for name in self.names}

    # --- constraints
    def complementarity_index(self) -> np.ndarray:
        """Rows of the per-node mesh's complementarity constraints, ``(N,)``."""
        if "eps" not in self.names:
            raise KeyError("only the per-node mesh has complementarity rows")
        return np.arange(self.N) * CONSTRAINTS_PER_STAGE + GAPS


def symbolic(layout: Layout, w, name: str):
    """A CasADi (SX or MX) matrix of field ``name`` taken from symbolic ``w``.

    Node fields come as ``(nodes, width)`` matrices, scalar fields as column vectors, matching the
    numpy shapes of :meth:`Layout.index` (a ``(nodes, width)`` matrix has rows = nodes).
    """
    import casadi as ca

    idx = layout.index(name)
    if idx.ndim == 1:
        return w[idx.tolist()]
    rows, cols = idx.shape
    return ca.reshape(w[idx.T.ravel().tolist()], rows, cols)
