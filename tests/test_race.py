"""``jaxho.race``: warm starts raced in parallel processes, the first success wins."""

import numpy as np
import pytest

import jaxho
from jaxho.race import RacingPlanner
from jaxho.surrogate import Surrogate

pytestmark = pytest.mark.slow


def test_the_first_success_wins_and_equals_a_direct_solve_of_its_start(cfg, planner):
    task = jaxho.sample_task(2026, 2, cfg)
    with RacingPlanner(cfg, processes=2) as racer:
        assert racer.processes == 2 and racer.variants == [("x", "y"), ()]
        sol = racer.solve(task)
        again = racer.solve(task)  # the processes are free again after a race
    race = sol.info["race"]
    assert sol.success and race["processes"] == 2 and len(race["starts"]) == 2
    assert race["wall_time"] > 0 and {tuple(s["uav_reflections"]) for s in race["starts"]} == {("x", "y"), ()}
    for s in race["starts"]:  # the loser either finished too or was stopped
        assert s["status"] in ("Solve_Succeeded", "User_Requested_Stop")
    # the winner is exactly what the planner reaches from that start on its own
    sur = Surrogate.load()
    direct = planner.solve(task, init=sur.predict(task[None], reflections={"uav": race["winner"]}), fallback=False)
    assert direct.iterations == sol.iterations
    np.testing.assert_allclose(direct.x_uav, sol.x_uav, atol=1e-9)
    ua, _ = jaxho.discrete_steps(cfg)
    assert float(np.abs(jaxho.batch_defects(ua)(sol.x_uav[None], sol.u_uav[None], sol.dt[None])).max()) < 1e-6
    assert again.success and again.info["race"]["wall_time"] > 0


def test_no_start_succeeding_falls_back_to_the_cold_start(cfg):
    # one iteration is never enough from a prediction; the cold fallback runs with the cold options
    tight = cfg.replace(warm={"presets": {**{k: dict(v) for k, v in cfg.warm.presets}, "mu3": {"mu_init": 1e-3, "max_iter": 1}}})
    task = jaxho.sample_task(2026, 0, cfg)
    with RacingPlanner(tight, processes=1) as racer:
        sol = racer.solve(task)
    assert sol.success and sol.init_source == "race+cold"
    assert sol.info["race"]["starts"][0]["status"] == "Maximum_Iterations_Exceeded" and sol.info["race"]["winner"] is None


def test_bad_races_are_refused(cfg):
    with pytest.raises(ValueError, match="unknown reflection 'z'"):
        RacingPlanner(cfg, variants=[["z"]])
    with pytest.raises(ValueError, match="processes = 0"):
        RacingPlanner(cfg, processes=0)
    with pytest.raises(jaxho.ConfigError, match="race start"):
        cfg.replace(warm={"race": (("x", "x"),)})
