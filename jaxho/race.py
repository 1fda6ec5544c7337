"""Racing warm starts (docs/formulation.md §5): one task, several starts, one solver process each; the first success wins.

A task has several optima of almost equal cost, and the surrogate's prediction can sit between two of
them. Its variants sit elsewhere: each start of ``[warm] race`` is the surrogate's prediction with
another set of UAV mirror images averaged into it (``[]`` = the network alone; see
:meth:`jaxho.Surrogate.predict`'s ``reflections``). :class:`RacingPlanner` solves all of them at once,
each in its own process with the warm preset. When one succeeds, the others stop at their next
iteration (an IPOPT iteration callback that polls a shared counter), so the processes are free for
the next task at once. The result is the winner's :class:`~jaxho.planner.Solution`, with the race
in ``info["race"]``: its wall time (prediction, guess and solve of the winner, as seen by the caller),
the winner, and every start's status and iterations. If no start succeeds, the task is solved cold.

The race pays only with a core per start: report its wall time with the number of processes.
"""

from __future__ import annotations

import multiprocessing as mp
import os
import queue
import time
from typing import Any

import numpy as np

from .config import Config, load_config

_STOP: Any = None  # the worker's shared race counter


def _callback(nx: int, ng: int, my_race):
    """A CasADi iteration callback that asks IPOPT to stop once the shared counter reaches the worker's race."""
    import casadi as ca

    class Stop(ca.Callback):
        def __init__(self):
            ca.Callback.__init__(self)
            self.construct("race_stop", {})

        def get_n_in(self):
            return ca.nlpsol_n_out()

        def get_n_out(self):
            return 1

        def get_name_in(self, i):
            return ca.nlpsol_out(i)

        def get_name_out(self, i):
            return "stop"

        def get_sparsity_in(self, i):
            n = ca.nlpsol_out(i)
            if n == "f":
                return ca.Sparsity.scalar()
            if n in ("x", "lam_x"):
                return ca.Sparsity.dense(nx)
            if n in ("g", "lam_g"):
                return ca.Sparsity.dense(ng)
            return ca.Sparsity(0, 0)

        def eval(self, arg):
            return [1 if _STOP.value >= my_race[0] else 0]

    return Stop()


def _worker(cfg_dict: dict, model: str, stop, jobs, results) -> None:
    """One racing process: build the planner (with the stop callback) and the surrogate once, then solve jobs."""
    global _STOP
    for var in ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS"):
        os.environ.setdefault(var, "1")
    os.environ["XLA_FLAGS"] = (os.environ.get("XLA_FLAGS", "") +
                               " --xla_cpu_multi_thread_eigen=false intra_op_parallelism_threads=1").strip()
    import jaxho  # noqa: F401  (float64 JAX)

    from .config import config_from_dict
    from .formulation import formulation
    from .planner import HandoverPlanner
    from .surrogate import Surrogate
    from .tasks import sample_task

    _STOP = stop
    cfg = config_from_dict(cfg_dict)
    L = formulation(cfg).layout()
    my_race = [1 << 62]
    cb = _callback(L.n_w, L.n_g, my_race)
    planner = HandoverPlanner(cfg, solver_options={"iteration_callback": cb})
    sur = Surrogate.load(model)
    results.put(("ready", None, None))
    warmed: set = set()
    while True:
        job = jobs.get()
        if job is None:
            return
        race, task, reflections = job
        if reflections is not None and tuple(reflections) not in warmed:  # compile and run this variant once, outside the race
            probe = sample_task(0, 0, cfg)
            planner.solve(probe, init=sur.predict(probe[None], reflections={"uav": list(reflections)}), fallback=False)
            warmed.add(tuple(reflections))
            results.put(("warmed", race, None))
            continue
        my_race[0] = race
        t0 = time.perf_counter()
        if reflections is None:  # the cold fallback
            sol = planner.solve(task)
        else:
            pred = sur.predict(task[None], reflections={"uav": list(reflections)})
            sol = planner.solve(task, init=pred, fallback=False)
        sol.info["worker_time"] = time.perf_counter() - t0
        sol.info["race_start"] = None if reflections is None else list(reflections)
        sol.cfg = None  # the caller has its own
        results.put(("done", race, sol))


class RacingPlanner:
    """Solve tasks by racing the starts of ``[warm] race`` (or ``variants``: UAV reflections per start), one process each.

    >>> with RacingPlanner(processes=2) as racer:
    ...     sol = racer.solve(task)          # the first start to succeed; sol.info["race"]

    ``processes`` (default: one per start) takes the first so many starts. ``model`` is a model
    directory or shipped name. Close it (or use ``with``) to stop the processes.
    """

    def __init__(self, cfg: Config | None = None, model: str | None = None, processes: int | None = None,
                 variants=None, timeout: float = 600.0):
        from .resources import model_path
        from .surrogate.features import reflection_group

        self.cfg = cfg or load_config()
        starts = [tuple(v) for v in (variants if variants is not None else self.cfg.warm.race)]
        for v in starts:
            reflection_group(v)  # a ValueError naming an unknown axis
        if processes is not None:
            if processes < 1:
                raise ValueError(f"processes = {processes} must be >= 1")
            starts = starts[:processes]
        if not starts:
            raise ValueError("a race needs at least one start")
        self.variants, self.timeout = starts, timeout
        ctx = mp.get_context("spawn")
        self._stop = ctx.Value("q", 0)
        self._results = ctx.Queue()
        self._jobs = [ctx.Queue() for _ in starts]
        model = str(model_path(model))
        cfg_dict = self.cfg.to_dict()
        self._procs = [ctx.Process(target=_worker, args=(cfg_dict, model, self._stop, q, self._results), daemon=True)
                       for q in self._jobs]
        for p in self._procs:
            p.start()
        self._race = 0
        self._expect("ready", len(starts))
        for q, v in zip(self._jobs, starts):  # every process compiles its variant once
            q.put((0, np.zeros(32), v))
        self._expect("warmed", len(starts))

    @property
    def processes(self) -> int:
        return len(self._procs)

    def _get(self):
        try:
            return self._results.get(timeout=self.timeout)
        except queue.Empty:
            dead = [i for i, p in enumerate(self._procs) if not p.is_alive()]
            raise RuntimeError(f"racing processes did not answer in {self.timeout} s (dead: {dead})") from None

    def _expect(self, kind: str, n: int) -> None:
        for _ in range(n):
            got = self._get()
            if got[0] != kind:
                raise RuntimeError(f"racing process sent {got[0]!r}, expected {kind!r}")

    def solve(self, task):
        """The first of the starts to succeed on ``task`` (validated); if none does, the cold solve."""
        from .tasks import validate_task

        task = validate_task(task, self.cfg)
        self._race += 1
        race = self._race
        t0 = time.perf_counter()
        for q, v in zip(self._jobs, self.variants):
            q.put((race, task, v))
        runs: dict[int, Any] = {}
        winner, wall = None, None
        while len(runs) < len(self.variants):
            kind, r, sol = self._get()
            if kind != "done" or r != race:
                continue
            runs[len(runs)] = sol
            if winner is None and sol.success:
                wall = time.perf_counter() - t0
                winner = sol
                with self._stop.get_lock():
                    self._stop.value = race  # the others stop at their next iteration
        statuses = [{"uav_reflections": s.info["race_start"], "status": s.status, "iterations": s.iterations}
                    for s in runs.values()]
        if winner is None:  # nobody succeeded: the cold start, in the first process
            self._race += 1
            self._jobs[0].put((self._race, task, None))
            while True:
                kind, r, sol = self._get()
                if kind == "done" and r == self._race:
                    break
            winner, wall = sol, time.perf_counter() - t0
            winner.init_source = "race+cold"
        winner.cfg = self.cfg
        winner.info["race"] = {"wall_time": wall, "processes": self.processes, "starts": statuses,
                               "winner": winner.info.get("race_start")}
        return winner

    def close(self) -> None:
        for q in self._jobs:
            q.put(None)
        for p in self._procs:
            p.join(timeout=10)
            if p.is_alive():
                p.terminate()

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        self.close()
