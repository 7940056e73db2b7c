"""plant_sim's micro-ROS board creates and publishes what the real firmware does (tests/microros_facts.py).

The board (XRCE client) talks to the stack's agent in-process, on a fake wall clock.
"""

from __future__ import annotations

import math

import pytest

import hw_config
from pmpc.wire import ros2_msgs as r2
from pmpc.wire import xrce_messages as xm
from pmpc.wire import xrce_session as xs
from plant_sim.microros_board import MicroRosBoard
from plant_sim.runner import SimOptions, Simulator
from tests import microros_facts as facts


class _Wall:
    def __init__(self) -> None:
        self.t = 100.0

    def __call__(self) -> float:
        return self.t


def _rig(agent_answers: bool = True):
    robot = hw_config.load_robot(hw_config.bundled("robots/rosbot2-microros.yaml"))
    sim = Simulator(robot, ["r1"], [], [0.0], 10.0, options=SimOptions(use_ptys=False, stall_timeout_s=None))
    wall, agent = _Wall(), xs.XrceAgent()
    to_board: list[bytes] = []
    board = MicroRosBoard("r1", sim.firmwares[0], lambda d: to_board.append(agent.receive(d, wall.t))
                          if agent_answers else None, wall=wall)
    events: list = []
    board.on_event = lambda what, detail: events.append(what)

    def pump(wall_s: float = 0.0) -> None:
        wall.t += wall_s
        board.poll(wall.t)
        while to_board:
            data = to_board.pop(0)
            if data:
                board.receive(data)
    return sim, board, agent, pump, events


def _connect(pump, board, rounds: int = 400):
    for _ in range(rounds):
        pump(0.01)
        if board.connected:
            return
    raise AssertionError(f"board stuck in {board.state}")


def test_board_creates_the_firmware_entities_in_order():
    _sim, board, agent, pump, _ = _rig()
    _connect(pump, board)
    ents = list(agent.entities.values())
    assert ents[0].object_id.kind == xm.Kind.PARTICIPANT and ents[0].name == facts.NODE
    got = []
    for e in ents:
        if e.object_id.kind in (xm.Kind.DATAWRITER, xm.Kind.DATAREADER):
            t = agent.entities[e.topic]
            got.append(("pub" if e.object_id.kind == xm.Kind.DATAWRITER else "sub", t.name, t.type_name,
                        e.reliable, e.history_depth))
    assert tuple(got) == facts.ENDPOINTS
    # every subscription asked to read, on the stream its QoS calls for
    readers = {t.name: agent._reads[r.object_id][1] for r, t in agent.readers()}
    assert readers == {name: xm.STREAM_BEST_EFFORT for kind, name, *_ in facts.ENDPOINTS if kind == "sub"}


def _collect(sim, board, agent, pump, seconds: float):
    agent.events()
    out: dict[str, list] = {}
    for _ in range(int(seconds * 100)):
        sim.world.pid_tick()
        board.tick(sim.world.time_ms)
        pump()
        for ev in agent.events():
            if isinstance(ev, xs.SampleReceived):
                out.setdefault(ev.topic_name, []).append(ev)
    return out


def test_board_publishes_at_the_firmware_rates_with_its_fields():
    sim, board, agent, pump, _ = _rig()
    _connect(pump, board)
    got = _collect(sim, board, agent, pump, 2.0)
    for topic, hz in facts.RATES_HZ.items():
        assert len(got.get(topic, ())) == pytest.approx(2.0 * hz, abs=1), topic
    js = r2.decode(r2.JointState, got["rt/_motors_response"][-1].data)
    assert js.name == facts.JOINT_NAMES and js.header.frame_id == facts.JOINT_FRAME
    assert len(js.position) == len(js.velocity) == 4
    for topic, frame in facts.RANGE_FRAMES.items():
        rg = r2.decode(r2.Range, got[topic][-1].data)
        assert rg.header.frame_id == frame and rg.radiation_type == r2.Range.INFRARED
        assert (rg.field_of_view, rg.min_range, rg.max_range) == pytest.approx((facts.RANGE_FOV, facts.RANGE_MIN,
                                                                                facts.RANGE_MAX))
        assert math.isnan(rg.range) or facts.RANGE_MIN <= rg.range <= facts.RANGE_MAX


def test_wheel_command_drives_and_the_watchdog_stops_after_one_second():
    sim, board, agent, pump, _ = _rig()
    _connect(pump, board)
    r = sim.world.robots[0].cfg.wheel_diameter_m / 2
    # RR, RL, FR, FL at 0.4 m/s straight
    data = agent.publish("rt/_motors_cmd", r2.encode(r2.Float32MultiArray((0.4 / r,) * 4)))
    board.receive(data)
    drive = sim.world.robots[0].drive
    assert 0.5 * (drive.left.target + drive.right.target) == pytest.approx(0.4)
    _collect(sim, board, agent, pump, facts.WATCHDOG_S - 0.05)
    assert drive.left.target == pytest.approx(0.4)
    _collect(sim, board, agent, pump, 0.1)
    assert drive.left.target == 0.0 and drive.right.target == 0.0


def test_nan_command_stops():
    sim, board, agent, pump, _ = _rig()
    _connect(pump, board)
    board.receive(agent.publish("rt/_motors_cmd", r2.encode(r2.Float32MultiArray((5.0,) * 4))))
    board.receive(agent.publish("rt/_motors_cmd", r2.encode(r2.Float32MultiArray((5.0, math.nan, 5.0, 5.0)))))
    assert sim.world.robots[0].drive.left.target == 0.0


def test_board_resets_after_30_unanswered_boot_pings():
    _sim, board, _agent, pump, events = _rig(agent_answers=False)
    for _ in range(facts.BOOT_PINGS):
        pump(0.2)
    assert "reset" not in events
    pump(0.2)
    assert events.count("reset") == 1 and board.state == "boot"


def test_board_resets_when_the_agent_goes_silent_and_recreates_its_session():
    _sim, board, agent, pump, events = _rig()
    _connect(pump, board)
    first = board.client.client_key
    board.send = lambda d: None           # the agent stops answering
    for _ in range(40):
        pump(0.25)
    assert "agent_lost" in events and "reset" in events and not board.connected
    board.send = lambda d: board.receive(agent.receive(d, 0.0))   # the agent is back
    for _ in range(100):
        pump(0.05)
        if board.connected:
            break
    assert board.connected and board.client.client_key != first and agent.sessions == 2
