"""Issue 17's line "with obstacles=None results are unchanged": cold solves of Table 1's tasks by this
checkout and by the last commit before obstacles existed, side by side on one machine, task by task.

    python benchmarks/studies/obstacle_free_unchanged.py [--n 100] [--before 685bc5c]

One thread each. The earlier commit's ``jaxho/`` and ``configs/`` are extracted with ``git archive`` into a
temporary directory and run in a subprocess with the same interpreter, so both see the same IPOPT build:
iteration counts are deterministic for one build, so any difference is the feature's. The counts
recorded in benchmarks/results/table1.json (another day's build) are listed beside them.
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
from _common import RESULTS, ROOT, machine, markdown_table, single_thread, write  # noqa: E402

single_thread()

import casadi  # noqa: E402
import numpy as np  # noqa: E402
from tqdm import tqdm  # noqa: E402

import jaxho  # noqa: E402

SOLVE = """
import json, sys
import jaxho
cfg = jaxho.load_config()
planner = jaxho.HandoverPlanner(cfg)
out = []
for t in jaxho.sample_tasks(int(sys.argv[1]), int(sys.argv[2]), cfg):
    s = planner.solve(t)
    out.append({"iterations": s.iterations, "success": s.success, "cost": s.cost["total"]})
print(json.dumps(out))
"""


def before_feature(commit: str, n: int, seed: int) -> list[dict]:
    with tempfile.TemporaryDirectory() as tmp:
        archive = subprocess.run(["git", "-C", str(ROOT), "archive", commit, "jaxho", "configs", "models"],
                                 check=True, capture_output=True).stdout
        subprocess.run(["tar", "-x", "-C", tmp], input=archive, check=True)
        run = subprocess.run([sys.executable, "-c", SOLVE, str(n), str(seed)], cwd=tmp, env={"PYTHONPATH": tmp,
                             "OMP_NUM_THREADS": "1", "PATH": "/usr/bin:/bin"}, capture_output=True, text=True, check=True)
        return json.loads(run.stdout.strip().splitlines()[-1])


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--n", type=int, default=100)
    ap.add_argument("--before", default="685bc5c", help="a commit before obstacles existed (48c0e1c added them)")
    args = ap.parse_args()
    recorded = json.loads((RESULTS / "table1.json").read_text())
    seed = recorded["seed"]
    cfg = jaxho.load_config()
    tasks = jaxho.sample_tasks(args.n, seed, cfg)
    planner = jaxho.HandoverPlanner(cfg)
    now = []
    for t in tqdm(tasks, desc="obstacle-free cold solves, this checkout", unit="task"):
        s = planner.solve(t, obstacles=None)
        now.append({"iterations": s.iterations, "success": s.success, "cost": s.cost["total"]})
    old = before_feature(args.before, args.n, seed)
    same = [a["iterations"] == b["iterations"] and a["success"] == b["success"] for a, b in zip(now, old)]
    dc = max(abs(a["cost"] - b["cost"]) / abs(b["cost"]) for a, b in zip(now, old) if a["success"] and b["success"])
    rec = [r["iterations"] for r in recorded["cold_runs"][:args.n]]
    differ = [(i, b["iterations"], a["iterations"]) for i, (a, b) in enumerate(zip(now, old)) if a["iterations"] != b["iterations"]]
    table = [["tasks with the same iterations and outcome", f"{100 * np.mean(same):.0f} %"],
             ["mean iterations, this checkout / before", f"{np.mean([r['iterations'] for r in now]):.2f} / "
              f"{np.mean([r['iterations'] for r in old]):.2f}"],
             ["largest relative cost difference", f"{dc:.1e}"],
             ["same iterations as table1.json (another day's build)", f"{100 * np.mean([a['iterations'] == r for a, r in zip(now, rec)]):.0f} %"]]
    md = [f"# obstacles=None: the obstacle-free NLP unchanged\n\nThe first {args.n} tasks of seed {seed} solved cold by "
          f"this checkout and by commit {args.before} (before obstacles), side by side; CasADi {casadi.__version__}; "
          f"{machine()}.\n", markdown_table(["", "value"], table), "",
          f"- tasks that differ: {differ or 'none'}"]
    write("obstacle_free_unchanged", "\n".join(md), {"before": args.before, "now": now, "old": old, "recorded": rec})


if __name__ == "__main__":
    main()
