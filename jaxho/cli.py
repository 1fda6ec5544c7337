"""The ``jaxho`` command line."""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

import numpy as np


def _load_task_file(path: str) -> np.ndarray:
    p = Path(path)
    if not p.is_file():
        raise SystemExit(f"jaxho: task file not found: {path}")
    try:
        data = json.loads(p.read_text())
    except json.JSONDecodeError as e:
        raise SystemExit(f"jaxho: {path} is not valid JSON: {e}") from None
    if isinstance(data, dict):
        if "task" not in data:
            raise SystemExit(f"jaxho: {path} needs a 'task' entry (32 numbers)")
        data = data["task"]
    return np.asarray(data, dtype=np.float64)


def cmd_solve(args) -> int:
    from .config import load_config
    from .planner import HandoverPlanner
    from .tasks import sample_task

    cfg = load_config(args.config)
    task = _load_task_file(args.task) if args.task else sample_task(args.seed, args.index, cfg)
    planner = HandoverPlanner(cfg)
    try:
        sol = planner.solve(task)
    except ValueError as e:
        print(f"jaxho: bad task: {e}", file=sys.stderr)
        return 2
    print(f"task: {np.array2string(task, precision=3, max_line_width=200)}")
    print(f"status:      {sol.status} ({'success' if sol.success else 'FAILED'})")
    print(f"iterations:  {sol.iterations}")
    print(f"solve time:  {sol.solve_time:.3f} s  (build {planner.build_time:.2f} s)")
    print(f"cost:        time {sol.cost['time']:.4f}  kappa {sol.cost['kappa']:.4f}  "
          f"state {sol.cost['state']:.4f}  total {sol.cost['total']:.4f}")
    print(f"mission:     {sol.mission_time:.3f} s, handover at k = {sol.handover_index}")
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
        }, indent=1))
    return 0 if sol.success else 1


def cmd_generate(args) -> int:
    from .config import load_config
    from .data import StoreError, generate

    cfg = load_config(args.config)
    try:
        store = generate(args.out, cfg, n=args.n, seed=args.seed, workers=args.workers, scheduler=args.scheduler)
    except StoreError as e:
        print(f"jaxho: {e}", file=sys.stderr)
        return 2
    print(f"{store.path}: {store.successes} successes in {store.committed} attempts "
          f"({100 * store.successes / max(store.committed, 1):.1f} % success)")
    return 0


def summarize(ds) -> str:
    """The text of ``jaxho data-summary``."""
    from .data.store import STATUSES

    n = len(ds)
    ok = ds.success.astype(bool)
    lines = [f"store:        {ds.path}", f"seed:         {ds.seed}",
             f"attempts:     {n}", f"successes:    {int(ok.sum())} ({100 * ok.mean() if n else 0:.2f} %)"]
    if n == 0:
        return "\n".join(lines)
    codes, counts = np.unique(ds.status, return_counts=True)
    lines.append("statuses:     " + ", ".join(f"{STATUSES[c]} {k}" for c, k in zip(codes, counts)))
    for name, arr in (("iterations", ds.iterations[ok]), ("solve time s", ds.solve_time[ok])):
        if arr.size:
            q = np.percentile(arr, [0, 25, 50, 75, 100])
            lines.append(f"{name:13s} mean {arr.mean():.3f}  min {q[0]:.3f}  q25 {q[1]:.3f}  median {q[2]:.3f}  "
                         f"q75 {q[3]:.3f}  max {q[4]:.3f}")
    if ok.any():
        lines.append(f"mission time  mean {ds.dt[ok].sum(1).mean():.3f} s; total solve time "
                     f"{ds.solve_time.sum() / 3600:.2f} h")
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
    from .data import StoreError, load

    try:
        ds = load(args.path)
    except StoreError as e:
        print(f"jaxho: {e}", file=sys.stderr)
        return 2
    print(summarize(ds))
    if args.plot:
        import matplotlib

        matplotlib.use("Agg")
        import matplotlib.pyplot as plt

        ok = ds.success.astype(bool)
        fig, ax = plt.subplots(1, 3, figsize=(12, 3.2))
        ax[0].hist(ds.iterations[ok], bins=40)
        ax[0].set_xlabel("iterations")
        ax[1].hist(ds.solve_time[ok], bins=40)
        ax[1].set_xlabel("solve time [s]")
        ax[2].bar(np.arange(ds.config.nlp.horizon), np.bincount(ds.handover_index[ok], minlength=ds.config.nlp.horizon))
        ax[2].set_xlabel("handover index")
        fig.suptitle(f"{int(ok.sum())} successes of {len(ds)} attempts")
        fig.tight_layout()
        fig.savefig(args.plot, dpi=110)
        print(f"figure:       {args.plot}")
    return 0


def cmd_train(args) -> int:
    from .config import load_config
    from .data import StoreError
    from .surrogate import CheckpointError
    from .surrogate.train import train

    cfg = load_config(args.config) if args.config else None
    try:
        res = train(args.data, args.out, cfg=cfg, epochs=args.epochs, stop_after=args.stop_after,
                    robots=[args.robot] if args.robot else None)
    except (StoreError, CheckpointError, ValueError) as e:
        print(f"jaxho: {e}", file=sys.stderr)
        return 2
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
    from types import SimpleNamespace

    return SimpleNamespace(x_uav=pred.x_uav[i], x_ugv=pred.x_ugv[i], handover_index=int(pred.handover_index[i]))


def _load_surrogate(path):
    """The surrogate at ``path`` (``None``: the shipped one), or ``None`` after printing why not."""
    from .surrogate import CheckpointError, Surrogate

    try:
        return Surrogate.load(path)
    except CheckpointError as e:
        print(f"jaxho: {e}", file=sys.stderr)
        return None


def cmd_benchmark(args) -> int:
    _one_thread()
    from . import benchmark as bm
    from .config import load_config
    from .plots import plot_mission

    cfg = load_config(args.config)
    sur = _load_surrogate(args.model)
    if sur is None:
        return 2
    n = args.n if args.n is not None else cfg.benchmark.n
    nearest = None
    if args.data:
        from .data import StoreError
        from .retrieval import NearestMission

        try:
            nearest = NearestMission.from_store(args.data, split="train")
        except StoreError as e:
            print(f"jaxho: {e}", file=sys.stderr)
            return 2
    if args.ood:
        from .tasks import sample_ood_tasks

        seed = args.seed if args.seed is not None else cfg.benchmark.ood_seed
        tasks = sample_ood_tasks(n, seed, cfg)
    else:
        seed = args.seed if args.seed is not None else cfg.benchmark.seed
        tasks = None
    res = bm.run_benchmark(n, seed, sur, cfg, nearest=nearest, oracle=args.oracle, tasks=tasks)
    res["ood"] = bool(args.ood)
    out = Path(args.out)
    md = bm.save(res, out, name=args.name)
    bm.raincloud(res, out / f"{args.name}_iterations.png")
    if len(res["sources"]) > 1:
        bm.sources_figure(res, out / f"{args.name}_sources.png")
    i = int(np.argmin([abs(c.iterations - np.median([r.iterations for r in res["cold"]])) for c in res["cold"]]))
    task = res["tasks"][i]
    cold, warm = res["solutions"][i]  # the benchmark's own solves, not new ones
    pred = sur.predict(task[None])
    plot_mission([_prediction_view(pred), warm, cold],
                 out / f"{args.name}_mission.png", labels=["prediction", "warm", "cold"],
                 title=f"task {i} of seed {seed}", height=cfg.nlp.handover_height)
    print(md.read_text())
    print(f"written: {md}, {out / (args.name + '_iterations.png')}, {out / (args.name + '_mission.png')}")
    return 0


def cmd_demo(args) -> int:
    from .config import load_config
    from .planner import HandoverPlanner
    from .plots import plot_mission
    from .tasks import sample_task

    cfg = load_config(args.config)
    sur = _load_surrogate(args.model)
    if sur is None:
        return 2
    seed = args.seed if args.seed is not None else cfg.benchmark.demo_seed
    task = sample_task(seed, args.index, cfg)
    planner = HandoverPlanner(cfg)
    planner.guess(task, sur)  # compile the surrogate once, outside the timing
    print(f"mission {args.index} of seed {seed}: UGV {task[0:2].round(2)} -> {task[16:18].round(2)}, "
          f"UAV {task[4:7].round(2)} -> {task[20:23].round(2)}")
    cold = planner.solve(task)
    warm = planner.solve(task, init=sur)
    for name, s in (("cold", cold), (f"warm (IPOPT preset {warm.info.get('preset')})", warm)):
        print(f"{name}: {s.status}, {s.iterations} iterations, {s.total_time:.3f} s "
              f"(inference + guess {1e3 * s.init_time:.1f} ms), cost {s.cost['total']:.3f} "
              f"(time {s.cost['time']:.2f}, kappa {s.cost['kappa']:.2f}, state {s.cost['state']:.2f}), "
              f"handover k={s.handover_index}")
    print(f"speedup: {cold.total_time / warm.total_time:.2f}x, iterations {cold.iterations} -> {warm.iterations}")
    pred = sur.predict(task[None])
    plot_mission([_prediction_view(pred), warm, cold], args.out, labels=["prediction", "warm", "cold"],
                 title=f"demo: seed {seed}, mission {args.index}", height=cfg.nlp.handover_height)
    print(f"figure: {args.out}")
    return 0 if warm.success else 1


def build_parser() -> argparse.ArgumentParser:
    ap = argparse.ArgumentParser(prog="jaxho", description="Cooperative UAV-UGV handover planning")
    sub = ap.add_subparsers(dest="command", required=True)

    s = sub.add_parser("solve", help="plan one mission from the cold start")
    src = s.add_mutually_exclusive_group()
    src.add_argument("--seed", type=int, default=0, help="draw the task from this seed (default 0)")
    src.add_argument("--task", help="JSON file with a 32-entry task (a list, or {'task': [...]})")
    s.add_argument("--index", type=int, default=0, help="task index within the seed's stream")
    s.add_argument("--config", help="config TOML (default configs/default.toml)")
    s.add_argument("--plot", help="write a 3-D figure of the mission to this PNG")
    s.add_argument("--json", help="write the solution to this JSON file")
    s.set_defaults(func=cmd_solve)

    g = sub.add_parser("generate", help="solve tasks cold until N successes are stored (resumable)")
    g.add_argument("--n", type=int, default=None, help="successes to store (default: config data.n_success)")
    g.add_argument("--seed", type=int, default=None, help="task stream (default: config data.seed)")
    g.add_argument("--workers", type=int, default=1, help="local worker processes (default 1)")
    g.add_argument("--scheduler", default=None, help="Dask scheduler address; runs on that cluster instead")
    g.add_argument("--out", required=True, help="store directory (Zarr)")
    g.add_argument("--config", help="config TOML (default configs/default.toml)")
    g.set_defaults(func=cmd_generate)

    d = sub.add_parser("data-summary", help="counts, success rate, iterations, times, handover indices")
    d.add_argument("path", help="store directory")
    d.add_argument("--plot", help="write a small figure to this PNG")
    d.set_defaults(func=cmd_data_summary)

    t = sub.add_parser("train", help="train the two LSTM subnetworks on an expert store (resumable)")
    t.add_argument("--data", required=True, nargs="+", help="expert store directory (several: stores of one problem from different seeds)")
    t.add_argument("--out", required=True, help="run directory: checkpoints, curves, model/")
    t.add_argument("--epochs", type=int, default=None, help="K_max (default: config training.epochs); above a finished run's, it extends that run")
    t.add_argument("--stop-after", type=int, default=None, help="end this call after so many epochs")
    t.add_argument("--robot", choices=["uav", "ugv"], help="train only this network (run both at once: two processes)")
    t.add_argument("--config", help="config TOML (default: the store's problem with the [surrogate] and [training] of configs/default.toml)")
    t.set_defaults(func=cmd_train)

    b = sub.add_parser("benchmark", help="the paper's Table 1: cold vs warm on tasks unseen in training")
    b.add_argument("--n", type=int, default=None, help="tasks (default: config benchmark.n)")
    b.add_argument("--seed", type=int, default=None, help="task stream (default: config benchmark.seed, or ood_seed)")
    b.add_argument("--data", default=None, nargs="+", help="expert store(s): adds nearest-mission retrieval (the training split)")
    b.add_argument("--oracle", action="store_true", help="add the oracle rows (warm from the cold solution itself)")
    b.add_argument("--ood", action="store_true", help="out-of-distribution tasks ([benchmark] ood_xy, ood_uav_z)")
    b.add_argument("--model", default=None, help="surrogate model directory (default: the shipped one)")
    b.add_argument("--out", default="benchmarks/results", help="where the table and figures go")
    b.add_argument("--name", default="table1", help="file name stem of the outputs")
    b.add_argument("--config", help="config TOML (default configs/default.toml)")
    b.set_defaults(func=cmd_benchmark)

    m = sub.add_parser("demo", help="plan one random mission cold and warm with the shipped model")
    m.add_argument("--seed", type=int, default=None, help="task stream (default: config benchmark.demo_seed)")
    m.add_argument("--index", type=int, default=0, help="mission index in the stream")
    m.add_argument("--model", default=None, help="surrogate model directory (default: the shipped one)")
    m.add_argument("--out", default="demo.png", help="the 3-D figure")
    m.add_argument("--config", help="config TOML (default configs/default.toml)")
    m.set_defaults(func=cmd_demo)
    return ap


def main(argv=None) -> int:
    args = build_parser().parse_args(argv)
    return args.func(args)


if __name__ == "__main__":
    sys.exit(main())
