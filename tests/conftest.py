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
