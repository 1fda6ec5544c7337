"""Initial guesses: everything IPOPT starts from, as a full point of the NLP.

A :class:`Guess` is a flat primal start ``w0`` in the layout of :mod:`jaxho.layout`, optionally with
multipliers, and the time it took to make. What every start shares lives here (the inputs' fit, the
timing and push-out around obstacles, the handover's placement); each formulation
(:mod:`jaxho.formulation`) makes its cold start and its starts from trajectories with them
(:func:`jaxho.formulation.cold_start`, :func:`jaxho.formulation.from_trajectories`).
"""

from __future__ import annotations

from dataclasses import dataclass
from functools import lru_cache

import numpy as np

from .config import Config
from .layout import NX_UAV, NX_UGV, Layout


def _input_fitter(cfg: Config):
    """Jitted ``(x_uav, x_ugv, dt) -> (u_uav, u_ugv)``: inverse dynamics refined on each RK2 step, for ``cfg``'s
    robots and RK2 sub-steps (one per process; its programs kept in JAX's persistent compilation cache,
    :func:`jaxho.runtime.enable_compilation_cache`, as the surrogate's networks are). :func:`prepare` compiles it."""
    return _fitter(cfg.uav, cfg.ugv, cfg.nlp.substeps)


def prepare(cfg: Config) -> None:
    """Compile the input fitter for ``cfg``'s horizon now (``Surrogate.load`` and ``NearestMission`` do): the first warm
    start of a process then costs what the later ones do, not the ~1 s of tracing and compiling."""
    N = cfg.nlp.horizon
    _input_fitter(cfg)(np.zeros((N + 1, NX_UAV)), np.zeros((N + 1, NX_UGV)), np.full(N, cfg.nlp.dt_max))


@lru_cache(maxsize=8)
def _fitter(uav, ugv, substeps: int):
    import jax

    from .dynamics import refine_inputs, uav_inputs_from_states, uav_step, ugv_inputs_from_states, ugv_step
    from .runtime import enable_compilation_cache

    enable_compilation_cache()
    uav_fine, ugv_fine = uav_step(uav, substeps), ugv_step(ugv, substeps)

    def fit(xa, xg, dt):
        ua = refine_inputs(uav_fine, xa, uav_inputs_from_states(xa, dt, uav), dt)
        ug = refine_inputs(ugv_fine, xg, ugv_inputs_from_states(xg, dt, ugv), dt)
        return ua, ug

    return jax.jit(fit)


@dataclass(frozen=True)
class Guess:
    """A full NLP start. ``lam_x0``/``lam_g0`` are optional multiplier guesses."""

    w0: np.ndarray
    source: str = "custom"
    lam_x0: np.ndarray | None = None
    lam_g0: np.ndarray | None = None
    init_time: float = 0.0

    def check(self, layout: Layout, n_g: int | None = None) -> Guess:
        """This guess, if its sizes are ``layout``'s (``n_g``: the rows of the NLP it starts, if not
        ``layout.n_g``) and ``w0`` is finite; else ``ValueError`` naming the problem."""
        w0 = np.asarray(self.w0, dtype=np.float64).reshape(-1)
        if w0.size != layout.n_w:
            raise ValueError(f"guess has {w0.size} entries, the NLP has {layout.n_w}")
        if not np.all(np.isfinite(w0)):
            bad = int(np.flatnonzero(~np.isfinite(w0))[0])
            raise ValueError(f"guess entry {bad} is not finite")
        for name, lam, n in (("lam_x0", self.lam_x0, layout.n_w), ("lam_g0", self.lam_g0, n_g or layout.n_g)):
            if lam is not None and np.asarray(lam).size != n:
                raise ValueError(f"{name} has {np.asarray(lam).size} entries, expected {n}")
        return self


def push_clear(x_uav: np.ndarray, x_ugv: np.ndarray, dt: np.ndarray, obstacles, cfg: Config) -> None:
    """Makes a start clear of a scene's obstacles, in place: its steps ``dt`` scaled to a mission duration at
    which no obstacle holds a goal (:func:`jaxho.obstacles.goal_free_duration`; unchanged where none does at
    the start's own), then both robots' nodes moved out of the obstacles they lie in at the
    nodes' times, inflated by the robot's radius and ``obstacles.margin`` (:func:`jaxho.obstacles.push_out`).
    Nothing without obstacles."""
    if obstacles is None or not len(obstacles):
        return
    from .obstacles import goal_free_duration, node_times, push_out, robot_radius

    T = float(np.sum(dt))
    T_free = goal_free_duration(T, {"uav": x_uav[-1, :2], "ugv": x_ugv[-1, :2]}, obstacles, cfg)
    if T_free != T:
        dt[:] = np.clip(dt * (T_free / T), cfg.nlp.dt_min, cfg.nlp.dt_max)
    t = node_times(dt)
    for robot, x in (("uav", x_uav), ("ugv", x_ugv)):
        x[:, :2] = push_out(x[:, :2], t, obstacles, robot_radius(cfg, robot) + cfg.obstacles.margin)


def handover_at(x_uav: np.ndarray, x_ugv: np.ndarray, cfg: Config, first: int = 0) -> dict:
    """A start's handover variables (docs/formulation.md §5) for the node ``g >= first`` where the UAV is
    closest to the point above the UGV: ``kappa = 1`` up to ``g`` and 0 after, ``eps_g = 1``,
    ``nu_g = clip(d_g, 0, nu_max)`` (``d``: the squared distance)."""
    from .handover import distance_sq

    N = len(x_uav) - 1
    d = np.asarray(distance_sq(x_uav[:N], x_ugv[:N], cfg.nlp.handover_height))
    k = first + int(np.argmin(d[first:]))
    eps, nu = np.zeros(N), np.zeros(N)
    eps[k], nu[k] = 1.0, np.clip(d[k], 0.0, cfg.nlp.nu_max)
    return {"kappa": (np.arange(N + 1) <= k).astype(float), "eps": eps, "nu": nu}


def fit_inputs(x_uav: np.ndarray, x_ugv: np.ndarray, dt: np.ndarray, cfg: Config) -> tuple[np.ndarray, np.ndarray]:
    """The inputs of a start (docs/formulation.md §5): finite-difference inverse dynamics refined by
    Gauss-Newton on each RK2 step (jitted, :func:`_input_fitter`), clipped to their boxes."""
    u, g = cfg.uav, cfg.ugv
    ua, ug = (np.array(v) for v in _input_fitter(cfg)(x_uav, x_ugv, dt))
    ua = np.clip(ua, u.thrust_min, u.thrust_max)
    ug[:, 0] = np.clip(ug[:, 0], g.force_min, g.force_max)
    ug[:, 1] = np.clip(ug[:, 1], g.zeta_min, g.zeta_max)
    return ua, ug
