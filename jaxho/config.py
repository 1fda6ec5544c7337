"""Configuration: frozen dataclasses loaded from ``configs/*.toml``.

Every number of the models, the NLP and the task distribution lives in the TOML file; the code reads
it from here. Unknown or missing keys are errors that name the key, so a typo cannot silently fall
back to a default.
"""

from __future__ import annotations

import dataclasses
import hashlib
import json
import tomllib
from collections.abc import Mapping
from dataclasses import dataclass, field, fields
from pathlib import Path
from typing import Any

import numpy as np

DEFAULT_CONFIG = Path(__file__).resolve().parents[1] / "configs" / "default.toml"


def _tuple(x) -> tuple:
    return tuple(v if isinstance(v, str) else float(v) for v in x)


@dataclass(frozen=True)
class UAVParams:
    """Quadrotor parameters (SPEC section 1). Boxes are over ``[p, xi, v, w_B]``."""

    g: float
    mass: float
    inertia: tuple[float, float, float]
    arm: float
    c_tau: float
    thrust_min: float
    thrust_max: float
    state_min: tuple[float, ...]
    state_max: tuple[float, ...]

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


@dataclass(frozen=True)
class NLPConfig:
    """The handover NLP (SPEC section 2)."""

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
    """The task distribution (SPEC section 3)."""

    xy: tuple[float, float]
    uav_z: tuple[float, float]


@dataclass(frozen=True)
class DataConfig:
    """Expert data generation and splitting (SPEC section 3)."""

    n_success: int
    seed: int
    chunk: int
    commit_every: int
    commit_seconds: float
    split: tuple[float, float, float]
    split_seed: int


@dataclass(frozen=True)
class SurrogateConfig:
    """The encoder-decoder LSTM (SPEC section 4)."""

    hidden: int
    layers: int
    encoder_hidden: int
    std_floor: float


@dataclass(frozen=True)
class TrainingConfig:
    """Training of the two subnetworks (SPEC section 4)."""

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


@dataclass(frozen=True)
class WarmConfig:
    """Warm-started solves (SPEC section 5) and the IPOPT option presets they use.

    ``presets`` maps a name to IPOPT options laid over ``[ipopt]`` (stored as sorted pairs so the
    config stays hashable); ``"cold"`` is the empty preset, the paper's comparison with the cold
    start's options. ``preset`` applies to primal guesses, ``dual_preset`` to guesses that carry
    multipliers.
    """

    fallback_cold: bool
    preset: str
    dual_preset: str
    presets: tuple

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
    networks' matrix products read their operands in (``"float32"`` or ``"bfloat16"``; products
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

    def reflections_of(self, robot: str) -> tuple[str, ...]:
        """The mirror images (axis names) averaged into ``robot``'s prediction."""
        return dict(self.reflections)[robot]

    def fuse_of(self, robot: str) -> float:
        """The kinematic weight of ``robot``'s position fusion (0: the network's positions as they are)."""
        return dict(self.fuse)[robot]


@dataclass(frozen=True)
class BenchmarkConfig:
    """The Table 1 benchmark and the demo (SPEC section 7)."""

    n: int
    seed: int
    demo_seed: int
    ood_seed: int
    ood_xy: tuple[float, float]
    ood_uav_z: tuple[float, float]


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
    source: str = field(default="", compare=False)

    def to_dict(self) -> dict[str, Any]:
        d = dataclasses.asdict(self)
        d.pop("source")
        return d

    def fingerprint(self, sections: tuple[str, ...] | None = None) -> str:
        """A short hash of the values of ``sections`` (default all), not of the file they came from."""
        d = self.to_dict()
        if sections is not None:
            d = {k: d[k] for k in sections}
        blob = json.dumps(d, sort_keys=True).encode()
        return hashlib.sha256(blob).hexdigest()[:16]

    def replace(self, **sections: Mapping[str, Any]) -> Config:
        """A copy with some values changed: ``cfg.replace(nlp={"delta_c": 0.0})``."""
        new = {}
        for name, changes in sections.items():
            if name not in _SECTIONS:
                raise KeyError(f"unknown config section {name!r}; known: {sorted(_SECTIONS)}")
            new[name] = _build(_SECTIONS[name], {**dataclasses.asdict(getattr(self, name)), **changes}, name)
        return dataclasses.replace(self, **new)


_SECTIONS = {"uav": UAVParams, "ugv": UGVParams, "nlp": NLPConfig, "ipopt": IpoptConfig, "tasks": TaskConfig,
             "data": DataConfig, "surrogate": SurrogateConfig, "training": TrainingConfig,
             "warm": WarmConfig, "inference": InferenceConfig, "benchmark": BenchmarkConfig}


def _build(cls, raw: Mapping[str, Any], section: str):
    names = {f.name: f for f in fields(cls)}
    unknown = set(raw) - set(names)
    if unknown:
        raise KeyError(f"config [{section}]: unknown key(s) {sorted(unknown)}")
    missing = set(names) - set(raw)
    if missing:
        raise KeyError(f"config [{section}]: missing key(s) {sorted(missing)}")
    vals = {}
    for name, f in names.items():
        v = raw[name]
        if cls is WarmConfig and name == "presets":
            vals[name] = _presets(v)
            continue
        if cls is InferenceConfig and name == "reflections":
            vals[name] = per_robot_reflections(v, f"config [{section}]")
            continue
        if cls is InferenceConfig and name == "fuse":
            vals[name] = per_robot_weights(v, f"config [{section}] fuse")
            continue
        if isinstance(v, (list, tuple)):
            v = _tuple(v)
        elif f.type in ("float",) and isinstance(v, int):
            v = float(v)
        vals[name] = v
    obj = cls(**vals)
    _check(obj, section)
    return obj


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
        raise ValueError(f"{what} must name each of {list(SURROGATE_ROBOTS)} "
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
        raise ValueError(f"{where}: reflections must be a list of axis names or a table "
                         f"{{uav = [...], ugv = [...]}}, got {v!r}")
    out = []
    for robot in SURROGATE_ROBOTS:
        axes = table[robot]
        if isinstance(axes, str) or not isinstance(axes, (list, tuple)):
            raise ValueError(f"{where}: reflections of the {robot} must be a list, got {axes!r}")
        bad = [a for a in axes if a not in REFLECTION_AXES]
        if bad or len(set(axes)) != len(axes):
            raise ValueError(f"{where}: reflections of the {robot} must be distinct names from "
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
            raise ValueError(f"{where}: the {robot}'s weight must be a finite number >= 0, got {w!r}")
        out.append((robot, float(w)))
    return tuple(out)


def _check(obj, section: str) -> None:
    if isinstance(obj, UAVParams):
        if len(obj.state_min) != 12 or len(obj.state_max) != 12 or len(obj.inertia) != 3:
            raise ValueError("config [uav]: state_min/state_max need 12 entries and inertia 3")
    if isinstance(obj, UGVParams):
        if len(obj.state_min) != 4 or len(obj.state_max) != 4:
            raise ValueError("config [ugv]: state_min/state_max need 4 entries")
    if isinstance(obj, NLPConfig):
        if len(obj.state_weight) != 12:
            raise ValueError("config [nlp]: state_weight needs 12 entries")
        if obj.boundary not in ("bounds", "equalities"):
            raise ValueError(f"config [nlp]: boundary must be 'bounds' or 'equalities', got {obj.boundary!r}")
        if not 0 < obj.dt_min < obj.dt_max:
            raise ValueError("config [nlp]: need 0 < dt_min < dt_max")
        if obj.delta_c < 0 or obj.nu_max <= 0:
            raise ValueError("config [nlp]: need delta_c >= 0 and nu_max > 0")
    if isinstance(obj, DataConfig):
        if len(obj.split) != 3 or abs(sum(obj.split) - 1.0) > 1e-9 or min(obj.split) < 0:
            raise ValueError("config [data]: split needs three non-negative fractions summing to 1")
        if obj.chunk < 1 or obj.commit_every < 1 or obj.n_success < 1:
            raise ValueError("config [data]: chunk, commit_every and n_success must be >= 1")
    if isinstance(obj, WarmConfig):
        names = dict(obj.presets)
        for which in ("preset", "dual_preset"):
            if getattr(obj, which) not in names:
                raise ValueError(f"config [warm]: {which} = {getattr(obj, which)!r} is not a preset; "
                                 f"known: {sorted(names)}")
        if names.get("cold", ()) != ():
            raise ValueError("config [warm]: the 'cold' preset must stay empty (the cold start's options)")
    if isinstance(obj, InferenceConfig):
        if obj.matmul not in MATMUL_TYPES:
            raise ValueError(f"config [inference]: matmul = {obj.matmul!r}; choose from {list(MATMUL_TYPES)}")
        if obj.chunk < 1 or obj.chunk & (obj.chunk - 1):
            raise ValueError(f"config [inference]: chunk = {obj.chunk} must be a power of two")
    for lo, hi, what in _boxes(obj):
        if np.any(np.asarray(lo) > np.asarray(hi)):
            raise ValueError(f"config [{section}]: {what} has a lower bound above its upper bound")


def _boxes(obj):
    if isinstance(obj, UAVParams):
        yield obj.state_min, obj.state_max, "state box"
        yield obj.thrust_min, obj.thrust_max, "thrust box"
    if isinstance(obj, UGVParams):
        yield obj.state_min, obj.state_max, "state box"
        yield obj.force_min, obj.force_max, "force box"
        yield obj.zeta_min, obj.zeta_max, "zeta box"


def config_from_dict(raw: Mapping[str, Any], source: str = "<dict>") -> Config:
    """Build a :class:`Config` from a nested mapping (the TOML's structure)."""
    unknown = set(raw) - set(_SECTIONS)
    if unknown:
        raise KeyError(f"config: unknown section(s) {sorted(unknown)}")
    missing = set(_SECTIONS) - set(raw)
    if missing:
        raise KeyError(f"config: missing section(s) {sorted(missing)}")
    return Config(**{name: _build(cls, raw[name], name) for name, cls in _SECTIONS.items()}, source=source)


#: keys added after results were first stored, with the value that reproduces the older behaviour
_OPTIONAL: dict[str, dict[str, Any]] = {"training": {"mirror_y": False, "restore_best": False}}

#: the operand types of the surrogate's matrix products (``[inference] matmul``)
MATMUL_TYPES = ("float32", "bfloat16")

#: how to use a result, not what it was made with: a stored config takes these from today's defaults
RUNTIME_SECTIONS = ("warm", "inference", "benchmark")


def config_from_stored(stored: Mapping[str, Any], source: str = "<stored>") -> Config:
    """The config recorded beside a result (a store, a model): its own sections, with the runtime
    sections and any section added to jaxho after it was made taken from ``configs/default.toml``."""
    raw = load_config().to_dict()
    for k, v in stored.items():
        if k not in RUNTIME_SECTIONS:
            raw[k] = {**_OPTIONAL.get(k, {}), **v}
    return config_from_dict(raw, source=source)


def load_config(path: str | Path | None = None) -> Config:
    """Load a config; ``None`` gives ``configs/default.toml``."""
    path = Path(path) if path is not None else DEFAULT_CONFIG
    if not path.is_file():
        raise FileNotFoundError(f"config file not found: {path}")
    with open(path, "rb") as fh:
        raw = tomllib.load(fh)
    return config_from_dict(raw, source=str(path))
