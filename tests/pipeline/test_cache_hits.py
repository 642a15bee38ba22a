"""The content-addressed store marks its hits, so a run can report them."""

from __future__ import annotations

import os
import time

import numpy as np

from morphable.pipeline.cache import NpzStore, count_entries, digest, entry_times


def test_hits_and_new_entries_are_counted(tmp_path):
    store = NpzStore(tmp_path / "cache")
    for k in range(4):
        store.save(digest("item", k), {"v": np.arange(k + 1)})
    for path in store.folder.glob("*/*.npz"):  # written by an earlier run
        os.utime(path, ns=(time.time_ns() - 10**10,) * 2)
    before = entry_times(store.folder)
    assert count_entries(store.folder, before).hits == 0
    for k in (0, 2):
        assert store.load(digest("item", k))["v"].tolist() == list(range(k + 1))
    store.save(digest("item", 9), {"v": np.zeros(2)})
    count = count_entries(store.folder, before)
    assert (count.hits, count.written) == (2, 1)


def test_a_missing_folder_counts_nothing(tmp_path):
    assert entry_times(tmp_path / "none") == {}
    count = count_entries(tmp_path / "none", {})
    assert (count.hits, count.written) == (0, 0)
