"""Issue 18's measurement: scenes flown closed loop with the default disturbances, every replan also solved
cold on the same states (side by side, one thread per process).

    python benchmarks/closed_loop.py [--n 50] [--seed 2029] [--workers 2] [--cold-every 5] [--name closed_loop]

Each finished scene is appended to ``benchmarks/results/<name>.jsonl`` at once; a rerun (after a kill) skips the
scenes found there, so nothing is lost or flown twice. ``--cold-every k`` solves every k-th replan cold as well
(all of them: 1): the cold solves cost most of the run, and the ratio is a median over replans.

Per mission: success (handover within closed_loop.handover_tolerance, the UAV within goal_tolerance of its
goal, no collision in the dense check of the flown path), errors, clearance; per replan: the warm solve
time (every start tried, the surrogate's inference included) and the cold one on the same states.
"""

from __future__ import annotations

import argparse
import multiprocessing as mp
import os
from concurrent.futures import ProcessPoolExecutor

from _common import machine, markdown_table, single_thread, write

single_thread()

import numpy as np  # noqa: E402


def run(indices: list[int], seed: int, cold_every: int, log: str, progress: bool) -> None:
    single_thread()
    import json

    import jaxho
    from jaxho.closed_loop import replan_planner, simulate

    cfg = jaxho.load_config()
    planner = replan_planner(cfg)
    sur = jaxho.Surrogate.load()
    scenes = jaxho.HandoverPlanner(cfg)  # sample_scene's obstacle-free solve, with the planner's own options
    for i in indices:
        task, obs = jaxho.sample_scene(seed, i, cfg, scenes)
        try:
            r = simulate(task, obs, seed=i, surrogate=sur, planner=planner, compare_cold=cold_every, cfg=cfg)
        except Exception as e:  # noqa: BLE001 (no first plan, bad obstacles: a mission not flown is a failed one, recorded)
            row = {"index": i, "obstacles": len(obs), "success": False, "collision": False, "handover_error": float("nan"),
                   "goal_error": float("nan"), "clearance": float("nan"), "mission_time": 0.0, "replans": [],
                   "error": f"{type(e).__name__}: {e}"}
            with open(log, "a") as fh:
                fh.write(json.dumps(row, default=float) + "\n")
            print(f"scene {i}: not flown: {row['error']}", flush=True)
            continue
        row = {"index": i, "obstacles": len(obs), "success": r.success, "collision": r.collision,
                    "handover_error": r.handover_error, "goal_error": r.goal_error, "clearance": r.clearance,
                    "mission_time": float(r.t[-1]),
                    "replans": [{"t": p.t, "source": p.source, "iterations": p.iterations, "solve_time": p.solve_time,
                                 "cold_solve_time": p.cold_solve_time, "cold_iterations": p.cold_iterations,
                                 "cold_status": p.cold_status, "handed_over": p.handed_over, "note": p.note,
                                 "status": "failed" if p.source == "none" and p.status not in ("committed", "clear", "skipped") else p.status}
                                for p in r.replans]}
        with open(log, "a") as fh:  # one line per finished scene, flushed: a kill loses at most the scene in flight
            fh.write(json.dumps(row, default=float) + "\n")
        if progress:
            print(f"scene {i}: {r.summary()}", flush=True)


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--n", type=int, default=50)
    ap.add_argument("--seed", type=int, default=2029, help="scene stream (unseen: the data use 0, Table 1 2028)")
    ap.add_argument("--workers", type=int, default=1)
    ap.add_argument("--cold-every", type=int, default=5, help="solve every k-th replan cold too (1: all)")
    ap.add_argument("--name", default="closed_loop")
    ap.add_argument("--summary-only", action="store_true", help="fly nothing: the table of the scenes already flown")
    args = ap.parse_args()
    import json

    from _common import RESULTS

    RESULTS.mkdir(parents=True, exist_ok=True)
    log = str(RESULTS / f"{args.name}.jsonl")
    done = {}
    if os.path.exists(log):
        for line in open(log):
            try:
                row = json.loads(line)
            except json.JSONDecodeError:  # a line cut by a kill
                continue
            done[row["index"]] = row
    todo = [] if args.summary_only else [i for i in range(args.n) if i not in done]
    print(f"{len(done)} scenes done before, {len(todo)} to fly", flush=True)
    parts = [todo[w::args.workers] for w in range(args.workers)]
    with ProcessPoolExecutor(args.workers, mp_context=mp.get_context("spawn")) as pool:
        for f in [pool.submit(run, p, args.seed, args.cold_every, log, w == 0) for w, p in enumerate(parts) if p]:
            f.result()
    rows = {}
    for line in open(log):
        try:
            row = json.loads(line)
        except json.JSONDecodeError:
            continue
        rows[row["index"]] = row
    rows = [rows[i] for i in sorted(rows) if i < args.n]
    reps = [p for r in rows for p in r["replans"][1:] if p["source"] != "none"]
    warm = np.array([p["solve_time"] for p in reps])
    cold = np.array([p["cold_solve_time"] for p in reps])
    ok = np.isfinite(cold)
    src = {s: sum(p["source"] == s for r in rows for p in r["replans"][1:]) for s in ("shifted", "surrogate", "cold", "none")}
    table = [["missions", len(rows)], ["mission success", f"{100 * np.mean([r['success'] for r in rows]):.0f} %"],
             ["collisions", sum(r["collision"] for r in rows)],
             ["handover error, median / max [m]", f"{np.nanmedian([r['handover_error'] for r in rows]):.3f} / "
              f"{np.nanmax([r['handover_error'] for r in rows]):.3f}"],
             ["goal error, median / max [m]", f"{np.nanmedian([r['goal_error'] for r in rows]):.3f} / "
              f"{np.nanmax([r['goal_error'] for r in rows]):.3f}"],
             ["missions not flown (no first plan, bad obstacles)", sum("error" in r for r in rows)],
             ["replans (after the first)", f"{len(reps)} ({src})"],
             ["warm replan solve time, median / p95 / max [s]", f"{np.median(warm):.3f} / {np.percentile(warm, 95):.3f} / {warm.max():.3f}"],
             ["cold on the same states, median / p95 [s]", f"{np.median(cold[ok]):.3f} / {np.percentile(cold[ok], 95):.3f}"],
             ["IPOPT iterations, warm / cold, median", f"{np.median([p['iterations'] for p in reps]):.0f} / "
              f"{np.median([p['cold_iterations'] for p in reps if np.isfinite(p['cold_solve_time'])]):.0f}"],
             ["replans kept (committed to the handover / last leg clear / skipped at an obstacle / all starts failed)",
              " / ".join(str(sum(p["source"] == "none" and p.get("status", "") == k for r in rows for p in r["replans"][1:]))
                         for k in ("committed", "clear", "skipped", "failed"))],
             ["cold on the same states solved",
              f"{100 * np.mean([p['cold_status'] == 'Solve_Succeeded' for p in reps if np.isfinite(p['cold_solve_time'])]):.0f} %"],
             ["speedup, median of per-replan ratios", f"{np.median(cold[ok] / warm[ok]):.2f}x"],
             ["speedup, ratio of medians", f"{np.median(cold[ok]) / np.median(warm):.2f}x"]]
    failed = [(r["index"], round(r["handover_error"], 3), round(r["goal_error"], 3), r["collision"], r.get("error", "")[:80])
              for r in rows if not r["success"]]
    md = [f"# Closed-loop replanning\n\n{len(rows)} scenes of seed {args.seed}, default disturbances ([closed_loop]), "
          f"{args.workers} processes of one thread, every {args.cold_every}th replan also solved cold on the same states "
          f"with the same [closed_loop] termination; {machine()}.\n", markdown_table(["", "value"], table), "",
          f"- failed missions (scene, handover error, goal error, collision, error): {failed or 'none'}"]
    write(args.name, "\n".join(md), {"seed": args.seed, "rows": rows})


if __name__ == "__main__":
    main()
