"""Names resolved as rosserial_python does: the host matches every firmware's spelling.

Each firmware's exact TopicInfo list (tests/firmware_facts.py, typed in from
the firmware sources) is fed to a HostSession declared the way the onboard
link declares itself (absolute names), and to one declared with relative
names: both must match every endpoint the firmware has.
"""

from __future__ import annotations

import pytest

from pmpc.wire import ros_msgs as rm
from pmpc.wire import rosserial_session as rs
from pmpc.wire.ros_names import resolve_name, same_name
from pmpc.wire.rosserial import FrameParser, encode_frame
from tests.firmware_facts import FIRMWARES


@pytest.mark.parametrize("name, ns, want", [
    ("cmd_vel", "/", "/cmd_vel"),
    ("/cmd_vel", "/", "/cmd_vel"),
    ("range/fr", "/", "/range/fr"),
    ("range/fr", "/robot2", "/robot2/range/fr"),
    ("/range/fr", "/robot2", "/range/fr"),
    ("//range//fr/", "/", "/range/fr"),
    ("~diag", "/", "/serial_node/diag"),
])
def test_resolve_name(name, ns, want):
    assert resolve_name(name, ns) == want


def test_same_name_in_root_but_not_in_a_namespace():
    assert same_name("cmd_vel", "/cmd_vel")
    assert not same_name("cmd_vel", "/cmd_vel", namespace="/r2")
    assert not same_name("cmd_vel", "cmd_vel_safe")


def _announce(entries) -> bytes:
    return b"".join(encode_frame(fid, rm.TopicInfo(tid, name, mtype, md5, size).serialize())
                    for fid, tid, name, mtype, md5, size in entries)


def _host(prefix: str) -> rs.HostSession:
    h = rs.HostSession()
    h.advertise(prefix + "cmd_vel", rm.Twist)
    for name, cls in (("pose", rm.PoseStamped), ("velocity", rm.Twist), ("battery", rm.BatteryState),
                      ("joint_states", rm.JointState), ("range/fl", rm.Range), ("range/fr", rm.Range)):
        h.subscribe(prefix + name, cls, required=False)
    h.use_service(prefix + "config", rm.ConfigurationRequest, rm.ConfigurationResponse, required=False)
    return h


@pytest.mark.parametrize("firmware", list(FIRMWARES))
@pytest.mark.parametrize("prefix", ["/", ""])
def test_host_matches_every_firmware_spelling(firmware, prefix):
    entries = FIRMWARES[firmware]
    h = _host(prefix)
    h.connect(0.0)
    h.receive(_announce(entries), 0.0)
    events = h.events()
    assert any(isinstance(e, rs.Connected) for e in events), firmware
    assert not [e for e in events if isinstance(e, rs.Md5Mismatch)]
    assert h.can_publish("cmd_vel") and h.can_publish("/cmd_vel")
    cmd_id = next(tid for fid, tid, name, *_ in entries if fid == 1 and name.lstrip("/") == "cmd_vel")
    parser = FrameParser()
    parser.feed(h.publish(prefix + "cmd_vel", rm.Twist(linear=rm.Vector3(x=0.3))))
    assert [f.topic_id for f in parser.frames()] == [cmd_id]
    has_config = any(name.lstrip("/") == "config" for _f, _t, name, *_ in entries)
    assert h.service_ready("config") is has_config and h.service_ready("/config") is has_config
    # A board message arrives under the host's own name, whatever the board's spelling.
    pose_id = next(tid for fid, tid, name, *_ in entries if fid == 0 and name.lstrip("/") == "pose")
    h.receive(encode_frame(pose_id, rm.PoseStamped().serialize()), 0.1)
    got = [e for e in h.events() if isinstance(e, rs.MessageReceived)]
    assert [(e.topic_name, type(e.message)) for e in got] == [(prefix + "pose", rm.PoseStamped)]


def test_unrequested_topics_are_reported_by_resolved_name():
    h = rs.HostSession()
    h.advertise("/cmd_vel", rm.Twist)
    h.connect(0.0)
    h.receive(_announce(FIRMWARES["0.13.1"]), 0.0)
    h.events()
    h.receive(encode_frame(127, rm.PoseStamped().serialize()), 0.1)  # pose, not subscribed
    (ev,) = [e for e in h.events() if isinstance(e, rs.MessageReceived)]
    assert ev.topic_name == "/pose" and isinstance(ev.message, rm.PoseStamped)


def test_config_call_reaches_a_relative_service_and_its_answer_comes_back():
    h = _host("/")
    h.connect(0.0)
    h.receive(_announce(FIRMWARES["0.13.1"]), 0.0)
    h.events()
    parser = FrameParser()
    parser.feed(h.call_service("/config", rm.ConfigurationRequest("EJSM", "1")))
    (f,) = list(parser.frames())
    assert f.topic_id == 100 and rm.ConfigurationRequest.deserialize(f.payload).command == "EJSM"
    h.receive(encode_frame(125, rm.ConfigurationResponse(result=0).serialize()), 0.1)
    (resp,) = [e for e in h.events() if isinstance(e, rs.ServiceResponse)]
    assert resp.service == "/config" and resp.response.result == 0


def test_device_session_finds_an_endpoint_by_either_spelling():
    d = rs.DeviceSession()
    d.advertise("pose", rm.PoseStamped)
    d.subscribe("cmd_vel", rm.Twist)
    d.advertise_service("config", rm.ConfigurationRequest, rm.ConfigurationResponse)
    d.receive(encode_frame(0, b""), 0.0)
    assert d.publish("/pose", rm.PoseStamped()) == d.publish("pose", rm.PoseStamped()) != b""
    assert d.respond("/config", rm.ConfigurationResponse()) != b""
    with pytest.raises(rs.SessionError):
        d.advertise("/pose", rm.PoseStamped)  # the same topic, spelled differently
