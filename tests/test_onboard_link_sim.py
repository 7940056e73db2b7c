"""Core2Link against plant_sim's emulated CORE2 on a pty, lockstep clock.

The simulator runs in-process in its own thread (pure lockstep: no stalls,
so time advances only on our cmd_vel). Per period the test sends one
command and waits for the ``pose`` stamped at the period's end, the last
message of the period (plant_sim.clock); a commanded 0.3 m/s must then show
in the wheel angles of ``joint_states``, which flow only because the link
called ``/config`` with ``EJSM 1``.
"""

from __future__ import annotations

import threading
import time

import numpy as np
import pytest

import hw_config
from onboard.core2_link import Core2Link
from plant_sim.runner import SimOptions, Simulator

PERIOD_S = 0.1


@pytest.fixture()
def sim(tmp_path):
    robot = hw_config.load_robot(hw_config.bundled("robots/rosbot2.yaml"))
    opt = SimOptions(links_dir=tmp_path, stall_timeout_s=None, duration_s=600.0)
    s = Simulator(robot, ["r1"], [], [0.0], 600.0, options=opt)
    th = threading.Thread(target=s.run, daemon=True)
    th.start()
    yield s, tmp_path / "r1", robot
    s.stop()
    th.join(10)
    s.close()


def test_lockstep_periods_joint_states_and_speed(sim):
    s, path, robot = sim
    link = Core2Link(str(path), robot.serial_baud)
    link.start()
    try:
        assert link.wait_connected(20.0, joint_states=True)
        assert s.firmwares[0].joint_states_enabled  # the board obeyed EJSM 1
        joints: list[tuple[float, float]] = []
        for k in range(1, 41):
            link.send_velocity(0.3 if k > 1 else 0.0)
            t = k * PERIOD_S
            assert link.wait_for_stamp("pose", t, 20.0), f"period {k} did not close"
            events = link.poll()
            # The pose stamped at the boundary closes the period: it is the last message,
            # and nothing of the next period exists yet (the simulator waits for us).
            assert events[-1].topic == "pose" and events[-1].stamp_s == pytest.approx(t, abs=1e-9)
            assert max(e.stamp_s for e in events if e.topic != "velocity") == pytest.approx(t, abs=1e-9)
            js = [e for e in events if e.topic == "joint_states"]
            assert [round(e.stamp_s, 3) for e in js] == [round(t - 0.05, 3), round(t, 3)]
            ranges = {e.topic for e in events if e.topic.startswith("range/")}
            assert ranges == {"range/fl", "range/fr", "range/rl", "range/rr"}
            r = robot.wheel_diameter_m / 2.0
            joints += [(e.stamp_s, float(np.mean(e.msg.position)) * r) for e in js]
        ts, xs = np.array(joints).T
        window = ts >= 2.0  # well after the 1.5 m/s^2 ramp to 0.3 m/s
        speed = np.polyfit(ts[window], xs[window], 1)[0]
        assert speed == pytest.approx(0.3, rel=0.03)
        assert s.world.robots[0].speed == pytest.approx(0.3, rel=0.05)
        st = link.status()
        assert st.connected and st.dropped_commands == 0 and st.commands_sent == 40
        assert st.bad_frames == 0 and st.md5_warnings == () and st.io_errors == 0
    finally:
        link.stop()
    # stop(): the last command the board got is zero speed, then TX_STOP disconnected it
    # (the simulator reads the pty in its own thread: give it a moment).
    for _ in range(500):
        if s.firmwares[0].command == (0.0, 0.0) and not s.boards[0].connected:
            break
        time.sleep(0.01)
    assert s.firmwares[0].command == (0.0, 0.0)
    assert not s.boards[0].connected
