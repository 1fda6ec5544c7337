"""The surrogate's networks (docs/formulation.md §4), in ``flax.nnx``, and their builder. No data, no training.

One :class:`SubNet` per robot: an encoder of two MLPs maps the standardised task ``tau (32)`` to the
decoder's initial hidden and cell states ``h0, c0 (L, d_hid)``; an ``L``-layer stacked LSTM decoder
runs ``N`` steps inside one ``lax.scan`` and a linear head gives ``y_k = W_out h_k + b_out``.
Step ``k``'s input is the ground truth ``y_{k-1}`` with probability ``p_tf`` and the network's own
``y_hat_{k-1}`` otherwise, drawn per sample and per step (scheduled sampling); ``p_tf`` and the key are
traced, so one compiled function serves every epoch, and inference is ``p_tf = 0``.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np
from flax import nnx

from ..config import Config
from ..runtime import resolve_matmul
from ..states import TASK_DIM, UAV_Y, UGV_Y
from .features import input_dim

#: per robot, the target columns its network predicts (:data:`~jaxho.states.UAV_Y`, :data:`~jaxho.states.UGV_Y`)
ROBOTS: dict[str, np.ndarray] = {"uav": UAV_Y, "ugv": UGV_Y}


def bfloat16_dot(lhs, rhs, dimension_numbers, precision=None, preferred_element_type=None, **kwargs):
    """``lax.dot_general`` on bfloat16 operands, accumulated and returned in float32."""
    return jax.lax.dot_general(lhs.astype(jnp.bfloat16), rhs.astype(jnp.bfloat16), dimension_numbers,
                               preferred_element_type=jnp.float32)


def use_matmul(model: nnx.Module, matmul: str) -> nnx.Module:
    """Make every linear layer of ``model`` read its operands as ``matmul`` (``"float32"``: lax's own;
    ``"auto"``: :func:`jaxho.runtime.resolve_matmul`, bfloat16 where the hardware has native units).

    Meant for a model merged inside a traced inference function; the parameters stay float32.
    """
    if resolve_matmul(matmul) == "bfloat16":
        for _, m in nnx.iter_modules(model):
            if isinstance(m, nnx.Linear):
                m.dot_general = bfloat16_dot
    return model


class MLP(nnx.Module):
    """Two linear layers with a ReLU between them."""

    def __init__(self, d_in: int, d_hidden: int, d_out: int, *, rngs: nnx.Rngs):
        self.l1 = nnx.Linear(d_in, d_hidden, rngs=rngs)
        self.l2 = nnx.Linear(d_hidden, d_out, rngs=rngs)

    def __call__(self, x):
        return self.l2(jax.nn.relu(self.l1(x)))


class SubNet(nnx.Module):
    """Encoder-decoder LSTM for one robot: ``tau (B, d_in) -> y_hat (B, N, d_out)``; ``d_in`` is the
    task's 32 entries, or 34 with the anchor (:func:`~jaxho.surrogate.features.input_dim`)."""

    def __init__(self, d_out: int, hidden: int = 256, layers: int = 2, encoder_hidden: int = 256, *,
                 rngs: nnx.Rngs, d_in: int = TASK_DIM):
        self.d_out, self.hidden, self.layers = d_out, hidden, layers
        self.enc_h = MLP(d_in, encoder_hidden, layers * hidden, rngs=rngs)
        self.enc_c = MLP(d_in, encoder_hidden, layers * hidden, rngs=rngs)
        self.cells = nnx.List([nnx.OptimizedLSTMCell(d_out if i == 0 else hidden, hidden, rngs=rngs) for i in range(layers)])
        self.head = nnx.Linear(hidden, d_out, rngs=rngs)

    def encode(self, tau):
        B = tau.shape[0]
        h0 = self.enc_h(tau).reshape(B, self.layers, self.hidden)
        c0 = self.enc_c(tau).reshape(B, self.layers, self.hidden)
        return tuple((c0[:, i], h0[:, i]) for i in range(self.layers))  # LSTMCell carries are (c, h)

    def step(self, carry, x):
        """One decoder step: ``(carries, input (B, d_out)) -> (carries, y_hat (B, d_out))``."""
        new = []
        for cell, c in zip(self.cells, carry):
            c, x = cell(c, x)
            new.append(c)
        return tuple(new), self.head(x)

    def __call__(self, tau, in0, teacher, p_tf, key):
        """Decode ``N = teacher.shape[1]`` steps.

        ``tau (B, d_in)`` standardised task, ``in0 (B, d_out)`` first input token, ``teacher (B, N, d_out)``
        standardised ground truth (any values when ``p_tf = 0``), ``p_tf`` scalar, ``key`` a PRNG key.
        """
        B, N, _ = teacher.shape
        keys = jax.random.split(key, N)

        def body(state, xs):
            carry, inp = state
            y_true, k = xs
            carry, y_hat = self.step(carry, inp)
            use_true = jax.random.uniform(k, (B, 1)) < p_tf
            return (carry, jnp.where(use_true, y_true, y_hat)), y_hat

        _, ys = jax.lax.scan(body, (self.encode(tau), in0), (jnp.swapaxes(teacher, 0, 1), keys))
        return jnp.swapaxes(ys, 0, 1)


def widen_inputs(weights: dict, extra: int) -> dict:
    """One network's weights (a pure dict) with ``extra`` more encoder inputs, their weights zero: the
    widened network computes exactly what the original did while the new inputs are what they are
    trained to add (an obstacle-free model starting a scenes model, ``jaxho train --init``)."""
    out = {k: dict(v) if isinstance(v, dict) else v for k, v in weights.items()}
    for enc in ("enc_h", "enc_c"):
        l1 = dict(out[enc]["l1"])
        k = np.asarray(l1["kernel"])
        l1["kernel"] = np.concatenate([k, np.zeros((extra, k.shape[1]), k.dtype)])
        out[enc] = {**out[enc], "l1": l1}
    return out


def restandardize(weights: dict, tau: tuple, y: tuple) -> dict:
    """One network's weights (a pure dict) re-expressed for other z-score statistics of its inputs and
    outputs: with ``tau = (old, new)`` the encoder's :class:`~jaxho.surrogate.features.Normalizer` pair and
    ``y = (old, new)`` the pair of the network's own target columns, the new network computes exactly the
    old one's un-standardised outputs (``jaxho train --init`` with ``[training] refit_statistics``).

    A standardised input enters a linear map as ``x_old = q x_new + c`` (``q = s_new / s_old``,
    ``c = (m_new - m_old) / s_old``): the kernel's rows scale by ``q`` and ``c K`` joins the bias (the first
    LSTM cell's input map has none; its hidden map's bias takes it). The head's output is the same change
    inverted, ``y_new = (y_old - c) / q``. The decoder's input is its previous output, standardised like the
    targets, so both ends of the decoder change.
    """
    def affine(pair):
        old, new = pair
        return new.std / old.std, (new.mean - old.mean) / old.std

    def f64(v):
        return np.asarray(v, np.float64)

    (qt, ct), (qy, cy) = affine(tau), affine(y)
    out = {k: dict(v) for k, v in weights.items()}
    for enc in ("enc_h", "enc_c"):
        k = f64(out[enc]["l1"]["kernel"])
        out[enc]["l1"] = {"kernel": k * qt[:, None], "bias": f64(out[enc]["l1"]["bias"]) + ct @ k}
    first = min(out["cells"], key=int)
    cell = {name: dict(layer) for name, layer in out["cells"][first].items()}
    k = f64(cell["dense_i"]["kernel"])
    cell["dense_i"]["kernel"] = k * qy[:, None]
    cell["dense_h"]["bias"] = f64(cell["dense_h"]["bias"]) + cy @ k
    out["cells"] = {**out["cells"], first: cell}
    out["head"] = {"kernel": f64(out["head"]["kernel"]) / qy[None, :], "bias": (f64(out["head"]["bias"]) - cy) / qy}
    dtype = np.asarray(weights["head"]["kernel"]).dtype

    def cast(v):
        return {k: cast(x) for k, x in v.items()} if isinstance(v, dict) else np.asarray(v, dtype)
    return cast(out)


def abstract_models(cfg: Config, robots=tuple(ROBOTS)) -> dict[str, SubNet]:
    """The networks of :func:`build_models` with shapes and dtypes but no values (``nnx.eval_shape``):
    what a checkpoint is loaded into, without paying for a random initialisation."""
    return nnx.eval_shape(lambda: build_models(cfg, 0, robots))


def build_models(cfg: Config, seed: int, robots=tuple(ROBOTS)) -> dict[str, SubNet]:
    """Freshly initialised networks of ``robots`` with ``[surrogate]``'s sizes and the input width the
    objective of ``cfg.nlp`` and the obstacle slots need; robot ``i`` of :data:`ROBOTS` draws from ``nnx.Rngs(seed + i)``."""
    s = cfg.surrogate
    d_in = input_dim(cfg.nlp, s.obstacle_slots, s.obstacle_sides)
    return {r: SubNet(len(cols), s.hidden, s.layers, s.encoder_hidden, rngs=nnx.Rngs(seed + i), d_in=d_in)
            for i, (r, cols) in enumerate(ROBOTS.items()) if r in robots}
