"""Shared pytest set-up.

Hypothesis: the default profile keeps property tests quick; fuzz tests that
must run a fixed number of cases (>= 100k for the parsers) set
``max_examples`` themselves. ``PMPC_FUZZ_SCALE`` (a float, default 1) scales
those counts for quick local iterations; CI always runs at 1.
"""

from __future__ import annotations

import os
import subprocess
import sys
import tty

import pytest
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


@pytest.fixture(scope="module")
def fleet2(tmp_path_factory):
    """A provisioned 2-robot robot-scale fleet (1024-bit keys), made with the CLI as a user would."""
    from hw_config import bundled

    out = tmp_path_factory.mktemp("fleet2")
    proc = subprocess.run([sys.executable, "-m", "pmpc", "provision", "--fleet",
                           str(bundled("fleets/platoon2-robot.yaml")), "--out", str(out / "f"), "--key-bits", "1024"],
                          capture_output=True, text=True)
    assert proc.returncode == 0, proc.stderr
    return out / "f"


@pytest.fixture()
def pty_pair():
    """A raw pty: (master fd, slave path). Nothing answers on it unless the test does."""
    master, slave = os.openpty()
    tty.setraw(slave)
    path = os.ttyname(slave)
    os.close(slave)
    yield master, path
    os.close(master)


def step_clients(clients, k: int, gap: float = 0.65, deadline_s: float = 10.0) -> list:
    """Step ``k`` of real PMPC clients, all at once on threads (the leader first, every
    follower at ``gap`` and its own set-point): each client's outcome, in order."""
    import threading
    import time

    outs: list = [None] * len(clients)

    def go(i: int) -> None:
        m = clients[i].model
        s = m.local_state(None if i == 0 else gap, m.slice.v_set)
        outs[i] = clients[i].step(k, m.slice.contribution(s), time.monotonic() + deadline_s)

    threads = [threading.Thread(target=go, args=(i,)) for i in range(len(clients))]
    for t in threads:
        t.start()
    for t in threads:
        t.join(3 * deadline_s)
    return outs
