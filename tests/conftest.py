"""Shared pytest set-up.

Hypothesis: the default profile keeps property tests quick; fuzz tests that
must run a fixed number of cases (>= 100k for the parsers) set
``max_examples`` themselves. ``PMPC_FUZZ_SCALE`` (a float, default 1) scales
those counts for quick local iterations; CI always runs at 1.
"""

from __future__ import annotations

import os

from hypothesis import HealthCheck, settings

settings.register_profile(
    "pmpc",
    deadline=None,
    suppress_health_check=[HealthCheck.too_slow],
)
settings.load_profile("pmpc")


def fuzz_examples(n: int) -> int:
    """Number of fuzz cases to run: ``n`` scaled by PMPC_FUZZ_SCALE (never below 100)."""
    scale = float(os.environ.get("PMPC_FUZZ_SCALE", "1"))
    return max(100, int(n * scale))


def int_byte_forms(v: int) -> list[bytes]:
    """``v`` as 8- and 16-byte signed integers in both byte orders (how a fixed-point value
    could sit in memory or on the wire); widths it does not fit are left out.

    Shared by the searches for leaked private values (coordinator heap and
    frames, the coordinator bundle).
    """
    out = []
    for nbytes in (8, 16):
        for order in ("big", "little"):
            try:
                out.append(v.to_bytes(nbytes, order, signed=True))
            except OverflowError:
                pass
    return out
