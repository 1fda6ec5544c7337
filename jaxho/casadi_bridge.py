"""JAX -> CasADi: the same ``jax.numpy`` functions reach IPOPT.

Two paths:

* :func:`to_casadi` translates a JAX function into CasADi SX expressions by interpreting its jaxpr
  primitive by primitive (nested ``jit`` calls and custom-derivative wrappers included). The result
  is an SX :class:`casadi.Function`, exactly as if written by hand in CasADi, so IPOPT gets CasADi's
  own exact derivatives. A primitive without a rule raises :class:`UnsupportedPrimitiveError`
  naming it.
* :class:`JaxCallback` wraps any jitted JAX function as a :class:`casadi.Callback` for code that
  cannot be translated (a learned model, a ``while_loop``). Its Jacobian is again a JAX function
  wrapped the same way, recursively, so exact Hessians work; the block sparsity of a function
  batched over stages is declared, so CasADi colours its Jacobians with few directions.

Values inside the interpreter are numpy arrays: ``float64`` where a value is a constant and
``object`` arrays of SX scalars where it depends on the inputs, so every jaxpr shape maps to itself.
"""

from __future__ import annotations

import operator
from collections.abc import Callable, Sequence
from functools import reduce
from typing import Any

import casadi as ca
import jax
import jax.extend.core
import jax.numpy as jnp
import numpy as np

from .errors import JaxhoError

__all__ = ["JaxCallback", "UnsupportedPrimitiveError", "to_casadi"]


class UnsupportedPrimitiveError(JaxhoError, NotImplementedError):
    """A jaxpr primitive the SX translator has no rule for."""

    def __init__(self, name: str):
        super().__init__(
            f"cannot translate JAX primitive {name!r} to CasADi SX; rewrite the function with "
            "supported operations or wrap it with jaxho.casadi_bridge.JaxCallback"
        )
        self.primitive = name


# ----------------------------------------------------------------------------- scalar rules

_UNARY: dict[str, Callable[[Any], Any]] = {
    "neg": operator.neg,
    "sin": ca.sin,
    "cos": ca.cos,
    "tan": ca.tan,
    "asin": ca.asin,
    "acos": ca.acos,
    "atan": ca.atan,
    "sinh": ca.sinh,
    "cosh": ca.cosh,
    "tanh": ca.tanh,
    "exp": ca.exp,
    "log": ca.log,
    "sqrt": ca.sqrt,
    "rsqrt": lambda x: 1.0 / ca.sqrt(x),
    "abs": ca.fabs,
    "sign": ca.sign,
    "square": lambda x: x * x,
    "logistic": lambda x: 1.0 / (1.0 + ca.exp(-x)),
    "log1p": ca.log1p,
    "expm1": ca.expm1,
    "erf": ca.erf,
    "floor": ca.floor,
    "ceil": ca.ceil,
    "not": ca.logic_not,
}

_BINARY: dict[str, Callable[[Any, Any], Any]] = {
    "add": operator.add,
    "add_any": operator.add,
    "sub": operator.sub,
    "mul": operator.mul,
    "div": operator.truediv,
    "pow": lambda a, b: a**b,
    "max": ca.fmax,
    "min": ca.fmin,
    "atan2": ca.atan2,
    "rem": ca.fmod,
    "lt": operator.lt,
    "le": operator.le,
    "gt": operator.gt,
    "ge": operator.ge,
    "eq": operator.eq,
    "ne": operator.ne,
    "and": ca.logic_and,
    "or": ca.logic_or,
}

# Data-movement primitives: every output element is a copy of one input element (or of a scalar
# operand). They are translated by running the primitive itself on arrays of element indices.
# The value is how many leading operands carry data (None = all); the rest must be constants.
_MOVEMENT: dict[str, int | None] = {
    "reshape": 1,
    "squeeze": 1,
    "expand_dims": 1,
    "broadcast_in_dim": 1,
    "transpose": 1,
    "slice": 1,
    "rev": 1,
    "copy": 1,
    "copy_p": 1,
    "gather": 1,
    "dynamic_slice": 1,
    "concatenate": None,
    "stack": None,
    "pad": None,
    "dynamic_update_slice": 2,
}

_SUBJAXPR_KEYS = ("jaxpr", "call_jaxpr", "fun_jaxpr")


def _is_symbolic(v) -> bool:
    return isinstance(v, np.ndarray) and v.dtype == object


def _as_object(v) -> np.ndarray:
    a = np.asarray(v)
    return a if a.dtype == object else a.astype(object)


def _map(fn, *args):
    arrs = np.broadcast_arrays(*[_as_object(a) for a in args])
    out = np.empty(arrs[0].shape, dtype=object)
    for idx in np.ndindex(out.shape):
        out[idx] = fn(*(a[idx] for a in arrs))
    return out


def _concrete(args: Sequence[Any], what: str) -> list[np.ndarray]:
    for a in args:
        if _is_symbolic(a):
            raise UnsupportedPrimitiveError(f"{what} with an input-dependent index")
    return [np.asarray(a) for a in args]


def _movement(prim, args, params, n_data):
    n_data = len(args) if n_data is None else n_data
    data, rest = args[:n_data], _concrete(args[n_data:], prim.name)
    pools, index_args, offset = [], [], 0
    for a in data:
        a = np.asarray(a)
        pools.append(_as_object(a).ravel())
        index_args.append(np.arange(offset, offset + a.size, dtype=np.int64).reshape(a.shape))
        offset += a.size
    pool = np.concatenate(pools) if pools else np.empty(0, dtype=object)
    idx = np.asarray(prim.bind(*index_args, *rest, **params))
    return pool[idx.reshape(-1)].reshape(idx.shape)


def _dot_general(lhs, rhs, dimension_numbers, **_):
    (lc, rc), (lb, rb) = dimension_numbers
    lhs, rhs = _as_object(lhs), _as_object(rhs)
    lf = [d for d in range(lhs.ndim) if d not in lc and d not in lb]
    rf = [d for d in range(rhs.ndim) if d not in rc and d not in rb]
    lt = lhs.transpose(list(lb) + lf + list(lc))
    rt = rhs.transpose(list(rb) + list(rc) + rf)
    bshape = [lhs.shape[d] for d in lb]
    lfs, rfs = [lhs.shape[d] for d in lf], [rhs.shape[d] for d in rf]
    k = int(np.prod([lhs.shape[d] for d in lc], dtype=int))
    b = int(np.prod(bshape, dtype=int))
    l3 = lt.reshape(b, int(np.prod(lfs, dtype=int)), k)
    r3 = rt.reshape(b, k, int(np.prod(rfs, dtype=int)))
    out = np.empty((b, l3.shape[1], r3.shape[2]), dtype=object)
    for i in range(b):
        for m in range(l3.shape[1]):
            for n in range(r3.shape[2]):
                out[i, m, n] = _sum_products(l3[i, m, :], r3[i, :, n])
    return out.reshape(bshape + lfs + rfs)


def _sum_products(a, b):
    terms = [x * y for x, y in zip(a, b) if not (_is_zero(x) or _is_zero(y))]
    return reduce(operator.add, terms) if terms else 0.0


def _is_zero(x) -> bool:
    if isinstance(x, ca.SX):
        return x.is_zero()
    return x == 0


def _select_n(pred, *cases):
    if not _is_symbolic(pred):
        return np.choose(np.asarray(pred).astype(int), [_as_object(c) for c in cases])

    def pick(p, *cs):
        out = cs[-1]
        for i in range(len(cs) - 2, -1, -1):
            out = ca.if_else(p == i, cs[i], out)
        return out

    return _map(pick, pred, *cases)


def _reduce(fn, x, axes):
    x = _as_object(x)
    for ax in sorted(axes, reverse=True):
        x = np.apply_along_axis(lambda v: reduce(fn, list(v)), ax, x) if x.shape[ax] else x
        x = np.asarray(x, dtype=object)
    return x


def _integer_pow(x, y):
    return _map(lambda v: v**y, x)


def _clamp(lo, x, hi):
    return _map(lambda a, v, b: ca.fmin(ca.fmax(v, a), b), lo, x, hi)


def _sub_jaxpr(params):
    for key in _SUBJAXPR_KEYS:
        if key in params:
            sub = params[key]
            if hasattr(sub, "jaxpr") and hasattr(sub, "consts"):
                return sub.jaxpr, list(sub.consts)
            return sub, []
    return None


def _eval_eqn(eqn, args):
    prim, params = eqn.primitive, dict(eqn.params)
    name = prim.name
    if not any(_is_symbolic(a) for a in args):
        # constant folding: nothing depends on the inputs, let JAX compute it
        out = prim.bind(*[jnp.asarray(a) for a in args], **params)
        return [np.asarray(o) for o in out] if prim.multiple_results else [np.asarray(out)]
    sub = _sub_jaxpr(params)
    if sub is not None:
        jaxpr, consts = sub
        n = len(jaxpr.invars)
        return _eval_jaxpr(jaxpr, consts, list(args)[len(args) - n:])
    if name in _UNARY:
        return [_map(_UNARY[name], args[0])]
    if name in _BINARY:
        return [_map(_BINARY[name], args[0], args[1])]
    if name in _MOVEMENT:
        return [_movement(prim, args, params, _MOVEMENT[name])]
    if name == "integer_pow":
        return [_integer_pow(args[0], params["y"])]
    if name == "dot_general":
        return [_dot_general(args[0], args[1], params["dimension_numbers"])]
    if name == "convert_element_type":
        if not np.issubdtype(np.dtype(params["new_dtype"]), np.floating):
            raise UnsupportedPrimitiveError(f"convert_element_type to {params['new_dtype']}")
        return [args[0]]
    if name == "select_n":
        return [_select_n(*args)]
    if name == "reduce_sum":
        return [_reduce(operator.add, args[0], params["axes"])]
    if name == "reduce_max":
        return [_reduce(ca.fmax, args[0], params["axes"])]
    if name == "reduce_min":
        return [_reduce(ca.fmin, args[0], params["axes"])]
    if name == "clamp":
        return [_clamp(*args)]
    if name == "stop_gradient":
        return [args[0]]
    raise UnsupportedPrimitiveError(name)


def _eval_jaxpr(jaxpr, consts, args):
    env: dict[Any, Any] = {}

    def read(v):
        if isinstance(v, jax.extend.core.Literal):
            return np.asarray(v.val)
        return env[v]

    for var, val in zip(jaxpr.constvars, consts):
        env[var] = np.asarray(val)
    for var, val in zip(jaxpr.invars, args):
        env[var] = val
    for eqn in jaxpr.eqns:
        outs = _eval_eqn(eqn, [read(v) for v in eqn.invars])
        for var, val in zip(eqn.outvars, outs):
            env[var] = val
    return [read(v) for v in jaxpr.outvars]


# ----------------------------------------------------------------------------- public translator

def _shape_of(x) -> tuple[int, ...]:
    return tuple(np.shape(x)) if not hasattr(x, "shape") else tuple(x.shape)


def _sx_to_array(sym: ca.SX, shape: tuple[int, ...]) -> np.ndarray:
    out = np.empty(shape, dtype=object)
    for idx in np.ndindex(shape):
        if len(shape) == 0:
            out[idx] = sym[0, 0]
        elif len(shape) == 1:
            out[idx] = sym[idx[0]]
        else:
            out[idx] = sym[idx[0], idx[1]]
    return out


def _array_to_sx(a) -> ca.SX:
    a = np.asarray(a)
    if a.ndim > 2:
        raise ValueError(f"CasADi matrices are at most 2-D; got an output of shape {a.shape}")
    obj = _as_object(a)
    cell = lambda v: v if isinstance(v, ca.SX) else ca.SX(float(v))
    if obj.ndim == 0:
        return cell(obj[()])
    if obj.ndim == 1:
        return ca.vertcat(*[cell(v) for v in obj]) if obj.size else ca.SX(0, 1)
    return ca.vertcat(*[ca.horzcat(*[cell(v) for v in row]) for row in obj])


def to_casadi(
    fun: Callable,
    example_args: Sequence[Any],
    name: str = "f",
    names_in: Sequence[str] | None = None,
    names_out: Sequence[str] | None = None,
) -> ca.Function:
    """Translate a JAX function into an SX :class:`casadi.Function`.

    ``example_args`` fix the input shapes (0-, 1- or 2-D arrays; scalars become 1x1, vectors
    columns). Outputs may be a single array or a tuple of arrays. The translation is exact: the
    CasADi function evaluates the same arithmetic as JAX in float64.
    """
    shapes = [_shape_of(a) for a in example_args]
    for s in shapes:
        if len(s) > 2:
            raise ValueError(f"inputs must be at most 2-D for CasADi, got shape {s}")
    if not jax.config.jax_enable_x64:
        raise RuntimeError("jaxho needs float64 JAX (jax_enable_x64); import jaxho before using JAX")
    specs = [jax.ShapeDtypeStruct(s, jnp.float64) for s in shapes]
    closed = jax.make_jaxpr(fun)(*specs)
    names_in = list(names_in) if names_in else [f"i{k}" for k in range(len(shapes))]
    syms = [ca.SX.sym(n, *(s + (1,) * (2 - len(s))) if len(s) < 2 else s) for n, s in zip(names_in, shapes)]
    args = [_sx_to_array(sym, s) for sym, s in zip(syms, shapes)]
    outs = _eval_jaxpr(closed.jaxpr, list(closed.consts), args)
    sx_outs = [_array_to_sx(o) for o in outs]
    names_out = list(names_out) if names_out else [f"o{k}" for k in range(len(sx_outs))]
    return ca.Function(name, syms, sx_outs, names_in, names_out)


# ----------------------------------------------------------------------------- Callback path

def _block_diag_sparsity(nrow: int, ncol: int, rows_of_stage: np.ndarray, d: int) -> ca.Sparsity:
    """Sparsity of ``d (output nonzeros) / d (input)`` for a stagewise map.

    ``rows_of_stage[k]`` are the row indices (linear positions of the output's nonzeros) of stage
    ``k``; the input has ``d`` entries per stage, column-major. Returns the pattern and checks that
    its nonzeros come stage by stage, input entry by input entry, output row by output row.
    """
    K, p = rows_of_stage.shape
    k, a, b = np.meshgrid(np.arange(K), np.arange(d), np.arange(p), indexing="ij")
    rows = rows_of_stage[k, b].ravel()
    cols = (k * d + a).ravel()
    sp = ca.Sparsity.triplet(nrow, ncol, rows.tolist(), cols.tolist())
    r2, c2 = (np.asarray(v) for v in sp.get_triplet())
    if not (np.array_equal(r2, rows) and np.array_equal(c2, cols)):
        raise AssertionError("stagewise Jacobian pattern is not in stage-major order")
    return sp


class JaxCallback(ca.Callback):
    """A JAX function applied stage by stage, as one :class:`casadi.Callback` for all stages.

    ``stage_fun(*xs) -> tuple of vectors`` maps per-stage input vectors ``x_i (d_i,)`` to per-stage
    output vectors ``(p_j,)``. The callback takes ``d_i x K`` matrices (one column per stage) and
    returns ``p_j x K`` matrices, evaluated by one jitted ``vmap`` call. Each output's Jacobian is
    block diagonal over stages, and CasADi is told so; the Jacobian function is again a
    :class:`JaxCallback` (of ``jax.jacfwd`` of the stage function), so derivatives of every order,
    and hence IPOPT's exact Hessian, come from JAX.

    Keep a reference to the object for as long as a CasADi function uses it.
    """

    def __init__(self, name: str, stage_fun: Callable, in_dims: Sequence[int], out_dims: Sequence[int],
                 n_stages: int, opts: dict | None = None, *, _out_sparsity=None, _passive=()):
        ca.Callback.__init__(self)
        self._stage_fun = stage_fun
        self._in_dims = [int(d) for d in in_dims]
        self._out_dims = [int(d) for d in out_dims]
        self._K = int(n_stages)
        # outputs: dense p_j x K, unless a derivative level hands in its block-diagonal pattern
        self._out_sp = list(_out_sparsity) if _out_sparsity else [ca.Sparsity.dense(p, self._K) for p in self._out_dims]
        for sp, p in zip(self._out_sp, self._out_dims):
            if sp.nnz() != p * self._K:
                raise ValueError("output pattern does not hold p nonzeros per stage")
        self._passive = list(_passive)  # sparsities of inputs the function ignores (nominal outputs)
        batched = jax.vmap(lambda *xs: tuple(stage_fun(*xs)))
        self._batched = jax.jit(lambda *xs: tuple(jnp.ravel(o) for o in batched(*xs)))
        self._children: list[ca.Function] = []
        self.construct(name, dict(opts or {}))

    def get_n_in(self):
        return len(self._in_dims) + len(self._passive)

    def get_n_out(self):
        return len(self._out_dims)

    def get_sparsity_in(self, i):
        if i < len(self._in_dims):
            return ca.Sparsity.dense(self._in_dims[i], self._K)
        return self._passive[i - len(self._in_dims)]

    def get_sparsity_out(self, j):
        return self._out_sp[j]

    def eval(self, arg):
        xs = [np.asarray(arg[i].full(), dtype=np.float64).T for i in range(len(self._in_dims))]
        outs = self._batched(*xs)
        return [ca.DM(sp, np.asarray(o, dtype=np.float64)) for sp, o in zip(self._out_sp, outs)]

    def has_jac_sparsity(self, oind, iind):
        return True

    def get_jac_sparsity(self, oind, iind, symmetric):
        return self._jac_pattern(oind, iind)

    def _jac_pattern(self, j: int, i: int) -> ca.Sparsity:
        sp_j = self._out_sp[j]
        ncol = self.get_sparsity_in(i).numel()
        if i >= len(self._in_dims):
            return ca.Sparsity(sp_j.numel(), ncol)
        nz_rows = np.asarray(sp_j.find(), dtype=np.int64).reshape(self._K, self._out_dims[j])
        return _block_diag_sparsity(sp_j.numel(), ncol, nz_rows, self._in_dims[i])

    def has_jacobian(self):
        return True

    def get_jacobian(self, name, inames, onames, opts):
        n_act, K = len(self._in_dims), self._K
        stage_fun, in_dims = self._stage_fun, self._in_dims

        sizes = np.cumsum([0] + in_dims)
        out_sizes = np.cumsum([0] + self._out_dims)

        def jac_stage(*xs):
            # one jacfwd over all inputs at once keeps the graph (and the compile time) of the next
            # derivative level small; the blocks are sliced out of it
            def flat(z):
                parts = [z[sizes[i]:sizes[i + 1]] for i in range(n_act)]
                return jnp.concatenate([jnp.ravel(o) for o in stage_fun(*parts)])

            J = jax.jacfwd(flat)(jnp.concatenate([jnp.ravel(x) for x in xs]))
            outs = []
            for j in range(len(self._out_dims)):
                for i in range(n_act):
                    block = J[out_sizes[j]:out_sizes[j + 1], sizes[i]:sizes[i + 1]]
                    outs.append(jnp.ravel(block.T))  # input entry major, output row minor: CCS order
            return tuple(outs)

        out_sp, dims = [], []  # every (output, input) block; passive inputs give empty blocks (dim 0)
        for j in range(len(self._out_dims)):
            for i in range(self.get_n_in()):
                out_sp.append(self._jac_pattern(j, i))
                dims.append(self._out_dims[j] * in_dims[i] if i < n_act else 0)
        # the Jacobian function returns every (output, input) block, passive ones empty
        passive = list(self._passive) + list(self._out_sp)
        act_sp = [s for s, d in zip(out_sp, dims) if d > 0]
        act_dims = [d for d in dims if d > 0]
        inner = JaxCallback(name + "_inner", jac_stage, in_dims, act_dims, K, _out_sparsity=act_sp, _passive=passive)
        self._children.append(inner)
        if all(d > 0 for d in dims):
            return inner
        # scatter the active blocks into the full list, adding empty outputs for passive inputs
        syms = [ca.MX.sym(n, inner.sparsity_in(k)) for k, n in enumerate(inames)]
        active = inner(*syms)
        active = list(active) if isinstance(active, (list, tuple)) else [active]
        res, it = [], iter(active)
        for sp, d in zip(out_sp, dims):
            res.append(next(it) if d > 0 else ca.MX(sp.size1(), sp.size2()))
        wrapper = ca.Function(name, syms, res, inames, onames, dict(opts or {}))
        self._children.append(wrapper)
        return wrapper
