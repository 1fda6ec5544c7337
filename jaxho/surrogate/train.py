"""Training of the two subnetworks (SPEC section 4, the paper's Algorithm 1).

Small composable parts: the teacher-forcing schedule :func:`p_tf`, the loss weights
:func:`loss_weights`, a learning-rate scale fed to Adam as an extra argument
(:func:`scale_by_lr_scale`) and set once per epoch by ``optax.contrib.reduce_on_plateau`` from the
autoregressive validation loss, and one jitted :func:`train_step` per robot. :func:`train` runs the
epochs with a progress bar, saves an Orbax checkpoint after every epoch and resumes from the last one.
"""

from __future__ import annotations

import time
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import jax
import jax.numpy as jnp
import numpy as np
import optax
from flax import nnx

from ..config import Config, TrainingConfig, config_from_dict
from .checkpoint import CheckpointError, TrainingCheckpoints, assign, pure, save_model
from .features import UAV_Y, UGV_Y, Normalizer, anchor, make_targets, tasks_to_relative
from .model import SubNet

ROBOTS: dict[str, np.ndarray] = {"uav": UAV_Y, "ugv": UGV_Y}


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
def eval_loss(model, tau, in0, y, w):
    """The weighted MSE in pure autoregressive mode (``p_tf = 0``)."""
    return weighted_mse(model(tau, in0, y, 0.0, jax.random.key(0)), y, w)


# ------------------------------------------------------------------ data

@dataclass
class Prepared:
    """Standardised inputs and targets of one split."""

    tau: np.ndarray  # (n, 32) float32
    y: np.ndarray  # (n, N, 17) float32
    in0: np.ndarray  # (n, 17) float32: the standardised start state with dt = 0
    g: np.ndarray  # (n,) expert handover index

    def __len__(self):
        return len(self.g)


def fit_normalizers(tasks, x_uav, x_ugv, dt, floor: float) -> tuple[Normalizer, Normalizer]:
    a = anchor(tasks)
    return Normalizer.fit(tasks_to_relative(tasks), floor), Normalizer.fit(make_targets(x_uav, x_ugv, dt, a), floor)


def first_token(tasks: np.ndarray, norm_y: Normalizer) -> np.ndarray:
    """``in_0``: the relative start states with ``dt = 0``, standardised like the targets."""
    rel = tasks_to_relative(tasks)
    raw = np.concatenate([rel[:, 4:16], rel[:, 0:4], np.zeros((len(rel), 1))], axis=1)
    return norm_y(raw)


def prepare(tasks, x_uav, x_ugv, dt, g, norm_tau: Normalizer, norm_y: Normalizer) -> Prepared:
    a = anchor(tasks)
    return Prepared(
        tau=norm_tau(tasks_to_relative(tasks)).astype(np.float32),
        y=norm_y(make_targets(x_uav, x_ugv, dt, a)).astype(np.float32),
        in0=first_token(tasks, norm_y).astype(np.float32),
        g=np.asarray(g, dtype=np.int64),
    )


# ------------------------------------------------------------------ the loop

def build_models(cfg: Config, seed: int) -> dict[str, SubNet]:
    s = cfg.surrogate
    return {r: SubNet(len(cols), s.hidden, s.layers, s.encoder_hidden, rngs=nnx.Rngs(seed + i))
            for i, (r, cols) in enumerate(ROBOTS.items())}


def _identity(cfg: Config) -> dict:
    d = cfg.to_dict()
    return {k: d[k] for k in ("surrogate", "training")}


def train(data: str | Path, out: str | Path, cfg: Config | None = None, epochs: int | None = None,
          progress: bool = True, stop_after: int | None = None) -> dict[str, Any]:
    """Train both subnetworks on the store at ``data``; checkpoints and the model go to ``out``.

    Rerunning with the same ``out`` resumes after the last saved epoch. ``epochs`` overrides
    ``training.epochs`` (K_max, which also shapes the P_tf schedule); ``stop_after`` ends this call
    after that many epochs (to split a long run). Returns the history and the model path.
    """
    from ..data import load

    ds = load(data)
    cfg = cfg or ds.config
    if epochs is not None:
        cfg = cfg.replace(training={"epochs": int(epochs)})
    t = cfg.training
    sp = ds.split()
    tr, va = sp["train"], sp["val"]
    if len(tr) == 0 or len(va) == 0:
        raise ValueError(f"{data}: need at least one training and one validation mission, have {len(tr)} and {len(va)}")
    norm_tau, norm_y = fit_normalizers(ds.tasks[tr], ds.x_uav[tr], ds.x_ugv[tr], ds.dt[tr], cfg.surrogate.std_floor)

    def part(idx):
        return prepare(ds.tasks[idx], ds.x_uav[idx], ds.x_ugv[idx], ds.dt[idx], ds.handover_index[idx], norm_tau, norm_y)

    train_d, val_d = part(tr), part(va)
    N = train_d.y.shape[1]
    w_val = loss_weights(val_d.g, N, t).astype(np.float32)
    models = build_models(cfg, t.seed)
    tx = make_tx(t)
    opts = {r: nnx.Optimizer(m, tx, wrt=nnx.Param) for r, m in models.items()}
    plateau = make_plateau(t)
    pstate = {r: plateau.init(jnp.zeros(())) for r in models}
    fingerprint = ds.fingerprint()
    out = Path(out).resolve()
    ckpts = TrainingCheckpoints(out)
    history: list[dict] = []
    start = 1
    meta_base = {"config": cfg.to_dict(), "dataset": str(ds.path), "dataset_fingerprint": fingerprint,
                 "norm_tau": norm_tau.to_dict(), "norm_y": norm_y.to_dict()}
    last = ckpts.latest()
    if last is not None:
        state, meta = ckpts.restore(last)
        if meta.get("dataset_fingerprint") != fingerprint:
            raise CheckpointError(f"{out} holds a run on another dataset ({meta.get('dataset_fingerprint')}, "
                                  f"this one is {fingerprint}); use a new --out")
        stored = config_from_dict({**cfg.to_dict(), **{k: meta["config"][k] for k in ("surrogate", "training")}})
        if _identity(stored) != _identity(cfg):
            raise CheckpointError(f"{out} holds a run with other [surrogate]/[training] settings; use a new --out")
        for r in models:
            assign(models[r], state["models"][r], f"{r} weights")
            assign(opts[r], state["optimizers"][r], f"{r} optimizer")
            pstate[r] = jax.tree.map(jnp.asarray, type(pstate[r])(**state["plateau"][r]))
        history = list(meta["history"])
        start = last + 1
    base_key = jax.random.key(t.seed)
    bar = None
    if progress:
        from tqdm import tqdm

        bar = tqdm(total=t.epochs, initial=start - 1, desc="training", unit="epoch", dynamic_ncols=True)
    t_run = time.perf_counter()
    done_here = 0
    try:
        for K in range(start, t.epochs + 1):
            if stop_after is not None and done_here >= stop_after:
                break
            t_epoch = time.perf_counter()
            p = p_tf(K, t)
            perm = np.random.default_rng([t.seed, K]).permutation(len(train_d))
            sums = {r: 0.0 for r in models}
            for b, s in enumerate(range(0, len(perm), t.batch_size)):
                idx = perm[s:s + t.batch_size]
                w = loss_weights(train_d.g[idx], N, t).astype(np.float32)
                for i, (r, cols) in enumerate(ROBOTS.items()):
                    key = jax.random.fold_in(jax.random.fold_in(jax.random.fold_in(base_key, K), b), i)
                    loss = train_step(models[r], opts[r], train_d.tau[idx], train_d.in0[idx][:, cols],
                                      train_d.y[idx][:, :, cols], w, p, key, pstate[r].scale)
                    sums[r] += float(loss) * len(idx)
            rec = {"epoch": K, "p_tf": p, "time": time.perf_counter() - t_epoch}
            for r, cols in ROBOTS.items():
                val = float(eval_loss(models[r], val_d.tau, val_d.in0[:, cols], val_d.y[:, :, cols], w_val))
                _, pstate[r] = plateau.update(jnp.zeros(()), pstate[r], value=val)  # once per epoch
                rec.update({f"train_{r}": sums[r] / len(train_d), f"val_{r}": val,
                            f"lr_scale_{r}": float(pstate[r].scale)})
            history.append(rec)
            state = {"models": {r: pure(m) for r, m in models.items()},
                     "optimizers": {r: pure(o) for r, o in opts.items()},
                     "plateau": {r: pstate[r]._asdict() for r in models}}
            ckpts.save(K, state, {**meta_base, "history": history})
            done_here += 1
            if bar is not None:
                bar.update(1)
                bar.set_postfix_str(f"P_tf {p:.2f} | train {rec['train_uav']:.4f}/{rec['train_ugv']:.4f} | "
                                    f"val {rec['val_uav']:.4f}/{rec['val_ugv']:.4f} | lr x{rec['lr_scale_uav']:.2g}/"
                                    f"{rec['lr_scale_ugv']:.2g}")
    finally:
        if bar is not None:
            bar.close()
        ckpts.close()
    finished = bool(history) and history[-1]["epoch"] >= t.epochs
    result = {"history": history, "finished": finished, "out": str(out),
              "train_time_this_run": time.perf_counter() - t_run, "dataset_fingerprint": fingerprint}
    if finished:
        model_dir = out / "model"
        export(model_dir, models, cfg, norm_tau, norm_y, fingerprint, history)
        result["model"] = str(model_dir)
        plot_history(history, out / "training_curves.png")
    return result


def export(path, models: dict, cfg: Config, norm_tau: Normalizer, norm_y: Normalizer, fingerprint: str,
           history: list[dict], metrics: dict | None = None) -> Path:
    """Write a shippable model: weights of both networks, statistics, config (no optimizer state)."""
    weights = {r: nnx.to_pure_dict(nnx.state(m, nnx.Param)) for r, m in models.items()}
    meta = {"config": cfg.to_dict(), "norm_tau": norm_tau.to_dict(), "norm_y": norm_y.to_dict(),
            "dataset_fingerprint": fingerprint, "epochs": len(history),
            "train_time": float(sum(h["time"] for h in history)),
            "final": history[-1] if history else None}
    if metrics is not None:
        meta["metrics"] = metrics
    return save_model(path, weights, meta)


def plot_history(history: list[dict], path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    ep = [h["epoch"] for h in history]
    fig, ax = plt.subplots(1, 2, figsize=(10, 3.5))
    for r in ROBOTS:
        ax[0].semilogy(ep, [h[f"train_{r}"] for h in history], label=f"train {r}")
        ax[0].semilogy(ep, [h[f"val_{r}"] for h in history], "--", label=f"val {r} (autoregressive)")
        ax[1].semilogy(ep, [h[f"lr_scale_{r}"] for h in history], label=f"lr scale {r}")
    ax[1].plot(ep, [h["p_tf"] for h in history], "k:", label="P_tf")
    ax[0].set_xlabel("epoch")
    ax[1].set_xlabel("epoch")
    ax[0].legend(fontsize=7)
    ax[1].legend(fontsize=7)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
