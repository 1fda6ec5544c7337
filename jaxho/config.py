"""Configuration: frozen dataclasses loaded from ``configs/*.toml``.

Every number of the models, the NLP and the task distribution lives in the TOML file; the code reads
it from here. A config file may give only part of the values (a file holding ``[nlp]`` alone): the
rest come from ``configs/default.toml``. Unknown keys and bad values are errors (:class:`ConfigError`) that
name the key, so a typo cannot silently fall back to a default. Each section's dataclass checks its
own values (``__post_init__``), whoever builds it.
"""

from __future__ import annotations

import dataclasses
import hashlib
import json
import math
import numbers
import tomllib
import traceback
from collections.abc import Iterable, Mapping
from dataclasses import dataclass, field, fields
from pathlib import Path
from typing import Any

import numpy as np

from .errors import ConfigError
from .resources import default_config
from .runtime import MATMUL_CHOICES
from .states import UAV_DIM, UGV_DIM

#: the default config file (``configs/default.toml``, shipped with the package)
DEFAULT_CONFIG = default_config()


def _tuple(x) -> tuple:
    return tuple(v if isinstance(v, str) else float(v) for v in x)


def _need(ok: bool, section: str, message: str) -> None:
    """A section's check: ``ConfigError("config [section]: message")`` unless ``ok``."""
    if not ok:
        raise ConfigError(f"config [{section}]: {message}")


def _ordered(section: str, *boxes) -> None:
    """Each ``(lo, hi, what)`` box has no lower bound above its upper bound."""
    for lo, hi, what in boxes:
        _need(not np.any(np.asarray(lo) > np.asarray(hi)), section, f"{what} has a lower bound above its upper bound")


@dataclass(frozen=True)
class UAVParams:
    """Quadrotor parameters (docs/formulation.md §1). Boxes are over ``[p, xi, v, w_B]``."""

    g: float
    mass: float
    inertia: tuple[float, float, float]
    arm: float
    c_tau: float
    thrust_min: float
    thrust_max: float
    state_min: tuple[float, ...]
    state_max: tuple[float, ...]

    def __post_init__(self):
        _need(len(self.state_min) == UAV_DIM and len(self.state_max) == UAV_DIM and len(self.inertia) == 3,
              "uav", f"state_min/state_max need {UAV_DIM} entries and inertia 3")
        _ordered("uav", (self.state_min, self.state_max, "state box"), (self.thrust_min, self.thrust_max, "thrust box"))
        _need(self.mass > 0 and min(self.inertia) > 0, "uav", "mass and inertia must be positive")

    @property
    def hover_thrust(self) -> float:
        """Per-rotor thrust that balances gravity, ``m g / 4``."""
        return self.mass * self.g / 4.0


@dataclass(frozen=True)
class UGVParams:
    """Omnidirectional ground robot parameters. Boxes are over ``[x, y, vx, vy]``."""

    mass: float
    force_min: float
    force_max: float
    zeta_min: float
    zeta_max: float
    state_min: tuple[float, ...]
    state_max: tuple[float, ...]

    def __post_init__(self):
        _need(len(self.state_min) == UGV_DIM and len(self.state_max) == UGV_DIM, "ugv", f"state_min/state_max need {UGV_DIM} entries")
        _ordered("ugv", (self.state_min, self.state_max, "state box"), (self.force_min, self.force_max, "force box"),
                 (self.zeta_min, self.zeta_max, "zeta box"))
        _need(self.mass > 0, "ugv", "mass must be positive")


#: the NLP's meshes (``nlp.mesh``) and cost weightings (``nlp.cost_weighting``): docs/formulation.md §2, §2.3
MESHES = ("per-node", "phases")
COST_WEIGHTINGS = ("nodes", "time")


@dataclass(frozen=True)
class NLPConfig:
    """The handover NLP (docs/formulation.md §2)."""

    horizon: int
    dt_min: float
    dt_max: float
    handover_height: float
    nu_max: float
    delta_c: float
    w_time: float
    w_kappa: float
    w_state: float
    state_weight: tuple[float, ...]
    boundary: str
    cold_speed: float
    substeps: int  # RK2 sub-steps per interval: x_{k+1} = RK2^s(x_k, u_k, dt_k / s); 1 = the paper's
    mesh: str  # "per-node" (a free step per node, the paper's) or "phases" (uniform steps within phases: jaxho.formulation)
    handover_node: int  # "phases": the node N1 where the robots meet; the first phase's steps end there
    phase_breaks: tuple[int, ...]  # "phases": further nodes where the uniform step may change (a third phase and on)
    cost_weighting: str  # "nodes" (sums over nodes, the paper's) or "time" (each node's term weighted by its time: quadrature)
    meet_speeds: tuple[float, float]  # "phases" cold start: the UAV's and the UGV's nominal speeds (m/s) to the meeting point

    def __post_init__(self):
        _need(self.horizon >= 2, "nlp", f"horizon = {self.horizon} must be >= 2")
        _need(len(self.state_weight) == UAV_DIM, "nlp", f"state_weight needs {UAV_DIM} entries")
        _need(self.boundary in ("bounds", "equalities"), "nlp",
              f"boundary must be 'bounds' or 'equalities', got {self.boundary!r}")
        _need(0 < self.dt_min < self.dt_max, "nlp", "need 0 < dt_min < dt_max")
        _need(self.delta_c >= 0 and self.nu_max > 0, "nlp", "need delta_c >= 0 and nu_max > 0")
        _need(self.cold_speed > 0, "nlp", "cold_speed must be positive")
        _need(self.substeps >= 1, "nlp", f"substeps = {self.substeps} must be >= 1")
        _need(self.mesh in MESHES, "nlp", f"mesh must be one of {list(MESHES)}, got {self.mesh!r}")
        _need(self.cost_weighting in COST_WEIGHTINGS, "nlp",
              f"cost_weighting must be one of {list(COST_WEIGHTINGS)}, got {self.cost_weighting!r}")
        _need(0 < self.handover_node < self.horizon, "nlp",
              f"handover_node = {self.handover_node} must lie inside the horizon (0 < N1 < {self.horizon})")
        breaks = sorted({self.handover_node, *self.phase_breaks})
        _need(all(isinstance(b, int) for b in self.phase_breaks) and len(breaks) == len(self.phase_breaks) + 1
              and 0 < breaks[0] and breaks[-1] < self.horizon, "nlp",
              f"phase_breaks = {list(self.phase_breaks)} must be distinct nodes inside the horizon other than handover_node")
        _need(len(self.meet_speeds) == 2 and min(self.meet_speeds) > 0, "nlp", "meet_speeds needs two positive speeds (UAV, UGV)")

    @property
    def phase_nodes(self) -> tuple[int, ...]:
        """``(0, b_1, .., N)``: the nodes where the phases of a ``"phases"`` mesh begin and end."""
        return (0, *sorted({self.handover_node, *self.phase_breaks}), self.horizon)


@dataclass(frozen=True)
class IpoptConfig:
    """IPOPT options passed verbatim (``ipopt.<name>``), plus the wall-clock limit."""

    linear_solver: str
    hessian_approximation: str
    max_iter: int
    tol: float
    max_wall_time: float
    print_level: int

    def options(self) -> dict[str, Any]:
        return {f"ipopt.{f.name}": getattr(self, f.name) for f in fields(self)}


@dataclass(frozen=True)
class TaskConfig:
    """The task distribution (docs/formulation.md §3)."""

    xy: tuple[float, float]
    uav_z: tuple[float, float]


@dataclass(frozen=True)
class DataConfig:
    """Expert data generation and splitting (docs/formulation.md §3)."""

    n_success: int
    seed: int
    chunk: int
    commit_every: int
    commit_seconds: float
    split: tuple[float, float, float]
    split_seed: int
    scene_empty_fraction: float  # a scene store's share of attempts in an empty world (jaxho generate --scenes)

    def __post_init__(self):
        _need(0.0 <= self.scene_empty_fraction <= 1.0, "data", "scene_empty_fraction must be in [0, 1]")
        _need(len(self.split) == 3 and abs(sum(self.split) - 1.0) <= 1e-9 and min(self.split) >= 0, "data",
              "split needs three non-negative fractions summing to 1")
        _need(self.chunk >= 1 and self.commit_every >= 1 and self.n_success >= 1, "data",
              "chunk, commit_every and n_success must be >= 1")


@dataclass(frozen=True)
class SurrogateConfig:
    """The encoder-decoder LSTM (docs/formulation.md §4)."""

    hidden: int
    layers: int
    encoder_hidden: int
    std_floor: float
    obstacle_slots: int  # obstacles the encoder sees (padded slots, jaxho.surrogate.features); 0: an obstacle-free model
    obstacle_sides: bool  # each slot also holds the sides the cold start's corridor passes it on (jaxho.corridor.windings)

    def __post_init__(self):
        _need(self.obstacle_slots >= 0, "surrogate", f"obstacle_slots = {self.obstacle_slots} must be >= 0")


@dataclass(frozen=True)
class TrainingConfig:
    """Training of the two subnetworks (docs/formulation.md §4)."""

    batch_size: int
    learning_rate: float
    epochs: int
    p_tf_min: float
    p_tf_decay: float
    w_first: float
    w_last: float
    w_handover: float
    handover_window: int
    plateau_factor: float
    plateau_patience: int
    plateau_rtol: float
    plateau_min_scale: float
    seed: int
    mirror_y: bool  # augment the training split with its mirror images y -> -y (relative frame)
    restore_best: bool  # export the weights of the epoch with the lowest median validation position RMSE (else the last epoch's)
    refit_statistics: bool  # a run started from a model (--init) standardises on its own data, the weights re-expressed to match

    def __post_init__(self):
        _need(self.batch_size >= 1 and self.epochs >= 1, "training", "batch_size and epochs must be >= 1")
        _need(0 <= self.p_tf_min <= 1 and self.p_tf_decay > 0, "training", "need 0 <= p_tf_min <= 1 and p_tf_decay > 0")
        _need(0 < self.plateau_factor < 1, "training", "plateau_factor must lie in (0, 1)")


@dataclass(frozen=True)
class WarmConfig:
    """Warm-started solves (docs/formulation.md §5) and the IPOPT option presets they use.

    ``presets`` maps a name to IPOPT options laid over ``[ipopt]`` (stored as sorted pairs so the
    config stays hashable); ``"cold"`` is the empty preset, the paper's comparison with the cold
    start's options. ``preset`` applies to primal guesses, ``dual_preset`` to guesses that carry
    multipliers. ``model`` and ``scene_model`` name the surrogates shipped for this formulation (what the
    command line and :func:`jaxho.simulate` start from unless told; ``""``: none, the cold start) and
    :meth:`source` picks one.
    """

    model: str  # the shipped surrogate of this formulation (a name or a path; "": none): the default start source
    scene_model: str  # ... among obstacles ("": none beats the cold start there)
    fallback_cold: bool
    repair: bool  # project a prediction onto the RK2 model before it starts IPOPT (jaxho.repair)
    repair_iterations: int
    repair_weights: tuple  # sorted (name, weight) pairs: position, attitude, velocity, rate, step, thrust, force, heading
    duals: str  # "none" or "least-squares": multipliers fitted to a start made from trajectories
    preset: str
    dual_preset: str
    presets: tuple
    race: tuple  # per racing start (jaxho.race), the UAV mirror images averaged into the prediction

    def __post_init__(self):
        _need(len(self.race) >= 1, "warm", "race needs at least one start")
        _need(self.repair_iterations >= 1, "warm", f"repair_iterations = {self.repair_iterations} must be >= 1")
        _need(self.duals in ("none", "least-squares"), "warm", f'duals = {self.duals!r} must be "none" or "least-squares"')
        for axes in self.race:
            _need(all(a in ("x", "y") for a in axes) and len(set(axes)) == len(axes), "warm",
                  f"race start {list(axes)} must list distinct axes of 'x', 'y'")
        names = dict(self.presets)
        for which in ("preset", "dual_preset"):
            _need(getattr(self, which) in names, "warm",
                  f"{which} = {getattr(self, which)!r} is not a preset; known: {sorted(names)}")
        _need(names.get("cold", ()) == (), "warm", "the 'cold' preset must stay empty (the cold start's options)")

    def source(self, scenes: bool) -> str | None:
        """The shipped surrogate to start from, obstacle-free or among obstacles (``scenes``); ``None``: the cold start."""
        name = self.scene_model if scenes else self.model
        return name or None

    def options(self, name: str) -> dict[str, Any]:
        table = dict(self.presets)
        if name not in table:
            raise KeyError(f"unknown warm-start preset {name!r}; known: {sorted(table)}")
        return dict(table[name])


@dataclass(frozen=True)
class InferenceConfig:
    """How the surrogate predicts (a runtime setting, not part of a trained model).

    ``reflections``: per robot (``(("uav", axes), ("ugv", axes))``; the TOML gives a table
    ``{uav = [...], ugv = [...]}``, or one list for both), the task's mirror images (``"x"``, ``"y"``:
    reflection about the anchor) whose predictions by that robot's network are reflected back and
    averaged with the task's own, over the group they generate (``["x", "y"]``: 4 predictions per
    task); ``[]`` = the network alone. ``matmul``: the type the
    networks' matrix products read their operands in (``"float32"``, ``"bfloat16"``, or ``"auto"``: bfloat16
    where the hardware multiplies it natively, :func:`jaxho.runtime.resolve_matmul`; products
    accumulate and every other operation stays in float32). ``chunk``: rows (images included) per
    network call; larger batches run in chunks of this many (a power of two). ``fuse``: per robot
    (pairs like ``reflections``; the TOML gives ``{uav = ..., ugv = ...}`` or one number for both)
    the weight ``lam >= 0`` of the kinematic term when the predicted positions are fused with the
    increments the predicted velocities and steps imply (:mod:`jaxho.surrogate.fuse`); 0 = off.
    """

    reflections: tuple
    matmul: str
    chunk: int
    fuse: tuple

    def __post_init__(self):
        _need(self.matmul in MATMUL_CHOICES, "inference", f"matmul = {self.matmul!r}; choose from {list(MATMUL_CHOICES)}")
        _need(self.chunk >= 1 and not self.chunk & (self.chunk - 1), "inference", f"chunk = {self.chunk} must be a power of two")

    def reflections_of(self, robot: str) -> tuple[str, ...]:
        """The mirror images (axis names) averaged into ``robot``'s prediction."""
        return dict(self.reflections)[robot]

    def fuse_of(self, robot: str) -> float:
        """The kinematic weight of ``robot``'s position fusion (0: the network's positions as they are)."""
        return dict(self.fuse)[robot]


@dataclass(frozen=True)
class BenchmarkConfig:
    """The Table 1 benchmark and the demo (docs/formulation.md §7)."""

    n: int
    seed: int
    demo_seed: int
    ood_seed: int
    scene_seed: int  # the scenes of benchmarks/studies/scenes.py (jaxho.sample_scene)
    ood_xy: tuple[float, float]
    ood_uav_z: tuple[float, float]

    def __post_init__(self):
        _need(self.n >= 1, "benchmark", f"n = {self.n} must be >= 1")


@dataclass(frozen=True)
class FidelityConfig:
    """How far a plan is from the continuous dynamics (docs/formulation.md §6): the fine RK4 integration
    that stands in for the continuous ODE and the one-step position error a faithful plan keeps below."""

    substeps: int  # RK4 sub-steps per interval of the fine integration
    tolerance: float  # m: a plan is faithful if every one-step position error is at most this

    def __post_init__(self):
        _need(self.substeps >= 1, "fidelity", f"substeps = {self.substeps} must be >= 1")
        _need(self.tolerance > 0, "fidelity", f"tolerance = {self.tolerance} must be positive")


@dataclass(frozen=True)
class RelabelConfig:
    """Self-consistent labels (docs/formulation.md §3.4, ``jaxho relabel``)."""

    cost_tolerance: float  # a warm optimum replaces the stored label if its cost is at most (1 + this) x the stored

    def __post_init__(self):
        _need(self.cost_tolerance >= 0, "relabel", f"cost_tolerance = {self.cost_tolerance} must be >= 0")


@dataclass(frozen=True)
class ObstaclesConfig:
    """Obstacles (docs/formulation.md §2.1, :mod:`jaxho.obstacles`): vertical cylinders, each robot's
    x-y centre kept ``radius + its own radius`` away (plus ``margin`` in the NLP's rows)."""

    max: int  # obstacle slots of the scene NLP (rows beyond a scene's obstacles are switched off)
    uav_radius: float  # m
    ugv_radius: float  # m
    margin: float  # m added to every inflated radius in the NLP (not in the dense check)
    slack_weight: float  # > 0: each obstacle row gets a slack weighted so in the cost (elastic rows); 0: hard rows
    slack_tol: float  # m^2: an elastic solve whose largest slack exceeds this is no success
    retry_slack_weight: float  # > 0: a failed scene solve is retried from the cold start in the elastic NLP of this weight
    radius: tuple[float, float]  # m: a sampled scene's obstacle radii (jaxho.scenes)
    speed_max: float  # m/s: a sampled moving obstacle's largest speed
    moving_fraction: float  # the chance that a sampled obstacle moves
    start_clear_time: float  # s: a sampled obstacle reaches no start before this
    goal_free_after: float  # s: a sampled obstacle holds no goal after this

    def __post_init__(self):
        _need(self.max >= 1, "obstacles", f"max = {self.max} must be >= 1")
        _need(len(self.radius) == 2 and 0 < self.radius[0] <= self.radius[1], "obstacles",
              f"radius = {list(self.radius)} must be [lo, hi] with 0 < lo <= hi")
        _need(self.speed_max >= 0 and 0 <= self.moving_fraction <= 1, "obstacles",
              "speed_max must be >= 0 and moving_fraction in [0, 1]")
        _need(self.retry_slack_weight >= 0 and self.slack_weight >= 0, "obstacles",
              "slack_weight and retry_slack_weight must be >= 0")
        _need(self.uav_radius >= 0 and self.ugv_radius >= 0 and self.margin >= 0, "obstacles",
              "uav_radius, ugv_radius and margin must be >= 0")


@dataclass(frozen=True)
class ClosedLoopConfig:
    """The simulated flight of a plan (docs/formulation.md §10, :mod:`jaxho.plant`, :mod:`jaxho.tracking`):
    the plant's integration, its disturbances and the feedback that follows a plan between replans."""

    rate: float  # Hz: the plant's RK4 step (the planner's RK2 model is the model, not the plant)
    replan_period: float  # s
    wind_std: tuple[float, float, float]  # N: stationary standard deviation of each wind force component on the UAV
    wind_tau: float  # s: the wind's correlation time (an Ornstein-Uhlenbeck process)
    ugv_force_noise: float  # N: standard deviation of each component of the noise force on the UGV, per plant step
    obstacle_change_rate: float  # 1/s: a moving obstacle turns or changes speed at the events of a Poisson process
    obstacle_turn_max: float  # rad: the largest heading change at an event (uniform)
    uav_q: tuple[float, ...]  # LQR state weights of the UAV's tracking feedback (12, about hover)
    uav_r: float  # LQR input weight (per rotor, N^-2)
    uav_position_error_max: float  # m: the UAV's position error the LQR acts on is shortened to at most this
    uav_velocity_error_max: float  # m/s: ... and its velocity error to at most this
    ugv_kp: float  # 1/s^2: the UGV's position gain
    ugv_kd: float  # 1/s: its velocity gain
    reference_substeps: int  # RK4 sub-steps that fly the plan from its last node to the current time
    handover_tolerance: float  # m: the handover happens when the UAV comes this close to the point above the UGV
    goal_tolerance: float  # m: a mission succeeds with the UAV this close to its goal at the end
    settle_time: float  # s: how long the last plan's goal is held before the goal error is measured
    shift_duals: bool  # a replan's shifted start carries the previous solution's multipliers
    preset: str  # the [warm.presets] options of a replan from the shifted plan
    termination: tuple  # IPOPT options laid over [ipopt] for every replan, warm and cold (sorted pairs)
    ugv_stop_decel: float  # m/s^2: after the handover the UGV brakes at this rate to rest (its new goal)
    obstacle_margin: float  # m: the replans' obstacle margin (replan_planner), in place of obstacles.margin
    latency: object  # "period", "none" or seconds >= 0: from a replan's posing to its adoption (latency_value)
    deadline_iterations: int  # with a fixed latency: a replan that needs more IPOPT iterations misses (0: no budget)
    stop_at_deadline: bool  # each start's solve is stopped at the deadline (IPOPT max_wall_time / max_iter)
    stop_margin: float  # s: the measured deadline's solves stop this much before it (the start's making, IPOPT's own check)
    accept_feasible_at_deadline: bool  # a solve stopped at the deadline whose rows hold to termination.constr_viol_tol is adopted
    hold_ugv: bool  # after the handover a replan from the shifted plan holds the UGV on it (the UAV's NLP alone) where clear
    obstacle_range: float  # m: a replan keeps the rows of the obstacles within this of its start's paths (0: every one)

    def __post_init__(self):
        _need(self.handover_tolerance > 0 and self.goal_tolerance > 0 and self.settle_time >= 0, "closed_loop",
              "handover_tolerance and goal_tolerance must be positive, settle_time >= 0")
        _need(self.ugv_stop_decel > 0, "closed_loop", "ugv_stop_decel must be positive")
        _need(self.uav_position_error_max > 0 and self.uav_velocity_error_max > 0, "closed_loop",
              "uav_position_error_max and uav_velocity_error_max must be positive")
        _need(self.obstacle_margin >= 0, "closed_loop", "obstacle_margin must be >= 0")
        _need(self.obstacle_range >= 0, "closed_loop", "obstacle_range must be >= 0 (0: every obstacle's rows)")
        _need(self.rate >= 100, "closed_loop", f"rate = {self.rate} Hz must be >= 100")
        _need(self.replan_period > 0, "closed_loop", "replan_period must be positive")
        _need(self.deadline_iterations >= 0, "closed_loop", f"deadline_iterations = {self.deadline_iterations} must be >= 0")
        _need(len(self.wind_std) == 3 and min(self.wind_std) >= 0 and self.wind_tau > 0, "closed_loop",
              "wind_std needs three values >= 0 and wind_tau must be positive")
        _need(self.ugv_force_noise >= 0 and self.obstacle_change_rate >= 0 and self.obstacle_turn_max >= 0,
              "closed_loop", "ugv_force_noise, obstacle_change_rate and obstacle_turn_max must be >= 0")
        _need(len(self.uav_q) == 12 and min(self.uav_q) >= 0 and self.uav_r > 0, "closed_loop",
              "uav_q needs 12 weights >= 0 and uav_r must be positive")
        _need(self.ugv_kp >= 0 and self.ugv_kd >= 0 and self.reference_substeps >= 1, "closed_loop",
              "ugv_kp, ugv_kd must be >= 0 and reference_substeps >= 1")


@dataclass(frozen=True)
class SafetyConfig:
    """The safety filter under the tracker (:mod:`jaxho.safety`, docs/formulation.md §10.1): a control barrier on
    each robot's horizontal position against every obstacle, as observed at each plant step."""

    enabled: bool  # the closed loop's default; simulate(safety=False) flies without it
    margin: float  # m: the filter keeps radius + robot radius + this from each centre (a plan's: obstacles.margin)
    range: float  # m: obstacles farther than this from the robot's keep-out circle are not looked at
    gamma: float  # 1/s: how fast the barrier may fall, h' >= -gamma h
    uav_brake: float  # m/s^2: the horizontal braking the UAV's barrier counts on (<= uav_accel_max)
    uav_accel_max: float  # m/s^2: the largest horizontal acceleration the filter commands the UAV
    uav_reaction: float  # s: the UAV's lag from a commanded acceleration to its attitude's (the barrier's reaction distance)
    tilt_max: float  # rad: the largest roll or pitch the filter's UAV command asks for
    ugv_brake: float  # m/s^2: the braking the UGV's barrier counts on (<= ugv.force_max / ugv.mass)
    ugv_reaction: float  # s: the UGV's (its noise force's share of the braking distance)
    turn_speed: float  # m/s: the change of an obstacle's velocity the barrier allows for over its look-ahead
    fallback: str  # a missed replan whose plan in force is no longer clear: "brake" (a braking plan) or "filter" (fly on)
    fallback_horizon: float  # s: how far ahead the plan in force is checked for that
    recovery_time: float  # s: while braking in a fallback, a replan's deadline (the robots wait at rest for it)

    def __post_init__(self):
        _need(self.margin >= 0 and self.range > 0 and self.gamma > 0, "safety",
              "margin must be >= 0, range and gamma positive")
        _need(0 < self.uav_brake <= self.uav_accel_max, "safety", f"uav_brake = {self.uav_brake} must be in (0, uav_accel_max]")
        _need(self.uav_reaction >= 0 and self.ugv_reaction >= 0 and self.ugv_brake > 0, "safety",
              "the reactions must be >= 0 and ugv_brake positive")
        _need(0 < self.tilt_max < 1.5, "safety", f"tilt_max = {self.tilt_max} must be in (0, 1.5) rad")
        _need(self.fallback in ("brake", "filter"), "safety", f"fallback = {self.fallback!r} must be 'brake' or 'filter'")
        _need(self.fallback_horizon > 0 and self.recovery_time > 0, "safety",
              "fallback_horizon and recovery_time must be positive")
        _need(self.turn_speed >= 0, "safety", "turn_speed must be >= 0")


@dataclass(frozen=True)
class CodegenConfig:
    """The NLP's functions as compiled C (:mod:`jaxho.compiled`): on or off, the compiler and its flags."""

    enabled: bool  # false: CasADi's virtual machine (as do JAXHO_CODEGEN=off and JAXHO_CACHE_DIR=off)
    compiler: str  # the C compiler's command (may hold words, e.g. "ccache gcc"); looked up on PATH
    flags: tuple[str, ...]  # its flags ("-fPIC -shared" and the output are added)
    timeout: float  # s: a compile that runs longer is abandoned (the virtual machine serves)
    background: bool  # compile a missing library in a background process and solve in the virtual machine meanwhile

    def __post_init__(self):
        _need(bool(self.compiler.strip()), "codegen", "compiler must name a command")
        _need(isinstance(self.flags, tuple) and all(isinstance(f, str) for f in self.flags), "codegen",
              f"flags = {self.flags!r} must be a list of strings")
        _need(self.timeout > 0, "codegen", f"timeout = {self.timeout} must be positive")


@dataclass(frozen=True)
class CorridorConfig:
    """A scene's cold start through the obstacles (:mod:`jaxho.corridor`, docs/formulation.md §2.1.1): a shortest
    path for each robot on a grid in space and time, meeting where both can."""

    enabled: bool  # false: the straight legs with their nodes pushed out of the obstacles (jaxho.obstacles.push_out)
    grid: float  # m: the cells' size
    pad: float  # m added to every inflated radius (room around the corridor for IPOPT's first steps)
    speed: float  # the fraction of each robot's speed limit it may move between two nodes
    stretch: float  # > 1: the legs' durations are stretched by this where no corridor is found
    tries: int  # durations tried
    pace: float  # the legs last as long as the corridor's paths take at this multiple of nlp.meet_speeds (at least)
    follow: float  # a prediction bent into a corridor (corridor.bend): each node's distance from it, per m of path
    warm: bool  # a surrogate's prediction that passes through an obstacle is bent into the corridor nearest to it

    def __post_init__(self):
        _need(self.grid > 0 and self.pad >= 0, "corridor", "grid must be > 0 and pad >= 0")
        _need(0 < self.speed <= 1, "corridor", f"speed = {self.speed} must be in (0, 1]")
        _need(self.stretch > 1 and self.tries >= 1, "corridor", "stretch must be > 1 and tries >= 1")
        _need(self.follow >= 0 and self.pace > 0, "corridor", "follow must be >= 0 and pace > 0")


@dataclass(frozen=True)
class Config:
    uav: UAVParams
    ugv: UGVParams
    nlp: NLPConfig
    ipopt: IpoptConfig
    tasks: TaskConfig
    data: DataConfig
    surrogate: SurrogateConfig
    training: TrainingConfig
    warm: WarmConfig
    inference: InferenceConfig
    benchmark: BenchmarkConfig
    fidelity: FidelityConfig
    relabel: RelabelConfig
    obstacles: ObstaclesConfig
    closed_loop: ClosedLoopConfig
    safety: SafetyConfig
    codegen: CodegenConfig
    corridor: CorridorConfig
    source: str = field(default="", compare=False)

    def to_dict(self) -> dict[str, Any]:
        d = dataclasses.asdict(self)
        d.pop("source")
        return d

    def fingerprint(self, sections: tuple[str, ...] | None = None) -> str:
        """A short hash of the values of ``sections`` (default all), not of the file they came from.

        A key added later (:data:`_OPTIONAL`) at the value that reproduces the older behaviour is left out,
        so results made before it existed keep their fingerprint."""
        d = self.to_dict()
        if sections is not None:
            d = {k: d[k] for k in sections}
        for section, keys in _FINGERPRINT_NEUTRAL.items():
            for k in keys:
                if section in d and k in d[section] and d[section][k] == _OPTIONAL[section][k]:
                    d[section] = {kk: v for kk, v in d[section].items() if kk != k}
        blob = json.dumps(d, sort_keys=True).encode()
        return hashlib.sha256(blob).hexdigest()[:16]

    def replace(self, **sections: Mapping[str, Any]) -> Config:
        """A copy with some values changed: ``cfg.replace(nlp={"delta_c": 0.0})``."""
        new = {}
        for name, changes in sections.items():
            if name not in _SECTIONS:
                raise ConfigError(f"unknown config section {name!r}; known: {sorted(_SECTIONS)}")
            new[name] = _build(_SECTIONS[name], {**dataclasses.asdict(getattr(self, name)), **changes}, name)
        return dataclasses.replace(self, **new)


_SECTIONS = {"uav": UAVParams, "ugv": UGVParams, "nlp": NLPConfig, "ipopt": IpoptConfig, "tasks": TaskConfig,
             "data": DataConfig, "surrogate": SurrogateConfig, "training": TrainingConfig,
             "warm": WarmConfig, "inference": InferenceConfig, "benchmark": BenchmarkConfig,
             "fidelity": FidelityConfig, "relabel": RelabelConfig, "obstacles": ObstaclesConfig,
             "closed_loop": ClosedLoopConfig, "safety": SafetyConfig, "codegen": CodegenConfig,
             "corridor": CorridorConfig}


def _build(cls, raw: Mapping[str, Any], section: str):
    names = {f.name: f for f in fields(cls)}
    unknown = set(raw) - set(names)
    if unknown:
        raise ConfigError(f"config [{section}]: unknown key(s) {sorted(unknown)}")
    missing = set(names) - set(raw)
    if missing:
        raise ConfigError(f"config [{section}]: missing key(s) {sorted(missing)}")
    vals = {}
    for name, f in names.items():
        v = raw[name]
        kinds = _SCALARS.get(f.type)
        if kinds is not None and (not isinstance(v, kinds) or (f.type != "bool" and isinstance(v, bool))):
            raise ConfigError(f"config [{section}]: {name} = {v!r} must be a{'n' if f.type == 'int' else ''} {f.type}")
        _check_numbers(section, name, f.type, v)
        if cls is WarmConfig and name == "presets":
            vals[name] = _presets(v)
            continue
        if cls is WarmConfig and name == "repair_weights":
            vals[name] = _repair_weights(v, f"config [{section}] repair_weights")
            continue
        if cls is WarmConfig and name == "race":
            if not isinstance(v, (list, tuple)) or not all(isinstance(a, (list, tuple)) for a in v):
                raise ConfigError(f"config [{section}]: race = {v!r} must be a list of lists of axis names")
            vals[name] = tuple(tuple(str(a) for a in axes) for axes in v)
            continue
        if cls is ClosedLoopConfig and name == "termination":
            items = v.items() if isinstance(v, Mapping) else v
            if not isinstance(items, (Iterable,)) or not all(isinstance(i, (list, tuple)) and len(i) == 2 for i in items):
                raise ConfigError(f"config [{section}]: termination = {v!r} must be a table of IPOPT options")
            vals[name] = tuple(sorted((str(k), val) for k, val in items))
            continue
        if cls is ClosedLoopConfig and name == "latency":
            vals[name] = latency_value(v, f"config [{section}] latency")
            continue
        if cls is InferenceConfig and name == "reflections":
            vals[name] = per_robot_reflections(v, f"config [{section}]")
            continue
        if cls is InferenceConfig and name == "fuse":
            vals[name] = per_robot_weights(v, f"config [{section}] fuse")
            continue
        if cls is NLPConfig and name == "phase_breaks":
            if not isinstance(v, (list, tuple)) or not all(isinstance(b, numbers.Integral) and not isinstance(b, bool) for b in v):
                raise ConfigError(f"config [{section}]: phase_breaks = {v!r} must be a list of node indices")
            vals[name] = tuple(int(b) for b in v)
            continue
        if isinstance(v, (list, tuple)):
            v = _tuple(v)
        elif f.type == "float":
            v = float(v)
        elif f.type == "int":
            v = int(v)
        elif f.type == "bool":
            v = bool(v)
        vals[name] = v
    return cls(**vals)


def _build_named(cls, raw: Mapping[str, Any], section: str):
    """:func:`_build`, with a value of another kind than its key's (a string where numbers go, a list in a table's
    place) a :class:`ConfigError` naming the section and the key, not a ``TypeError`` from deep inside."""
    try:
        return _build(cls, raw, section)
    except ConfigError:
        raise
    except (TypeError, ValueError, ArithmeticError, AttributeError) as e:
        frames = [f for f, _ in traceback.walk_tb(e.__traceback__)]
        own = next((f for f in frames if f.f_code is _build.__code__), None)
        checks = any(f.f_code.co_name == "__post_init__" for f in frames)
        key = None if own is None or checks else own.f_locals.get("name")
        what = f"{key} = {raw.get(key)!r} is not a value of its kind" if key else "its values do not fit together"
        raise ConfigError(f"config [{section}]: {what} ({e})") from None


def latency_value(v, where: str = "latency"):
    """A closed loop's latency (docs/formulation.md §10): ``"period"`` (a replan is adopted one replan period after
    it is posed, its deadline judged by the solve's measured wall time), ``"none"`` (the idealised loop: adopted
    at once) or a fixed number of seconds >= 0 (its deadline judged by ``closed_loop.deadline_iterations``).
    Returns the string or a float; anything else is a :class:`ConfigError` naming ``where``."""
    if isinstance(v, str) and v in ("period", "none"):
        return v
    if isinstance(v, numbers.Real) and not isinstance(v, bool) and math.isfinite(v) and v >= 0:
        return float(v)
    why = "is negative" if isinstance(v, numbers.Real) and not isinstance(v, bool) and v < 0 else "is not one"
    raise ConfigError(f'{where} = {v!r} {why}: it must be "period", "none" or a number of seconds >= 0')


def _check_numbers(section: str, name: str, kind: str, v) -> None:
    """A float is finite; a ``tuple[float, ...]`` key is a list of finite numbers (of the fixed length, if the type
    has one). Else a :class:`ConfigError` naming the key."""
    def bad(x) -> bool:
        return isinstance(x, bool) or not isinstance(x, numbers.Real) or not math.isfinite(x)

    if kind == "float" and not math.isfinite(v):
        raise ConfigError(f"config [{section}]: {name} = {v!r} must be a finite number")
    if kind.startswith("tuple[float"):
        n = None if kind.endswith("...]") else kind.count("float")
        if not isinstance(v, (list, tuple)) or (n is not None and len(v) != n) or any(bad(x) for x in v):
            size = f"{n} " if n is not None else ""
            raise ConfigError(f"config [{section}]: {name} = {v!r} must be a list of {size}finite numbers")


#: the Python types a TOML value of a scalar field may have (an int is a float too)
_SCALARS = {"float": (numbers.Real,), "int": (numbers.Integral,), "bool": (bool, np.bool_), "str": (str,)}


#: what ``[warm] repair_weights`` weighs (jaxho.repair.weights)
REPAIR_WEIGHTS = ("attitude", "force", "heading", "position", "rate", "step", "thrust", "velocity")


def _repair_weights(v, where: str) -> tuple:
    """``{name: weight}`` over :data:`REPAIR_WEIGHTS`, each a finite number > 0 -> sorted pairs."""
    table = dict(v.items() if isinstance(v, Mapping) else v)
    if set(table) != set(REPAIR_WEIGHTS):
        raise ConfigError(f"{where} must name each of {list(REPAIR_WEIGHTS)}, got {sorted(map(str, table))}")
    for k, w in table.items():
        if isinstance(w, bool) or not isinstance(w, numbers.Real) or not math.isfinite(w) or w <= 0:
            raise ConfigError(f"{where}: {k} = {w!r} must be a finite number > 0")
    return tuple(sorted((str(k), float(w)) for k, w in table.items()))


def _presets(v) -> tuple:
    """``{name: {option: value}}`` (or its pairs form) -> sorted, hashable pairs."""
    items = v.items() if isinstance(v, Mapping) else v
    out = []
    for name, opts in items:
        opts = opts.items() if isinstance(opts, Mapping) else opts
        out.append((str(name), tuple(sorted((str(k), val) for k, val in opts))))
    return tuple(sorted(out))


#: the surrogate's two networks, in the order their reflections are stored
SURROGATE_ROBOTS = ("uav", "ugv")
#: the mirror images the surrogate knows (``jaxho.surrogate.features.MIRRORS``)
REFLECTION_AXES = ("x", "y")


def _robot_table(v, what: str, one: str) -> dict:
    """A mapping (or its pairs form) that names each of :data:`SURROGATE_ROBOTS` as a dict; else a
    clear error (``what``: the setting, ``one``: what a single value for both robots is)."""
    try:
        table = dict(v.items() if isinstance(v, Mapping) else v)
    except (TypeError, ValueError):
        table = {}
    if set(table) != set(SURROGATE_ROBOTS):
        raise ConfigError(f"{what} must name each of {list(SURROGATE_ROBOTS)} "
                         f"(or be one {one} for both), got {sorted(map(str, table))}")
    return table


def per_robot_reflections(v, where: str = "config [inference]") -> tuple:
    """``[axes]`` (both robots), ``{robot: [axes]}`` (both named) or its pairs form -> ``((robot, axes), ...)``,
    each ``axes`` distinct names from :data:`REFLECTION_AXES`."""
    if isinstance(v, Mapping) or (isinstance(v, (list, tuple)) and v and all(isinstance(p, (list, tuple)) for p in v)):
        table = _robot_table(v, f"{where}: reflections", "list")
    elif isinstance(v, (list, tuple)):
        table = dict.fromkeys(SURROGATE_ROBOTS, v)
    else:
        raise ConfigError(f"{where}: reflections must be a list of axis names or a table "
                         f"{{uav = [...], ugv = [...]}}, got {v!r}")
    out = []
    for robot in SURROGATE_ROBOTS:
        axes = table[robot]
        if isinstance(axes, str) or not isinstance(axes, (list, tuple)):
            raise ConfigError(f"{where}: reflections of the {robot} must be a list, got {axes!r}")
        bad = [a for a in axes if a not in REFLECTION_AXES]
        if bad or len(set(axes)) != len(axes):
            raise ConfigError(f"{where}: reflections of the {robot} must be distinct names from "
                             f"{list(REFLECTION_AXES)}, got {list(axes)}")
        out.append((robot, tuple(axes)))
    return tuple(out)


def per_robot_weights(v, where: str = "config [inference] fuse") -> tuple:
    """One number (both robots), ``{robot: number}`` (both named) or its pairs form ->
    ``((robot, float), ...)``, each finite and ``>= 0``."""
    if isinstance(v, (Mapping, list, tuple)):
        table = _robot_table(v, f"{where}:", "number")
    else:
        table = dict.fromkeys(SURROGATE_ROBOTS, v)
    out = []
    for robot in SURROGATE_ROBOTS:
        w = table[robot]
        if isinstance(w, bool) or not isinstance(w, (int, float)) or not np.isfinite(w) or w < 0:
            raise ConfigError(f"{where}: the {robot}'s weight must be a finite number >= 0, got {w!r}")
        out.append((robot, float(w)))
    return tuple(out)


def config_from_dict(raw: Mapping[str, Any], source: str = "<dict>") -> Config:
    """Build a :class:`Config` from a nested mapping (the TOML's structure)."""
    unknown = set(raw) - set(_SECTIONS)
    if unknown:
        raise ConfigError(f"config: unknown section(s) {sorted(unknown)}")
    missing = set(_SECTIONS) - set(raw)
    if missing:
        raise ConfigError(f"config: missing section(s) {sorted(missing)}")
    return Config(**{name: _build_named(cls, raw[name], name) for name, cls in _SECTIONS.items()}, source=source)


#: keys added after results were first stored, with the value that reproduces the older behaviour
_OPTIONAL: dict[str, dict[str, Any]] = {"training": {"mirror_y": False, "restore_best": False,
                                                     "refit_statistics": False},
                                        "nlp": {"substeps": 1, "mesh": "per-node", "handover_node": 20, "phase_breaks": (),
                                                "cost_weighting": "nodes", "meet_speeds": (1.0, 0.5)},
                                        "data": {"scene_empty_fraction": 0.2},
                                        "surrogate": {"obstacle_slots": 0, "obstacle_sides": False},
                                        "obstacles": {"retry_slack_weight": 0.0}}
#: of those, the keys a fingerprint leaves out at that value (stores made before ``nlp.substeps`` keep theirs)
_FINGERPRINT_NEUTRAL: dict[str, tuple[str, ...]] = {"nlp": ("substeps", "mesh", "handover_node", "phase_breaks",
                                                              "cost_weighting", "meet_speeds"), "data": ("scene_empty_fraction",),
                                                      "surrogate": ("obstacle_slots", "obstacle_sides"),
                                                      "obstacles": ("retry_slack_weight",)}

#: how to use a result, not what it was made with: a stored config takes these from today's defaults
RUNTIME_SECTIONS = ("warm", "inference", "benchmark", "fidelity", "relabel", "closed_loop", "safety", "codegen",
                    "corridor")


def config_from_stored(stored: Mapping[str, Any], source: str = "<stored>", runtime: Config | None = None) -> Config:
    """The config recorded beside a result (a store, a model): its own sections, with the runtime
    sections and any section added to jaxho after it was made taken from ``runtime`` (default
    ``configs/default.toml``)."""
    raw = (runtime or load_config()).to_dict()
    for k, v in stored.items():
        if k not in RUNTIME_SECTIONS:
            raw[k] = {**_OPTIONAL.get(k, {}), **v}
    return config_from_dict(raw, source=source)


def _read_toml(path: Path) -> dict[str, Any]:
    if not path.is_file():
        raise ConfigError(f"config file not found: {path}")
    try:
        with open(path, "rb") as fh:
            return tomllib.load(fh)
    except tomllib.TOMLDecodeError as e:
        raise ConfigError(f"config file {path} is not valid TOML: {e}") from None


def overlay(base: Mapping[str, Any], over: Mapping[str, Any]) -> dict[str, Any]:
    """The config mapping ``base`` with the sections and keys that ``over`` gives replaced.

    A key whose value is a table in both (``[warm.presets]``, ``[inference] reflections`` and
    ``fuse``) is merged one level deep: ``over``'s entries replace ``base``'s of the same name
    (a preset named in ``over`` replaces that whole preset). Unknown sections are errors here,
    unknown keys when the config is built.
    """
    out = {k: dict(v) for k, v in base.items()}
    for section, values in over.items():
        if section not in _SECTIONS:
            raise ConfigError(f"config: unknown section [{section}]; known: {sorted(_SECTIONS)}")
        if not isinstance(values, Mapping):
            raise ConfigError(f"config: [{section}] must be a table, got {values!r}")
        merged = out.setdefault(section, {})
        for k, v in values.items():
            old = merged.get(k)
            merged[k] = {**old, **v} if isinstance(v, Mapping) and isinstance(old, Mapping) else v
    return out


def load_config(path: str | Path | None = None) -> Config:
    """Load a config; ``None`` gives ``configs/default.toml``. Any other file is laid over the
    defaults (:func:`overlay`), so it needs to hold only what it changes. A bare name that is no file
    here (``"per-node"``, ``"paper-literal"``, ``"scenes"``) is the shipped ``configs/NAME.toml``,
    so the named configs load from an installed wheel too."""
    path = Path(path) if path is not None else DEFAULT_CONFIG
    if not path.exists() and not path.suffix and len(path.parts) == 1:
        shipped = DEFAULT_CONFIG.parent / f"{path.name}.toml"
        if not shipped.is_file():
            names = sorted(q.stem for q in DEFAULT_CONFIG.parent.glob("*.toml"))
            raise ConfigError(f"no config file {path} and no shipped config of that name (shipped: {', '.join(names)})")
        path = shipped
    raw = _read_toml(path)
    if path.resolve() != DEFAULT_CONFIG.resolve():
        raw = overlay(_read_toml(DEFAULT_CONFIG), raw)
    return config_from_dict(raw, source=str(path))
