"""What a formulation of the handover NLP is, and the two jaxho has (docs/formulation.md §2, §2.2).

A :class:`Formulation` owns everything that depends on how the mission is transcribed: its variables
and rows (:meth:`~Formulation.layout`, :meth:`~Formulation.build_nlp`), their bounds, its cold start,
how trajectories (a prediction, a stored mission, a plan moved on in time) become its start, and how a
point of its NLP reads as the trajectories every other module sees (:meth:`~Formulation.trajectories`:
``x_uav, x_ugv, u_uav, u_ugv, dt, kappa, eps, nu`` whatever the mesh). ``nlp.mesh`` picks one:

- ``"per-node"`` (:class:`~jaxho.formulation.per_node.PerNode`): a free step per node and the handover
  placed by a relaxed complementarity, the paper's;
- ``"phases"`` (:class:`~jaxho.formulation.phases.Phases`): uniform steps within phases, the robots
  meeting at the node ``nlp.handover_node`` where the first phase ends.

The planner, the guesses, the store, relabelling, the closed loop and the benchmark ask the formulation
of their config (:func:`formulation`); none of them tests the mesh itself.
"""

from __future__ import annotations

from functools import lru_cache

from ..config import Config
from .base import Formulation, differs_in_mesh, mismatch
from .per_node import PerNode
from .phases import Phases

__all__ = ["Formulation", "PerNode", "Phases", "differs_in_mesh", "formulation", "mismatch"]

#: ``nlp.mesh`` -> its formulation
KINDS: dict[str, type[Formulation]] = {"per-node": PerNode, "phases": Phases}


@lru_cache(maxsize=32)
def formulation(cfg: Config) -> Formulation:
    """The formulation of ``cfg`` (by ``nlp.mesh``), one per config."""
    return KINDS[cfg.nlp.mesh](cfg)
