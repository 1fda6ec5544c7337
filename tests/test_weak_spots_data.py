"""The expert store's and the relabelling's named refusals that no other test raises (issue 37)."""

import numpy as np
import pytest

from jaxho.data import Store, StoreError
from jaxho.data.store import fields


def _record(cfg, i, success=False):
    """An attempt's record of zeros (the shapes of :func:`jaxho.data.store.fields`), attempt ``i``."""
    rec = {name: np.zeros(shape, dtype) for name, (shape, dtype) in fields(cfg).items()}
    rec["task_index"], rec["success"] = i, success
    return rec


def test_records_must_continue_the_store_without_gaps(cfg, tmp_path):
    store = Store.open(tmp_path / "s", cfg, seed=0, create=True)
    store.commit([_record(cfg, 0), _record(cfg, 1, success=True)])
    assert (store.committed, store.successes) == (2, 1)
    for idx in ([3], [2, 4], [1, 2], [2, 2]):
        with pytest.raises(ValueError, match=rf"records must continue at attempt 2 without gaps, got \[{idx[0]}"):
            store.commit([_record(cfg, i) for i in idx])
    assert (Store.open(tmp_path / "s").committed, Store.open(tmp_path / "s").successes) == (2, 1)  # nothing written


def test_a_committed_count_beyond_the_arrays_is_refused(cfg, tmp_path):
    store = Store.open(tmp_path / "s", cfg, seed=0, create=True)
    store.commit([_record(cfg, 0)])
    capacity = store.group["task"].shape[0]
    store.group.update_attributes({"committed": capacity + 1})
    with pytest.raises(StoreError, match=rf"committed count {capacity + 1} exceeds the arrays' length"):
        Store.open(tmp_path / "s")


def test_relabel_refuses_no_workers_and_a_target_ahead_of_its_source(cfg, tmp_path):
    from jaxho.relabel import relabel

    src = Store.open(tmp_path / "src", cfg, seed=0, create=True)
    with pytest.raises(ValueError, match="workers must be >= 1"):
        relabel(src.path, None, tmp_path / "out", workers=0, progress=False)
    (done,) = relabel(src.path, None, tmp_path / "out", progress=False)  # nothing to relabel: an empty relabelled store
    assert done.committed == 0 and done.attrs["provenance"]["kind"] == "relabel"
    # as if it held an attempt its source does not: one really written (a count raised alone is damage, refused
    # by Store.open before relabel could compare the counts)
    target = Store.open(done.path)
    target.commit([{**{n: np.zeros(s, d) for n, (s, d) in target.spec.items()}, "task_index": 0, "success": False}])
    with pytest.raises(StoreError, match=r"out holds 1 attempts, its source .*src only 0"):
        relabel(src.path, None, tmp_path / "out", progress=False)
