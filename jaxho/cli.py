"""The ``jaxho`` command line.

Exit status: 0 done, 1 a solve that failed (a result, printed like any other), 2 bad input (one
line on stderr, no traceback: argument errors, and every :class:`~jaxho.errors.JaxhoError`).
Heavy modules (JAX, CasADi, Flax, Orbax) are imported by the subcommand that needs them, so
``jaxho --help`` and argument errors answer at once.
"""

from __future__ import annotations

import argparse
import json
import logging
import sys
from pathlib import Path

from .errors import JaxhoError, TaskError

#: where ``jaxho benchmark`` writes unless told (the tracked tables live in benchmarks/results/)
BENCHMARK_OUT = "jaxho-results"
#: the --config option's help, the same for every subcommand that reads the planner's config
CONFIG_HELP = "config TOML laid over configs/default.toml (it may hold only what it changes)"


def _say(msg: str) -> None:
    """A progress line, shown at once."""
    print(msg, flush=True)


def _load_task_file(path: str):
    """The ``(32,)`` task in a JSON file: a list of 32 numbers, or ``{"task": [...]}``."""
    import numpy as np

    p = Path(path)
    if not p.is_file():
        raise TaskError(f"task file not found: {path}")
    try:
        data = json.loads(p.read_text())
    except (json.JSONDecodeError, UnicodeDecodeError) as e:
        raise TaskError(f"task file {path} is not valid JSON: {e}") from None
    if isinstance(data, dict):
        if "task" not in data:
            raise TaskError(f"task file {path} needs a 'task' entry (32 numbers)")
        data = data["task"]
    if not isinstance(data, list):
        raise TaskError(f"task file {path} must hold a list of 32 numbers, got {type(data).__name__}")
    for i, v in enumerate(data):
        if isinstance(v, bool) or not isinstance(v, (int, float)):
            raise TaskError(f"task file {path}: entry {i} is {v!r}, not a number")
    return np.asarray(data, dtype=np.float64)


def _load_obstacles(path: str, task, cfg):
    """``--obstacles``: a JSON file of rows ``[x, y, radius, vx, vy]`` (a list, or ``{'obstacles': [...]}``), checked
    against the task (:func:`jaxho.obstacles.validate_obstacles`: its error names the row and field)."""
    from .obstacles import ObstacleError, validate_obstacles

    p = Path(path)
    if not p.is_file():
        raise ObstacleError(f"obstacle file not found: {path}")
    try:
        data = json.loads(p.read_text())
    except json.JSONDecodeError as e:
        raise ObstacleError(f"obstacle file {path} is not valid JSON: {e}") from None
    if isinstance(data, dict):
        if "obstacles" not in data:
            raise ObstacleError(f"obstacle file {path} needs an 'obstacles' entry (rows [x, y, radius, vx, vy])")
        data = data["obstacles"]
    try:
        return validate_obstacles(data, task, cfg)
    except ObstacleError as e:
        raise ObstacleError(f"bad obstacles in {path}: {e}") from None


def _task(args, cfg):
    """The task ``solve`` plans: from ``--task``, else drawn from ``--seed``/``--index``; validated."""
    from .tasks import sample_task, validate_task

    task = _load_task_file(args.task) if args.task else sample_task(args.seed, args.index, cfg)
    try:
        return validate_task(task, cfg)
    except TaskError as e:  # validate_task's own message names the entry
        raise TaskError(f"bad task{f' in {args.task}' if args.task else ''}: {e}") from None


#: what ``solve`` and ``demo`` print of a solve that ended in an error (CasADi's): its plan is NaN, not a plan
NO_PLAN = "none (the solve ended in an error: no cost, mission or fidelity to report)"


def _planned(sol) -> bool:
    """Whether ``sol`` holds a plan (a solve that ended in an error holds NaN in its place)."""
    import numpy as np

    return bool(np.all(np.isfinite(sol.w)))


def cmd_solve(args) -> int:
    import numpy as np

    from .config import load_config
    from .planner import HandoverPlanner

    cfg = load_config(args.config)
    if args.scene and args.task:
        raise TaskError("--scene draws its own task (scene --index of --seed); give --task with --obstacles instead")
    obstacles, task = None, None
    if not args.scene:  # bad input is told before the planner is built (and its NLP's compiler started)
        task = _task(args, cfg)
        if args.obstacles:
            obstacles = _load_obstacles(args.obstacles, task, cfg)
    planner = HandoverPlanner(cfg)
    if args.scene:
        from .scenes import sample_scene

        task, obstacles = sample_scene(args.seed, args.index, cfg, planner)
        if args.obstacles:
            obstacles = _load_obstacles(args.obstacles, task, cfg)
    sol = planner.solve(task, obstacles=obstacles)
    print(f"task: {np.array2string(task, precision=3, max_line_width=200)}")
    if obstacles is not None:
        print(f"obstacles:   {len(obstacles)} [x, y, radius, vx, vy]: "
              f"{np.array2string(np.asarray(obstacles), precision=3, max_line_width=200)}")
    print(f"status:      {sol.status} ({'success' if sol.success else 'FAILED'})")
    if not sol.success and sol.info.get("why"):
        print(f"why:         {sol.info['why']}")
    print(f"iterations:  {sol.iterations}")
    print(f"solve time:  {sol.solve_time:.3f} s  (build {planner.build_time:.2f} s)")
    fid = sol.fidelity
    if not _planned(sol):  # no cost, mission or fidelity to print as nan
        print(f"plan:        {NO_PLAN}")
    else:
        print(f"cost:        time {sol.cost['time']:.4f}  kappa {sol.cost['kappa']:.4f}  "
              f"state {sol.cost['state']:.4f}  total {sol.cost['total']:.4f}")
        print(f"mission:     {sol.mission_time:.3f} s, handover at k = {sol.handover_index}")
        print(f"fidelity:    {fid.summary()} (continuous dynamics from each node, RK4 "
              f"{cfg.fidelity.substeps} sub-steps; faithful <= {100 * cfg.fidelity.tolerance:g} cm: "
              f"{'yes' if fid.faithful() else 'no'}; RK2 sub-steps {cfg.nlp.substeps})")
        if obstacles is not None:
            c = sol.clearance
            print(f"clearance:   UAV {c.uav:+.3f} m, UGV {c.ugv:+.3f} m (dense, flown by the continuous dynamics; "
                  f"< 0: inside an obstacle)")
    if args.plot:
        from .plots import plot_mission

        plot_mission(sol, args.plot, labels=["cold"], title=f"{sol.status}, {sol.iterations} iterations",
                     height=cfg.nlp.handover_height)
        print(f"figure:      {args.plot}")
    if args.json:
        Path(args.json).write_text(json.dumps({
            "task": task.tolist(), "status": sol.status, "success": sol.success, "iterations": sol.iterations,
            "solve_time": sol.solve_time, "cost": sol.cost, "handover_index": sol.handover_index,
            "x_uav": sol.x_uav.tolist(), "x_ugv": sol.x_ugv.tolist(), "u_uav": sol.u_uav.tolist(),
            "u_ugv": sol.u_ugv.tolist(), "dt": sol.dt.tolist(), "eps": sol.eps.tolist(),
            "kappa": sol.kappa.tolist(), "nu": sol.nu.tolist(),
            **({"obstacles": np.asarray(obstacles).tolist(), "clearance": sol.clearance.worst if _planned(sol) else None}
               if obstacles is not None else {}),
            "fidelity": {"max_step_uav": fid.max_step_uav, "max_step_ugv": fid.max_step_ugv,
                         "open_loop_uav": fid.open_loop_uav, "open_loop_ugv": fid.open_loop_ugv,
                         "step_uav": fid.step_uav.tolist(), "step_ugv": fid.step_ugv.tolist()},
        }, indent=1, default=float))
    return 0 if sol.success else 1


def cmd_generate(args) -> int:
    from .config import load_config
    from .data import generate

    cfg = load_config(args.config)
    store = generate(args.out, cfg, n=args.n, seed=args.seed, workers=args.workers, scheduler=args.scheduler,
                     scenes=args.scenes, wait=args.wait)
    print(f"{store.path}: {store.successes} successes in {store.committed} attempts "
          f"({100 * store.successes / max(store.committed, 1):.1f} % success)")
    return 0


def cmd_relabel(args) -> int:
    from .config import load_config
    from .relabel import relabel

    cfg = load_config(args.config) if args.config else None
    stores = relabel(args.data, args.model or (cfg or load_config()).warm.model, args.out, cfg=cfg, workers=args.workers, scheduler=args.scheduler,
                     wait=args.wait)
    for st in stores:
        print(f"{st.path}: {_relabel_line(st)}")
    return 0


def _relabel_line(st) -> str:
    """A relabelled store's outcome in one line."""
    from .relabel import summary

    s = summary(st)
    d, shift = s["start_distance_uav"], s["shift_uav"]
    prov = st.attrs["provenance"]
    # a statistic of one attempt is its value, of none is left out or said: never nan
    moved = ("" if not shift["n"] else f"; shift of the replaced UAV label {shift['median']:.3f} m" if shift["n"] == 1
             else f"; median shift of the replaced UAV labels {shift['median']:.3f} m")
    reached = ("no warm solve to measure it by" if not d["n"] else f"UAV {d['median']:.3f} m" if d["n"] == 1
               else f"UAV median / p90 {d['median']:.3f} / {d['p90']:.3f} m")
    return (f"relabel round {s['round']} (model {prov['model']}), {st.committed} attempts; replaced "
            f"{s['counts']['replaced']} of {st.successes} successes ({100 * s['replaced_share']:.1f} %), kept "
            f"{s['counts']['kept: warm solve failed']} (warm solve failed) and {s['counts']['kept: higher cost']} "
            f"(higher cost){moved}; prediction to warm optimum, {reached}")


def summarize(ds) -> str:
    """The text of ``jaxho data-summary``."""
    import numpy as np

    from .data.store import STATUSES
    from .text import spread

    n = len(ds)
    ok = ds.success.astype(bool)
    lines = [f"store:        {ds.path}", f"seed:         {ds.seed}",
             f"attempts:     {n}", f"successes:    {int(ok.sum())} ({100 * ok.mean() if n else 0:.2f} %)"]
    if n == 0:
        return "\n".join(lines)
    codes, counts = np.unique(ds.status, return_counts=True)
    lines.append("statuses:     " + ", ".join(f"{STATUSES[c]} {k}" for c, k in zip(codes, counts)))
    # of the successes: one success is its own figures, none is said (text.spread), never nan
    for name, arr in (("iterations", ds.iterations[ok]), ("solve time s", ds.solve_time[ok])):
        lines.append(f"{name:13s} " + spread(arr, ("mean", "min", "q25", "median", "q75", "max"), unit="", sep="  ",
                                             none="none (no successes)"))
    if ok.any():
        mission = spread(ds.dt[ok].sum(1), ("mean",))
        lines.append(f"mission time  {mission}; total solve time {ds.solve_time.sum() / 3600:.2f} h")
        hist = np.bincount(ds.handover_index[ok], minlength=ds.config.nlp.horizon)
        top = hist.max()
        lines.append("handover index (successes):")
        for k, c in enumerate(hist):
            if c:
                lines.append(f"  k={k:2d} {c:6d} {'#' * max(1, int(40 * c / top))}")
        sp = ds.split()
        lines.append(f"split:        train {len(sp['train'])}, val {len(sp['val'])}, test {len(sp['test'])}")
    return "\n".join(lines)


def cmd_data_summary(args) -> int:
    from .data import load

    ds = load(args.path)
    print(summarize(ds))
    from .data import Store

    prov = Store.open(args.path).attrs.get("provenance")
    if isinstance(prov, dict) and prov.get("kind") == "relabel":
        print(_relabel_line(Store.open(args.path)))
    if args.plot:
        from .plots import plot_store_summary

        plot_store_summary(ds, args.plot)
        print(f"figure:       {args.plot}")
    return 0


def cmd_train(args) -> int:
    from .config import load_config
    from .surrogate.train import train

    cfg = load_config(args.config) if args.config else None
    res = train(args.data, args.out, cfg=cfg, epochs=args.epochs, stop_after=args.stop_after,
                robots=[args.robot] if args.robot else None, init=args.init, finish=args.finish)
    for r, hist in res["history"].items():
        if hist:
            print(f"{r}: epoch {hist[-1]['epoch']}, train {hist[-1]['train']:.5f}, val {hist[-1]['val']:.5f}")
    if res["finished"]:
        print(f"model:    {res['model']}\ncurves:   {Path(res['out']) / 'training_curves.png'}")
    else:
        print(f"not every network has finished; rerun to resume (or wait for the other --robot run) in {res['out']}")
    return 0


def _one_thread() -> None:
    """One thread for BLAS, OpenMP and XLA (before the solver libraries and JAX's backend start)."""
    import os

    for var in ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS"):
        os.environ.setdefault(var, "1")
    os.environ["XLA_FLAGS"] = (os.environ.get("XLA_FLAGS", "") +
                               " --xla_cpu_multi_thread_eigen=false intra_op_parallelism_threads=1").strip()


def _prediction_view(pred, i: int = 0):
    """Task ``i`` of a :class:`~jaxho.surrogate.Prediction` as one plan for :func:`~jaxho.plots.plot_mission`: its
    trajectories, steps and handover index (no iterations: the figure draws it as a prediction)."""
    from types import SimpleNamespace

    return SimpleNamespace(x_uav=pred.x_uav[i], x_ugv=pred.x_ugv[i], dt=pred.dt[i], handover_index=int(pred.handover_index[i]))


def _load_surrogate(path, cfg=None):
    """The surrogate at ``path`` (``None``: the shipped one), predicting with ``cfg``'s ``[inference]`` settings."""
    from .surrogate import Surrogate

    return Surrogate.load(path, cfg=cfg)


def cmd_benchmark(args) -> int:
    _one_thread()
    import os

    os.environ.setdefault("JAXHO_CODEGEN", "wait")  # every timed solve (workers' too) runs the compiled functions
    import numpy as np

    from . import benchmark as bm
    from .config import load_config
    from .paths import out_directory
    from .plots import plot_mission, raincloud, sources_figure

    cfg = load_config(args.config)
    out_directory(args.out, "directory for the tables and figures (--out)")  # before the first solve
    if args.scenes:
        return _benchmark_scenes(args, cfg)
    if args.workers != 1 or args.free_model is not None:
        from .errors import ConfigError

        raise ConfigError("--workers and --free-model go with --scenes")
    sur = _load_surrogate(args.model or cfg.warm.model, cfg)
    beside = _beside(args.beside)
    if beside is not None:
        if len(args.beside) > 2:
            from .errors import ConfigError

            raise ConfigError("--beside takes CONFIG [MODEL] without --scenes (a scenes model goes with --scenes)")
        bcfg, _, bfree = beside
        bmodel = args.beside[1] if len(args.beside) > 1 else bfree
        beside = (args.beside[0], bcfg, _load_surrogate(bmodel, bcfg))
    n = args.n if args.n is not None else cfg.benchmark.n
    nearest = None
    if args.data:
        from .retrieval import NearestMission

        nearest = NearestMission.from_store(args.data, split="train")
    if args.ood:
        from .tasks import sample_ood_tasks

        seed = args.seed if args.seed is not None else cfg.benchmark.ood_seed
        tasks = sample_ood_tasks(n, seed, cfg)
    else:
        seed = args.seed if args.seed is not None else cfg.benchmark.seed
        tasks = None
    res = bm.run_benchmark(n, seed, sur, cfg, nearest=nearest, oracle=args.oracle, tasks=tasks, beside=beside)
    res["ood"] = bool(args.ood)
    out = Path(args.out)
    from .runtime import machine

    md = bm.save(res, out, name=args.name, machine=machine(), own=f"{cfg.nlp.mesh} ({args.config or 'default'})")
    raincloud(res, out / f"{args.name}_iterations.png")
    written = [md, md.with_suffix(".json"), out / f"{args.name}_iterations.png"]  # every file this run writes
    if len(res["sources"]) > 1:
        sources_figure(res, out / f"{args.name}_sources.png")
        written.append(out / f"{args.name}_sources.png")
    i = int(np.argmin([abs(c.iterations - np.median([r.iterations for r in res["cold"]])) for c in res["cold"]]))
    task = res["tasks"][i]
    cold, warm = res["solutions"][i]  # the benchmark's own solves, not new ones
    pred = sur.predict(task[None])
    plot_mission([_prediction_view(pred), warm, cold],
                 out / f"{args.name}_mission.png", labels=["prediction", "warm", "cold"],
                 title=f"task {i} of seed {seed}", height=cfg.nlp.handover_height)
    written.append(out / f"{args.name}_mission.png")
    print(md.read_text())
    print("written: " + ", ".join(str(p) for p in written))
    return 0


def _scene_part(cfg_dict: dict, indices: list, seed: int, model, free_model, data, progress: bool, oracle: bool = False,
                scene_cfg_dict: dict | None = None):
    """One worker's share of ``jaxho benchmark --scenes`` (a spawned process, one thread); ``scene_cfg_dict``:
    the config whose planner draws the scenes (``--beside``: the main formulation's)."""
    _one_thread()
    from . import benchmark as bm
    from .config import config_from_dict
    from .surrogate import Surrogate

    nearest = None
    if data:
        from .retrieval import NearestMission

        nearest = NearestMission.from_store(data, split="train")
    scene_cfg = None if scene_cfg_dict is None else config_from_dict(scene_cfg_dict)
    cfg = config_from_dict(cfg_dict)
    res = bm.run_scene_benchmark(indices, seed, Surrogate.load(model, cfg=cfg) if model else None,
                                 Surrogate.load(free_model, cfg=cfg), cfg, nearest=nearest, progress=progress,
                                 oracle=oracle, scene_cfg=scene_cfg)
    for c, w in res["solutions"]:  # the figures need the plans only
        for s in (c, w):
            s.cfg = None
    return res


def _beside(values):
    """``--beside CONFIG [MODEL [FREE_MODEL]]``: the other formulation's config and its scenes and obstacle-free
    models (default: that config's own, ``[warm] scene_model`` and ``model``); ``None`` without it."""
    if not values:
        return None
    from .config import load_config
    from .errors import ConfigError

    if len(values) > 3:
        raise ConfigError(f"--beside takes CONFIG [MODEL [FREE_MODEL]], got {len(values)} values")
    cfg = load_config(values[0])
    model = values[1] if len(values) > 1 else cfg.warm.scene_model
    free = values[2] if len(values) > 2 else cfg.warm.model
    return cfg, model, free


def _benchmark_scenes(args, cfg) -> int:
    import numpy as np

    from . import benchmark as bm
    from .plots import plot_mission

    n = args.n if args.n is not None else cfg.benchmark.n
    seed = args.seed if args.seed is not None else cfg.benchmark.scene_seed
    model = args.model or cfg.warm.scene_model  # "": no scenes model for this formulation, no rows of one
    free = args.free_model or cfg.warm.model
    name = args.name if args.name != "table1" else "table1_scenes"
    parts_idx = [list(range(w, n, args.workers)) for w in range(args.workers)]
    beside = _beside(args.beside)
    jobs = [(cfg.to_dict(), idx, seed, model, free, args.data, w == 0, args.oracle, None) for w, idx in enumerate(parts_idx)]
    if beside:  # the other formulation on the same scenes (drawn by this config's planner), its own models, no store or oracle
        bcfg, bmodel, bfree = beside
        jobs += [(bcfg.to_dict(), idx, seed, bmodel, bfree, None, False, False, cfg.to_dict()) for idx in parts_idx]
    if args.workers == 1:
        done = [_scene_part(*job) for job in jobs]
    else:
        import multiprocessing as mp
        from concurrent.futures import ProcessPoolExecutor

        from .interrupt import end_pool, spawning_ignores_ctrl_c, worker_ignores_signals

        pool = ProcessPoolExecutor(args.workers, mp_context=mp.get_context("spawn"), initializer=worker_ignores_signals)
        try:
            with spawning_ignores_ctrl_c():
                futs = [pool.submit(_scene_part, *job) for job in jobs]
            done = [f.result() for f in futs]
        finally:
            end_pool(pool)  # nothing left running, whichever way this ends
    res = bm.merge_scene_results(done[:len(parts_idx)])
    res["workers"] = args.workers
    if beside:
        res["beside"] = (f"{bcfg.nlp.mesh} ({args.beside[0]})", bm.merge_scene_results(done[len(parts_idx):]),
                         f"{cfg.nlp.mesh} ({args.config or 'default'})")
    out = Path(args.out)
    from .runtime import machine

    md = bm.save_scenes(res, out, name=name, machine=machine())
    cold_it = [r.iterations for r in res["cold"]]
    ok = [k for k, r in enumerate(res["cold"]) if r.success and r.obstacles >= 2] or list(range(len(cold_it)))
    k = min(ok, key=lambda j: abs(cold_it[j] - np.median(cold_it)))
    cold, warm = res["solutions"][k]
    plot_mission([warm, cold], out / f"{name}_mission.png", labels=["warm", "cold"],
                 title=f"scene {res['indices'][k]} of seed {seed}", height=cfg.nlp.handover_height,
                 obstacles=res["obstacles"][k])
    print(md.read_text())
    print("written: " + ", ".join(str(p) for p in (md, md.with_suffix(".json"), out / f"{name}_mission.png")))
    return 0


def cmd_simulate(args) -> int:
    _one_thread()
    from .closed_loop import simulate
    from .config import load_config
    from .planner import HandoverPlanner
    from .scenes import sample_scene

    cfg = load_config(args.config)
    seed = args.scene_seed if args.scene_seed is not None else cfg.benchmark.scene_seed
    planner = HandoverPlanner(cfg)
    task, obstacles = sample_scene(seed, args.index, cfg, planner)
    if args.no_obstacles:
        obstacles = None
    # simulate's own planner: on the measured clock it waits for the compiled NLP (no deadline judged on the VM)
    res = simulate(task, obstacles, seed=args.seed, surrogate=args.model or cfg.warm.source(obstacles is not None),
                   compare_cold=args.compare_cold, cfg=cfg, latency=args.latency, safety=False if args.no_safety else None)
    print(f"scene {args.index} of seed {seed}, {0 if obstacles is None else len(obstacles)} obstacles")
    print(res)  # the summary, then the timeline
    if args.animate:
        from .plots import animate_flight

        print(f"written: {animate_flight(res, args.animate, title=f'scene {args.index}')}")
    return 0 if res.success else 1


def cmd_demo(args) -> int:
    from .config import load_config
    from .planner import HandoverPlanner
    from .plots import plot_mission
    from .tasks import sample_task

    cfg = load_config(args.config)
    seed = args.seed if args.seed is not None else cfg.benchmark.demo_seed
    task = sample_task(seed, args.index, cfg)
    print(f"mission {args.index} of seed {seed}: UGV {task[0:2].round(2)} -> {task[16:18].round(2)}, "
          f"UAV {task[4:7].round(2)} -> {task[20:23].round(2)}")
    _say("loading the surrogate ...")
    sur = _load_surrogate(args.model or cfg.warm.model, cfg)
    _say("building the NLP (JAX dynamics -> CasADi -> IPOPT) ...")
    planner = HandoverPlanner(cfg)
    _say(f"  built in {planner.build_time:.1f} s; first prediction (compiles the networks once) ...")
    planner.guess(task, sur)  # compile the surrogate once, outside the timing
    _say("solving from the cold start ...")
    cold = planner.solve(task)
    _say("solving warm-started from the surrogate's prediction ...")
    warm = planner.solve(task, init=sur)
    for name, s in (("cold", cold), (f"warm (IPOPT preset {warm.info.get('preset')})", warm)):
        plan = (f"cost {s.cost['total']:.3f} (time {s.cost['time']:.2f}, kappa {s.cost['kappa']:.2f}, "
                f"state {s.cost['state']:.2f}), handover k={s.handover_index}" if _planned(s) else f"plan {NO_PLAN}")
        print(f"{name}: {s.status}, {s.iterations} iterations, {s.total_time:.3f} s "
              f"(inference + guess {1e3 * s.init_time:.1f} ms), {plan}")
    print(f"speedup: {cold.total_time / warm.total_time:.2f}x, iterations {cold.iterations} -> {warm.iterations}")
    pred = sur.predict(task[None])
    _say("drawing ...")
    plot_mission([_prediction_view(pred), warm, cold], args.out, labels=["prediction", "warm", "cold"],
                 title=f"demo: seed {seed}, mission {args.index}; the warm start: iterations {cold.iterations} -> "
                       f"{warm.iterations}, {cold.total_time / warm.total_time:.2f}x faster",
                 height=cfg.nlp.handover_height)
    print(f"figure: {args.out}")
    return 0 if warm.success else 1


class _Parser(argparse.ArgumentParser):
    """argparse, with an error as one line on stderr (exit status 2) instead of usage and error."""

    def error(self, message):
        self.exit(2, f"{self.prog}: error: {message} (see {self.prog} --help)\n")


def _integer(lowest: int, what: str):
    def parse(text: str) -> int:
        try:
            v = int(text)
        except ValueError:
            raise argparse.ArgumentTypeError(f"must be {what}, got {text!r}") from None
        if v < lowest:
            raise argparse.ArgumentTypeError(f"must be {what}, got {v}")
        return v

    parse.__name__ = what
    return parse


_count = _integer(1, "a positive integer")
_natural = _integer(0, "an integer >= 0")


def _latency(text: str):
    """``--latency``: "period", "none" or seconds >= 0 (:func:`jaxho.config.latency_value`)."""
    from .config import latency_value
    from .errors import ConfigError

    try:
        return latency_value(text if text in ("period", "none") else float(text), "--latency")
    except (ValueError, ConfigError):
        raise argparse.ArgumentTypeError(f'must be "period", "none" or seconds >= 0, got {text!r}') from None


_latency.__name__ = "latency"


def _version() -> str:
    from . import __version__

    return f"jaxho {__version__}"


def build_parser() -> argparse.ArgumentParser:
    ap = _Parser(prog="jaxho", description="Cooperative UAV-UGV handover planning")
    ap.add_argument("--version", action="version", version=_version())
    sub = ap.add_subparsers(dest="command", required=True)

    s = sub.add_parser("solve", help="plan one mission from the cold start")
    src = s.add_mutually_exclusive_group()
    src.add_argument("--seed", type=_natural, default=0, help="draw the task from this seed (default 0)")
    src.add_argument("--task", help="JSON file with a 32-entry task (a list, or {'task': [...]})")
    s.add_argument("--index", type=_natural, default=0, help="task index within the seed's stream")
    s.add_argument("--scene", action="store_true",
                   help="plan scene --index of --seed (jaxho.sample_scene: the task with 1 to 4 obstacles)")
    s.add_argument("--obstacles", help="JSON file of obstacle rows [x, y, radius, vx, vy] (a list, or {'obstacles': "
                                       "[...]}): plan the task among them")
    s.add_argument("--config", help=CONFIG_HELP)
    s.add_argument("--plot", help="write a 3-D figure of the mission to this PNG")
    s.add_argument("--json", help="write the solution to this JSON file")
    s.set_defaults(func=cmd_solve)

    g = sub.add_parser("generate", help="solve tasks cold until N successes are stored (resumable)")
    g.add_argument("--n", type=_count, default=None, help="successes to store (default: config data.n_success)")
    g.add_argument("--seed", type=_natural, default=None, help="task stream (default: config data.seed)")
    g.add_argument("--workers", type=_count, default=1, help="local worker processes (default 1)")
    g.add_argument("--scheduler", default=None, help="Dask scheduler address; runs on that cluster instead")
    g.add_argument("--out", required=True, help="store directory (Zarr)")
    g.add_argument("--scenes", action="store_true",
                   help="a scene store: attempt i is jaxho.sample_scene(seed, i) (or, a data.scene_empty_fraction "
                        "of them, task i in an empty world), obstacles stored with it")
    g.add_argument("--wait", action="store_true", help="if another process is writing the store, wait for it instead of stopping")
    g.add_argument("--config", help=CONFIG_HELP)
    g.set_defaults(func=cmd_generate)

    d = sub.add_parser("data-summary", help="counts, success rate, iterations, times, handover indices")
    d.add_argument("path", help="store directory")
    d.add_argument("--plot", help="write a small figure to this PNG")
    d.set_defaults(func=cmd_data_summary)

    t = sub.add_parser("train", help="train the two LSTM subnetworks on an expert store (resumable)")
    t.add_argument("--data", required=True, nargs="+", help="expert store directory (several: stores of one problem from different seeds)")
    t.add_argument("--out", required=True, help="run directory: checkpoints, curves, model/")
    t.add_argument("--epochs", type=_count, default=None, help="K_max (default: config training.epochs); above a finished run's, it extends that run")
    t.add_argument("--stop-after", type=_count, default=None, help="end this call after so many epochs")
    t.add_argument("--robot", choices=["uav", "ugv"], help="train only this network (run both at once: two processes)")
    t.add_argument("--finish", action="store_true", help="train nothing: end a run stopped before K_max at its saved "
                   "epochs and export its best weights")
    t.add_argument("--init", default=None, help="start from this model's weights and statistics (fine-tuning; "
                   "a model directory or shipped name)")
    t.add_argument("--config", help="config TOML (default: the store's problem with the [surrogate] and [training] of configs/default.toml)")
    t.set_defaults(func=cmd_train)

    r = sub.add_parser("relabel", help="solve every stored success again from a model's prediction; the optima "
                       "reached become the labels (resumable)")
    r.add_argument("--data", required=True, nargs="+", help="expert store(s) to relabel")
    r.add_argument("--model", default=None, help="surrogate model directory or shipped name (default: the config's [warm] model)")
    r.add_argument("--out", required=True, help="the new store (several sources: a directory, one store per source)")
    r.add_argument("--workers", type=_count, default=1, help="local worker processes (default 1)")
    r.add_argument("--scheduler", default=None, help="Dask scheduler address; runs on that cluster instead")
    r.add_argument("--wait", action="store_true", help="if another process is writing a new store, wait for it instead of stopping")
    r.add_argument("--config", help=CONFIG_HELP)
    r.set_defaults(func=cmd_relabel)

    b = sub.add_parser("benchmark", help="the paper's Table 1: cold vs warm on tasks unseen in training")
    b.add_argument("--n", type=_count, default=None, help="tasks (default: config benchmark.n)")
    b.add_argument("--seed", type=_natural, default=None, help="task stream (default: config benchmark.seed, or ood_seed)")
    b.add_argument("--data", default=None, nargs="+", help="expert store(s): adds nearest-mission retrieval (the training split)")
    b.add_argument("--oracle", action="store_true", help="add the oracle rows (warm from the cold solution itself)")
    b.add_argument("--ood", action="store_true", help="out-of-distribution tasks ([benchmark] ood_xy, ood_uav_z)")
    b.add_argument("--model", default=None, help="surrogate model directory or shipped name (default: the config's [warm] model)")
    b.add_argument("--out", default=BENCHMARK_OUT, help=f"where the table and figures go (default ./{BENCHMARK_OUT}/; "
                   "the tracked tables: --out benchmarks/results)")
    b.add_argument("--name", default="table1", help="file name stem of the outputs (default table1, or table1_scenes)")
    b.add_argument("--scenes", action="store_true",
                   help="Table 1 for scenes with obstacles ([benchmark] scene_seed): cold, the scenes model (--model, "
                        "default the config's [warm] scene_model, if any), the obstacle-free model (--free-model, default "
                        "its [warm] model), and with --data "
                        "(a scene store) the nearest stored scene")
    b.add_argument("--free-model", default=None, help="with --scenes: the obstacle-free model (default: the config's [warm] model)")
    b.add_argument("--beside", nargs="+", default=None, metavar="CONFIG [MODEL [FREE_MODEL]]",
                   help="another formulation's rows on the same tasks, with its model (default: that config's [warm] "
                        "model), every plan also flown by the tracker; with --scenes: on the same scenes, with its scenes and "
                        "obstacle-free models (default: that config's [warm] scene_model and model)")
    b.add_argument("--workers", type=_count, default=1,
                   help="with --scenes: processes, each solving its share of the scenes on one thread (default 1)")
    b.add_argument("--config", help=CONFIG_HELP)
    b.set_defaults(func=cmd_benchmark)

    c = sub.add_parser("simulate", help="fly a scene closed loop, replanning every closed_loop.replan_period (issue 18)")
    c.add_argument("--scene-seed", type=_natural, default=None, help="scene stream (default: config benchmark.scene_seed)")
    c.add_argument("--index", type=_natural, default=0, help="scene index in the stream")
    c.add_argument("--seed", type=_natural, default=0, help="the disturbances' random stream")
    c.add_argument("--model", default=None, help="surrogate for the first plan and the fallback (default: the config's [warm] "
                   "model, or among obstacles its scene_model; none: the cold start)")
    c.add_argument("--no-obstacles", action="store_true", help="the scene's task in an empty world")
    c.add_argument("--compare-cold", action="store_true", help="also solve every replan cold on the same states")
    c.add_argument("--latency", type=_latency, default=None,
                   help='"period" (a replan adopted one period after it is posed, if solved by then: the default, '
                        'closed_loop.latency), "none" (idealised: adopted at once) or seconds (fixed)')
    c.add_argument("--no-safety", action="store_true", help="fly without the safety filter under the tracker (and "
                   "its fallback's filter; the [safety] section's default is on)")
    c.add_argument("--animate", default=None, help="write a GIF of the flight, seen from above, with the plans as they change")
    c.add_argument("--config", help=CONFIG_HELP)
    c.set_defaults(func=cmd_simulate)

    m = sub.add_parser("demo", help="plan one random mission cold and warm with the shipped model")
    m.add_argument("--seed", type=_natural, default=None, help="task stream (default: config benchmark.demo_seed)")
    m.add_argument("--index", type=_natural, default=0, help="mission index in the stream")
    m.add_argument("--model", default=None, help="surrogate model directory or shipped name (default: the config's [warm] model)")
    m.add_argument("--out", default="demo.png", help="the figure: the plans in 3-D, from above and against time")
    m.add_argument("--config", help=CONFIG_HELP)
    m.set_defaults(func=cmd_demo)
    return ap


def _kept(args) -> str:
    """After an interrupted command: what it kept, and how to go on (the second half of its one line)."""
    rerun = "rerun the same command to resume"
    try:
        if args.command == "generate":
            from .data import Store

            if not (Path(args.out) / "zarr.json").is_file():
                return f"nothing was stored in {args.out}; rerun the command"
            st = Store.open(args.out)
            return f"{st.path} keeps its {st.committed} committed attempts ({st.successes} successes); {rerun}"
        if args.command == "relabel":
            from .data import Store
            from .relabel import out_paths

            kept = []
            for src, path in zip(args.data, out_paths(args.data, args.out)):
                if (path / "zarr.json").is_file():
                    kept.append(f"{path} keeps {Store.open(path).committed} of {Store.open(src).committed} attempts")
            return f"{'; '.join(kept) or 'nothing was stored'}; {rerun}"
        if args.command == "train":
            out = Path(args.out).resolve()
            epochs = []
            for robot in ("uav", "ugv"):
                saved = [int(p.name) for p in (out / f"ckpt-{robot}").glob("*") if p.name.isdigit()]
                if saved:
                    epochs.append(f"{robot} epoch {max(saved)}")
            return (f"{out} keeps the checkpoints of {', '.join(epochs)}; {rerun}" if epochs else
                    f"no epoch was finished, nothing was saved in {out}; rerun the command")
        if args.command == "benchmark":
            return "nothing was written (the tables are written once every solve is done); rerun the command"
    except JaxhoError as e:
        return f"({e})"
    return "nothing was written"


def _say_on_stderr() -> None:
    """jaxho's own lines (``jaxho.compiled``: compiling the NLP's functions once, or why it cannot) on stderr."""
    log = logging.getLogger("jaxho")
    if not log.handlers:
        handler = logging.StreamHandler(sys.stderr)
        handler.setFormatter(logging.Formatter("%(message)s"))
        log.addHandler(handler)
        log.setLevel(logging.INFO)
        log.propagate = False  # once: a library that configures the root logger (absl, via orbax) would print it again


def main(argv=None) -> int:
    args = build_parser().parse_args(argv)
    _say_on_stderr()
    from . import interrupt

    try:
        with interrupt.signals_raise():
            return args.func(args)
    except JaxhoError as e:
        print(f"jaxho {args.command}: {e}", file=sys.stderr)
        return 2
    except (interrupt.Interrupted, KeyboardInterrupt, Exception) as e:
        if isinstance(e, interrupt.Interrupted):
            stop = e
        elif isinstance(e, KeyboardInterrupt):
            stop = interrupt.Interrupted(interrupt.signal.SIGINT)
        elif interrupt.received() is not None:  # an error the signal caused (e.g. workers ended by it)
            stop = interrupt.Interrupted(interrupt.received())
        else:
            raise
        with interrupt.ignored():  # the one line, whatever else arrives
            # on a terminal the line that a progress bar (this process's or a worker's) or the echoed ^C left
            # unfinished is ended first
            start = "\n" if sys.stderr.isatty() else ""
            print(f"{start}jaxho {args.command}: stopped by {stop.name}; {_kept(args)}", file=sys.stderr, flush=True)
        return stop.exit_status


if __name__ == "__main__":
    sys.exit(main())
