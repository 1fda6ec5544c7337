"""The scatter of scene optima on both formulations (issue 34, item 2): how far a 5 cm change of a scene moves
its cold optimum, and how much of that is a change of side around an obstacle.

For each of ``--n`` unseen scenes (``jaxho.sample_scene(seed, i)`` of the default config, so both formulations see
the same scenes) and each formulation (``phases``: the default, ``jaxho.load_config()``, docs/formulation.md §2; ``per-node``:
``jaxho.load_config("per-node")``, §2.3; or any ``--config`` file), one planner per
formulation, every solve cold (``planner.solve(task, obstacles=obs)``, the elastic retry included as a user gets
it):

- the scene itself (the base optimum);
- (a) the scene with the UGV's start moved ``--move`` (5 cm) in a random horizontal direction (seeded per scene,
  the same on every formulation; redrawn where it would leave the state box or enter an obstacle);
- (b) the scene with one obstacle moved ``--move``: the obstacle nearest the base optimum's UAV path (the smallest
  distance from a UAV node to that obstacle's surface at the node's time), a random direction (seeded per scene).

Shift of the optimum (perturbed against base, both successful): node-wise position RMSE (UAV 3-D, UGV 2-D,
:func:`jaxho.states.position_rmse`), the largest node-wise UAV position error, and the UAV's time-free path
distance (RMS over both plans' nodes of the distance to the other plan's polyline), which does not see nodes
sliding along the path.

Side (homotopy): for each robot and obstacle, the robot's x-y path in the obstacle's moving frame,
``q_k = p_k - (c + v t_k)`` at the plan's own node times ``t_k``; at the node of closest approach ``k*`` the side is
the sign of ``cross(q_k*+1 - q_k*-1, -q_k*)`` (+1: the centre on the left of the relative motion). Only a closest
approach at an interior node counts (one at a start or goal has no side); a perturbation changes side where a
(robot, obstacle) pair has a side in both optima and the signs differ.

    nice -n 10 env JAXHO_CODEGEN=off python benchmarks/studies/scene_scatter.py --n 30      # benchmarks/results/scene_scatter.md
    python benchmarks/studies/scene_scatter.py --n 10 --variants phases --name scene_scatter_phases
    python benchmarks/studies/scene_scatter.py --n 10 --config configs/my.toml --variants per-node
"""

from __future__ import annotations

import argparse
import os
import sys as _sys
import time
from pathlib import Path
from pathlib import Path as _Path

_sys.path.insert(0, str(_Path(__file__).resolve().parents[1]))  # a study: benchmarks/_common.py is one folder up
from _common import machine, markdown_table, single_thread, write  # noqa: E402

single_thread()

import numpy as np  # noqa: E402

#: name -> the argument of jaxho.load_config
VARIANTS = {"per-node": "per-node", "phases": None}
ROBOTS = ("uav", "ugv")


# ----------------------------------------------------------------------------------------------- geometry
def node_times(dt) -> np.ndarray:
    return np.concatenate([[0.0], np.cumsum(np.asarray(dt, dtype=np.float64))])


def relative_path(xy: np.ndarray, t: np.ndarray, row: np.ndarray) -> np.ndarray:
    """``(N+1, 2)``: the x-y path in the frame of obstacle ``row`` (its centre at the node times)."""
    return xy - (row[None, :2] + t[:, None] * row[None, 3:5])


def side(xy: np.ndarray, t: np.ndarray, row: np.ndarray) -> tuple[int, int, float]:
    """``(side, k*, surface distance)``: the side on which the path passes the obstacle's centre (0 where the
    closest approach is at the first or last node, or the relative motion there is nil)."""
    q = relative_path(xy, t, row)
    d = np.hypot(q[:, 0], q[:, 1])
    k = int(np.argmin(d))
    if k == 0 or k == len(q) - 1:
        return 0, k, float(d[k] - row[2])
    a = q[k + 1] - q[k - 1]
    c = a[0] * (-q[k, 1]) - a[1] * (-q[k, 0])
    s = 0 if abs(c) < 1e-9 else int(np.sign(c))
    return s, k, float(d[k] - row[2])


def winding(xy: np.ndarray, t: np.ndarray, row: np.ndarray) -> float:
    """rad: the signed angle the path sweeps around the obstacle's centre in its moving frame (positive:
    counter-clockwise). Continuous in the path while it keeps out of the obstacle: two plans that pass the
    centre on opposite sides differ by about 2 pi, two on the same side by little."""
    q = relative_path(xy, t, row)
    a = np.arctan2(q[:, 1], q[:, 0])
    return float(np.sum((np.diff(a) + np.pi) % (2 * np.pi) - np.pi))


def sides(sol, obstacles: np.ndarray) -> dict[str, dict[str, list]]:
    """Per robot: the closest-approach side and the winding angle around each obstacle."""
    t = node_times(sol.dt)
    out = {}
    for r in ROBOTS:
        xy = getattr(sol, f"x_{r}")[:, :2]
        out[r] = {"side": [side(xy, t, row)[0] for row in obstacles],
                  "clearance": [side(xy, t, row)[2] for row in obstacles],
                  "winding": [winding(xy, t, row) for row in obstacles]}
    return out


def nearest_obstacle(sol, obstacles: np.ndarray) -> int:
    """The obstacle nearest the UAV's path: smallest distance from a UAV node to its surface at the node's time."""
    t = node_times(sol.dt)
    d = [np.min(np.hypot(*relative_path(sol.x_uav[:, :2], t, row).T)) - row[2] for row in obstacles]
    return int(np.argmin(d))


def _to_polyline(p: np.ndarray, poly: np.ndarray) -> np.ndarray:
    """Distance from each point of ``p (n, D)`` to the polyline ``poly (m, D)``."""
    a, b = poly[:-1], poly[1:]
    ab = b - a
    L2 = np.maximum(np.sum(ab * ab, axis=1), 1e-18)
    s = np.clip(np.einsum("nmd,md->nm", p[:, None, :] - a[None], ab) / L2, 0.0, 1.0)
    closest = a[None] + s[..., None] * ab[None]
    return np.min(np.linalg.norm(p[:, None, :] - closest, axis=2), axis=1)


def path_distance(x: np.ndarray, y: np.ndarray) -> float:
    """Time-free distance of two paths ``(N+1, D)``: RMS over both plans' nodes of the distance to the other's polyline."""
    d = np.concatenate([_to_polyline(x, y), _to_polyline(y, x)])
    return float(np.sqrt(np.mean(d ** 2)))


# ----------------------------------------------------------------------------------------------- perturbations
def _direction(rng) -> np.ndarray:
    v = rng.normal(size=2)
    return v / np.linalg.norm(v)


def moved_ugv_start(task, obstacles, d: float, rng, cfg) -> np.ndarray | None:
    """The task with the UGV's start moved ``d`` in a random horizontal direction, inside the UGV's state box and
    out of every obstacle (redrawn up to 50 times; ``None`` if none fits)."""
    from jaxho.obstacles import ObstacleError, validate_obstacles
    from jaxho.tasks import SLICES

    i0 = SLICES["ugv_start"].start
    lo, hi = np.asarray(cfg.ugv.state_min)[:2], np.asarray(cfg.ugv.state_max)[:2]
    for _ in range(50):
        t = np.array(task, copy=True)
        t[i0:i0 + 2] += d * _direction(rng)
        if np.any(t[i0:i0 + 2] < lo) or np.any(t[i0:i0 + 2] > hi):
            continue
        try:
            validate_obstacles(obstacles, t, cfg)
        except ObstacleError:
            continue
        return t
    return None


def moved_obstacle(task, obstacles, j: int, d: float, rng, cfg) -> np.ndarray | None:
    """``obstacles`` with row ``j`` moved ``d`` in a random direction (redrawn while it holds a start or goal)."""
    from jaxho.obstacles import ObstacleError, validate_obstacles

    for _ in range(50):
        o = np.array(obstacles, copy=True)
        o[j, :2] += d * _direction(rng)
        try:
            validate_obstacles(o, task, cfg)
        except ObstacleError:
            continue
        return o
    return None


# ----------------------------------------------------------------------------------------------- the study
def _solved(sol) -> dict:
    plan = ({"uav_xyz": np.round(sol.x_uav[:, :3], 4).tolist(), "ugv_xy": np.round(sol.x_ugv[:, :2], 4).tolist(),
             "dt": np.round(sol.dt, 5).tolist()} if sol.success else None)  # the optimum's paths (0.1 mm), for later study
    return {"plan": plan, "success": bool(sol.success), "status": sol.status, "iterations": int(sol.iterations),
            "time": float(sol.solve_time), "source": sol.init_source, "handover_index": int(sol.handover_index),
            "mission_time": float(sol.mission_time) if sol.success else float("nan"),
            "cost": float(sol.cost["total"]) if sol.success else float("nan")}


def _shift(base, other, obstacles_base, obstacles_other) -> dict:
    from jaxho.states import position_rmse

    sb, so = sides(base, obstacles_base), sides(other, obstacles_other)
    pairs = [(r, j) for r in ROBOTS for j in range(len(obstacles_base))]
    changed = [(r, j) for r, j in pairs if abs(sb[r]["winding"][j] - so[r]["winding"][j]) > np.pi]
    a, b = ({rj: s[rj[0]]["side"][rj[1]] for rj in pairs} for s in (sb, so))
    crossed = [(r, j) for r, j in pairs if a[r, j] and b[r, j] and a[r, j] != b[r, j]]
    return {"uav_rmse": float(position_rmse(other.x_uav, base.x_uav, "uav")),
            "ugv_rmse": float(position_rmse(other.x_ugv, base.x_ugv, "ugv")),
            "uav_max": float(np.max(np.linalg.norm(other.x_uav[:, :3] - base.x_uav[:, :3], axis=1))),
            "uav_path": path_distance(base.x_uav[:, :3], other.x_uav[:, :3]),
            "handover_node_change": abs(int(other.handover_index) - int(base.handover_index)),
            "mission_time_change": float(other.mission_time - base.mission_time),
            "side_change": bool(changed), "side_changes": [[r, j] for r, j in changed],
            "cross_change": bool(crossed), "cross_changes": [[r, j] for r, j in crossed],
            "sides_base": sb, "sides_other": so}


def run_variant(name: str, cfg, scenes, args) -> list[dict]:
    from jaxho.planner import HandoverPlanner

    planner = HandoverPlanner(cfg)
    rows = []
    for i, (task, obs) in enumerate(scenes):
        base = planner.solve(task, obstacles=obs)
        row = {"scene": i, "obstacles": len(obs), "moving": int(np.sum(np.hypot(obs[:, 3], obs[:, 4]) > 0)),
               "base": _solved(base)}
        if base.success:
            rng_u = np.random.default_rng([args.seed, i, 34, 0])  # the same draws on every formulation
            t_u = moved_ugv_start(task, obs, args.move, rng_u, cfg)
            if t_u is not None:
                s = planner.solve(t_u, obstacles=obs)
                row["ugv_start"] = _solved(s)
                if s.success:
                    row["ugv_start"].update(_shift(base, s, obs, obs))
            j = nearest_obstacle(base, obs)
            o_j = moved_obstacle(task, obs, j, args.move, np.random.default_rng([args.seed, i, 34, 1]), cfg)
            if o_j is not None:
                s = planner.solve(task, obstacles=o_j)
                row["obstacle"] = {"moved": j, **_solved(s)}
                if s.success:
                    row["obstacle"].update(_shift(base, s, obs, o_j))
        rows.append(row)
        msg = " | ".join(f"{k} {row[k]['status'][:9]} {row[k]['iterations']} it" + (
            f" {100 * row[k]['uav_rmse']:.1f} cm{' SIDE' if row[k]['side_change'] else ''}" if "uav_rmse" in row[k] else "")
            for k in ("base", "ugv_start", "obstacle") if k in row)
        print(f"{name} scene {i} ({len(obs)} obstacles): {msg}", flush=True)
    return rows


def _q(vals, q) -> float:
    return float(np.percentile(vals, q)) if len(vals) else float("nan")


def summarise(name: str, rows: list[dict]) -> tuple[list, list[list]]:
    base = [r["base"] for r in rows]
    cold = [name, len(rows), f"{100 * np.mean([b['success'] for b in base]):.0f} %",
            sum("elastic" in b["source"] for b in base), float(np.mean([b["iterations"] for b in base])),
            float(np.median([b["iterations"] for b in base])), float(np.mean([b["time"] for b in base]))]
    out = []
    for kind, label in (("ugv_start", "UGV start"), ("obstacle", "nearest obstacle")):
        tried = [r[kind] for r in rows if kind in r]
        ok = [p for p in tried if "uav_rmse" in p]
        cm = {k: 100 * np.array([p[k] for p in ok]) for k in ("uav_rmse", "uav_max", "uav_path", "ugv_rmse")}
        sc = np.array([p["side_change"] for p in ok], bool)
        cx = np.array([p["cross_change"] for p in ok], bool)
        u = cm["uav_rmse"]
        share = float(u[sc].sum() / u.sum()) if len(u) and u.sum() > 0 else float("nan")
        out.append([name, label, f"{len(ok)}/{len(tried)}",
                    f"{_q(u, 50):.1f} / {_q(u, 90):.1f}", f"{_q(cm['uav_max'], 50):.1f} / {_q(cm['uav_max'], 90):.1f}",
                    f"{_q(cm['uav_path'], 50):.1f} / {_q(cm['uav_path'], 90):.1f}",
                    f"{_q(cm['ugv_rmse'], 50):.1f} / {_q(cm['ugv_rmse'], 90):.1f}",
                    f"{float(np.median([p['handover_node_change'] for p in ok])) if ok else float('nan'):.0f}",
                    f"{100 * sc.mean():.0f} % ({sc.sum()})" if len(ok) else "-",
                    f"{100 * cx.mean():.0f} % ({cx.sum()})" if len(ok) else "-",
                    f"{_q(u[sc], 50):.1f}" if sc.any() else "-", f"{_q(u[~sc], 50):.1f}" if (~sc).any() else "-",
                    f"{_q(u[~sc], 90):.1f}" if (~sc).any() else "-",
                    f"{100 * share:.0f} %" if np.isfinite(share) else "-"])
    return cold, out


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--n", type=int, default=30)
    ap.add_argument("--seed", type=int, default=None, help="scene stream (default: [benchmark] scene_seed, 2028)")
    ap.add_argument("--variants", nargs="*", default=None, choices=list(VARIANTS),
                    help="formulations (default: both, or none where --config is given)")
    ap.add_argument("--config", nargs="+", default=[], help="further config files, one variant each (named by the file)")
    ap.add_argument("--move", type=float, default=0.05, help="m: the move of the UGV's start and of the obstacle")
    ap.add_argument("--name", default="scene_scatter")
    args = ap.parse_args()

    import jaxho

    base_cfg = jaxho.load_config()
    args.seed = base_cfg.benchmark.scene_seed if args.seed is None else args.seed
    variants = list(VARIANTS) if args.variants is None and not args.config else list(args.variants or [])
    configs = {v: jaxho.load_config(VARIANTS[v]) for v in variants}
    configs.update({Path(c).stem: jaxho.load_config(c) for c in args.config})

    t0 = time.time()
    scene_planner = jaxho.HandoverPlanner(base_cfg)  # sample_scene's obstacle-free solve: the default config's
    scenes = [jaxho.sample_scene(args.seed, i, base_cfg, scene_planner) for i in range(args.n)]
    del scene_planner
    results = {name: run_variant(name, cfg, scenes, args) for name, cfg in configs.items()}
    cold_rows, shift_rows = [], []
    for name, rows in results.items():
        c, s = summarise(name, rows)
        cold_rows.append(c)
        shift_rows += s

    codegen = os.environ.get("JAXHO_CODEGEN", "")
    cmd = (f"python benchmarks/studies/scene_scatter.py --n {args.n} --seed {args.seed} --move {args.move}"
           + (f" --variants {' '.join(variants)}" if variants else "")
           + (f" --config {' '.join(args.config)}" if args.config else "") + f" --name {args.name}")
    cm = f"{100 * args.move:.0f} cm"
    md = ["# Scatter of scene optima on both formulations (issue 34)\n",
          f"{args.n} scenes of seed {args.seed} (`jaxho.sample_scene` of the default config: the same scenes for every "
          f"formulation), every solve cold (`HandoverPlanner(cfg).solve(task, obstacles=obs)`, elastic retry as a user "
          f"gets it), one thread; {machine()}; JAXHO_CODEGEN={codegen or 'unset'}. Command: `{cmd}` "
          f"({time.time() - t0:.0f} s).\n",
          "## Cold solves of the scenes\n",
          markdown_table(["formulation", "scenes", "cold success", "of which elastic retry", "mean iterations",
                          "median iterations", "mean IPOPT time [s]"], cold_rows), "",
          f"## A {cm} change of the scene\n",
          "Shift of the cold optimum (perturbed against base, both successful), medians / p90 in cm. Node-wise: "
          "position RMSE over the nodes (UAV 3-D, UGV 2-D); max: the largest node's UAV position error; path: the "
          "UAV's time-free path distance (RMS distance of each plan's nodes to the other's polyline). Side change: some "
          "(robot, obstacle) pair passes the obstacle's centre on the other side, each robot's x-y path taken in the "
          "obstacle's moving frame at the plan's own node times. Winding (the test the with/without columns and the "
          "share use): the signed angle the path sweeps around the centre differs by more than pi between the two "
          "optima. Cross product: the sign of cross(relative motion, centre - robot) at the node of closest approach "
          "differs (interior closest approaches only; it also flips where the closest approach jumps between two "
          "passes or the obstacle is far off the path). Share: the part of the summed node-wise UAV shift that the "
          "side-changing perturbations carry.\n",
          markdown_table(["formulation", f"{cm} move of", "solved", "UAV node-wise RMSE", "UAV max over nodes",
                          "UAV path (time-free)", "UGV node-wise RMSE", "handover node change (median)",
                          "side change (winding)", "side change (closest-approach cross product)",
                          "UAV RMSE, side change (median)", "UAV RMSE, same side (median)",
                          "same side (p90)", "share of shift from side changes"], shift_rows)]
    write(args.name, "\n".join(md), {"seed": args.seed, "n": args.n, "move": args.move, "codegen": codegen,
                                     "configs": {k: c.source for k, c in configs.items()},
                                     "scenes": [{"task": t.tolist(), "obstacles": o.tolist()} for t, o in scenes],
                                     "runs": results})


if __name__ == "__main__":
    main()
