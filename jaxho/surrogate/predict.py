"""Warm-start inference: ``Surrogate.load(path).predict(tasks)``, jitted and batched."""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np
from flax import nnx

from ..config import Config, config_from_stored, per_robot_reflections, per_robot_weights
from ..cost import symmetric_axes
from ..handover import distance_sq
from ..resources import model_path
from ..runtime import enable_compilation_cache, resolve_matmul
from ..states import COLUMNS, D_Y, DT_COL, position_rmse, rms
from ..tasks import SLICES, validate_tasks
from .checkpoint import CheckpointError, assign, load_model, weights_fingerprint
from .features import (
    Normalizer,
    anchor,
    encoder_input,
    first_token,
    input_dim,
    reflect,
    reflect_obstacles,
    reflection_group,
    split_targets,
    target_signs,
    with_windings,
)
from .fuse import fuse_positions
from .model import ROBOTS, abstract_models, use_matmul

#: the shipped model's directory (``models/default``; package data in an installed wheel)
DEFAULT_MODEL = model_path("default")


@dataclass
class Prediction:
    """Absolute-frame trajectories for ``n`` tasks; node 0 is the task's start, node ``N`` its goal.

    ``dt`` is the mean of the two networks' step predictions, clipped to the dt box; ``handover_index``
    is ``argmin_k`` of the predicted squared handover distance ``distance_sq (n, N)`` (of the
    positions after fusion, where ``[inference] fuse`` asks for it).
    """

    tasks: np.ndarray
    x_uav: np.ndarray  # (n, N+1, 12)
    x_ugv: np.ndarray  # (n, N+1, 4)
    dt: np.ndarray  # (n, N)
    dt_uav: np.ndarray
    dt_ugv: np.ndarray
    distance_sq: np.ndarray  # (n, N)
    handover_index: np.ndarray  # (n,)
    lam_x: np.ndarray | None = None  # (n, n_w) multiplier guesses, where the source has them
    lam_g: np.ndarray | None = None  # (n, n_g)

    def __len__(self):
        return len(self.tasks)

    def __getitem__(self, i: int) -> Prediction:
        s = slice(i, i + 1) if isinstance(i, (int, np.integer)) else i
        return Prediction(*(None if getattr(self, f) is None else getattr(self, f)[s]
                            for f in self.__dataclass_fields__))


def prediction_from_targets(tasks: np.ndarray, Y: np.ndarray, dt_uav: np.ndarray, dt_ugv: np.ndarray,
                            cfg: Config, lam_x=None, lam_g=None, fuse: Mapping[str, float] | None = None) -> Prediction:
    """Relative-frame targets ``Y (n, N, 17)`` of ``tasks`` -> an absolute-frame :class:`Prediction`.

    The anchor is added back, node 0 is the task's start and node ``N`` its goal, ``dt`` the clipped mean of the two step
    predictions; ``fuse`` (``{robot: lam}``) fuses each robot's positions with its velocities' increments over
    ``dt`` (:func:`~jaxho.surrogate.fuse.fuse_positions`, ends held); the handover index is the argmin of the
    predicted squared handover distance.
    """
    N = cfg.nlp.horizon
    xa, xg, _ = split_targets(Y, anchor(tasks))
    xa[:, 0], xg[:, 0] = tasks[:, SLICES["uav_start"]], tasks[:, SLICES["ugv_start"]]  # known: the task's
    xa = np.concatenate([xa, tasks[:, None, SLICES["uav_goal"]]], axis=1)
    xg = np.concatenate([xg, tasks[:, None, SLICES["ugv_goal"]]], axis=1)
    dt = np.clip(0.5 * (dt_uav + dt_ugv), cfg.nlp.dt_min, cfg.nlp.dt_max)
    for robot, x in (("uav", xa), ("ugv", xg)):
        lam = (fuse or {}).get(robot, 0.0)
        if lam > 0:
            pos, vel = COLUMNS[robot]["position"], COLUMNS[robot]["velocity"]
            x[..., pos] = fuse_positions(x[..., pos], x[..., vel], dt, lam)
    d = np.asarray(distance_sq(xa[:, :N], xg[:, :N], cfg.nlp.handover_height))
    return Prediction(tasks, xa, xg, dt, dt_uav, dt_ugv, d, np.argmin(d, axis=1), lam_x, lam_g)


class Surrogate:
    """Both trained subnetworks with their normalisation statistics and config."""

    def __init__(self, models: dict, norm_tau: Normalizer, norm_y: Normalizer, cfg: Config, meta: dict,
                 path: Path | None = None):
        self.cfg, self.meta, self.path = cfg, meta, path
        self.norm_tau, self.norm_y = norm_tau, norm_y
        graphs, states = {}, {}
        for r, m in models.items():
            graphs[r], states[r] = nnx.split(m)
        self._states = states

        def run(robot, state, tau, in0, matmul):
            model = use_matmul(nnx.merge(graphs[robot], state), matmul)
            teacher = jnp.zeros((tau.shape[0], cfg.nlp.horizon, len(ROBOTS[robot])), tau.dtype)
            return model(tau, in0, teacher, 0.0, jax.random.key(0))

        self._run = jax.jit(run, static_argnames=("robot", "matmul"))

    @classmethod
    def load(cls, path: str | Path | None = None, cfg: Config | None = None) -> Surrogate:
        """Load a model: ``None`` is the shipped ``"default"``, a bare name another shipped model
        (:func:`jaxho.resources.shipped_models`), anything else a model directory. ``cfg``: the config whose runtime
        sections (``[inference]``: mirror images, fusion, products) the model predicts with (default
        ``configs/default.toml``; e.g. ``load_config("per-node")`` for the per-node model's own fusion weights).

        Turns on JAX's persistent compilation cache (:func:`jaxho.runtime.enable_compilation_cache`),
        so a process after the first does not compile the networks again, and compiles what a warm start of
        one task runs (:meth:`warm_up`).
        """
        path = model_path(path)
        weights, meta = load_model(path)
        enable_compilation_cache()
        try:
            cfg = config_from_stored(meta["config"], source=f"{path}/meta.json", runtime=cfg)
            norm_tau, norm_y = Normalizer.from_dict(meta["norm_tau"]), Normalizer.from_dict(meta["norm_y"])
        except (KeyError, ValueError, TypeError) as e:
            raise CheckpointError(f"{path}/meta.json is incomplete or malformed: {e}") from e
        d_in = input_dim(cfg.nlp, cfg.surrogate.obstacle_slots, cfg.surrogate.obstacle_sides)
        if norm_tau.mean.shape != (d_in,) or norm_y.mean.shape != (D_Y,):
            raise CheckpointError(f"{path}: normalisation statistics have shapes {norm_tau.mean.shape}, "
                                  f"{norm_y.mean.shape}; expected {(d_in,)}, {(D_Y,)} for its objective")
        models = abstract_models(cfg)
        for r, m in models.items():
            if r not in weights:
                raise CheckpointError(f"{path}: weights of the {r} network are missing")
            assign(m, weights[r], f"{path}: the config in meta.json does not fit weights/ ({r} network)")
        sur = cls(models, norm_tau, norm_y, cfg, meta, path.resolve())
        sur.fingerprint = weights_fingerprint(weights)
        sur.warm_up()
        return sur

    def warm_up(self) -> None:
        """Compile what a warm start of one task runs: the networks for one task (with the configured mirror images)
        and the guess's input fitter (:func:`jaxho.guess.prepare`). :meth:`load` does it, so that the first warm
        start of a process costs what the later ones do; with JAX's persistent cache filled, it is a fraction of a
        second of :meth:`load`."""
        from ..guess import prepare
        from ..tasks import sample_task

        self.predict(sample_task(0, 0, self.cfg)[None])
        prepare(self.cfg)

    #: a hash of the weights (:func:`~jaxho.surrogate.checkpoint.weights_fingerprint`); set by :meth:`load`
    fingerprint: str | None = None

    @property
    def relabel_round(self) -> int:
        """0 for a model trained on cold-start labels, r for one trained on the labels of the r-th
        relabelling (``jaxho relabel``, docs/formulation.md §3.4); recorded in ``meta.json``."""
        return int(self.meta.get("relabel_round", 0))

    @property
    def obstacle_slots(self) -> int:
        """How many obstacles the networks see (``[surrogate] obstacle_slots``): 0 for an obstacle-free model."""
        return int(self.cfg.surrogate.obstacle_slots)

    @property
    def reflections(self) -> dict[str, tuple[str, ...]]:
        """The mirror images each network averages by default: ``[inference] reflections``, cut to the
        axes the model's objective is symmetric about (:func:`jaxho.cost.symmetric_axes`)."""
        return self._reflections(None)

    def predict(self, tasks, reflections=None, matmul: str | None = None, fuse=None, obstacles=None) -> Prediction:
        """Predict ``(n, 32)`` (or one ``(32,)``) tasks; tasks are validated against the state boxes.

        ``obstacles`` (a scenes model, :attr:`obstacle_slots` > 0): one ``(m, 5)`` array of rows
        ``[x, y, radius, vx, vy]`` for every task, an ``(n, m, 5)`` array or a sequence of ``n`` arrays;
        ``None`` is an empty world. An obstacle-free model given obstacles raises ``ValueError``.

        ``reflections`` (default ``[inference] reflections``): the mirror images of each task that
        are predicted too, reflected back and averaged with its own prediction (see
        :func:`~jaxho.surrogate.features.reflection_group`); ``()`` is the network alone. One
        sequence of axis names applies to both networks; a mapping ``{"uav": ..., "ugv": ...}`` sets
        them per network (a network it leaves out keeps the configured images).
        ``matmul`` (default ``[inference] matmul``): ``"float32"`` or ``"bfloat16"``, the operand
        type of the networks' matrix products, or ``"auto"``: bfloat16 where the hardware has native
        bfloat16 units (:func:`jaxho.runtime.resolve_matmul`). ``fuse`` (default ``[inference] fuse``): the weight of
        the kinematic term when each network's positions are fused with its velocities and steps
        (:mod:`~jaxho.surrogate.fuse`); one number for both, a mapping for one or both, 0 = the
        network's positions as they are.
        """
        matmul = resolve_matmul(self.cfg.inference.matmul if matmul is None else matmul)
        fuse = self._fuse(fuse)
        tasks = np.asarray(tasks, dtype=np.float64)
        if tasks.ndim == 1:
            tasks = tasks[None]
        tasks = validate_tasks(tasks, self.cfg)
        groups = {r: reflection_group(axes) for r, axes in self._reflections(reflections).items()}
        n = len(tasks)
        N = self.cfg.nlp.horizon
        slots = self.obstacle_slots
        obs = self._obstacles(obstacles, tasks)
        if slots and self.cfg.surrogate.obstacle_sides:  # the sides the cold start's corridors take (an empty world: none)
            obs = with_windings(tasks, np.zeros((n, slots, 5)) if obs is None else obs, self.cfg)
        size = 1 << max(0, (n - 1).bit_length())  # pad to a power of two: few compiled shapes
        pad = np.concatenate([tasks, np.repeat(tasks[-1:], size - n, axis=0)]) if size > n else tasks
        if obs is not None:
            obs = np.concatenate([obs, np.repeat(obs[-1:], size - n, axis=0)]) if size > n else obs
        images = {(): pad}  # the mirror images share the anchor, so the relative frame is common
        ob_images = {(): obs}
        std, mean = self.norm_y.std, self.norm_y.mean
        Y = np.zeros((size, N, D_Y))
        dts = {}
        for r, cols in ROBOTS.items():
            group = groups[r]
            for axes in group:
                if axes not in images:
                    images[axes] = reflect(images[axes[:-1]], axis=axes[-1])
                    ob_images[axes] = (None if obs is None else
                                       reflect_obstacles(images[axes[:-1]], ob_images[axes[:-1]], axes[-1]))
            stacked = np.concatenate([images[axes] for axes in group])
            ob_stacked = None if obs is None else np.concatenate([ob_images[axes] for axes in group])
            tau = self.norm_tau(encoder_input(stacked, self.cfg.nlp, ob_stacked, slots)).astype(np.float32)
            in0 = first_token(stacked, self.norm_y)[:, cols].astype(np.float32)
            chunk = min(len(stacked), self.cfg.inference.chunk)  # both powers of two (or fewer rows than one chunk)
            o = np.concatenate([np.asarray(self._run(r, self._states[r], tau[i:i + chunk], in0[i:i + chunk], matmul))
                                for i in range(0, len(stacked), chunk)])
            o = o.astype(np.float64).reshape(len(group), size, N, len(cols))
            # reflect each image's prediction back (a sign per target entry), then average the images
            signs = np.array([np.prod([target_signs(a)[cols[:-1]] for a in axes] or [np.ones(len(cols) - 1)], axis=0)
                              for axes in group])
            Y[..., cols[:-1]] = ((o[..., :-1] * std[cols[:-1]] + mean[cols[:-1]]) * signs[:, None, None, :]).mean(0)
            dts[r] = (o[..., -1] * std[DT_COL] + mean[DT_COL]).mean(0)
        return prediction_from_targets(tasks, Y[:n], dts["uav"][:n], dts["ugv"][:n], self.cfg, fuse=fuse)

    def _obstacles(self, obstacles, tasks: np.ndarray) -> np.ndarray | None:
        """``predict``'s ``obstacles`` -> ``(n, slots, 5)`` padded rows (``None``: no obstacles), each
        task's checked by :func:`jaxho.obstacles.validate_obstacles`."""
        if obstacles is None:
            return None
        from ..obstacles import validate_obstacles
        from .features import _per_task

        n = len(tasks)
        try:
            per = _per_task(obstacles, n)
        except (TypeError, ValueError) as e:
            raise ValueError(f"obstacles must be one (m, 5) array, an (n, m, 5) array or n arrays (m_i, 5): {e}") from None
        per = [p[~np.all(p == 0, axis=1)] for p in per]  # all-zero rows: padding
        if not any(len(p) for p in per):
            return None
        if not self.obstacle_slots:
            raise ValueError("this model was trained without obstacles ([surrogate] obstacle_slots = 0): it cannot "
                             "take them; load a scenes model (e.g. Surrogate.load('per-node-scenes'), the per-node formulation's) "
                             "or predict without obstacles")
        out = np.zeros((n, self.obstacle_slots, 5))
        for i, p in enumerate(per):
            if len(p) > self.obstacle_slots:
                raise ValueError(f"task {i} has {len(p)} obstacles, more than this model's {self.obstacle_slots} slots")
            out[i, :len(p)] = validate_obstacles(p, tasks[i], self.cfg) if len(p) else p
        return out

    def _fuse(self, fuse) -> dict[str, float]:
        """``predict``'s ``fuse`` -> ``{robot: lam}``."""
        return self._per_network(fuse, self.cfg.inference.fuse, "fuse", lambda v: per_robot_weights(v, "predict fuse"))

    def _reflections(self, reflections) -> dict[str, tuple[str, ...]]:
        """``predict``'s ``reflections`` -> ``{robot: axes}``."""
        if isinstance(reflections, str):
            raise ValueError(f"reflections must be a sequence of axis names, got the string {reflections!r}")
        allowed = symmetric_axes(self.cfg.nlp)
        # the configured images (a runtime default) are those of the objective's symmetries; asked for, another is an error
        conf = tuple((r, tuple(a for a in axes if a in allowed)) for r, axes in self.cfg.inference.reflections)
        out = self._per_network(reflections, conf, "reflections", lambda v: per_robot_reflections(v, "predict"))
        for r, axes in out.items():
            bad = [a for a in axes if a not in allowed]
            if bad:
                raise ValueError(f"the {r} network cannot average mirror images {bad}: the objective this model was "
                                 f"trained for weights the UAV's position along them (nlp.state_weight), so a "
                                 f"reflected optimum is no optimum of the reflected task; symmetric axes: {list(allowed)}")
        return out

    @staticmethod
    def _per_network(value, conf: tuple, what: str, parse) -> dict:
        """A per-network argument of ``predict``: ``None`` = the configured pairs ``conf``, a mapping
        changes the networks it names, anything else applies to both; checked by the config's own rule ``parse``."""
        conf = dict(conf)
        if value is None:
            return conf
        if isinstance(value, Mapping):
            unknown = set(value) - set(ROBOTS)
            if unknown:
                raise ValueError(f"{what} for unknown network(s) {sorted(unknown)}; known: {list(ROBOTS)}")
            value = {**conf, **value}
        return dict(parse(value))


def accuracy(pred: Prediction, x_uav, x_ugv, dt, handover_index) -> dict[str, dict[str, float]]:
    """Per-trajectory errors of a prediction against solutions, summarised by median and mean.

    Position RMSE over the nodes (3-D for the UAV, 2-D for the UGV), velocity RMSE, UAV attitude RMSE,
    relative mission-time error and absolute handover-index error.
    """
    ua, ug = COLUMNS["uav"], COLUMNS["ugv"]
    per = {
        "uav_position_rmse_m": position_rmse(pred.x_uav, x_uav, "uav"),
        "ugv_position_rmse_m": position_rmse(pred.x_ugv, x_ugv, "ugv"),
        "uav_velocity_rmse_mps": rms(pred.x_uav[..., ua["velocity"]], x_uav[..., ua["velocity"]]),
        "ugv_velocity_rmse_mps": rms(pred.x_ugv[..., ug["velocity"]], x_ugv[..., ug["velocity"]]),
        "uav_angle_rmse_rad": rms(pred.x_uav[..., ua["attitude"]], x_uav[..., ua["attitude"]]),
        "mission_time_rel_error": np.abs(pred.dt.sum(1) - dt.sum(1)) / dt.sum(1),
        "handover_index_error": np.abs(pred.handover_index - handover_index).astype(float),
    }
    return {k: {"median": float(np.median(v)), "mean": float(np.mean(v)), "p90": float(np.percentile(v, 90))}
            for k, v in per.items()}
