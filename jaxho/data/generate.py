"""Expert data generation: parallel, resumable, and the same set however it is run.

Attempt ``i`` always solves task ``sample_task(seed, i)`` cold. Workers (a local process pool, or a
Dask cluster) solve attempts in any order; the writer commits them in attempt order, a contiguous
block at a time, and stops right after the attempt that brings the successes to ``n``. So the
stored set depends only on ``(config, seed, n)``, not on the number of workers or on interruptions:
rerunning the same command after a crash continues from the last commit.
"""

from __future__ import annotations

import os
import sys
import time
from collections.abc import Callable
from concurrent.futures import FIRST_COMPLETED, ProcessPoolExecutor, wait
from pathlib import Path
from typing import Any

import numpy as np

from ..config import Config, config_from_dict
from ..interrupt import deferred, end_pool, spawning_ignores_ctrl_c, worker_ignores_signals
from .lock import WriterLock
from .store import Store, StoreError, status_code

_PLANNERS: dict[str, Any] = {}


def _planner(cfg_dict: dict):
    """One planner per process (and config), built on first use and reused for every attempt."""
    cfg = config_from_dict(cfg_dict)
    key = cfg.fingerprint()
    if key not in _PLANNERS:
        import jaxho  # noqa: F401  (float64 JAX)

        from ..compiled import waiting
        from ..planner import HandoverPlanner

        _PLANNERS[key] = HandoverPlanner(waiting(cfg))  # every stored solve ran the compiled functions
    return _PLANNERS[key], cfg


def solve_attempt(cfg_dict: dict, seed: int, index: int, scenes: bool = False) -> dict[str, Any]:
    """Solve attempt ``index`` of stream ``seed`` cold; a record of everything the store keeps.

    ``scenes``: attempt ``index`` is scene ``index`` (:func:`jaxho.sample_scene`), or, with probability
    ``data.scene_empty_fraction`` (drawn from the stream ``(seed, index, 2)``), task ``index`` in an
    empty world; the record also holds the obstacles (:func:`scene_fields`)."""
    from ..tasks import sample_task

    planner, cfg = _planner(cfg_dict)
    obstacles = None
    if scenes and np.random.default_rng([int(seed), int(index), 2]).uniform() >= cfg.data.scene_empty_fraction:
        from ..scenes import sample_scene

        task, obstacles = sample_scene(seed, index, cfg, planner)
    else:
        task = sample_task(seed, index, cfg)
    t0 = time.perf_counter()
    sol = planner.solve(task, obstacles=obstacles)
    record = {
        "task": task, "task_index": index, "success": sol.success, "status": status_code(sol.status),
        "status_name": sol.status, "iterations": sol.iterations, "solve_time": sol.solve_time,
        "wall_time": time.perf_counter() - t0,
        "cost": np.array([sol.cost["time"], sol.cost["kappa"], sol.cost["state"]]),
        "handover_index": sol.handover_index, "x_uav": sol.x_uav, "x_ugv": sol.x_ugv, "u_uav": sol.u_uav,
        "u_ugv": sol.u_ugv, "eps": sol.eps, "kappa": sol.kappa, "nu": sol.nu, "dt": sol.dt,
        "lam_x": sol.lam_x, "lam_g": sol.lam_g,
    }
    if scenes:
        record.update(_scene_record(sol, obstacles, planner.layout, cfg))
    return record


def scene_fields(cfg: Config) -> dict[str, tuple[tuple[int, ...], str]]:
    """A scene store's per-attempt arrays beside :func:`~jaxho.data.store.fields`: the obstacles padded to
    ``obstacles.max`` rows (``n_obstacles`` of them real, the rest 0), the multipliers of the scene NLP's
    own rows (node times, obstacle rows; padded) and the plan's dense clearance (m; inf without obstacles)."""
    import dataclasses

    from ..formulation import formulation

    M = cfg.obstacles.max
    L = formulation(cfg).layout()
    full = dataclasses.replace(L, obstacles=M, elastic=cfg.obstacles.slack_weight > 0)
    return {"obstacles": ((M, 5), "f8"), "n_obstacles": ((), "i1"),
            "lam_scene": ((full.n_g - L.n_g,), "f8"), "clearance": ((), "f8")}


def _scene_record(sol, obstacles, layout, cfg: Config) -> dict[str, Any]:
    M = cfg.obstacles.max
    m = 0 if obstacles is None else len(obstacles)
    padded = np.zeros((M, 5))
    padded[:m] = obstacles if m else 0.0
    n_extra = scene_fields(cfg)["lam_scene"][0][0]
    own = np.asarray(sol.lam_g[layout.n_g:], dtype=np.float64)
    lam_scene = np.zeros(n_extra)
    lam_scene[:own.size] = own
    worst = np.inf if not m else sol.clearance.worst
    return {"obstacles": padded, "n_obstacles": m, "lam_scene": lam_scene, "clearance": worst,
            "lam_g": np.asarray(sol.lam_g[:layout.n_g])}


def _init_worker(cfg_dict: dict) -> None:
    worker_ignores_signals()  # the owner stops on Ctrl-C and ends its workers (jaxho.interrupt)
    for var in ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS"):
        os.environ.setdefault(var, "1")
    _planner(cfg_dict)


class _LocalExecutor:
    """A pool of ``workers`` spawned processes, each set up once by ``initializer(*initargs)``; runs ``task``."""

    def __init__(self, workers: int, cfg_dict: dict, task: Callable = solve_attempt,
                 initializer: Callable = _init_worker, initargs: tuple | None = None):
        import multiprocessing as mp

        # spawn: JAX is not fork-safe; each worker builds its own solver once
        self.pool = ProcessPoolExecutor(max_workers=workers, mp_context=mp.get_context("spawn"),
                                        initializer=initializer, initargs=(cfg_dict,) if initargs is None else initargs)
        self.workers = workers
        self.task = task

    def submit(self, *args):
        with spawning_ignores_ctrl_c():  # a worker spawned now inherits it: Ctrl-C never reaches it, even at start-up
            return self.pool.submit(self.task, *args)

    def wait(self, futures):
        done, _ = wait(futures, return_when=FIRST_COMPLETED)
        return done

    def close(self):
        end_pool(self.pool)  # attempts still running are not wanted: their workers are ended, not waited for


class _DaskExecutor:
    """The workers of a Dask cluster (a scheduler address or a ``distributed.Client``); runs ``task``."""

    def __init__(self, address: Any, cfg_dict: dict, task: Callable = solve_attempt):
        from distributed import Client

        self.client = address if hasattr(address, "submit") else Client(address)
        self._own = not hasattr(address, "submit")
        self.workers = max(1, sum(w.get("nthreads", 1) for w in self.client.scheduler_info()["workers"].values()))
        self.task = task
        self._submitted: set = set()

    def submit(self, *args):
        fut = self.client.submit(self.task, *args, pure=False)
        self._submitted.add(fut)
        return fut

    def wait(self, futures):
        from distributed import wait as dwait

        done, _ = dwait(list(futures), return_when="FIRST_COMPLETED")
        self._submitted.difference_update(done)
        return done

    def close(self):
        self.client.cancel(list(self._submitted))  # the cluster stops what this run still had on it
        self._submitted.clear()
        if self._own:
            self.client.close()


def generate(out: str | Path, cfg: Config, n: int | None = None, seed: int | None = None, workers: int = 1,
             scheduler: Any = None, progress: bool = True, on_commit: Callable[[Store], None] | None = None,
             scenes: bool = False, wait: bool = False, say: Callable[[str], None] | None = None) -> Store:
    """Fill the store at ``out`` until it holds ``n`` successes (default ``cfg.data``'s values).

    ``scheduler``: a Dask scheduler address (or ``distributed.Client``); default a local process pool
    of ``workers``. Rerunning on the same ``out`` resumes; another config or seed is refused.
    ``scenes``: a scene store (see :func:`solve_attempt`): obstacles included, the ``[obstacles]``
    section part of the store's identity; a store of the other kind is refused.

    The run holds the store's writer lock (:class:`~jaxho.data.lock.WriterLock`): while another process
    writes the store, this one is refused (:class:`~jaxho.data.lock.StoreLockedError`), or with ``wait``
    waits for it. ``say`` (default: a line on stderr) hears of the wait and of a lock taken over from a
    writer that died. Ctrl-C or SIGTERM (:mod:`jaxho.interrupt`) stops the workers; every commit is whole.
    """
    n = int(cfg.data.n_success if n is None else n)
    seed = int(cfg.data.seed if seed is None else seed)
    if n < 1 or workers < 1:
        raise ValueError("n and workers must be >= 1")
    store = Store.open(out, cfg, seed, create=True, **({"extra": scene_fields(cfg), "scenes": True} if scenes else {}))
    with WriterLock(store.path).acquire(wait=wait, say=say or _stderr):
        # opened again under the lock: the counters as the last writer left them
        return _fill(Store.open(store.path, cfg, seed), cfg, n, seed, workers, scheduler, progress, on_commit, scenes)


def _stderr(line: str) -> None:
    print(line, file=sys.stderr, flush=True)


def _fill(store: Store, cfg: Config, n: int, seed: int, workers: int, scheduler: Any, progress: bool,
          on_commit: Callable[[Store], None] | None, scenes: bool) -> Store:
    """:func:`generate`'s work, under the store's writer lock."""
    if store.is_scenes != scenes:
        raise StoreError(f"{store.path} is {'a scene' if store.is_scenes else 'an obstacle-free'} store; "
                         f"{'drop' if store.is_scenes else 'add'} --scenes or use a new --out")
    if store.successes >= n:
        return store
    cfg_dict = cfg.to_dict()
    ex = _DaskExecutor(scheduler, cfg_dict) if scheduler is not None else _LocalExecutor(workers, cfg_dict)
    bar = _progress(n, store, progress)
    pending: dict[int, dict] = {}
    running: dict[Any, int] = {}
    next_index = store.committed
    successes = store.successes
    last_commit = time.monotonic()
    t_start = time.monotonic()
    solved_here = 0
    try:
        while True:
            # keep every worker busy, with a little queue, but never run past what n could need
            queued_ok = successes + sum(1 for r in pending.values() if r["success"])
            while len(running) < 2 * ex.workers and queued_ok + len(running) < n + 2 * ex.workers:
                running[ex.submit(cfg_dict, seed, next_index, scenes)] = next_index
                next_index += 1
            for fut in ex.wait(running):
                idx = running.pop(fut)
                pending[idx] = fut.result()
                solved_here += 1
            # the contiguous block ready to commit, cut right after the n-th success
            block, i = [], store.committed
            ok = successes
            while i in pending and ok < n:
                block.append(pending[i])
                ok += bool(pending[i]["success"])
                i += 1
            due = len(block) >= cfg.data.commit_every or time.monotonic() - last_commit >= cfg.data.commit_seconds
            if block and (due or ok >= n):
                with deferred():  # a signal now is raised once the block is committed
                    store.commit(block)
                for r in block:
                    pending.pop(int(r["task_index"]))
                successes = store.successes
                last_commit = time.monotonic()
                if on_commit:
                    on_commit(store)
            bar(store, len(running), len(pending), ex.workers, solved_here, time.monotonic() - t_start)
            if successes >= n:
                break
    finally:
        with deferred():  # a second Ctrl-C does not cut the clean-up short
            ex.close()
            bar(store, 0, 0, ex.workers, solved_here, time.monotonic() - t_start, close=True)
    return store


def _progress(n: int, store: Store, enabled: bool):
    if not enabled:
        return lambda *a, **k: None
    from tqdm import tqdm

    bar = tqdm(total=n, initial=store.successes, desc="expert missions", unit="success", dynamic_ncols=True,
               mininterval=1.0)

    last = [0.0]

    def update(store: Store, submitted: int, waiting: int, workers: int, solved_here: int, elapsed: float,
               close: bool = False):
        if not close and time.monotonic() - last[0] < 1.0:
            return
        last[0] = time.monotonic()
        bar.n = store.successes
        tried = store.committed
        fail = 1 - store.successes / tried if tried else 0.0
        bar.set_postfix_str(progress_counts(tried, submitted, waiting, workers) +
                            f", failures {100 * fail:.1f}%, {solved_here / max(elapsed, 1e-9):.2f} solves/s", refresh=True)
        if close:
            bar.close()

    return update


def progress_counts(stored: int, submitted: int, waiting: int, workers: int) -> str:
    """The attempts of a run as its progress line counts them: ``stored`` (committed), ``submitted`` to the workers
    (of which at most ``workers`` are being solved, the rest queued), and ``waiting``: solved, but stored only
    once every earlier attempt is (attempts are committed in order)."""
    solving = min(submitted, workers)
    parts = [f"attempts {stored} stored", f"{solving} solving on {workers} worker{'s' if workers != 1 else ''}"]
    if submitted > solving:
        parts.append(f"{submitted - solving} queued")
    if waiting:
        parts.append(f"{waiting} solved, waiting for an earlier one")
    return ", ".join(parts)
