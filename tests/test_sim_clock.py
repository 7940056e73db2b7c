"""The lockstep rule (plant_sim.clock), driven with explicit wall times."""

from __future__ import annotations

from plant_sim.clock import LockstepClock, RealtimeClock


def test_starts_when_every_expected_host_connected_then_waits_for_all_steps():
    c = LockstepClock(["r1", "r2"], stall_timeout_s=None)
    c.set_connected("r1", True)
    c.note_command("r1")
    assert not c.may_advance(0.0)  # r2 has not connected yet: not started
    c.set_connected("r2", True)
    assert not c.may_advance(0.1)  # r2 has not stepped
    c.note_command("r2")
    assert c.may_advance(0.2)
    c.advanced(0.2)
    assert not c.may_advance(0.3)  # steps are consumed by an advance
    c.note_command("r1")
    c.note_command("r1")
    assert not c.may_advance(0.3)
    c.note_command("r2")
    assert c.may_advance(0.3) and not c.is_stall()


def test_disconnected_host_does_not_hold_and_no_host_holds():
    c = LockstepClock(["r1", "r2"], stall_timeout_s=None)
    c.set_connected("r1", True)
    c.set_connected("r2", True)
    c.note_command("r1")
    c.set_connected("r2", False)
    assert c.may_advance(1.0)
    c.advanced(1.0)
    c.set_connected("r1", False)
    assert not c.may_advance(100.0)  # nobody connected: hold (no stall timeout set)


def test_stall_timeout_runs_a_period_and_counts_it():
    c = LockstepClock(["r1"], stall_timeout_s=0.5)
    c.set_connected("r1", True)
    assert c.may_advance(0.0) is False
    assert c.may_advance(0.4) is False
    assert c.may_advance(0.5) is True and c.is_stall()
    c.advanced(0.5)
    assert c.stalls == 1
    assert abs(c.wait_hint(0.7) - 0.3) < 1e-9


def test_scripted_leader_not_expected_and_all_scripted_runs_free():
    c = LockstepClock(["r1", "r2"], expected=["r2"], stall_timeout_s=None)
    assert not c.may_advance(0.0)
    c.set_connected("r2", True)
    c.note_command("r2")
    assert c.may_advance(0.0)
    free = LockstepClock(["r1"], expected=[], stall_timeout_s=None)
    assert free.may_advance(0.0)


def test_realtime_pacing():
    rt = RealtimeClock(10)
    assert rt.due(5.0) == 0
    rt.start(5.0)
    assert rt.due(5.0) == 0
    assert rt.due(5.035) == 3
    for _ in range(3):
        rt.tick_done()
    assert rt.due(5.039) == 0
    assert abs(rt.wait_hint(5.039) - 0.001) < 1e-9


def test_realtime_start_any_needs_one_driving_host_all_needs_every_one():
    for start, after_one in (("any", True), ("all", False)):
        c = LockstepClock(["a", "b"], start_when=start)
        assert not c.hosts_driving()
        c.set_connected("b", True)
        assert c.waiting_for(need_command=True) == {"a": "no rosserial host connected",
                                                    "b": "host connected, no cmd_vel yet"}
        assert c.waiting_for(need_command=False) == {"a": "no rosserial host connected"}
        c.note_command("b")
        assert c.hosts_driving() is after_one
        c.set_connected("a", True)
        c.note_command("a")
        assert c.hosts_driving() and c.waiting_for(need_command=True) == {}


def test_a_host_that_commanded_and_left_still_gets_its_period():
    """A stack's last period: cmd_vel, then TX_STOP. The period it commanded runs, the next one holds."""
    c = LockstepClock(["r1", "r2"], stall_timeout_s=None)
    for r in ("r1", "r2"):
        c.set_connected(r, True)
    assert c.may_advance(0.0) is False
    for r in ("r1", "r2"):
        c.note_command(r)
        c.set_connected(r, False)
    assert c.may_advance(0.1) and not c.is_stall()
    c.advanced(0.1)
    assert not c.may_advance(100.0)  # nobody connected, nobody commanded: hold
