import sys
from pathlib import Path

import pytest

import jaxho  # noqa: F401  (enables float64 JAX before anything else)

sys.path.insert(0, str(Path(__file__).parent))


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
