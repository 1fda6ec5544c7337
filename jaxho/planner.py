"""``HandoverPlanner``: the NLP built once, solved for any task from any start."""

from __future__ import annotations

import dataclasses
import time
from collections.abc import Mapping
from dataclasses import dataclass, field
from typing import TYPE_CHECKING, Any

import numpy as np

from . import compiled
from .config import Config, load_config
from .cost import cost_dict
from .errors import ConfigError
from .formulation import Formulation, build_nlp, differs_in_mesh, formulation, mismatch
from .formulation.base import worst_row
from .guess import Guess
from .handover import handover_index
from .layout import Layout
from .ocp import NLP
from .states import position_rmse
from .tasks import validate_task

if TYPE_CHECKING:
    from .feasibility import PlanClearance, PlanFidelity

SUCCESS = "Solve_Succeeded"
#: the status of a scene refused before any solve: its obstacles provably leave no plan (jaxho.corridor.enclosed)
INFEASIBLE_SCENE = "Infeasible_Scene"


@dataclass
class Solution:
    """One solve: IPOPT's verdict, the trajectories, the multipliers and the timings.

    ``success`` is ``status == "Solve_Succeeded"``; ``Solved_To_Acceptable_Level`` is reported in
    ``status`` but is not a success. ``solve_time`` is the IPOPT call, ``init_time`` the time to
    make the initial guess (the cold start's too: a few ms, a scene's corridors tens). :attr:`fidelity` (computed on first access, so
    no timing includes it) says how far the plan is from the continuous dynamics.
    """

    task: np.ndarray
    success: bool
    status: str
    iterations: int
    solve_time: float
    init_time: float
    cost: dict[str, float]
    x_uav: np.ndarray
    x_ugv: np.ndarray
    u_uav: np.ndarray
    u_ugv: np.ndarray
    eps: np.ndarray
    kappa: np.ndarray
    nu: np.ndarray
    dt: np.ndarray
    handover_index: int
    w: np.ndarray
    lam_x: np.ndarray
    lam_g: np.ndarray
    init_source: str = "cold"
    info: dict[str, Any] = field(default_factory=dict)
    obstacles: np.ndarray | None = None  # (m, 5) rows [x, y, radius, vx, vy] of a scene solve (jaxho.obstacles)
    cfg: Config | None = field(default=None, repr=False, compare=False)  # the planner's (default: configs/default.toml)
    _fidelity: tuple | None = field(default=None, init=False, repr=False, compare=False)

    @property
    def total_time(self) -> float:
        return self.init_time + self.solve_time

    @property
    def mission_time(self) -> float:
        return float(np.sum(self.dt))

    @property
    def fidelity(self) -> PlanFidelity:
        """How far this plan is from the continuous dynamics (docs/formulation.md §6), a
        :class:`~jaxho.feasibility.PlanFidelity`: ``fidelity.max_step_uav`` is the largest one-step UAV
        position error (m, a float), ``fidelity.open_loop_uav`` the open-loop end error. NaN for a solve
        without finite values. Computed on first access (outside every timing) and cached until the
        plan's states, inputs or steps change."""
        from .feasibility import Fidelity, fidelity

        arrays = tuple(np.ascontiguousarray(a, dtype=np.float64) for a in
                       (self.x_uav, self.x_ugv, self.u_uav, self.u_ugv, self.dt))
        key = hash(b"".join(a.tobytes() for a in arrays))
        if self._fidelity is None or self._fidelity[0] != key:
            cfg = self.cfg or load_config()
            if not all(np.all(np.isfinite(a)) for a in arrays):
                value = Fidelity.undefined(1, cfg.nlp.horizon, cfg.fidelity.tolerance).plan(0)
            else:
                value = fidelity(*(a[None] for a in arrays), cfg=cfg).plan(0)
            self._fidelity = (key, value)
        return self._fidelity[1]

    @property
    def clearance(self) -> PlanClearance | None:
        """The plan's dense obstacle clearance (:func:`jaxho.feasibility.clearance`, one plan), a
        :class:`~jaxho.feasibility.PlanClearance` of numbers: ``clearance.worst`` is the smaller robot clearance
        in metres (a float; negative = inside an obstacle), ``clearance.uav``, ``clearance.ugv`` each robot's.
        ``None`` for an obstacle-free solve, NaN for one without finite values."""
        if self.obstacles is None:
            return None
        from .feasibility import PlanClearance, clearance

        arrays = tuple(np.asarray(a, dtype=np.float64) for a in (self.x_uav, self.x_ugv, self.u_uav, self.u_ugv, self.dt))
        if not all(np.all(np.isfinite(a)) for a in arrays):
            nan = float("nan")
            return PlanClearance(nan, nan, nan, nan)
        return clearance(*(a[None] for a in arrays), self.obstacles[None], cfg=self.cfg or load_config()).plan(0)

    def as_guess(self, with_duals: bool = False) -> Guess:
        """This solution as a start for another solve (primal, or primal-dual)."""
        return Guess(self.w.copy(), source="solution",
                     lam_x0=self.lam_x.copy() if with_duals else None,
                     lam_g0=self.lam_g.copy() if with_duals else None)

    def summary(self) -> str:
        c = self.cost
        why = f"\nwhy: {self.info['why']}" if "why" in self.info else ""
        return (f"{self.status}  iterations={self.iterations}  solve={self.solve_time:.3f}s  "
                f"init={self.init_time:.3f}s  cost: time={c['time']:.3f} kappa={c['kappa']:.3f} "
                f"state={c['state']:.3f} total={c['total']:.3f}  mission={self.mission_time:.2f}s  "
                f"handover k={self.handover_index}\nfidelity: {self.fidelity.summary()}{why}")


def _fit_duals(guess: Guess, layout: Layout, max_obstacles: int) -> Guess:
    """A guess's constraint multipliers fitted to ``layout``'s rows. A scene NLP's own rows come after the
    obstacle-free NLP's, so a guess from another scene (any obstacle count up to ``max_obstacles``, or
    none) keeps those and starts the rest at 0; any other size is left for :meth:`Guess.check` to refuse."""
    if guess.lam_g0 is None:
        return guess
    lam = np.asarray(guess.lam_g0, dtype=np.float64).reshape(-1)
    base = layout.n_g_base
    sizes = {dataclasses.replace(layout, obstacles=m).n_g for m in range(max_obstacles + 1)}
    if lam.size != layout.n_g and lam.size in sizes:
        lam = np.concatenate([lam[:base], np.zeros(layout.n_g - base)])
    return dataclasses.replace(guess, lam_g0=lam)


def _after(failed: Solution, retry: Solution, source: str, init_time: float) -> Solution:
    """``retry`` as the result of a solve that first failed with ``failed``: both attempts' iterations and
    IPOPT time counted, the first start's time, ``source`` naming the chain."""
    retry.iterations += failed.iterations
    retry.solve_time += failed.solve_time
    retry.init_time, retry.init_source = init_time + retry.init_time, source  # the retry's own start counted too
    return retry


def _prefixed(options: Mapping[str, Any]) -> dict[str, Any]:
    return {k if k.startswith("ipopt.") else f"ipopt.{k}": v for k, v in options.items()}


class HandoverPlanner:
    """The handover NLP with IPOPT, built once and reused for every task.

    >>> planner = HandoverPlanner(load_config())
    >>> sol = planner.solve(task)            # cold start
    >>> sol = planner.solve(task, init=g)    # any Guess (or a previous Solution)
    """

    def __init__(self, cfg: Config | None = None, backend: str = "translate", ipopt: Mapping[str, Any] | None = None,
                 solver_options: Mapping[str, Any] | None = None):
        """``ipopt``: IPOPT options over ``[ipopt]``; ``solver_options``: CasADi ``nlpsol`` options for every
        solver built (e.g. an ``iteration_callback``, as :mod:`jaxho.race` uses)."""
        self.cfg = cfg or load_config()
        self.formulation: Formulation = formulation(self.cfg)
        t0 = time.perf_counter()
        self.nlp: NLP = build_nlp(self.cfg, backend)
        opts = {"print_time": False, "error_on_fail": False, "ipopt.sb": "yes", **self.cfg.ipopt.options()}
        if ipopt:
            opts.update(_prefixed(ipopt))
        opts.update(solver_options or {})
        self.options = opts
        self._solvers: dict[Any, Any] = {}  # solver key -> its solver
        self._builds: dict[Any, tuple] = {}  # solver key -> (compiled.Build, name, NLP, options): a library compiling
        self._solvers["cold"] = self._nlpsol("cold", "handover", self.nlp, opts)
        self.backend = backend
        self._scenes: dict[tuple[int, bool], NLP] = {}  # scene NLPs by obstacle count and elasticity, built on first use
        self._names: dict[tuple, Any] = {}  # their rows' names (a failed solve's "why") and the UGV's rows among them
        if backend == "callback":
            self._compile_callbacks()
        self.build_time = time.perf_counter() - t0

    def solver_for(self, preset: str, obstacles: int = 0, retry: bool = False, stop: Mapping[str, Any] | None = None):
        """The IPOPT solver with the warm-start preset ``preset`` laid over the cold options (built once);
        ``obstacles = m > 0``: that of the scene NLP of ``m`` obstacles (:meth:`scene_nlp`; ``retry``: its
        elastic retry NLP). ``stop``: IPOPT's limits for a solve with a deadline (``max_wall_time``, ``max_iter``)
        laid over those (one more solver per distinct limit, sharing the compiled functions)."""
        stop = tuple(sorted((stop or {}).items()))
        key = (preset if not obstacles else (preset, obstacles, retry)) if not stop else (preset, obstacles, retry, stop)
        if key in self._builds:  # its library was compiling in the background: once it is there, the solver uses it
            build, name, nlp, options = self._builds[key]
            done = compiled.refreshed(name, "ipopt", nlp.problem(), options, build)
            if done is not None:
                self._solvers[key] = done[0]
                del self._builds[key]
        if key not in self._solvers:
            nlp = self.scene_nlp(obstacles, retry) if obstacles else self.nlp
            extra = {**_prefixed(self.cfg.warm.options(preset)), **_prefixed(dict(stop))}
            name = f"handover_{preset}" + (f"_{obstacles}obstacles" if obstacles else "") + ("_elastic" if retry else "")
            self._solvers[key] = self._nlpsol(key, name, nlp, {**self.options, **extra})
        return self._solvers[key]

    @property
    def solver(self):
        """The IPOPT solver of the cold start's options (:meth:`solver_for` ``("cold")``)."""
        return self.solver_for("cold")

    @property
    def compiling(self) -> bool:
        """Whether a solver of this planner still runs in CasADi's virtual machine while its library compiles in
        the background (``[codegen] background``; :mod:`jaxho.compiled`)."""
        return any(not b[0].path.exists() for b in self._builds.values())

    def _nlpsol(self, key, name: str, nlp: NLP, options: dict):
        fn, build = compiled.nlpsol_build(name, "ipopt", nlp.problem(), options, self.cfg.codegen)
        if build.action == "compiling":
            self._builds[key] = (build, name, nlp, options)
        return fn

    def scene_nlp(self, m: int, retry: bool = False) -> NLP:
        """The NLP of a scene with ``1 <= m <= obstacles.max`` obstacles (docs/formulation.md §2.1),
        built on first use (seconds) and reused for every scene of that many: the obstacles are parameters.
        ``retry``: the elastic NLP of a failed scene's retry (slacks weighted ``obstacles.retry_slack_weight``)."""
        if not 1 <= m <= self.cfg.obstacles.max:
            raise ValueError(f"a scene NLP has 1 to obstacles.max = {self.cfg.obstacles.max} obstacles, got {m}")
        if (m, retry) not in self._scenes:
            cfg = self.cfg.replace(obstacles={"slack_weight": self.cfg.obstacles.retry_slack_weight}) if retry else self.cfg
            self._scenes[(m, retry)] = build_nlp(cfg, self.backend, obstacles=m)
        return self._scenes[(m, retry)]

    def preset_for(self, guess: Guess) -> str:
        """``"cold"`` for the cold start, else ``warm.dual_preset`` or ``warm.preset`` by whether the
        guess carries multipliers."""
        if guess.source == "cold":
            return "cold"
        return self.cfg.warm.dual_preset if guess.lam_x0 is not None else self.cfg.warm.preset

    def _compile_callbacks(self) -> None:
        """Evaluate every derivative IPOPT will ask for once, so JAX compiles them at build time."""
        from .tasks import sample_task

        task = sample_task(0, 0, self.cfg)
        w0, p = self.cold_start(task).w0, task
        for name in ("nlp_f", "nlp_g", "nlp_grad_f", "nlp_jac_g"):
            self.solver.get_function(name)(w0, p)
        self.solver.get_function("nlp_hess_l")(w0, p, 1.0, np.ones(self.layout.n_g))

    @property
    def layout(self) -> Layout:
        return self.nlp.layout

    def cold_start(self, task, obstacles=None) -> Guess:
        """The formulation's cold start (docs/formulation.md §2, §2.3); with ``obstacles``, along the corridors through
        them (a scene, §2.1.1). Its ``init_time`` is the time it took (a scene's corridors: tens of milliseconds)."""
        t0 = time.perf_counter()
        g = self.formulation.cold_start(task, obstacles)
        return dataclasses.replace(g, init_time=time.perf_counter() - t0)

    def guess(self, task, init=None, obstacles=None) -> Guess:
        """The full NLP start for ``task`` from any source: ``None`` (cold; around ``obstacles`` if
        given), a :class:`Guess`, a :class:`Solution`, a surrogate (anything with ``predict``) or one
        task's ``Prediction``."""
        if init is None:
            return self.cold_start(task, obstacles)
        if isinstance(init, Solution):
            return init.as_guess()
        if isinstance(init, Guess):
            return init
        t0 = time.perf_counter()
        if hasattr(init, "predict"):
            self._check_objective(init)
            sees = obstacles is not None and len(obstacles) and getattr(init, "obstacle_slots", 0)
            kw = {"obstacles": obstacles} if sees else {}
            from .surrogate.predict import Surrogate

            if isinstance(init, Surrogate):  # the planner's own fusion weights ([inference] fuse of its config)
                kw["fuse"] = dict(self.cfg.inference.fuse)
            pred = init.predict(np.asarray(task)[None], **kw)
            source = getattr(init, "source", "surrogate")
        elif hasattr(init, "x_uav") and hasattr(init, "dt"):
            pred, source = init, "prediction"
        else:
            raise TypeError(f"init must be None, a Guess, a Solution, a surrogate or a prediction, "
                            f"got {type(init).__name__}")
        xa, xg, dt = (np.asarray(getattr(pred, f)) for f in ("x_uav", "x_ugv", "dt"))
        if xa.ndim == 3:
            if xa.shape[0] != 1:
                raise ValueError(f"a prediction for one task is needed, got {xa.shape[0]}")
            xa, xg, dt = xa[0], xg[0], dt[0]
        made_for = getattr(pred, "tasks", None)
        if made_for is not None and not np.allclose(np.asarray(made_for).reshape(-1), np.asarray(task)):
            raise ValueError("the prediction was made for another task")
        bend = self.cfg.corridor.enabled and self.cfg.corridor.warm  # into the corridor nearest to it (jaxho.corridor)
        g = self.formulation.start(task, xa, xg, dt, source=source, obstacles=obstacles, bend=bend)
        lam_x, lam_g = getattr(pred, "lam_x", None), getattr(pred, "lam_g", None)
        if lam_x is not None and lam_g is not None:
            lam_x, lam_g = np.asarray(lam_x).reshape(-1), np.asarray(lam_g).reshape(-1)
        else:  # the start's own fit, if any ([warm] duals)
            lam_x, lam_g = g.lam_x0, g.lam_g0
        return Guess(g.w0, source=source, lam_x0=lam_x, lam_g0=lam_g, init_time=time.perf_counter() - t0)

    def _check_objective(self, surrogate) -> None:
        """Refuse a surrogate trained on the optima of another formulation or objective than this planner's
        (:func:`jaxho.formulation.mismatch`)."""
        theirs = getattr(surrogate, "cfg", None)
        if theirs is None:
            return
        differ = mismatch(self.cfg, theirs)
        if differ:
            where = getattr(surrogate, "path", None)
            what = "formulation" if differs_in_mesh(self.cfg, theirs) else "objective"
            raise ConfigError(f"the surrogate{f' at {where}' if where else ''} was trained for another {what} "
                              f"({differ}); load the model trained for this planner's")

    def solve(self, task, init=None, fallback: bool | None = None, preset: str | None = None, obstacles=None,
              handed_over: bool = False, elastic: bool = True, stop: Mapping[str, Any] | None = None,
              hold_ugv: bool = False) -> Solution:
        """Solve one ``(32,)`` task from ``init`` (see :meth:`guess`; ``None`` is the cold start of docs/formulation.md §2).

        ``obstacles``: an ``(m, 5)`` array of rows ``[x, y, radius, vx, vy]`` (docs/formulation.md §2.1,
        :func:`jaxho.obstacles.validate_obstacles` says what is refused), solved in the scene NLP, which
        has ``obstacles.max`` slots; ``None`` is the obstacle-free NLP, unchanged. A scenes model
        (``init.obstacle_slots > 0``) is given the obstacles; an obstacle-free one predicts the empty world's
        plan. A start made here (cold, or from a prediction) has its nodes moved out of the obstacles.

        A warm start uses the IPOPT options of its preset (:meth:`preset_for`; ``"cold"`` = the
        cold start's own options, the paper's comparison), recorded in ``info["preset"]``; ``preset``
        overrides it for a warm start.
        If a warm-started solve fails and ``fallback`` (default ``warm.fallback_cold``), the task is
        solved again from the cold start; the result then reports both attempts' iterations and time
        and ``info["fallback"]`` holds the warm attempt's status. A scene that still fails is retried
        from the cold start in the elastic NLP (``obstacles.retry_slack_weight > 0``; IPOPT often stops a
        hard-row scene in a local infeasibility that the slacks lead it out of): a success there has every
        slack <= ``obstacles.slack_tol``, ``init_source`` ends in ``+elastic`` and ``info["elastic_retry"]``
        holds the failed attempt's status (``elastic=False``: no such retry). ``stop``: limits of IPOPT's for each
        attempt, e.g. ``{"max_wall_time": 0.2}`` (a replan's deadline): a solve stopped there is a failure whose
        ``w`` is IPOPT's last iterate (status ``Maximum_WallTime_Exceeded``). ``hold_ugv`` (with ``handed_over``):
        the UGV's states and inputs are held at the start's (fixed variables, which IPOPT takes out of the problem) and
        its rows (dynamics, obstacles) lifted, so that the solve plans the UAV alone (:meth:`_hold_ugv`); the start's
        UGV path must keep the obstacles' rows, else it is planned as usual. ``handed_over``: the parcel is already on the UAV (a replan
        after the handover): no handover is left in the plan (:func:`jaxho.formulation.variable_bounds`), any
        start's ``kappa``, ``eps`` and ``nu`` are set to 0. Bad input raises ``ValueError``; a failed
        solve returns ``success=False`` with IPOPT's status.
        """
        task = validate_task(task, self.cfg)
        if obstacles is not None:
            from .obstacles import validate_obstacles

            obstacles = validate_obstacles(obstacles, task, self.cfg)
        if obstacles is not None and len(obstacles):
            from .corridor import enclosed

            why = enclosed(task, obstacles, self.cfg)
            if why is not None:  # a proof that no plan exists: refused with its reason, IPOPT not called
                return self._refused(task, obstacles, why)
        guess = self.guess(task, init, obstacles)
        if preset is not None:
            self.cfg.warm.options(preset)  # a KeyError naming the known presets
        chosen = preset if preset is not None and guess.source != "cold" else self.preset_for(guess)
        hold = hold_ugv and handed_over
        sol = self._solve(task, guess, chosen, obstacles, handed_over=handed_over, stop=stop, hold_ugv=hold)
        fallback = self.cfg.warm.fallback_cold if fallback is None else fallback
        if not sol.success and fallback and guess.source != "cold":
            cold = self._solve(task, self.cold_start(task, obstacles), "cold", obstacles, handed_over=handed_over, stop=stop)
            cold.info["fallback"] = {"warm_source": guess.source, "warm_status": sol.status,
                                     "warm_iterations": sol.iterations, "warm_solve_time": sol.solve_time}
            sol = _after(sol, cold, f"{guess.source}+cold", guess.init_time)
        if not sol.success and elastic and obstacles is not None and self.cfg.obstacles.retry_slack_weight > 0:
            again = self._solve(task, self.cold_start(task, obstacles), "cold", obstacles, retry=True,
                                handed_over=handed_over, stop=stop)
            again.info["elastic_retry"] = {"status": sol.status, "iterations": sol.iterations,
                                           "solve_time": sol.solve_time, "init_source": sol.init_source}
            if "fallback" in sol.info:
                again.info["fallback"] = sol.info["fallback"]
            sol = _after(sol, again, f"{sol.init_source}+elastic", sol.init_time)
        return sol

    def _refused(self, task: np.ndarray, obstacles: np.ndarray, why: str) -> Solution:
        """A scene with no plan (:func:`jaxho.corridor.enclosed`): a failed solution of status ``Infeasible_Scene``
        whose ``info["why"]`` says why, at the cold start, with no iterations."""
        guess = self.cold_start(task, obstacles)
        sol = self._solution(task, guess.w0, np.zeros(self.layout.n_w), np.zeros(self.layout.n_g),
                             f"{INFEASIBLE_SCENE}: {why}", 0, 0.0, guess)
        sol.obstacles = obstacles.copy()
        sol.info["why"] = why
        return sol

    def _solve(self, task: np.ndarray, guess: Guess, preset: str = "cold", obstacles: np.ndarray | None = None,
               retry: bool = False, handed_over: bool = False, stop: Mapping[str, Any] | None = None,
               hold_ugv: bool = False) -> Solution:
        m = 0 if obstacles is None else len(obstacles)  # no obstacles: the obstacle-free NLP itself
        nlp = self.scene_nlp(m, retry) if m else self.nlp
        solver = self.solver_for(preset, m, retry, stop)
        form = self.formulation
        lbw, ubw = form.bounds(task, nlp.layout, handed_over)
        lbg, ubg = form.row_bounds(nlp.lbg, nlp.ubg, handed_over)
        guess = _fit_duals(guess, nlp.layout, self.cfg.obstacles.max).check(self.layout, n_g=nlp.layout.n_g)
        if handed_over:  # no handover left: the start's handover variables (if any) at their only values
            guess = form.handed_over(guess)
        w0, lam_x0, lam_g0, p = guess.w0, guess.lam_x0, guess.lam_g0, task
        if m:  # the node times follow from the guess's steps (their bounds' multipliers start at 0)
            from .obstacles import node_times

            extra = nlp.layout.n_w - self.layout.n_w - (self.layout.N + 1)  # an elastic NLP's slacks start at 0
            w0 = np.concatenate([w0, node_times(form.trajectories(w0)["dt"]), np.zeros(extra)])
            lam_x0 = None if lam_x0 is None else np.concatenate([lam_x0, np.zeros(nlp.layout.n_w - self.layout.n_w)])
            p = np.concatenate([task, obstacles.ravel()])
        held = False
        if hold_ugv:  # on copies: row_bounds may hand back the NLP's own arrays
            lbw, ubw, lbg, ubg = (np.array(a, dtype=np.float64, copy=True) for a in (lbw, ubw, lbg, ubg))
            held = self._hold_ugv(nlp.layout, w0, lbw, ubw, lbg, ubg, obstacles)
        args = dict(x0=w0, p=p, lbx=lbw, ubx=ubw, lbg=lbg, ubg=ubg)
        if lam_x0 is not None:
            args["lam_x0"] = lam_x0
        if lam_g0 is not None:
            args["lam_g0"] = lam_g0
        t0 = time.perf_counter()
        try:
            res = solver(**args)
            error = None
        except RuntimeError as e:  # evaluation errors inside CasADi are a failed solve, not a crash
            res, error = None, str(e)
        solve_time = time.perf_counter() - t0
        stats = solver.stats()
        status = stats.get("return_status", "Error") if error is None else f"Error: {error.splitlines()[0]}"
        iterations = int(stats.get("iter_count", 0) or 0)
        if res is None:
            w = np.full(self.layout.n_w, np.nan)
            lam_x, lam_g = np.full(self.layout.n_w, np.nan), np.full(nlp.layout.n_g, np.nan)
        else:
            n = self.layout.n_w  # a scene's node times are the sums of its steps: dropped
            x = np.asarray(res["x"]).ravel()
            if nlp.layout.elastic:  # the largest slack: how far a row is from holding (m^2)
                slack = float(np.max(x[nlp.layout.slack_index()]))
                if status == SUCCESS and slack > self.cfg.obstacles.slack_tol:
                    status = f"Obstacle_Slack ({slack:.1e} > obstacles.slack_tol)"
            w = x[:n]
            lam_x, lam_g = np.asarray(res["lam_x"]).ravel()[:n], np.asarray(res["lam_g"]).ravel()
        sol = self._solution(task, w, lam_x, lam_g, status, iterations, solve_time, guess)
        sol.obstacles = None if obstacles is None else obstacles.copy()
        if res is not None and m and nlp.layout.elastic:
            sol.info["obstacle_slack"] = slack
        sol.info["preset"] = preset
        if hold_ugv:
            sol.info["ugv_held"] = bool(held)
        if res is not None and not sol.success:  # why: the row furthest from holding where IPOPT stopped
            viol, row = worst_row(np.asarray(res["g"]), lbg, ubg, self._row_names(nlp.layout))
            sol.info["violation"] = float(max(viol, 0.0))  # the rows' largest violation where IPOPT stopped (bounds hold)
            sol.info["why"] = (f"{status} after {iterations} iterations; " +
                               (f"worst row {row}, violated by {viol:.2e}" if viol > 0 else "every row holds (not optimal)"))
        if res is not None:  # how far the solver went: the start's positions to the solution's (m, position RMSE)
            start = form.trajectories(guess.w0)
            sol.info["start_distance"] = {r: float(position_rmse(start[f"x_{r}"], getattr(sol, f"x_{r}"), r))
                                          for r in ("uav", "ugv")}
        return sol

    def _hold_ugv(self, layout: Layout, w0, lbw, ubw, lbg, ubg, obstacles) -> bool:
        """Hold the UGV at the start ``w0``'s states and inputs (``lbw = ubw``, in place, within their boxes) and
        lift its rows (dynamics gaps, obstacle rows: ``lbg, ubg`` in place), unless the start's UGV path breaks one of
        the obstacles' rows (then nothing is changed and ``False`` is returned): after the handover the UGV's plan is
        no part of the cost, and a path it is free along gives IPOPT directions to wander in."""
        rows = self._ugv_rows(layout)
        if obstacles is not None and len(obstacles):
            from .obstacles import ROBOTS, scene_rows

            f = self.formulation.trajectories(w0)
            t = w0[layout.time_index()]
            r = np.asarray(scene_rows(f["x_uav"], f["x_ugv"], t, f["dt"], obstacles, self.cfg)).reshape(len(ROBOTS), -1)
            if np.min(r[ROBOTS.index("ugv")]) < 0:
                return False
        base = self.layout
        idx = np.concatenate([base.index(name).ravel() for name in ("x_ugv", "u_ugv")])
        v = np.clip(w0[idx], lbw[idx], ubw[idx])
        lbw[idx], ubw[idx] = v, v
        lbg[rows], ubg[rows] = -np.inf, np.inf
        return True

    def _ugv_rows(self, layout: Layout) -> np.ndarray:
        """Which rows of the NLP of ``layout`` are the UGV's (its dynamics gaps and obstacle rows), found once per NLP."""
        key = ("ugv", layout.obstacles, layout.elastic)
        if key not in self._names:
            self._names[key] = np.array([("UGV gap" in n) or ("clear of the UGV" in n) for n in self._row_names(layout)])
        return self._names[key]

    def _row_names(self, layout: Layout) -> list[str]:
        key = (layout.obstacles, layout.elastic)
        if key not in self._names:
            self._names[key] = self.formulation.row_names(layout)
        return self._names[key]

    def _solution(self, task, w, lam_x, lam_g, status, iterations, solve_time, guess: Guess) -> Solution:
        f = self.formulation.trajectories(w)
        return Solution(
            task=task, success=status == SUCCESS, status=status, iterations=iterations,
            solve_time=solve_time, init_time=guess.init_time,
            cost=cost_dict(f["x_uav"], f["kappa"], f["dt"], self.cfg.nlp),
            x_uav=f["x_uav"], x_ugv=f["x_ugv"], u_uav=f["u_uav"], u_ugv=f["u_ugv"], eps=f["eps"],
            kappa=f["kappa"], nu=f["nu"], dt=f["dt"], handover_index=int(handover_index(f["eps"])),
            w=w, lam_x=lam_x, lam_g=lam_g, init_source=guess.source, cfg=self.cfg,
        )
