"""Training of the two subnetworks (docs/formulation.md §4, the paper's Algorithm 1).

Small composable parts: the teacher-forcing schedule :func:`p_tf`, the loss weights
:func:`loss_weights`, a learning-rate scale fed to Adam as an extra argument
(:func:`scale_by_lr_scale`) and set once per epoch by ``optax.contrib.reduce_on_plateau`` from the
autoregressive validation loss, and one jitted :func:`train_step` per robot. :func:`train` prepares the
data and runs one :class:`RobotRun` per robot: its epochs with a progress bar, an Orbax checkpoint after
every epoch, resumed from the last one.
"""

from __future__ import annotations

import dataclasses
import shutil
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import jax
import jax.numpy as jnp
import numpy as np
import optax
from flax import nnx

from ..config import REFLECTION_AXES, Config, NLPConfig, TrainingConfig, config_from_stored
from ..cost import symmetric_axes
from ..data.store import StoreError
from ..errors import ConfigError
from ..formulation import mismatch
from ..paths import out_directory
from ..states import COLUMNS
from .checkpoint import CheckpointError, TrainingCheckpoints, assign, pure, save_model
from .features import Normalizer, anchor, encoder_input, first_token, make_targets, mirror_y, reflect_obstacles, with_windings
from .model import ROBOTS, SubNet, build_models, restandardize

# ------------------------------------------------------------------ small parts

def p_tf(epoch: int, t: TrainingConfig) -> float:
    """Teacher-forcing probability of epoch ``K`` (1-based): ``max(p_min, 1 - K / (decay K_max))``."""
    return float(max(t.p_tf_min, 1.0 - epoch / (t.p_tf_decay * t.epochs)))


def loss_weights(g, N: int, t: TrainingConfig) -> np.ndarray:
    """``(B, N)`` step weights: ``w_0``, ``w_{N-1}``, and ``w_handover`` on ``[g - window, g + window]``
    (the handover window wins where they overlap), 1 elsewhere."""
    g = np.atleast_1d(np.asarray(g))
    k = np.arange(N)[None, :]
    w = np.ones((len(g), N))
    w[:, 0] = t.w_first
    w[:, N - 1] = t.w_last
    w[np.abs(k - g[:, None]) <= t.handover_window] = t.w_handover
    return w


def weighted_mse(y_hat, y, w):
    """``(1 / (B N)) sum_i sum_k w_ik ||y_ik - y_hat_ik||^2``."""
    return jnp.mean(w * jnp.sum((y - y_hat) ** 2, axis=-1))


def scale_by_lr_scale() -> optax.GradientTransformationExtraArgs:
    """Multiply the updates by the extra argument ``lr_scale`` (the plateau schedule's scale)."""

    def init(params):
        return optax.EmptyState()

    def update(updates, state, params=None, *, lr_scale=1.0, **extra):
        return jax.tree.map(lambda u: u * lr_scale, updates), state

    return optax.GradientTransformationExtraArgs(init, update)


def make_tx(t: TrainingConfig) -> optax.GradientTransformation:
    return optax.chain(optax.adam(t.learning_rate), scale_by_lr_scale())


def make_plateau(t: TrainingConfig):
    return optax.contrib.reduce_on_plateau(factor=t.plateau_factor, patience=t.plateau_patience,
                                           rtol=t.plateau_rtol, min_scale=t.plateau_min_scale)


@nnx.jit
def train_step(model, optimizer, tau, in0, y, w, p, key, lr_scale):
    """One Adam step on the weighted MSE under scheduled sampling with probability ``p``."""

    def loss_fn(m):
        return weighted_mse(m(tau, in0, y, p, key), y, w)

    loss, grads = nnx.value_and_grad(loss_fn)(model)
    optimizer.update(model, grads, lr_scale=lr_scale)
    return loss


@nnx.jit
def evaluate(model, tau, in0, y, w, pos_std):
    """Autoregressive (``p_tf = 0``) weighted MSE and each mission's position RMSE in metres.

    ``pos_std``: the z-score standard deviations of the leading position outputs (each network's
    outputs start with its robot's state, whose ``COLUMNS[robot]["position"]`` lead); the RMSE runs over
    the decoded steps of the Euclidean position error (the anchor shift cancels in a difference).
    """
    y_hat = model(tau, in0, y, 0.0, jax.random.key(0))
    k = pos_std.shape[0]
    err = (y_hat[..., :k] - y[..., :k]) * pos_std
    return weighted_mse(y_hat, y, w), jnp.sqrt(jnp.mean(jnp.sum(err ** 2, axis=-1), axis=-1))


# ------------------------------------------------------------------ data

@dataclass
class Prepared:
    """Standardised inputs and targets of one split."""

    tau: np.ndarray  # (n, 32) float32, (n, 34) with the anchor (features.input_dim)
    y: np.ndarray  # (n, N, 17) float32
    in0: np.ndarray  # (n, 17) float32: the standardised start state with dt = 0
    g: np.ndarray  # (n,) expert handover index

    def __len__(self):
        return len(self.g)


def fit_normalizers(tasks, x_uav, x_ugv, dt, floor: float, nlp: NLPConfig, obstacles=None,
                    slots: int = 0) -> tuple[Normalizer, Normalizer]:
    a = anchor(tasks)
    return (Normalizer.fit(encoder_input(tasks, nlp, obstacles, slots), floor),
            Normalizer.fit(make_targets(x_uav, x_ugv, dt, a), floor))


def prepare(tasks, x_uav, x_ugv, dt, g, norm_tau: Normalizer, norm_y: Normalizer, nlp: NLPConfig, obstacles=None,
            slots: int = 0) -> Prepared:
    a = anchor(tasks)
    return Prepared(
        tau=norm_tau(encoder_input(tasks, nlp, obstacles, slots)).astype(np.float32),
        y=norm_y(make_targets(x_uav, x_ugv, dt, a)).astype(np.float32),
        in0=first_token(tasks, norm_y).astype(np.float32),
        g=np.asarray(g, dtype=np.int64),
    )


# ------------------------------------------------------------------ the loop

#: [training] keys that choose what is exported, not how the networks are trained (a run may change them)
_EXPORT_ONLY = ("restore_best",)


def _identity(cfg: Config) -> dict:
    """The settings a run must keep to be resumed: ``[surrogate]`` and ``[training]`` except what only
    chooses the export and ``epochs`` (a finished run may be extended, see :func:`_check_meta`)."""
    d = cfg.to_dict()
    ident = {k: d[k] for k in ("surrogate", "training")}
    ident["training"] = {k: v for k, v in ident["training"].items() if k not in (*_EXPORT_ONLY, "epochs")}
    return ident


def train(data: str | Path | list, out: str | Path, cfg: Config | None = None, epochs: int | None = None,
          progress: bool = True, stop_after: int | None = None, robots=None, init: str | Path | None = None,
          finish: bool = False) -> dict[str, Any]:
    """Train the subnetworks on the store at ``data`` (or several, see :func:`jaxho.data.load`); checkpoints and the model go to ``out``.

    Each robot's network is trained on its own (its own optimizer, plateau schedule and checkpoints
    in ``out/ckpt-<robot>``), one after the other, or only those in ``robots`` so that two processes
    can train the two networks at once. Rerunning with the same ``out`` resumes after the last saved
    epoch. When every network has finished, the model is exported to ``out/model``. ``epochs``
    overrides ``training.epochs`` (K_max, which also shapes the P_tf schedule); above a finished
    network's K_max it extends that run from its last epoch (its optimizer, plateau and best weights
    kept, P_tf following the new K_max), and each network counts as finished at its own run's K_max,
    so one network can be extended alone. ``stop_after`` ends
    this call after that many epochs per network. ``finish`` ends a run stopped on purpose before its K_max:
    no epoch is trained, each network counts as finished at its last saved epoch and the model is exported
    with its best weights so far (its checkpoints stay, so the run can still be taken on to K_max later).
    Without ``cfg``, the store's own config is used
    with the ``[surrogate]`` and ``[training]`` sections of ``configs/default.toml``.

    ``init`` (a model directory or shipped name) starts the networks from that model's weights and keeps
    its normalisation statistics: fine-tuning, e.g. a model of one relabelling round on the next round's
    labels (docs/formulation.md §3.4; ``configs/finetune.toml`` holds its settings). Its ``[surrogate]``
    settings must be ``cfg``'s. The exported model records ``relabel_round``: the lowest round of the
    stores' labels (0 for cold-start labels).
    """
    from ..data import load

    out_directory(out, "run directory (checkpoints, curves, model/)", CheckpointError)  # before the data are read
    ds = load(data)
    if cfg is None:  # the store's problem, today's network and training settings
        from ..config import load_config

        shipped = load_config().to_dict()
        cfg = ds.config.replace(surrogate=shipped["surrogate"], training=shipped["training"])
    if epochs is not None:
        cfg = cfg.replace(training={"epochs": int(epochs)})
    robots = tuple(ROBOTS) if finish else tuple(robots or ROBOTS)
    unknown = set(robots) - set(ROBOTS)
    if unknown:
        raise ValueError(f"unknown robots {sorted(unknown)}; choose from {list(ROBOTS)}")
    t = cfg.training
    broken = sorted(set(REFLECTION_AXES) - set(symmetric_axes(cfg.nlp)))
    if t.mirror_y and "y" in broken:
        raise ConfigError("[training] mirror_y = true, but the objective weights the UAV's y position "
                          f"(nlp.state_weight[1] = {cfg.nlp.state_weight[1]}), so a mirrored optimum is no optimum "
                          "of the mirrored task: set mirror_y = false (configs/paper-literal.toml does)")
    differ = mismatch(cfg, ds.config, "store")
    if differ:
        raise ConfigError(f"{data}: the store's optima are of another objective or formulation than this training run's "
                          f"({differ}): a model trained on them would claim the wrong one; "
                          "train with the store's own config (the default when --config is left out)")
    slots = cfg.surrogate.obstacle_slots
    if ds.has_obstacles and not slots:
        raise ConfigError(f"{data} holds scenes, but [surrogate] obstacle_slots = 0: a model that does not see the "
                          "obstacles would learn the average of their plans; train with configs/scenes.toml")
    if slots and slots < cfg.obstacles.max and ds.has_obstacles and int(ds.n_obstacles.max(initial=0)) > slots:
        raise ConfigError(f"{data} holds scenes of up to {int(ds.n_obstacles.max())} obstacles, more than "
                          f"[surrogate] obstacle_slots = {slots}")
    obstacles = ds.obstacles if ds.has_obstacles else None
    if obstacles is not None and cfg.surrogate.obstacle_sides:  # the sides the cold start's corridors take, per scene
        obstacles = with_windings(ds.tasks, obstacles, cfg)
    sp = ds.split()
    tr, va = sp["train"], sp["val"]
    if len(tr) == 0 or len(va) == 0:
        raise StoreError(f"{data}: need at least one training and one validation mission, have {len(tr)} and {len(va)}")
    start = _initial(init, cfg) if init is not None else None
    ob_tr = None if obstacles is None else obstacles[tr]
    fitted = fit_normalizers(ds.tasks[tr], ds.x_uav[tr], ds.x_ugv[tr], ds.dt[tr], cfg.surrogate.std_floor, cfg.nlp,
                             ob_tr, slots)
    if start is None:
        norm_tau, norm_y = fitted
    else:  # the start model's statistics; inputs it did not have (obstacle slots) standardised on this data
        norm_tau, norm_y = start["norm_tau"], start["norm_y"]
        k = norm_tau.mean.size
        if k < fitted[0].mean.size:
            norm_tau = Normalizer(np.concatenate([norm_tau.mean, fitted[0].mean[k:]]),
                                  np.concatenate([norm_tau.std, fitted[0].std[k:]]))
        if t.refit_statistics:  # this data's statistics, the start model's weights re-expressed to compute what they did
            start["weights"] = {r: restandardize(w, (norm_tau, fitted[0]), (_columns(norm_y, r), _columns(fitted[1], r)))
                                for r, w in start["weights"].items()}
            norm_tau, norm_y = fitted

    def part(idx, mirror=False):
        tasks, xa, xg, dt, g = ds.tasks[idx], ds.x_uav[idx], ds.x_ugv[idx], ds.dt[idx], ds.handover_index[idx]
        ob = None if obstacles is None else obstacles[idx]
        if mirror:  # the training split and its mirror images (validation stays real)
            mt, ma, mg = mirror_y(tasks, xa, xg)
            if ob is not None:
                ob = np.concatenate([ob, reflect_obstacles(tasks, ob, "y")])
            tasks, xa, xg = np.concatenate([tasks, mt]), np.concatenate([xa, ma]), np.concatenate([xg, mg])
            dt, g = np.concatenate([dt, dt]), np.concatenate([g, g])
        return prepare(tasks, xa, xg, dt, g, norm_tau, norm_y, cfg.nlp, ob, slots)

    train_d, val_d = part(tr, t.mirror_y), part(va)
    fingerprint = ds.fingerprint()
    out = Path(out).resolve()
    init_fp = start["fingerprint"] if start is not None else None
    meta_base = {"config": cfg.to_dict(), "dataset": " + ".join(str(p) for p in ds.paths), "dataset_fingerprint": fingerprint,
                 "norm_tau": norm_tau.to_dict(), "norm_y": norm_y.to_dict(), "init_fingerprint": init_fp}
    extra = {"relabel_round": _label_round(ds.paths)}
    if start is not None:
        extra["init"] = {"model": start["path"], "fingerprint": init_fp, "relabel_round": start["relabel_round"]}
    models = build_models(cfg, t.seed, robots)
    if start is not None:  # resumed checkpoints overwrite these
        for r in robots:
            assign(models[r], start["weights"][r], f"{start['path']}: {r} network")
    histories, t_run = {}, time.perf_counter()
    for r in robots:
        pos_std = norm_y.std[ROBOTS[r][COLUMNS[r]["position"]]].astype(np.float32)
        histories[r] = RobotRun(r, out, cfg, meta_base).train(models[r], train_d, val_d, pos_std, progress, stop_after,
                                                              finish=finish)
        if finish and not histories[r]:
            raise CheckpointError(f"{out / f'ckpt-{r}'} holds no finished epoch: there is no run to finish")
    result = {"history": histories, "out": str(out), "train_time_this_run": time.perf_counter() - t_run,
              "dataset_fingerprint": fingerprint, "finished": False}
    # export once every network has finished (possibly trained by another process)
    final = {}
    for r in ROBOTS:
        if r in robots and histories[r] and (finish or histories[r][-1]["epoch"] >= t.epochs):
            final[r] = (models[r], histories[r])
        elif r not in robots:
            done = _finished_elsewhere(r, cfg, out / f"ckpt-{r}", fingerprint, init_fp)
            if done is not None:
                final[r] = done
    if len(final) == len(ROBOTS):
        model_dir = out / "model"
        if finish:
            extra["finished_early"] = {r: h[-1]["epoch"] for r, (_, h) in final.items()}
        exported = {r: (_restore_best(r, m, h, cfg, out, fingerprint, init_fp) if t.restore_best else h[-1]["epoch"])
                    for r, (m, h) in final.items()}
        export(model_dir, {r: m for r, (m, _) in final.items()}, cfg, norm_tau, norm_y, fingerprint,
               {r: h for r, (_, h) in final.items()}, exported=exported, extra=extra)
        from ..plots import plot_history

        plot_history({r: h for r, (_, h) in final.items()}, out / "training_curves.png")
        result.update(finished=True, model=str(model_dir), exported_epoch=exported)
    return result


def _columns(norm: Normalizer, robot: str) -> Normalizer:
    """The statistics of ``robot``'s network's target columns."""
    cols = ROBOTS[robot]
    return Normalizer(norm.mean[cols], norm.std[cols])


def _initial(init: str | Path, cfg: Config) -> dict[str, Any]:
    """The model that ``train(init=...)`` starts from: its weights, statistics, fingerprint and round."""
    from ..resources import model_path
    from .checkpoint import load_model, weights_fingerprint
    from .features import Normalizer

    path = model_path(init)
    weights, meta = load_model(path)
    try:
        stored = config_from_stored(meta["config"], source=f"{path}/meta.json")
        theirs = stored.surrogate
        norm_tau, norm_y = Normalizer.from_dict(meta["norm_tau"]), Normalizer.from_dict(meta["norm_y"])
    except (KeyError, ValueError, TypeError) as e:
        raise CheckpointError(f"{path}/meta.json is incomplete or malformed: {e}") from e
    widen = cfg.surrogate.obstacle_slots - theirs.obstacle_slots
    if dataclasses.replace(theirs, obstacle_slots=cfg.surrogate.obstacle_slots,
                           obstacle_sides=cfg.surrogate.obstacle_sides) != cfg.surrogate or (
            widen and theirs.obstacle_slots) or (theirs.obstacle_slots and theirs.obstacle_sides != cfg.surrogate.obstacle_sides):
        raise CheckpointError(f"{path} has other [surrogate] settings than this training run; it cannot start it "
                              "(only an obstacle-free model may start a scenes model, its other settings the same)")
    differ = mismatch(cfg, stored, "start model")
    if differ:
        raise CheckpointError(f"{path} was trained for another objective or formulation than this training run's "
                              f"({differ}); it cannot start it")
    missing = set(ROBOTS) - set(weights)
    if missing:
        raise CheckpointError(f"{path}: weights of the {sorted(missing)} network(s) are missing")
    if widen:  # the obstacle slots' inputs start with zero weights: the start model's predictions, unchanged
        from .features import SIDES, SLOT
        from .model import widen_inputs

        slot = SLOT + SIDES * cfg.surrogate.obstacle_sides
        weights = {r: widen_inputs(w, slot * widen) for r, w in weights.items()}
    return {"path": str(path), "weights": weights, "norm_tau": norm_tau, "norm_y": norm_y,
            "fingerprint": weights_fingerprint(weights), "relabel_round": int(meta.get("relabel_round", 0))}


def _label_round(paths) -> int:
    """The lowest relabelling round of the stores' labels (0: cold-start labels)."""
    from ..data import Store

    rounds = []
    for p in paths:
        prov = Store.open(p).attrs.get("provenance")
        rounds.append(int(prov.get("round", 0)) if isinstance(prov, dict) else 0)
    return min(rounds)


def _check_meta(meta: dict, cfg: Config, fingerprint: str, where: Path, init_fp: str | None = None) -> int:
    """Refuse a checkpoint of another dataset, other settings or another starting model; its run's ``K_max``.

    ``cfg``'s ``epochs`` may exceed the run's (an extension, once the run has finished: see
    :meth:`RobotRun.resume`), not fall short of it."""
    if meta.get("dataset_fingerprint") != fingerprint:
        raise CheckpointError(f"{where} holds a run on another dataset ({meta.get('dataset_fingerprint')}, "
                              f"this one is {fingerprint}); use a new --out")
    if meta.get("init_fingerprint") != init_fp:
        raise CheckpointError(f"{where} holds a run started from another model ({meta.get('init_fingerprint')}, "
                              f"this one starts from {init_fp}); use a new --out")
    stored = config_from_stored({**cfg.to_dict(), **{k: meta["config"][k] for k in ("surrogate", "training")}})
    if _identity(stored) != _identity(cfg):
        raise CheckpointError(f"{where} holds a run with other [surrogate]/[training] settings; use a new --out")
    k_run = stored.training.epochs
    if k_run > cfg.training.epochs:
        raise CheckpointError(f"{where} holds a run of {k_run} epochs; --epochs {cfg.training.epochs} would shorten it "
                              f"(pass --epochs {k_run}, or more to extend it)")
    return k_run


def _best_dir(out: Path, r: str) -> Path:
    """Where robot ``r``'s best weights are kept (one epoch, replaced atomically)."""
    return out / f"best-{r}"


def _restore_best(r: str, model: SubNet, history: list[dict], cfg: Config, out: Path, fingerprint: str,
                  init_fp: str | None = None) -> int:
    """Load robot ``r``'s best weights (lowest median validation position RMSE) into ``model``; their epoch."""
    best = TrainingCheckpoints(_best_dir(out, r), keep=1)
    try:
        epoch = best.latest()
        if epoch is None:  # no finite validation error was ever seen: keep the last epoch
            return history[-1]["epoch"]
        state, meta = best.restore(epoch)
        _check_meta(meta, cfg, fingerprint, _best_dir(out, r), init_fp)
        assign(model, state["model"], f"{r} best weights")
        return int(epoch)
    finally:
        best.close()


def _finished_elsewhere(r: str, cfg: Config, directory: Path, fingerprint: str, init_fp: str | None = None):
    """``(model, history)`` of robot ``r`` if its checkpoints show a finished run, else ``None``."""
    if not directory.is_dir():
        return None
    ckpts = TrainingCheckpoints(directory)
    try:
        last = ckpts.latest()
        if last is None:
            return None
        state, meta = ckpts.restore(last)
        if last < _check_meta(meta, cfg, fingerprint, directory, init_fp):  # finished = at its own run's K_max
            return None
        model = build_models(cfg, cfg.training.seed, (r,))[r]
        assign(model, state["model"], f"{r} weights")
        return model, list(meta["history"])
    finally:
        ckpts.close()


@dataclass
class RobotRun:
    """Robot ``robot``'s training run in ``out``, resumable.

    Each epoch records the autoregressive validation loss (``val``, which drives the plateau
    schedule) and the validation missions' median position RMSE in metres (``val_position_m``).
    Every epoch's full state goes to ``out/ckpt-<robot>`` (the last two kept); whenever
    ``val_position_m`` is the lowest so far, the weights also go to ``out/best-<robot>`` (saved first,
    so a kill between the two saves only repeats an epoch that reproduces the same numbers).
    ``meta_base`` is the metadata every checkpoint carries (config, dataset, fingerprint, statistics).
    """

    robot: str
    out: Path
    cfg: Config
    meta_base: dict
    # set by :meth:`train`: the network, its optimizer and plateau schedule, the run so far, where it is kept
    model: SubNet = field(init=False, repr=False)
    opt: nnx.Optimizer = field(init=False, repr=False)
    plateau: Any = field(init=False, repr=False)
    pstate: Any = field(init=False, repr=False)  # the plateau schedule's state
    history: list[dict] = field(init=False, repr=False)
    best_pos: float = field(init=False, repr=False)  # the lowest val_position_m so far
    ckpts: TrainingCheckpoints = field(init=False, repr=False)
    best: TrainingCheckpoints = field(init=False, repr=False)
    N: int = field(init=False, repr=False)  # decoded steps
    key: Any = field(init=False, repr=False)  # the robot's PRNG key
    val_data: tuple = field(init=False, repr=False)  # evaluate's arguments after the model

    @property
    def directory(self) -> Path:
        return self.out / f"ckpt-{self.robot}"

    @property
    def best_dir(self) -> Path:
        return _best_dir(self.out, self.robot)

    @property
    def fingerprint(self) -> str:
        return self.meta_base["dataset_fingerprint"]

    @property
    def init_fp(self) -> str | None:
        """The fingerprint of the model the run started from (``None``: random initialisation)."""
        return self.meta_base.get("init_fingerprint")

    def train(self, model: SubNet, train_d: Prepared, val_d: Prepared, pos_std: np.ndarray, progress: bool = True,
              stop_after: int | None = None, finish: bool = False) -> list[dict]:
        """Train ``model`` up to ``training.epochs`` (at most ``stop_after`` epochs in this call), resuming from
        ``out/ckpt-<robot>``; the run's history, one record per epoch. ``finish``: resume only, train nothing.

        ``pos_std``: the z-score standard deviations of the network's position outputs (see :func:`evaluate`).
        """
        t = self.cfg.training
        cols = ROBOTS[self.robot]
        self.N = train_d.y.shape[1]
        self.key = jax.random.fold_in(jax.random.key(t.seed), list(ROBOTS).index(self.robot))
        self.val_data = (val_d.tau, val_d.in0[:, cols], val_d.y[:, :, cols],
                         loss_weights(val_d.g, self.N, t).astype(np.float32), pos_std)
        self.model = model
        self.opt = nnx.Optimizer(model, make_tx(t), wrt=nnx.Param)
        self.plateau = make_plateau(t)
        self.pstate = self.plateau.init(jnp.zeros(()))
        self.ckpts = TrainingCheckpoints(self.directory)
        self.best = TrainingCheckpoints(self.best_dir, keep=1)
        self.best_pos = np.inf
        self.history = []
        try:
            start = self.resume()
            if not finish:
                self._epochs(train_d, start, progress, stop_after)
        finally:
            self.ckpts.close()
            self.best.close()
        return self.history

    def validate(self, model: SubNet) -> tuple[float, float]:
        """``model``'s autoregressive validation loss and median position RMSE [m]."""
        loss, pos = evaluate(model, *self.val_data)
        return float(loss), float(np.median(np.asarray(pos)))

    def resume(self) -> int:
        """Restore the last saved epoch's full state, if any; the first epoch still to run.

        A finished run may be extended to more epochs (``cfg``'s ``epochs`` above its own), an unfinished
        one is refused: it must be finished first."""
        t, r = self.cfg.training, self.robot
        last = self.ckpts.latest()
        if last is None:
            return 1
        state, meta = self.ckpts.restore(last)
        k_run = _check_meta(meta, self.cfg, self.fingerprint, self.directory, self.init_fp)
        if last < k_run < t.epochs:
            raise CheckpointError(f"{self.directory}: the run stopped at epoch {last} of its {k_run}; finish it "
                                  f"(--epochs {k_run}) before extending it to {t.epochs}")
        assign(self.model, state["model"], f"{r} weights")
        assign(self.opt, state["optimizer"], f"{r} optimizer")
        self.pstate = jax.tree.map(jnp.asarray, type(self.pstate)(**state["plateau"]))
        self.history = list(meta["history"])
        bmeta = self.best.restore(self.best.latest())[1] if self.best.latest() is not None else {}
        if "val_position_m" in bmeta:
            _check_meta(bmeta, self.cfg, self.fingerprint, self.best_dir, self.init_fp)
            self.best_pos = float(bmeta["val_position_m"])
        else:  # a run begun before these best weights were kept: the best of its kept epochs seeds them
            self.seed_best(last, state["model"])
        return last + 1

    def seed_best(self, last: int, last_weights: dict) -> None:
        """Keep the best of the epochs ``out/ckpt-<robot>`` holds (``last``'s weights already restored) as the
        best weights, replacing whatever ``out/best-<robot>`` holds (weights kept by another rule, if any)."""
        r = self.robot
        self.best.close()
        shutil.rmtree(self.best_dir, ignore_errors=True)
        self.best = TrainingCheckpoints(self.best_dir, keep=1)
        scratch = build_models(self.cfg, self.cfg.training.seed, (r,))[r]
        for k in self.ckpts.epochs():
            weights = last_weights if k == last else self.ckpts.restore(k)[0]["model"]
            assign(scratch, weights, f"{r} weights of epoch {k}")
            pos = self.validate(scratch)[1]
            if pos < self.best_pos:
                self.best.save(k, {"model": weights}, self._meta(epoch=k, val_position_m=pos))
                self.best_pos = pos

    def epoch(self, K: int, train_d: Prepared) -> dict:
        """Train epoch ``K`` (1-based) on ``train_d`` in a seeded order, validate, step the plateau schedule;
        the epoch's record, appended to the history."""
        t, cols, N = self.cfg.training, ROBOTS[self.robot], self.N
        t_epoch = time.perf_counter()
        p = p_tf(K, t)
        perm = np.random.default_rng([t.seed, K]).permutation(len(train_d))
        total = 0.0
        for b, s in enumerate(range(0, len(perm), t.batch_size)):
            idx = perm[s:s + t.batch_size]
            w = loss_weights(train_d.g[idx], N, t).astype(np.float32)
            key = jax.random.fold_in(jax.random.fold_in(self.key, K), b)
            loss = train_step(self.model, self.opt, train_d.tau[idx], train_d.in0[idx][:, cols],
                              train_d.y[idx][:, :, cols], w, p, key, self.pstate.scale)
            total += float(loss) * len(idx)
        val, pos = self.validate(self.model)
        _, self.pstate = self.plateau.update(jnp.zeros(()), self.pstate, value=val)  # once per epoch
        rec = {"epoch": K, "p_tf": p, "train": total / len(train_d), "val": val, "val_position_m": pos,
               "lr_scale": float(self.pstate.scale), "time": time.perf_counter() - t_epoch}
        self.history.append(rec)
        return rec

    def save(self, K: int) -> None:
        """Save epoch ``K``: its weights as the best ones if its ``val_position_m`` is the lowest so far,
        then its full state (weights, optimizer, plateau, history)."""
        pos = self.history[-1]["val_position_m"]
        if pos < self.best_pos:
            self.best.save(K, {"model": pure(self.model)}, self._meta(epoch=K, val_position_m=pos))
            self.best_pos = pos
        state = {"model": pure(self.model), "optimizer": pure(self.opt), "plateau": self.pstate._asdict()}
        self.ckpts.save(K, state, self._meta(history=self.history))

    def _meta(self, **extra) -> dict:
        return {**self.meta_base, "robot": self.robot, **extra}

    def _epochs(self, train_d: Prepared, start: int, progress: bool, stop_after: int | None) -> None:
        """Epochs ``start .. training.epochs`` (at most ``stop_after`` of them), each saved, with a progress bar."""
        from ..interrupt import deferred

        t = self.cfg.training
        bar = None
        if progress and start <= t.epochs:
            from tqdm import tqdm

            bar = tqdm(total=t.epochs, initial=start - 1, desc=f"training {self.robot}", unit="epoch",
                       dynamic_ncols=True)
        try:
            for done_here, K in enumerate(range(start, t.epochs + 1)):
                if stop_after is not None and done_here >= stop_after:
                    break
                rec = self.epoch(K, train_d)
                with deferred():  # Ctrl-C or SIGTERM (jaxho.interrupt) now: raised once the epoch is saved
                    self.save(K)
                if bar is not None:
                    bar.update(1)
                    bar.set_postfix_str(f"P_tf {rec['p_tf']:.2f} | train {rec['train']:.4f} | val {rec['val']:.4f} "
                                        f"| val pos {rec['val_position_m']:.3f} m | lr x{rec['lr_scale']:.2g}")
        finally:
            if bar is not None:
                bar.close()


def export(path, models: dict, cfg: Config, norm_tau: Normalizer, norm_y: Normalizer, fingerprint: str,
           history: dict[str, list[dict]], metrics: dict | None = None, exported: dict[str, int] | None = None,
           extra: dict | None = None) -> Path:
    """Write a shippable model: weights of both networks, statistics, config (no optimizer state).

    ``history`` maps each robot to its per-epoch records (``epoch``, ``train``, ``val``, ``time``, ...);
    ``exported`` the epoch each network's weights are from (default: its last); ``extra`` further entries
    of ``meta.json`` (``relabel_round``, the ``init`` model).
    """
    exported = {r: (h[-1]["epoch"] if h else 0) for r, h in history.items()} | (exported or {})
    weights = {r: nnx.to_pure_dict(nnx.state(m, nnx.Param)) for r, m in models.items()}
    meta = {"config": cfg.to_dict(), "norm_tau": norm_tau.to_dict(), "norm_y": norm_y.to_dict(),
            "dataset_fingerprint": fingerprint, "epochs": {r: len(h) for r, h in history.items()},
            "train_time": {r: float(sum(e["time"] for e in h)) for r, h in history.items()},
            "final": {r: (h[-1] if h else None) for r, h in history.items()},
            "exported": {r: next((e for e in h if e["epoch"] == exported[r]), None) for r, h in history.items()}}
    meta["relabel_round"] = 0
    meta.update(extra or {})
    if metrics is not None:
        meta["metrics"] = metrics
    return save_model(path, weights, meta)
