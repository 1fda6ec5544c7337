"""Self-consistent labels (docs/formulation.md §3.4): every stored success solved again from a model's prediction.

A cold start falls into one of several equally good optima of a task, and which one jumps from task to
task; a network trained on those labels learns their mean, which is none of them. The optimum that a
solve started from the network's own prediction reaches is a smooth function of the task. So
:func:`relabel` solves each stored success again, warm-started from the model's prediction with the
warm preset (``warm.preset``, no cold fallback), and keeps the new optimum as the label when the solve
succeeds and its cost is at most the stored cost ``* (1 + relabel.cost_tolerance)``; otherwise the
stored label stays. Every attempt's outcome is recorded (:data:`LABELS`, :data:`EXTRA`).

A scene store (``jaxho generate --scenes``) is relabelled scene by scene: the prediction sees the
obstacles where the model does, the start is pushed clear of them as every scene start is, and the warm
solve runs without the elastic retry (which starts cold, so its optimum is not the one the prediction
reaches); the relabelled store is a scene store with the source's obstacles.

The new store has the source's format and attempts (failures copied, so every mission keeps its task
index and its split), the labels' multipliers, and a ``provenance`` attribute: the source store, the
model's fingerprint and the round (the model's ``relabel_round`` + 1). It is written with the commit
protocol of :func:`jaxho.data.generate` (workers in any order, commits in attempt order), so a killed
run resumes from its last commit; a rerun after the source grew continues to its end.
"""

from __future__ import annotations

import contextlib
import time
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import Any

import numpy as np

from .config import Config
from .data.generate import _DaskExecutor, _LocalExecutor, _planner, _scene_record, _stderr, scene_fields
from .data.generate import _init_worker as _init_generate_worker
from .data.lock import WriterLock
from .data.store import IDENTITY_SECTIONS, Store, StoreError, _diff, fields, status_code
from .interrupt import deferred
from .paths import out_directory
from .states import position_rmse

#: the ``label`` codes of a relabelled store
LABELS = ("not a success", "replaced", "kept: warm solve failed", "kept: higher cost")
NOT_A_SUCCESS, REPLACED, KEPT_FAILED, KEPT_COST = range(4)

#: the arrays a relabelled store holds beside the expert store's (NaN / -1 where no solve ran)
EXTRA: dict[str, tuple[tuple[int, ...], str]] = {
    "label": ((), "i1"),  # a LABELS code
    "warm_status": ((), "i1"),  # the warm solve's IPOPT status code (-1: none ran)
    "warm_iterations": ((), "i4"),
    "warm_solve_time": ((), "f8"),
    "warm_cost": ((3,), "f8"),  # time, kappa, state of the warm optimum
    "source_cost": ((3,), "f8"),  # ... of the stored label
    "start_distance": ((2,), "f8"),  # UAV, UGV position RMSE [m]: the prediction to the optimum reached from it
    "warm_shift": ((2,), "f8"),  # UAV, UGV position RMSE [m]: that optimum to the stored label
}

_LABEL_ARRAYS = ("success", "status", "iterations", "solve_time", "cost", "handover_index", "x_uav", "x_ugv",
                 "u_uav", "u_ugv", "eps", "kappa", "nu", "dt", "lam_x", "lam_g")
#: ... and a scene store's (the obstacles stay the source's)
_SCENE_LABEL_ARRAYS = ("lam_scene", "clearance")
_SURROGATES: dict[str, Any] = {}


def _surrogate(model: str):
    """One surrogate per process (and model directory), loaded on first use."""
    if model not in _SURROGATES:
        from .surrogate import Surrogate

        _SURROGATES[model] = Surrogate.load(model)
    return _SURROGATES[model]


def _init_worker(cfg_dict: dict, model: str) -> None:
    _init_generate_worker(cfg_dict)  # one thread, the planner built once
    _surrogate(model)


def relabel_attempt(cfg_dict: dict, model: str, index: int, task: np.ndarray, obstacles=None,
                    scene: bool = False) -> dict[str, Any]:
    """Solve the task of attempt ``index`` from ``model``'s prediction with the warm preset, no cold fallback:
    the solve's record (the store's label arrays) and ``start_distance``. ``scene``: an attempt of a scene
    store, in the world of ``obstacles`` (``(m, 5)``; ``None`` or no rows: an empty one), solved without
    the elastic retry; the record then holds the scene store's arrays too."""
    planner, cfg = _planner(cfg_dict)
    sur = _surrogate(model)
    task = np.asarray(task, dtype=np.float64)
    obs = None if obstacles is None or not len(obstacles) else np.asarray(obstacles, dtype=np.float64)
    sees = obs is not None and getattr(sur, "obstacle_slots", 0)
    pred = sur.predict(task[None], fuse=dict(cfg.inference.fuse), **({"obstacles": [obs]} if sees else {}))
    sol = planner.solve(task, init=pred, fallback=False, obstacles=obs, elastic=False)
    rec = {
        "task_index": index, "success": sol.success, "status": status_code(sol.status), "iterations": sol.iterations,
        "solve_time": sol.solve_time, "cost": np.array([sol.cost["time"], sol.cost["kappa"], sol.cost["state"]]),
        "handover_index": sol.handover_index, "x_uav": sol.x_uav, "x_ugv": sol.x_ugv, "u_uav": sol.u_uav,
        "u_ugv": sol.u_ugv, "eps": sol.eps, "kappa": sol.kappa, "nu": sol.nu, "dt": sol.dt, "lam_x": sol.lam_x,
        "lam_g": sol.lam_g,
        "start_distance": np.array([position_rmse(pred.x_uav[0], sol.x_uav, "uav"),
                                    position_rmse(pred.x_ugv[0], sol.x_ugv, "ugv")], dtype=float),
    }
    if scene:
        rec.update(_scene_record(sol, obs, planner.layout, cfg))
    return rec


def merge(source: dict[str, Any], warm: dict[str, Any] | None, tolerance: float) -> dict[str, Any]:
    """The relabelled store's record of one attempt: ``source``'s (a row of the source store) with its label
    replaced by ``warm``'s optimum when that solve succeeded at a cost at most ``(1 + tolerance)`` times the
    stored one; the outcome in :data:`EXTRA`'s arrays. ``warm`` is ``None`` for an attempt that is not a success."""
    rec = dict(source)
    nan3, nan2 = np.full(3, np.nan), np.full(2, np.nan)
    rec.update(label=NOT_A_SUCCESS, warm_status=-1, warm_iterations=-1, warm_solve_time=np.nan, warm_cost=nan3,
               source_cost=np.asarray(source["cost"], dtype=float), start_distance=nan2, warm_shift=nan2)
    if warm is None:
        return rec
    rec.update(warm_status=int(warm["status"]), warm_iterations=int(warm["iterations"]),
               warm_solve_time=float(warm["solve_time"]), warm_cost=np.asarray(warm["cost"], dtype=float),
               start_distance=np.asarray(warm["start_distance"], dtype=float))
    if not warm["success"]:
        rec["label"] = KEPT_FAILED
        return rec
    rec["warm_shift"] = np.array([position_rmse(warm["x_uav"], source["x_uav"], "uav"),
                                  position_rmse(warm["x_ugv"], source["x_ugv"], "ugv")], dtype=float)
    if float(np.sum(warm["cost"])) > float(np.sum(source["cost"])) * (1.0 + tolerance):
        rec["label"] = KEPT_COST
        return rec
    rec.update({k: warm[k] for k in _LABEL_ARRAYS + _SCENE_LABEL_ARRAYS if k in warm})
    rec["label"] = REPLACED
    return rec


def provenance(source: Store, sur, cfg: Config, sources: Sequence[Store]) -> dict[str, Any]:
    """What a relabelled store records of how it was made (compared, less the paths, when it is resumed)."""
    return {"kind": "relabel", "round": int(sur.relabel_round) + 1, "source": str(source.path), "source_seed": source.seed,
            "source_fingerprint": source.cfg.fingerprint(IDENTITY_SECTIONS),
            "source_provenance": source.attrs.get("provenance"),
            "sources": [str(s.path) for s in sources], "model": str(sur.path), "model_fingerprint": sur.fingerprint,
            "preset": cfg.warm.preset, "warm_options": cfg.warm.options(cfg.warm.preset),
            "cost_tolerance": cfg.relabel.cost_tolerance}


_COMPARED = ("kind", "round", "source_seed", "source_fingerprint", "model_fingerprint", "preset", "warm_options",
             "cost_tolerance")


def out_paths(sources: Sequence[str | Path], out: str | Path) -> list[Path]:
    """Where each source's relabelled store goes: ``out`` itself for one source, ``out/<source's name>`` for several."""
    out = Path(out).resolve()
    if len(sources) == 1:
        return [out]
    names = [Path(s).resolve().name for s in sources]
    if len(set(names)) != len(names):
        raise StoreError(f"source stores with the same name {names} would go to the same place under {out}")
    return [out / n for n in names]


def relabel(data: str | Path | Sequence[str | Path], model: str | Path | None, out: str | Path, cfg: Config | None = None,
            workers: int = 1, scheduler: Any = None, progress: bool = True,
            on_commit: Callable[[Store], None] | None = None, wait: bool = False,
            say: Callable[[str], None] | None = None) -> list[Store]:
    """Relabel every committed attempt of the store(s) at ``data`` with ``model`` (a model directory or a
    shipped name, see :meth:`jaxho.Surrogate.load`) into new store(s) at ``out`` (:func:`out_paths`).

    ``cfg`` (default: the first store's own, with today's runtime sections) must describe the stores'
    problem; its ``[warm]`` preset and ``[relabel]`` tolerance are used. The model must have been trained
    for the same problem. Rerunning with the same arguments resumes; another model, preset, tolerance or
    source at ``out`` is refused. ``scheduler``: a Dask scheduler address (or client), else ``workers``
    local processes. Returns the new stores.

    Each new store's writer lock is held for the whole run (``wait``, ``say``: as for :func:`jaxho.data.generate`).
    """
    from .data import check_combinable
    from .surrogate import Surrogate

    paths = [data] if isinstance(data, (str, Path)) else list(data)
    if not paths:
        raise ValueError("no expert store given")
    if workers < 1:
        raise ValueError("workers must be >= 1")
    # a file where the new store(s) go is told before the sources are read and the model is loaded
    out_directory(out, "store directory" if len(paths) == 1 else "directory for the relabelled stores", StoreError)
    sources = [Store.open(p, cfg) for p in paths]
    check_combinable(sources)
    cfg = cfg or sources[0].cfg
    sur = Surrogate.load(model)
    if sur.cfg.fingerprint(IDENTITY_SECTIONS) != cfg.fingerprint(IDENTITY_SECTIONS):
        diff = _diff({k: sur.cfg.to_dict()[k] for k in IDENTITY_SECTIONS}, {k: cfg.to_dict()[k] for k in IDENTITY_SECTIONS})
        raise StoreError(f"the model at {sur.path} was trained for another problem than the stores' (differs in {diff})")
    targets = out_paths(paths, out)
    stores = []
    for src, target in zip(sources, targets):
        prov = provenance(src, sur, cfg, sources)
        kind = {"extra": {**scene_fields(cfg), **EXTRA}, "scenes": True} if src.is_scenes else {"extra": EXTRA}
        store = Store.open(target, cfg, src.seed, create=True, attrs={"provenance": prov}, **kind)
        old = store.attrs.get("provenance")
        if not isinstance(old, dict) or old.get("kind") != "relabel":
            raise StoreError(f"{target} is an expert store but not a relabelled one; use a new --out")
        differs = [k for k in _COMPARED if old.get(k) != prov[k]]
        if differs:
            raise StoreError(f"{target} holds another relabelling (its {', '.join(differs)} differ); use a new --out")
        if store.committed > src.committed:
            raise StoreError(f"{target} holds {store.committed} attempts, its source {src.path} only {src.committed}")
        stores.append(store)
    with contextlib.ExitStack() as held:
        for st in stores:
            held.enter_context(WriterLock(st.path).acquire(wait=wait, say=say or _stderr))
        stores = [Store.open(st.path, cfg, st.seed) for st in stores]  # under the locks: as the last writer left them
        return _relabel_all(sources, stores, cfg, sur, workers, scheduler, progress, on_commit)


def _relabel_all(sources: list[Store], stores: list[Store], cfg: Config, sur, workers: int, scheduler: Any,
                 progress: bool, on_commit) -> list[Store]:
    """:func:`relabel`'s work, under the new stores' writer locks."""
    todo = sum(src.committed - st.committed for src, st in zip(sources, stores))
    if todo == 0:
        return stores
    cfg_dict, model_dir = cfg.to_dict(), str(sur.path)
    ex = (_DaskExecutor(scheduler, cfg_dict, task=relabel_attempt) if scheduler is not None else
          _LocalExecutor(workers, cfg_dict, task=relabel_attempt, initializer=_init_worker, initargs=(cfg_dict, model_dir)))
    bar = _progress(todo, progress)
    try:
        for src, store in zip(sources, stores):
            _relabel_one(src, store, ex, cfg, cfg_dict, model_dir, bar, on_commit)
    finally:
        with deferred():  # a second Ctrl-C does not cut the clean-up short
            ex.close()
            bar(None, close=True)
    return stores


def _relabel_one(src: Store, store: Store, ex, cfg: Config, cfg_dict: dict, model_dir: str, bar, on_commit) -> None:
    """Fill ``store`` from ``src``'s attempts ``store.committed .. src.committed``, in attempt order."""
    total = src.committed
    scene = src.is_scenes
    core = {**fields(cfg), **(scene_fields(cfg) if scene else {})}
    rows = {name: src.read(name) for name in core}  # read once, not a chunk decode per attempt and array
    success = rows["success"]
    tol = cfg.relabel.cost_tolerance

    def row(i: int) -> dict[str, Any]:
        return {name: np.asarray(rows[name][i]) for name in core}

    pending: dict[int, dict | None] = {}
    running: dict[Any, int] = {}
    next_index = store.committed
    last_commit = time.monotonic()
    while store.committed < total:
        while len(running) < 2 * ex.workers and next_index < total:
            if success[next_index]:
                obs = np.asarray(rows["obstacles"][next_index][:int(rows["n_obstacles"][next_index])]) if scene else None
                running[ex.submit(cfg_dict, model_dir, next_index, np.asarray(rows["task"][next_index]), obs,
                                  scene)] = next_index
            else:
                pending[next_index] = None
            next_index += 1
        if running:
            for fut in ex.wait(running):
                pending[running.pop(fut)] = fut.result()
        block, i = [], store.committed
        while i in pending:
            block.append(merge(row(i), pending[i], tol))
            i += 1
        done = i >= total
        due = len(block) >= cfg.data.commit_every or time.monotonic() - last_commit >= cfg.data.commit_seconds
        if block and (due or done):
            with deferred():  # a signal now is raised once the block is committed
                store.commit(block)
            for r in block:
                pending.pop(int(r["task_index"]))
            last_commit = time.monotonic()
            bar(block)
            if on_commit:
                on_commit(store)


def _progress(total: int, enabled: bool):
    """A progress bar over the attempts still to relabel (with tqdm's ETA) and the share replaced so far."""
    if not enabled:
        return lambda *a, **k: None
    from tqdm import tqdm

    bar = tqdm(total=total, desc="relabel", unit="attempt", dynamic_ncols=True, mininterval=1.0)
    counts = np.zeros(len(LABELS), dtype=int)

    def update(block, close: bool = False):
        if close:
            bar.close()
            return
        for r in block:
            counts[int(r["label"])] += 1
        bar.update(len(block))
        solved = counts[1:].sum()
        bar.set_postfix_str(f"replaced {counts[REPLACED]}/{solved}, warm failures {counts[KEPT_FAILED]}, "
                            f"higher cost {counts[KEPT_COST]}", refresh=True)

    return update


def summary(store: Store) -> dict[str, Any]:
    """A relabelled store's outcome: counts per :data:`LABELS` code, the share of successes replaced, the
    median shift of the replaced labels and the prediction-to-optimum distances (median / p90, and ``n``: over how
    many attempts; NaN where none), per robot."""
    label = store.read("label").astype(int)
    solved = label != NOT_A_SUCCESS
    rep = label == REPLACED
    dist, shift = store.read("start_distance"), store.read("warm_shift")

    def q(x):
        x = x[np.isfinite(x)]
        return {"median": float(np.median(x)), "p90": float(np.percentile(x, 90)), "n": int(x.size)} if x.size else \
            {"median": float("nan"), "p90": float("nan"), "n": 0}

    return {"round": store.attrs.get("provenance", {}).get("round"), "attempts": int(len(label)),
            "counts": {name: int(np.sum(label == c)) for c, name in enumerate(LABELS)},
            "replaced_share": float(rep.sum() / max(solved.sum(), 1)),
            "shift_uav": q(shift[rep, 0]), "shift_ugv": q(shift[rep, 1]),
            "start_distance_uav": q(dist[solved, 0]), "start_distance_ugv": q(dist[solved, 1])}
