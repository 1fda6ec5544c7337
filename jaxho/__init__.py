"""jaxho: learning-accelerated, optimisation-based planning of cooperative UAV-UGV handover missions.

The public API on one screen::

    cfg = jaxho.load_config()                 # configs/default.toml (a file of yours may hold only what it changes)
    tasks = jaxho.sample_tasks(n, seed)       # (n, 32) tasks, docs/formulation.md §3
    planner = jaxho.HandoverPlanner(cfg)      # the NLP, built once
    sol = planner.solve(tasks[0])             # cold start -> Solution
    sur = jaxho.Surrogate.load()              # the shipped LSTMs (models/default; a name or a path)
    sol = planner.solve(tasks[0], init=sur)   # warm start from the prediction ([warm] preset)
    task, obs = jaxho.sample_scene(seed, i)   # a task and (m, 5) obstacles [x, y, radius, vx, vy]
    sol = planner.solve(task, obstacles=obs)  # around them (docs/formulation.md §2.1); sol.clearance
    near = jaxho.NearestMission.from_store(p) # the nearest stored mission, with its multipliers ([warm] preset)
    report = jaxho.feasibility.check(...)     # batched feasibility of any trajectories
    ds = jaxho.data.load("data/expert")       # an expert store, with .split()
    jaxho.plot_mission(sol, "mission.png")
    except jaxho.JaxhoError                   # every error jaxho raises for bad input

Names are imported on first use (``import jaxho`` alone loads neither JAX nor CasADi), so the
command line answers at once. jaxho runs JAX in float64: the dynamics must match IPOPT's to 1e-12.
"""

import importlib as _importlib
import os as _os
import sys as _sys

__version__ = "0.3.0"

# float64 JAX, whether JAX is imported before jaxho or (read from the environment) after it
if "jax" in _sys.modules:
    _sys.modules["jax"].config.update("jax_enable_x64", True)
else:
    _os.environ["JAX_ENABLE_X64"] = "1"

#: public name -> the module that defines it
_API = {
    "Config": "config", "load_config": "config",
    "JaxhoError": "errors", "ConfigError": "errors", "TaskError": "errors",
    "JaxCallback": "casadi_bridge", "UnsupportedPrimitiveError": "casadi_bridge", "to_casadi": "casadi_bridge",
    "cost_dict": "cost", "cost_terms": "cost",
    "batch_defects": "dynamics", "batch_rollout": "dynamics", "discrete_steps": "dynamics", "rk2": "dynamics",
    "rk4": "dynamics", "rollout": "dynamics",
    "uav_ode": "dynamics", "uav_step": "dynamics", "ugv_ode": "dynamics", "ugv_step": "dynamics",
    "Guess": "guess", "cold_start": "formulation", "from_trajectories": "formulation",
    "complementarity": "handover", "distance_sq": "handover",
    "Fidelity": "feasibility", "PlanFidelity": "feasibility", "Clearance": "feasibility", "PlanClearance": "feasibility",
    "Layout": "layout",
    "build_nlp": "formulation", "variable_bounds": "formulation",
    "HandoverPlanner": "planner", "Solution": "planner",
    "plot_mission": "plots", "plot_corridor": "plots",
    "NearestMission": "retrieval",
    "RacingPlanner": "race",
    "ObstacleError": "obstacles", "validate_obstacles": "obstacles",
    "sample_scene": "scenes",
    "simulate": "closed_loop", "ClosedLoop": "closed_loop",
    "Prediction": "surrogate", "Surrogate": "surrogate",
    "make_task": "tasks", "sample_ood_tasks": "tasks", "sample_task": "tasks", "sample_tasks": "tasks", "split_task": "tasks",
    "validate_task": "tasks",
}
#: subpackages and modules reached as attributes (``jaxho.feasibility.check``)
_MODULES = ("benchmark", "closed_loop", "corridor", "data", "dynamics", "feasibility", "obstacles", "plant", "plots", "race", "relabel",
            "runtime", "scenes", "states", "surrogate", "tracking")

__all__ = sorted([*_API, *_MODULES])


def __getattr__(name: str):
    if name in _MODULES:
        return _importlib.import_module(f".{name}", __name__)
    if name in _API:
        value = getattr(_importlib.import_module(f".{_API[name]}", __name__), name)
        globals()[name] = value
        return value
    raise AttributeError(f"module 'jaxho' has no attribute {name!r}")


def __dir__():
    return sorted(set(globals()) | set(__all__))
