"""The one table of the state vectors' columns, and what is built from it."""

import numpy as np

from jaxho import states
from jaxho.tasks import ENTRY_NAMES, SLICES, TASK_XY, TASK_Z


def test_column_groups_partition_each_state_and_slices_partition_the_task():
    for robot, groups in states.COLUMNS.items():
        cols = np.concatenate([np.arange(states.STATE_DIMS[robot])[s] for s in groups.values()])
        assert np.array_equal(cols, np.arange(states.STATE_DIMS[robot])), robot
        assert len(states.STATE_NAMES[robot]) == states.STATE_DIMS[robot]
    assert (states.UAV_DIM, states.UGV_DIM, states.TASK_DIM, states.D_Y, states.DT_COL) == (12, 4, 32, 17, 16)
    assert [(s.start, s.stop) for s in SLICES.values()] == [(0, 4), (4, 16), (16, 20), (20, 32)]
    assert TASK_XY.tolist() == [0, 1, 4, 5, 16, 17, 20, 21] and TASK_Z.tolist() == [6, 22]
    assert len(ENTRY_NAMES) == 32 and ENTRY_NAMES[6] == "x_uav(0).z" and ENTRY_NAMES[16] == "x_ugv(N).x"
    assert states.UAV_Y.tolist() == [*range(12), 16] and states.UGV_Y.tolist() == [12, 13, 14, 15, 16]
    assert states.Y_XY.tolist() == [0, 1, 12, 13]
