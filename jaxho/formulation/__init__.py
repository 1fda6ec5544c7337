"""What a formulation of the handover NLP is, and the two jaxho has (docs/formulation.md §2, §2.3).

A :class:`Formulation` owns everything that depends on how the mission is transcribed: its variables
and rows (:meth:`~Formulation.layout`, :meth:`~Formulation.build_nlp`), their bounds, its cold start,
how trajectories (a prediction, a stored mission, a plan moved on in time) become its start, and how a
point of its NLP reads as the trajectories every other module sees (:meth:`~Formulation.trajectories`:
``x_uav, x_ugv, u_uav, u_ugv, dt, kappa, eps, nu`` whatever the mesh). ``nlp.mesh`` picks one:

- ``"phases"`` (:class:`~jaxho.formulation.phases.Phases`, the default): uniform steps within phases, the robots
  meeting at the node ``nlp.handover_node`` where the first phase ends;
- ``"per-node"`` (:class:`~jaxho.formulation.per_node.PerNode`, ``configs/per-node.toml``): a free step per node and
  the handover placed by a relaxed complementarity, the paper's.

The planner, the guesses, the store, relabelling, the closed loop and the benchmark ask the formulation
of their config (:func:`formulation`); none of them tests the mesh itself. The module-level entry points
(:func:`build_nlp`, :func:`variable_bounds`, :func:`cold_start`, :func:`from_trajectories`) ask it too.
"""

from __future__ import annotations

from functools import lru_cache

import numpy as np

from ..config import Config
from ..guess import Guess
from ..layout import Layout
from ..ocp import NLP
from .base import Formulation, differs_in_mesh, mismatch
from .per_node import PerNode
from .phases import Phases

__all__ = ["Formulation", "PerNode", "Phases", "build_nlp", "cold_start", "differs_in_mesh", "formulation",
           "from_trajectories", "mismatch", "variable_bounds"]

#: ``nlp.mesh`` -> its formulation
KINDS: dict[str, type[Formulation]] = {"per-node": PerNode, "phases": Phases}


@lru_cache(maxsize=32)
def formulation(cfg: Config) -> Formulation:
    """The formulation of ``cfg`` (by ``nlp.mesh``), one per config."""
    return KINDS[cfg.nlp.mesh](cfg)


def build_nlp(cfg: Config, backend: str = "translate", obstacles: int = 0) -> NLP:
    """Variables, constraints and cost of docs/formulation.md §2 in the formulation of ``cfg`` (by ``nlp.mesh``),
    in its layout (:mod:`jaxho.layout`).

    ``obstacles = m > 0`` builds the scene NLP of ``m`` obstacles (§2.1): ``p`` is the task followed by
    ``m`` rows ``[x, y, radius, vx, vy]``; the node times ``t_0..t_N`` join ``w`` (after the stages) with
    the rows ``t_k+1 - t_k - dt_k = 0``, and :func:`jaxho.obstacles.scene_rows` (``>= 0``) come last.
    """
    return formulation(cfg).build_nlp(backend, obstacles)


def variable_bounds(task: np.ndarray, cfg: Config, layout: Layout, handed_over: bool = False) -> tuple[np.ndarray, np.ndarray]:
    """``lbw, ubw`` for a task in the formulation of ``cfg`` (:meth:`Formulation.bounds`): the boxes of
    docs/formulation.md §1, the formulation's own and, with ``boundary = "bounds"``, the task's start and goal
    states as fixed variables. ``handed_over``: the parcel is already on the UAV (a replan after the handover,
    §10): no handover is left and each robot flies to its goal alone, in the same NLP."""
    return formulation(cfg).bounds(task, layout, handed_over)


def cold_start(task: np.ndarray, cfg: Config, layout: Layout | None = None, obstacles: np.ndarray | None = None) -> Guess:
    """The cold start of the formulation of ``cfg`` (:meth:`Formulation.cold_start`; the per-node mesh's is
    docs/formulation.md §2.3's fixed baseline). ``layout`` is accepted for older callers and not used."""
    return formulation(cfg).cold_start(task, obstacles)


def from_trajectories(task: np.ndarray, x_uav: np.ndarray, x_ugv: np.ndarray, dt: np.ndarray, cfg: Config,
                      layout: Layout | None = None, source: str = "trajectory", init_time: float = 0.0,
                      obstacles: np.ndarray | None = None) -> Guess:
    """A full NLP start from predicted (or retrieved) states and steps, docs/formulation.md §5, in the
    formulation of ``cfg`` (:meth:`Formulation.start`)."""
    return formulation(cfg).start(task, x_uav, x_ugv, dt, source=source, init_time=init_time, obstacles=obstacles)
