"""Round admission: the coordinator starts a round only if it will end before the deadline.

Unit tests of :class:`coordinator.round_clock.RoundClock` (pure bookkeeping),
then the real service with two real robot clients behind a TCP proxy that
adds 10 ms each way, so every round takes at least 20 ms: with a 90 ms
budget and no iteration budget, the transient steps of the thesis start
need more rounds than fit, and they must close ``cut`` (a plan the robots
use) instead of ``late``.
"""

from __future__ import annotations

import pytest

from coordinator.round_clock import RoundClock
from onboard.pmpc_client import PmpcClient
from onboard.supervisor import LinkStatus
from tests.faults.proxy import FaultProxy
from tests.test_coordinator_service import ServiceThread, _store, drive_fleet, fleets  # noqa: F401 (fixture)


def test_admits_everything_until_it_has_seen_enough_rounds():
    clock = RoundClock(min_samples=5, margin_s=0.002)
    for i in range(4):
        clock.record(False, 0.050, now=0.1 * i)
        assert clock.fits(False, 0.001, now=0.1 * i)
    clock.record(False, 0.050, now=0.4)
    assert not clock.fits(False, 0.051, now=0.4) and clock.fits(False, 0.053, now=0.4)
    assert clock.refused == 1


def test_old_rounds_age_out_so_a_slow_stretch_does_not_refuse_rounds_for_good():
    """The network fault test's case: rounds of 0.4 s (a +200 ms delay) and then none run,
    because every one was refused; the leader's stop never reached the plans."""
    clock = RoundClock(min_samples=3, max_age_s=1.0)
    for i in range(10):
        clock.record(True, 0.4, now=10.0 + 0.1 * i)
    assert not clock.fits(True, 0.06, now=11.0)
    assert clock.fits(True, 0.06, now=12.0)          # a second without a round: admitted again
    assert clock.expected(True, now=12.0) is None


def test_first_rounds_and_later_rounds_are_kept_apart():
    clock = RoundClock(min_samples=3)
    for _ in range(3):
        clock.record(True, 0.040, now=0.0)   # a step's first round: the robots' costliest decryption
        clock.record(False, 0.005, now=0.0)
    assert clock.expected(True, 0.0) == pytest.approx(0.040) and clock.expected(False, 0.0) == pytest.approx(0.005)
    assert clock.fits(False, 0.010, 0.0) and not clock.fits(True, 0.010, 0.0)


def test_the_quantile_follows_recent_rounds_only():
    clock = RoundClock(keep=10, quantile=0.9, min_samples=1, margin_s=0.0)
    for d in [0.001] * 9 + [0.030]:
        clock.record(False, d, now=0.0)
    assert clock.expected(False, 0.0) == pytest.approx(0.030)   # the slowest of ten is the p90 here
    for _ in range(10):
        clock.record(False, 0.002, now=0.0)                      # the slow one has left the window
    assert clock.expected(False, 0.0) == pytest.approx(0.002)
    with pytest.raises(ValueError):
        RoundClock(quantile=0.0)


def _run_transient(svc, address: str, a, steps: int = 20) -> list:
    """The thesis start of the 2-robot fleet for ``steps`` steps; robot r1's outcomes."""
    clients = [PmpcClient(_store(a, n), address) for n in a.robot_dirs]
    try:
        assert all(c.wait_connected(10) for c in clients)

        def have_mu(outs):
            assert all(o.mu is not None for o in outs), [o.status for o in outs]

        return [outs[0] for outs, _ in drive_fleet(clients, steps, 2.0, have_mu)]
    finally:
        for c in clients:
            c.close()


def test_steps_that_cannot_fit_close_cut_not_late(fleets):  # noqa: F811
    """Same fleet, same slow link, one coordinator with admission and one without."""
    a, _ = fleets
    late = {}
    for admit in (True, False):
        svc = ServiceThread([a.coordinator_dir], step_budget_ms=90)
        runner = svc.service.runners["platoon2-robot"]
        if not admit:
            runner.clock = RoundClock(min_samples=10**9)   # never enough history: admits every round
        proxy = FaultProxy(svc.service.port)
        proxy.delay_s = 0.010
        try:
            outcomes = _run_transient(svc, proxy.address, a)
        finally:
            proxy.close()
            svc.stop()
        cut = [o for o in outcomes if o.timings.get("reason", "").startswith("round ")]
        late[admit] = [o for o in outcomes if o.timings.get("status") == "late"]
        if admit:
            assert cut, [(o.status, o.rounds, o.timings.get("reason")) for o in outcomes]
            assert all(o.status is LinkStatus.OK and o.cut for o in cut)      # the robots apply it
            assert all("would end past the step's deadline" in o.timings["reason"] for o in cut)
            assert runner.clock.refused == len(cut)
        else:
            assert runner.clock.refused == 0
    # Without admission the transient steps run into the deadline; with it they close cut.
    # (A round slower than the recent p90 can still overrun: a stall of the machine.)
    assert len(late[False]) >= 5, late[False]
    assert len(late[True]) <= len(late[False]) // 3, (len(late[True]), len(late[False]))
