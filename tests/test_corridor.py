"""The scenes' cold start through the corridor (jaxho.corridor) and the proof that a scene has no plan."""

import numpy as np
import pytest

from jaxho.corridor import Grid, corridor, enclosed
from jaxho.obstacles import robot_radius
from jaxho.tasks import SLICES, sample_task


def _task(cfg, uav=((0.0, 1.0, 2.0), (4.0, 1.0, 2.0)), ugv=((0.0, 3.0), (4.0, 3.0))):
    task = sample_task(0, 0, cfg).copy()
    for robot, (a, b) in (("uav", uav), ("ugv", ugv)):
        n = len(a)
        task[SLICES[f"{robot}_start"]][:n] = a
        task[SLICES[f"{robot}_goal"]][:n] = b
    return task


def _clear_along(path, t, obstacles, cfg, robot, fine=8):
    """The least distance left (m) between the path (straight between nodes, each node at its time) and every
    obstacle inflated by the robot's radius and obstacles.margin."""
    worst = np.inf
    for k in range(len(path) - 1):
        for s in np.linspace(0.0, 1.0, fine, endpoint=False):
            p = (1 - s) * path[k] + s * path[k + 1]
            tk = (1 - s) * t[k] + s * t[k + 1]
            c = obstacles[:, :2] + tk * obstacles[:, 3:5]
            gap = np.hypot(*(c - p).T) - obstacles[:, 2] - robot_radius(cfg, robot) - cfg.obstacles.margin
            worst = min(worst, float(gap.min()))
    return worst


def test_the_corridor_goes_around_a_wall_and_is_clear_at_every_node_time(cfg, planner):
    """Two overlapping standing obstacles wall the UAV's straight leg: the corridor passes around their end, every
    point of both paths (between nodes too) outside every inflated obstacle at its time, moving obstacle included."""
    task = _task(cfg)
    obstacles = np.array([[2.0, 0.6, 0.4, 0.0, 0.0], [2.0, 1.6, 0.4, 0.0, 0.0], [1.0, 4.5, 0.3, 0.0, -0.3]])
    f = planner.formulation
    m, t1, t2 = f.meeting(task)
    way = corridor(task, obstacles, cfg, m, t1, t2, f.N1, f.N)
    assert way is not None
    t = np.r_[np.linspace(0.0, way.durations[0], f.N1 + 1), way.durations[0] +
              np.linspace(0.0, way.durations[1], f.N - f.N1 + 1)[1:]]
    for robot in ("uav", "ugv"):
        path = getattr(way, robot)
        assert np.allclose(path[0], task[SLICES[f"{robot}_start"]][:2])
        assert np.allclose(path[-1], task[SLICES[f"{robot}_goal"]][:2])
        assert _clear_along(path, t, obstacles, cfg, robot) > -Grid(cfg).h  # the grid's cells: within one of clear
    # the UAV's straight line y = 1 crosses the wall: the corridor leaves it (around y < 0 or y > 2.4)
    mid = way.uav[5:35]
    assert np.max(np.abs(mid[:, 1] - 1.0)) > 0.9
    assert np.allclose(way.uav[f.N1], way.ugv[f.N1])  # they meet at the handover node


def test_a_wall_between_the_robots_is_solved_cold_and_clear(cfg, planner):
    task = _task(cfg)
    obstacles = np.array([[2.0, 0.6, 0.4, 0.0, 0.0], [2.0, 1.6, 0.4, 0.0, 0.0]])
    sol = planner.solve(task, obstacles=obstacles, elastic=False)
    assert sol.success, sol.status
    assert sol.clearance.worst >= 0.0


def _corner(cfg):
    """The UGV's start in the box's corner, walled off by three standing obstacles (and the box's edges)."""
    task = _task(cfg, ugv=((-1.6, -1.6), (4.0, 3.0)))
    return task, np.array([[0.0, -1.9, 0.5, 0.0, 0.0], [-0.6, -0.6, 0.5, 0.0, 0.0], [-1.9, 0.0, 0.5, 0.0, 0.0]])


def test_a_walled_start_is_proved_so_and_an_open_one_is_not(cfg):
    task, walls = _corner(cfg)
    why = enclosed(task, walls, cfg)
    assert why is not None and "UGV's start" in why
    assert enclosed(task, walls[:2], cfg) is None  # a gap: not walled
    moving = walls.copy()
    moving[1, 3] = 0.1
    assert enclosed(task, moving, cfg) is None  # a moving obstacle proves nothing


def test_solve_refuses_a_walled_scene_with_its_reason(cfg, planner):
    task, walls = _corner(cfg)
    sol = planner.solve(task, obstacles=walls)
    assert not sol.success and sol.status.startswith("Infeasible_Scene") and sol.iterations == 0
    assert "UGV's start" in sol.info["why"]


def test_the_sampler_draws_again_where_its_obstacles_wall_a_start_off(cfg, planner, monkeypatch):
    import jaxho.scenes as scenes

    task0, walls = _corner(cfg)
    drawn = []

    def fake(task, rng, cfg_, planner_):
        drawn.append(task)
        if len(drawn) == 1:  # the first draw walls the UGV's start off (its task made so)
            task[:] = task0
            return walls
        return np.array([[10.0, 10.0, 0.2, 0.0, 0.0]])

    monkeypatch.setattr(scenes, "_obstacles", fake)
    task, rows = scenes.sample_scene(5, 3, cfg, planner)
    assert len(drawn) == 2 and rows[0, 0] == 10.0
    assert np.allclose(task, sample_task(5, 3 + scenes.TASK_STRIDE, cfg))


#: scenes of seed 2028 whose cold start (straight legs, nodes pushed out of the obstacles one by one) IPOPT left in a
#: local infeasibility, Obstacle_Slack even after the elastic retry (docs/formulation.md §2.1.1): walls of two obstacles
#: the pushed path went through (39, 64, 92), a UGV start a pushed node left on the wrong side (15, 49, 94)
FAILED_PUSHED = (15, 39, 49, 64, 92, 94)


@pytest.mark.parametrize("index", FAILED_PUSHED)
def test_a_scene_the_pushed_start_failed_is_solved_from_the_corridor(cfg, planner, index):
    from jaxho.scenes import sample_scene

    task, obstacles = sample_scene(2028, index, cfg, planner)
    sol = planner.solve(task, obstacles=obstacles, elastic=False)
    assert sol.success, sol.status
    assert sol.clearance.worst >= 0.0  # densely clear, flown by the continuous dynamics


def test_the_pushed_start_of_a_walled_scene_fails_where_the_corridor_succeeds(cfg):
    """What the corridor mends: scene 39 of seed 2028 from the pushed straight legs, hard rows, fails."""
    from jaxho.planner import HandoverPlanner
    from jaxho.scenes import sample_scene

    pushed = HandoverPlanner(cfg.replace(corridor={"enabled": False}))
    task, obstacles = sample_scene(2028, 39, cfg, pushed)
    assert not pushed.solve(task, obstacles=obstacles, elastic=False).success


def test_bad_corridor_values_are_named(cfg):
    from jaxho.errors import ConfigError

    with pytest.raises(ConfigError, match=r"\[corridor\]"):
        cfg.replace(corridor={"speed": 1.5})
    with pytest.raises(ConfigError, match=r"\[corridor\]"):
        cfg.replace(corridor={"stretch": 1.0})


def test_winding_is_the_side_a_path_passes_on_and_flips_in_a_mirror():
    from jaxho.corridor import winding

    t = np.linspace(0.0, 4.0, 41)
    path = np.stack([np.linspace(-2.0, 2.0, 41), np.zeros(41)], axis=1)
    above = np.array([[0.0, 0.5, 0.2, 0.0, 0.0]])  # passed below, on the robot's left: counter-clockwise about it
    far = np.array([[0.0, 30.0, 0.2, 0.0, 0.0]])
    w = winding(path, t, above)[0]
    assert 0.5 < w < 1.0
    assert abs(winding(path, t, far)[0]) < 0.05
    mirrored = above * np.array([1, -1, 1, 1, -1])
    assert np.isclose(winding(path, t, mirrored)[0], -w)
    # a moving obstacle that crosses the path behind the robot: the side in its own (moving) frame
    crossing = np.array([[2.0, -2.0, 0.2, -1.0, 1.0]])  # at t = 2 it is at (0, 0) where the robot is: ahead/behind
    assert np.isfinite(winding(path, t, crossing)[0])


def test_windings_of_a_scene_name_the_corridor_sides(cfg):
    from jaxho.corridor import windings

    task = _task(cfg)
    obstacles = np.array([[2.0, 0.6, 0.4, 0.0, 0.0], [2.0, 1.6, 0.4, 0.0, 0.0], [20.0, 20.0, 0.3, 0.0, 0.0]])
    w = windings(task, obstacles, cfg)
    assert w.shape == (3, 2)
    assert np.all(np.abs(w[2]) < 0.05)  # far away
    assert abs(w[0, 0]) > 0.3 and np.sign(w[0, 0]) == np.sign(w[1, 0])  # the UAV goes around the wall: one side of both


def test_a_prediction_through_an_obstacle_is_bent_into_a_corridor_and_a_clear_one_is_kept(cfg, planner):
    from jaxho.corridor import bend, is_clear

    task = _task(cfg)
    f = planner.formulation
    free = planner.solve(task)  # the empty world's optimum: straight through where the wall will be
    wall = np.array([[2.0, 0.6, 0.4, 0.0, 0.0], [2.0, 1.6, 0.4, 0.0, 0.0]])
    assert not is_clear(free.x_uav, free.x_ugv, free.dt, wall, cfg)
    xa, xg, dt = bend(task, wall, cfg, free.x_uav, free.x_ugv, free.dt, *f.legs)
    assert xa.shape == free.x_uav.shape and dt.shape == free.dt.shape
    t = np.r_[0.0, np.cumsum(dt)]
    assert _clear_along(xa[:, :2], t, wall, cfg, "uav") > -Grid(cfg).h
    assert _clear_along(xg[:, :2], t, wall, cfg, "ugv") > -Grid(cfg).h  # the UGV's straight path went through it
    # the UAV's own path was clear: most of its nodes keep the prediction's own positions (the meeting point moves)
    kept = np.all(xa[:, :2] == free.x_uav[:, :2], axis=1)
    assert kept.sum() >= 25 and kept[:7].all()
    away = np.array([[20.0, 20.0, 0.3, 0.0, 0.0]])
    assert bend(task, away, cfg, free.x_uav, free.x_ugv, free.dt, *f.legs) is None


def test_plot_corridor_draws_a_scene_and_names_its_sides(cfg, planner, tmp_path):
    from jaxho.plots import plot_corridor

    task = _task(cfg)
    wall = np.array([[2.0, 0.6, 0.4, 0.0, 0.0], [2.0, 1.6, 0.4, 0.1, 0.0]])
    sol = planner.solve(task, obstacles=wall)
    fig = plot_corridor(task, wall, [sol], ["cold"], path=tmp_path / "c.png", cfg=cfg)
    lines = "\n".join(t.get_text() for t in fig.texts).splitlines()
    assert any(line.startswith("obstacle 0: corridor: UAV") and "cold: UAV" in line for line in lines)
    assert any(line.startswith("obstacle 1: ") for line in lines)
    assert (tmp_path / "c.png").stat().st_size > 0
