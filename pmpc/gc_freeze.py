"""Keep the garbage collector's full collections off the control loop's deadline.

A robot's onboard stack loads once what it keeps for its life: numpy, gmpy2 and
the other modules, its key store, the model's tables. CPython's
full (generation 2) collection walks every tracked object each time it runs:
measured at 20-26 ms of CPU per full collection in a robot's process
(~39,000 tracked objects, most of them from the imports), during which
every thread of the process waits. One such
pause inside a step is a contribution or an answer that misses the step's
deadline. What a step allocates is short-lived and freed by reference
counting; the collector has nothing to find among the start-up objects.

:func:`freeze_start_up` moves everything alive now into the permanent
generation (:func:`gc.freeze`): later full collections walk only what came
after, and their pause shrinks to the size of that.
"""

from __future__ import annotations

import gc
import logging
import time

__all__ = ["freeze_start_up"]

log = logging.getLogger("pmpc.gc")


def freeze_start_up(what: str) -> float:
    """Collect once, then freeze every object alive now; returns the collection's ms.

    Call it when the process has loaded what it keeps, before its loop runs.
    The coordinator calls it only while its privacy audit is off: the audit
    lists the heap with :func:`gc.get_objects`, which leaves frozen objects
    out, so freezing then would hide the bundle's tables from the audit.
    """
    t0 = time.perf_counter()
    gc.collect()
    ms = 1e3 * (time.perf_counter() - t0)
    gc.freeze()
    log.info("%s: %d objects frozen out of the collector's walks (a full collection took %.1f ms)",
             what, gc.get_freeze_count(), ms)
    return ms
