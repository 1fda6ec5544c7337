"""jaxho: learning-accelerated, optimisation-based planning of cooperative UAV-UGV handover missions.

The public API on one screen::

    cfg = jaxho.load_config()                 # configs/default.toml
    tasks = jaxho.sample_tasks(n, seed)       # (n, 32) tasks, SPEC section 3
    planner = jaxho.HandoverPlanner(cfg)      # the NLP, built once
    sol = planner.solve(tasks[0])             # cold start -> Solution
    sur = jaxho.Surrogate.load()              # the shipped LSTMs (models/default)
    sol = planner.solve(tasks[0], init=sur)   # warm start from the prediction ([warm] preset)
    near = jaxho.NearestMission.from_store(p) # the nearest stored mission, with its multipliers ([warm] preset)
    report = jaxho.feasibility.check(...)     # batched feasibility of any trajectories
    ds = jaxho.data.load("data/expert")       # an expert store, with .split()
    jaxho.plot_mission(sol, "mission.png")

jaxho runs JAX in float64 (enabled on import): the dynamics must match IPOPT's to 1e-12.
"""

import jax as _jax

_jax.config.update("jax_enable_x64", True)

from . import data, dynamics, feasibility, surrogate
from .casadi_bridge import JaxCallback, UnsupportedPrimitiveError, to_casadi
from .config import Config, load_config
from .cost import cost_dict, cost_terms
from .dynamics import (
    batch_defects,
    batch_rollout,
    rk2,
    rollout,
    uav_ode,
    uav_step,
    ugv_ode,
    ugv_step,
)
from .guess import Guess, cold_start
from .handover import complementarity, distance_sq
from .layout import Layout
from .ocp import build_nlp, variable_bounds
from .planner import HandoverPlanner, Solution
from .plots import plot_mission
from .retrieval import NearestMission
from .surrogate import Prediction, Surrogate
from .tasks import make_task, sample_task, sample_tasks, split_task, validate_task

__version__ = "0.1.0"

__all__ = [
    "Config",
    "Guess",
    "HandoverPlanner",
    "JaxCallback",
    "Layout",
    "NearestMission",
    "Prediction",
    "Solution",
    "Surrogate",
    "UnsupportedPrimitiveError",
    "batch_defects",
    "batch_rollout",
    "build_nlp",
    "cold_start",
    "complementarity",
    "cost_dict",
    "cost_terms",
    "data",
    "distance_sq",
    "dynamics",
    "feasibility",
    "load_config",
    "make_task",
    "plot_mission",
    "rk2",
    "rollout",
    "sample_task",
    "sample_tasks",
    "split_task",
    "surrogate",
    "to_casadi",
    "uav_ode",
    "uav_step",
    "ugv_ode",
    "ugv_step",
    "validate_task",
    "variable_bounds",
]
