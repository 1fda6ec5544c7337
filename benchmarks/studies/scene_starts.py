"""What a warm start among obstacles can gain on the default formulation, and what limits a learned one (issue 43).

    python benchmarks/studies/scene_starts.py --part ceiling --n 12      # the optimum's own start under each preset
    python benchmarks/studies/scene_starts.py --part bent --n 20         # the obstacle-free model bent into its corridor
    python benchmarks/studies/scene_starts.py --part curve --data STORE  # a residual MLP's learning curve (path frame)

``ceiling``: scenes of seed 2029 solved cold (the corridor start), then again from their own optimum, primal under the
presets mu3 ... mu5 and replan, and with the optimum's own multipliers under dual3/5/7: the most a start can gain.
``bent``: the obstacle-free default model's prediction bent into the corridor nearest to it (corridor.bend), against the
prediction only pushed out node by node (corridor.warm = false), under the cold and mu2/mu3 options.
``curve``: a residual network in the frame of the empty world's predicted path: inputs the predicted legs' durations and,
per obstacle, for each robot, the time of closest approach, the obstacle's centre in the leg's frame, the clearance left,
its velocity in that frame and the corridor's winding; targets the stored optimum minus the prediction, in the legs'
frames. An MLP (2 x 256, AdamW) trained on growing parts of a scene store's scenes, validated on a fixed 15 %: the
median position RMSE of the prediction plus the residual. One process, one thread; interleaved scene by scene.
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))
from _common import machine, markdown_table, single_thread, write  # noqa: E402

single_thread()

import numpy as np  # noqa: E402


def ceiling(n: int, seed: int) -> tuple[str, dict]:
    from jaxho.config import load_config
    from jaxho.planner import HandoverPlanner
    from jaxho.scenes import sample_scene

    cfg = load_config()
    pl = HandoverPlanner(cfg)
    primal, dual = ["mu3", "mu4", "mu5", "replan"], ["dual3", "dual5", "dual7"]
    rows = []
    for i in range(n):
        task, obs = sample_scene(seed, i, cfg, pl)
        cold = pl.solve(task, obstacles=obs)
        if not cold.success:
            continue
        row = {"scene": i, "cold": (cold.iterations, cold.total_time)}
        for p in primal + dual:
            w = pl.solve(task, init=cold.as_guess(with_duals=p in dual), obstacles=obs, preset=p, fallback=False)
            row[p] = (w.iterations if w.success else np.nan, w.total_time)
        rows.append(row)
        print(i, {k: v[0] for k, v in row.items() if k != "scene"}, flush=True)
    table = []
    c_it, c_t = np.mean([r["cold"][0] for r in rows]), np.mean([r["cold"][1] for r in rows])
    table.append(["cold (corridor start)", "cold", c_it, c_t, 1.0])
    for p in primal + dual:
        it, t = np.nanmean([r[p][0] for r in rows]), np.mean([r[p][1] for r in rows])
        table.append(["the optimum" + (" + its multipliers" if p in dual else ""), p, it, t, c_t / t])
    md = (f"# The most a start can gain among obstacles\n\n{len(rows)} scenes of seed {seed} solved cold, then from their own "
          f"optimum; {machine()}, one thread.\n\n"
          + markdown_table(["start", "preset", "mean iterations", "mean time [s]", "speedup (ratio of means)"], table))
    return md, {"rows": rows}


def bent(n: int, seed: int) -> tuple[str, dict]:
    from jaxho.config import load_config
    from jaxho.planner import HandoverPlanner
    from jaxho.scenes import sample_scene
    from jaxho.surrogate import Surrogate

    cfg = load_config()
    planners = {"bent into its corridor": HandoverPlanner(cfg),
                "pushed out node by node": HandoverPlanner(cfg.replace(corridor={"warm": False}))}
    free = Surrogate.load("default")
    presets = ["cold", "mu2", "mu3"]
    cold, res = [], {(k, p): [] for k in planners for p in presets}
    for i in range(n):
        pl = planners["bent into its corridor"]
        task, obs = sample_scene(seed, i, cfg, pl)
        c = pl.solve(task, obstacles=obs)
        cold.append((c.iterations, c.total_time, c.success))
        for k, planner in planners.items():
            for p in presets:
                w = planner.solve(task, init=free, obstacles=obs, preset=p)
                res[(k, p)].append((w.iterations, w.total_time, w.success, w.init_time))
        print(i, c.iterations, {f"{k[:4]} {p}": res[(k, p)][-1][0] for k in planners for p in presets}, flush=True)
    c = np.array(cold, dtype=float)
    table = [["cold (corridor start)", "cold", f"{int(c[:, 2].sum())}/{n}", c[:, 0].mean(), c[:, 1].mean(), 1.0, "-"]]
    for (k, p), v in res.items():
        a = np.array(v, dtype=float)
        table.append([f"obstacle-free model, {k}", p, f"{int(a[:, 2].sum())}/{n}", a[:, 0].mean(), a[:, 1].mean(),
                      c[:, 1].sum() / a[:, 1].sum(), 1e3 * a[:, 3].mean()])
    md = (f"# The obstacle-free model's start among obstacles: bent into its corridor or pushed out\n\n{n} scenes of seed "
          f"{seed}, interleaved; times include inference and the start; {machine()}, one thread.\n\n"
          + markdown_table(["start", "options", "success", "mean iterations", "mean time [s]", "speedup",
                            "start's time [ms]"], table))
    return md, {"cold": cold, "warm": {f"{k} | {p}": v for (k, p), v in res.items()}}


def _frames(p: np.ndarray, N1: int, N: int) -> np.ndarray:
    """Per node, the rotation into its leg's frame (x: from the leg's first point to its last)."""
    R = np.zeros((N + 1, 2, 2))
    for a, b in ((0, N1), (N1, N)):
        d = p[b] - p[a]
        L = np.linalg.norm(d)
        e = d / L if L > 1e-6 else np.array([1.0, 0.0])
        R[a:b + 1] = np.array([e, [-e[1], e[0]]])
    return R


def _step(net, opt):
    import jax
    import jax.numpy as jnp
    import optax

    @jax.jit
    def step(p, s, x, y):
        loss, g = jax.value_and_grad(lambda p: jnp.mean((net(p, x) - y) ** 2))(p)
        u, s = opt.update(g, s, p)
        return optax.apply_updates(p, u), s, loss

    return step


def curve(data: list[str], fractions: list[float], steps: int) -> tuple[str, dict]:
    import jax
    import jax.numpy as jnp
    import optax

    from jaxho.config import load_config
    from jaxho.corridor import windings
    from jaxho.data import load
    from jaxho.formulation import formulation
    from jaxho.surrogate import Surrogate

    cfg = load_config()
    f = formulation(cfg)
    N1, N = f.legs
    ds = load(data if len(data) > 1 else data[0])
    free = Surrogate.load("default")
    pr = free.predict(ds.tasks, fuse=dict(cfg.inference.fuse))
    X, Y = [], []
    for i in range(len(ds.tasks)):
        ob = ds.obstacles[i]
        ob = ob[ob[:, 2] > 0]
        if not len(ob):
            continue
        xa, xg, dt = pr.x_uav[i], pr.x_ugv[i], f.project_steps(pr.dt[i])
        t = np.r_[0.0, np.cumsum(dt)]
        W = windings(ds.tasks[i], ob, cfg)
        slots = []
        for j, (x, y, r, vx, vy) in enumerate(ob):
            row = [r, 1.0]
            for k, (p, rad) in enumerate(((xa[:, :2], cfg.obstacles.uav_radius), (xg[:, :2], cfg.obstacles.ugv_radius))):
                q = p - (np.array([x, y]) + t[:, None] * np.array([vx, vy]))
                d = np.linalg.norm(q, axis=1)
                kk = int(np.argmin(d))
                R = _frames(p, N1, N)[kk]
                ql, vl = R @ (-q[kk]), R @ np.array([vx, vy])
                row += [t[kk] / t[-1], ql[0], ql[1], d[kk] - r - rad, vl[0], vl[1], W[j, k]]
            slots.append(row)
        slots.sort(key=lambda s: s[2])
        slots += [[0.0] * 16] * (cfg.obstacles.max - len(slots))
        X.append(np.r_[dt[:N1].sum(), dt[N1:].sum(), np.ravel(slots)])
        y = [np.einsum("kij,kj->ki", _frames(p, N1, N), q - p).ravel()
             for p, q in ((xa[:, :2], ds.x_uav[i][:, :2]), (xg[:, :2], ds.x_ugv[i][:, :2]))]
        Y.append(np.concatenate(y + [[ds.dt[i][:N1].sum() - dt[:N1].sum(), ds.dt[i][N1:].sum() - dt[N1:].sum()]]))
    X, Y = np.array(X), np.array(Y)
    n = len(X)
    rng = np.random.default_rng(0)
    idx = rng.permutation(n)
    va = idx[int(0.85 * n):]
    K = 2 * (N + 1)

    def rmse(Yr):
        a, g = Yr[:, :K].reshape(-1, N + 1, 2), Yr[:, K:2 * K].reshape(-1, N + 1, 2)
        return np.median(np.sqrt((a ** 2).sum(-1).mean(-1))), np.median(np.sqrt((g ** 2).sum(-1).mean(-1)))

    base = rmse(Y[va])
    table = [["the obstacle-free model's prediction", 0, f"{base[0]:.3f}", f"{base[1]:.3f}", "-", "-"]]
    out = {"n": n, "baseline": base, "curve": []}
    for fr in fractions:
        tr = idx[:int(fr * n)]
        mx, sx, my, sy = X[tr].mean(0), X[tr].std(0) + 1e-3, Y[tr].mean(0), Y[tr].std(0) + 1e-3
        Xs, Ys = (X - mx) / sx, (Y - my) / sy
        dims = [X.shape[1], 256, 256, Y.shape[1]]
        keys = jax.random.split(jax.random.PRNGKey(0), 3)
        params = [(jax.random.normal(k, (a, b)) * np.sqrt(1 / a), jnp.zeros(b)) for k, a, b in zip(keys, dims[:-1], dims[1:])]

        def net(p, x):
            for W_, b_ in p[:-1]:
                x = jax.nn.gelu(x @ W_ + b_)
            return x @ p[-1][0] + p[-1][1]

        opt = optax.adamw(optax.cosine_decay_schedule(1e-3, steps), weight_decay=1e-2)
        state = opt.init(params)

        step = _step(net, opt)

        for _ in range(steps):
            b = rng.choice(tr, 64)
            params, state, _ = step(params, state, Xs[b], Ys[b])
        val = rmse(Y[va] - (np.asarray(net(params, Xs[va])) * sy + my))
        fit = rmse(Y[tr] - (np.asarray(net(params, Xs[tr])) * sy + my))
        table.append(["prediction + residual MLP", len(tr), f"{val[0]:.3f}", f"{val[1]:.3f}", f"{fit[0]:.3f}", f"{fit[1]:.3f}"])
        out["curve"].append({"train": len(tr), "val": val, "fit": fit})
        print(table[-1], flush=True)
    md = (f"# A residual model in the empty world's path frame: its learning curve\n\n{n} scenes with obstacles of "
          f"{' + '.join(data)}, validated on the same {len(va)} (15 %); median position RMSE against the stored optimum [m].\n\n"
          + markdown_table(["model", "training scenes", "val UAV", "val UGV", "train UAV", "train UGV"], table))
    return md, out


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--part", choices=["ceiling", "bent", "curve"], required=True)
    ap.add_argument("--n", type=int, default=12)
    ap.add_argument("--seed", type=int, default=2029)
    ap.add_argument("--data", nargs="+")
    ap.add_argument("--fractions", type=float, nargs="+", default=[0.1, 0.2, 0.4, 0.85])
    ap.add_argument("--steps", type=int, default=2000)
    ap.add_argument("--name", default=None)
    args = ap.parse_args()
    t0 = time.perf_counter()
    if args.part == "ceiling":
        md, data = ceiling(args.n, args.seed)
    elif args.part == "bent":
        md, data = bent(args.n, args.seed)
    else:
        if not args.data:
            ap.error("--part curve needs --data (a scene store)")
        md, data = curve(args.data, args.fractions, args.steps)
    md += f"\n\n({time.perf_counter() - t0:.0f} s)"
    write(args.name or f"formulation/scene_starts_{args.part}", md, {**data, "machine": machine()})


if __name__ == "__main__":
    main()
