"""Issue 33's small measurement: scenes flown closed loop with the latency honoured (the default, ``latency =
"period"``: a replan adopted 0.2 s after it is posed if its measured solve time is within that, else a miss) and
in the idealised loop (``latency="none"``), side by side on the same scenes, seeds and disturbances, one thread.

    python benchmarks/closed_loop_latency.py [--n 5] [--seed 2029] [--modes period,period/off,none] [--name closed_loop_latency]
        [--config per-node] [--model MODEL] [--no-obstacles] [--workers 2] [--cold-every 5]

(``--modes 0.2 --name closed_loop_latency_fixed``: a fixed latency of 0.2 s with no deadline, the latency's own
effect on the flights, apart from the solver's speed. A mode ending in ``/off`` flies without the safety filter of
issue 44, ``jaxho.safety``, the others with it, the default; one ending in ``/all`` poses every replan with every
obstacle's rows, ``closed_loop.obstacle_range = 0``.)

Per mode: missions that succeed (handover within closed_loop.handover_tolerance, the UAV within goal_tolerance of
its goal, no collision), collisions, replans solved, the share that missed the deadline, and the replans' solve
times (every start tried, the surrogate's inference included; the misses included); with ``--cold-every k`` every
k-th replan is also solved cold on the same states (same termination, not stopped at a deadline) and the ratio of the
mean cold to the mean warm solve time over the replans adopted from a warm start is reported. Scenes with obstacles and
obstacle-free ones (sample_scene draws both) are reported separately as well.
"""

from __future__ import annotations

import argparse

from _common import machine, markdown_table, single_thread, write

single_thread()

import numpy as np  # noqa: E402


def _part(args_dict: dict, indices: list[int]) -> dict:
    """One process's share of the scenes (spawned, one thread): every mode on each, as run dicts by mode."""
    single_thread()
    import jaxho
    from jaxho.closed_loop import replan_planner, simulate

    a = argparse.Namespace(**args_dict)
    cfg = jaxho.load_config(a.config)
    planner, scenes = replan_planner(cfg), jaxho.HandoverPlanner(cfg)
    loaded = {}

    def surrogate(has_obstacles: bool):  # "auto": the config's shipped model for the case (WarmConfig.source)
        name = cfg.warm.source(has_obstacles) if a.model == "auto" else a.model
        if name and name not in loaded:
            loaded[name] = jaxho.Surrogate.load(name)
        return loaded.get(name)

    runs = {label: [] for label in a.modes_map}
    for i in indices:
        task, obs = jaxho.sample_scene(a.seed, i, cfg, scenes)
        if a.no_obstacles:
            obs = np.zeros((0, 5))
        for label, (lat, guard, every_row) in a.modes_map.items():
            try:
                r = simulate(task, obs, seed=i, surrogate=surrogate(len(obs) > 0), planner=planner, cfg=cfg, latency=lat,
                             compare_cold=a.cold_every or False, safety=guard,
                             **({"obstacle_range": 0.0} if every_row else {}))
            except Exception as e:  # noqa: BLE001 (no first plan: a mission not flown is a failed one, recorded)
                runs[label].append({"index": i, "obstacles": len(obs), "success": False, "collision": False,
                                    "goal_error": float("nan"), "mission_time": 0.0, "solved": 0, "missed": 0, "adopted": 0,
                                    "solve_times": [], "warm_cold": [], "fallbacks": 0, "filtered": 0.0, "clearance": float("nan"),
                                    "error": f"{type(e).__name__}: {e}"})
                print(f"scene {i} ({len(obs)} obstacles), {label}: not flown: {type(e).__name__}: {e}", flush=True)
                continue
            solved = [p for p in r.replans[1:] if p.attempts]
            pairs = [(p.solve_time, p.cold_solve_time) for p in solved if np.isfinite(p.cold_solve_time) and not p.missed
                     and p.cold_status == "Solve_Succeeded" and p.source != "cold"]
            runs[label].append({"index": i, "obstacles": len(obs), "success": r.success, "collision": r.collision,
                                "goal_error": r.goal_error, "mission_time": float(r.t[-1]), "solved": len(solved),
                                "missed": sum(p.missed for p in solved), "adopted": sum(p.adopted_at is not None for p in r.replans[1:]),
                                "solve_times": [p.solve_time for p in solved], "warm_cold": pairs, "fallbacks": len(r.fallbacks),
                                "filtered": float((r.filter_active > 0).any(axis=1).mean()) if r.filter_active is not None else 0.0,
                                "clearance": float(r.clearance)})
            print(f"scene {i} ({len(obs)} obstacles), {label}: {r.summary()}", flush=True)
    return runs


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--n", type=int, default=5)
    ap.add_argument("--seed", type=int, default=2029, help="scene stream (unseen: the data use 0, Table 1 2028)")
    ap.add_argument("--name", default="closed_loop_latency")
    ap.add_argument("--modes", default="period,none",
                    help='comma-separated latencies: "period" (measured), "none" (idealised), seconds (fixed, no budget); '
                         'each with "/off" appended: without the safety filter; "/all": every obstacle in every replan')
    ap.add_argument("--config", default=None, help="config file or shipped name (default configs/default.toml)")
    ap.add_argument("--model", default="auto", help="the surrogate of the first plan and the fallback (default: the config's [warm] "
                    "model, or among obstacles its scene_model; none: cold)")
    ap.add_argument("--no-obstacles", action="store_true", help="each scene's task in an empty world")
    ap.add_argument("--workers", type=int, default=1, help="processes of one thread, each flying its share of the scenes")
    ap.add_argument("--cold-every", type=int, default=0,
                    help="every k-th replan also solved cold on the same states (the warm-vs-cold column; 0: none)")
    args = ap.parse_args()

    import multiprocessing as mp
    from concurrent.futures import ProcessPoolExecutor

    import jaxho

    cfg = jaxho.load_config(args.config)
    names = {"period": f"latency {cfg.closed_loop.replan_period:g} s (measured)", "none": "idealised (none)"}
    modes = {}
    for m in args.modes.split(","):
        lat, *flags = m.split("/")
        unknown = set(flags) - {"off", "all"}
        if unknown:
            ap.error(f"--modes {m!r}: unknown suffix(es) {sorted(unknown)} (known: /off, /all)")
        label = names[lat] if lat in names else f"latency {float(lat):g} s fixed, in time unless it fails"
        label += (", no safety filter" if "off" in flags else "") + (", every obstacle's rows" if "all" in flags else "")
        modes[label] = (lat if lat in names else float(lat), "off" not in flags, "all" in flags)
    args.modes_map = modes
    todo = list(range(args.n))
    if args.workers == 1:
        parts = [_part(vars(args), todo)]
    else:
        with ProcessPoolExecutor(args.workers, mp_context=mp.get_context("spawn")) as pool:
            parts = list(pool.map(_part, [vars(args)] * args.workers, [todo[w::args.workers] for w in range(args.workers)]))
    runs = {m: sorted((x for p in parts for x in p[m]), key=lambda x: x["index"]) for m in modes}

    def row(label, sel):
        rs = [x for x in runs[label] if sel(x)]
        if not rs:
            return None
        times = np.concatenate([x["solve_times"] for x in rs]) if any(x["solve_times"] for x in rs) else np.array([np.nan])
        solved, missed = sum(x["solved"] for x in rs), sum(x["missed"] for x in rs)
        pairs = np.array([p for x in rs for p in x["warm_cold"]]).reshape(-1, 2)
        ratio = f"{pairs[:, 1].mean() / pairs[:, 0].mean():.2f}x ({len(pairs)})" if len(pairs) else "-"
        flown = [x for x in rs if "error" not in x]
        return [label, len(rs), f"{sum(x['success'] for x in rs)}/{len(rs)}", sum(x["collision"] for x in rs), solved,
                f"{100 * missed / max(solved, 1):.1f} %", float(np.median(times)), float(np.percentile(times, 95)),
                float(np.mean([x["mission_time"] for x in flown] or [np.nan])), ratio,
                sum(x.get("fallbacks", 0) for x in rs), f"{100 * np.mean([x.get('filtered', 0.0) for x in flown] or [0.0]):.1f} %",
                float(np.nanmin([x.get("clearance", np.nan) for x in flown] or [np.nan])), sum("error" in x for x in rs)]

    header = ["mode", "scenes", "success", "collisions", "replans solved", "missed", "solve median [s]", "solve p95 [s]",
              "mission [s]", "warm vs cold, same states (pairs)", "fallbacks", "steps filtered", "worst clearance [m]",
              "not flown (no first plan)"]
    parts = []
    for what, sel in (("all", lambda x: True), ("with obstacles", lambda x: x["obstacles"] > 0),
                      ("obstacle-free", lambda x: x["obstacles"] == 0)):
        rows = [r for r in (row(m, sel) for m in modes) if r is not None]
        if rows:
            parts.append(f"### {what}\n\n" + markdown_table(header, rows))
    md = (f"# Closed loop with its latency: {args.n} scenes of seed {args.seed}"
          f"{' (their tasks without obstacles)' if args.no_obstacles else ''}, config {args.config or 'default'}, "
          f"model {args.model}\n\n"
          + "\n\n".join(parts) + f"\n\nMachine: {machine()}, one thread. Command: `python benchmarks/closed_loop_latency.py "
          f"--n {args.n} --seed {args.seed} --modes {args.modes} --workers {args.workers} --cold-every {args.cold_every}"
          f"{f' --config {args.config}' if args.config else ''} --model {args.model}{' --no-obstacles' if args.no_obstacles else ''}`.")
    write(args.name, md, {"n": args.n, "seed": args.seed, "machine": machine(), "runs": runs})


if __name__ == "__main__":
    main()
