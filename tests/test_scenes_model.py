"""The scenes surrogate's pieces: obstacle inputs, their mirror images, widening a model, refusals."""

import numpy as np
import pytest

from jaxho.surrogate.features import SLOT, encoder_input, input_dim, obstacle_features, reflect, reflect_obstacles
from jaxho.tasks import SLICES, sample_task

ROWS = np.array([[3.0, 1.0, 0.3, 0.2, -0.1], [1.5, -2.0, 0.4, 0.0, 0.0], [6.0, 0.5, 0.2, 0.0, 0.3]])


@pytest.fixture(scope="module")
def tasks(cfg):
    return np.stack([sample_task(77, i, cfg) for i in range(3)])


def test_obstacle_slots_are_relative_nearest_first_padded_and_independent_of_row_order(cfg, tasks):
    f = obstacle_features(tasks, ROWS, 4).reshape(3, 4, SLOT)
    a = tasks[:, SLICES["uav_start"]][:, :2]
    for i in range(3):
        rel = ROWS[:, :2] - a[i]
        order = np.argsort(np.hypot(*rel.T))
        np.testing.assert_allclose(f[i, :3, :2], rel[order])
        np.testing.assert_allclose(f[i, :3, 2:5], ROWS[order, 2:5])
        np.testing.assert_array_equal(f[i, :, 5], [1, 1, 1, 0])
        np.testing.assert_array_equal(f[i, 3], 0.0)
    shuffled = obstacle_features(tasks, ROWS[[2, 0, 1]], 4)
    np.testing.assert_array_equal(shuffled, f.reshape(3, -1))
    # an all-zero row is padding, so padded (n, m, 5) input is the same scene
    padded = np.concatenate([np.repeat(ROWS[None], 3, 0), np.zeros((3, 1, 5))], axis=1)
    np.testing.assert_array_equal(obstacle_features(tasks, padded, 4), f.reshape(3, -1))
    assert encoder_input(tasks, cfg.nlp, ROWS, 4).shape == (3, input_dim(cfg.nlp, 4)) == (3, 32 + 4 * SLOT)


def test_too_many_obstacles_for_the_slots_or_obstacles_for_a_blind_encoder_are_refused(cfg, tasks):
    with pytest.raises(ValueError, match="more than this model's 2 slots"):
        obstacle_features(tasks, ROWS, 2)
    with pytest.raises(ValueError, match="sees no obstacles"):
        encoder_input(tasks, cfg.nlp, ROWS, 0)
    with pytest.raises(ValueError, match="obstacles for 2 tasks, but 3"):
        obstacle_features(tasks, [ROWS, ROWS], 4)


@pytest.mark.parametrize("axis", ["x", "y"])
def test_reflected_obstacles_keep_their_place_relative_to_the_reflected_task(tasks, axis):
    ob = np.repeat(np.concatenate([ROWS, np.zeros((1, 5))])[None], 3, 0)
    back = reflect_obstacles(tasks, reflect_obstacles(tasks, ob, axis), axis)
    np.testing.assert_allclose(back, ob)  # an involution
    i = {"x": 0, "y": 1}[axis]
    r = reflect_obstacles(tasks, ob, axis)
    rt = reflect(tasks, axis=axis)
    np.testing.assert_array_equal(r[:, 3], 0.0)  # padding stays padding
    # every distance between an obstacle (at any time) and the task's starts and goals is kept
    for t in (0.0, 2.5):
        for col in (SLICES[k].start for k in SLICES):  # each start's and goal's x column
            d0 = np.hypot(*(ob[:, :3, :2] + t * ob[:, :3, 3:5] - tasks[:, None, col:col + 2]).transpose(2, 0, 1))
            d1 = np.hypot(*(r[:, :3, :2] + t * r[:, :3, 3:5] - rt[:, None, col:col + 2]).transpose(2, 0, 1))
            np.testing.assert_allclose(d1, d0, atol=1e-12)
    np.testing.assert_allclose(r[:, :3, 3 + i], -ob[:, :3, 3 + i])


def test_a_widened_network_computes_what_the_original_did_whatever_the_new_inputs(cfg, tasks):
    import jax
    from flax import nnx

    from jaxho.surrogate.checkpoint import assign, pure
    from jaxho.surrogate.model import SubNet, widen_inputs

    small = SubNet(13, 8, 2, 8, rngs=nnx.Rngs(0), d_in=32)
    wide = SubNet(13, 8, 2, 8, rngs=nnx.Rngs(1), d_in=32 + 4 * SLOT)
    assign(wide, widen_inputs(pure(nnx.state(small, nnx.Param)), 4 * SLOT), "widened")
    rng = np.random.default_rng(0)
    tau = rng.normal(size=(3, 32)).astype(np.float32)
    extra = rng.normal(size=(3, 4 * SLOT)).astype(np.float32)
    in0, teacher = np.zeros((3, 13), np.float32), np.zeros((3, 5, 13), np.float32)
    y0 = small(tau, in0, teacher, 0.0, jax.random.key(0))
    y1 = wide(np.concatenate([tau, extra], 1), in0, teacher, 0.0, jax.random.key(0))
    np.testing.assert_allclose(np.asarray(y1), np.asarray(y0), rtol=1e-6, atol=1e-6)


def test_restandardized_weights_compute_the_same_outputs_under_the_new_statistics():
    import jax
    from flax import nnx

    from jaxho.surrogate.checkpoint import assign, pure
    from jaxho.surrogate.features import Normalizer
    from jaxho.surrogate.model import SubNet, restandardize

    rng = np.random.default_rng(1)

    def stats(n):
        return Normalizer(rng.normal(size=n), rng.uniform(0.2, 3.0, size=n))

    net, other = SubNet(13, 8, 2, 8, rngs=nnx.Rngs(0), d_in=32), SubNet(13, 8, 2, 8, rngs=nnx.Rngs(1), d_in=32)
    t_old, t_new, y_old, y_new = stats(32), stats(32), stats(13), stats(13)
    assign(other, restandardize(pure(nnx.state(net, nnx.Param)), (t_old, t_new), (y_old, y_new)), "re-expressed")
    tau, first = rng.normal(size=(3, 32)), rng.normal(size=(3, 13))  # raw inputs and first tokens
    teacher = np.zeros((3, 6, 13), np.float32)

    def raw(m, tn, yn):
        z = m(tn(tau).astype(np.float32), yn(first).astype(np.float32), teacher, 0.0, jax.random.key(0))
        return yn.invert(np.asarray(z, np.float64))

    a, b = raw(net, t_old, y_old), raw(other, t_new, y_new)
    assert np.abs(a).max() > 0.1
    np.testing.assert_allclose(b, a, rtol=1e-4, atol=1e-4)
    assert not np.allclose(raw(net, t_new, y_new), a, atol=1e-2)  # the statistics matter: not re-expressed, it differs


def test_the_obstacle_free_model_refuses_obstacles_and_takes_an_empty_list(cfg, tasks):
    from jaxho import Surrogate

    sur = Surrogate.load()
    assert sur.obstacle_slots == 0
    with pytest.raises(ValueError, match="trained without obstacles"):
        sur.predict(tasks[:1], obstacles=ROWS[:1])
    a = sur.predict(tasks[:1])
    b = sur.predict(tasks[:1], obstacles=np.zeros((0, 5)))
    np.testing.assert_array_equal(a.x_uav, b.x_uav)


def test_the_shipped_scenes_model_sees_obstacles_and_is_equivariant_under_its_mirror_images(cfg, per_node_cfg, tasks):
    """models/per-node-scenes, the one shipped scenes model (the default formulation ships none: [warm] scene_model)."""
    from jaxho import Surrogate
    from jaxho.formulation import mismatch

    assert cfg.warm.scene_model == "" and per_node_cfg.warm.scene_model == "per-node-scenes"
    sur = Surrogate.load(per_node_cfg.warm.scene_model)
    assert mismatch(per_node_cfg, sur.cfg) is None
    assert sur.obstacle_slots == per_node_cfg.obstacles.max and sur.reflections["uav"] == ("x", "y")
    task = tasks[:1]
    rows = np.array([[2.2, 1.0, 0.3, 0.0, 0.2]])  # between the starts and goals of task 0 of seed 77
    seen, blind = sur.predict(task, obstacles=rows), sur.predict(task)
    assert np.abs(seen.x_uav - blind.x_uav).max() > 1e-3
    # with both networks averaging their x and y images (the steps are both networks' mean), a reflected
    # scene gets the reflected prediction
    mt = reflect(task, axis="y")
    mr = reflect_obstacles(task, rows[None], "y")[0]
    back = sur.predict(mt, obstacles=mr, reflections=("x", "y"))
    own = sur.predict(task, obstacles=rows, reflections=("x", "y"))
    _, ref_uav, _ = reflect(task, own.x_uav, own.x_ugv, axis="y")
    np.testing.assert_allclose(back.x_uav[..., :3], ref_uav[..., :3], atol=1e-4)


def test_windings_ride_in_the_slots_and_flip_in_a_mirror_image(cfg, tasks):
    """Rows of 7 (``[surrogate] obstacle_sides``): the two windings follow their obstacle into its slot (nearest first),
    a slot is SLOT + SIDES wide, and a mirror image negates them (it passes each obstacle on the other side)."""
    from jaxho.surrogate.features import SIDES

    w = np.array([[0.9, -0.2], [0.0, 0.0], [-0.7, 0.5]])
    rows7 = np.concatenate([ROWS, w], axis=1)
    f = obstacle_features(tasks, rows7, 4).reshape(3, 4, SLOT + SIDES)
    plain = obstacle_features(tasks, ROWS, 4).reshape(3, 4, SLOT)
    np.testing.assert_array_equal(f[..., :SLOT], plain)
    a = tasks[:, SLICES["uav_start"]][:, :2]
    for i in range(3):
        order = np.argsort(np.hypot(*(ROWS[:, :2] - a[i]).T))
        np.testing.assert_array_equal(f[i, :3, SLOT:], w[order])
    assert encoder_input(tasks, cfg.nlp, rows7, 4).shape == (3, input_dim(cfg.nlp, 4, sides=True))
    ob = np.repeat(np.concatenate([rows7, np.zeros((1, 7))])[None], 3, 0)
    r = reflect_obstacles(tasks, ob, "y")
    np.testing.assert_allclose(r[:, :3, 5:], -ob[:, :3, 5:])
    np.testing.assert_allclose(reflect_obstacles(tasks, r, "y"), ob)
