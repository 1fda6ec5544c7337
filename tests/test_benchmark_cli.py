import json

import numpy as np
import pytest
from test_surrogate import _export_tiny

from jaxho import benchmark as bm
from jaxho.cli import main


def test_mean_ci_brackets_the_mean():
    x = np.random.default_rng(0).normal(10, 2, 200)
    m, lo, hi = bm.mean_ci(x)
    assert lo < m < hi and m == x.mean() and hi - lo < 1.0


def test_the_shared_statistics():
    rng = np.random.default_rng(1)
    a, b = rng.uniform(1, 2, 9), rng.uniform(1, 2, 9)
    assert bm.ratio_of_means(a, b) == a.mean() / b.mean() and bm.median_of_ratios(a, b) == np.median(a / b)
    np.testing.assert_array_equal(bm.relative_change(a, b), (a - b) / b)
    d = bm.paired_difference(a, b)
    assert d["mean"] == (a - b).mean() and d["se"] == (a - b).std(ddof=1) / 3.0
    assert d["fewer"] + d["more"] == 9 and d["fewer"] == int(np.sum(a < b))
    runs = [[bm.Run(i, i != k, "", 10, 1.0, 0.0, 1.0, 1.0, 1.0, c, h, "") for i, (c, h) in enumerate(zip(costs, hs))]
            for k, costs, hs in ((0, [2.0, 4.0, 5.0], [1, 2, 3]), (2, [1.0, 5.0, 9.0], [1, 0, 3]))]
    assert bm.both_solved(*runs) == [1]
    assert bm.median_cost_change(*runs) == 0.25 and bm.same_handover(*runs) == 0.0


def _runs(solved: int, n: int, obstacles: int = 0) -> list:
    """``n`` made-up runs, the first ``solved`` of them solved: run ``i`` in ``10 + i`` iterations and ``1 + i`` s,
    its plan's largest one-step UAV error ``(i + 1)`` cm, its clearance ``0.1 (i + 1)`` m (with ``obstacles``)."""
    runs = []
    for i in range(n):
        r = bm.Run(i, i < solved, "Solve_Succeeded" if i < solved else "Infeasible_Problem_Detected", 10 + i, 1.0 + i,
                   0.0, 1.0, 1.0, 1.0, 3.0 + i, 5, "cold", 0.0 if i < solved else float("nan"))
        if i < solved:
            r.fidelity_uav = r.fidelity_ugv = r.open_loop_uav = r.open_loop_ugv = 0.01 * (i + 1)
            r.start_uav = r.start_ugv = 0.1 * (i + 1)
            r.clearance = 0.1 * (i + 1) if obstacles else float("nan")
        r.obstacles = obstacles
        runs.append(r)
    return runs


def _tables(cold, warm, **extra):
    """A benchmark's result of ``cold`` and ``warm`` runs, as :func:`jaxho.benchmark.run_benchmark` gives it (two sources)."""
    import warnings

    with warnings.catch_warnings():
        warnings.simplefilter("error")  # no numpy warning of an empty mean either
        T = bm.table(cold, warm)
    return {"n": len(cold), "seed": 0, "table": T, "sources": {"lstm": T, "other": T}, "presets": {"primal": "mu3"},
            "source_presets": {"lstm": "primal", "other": "primal"}, **extra}


def _no_nan(text):
    import re

    assert not re.search(r"\bnan\b", text.lower()), text


def test_the_tables_of_one_task_give_its_figures_alone_and_of_none_solved_a_dash():
    res = _tables(_runs(1, 1), _runs(0, 1))  # one task: cold solved it, warm did not
    text = bm.markdown(res)
    _no_nan(text)
    assert "median of per-task ratios" not in text  # of one task: the ratio of means itself
    assert "95 % CI of the mean iterations: cold -, warm -; of the mean time: cold -, warm -" in text
    assert "| average iterations | 10.00 | - |" in text and "| average kappa cost | 1.00 | - |" in text
    assert "median cost change warm vs cold: -; same handover index on - of the tasks" in text
    assert "cold 0.0e+00, warm -" in text and "median / max: cold 1.0 cm, warm -;" in text
    cold_row = next(ln for ln in text.splitlines() if ln.startswith("| cold | cold |"))
    assert "| 1.0 | 1.0 | 0.100 | 0.100 |" in cold_row, cold_row  # one run: its error and its distance, alone
    lstm = next(ln for ln in text.splitlines() if ln.startswith("| lstm |"))
    assert lstm == "| lstm | mu3 | 0 % | 0 | - | 1.000 | **1.00x** | 1.00x | - | - | - | - | - | - | - |", lstm
    many = bm.markdown(_tables(_runs(3, 3), _runs(2, 3)))
    _no_nan(many)
    assert "median of per-task ratios 1.00x" in many and "cold [10.0, 12.0]" in many and "median / max: cold 2.0 / 3.0 cm" in many


def test_the_scenes_table_with_no_warm_solve_gives_dashes_not_nan():
    cold, warm = _runs(1, 2, obstacles=2), _runs(0, 2, obstacles=2)
    res = _tables(cold, warm, indices=[0, 1], variants={"cold": cold, "lstm": warm, "other": warm})
    text = bm.scene_markdown(res)
    _no_nan(text)
    lstm = next(ln for ln in text.splitlines() if ln.startswith("| lstm |"))
    assert lstm.endswith("| - | - | - |"), lstm  # cost change, clearance, violation: no warm plan to take them of
    assert "| cold | cold | 50 % | - | 10.0 |" in text and "| +0.100 | 0.0e+00 |" in text


@pytest.mark.slow
def test_benchmark_and_demo_commands_write_their_outputs(tiny_cfg, tmp_path, capsys):
    _export_tiny(tmp_path / "m", tiny_cfg)
    out = tmp_path / "res"
    assert main(["benchmark", "--n", "2", "--seed", "5", "--model", str(tmp_path / "m"), "--out", str(out)]) == 0
    text = (out / "table1.md").read_text()
    assert "| average iterations |" in text and "230.01" in text and "speedup" in text
    data = json.loads((out / "table1.json").read_text())
    assert len(data["cold_runs"]) == 2 and len(data["warm_runs"]) == 2
    assert all(r["success"] for r in data["cold_runs"] + data["warm_runs"])  # warm falls back to cold if needed
    assert data["warm_runs"][0]["init_time"] > 0
    assert all(0 <= r["max_violation"] < 1e-6 for r in data["cold_runs"] + data["warm_runs"])  # solutions are feasible
    assert "worst RK2 defect" in text
    assert (out / "table1_iterations.png").stat().st_size > 10_000
    assert (out / "table1_mission.png").stat().st_size > 10_000
    written = next(ln for ln in capsys.readouterr().out.splitlines() if ln.startswith("written: "))
    assert sorted(written[len("written: "):].split(", ")) == sorted(str(p) for p in out.iterdir())  # every file, once
    fig = tmp_path / "demo.png"
    assert main(["demo", "--model", str(tmp_path / "m"), "--out", str(fig)]) == 0
    printed = capsys.readouterr().out
    assert "cold: Solve_Succeeded" in printed and "speedup:" in printed and fig.stat().st_size > 10_000


@pytest.mark.slow
def test_the_scenes_benchmark_writes_its_table_with_the_clearance(tmp_path, capsys):
    out = tmp_path / "res"
    # scene 0 of seed 16 has one obstacle; the shipped obstacle-free model stands in for the scenes model
    assert main(["benchmark", "--scenes", "--n", "1", "--seed", "16", "--model", "default", "--out", str(out), "--oracle"]) == 0
    text = (out / "table1_scenes.md").read_text()
    assert "| scenes model |" in text and "| obstacle-free model |" in text and "worst dense clearance" in text
    data = json.loads((out / "table1_scenes.json").read_text())
    runs = data["runs"]
    assert set(runs) == {"cold", "scenes model", "scenes model, cold options", "obstacle-free model", "oracle",
                         "oracle, cold options"}
    assert data["obstacles"][0] and len(data["obstacles"][0]) == runs["cold"][0]["obstacles"] == 1
    for label, rs in runs.items():
        assert rs[0]["success"] and rs[0]["clearance"] >= -0.01, label
    # the same model in both rows: the same start, the same solve
    assert runs["scenes model"][0]["iterations"] == runs["obstacle-free model"][0]["iterations"]
    # the oracle starts at the scene's cold optimum: with the warm preset's small mu it converges sooner (39 vs
    # 321 iterations here); both rows may move on to a slightly cheaper optimum nearby (-0.19 % with mu3; the cold
    # options' mu_init = 0.1 leaves the start further, -1.7 % in 418 iterations): asserted is "no worse"
    assert runs["oracle"][0]["iterations"] < runs["cold"][0]["iterations"]
    for label in ("oracle", "oracle, cold options"):
        assert runs[label][0]["cost_total"] <= runs["cold"][0]["cost_total"] * (1 + 1e-4), label
    assert (out / "table1_scenes_mission.png").stat().st_size > 10_000
    written = next(ln for ln in capsys.readouterr().out.splitlines() if ln.startswith("written: "))
    assert sorted(written[len("written: "):].split(", ")) == sorted(str(p) for p in out.iterdir())
    assert main(["benchmark", "--workers", "2"]) == 2
    # (--beside goes with obstacle-free tasks too since the default moved to the uniform phases)
    assert "--workers and --free-model go with --scenes" in capsys.readouterr().err


@pytest.mark.slow
def test_the_scenes_benchmark_puts_another_formulation_beside_on_the_same_scenes(tmp_path, capsys):
    out = tmp_path / "res"
    # the default (no scenes model of its own: its obstacle-free model in that row) beside the per-node formulation
    # with its shipped scenes and obstacle-free models ([warm] of configs/per-node.toml)
    assert main(["benchmark", "--scenes", "--n", "1", "--seed", "16", "--model", "default", "--beside", "per-node",
                 "--out", str(out)]) == 0
    text = (out / "table1_scenes.md").read_text()
    assert "## phases (default) and per-node (per-node) side by side" in text and "## per-node (per-node): its Table" in text
    data = json.loads((out / "table1_scenes.json").read_text())
    other = data["beside"]
    assert other["label"] == "per-node (per-node)" and other["obstacles"] == data["obstacles"]  # the same scene
    for runs in (data["runs"], other["runs"]):
        assert set(runs) == {"cold", "scenes model", "scenes model, cold options", "obstacle-free model"}
        assert all(rs[0]["success"] and rs[0]["clearance"] >= -0.01 for rs in runs.values())
    # each formulation solved it in its own NLP
    assert other["runs"]["cold"][0]["iterations"] != data["runs"]["cold"][0]["iterations"]
    row = next(ln for ln in text.splitlines() if ln.startswith("| cold |") and ln.count("|") == 8)
    assert row.count("1.00x") == 2


def test_beside_takes_a_config_and_up_to_two_models(capsys):
    from jaxho.cli import _beside

    assert _beside(None) is None
    cfg, model, free = _beside(["per-node"])  # its [warm] models by default
    assert cfg.nlp.mesh == "per-node" and (model, free) == ("per-node-scenes", "per-node")
    cfg, model, free = _beside(["default"])  # the default ships no scenes model
    assert cfg.nlp.mesh == "phases" and (model, free) == ("", "default")
    assert _beside(["default", "m"])[1:] == ("m", "default") and _beside(["default", "m", "f"])[1:] == ("m", "f")
    assert main(["benchmark", "--scenes", "--beside", "per-node", "a", "b", "c"]) == 2
    assert "--beside takes CONFIG [MODEL [FREE_MODEL]], got 4 values" in capsys.readouterr().err


def test_beside_refuses_tables_of_different_scenes():
    res = {"tasks": [np.zeros(3)], "n": 1, "sources": {}}
    with pytest.raises(ValueError, match="different scenes"):
        bm.beside_markdown(res, {**res, "tasks": [np.ones(3)]}, ("a", "b"))


def test_demo_and_benchmark_refuse_a_missing_model(tmp_path, capsys):
    assert main(["demo", "--model", str(tmp_path / "none")]) == 2
    assert main(["benchmark", "--n", "1", "--model", str(tmp_path / "none")]) == 2
    assert capsys.readouterr().err.count("no surrogate model") == 2


@pytest.mark.slow
def test_violation_finds_a_broken_solution(solved, cfg):
    import copy

    _, sol = solved[0]
    assert bm.violation(sol, cfg) < 1e-6
    bad = copy.deepcopy(sol)
    bad.u_uav[10, 0] += 0.5  # one rotor off by 0.5 N on one step: that step's RK2 defect shows it
    assert bm.violation(bad, cfg) > 1e-4
    bad = copy.deepcopy(sol)
    bad.x_ugv[0, 0] += 0.2  # the start moved
    assert bm.violation(bad, cfg) >= 0.2 - 1e-9
