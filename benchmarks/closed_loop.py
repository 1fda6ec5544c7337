"""Issue 18's measurement: scenes flown closed loop with the default disturbances, every replan also solved
cold on the same states (side by side, one thread per process).

    python benchmarks/closed_loop.py [--n 50] [--seed 2029] [--workers 2] [--name closed_loop]

Per mission: success (handover within closed_loop.handover_tolerance, the UAV within goal_tolerance of its
goal, no collision in the dense check of the flown path), errors, clearance; per replan: the warm solve
time (every start tried, the surrogate's inference included) and the cold one on the same states.
"""

from __future__ import annotations

import argparse
import multiprocessing as mp
from concurrent.futures import ProcessPoolExecutor

from _common import machine, markdown_table, single_thread, write

single_thread()

import numpy as np  # noqa: E402


def run(indices: list[int], seed: int, progress: bool) -> list[dict]:
    single_thread()
    import jaxho
    from jaxho.closed_loop import simulate

    cfg = jaxho.load_config()
    planner = jaxho.HandoverPlanner(cfg)
    sur = jaxho.Surrogate.load()
    out = []
    for i in indices:
        task, obs = jaxho.sample_scene(seed, i, cfg, planner)
        r = simulate(task, obs, seed=i, surrogate=sur, planner=planner, compare_cold=True, cfg=cfg)
        out.append({"index": i, "obstacles": len(obs), "success": r.success, "collision": r.collision,
                    "handover_error": r.handover_error, "goal_error": r.goal_error, "clearance": r.clearance,
                    "mission_time": float(r.t[-1]),
                    "replans": [{"t": p.t, "source": p.source, "iterations": p.iterations, "solve_time": p.solve_time,
                                 "cold_solve_time": p.cold_solve_time, "cold_iterations": p.cold_iterations,
                                 "cold_status": p.cold_status, "handed_over": p.handed_over, "note": p.note}
                                for p in r.replans]})
        if progress:
            print(f"scene {i}: {r.summary()}", flush=True)
    return out


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--n", type=int, default=50)
    ap.add_argument("--seed", type=int, default=2029, help="scene stream (unseen: the data use 0, Table 1 2028)")
    ap.add_argument("--workers", type=int, default=1)
    ap.add_argument("--name", default="closed_loop")
    args = ap.parse_args()
    parts = [list(range(w, args.n, args.workers)) for w in range(args.workers)]
    with ProcessPoolExecutor(args.workers, mp_context=mp.get_context("spawn")) as pool:
        rows = [r for f in [pool.submit(run, p, args.seed, w == 0) for w, p in enumerate(parts)] for r in f.result()]
    rows.sort(key=lambda r: r["index"])
    reps = [p for r in rows for p in r["replans"][1:] if p["source"] != "none"]
    warm = np.array([p["solve_time"] for p in reps])
    cold = np.array([p["cold_solve_time"] for p in reps])
    ok = np.isfinite(cold)
    src = {s: sum(p["source"] == s for r in rows for p in r["replans"][1:]) for s in ("shifted", "surrogate", "cold", "none")}
    table = [["missions", len(rows)], ["mission success", f"{100 * np.mean([r['success'] for r in rows]):.0f} %"],
             ["collisions", sum(r["collision"] for r in rows)],
             ["handover error, median / max [m]", f"{np.nanmedian([r['handover_error'] for r in rows]):.3f} / "
              f"{np.nanmax([r['handover_error'] for r in rows]):.3f}"],
             ["goal error, median / max [m]", f"{np.median([r['goal_error'] for r in rows]):.3f} / {np.max([r['goal_error'] for r in rows]):.3f}"],
             ["replans (after the first)", f"{len(reps)} ({src})"],
             ["warm replan solve time, median / p95 / max [s]", f"{np.median(warm):.3f} / {np.percentile(warm, 95):.3f} / {warm.max():.3f}"],
             ["cold on the same states, median / p95 [s]", f"{np.median(cold[ok]):.3f} / {np.percentile(cold[ok], 95):.3f}"],
             ["speedup, median of per-replan ratios", f"{np.median(cold[ok] / warm[ok]):.2f}x"],
             ["speedup, ratio of medians", f"{np.median(cold[ok]) / np.median(warm):.2f}x"]]
    failed = [(r["index"], round(r["handover_error"], 3), round(r["goal_error"], 3), r["collision"]) for r in rows if not r["success"]]
    md = [f"# Closed-loop replanning\n\n{args.n} scenes of seed {args.seed}, default disturbances ([closed_loop]), "
          f"{args.workers} processes of one thread; {machine()}.\n", markdown_table(["", "value"], table), "",
          f"- failed missions (scene, handover error, goal error, collision): {failed or 'none'}"]
    write(args.name, "\n".join(md), {"seed": args.seed, "rows": rows})


if __name__ == "__main__":
    main()
