"""The start-up objects are frozen out of the collector's full walks, and only those."""

from __future__ import annotations

import gc

from pmpc.gc_freeze import freeze_start_up


def test_objects_alive_at_start_up_are_out_of_every_walk_and_later_ones_are_not():
    kept = [[i] for i in range(1000)]      # what a process loads for good (tables, modules)
    try:
        freeze_start_up("test")
        assert gc.get_freeze_count() >= 1000
        tracked = {id(o) for o in gc.get_objects()}
        assert not any(id(x) in tracked for x in kept)      # a full collection no longer walks them
        later = [[1], [2]]
        tracked = {id(o) for o in gc.get_objects()}
        assert all(id(x) in tracked for x in later)         # what came after still is collected
        cycle = []
        cycle.append(cycle)
        del cycle
        assert gc.collect() >= 1                            # and a cycle made later is still freed
    finally:
        gc.unfreeze()

