"""Issue 33 item 3's check: ``simulate`` split into pieces flies the same flights, bit for bit, in the idealised
mode (``latency="none"``) as the code before the split.

    python benchmarks/studies/idealised_unchanged.py [--before d102eee] [--name idealised_unchanged]

The earlier commit's ``jaxho/``, ``configs/`` and ``models/`` are extracted with ``git archive`` into a temporary
directory and flown in a subprocess with the same interpreter (one thread), so both see the same IPOPT build:
its iterates are deterministic for one build, so any difference in a flight is the refactor's. Three flights: the
tests' calm obstacle-free mission cut at 1 s, a scene with its obstacles and a scene's task in an empty world,
both with the default disturbances. Compared: every sample time and state of the flight, every replan's time,
source, status and iterations, every plan's node times.
"""

from __future__ import annotations

import argparse
import json
import subprocess
import sys
import sys as _sys
import tempfile
from pathlib import Path as _Path

_sys.path.insert(0, str(_Path(__file__).resolve().parents[1]))  # a study: benchmarks/_common.py is one folder up
from _common import ROOT, machine, markdown_table, single_thread, write  # noqa: E402

single_thread()

FLY = r"""
import inspect, json, sys
import numpy as np
import jaxho
from jaxho.closed_loop import replan_planner, simulate
cfg = jaxho.load_config()
planner, scenes = replan_planner(cfg), jaxho.HandoverPlanner(cfg)
sur = jaxho.Surrogate.load()
extra = {"latency": "none"} if "latency" in inspect.signature(simulate).parameters else {}
calm = {"wind_std": [0.0, 0.0, 0.0], "ugv_force_noise": 0.0, "obstacle_change_rate": 0.0}
flights = {}
task = jaxho.sample_tasks(3, seed=12345, cfg=cfg)[0]
flights["calm"] = simulate(task, planner=planner, surrogate=sur, max_time=1.0, cfg=cfg, **calm, **extra)
task, obs = jaxho.sample_scene(2029, 0, cfg, scenes)
flights["scene 0"] = simulate(task, obs, seed=0, planner=planner, surrogate=sur, cfg=cfg, **extra)
task, _ = jaxho.sample_scene(2029, 1, cfg, scenes)
flights["empty 1"] = simulate(task, None, seed=1, planner=planner, surrogate=sur, cfg=cfg, **extra)
out = {}
for name, r in flights.items():
    out[name] = {"t": r.t.tolist(), "x_uav": r.x_uav.tolist(), "x_ugv": r.x_ugv.tolist(), "success": r.success,
                 "replans": [[p.t, p.source, p.status, p.iterations, p.handed_over, p.note] for p in r.replans],
                 "plans": [p.times.tolist() for p in r.plans]}
print(json.dumps(out))
"""


def fly(root: str | None) -> dict:
    env = None
    if root is not None:
        import os

        env = {**os.environ, "PYTHONPATH": root, "PYTHONDONTWRITEBYTECODE": "1"}
    run = subprocess.run([sys.executable, "-c", FLY], capture_output=True, text=True, env=env, cwd=root or str(ROOT))
    if run.returncode:
        raise SystemExit(run.stderr[-3000:])
    return json.loads(run.stdout.strip().splitlines()[-1])


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--before", default="d102eee", help="the commit before the split")
    ap.add_argument("--before-json", default=None, help="the earlier commit's flights, recorded by --record")
    ap.add_argument("--record", default=None, help="fly the earlier commit only and write its flights here")
    ap.add_argument("--name", default="idealised_unchanged")
    args = ap.parse_args()
    if args.before_json:
        before = json.loads(open(args.before_json).read())
    else:
        with tempfile.TemporaryDirectory() as tmp:
            archive = subprocess.run(["git", "-C", str(ROOT), "archive", args.before, "jaxho", "configs", "models"],
                                     check=True, capture_output=True).stdout
            subprocess.run(["tar", "-x", "-C", tmp], input=archive, check=True)
            before = fly(tmp)
    if args.record:
        open(args.record, "w").write(json.dumps(before))
        return
    now = fly(None)
    rows, same_all = [], True
    for name in before:
        b, n = before[name], now[name]
        same = {k: b[k] == n[k] for k in ("t", "x_uav", "x_ugv", "replans", "plans", "success")}
        same_all &= all(same.values())
        rows.append([name, len(b["t"]), len(b["replans"]), len(b["plans"]), b["success"],
                     "yes" if all(same.values()) else "NO: " + ", ".join(k for k, v in same.items() if not v)])
    md = (f"# The idealised mode before ({args.before}) and after the split of `simulate`\n\n"
          + markdown_table(["flight", "samples", "replans", "plans", "success", "identical"], rows)
          + f"\n\nMachine: {machine()}, one thread.")
    write(args.name, md, {"before": args.before, "identical": same_all, "rows": rows})
    if not same_all:
        raise SystemExit(1)


if __name__ == "__main__":
    main()
