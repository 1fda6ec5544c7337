"""The elastic rows' verdict on a scene no plan can solve, checked for what it says (issue 37: the test beside it
asserted only ``status != "Solve_Succeeded"`` after ``not success``)."""

import numpy as np
import pytest

from jaxho import obstacles as ob
from jaxho import reference as ref


@pytest.mark.slow
def test_a_blocked_goal_ends_as_obstacle_slack_with_the_slack_the_plan_needs(cfg):
    """An obstacle creeping over the UGV's goal (1 mm/s) holds it all mission: the elastic NLP (weight 1000, no
    retry) ends with the status ``Obstacle_Slack`` naming the slack, no success, and the reported slack is the
    largest violation of the plan's obstacle rows recomputed by jaxho.reference (measured: 0.72 m^2, equal to
    1.0e-8, IPOPT's relaxation of the rows' bound)."""
    from jaxho.planner import HandoverPlanner
    from jaxho.tasks import SLICES, sample_tasks

    task = next(t for t in sample_tasks(50, 77, cfg)  # the first whose starts and goals are all over 1 m apart
                if np.all(np.linalg.norm(np.array([t[s][:2] for s in SLICES.values()])[:, None]
                                         - np.array([t[s][:2] for s in SLICES.values()])[None], axis=-1)[np.triu_indices(4, 1)] > 1.0))
    elastic = HandoverPlanner(cfg.replace(obstacles={"slack_weight": 1000.0, "retry_slack_weight": 0.0}))
    g = task[SLICES["ugv_goal"]][:2]
    obs = np.array([[g[0], g[1], 0.3, 0.001, 0.0]])
    sol = elastic.solve(task, obstacles=obs)
    slack = sol.info["obstacle_slack"]
    assert not sol.success and sol.status == f"Obstacle_Slack ({slack:.1e} > obstacles.slack_tol)"
    assert slack > 100 * cfg.obstacles.slack_tol
    rows = np.array(ref.obstacle_rows(sol.x_uav, sol.x_ugv, ob.node_times(sol.dt), sol.dt, obs, cfg))
    assert slack == pytest.approx(-rows.min(), abs=2e-8)
    # the plan itself is one of the NLP: its dynamics hold (the elastic rows relax the obstacles only)
    from jaxho.feasibility import check

    rep = check(task[None], sol.x_uav[None], sol.x_ugv[None], sol.dt[None], sol.u_uav[None], sol.u_ugv[None], cfg=cfg)
    assert rep.worst[0] <= 1e-6
