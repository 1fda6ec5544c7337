"""Warm starts of several surrogates side by side: the same tasks, the same planner, paired.

    python benchmarks/studies/compare_models.py [VARIANT ...] [--n 50] [--ood]

A variant is ``MODEL[:IMAGES[:FUSE]]``: ``MODEL`` a model directory or ``default`` (the shipped one),
``IMAGES`` one of ``configured`` (``[inference] reflections``, the default), ``both`` (both
networks with their mirror images) or ``none`` (both networks alone), ``FUSE`` ``configured``
(``[inference] fuse``, the default) or ``off`` (the networks' positions unfused). Each variant's prediction
warm-starts IPOPT with the default warm preset and no cold fallback, on the first ``n`` tasks of the
Table 1 stream (``--ood``: the out-of-distribution stream). Iteration counts are deterministic, so a
difference between two variants on the same tasks is the variants', not the machine's; the table
gives each variant's mean and median iterations, success, and the mean paired difference against
the first variant with its standard error. Solve times are measured in one process, side by side.
"""

from __future__ import annotations

import argparse
import sys as _sys
import time
from pathlib import Path as _Path

_sys.path.insert(0, str(_Path(__file__).resolve().parents[1]))  # a study: benchmarks/_common.py is one folder up
from _common import machine, markdown_table, single_thread, write  # noqa: E402

single_thread()

import numpy as np  # noqa: E402

from jaxho import HandoverPlanner  # noqa: E402
from jaxho.benchmark import paired_difference  # noqa: E402
from jaxho.config import load_config, per_robot_reflections  # noqa: E402
from jaxho.surrogate import Surrogate  # noqa: E402
from jaxho.tasks import sample_ood_tasks, sample_tasks  # noqa: E402

IMAGES = {"configured": None, "both": ["x", "y"], "none": []}
FUSE = {"configured": None, "off": 0.0}


def parse_variant(text: str) -> tuple[str, str, str]:
    model, images, fuse, *rest = text.split(":") + ["", ""]
    images, fuse = images or "configured", fuse or "configured"
    if images not in IMAGES or fuse not in FUSE or any(rest):
        raise SystemExit(f"variant {text!r}: MODEL[:IMAGES[:FUSE]] with IMAGES one of {sorted(IMAGES)}, "
                         f"FUSE one of {sorted(FUSE)}")
    return model, images, fuse


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("variants", nargs="*", default=["default", "default:both"], help="MODEL[:configured|both|none[:configured|off]]")
    ap.add_argument("--n", type=int, default=50)
    ap.add_argument("--ood", action="store_true", help="the out-of-distribution task stream")
    ap.add_argument("--name", default=None, help="results file name (default compare_models[_ood])")
    args = ap.parse_args()
    cfg = load_config()
    b = cfg.benchmark
    tasks = sample_ood_tasks(args.n, b.ood_seed, cfg) if args.ood else sample_tasks(args.n, b.seed, cfg)
    planner = HandoverPlanner(cfg)
    planner.solve(tasks[0])  # builds and loads the solver once, outside the timed solves
    surrogates: dict[str, Surrogate] = {}
    rows, results = [], {}
    for text in args.variants:
        model, images, fuse = parse_variant(text)
        if model not in surrogates:
            surrogates[model] = Surrogate.load(None if model == "default" else model)
        sur = surrogates[model]
        refl = IMAGES[images]
        pred = sur.predict(tasks, reflections=refl, fuse=FUSE[fuse])
        its, secs, ok = [], [], []
        for i in range(len(tasks)):
            t0 = time.perf_counter()
            sol = planner.solve(tasks[i], init=pred[i], fallback=False)
            secs.append(time.perf_counter() - t0)
            its.append(sol.iterations)
            ok.append(sol.success)
        its = np.array(its, dtype=float)
        used = sur.cfg.inference.reflections if refl is None else per_robot_reflections(refl)
        results[text] = {"iterations": its.tolist(), "success": [bool(s) for s in ok], "solve_s": secs,
                         "reflections": {r: list(a) for r, a in used},
                         "fuse": dict(sur.cfg.inference.fuse) if FUSE[fuse] is None else FUSE[fuse]}
        print(f"{text}: mean {its.mean():.1f} iterations, {np.mean(ok):.0%} success", flush=True)
    first = next(iter(results.values()))
    base = np.array(first["iterations"])
    for text, r in results.items():
        its = np.array(r["iterations"])
        d = paired_difference(its, base)
        paired = [f"{d['mean']:+.1f} ± {d['se']:.1f}", d["fewer"], d["more"]] if r is not first else ["—"] * 3
        rows.append([text, float(its.mean()), float(np.median(its)), f"{100 * np.mean(r['success']):.0f} %",
                     float(np.mean(r["solve_s"])), *paired])
    stream = "out-of-distribution" if args.ood else "Table 1"
    md = [f"# Warm starts of surrogates side by side\n\nfirst {args.n} tasks of the {stream} stream; default warm "
          f"preset ({cfg.warm.preset}), no cold fallback; {machine()}.\n",
          markdown_table(["variant", "mean iterations", "median", "success", "mean solve [s]",
                          f"paired difference vs {args.variants[0]} (± s.e.)", "fewer", "more"], rows)]
    write(args.name or ("compare_models_ood" if args.ood else "compare_models"), "\n".join(md),
          {"n": args.n, "ood": args.ood, "variants": results})


if __name__ == "__main__":
    main()
