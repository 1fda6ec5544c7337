import os
import sys
from pathlib import Path

import pytest

import jaxho  # noqa: F401  (enables float64 JAX before anything else)

sys.path.insert(0, str(Path(__file__).parent))

# the NLP's functions in CasADi's virtual machine (jaxho.compiled), in this process and the ones it starts: a test
# process would otherwise compile each NLP it builds (tens of seconds) into the user's cache; tests/test_compiled.py
# turns it on in a cache of its own
os.environ.setdefault("JAXHO_CODEGEN", "off")

#: session fixtures that generate expert stores (tens of seconds): a test that needs one is slow
SLOW_FIXTURES = {"small_store", "killed_and_resumed", "scene_store", "per_node_small_store", "per_node_scene_store"}


def pytest_collection_modifyitems(config, items):
    """Mark every test that needs a :data:`SLOW_FIXTURES` fixture (directly or not) as ``slow``."""
    for item in items:
        if SLOW_FIXTURES & set(getattr(item, "fixturenames", ())):
            item.add_marker(pytest.mark.slow)


@pytest.fixture(scope="session")
def cfg():
    from jaxho.config import load_config

    return load_config()


@pytest.fixture(scope="session")
def planner(cfg):
    from jaxho.planner import HandoverPlanner

    return HandoverPlanner(cfg)


FIXED_TASK_IDS = (0, 1, 2)


@pytest.fixture(scope="session")
def solved(cfg, planner):
    """A few fixed tasks solved cold once for the whole session: list of (task, Solution)."""
    from jaxho.tasks import sample_tasks

    tasks = sample_tasks(len(FIXED_TASK_IDS), seed=12345, cfg=cfg)
    return [(t, planner.solve(t)) for t in tasks]


#: the small scene stores' data settings: a third of the attempts in an empty world, a split that leaves each part one
SCENE_DATA = {"scene_empty_fraction": 0.34, "split": [0.5, 0.25, 0.25]}


def _store(tmp_path_factory, name: str, cfg, **kw):
    """A store generated once for the session in a folder of its own, with 2 workers."""
    from jaxho.data import generate

    out = tmp_path_factory.mktemp(name) / "store"
    generate(out, cfg, workers=2, progress=False, **kw)
    return out


@pytest.fixture(scope="session")
def small_store(tmp_path_factory, cfg):
    """16 expert missions (seed 11), generated once per session with 2 workers."""
    return _store(tmp_path_factory, "small", cfg, n=16, seed=11)


@pytest.fixture(scope="session")
def scene_store(tmp_path_factory, cfg):
    """4 successes of a scene store (seed 13; a third of the attempts in an empty world), 2 workers."""
    return _store(tmp_path_factory, "scenes", cfg.replace(data=SCENE_DATA), n=4, seed=13, scenes=True)


@pytest.fixture(scope="session")
def tiny_cfg(cfg):
    """A small surrogate for fast tests (the real sizes live in configs/default.toml)."""
    return cfg.replace(surrogate={"hidden": 16, "encoder_hidden": 16}, training={"epochs": 2, "batch_size": 8})


@pytest.fixture(scope="session")
def per_node_cfg():
    """The paper's per-node formulation (configs/per-node.toml): its own rows, cold start and shipped models."""
    from jaxho.config import load_config

    return load_config("per-node")


@pytest.fixture(scope="session")
def per_node_planner(per_node_cfg):
    from jaxho.planner import HandoverPlanner

    return HandoverPlanner(per_node_cfg)


@pytest.fixture(scope="session")
def per_node_solved(per_node_cfg, per_node_planner):
    """The tasks of :func:`solved` solved cold once in the per-node formulation: list of (task, Solution)."""
    from jaxho.tasks import sample_tasks

    tasks = sample_tasks(len(FIXED_TASK_IDS), seed=12345, cfg=per_node_cfg)
    return [(t, per_node_planner.solve(t)) for t in tasks]


@pytest.fixture(scope="session")
def per_node_small_store(tmp_path_factory, per_node_cfg):
    """:func:`small_store`'s first 3 tasks (seed 11) solved in the per-node formulation, 2 workers."""
    return _store(tmp_path_factory, "per_node_small", per_node_cfg, n=3, seed=11)


@pytest.fixture(scope="session")
def per_node_scene_store(tmp_path_factory, per_node_cfg):
    """:func:`scene_store`'s scenes (seed 13, the same settings) in the per-node formulation, that of the one shipped
    scenes model (models/per-node-scenes)."""
    return _store(tmp_path_factory, "per_node_scenes", per_node_cfg.replace(data=SCENE_DATA), n=4, seed=13, scenes=True)
