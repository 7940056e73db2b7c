"""PmpcClient: never blocks past its deadline, reconnects, reports late and degraded steps."""

from __future__ import annotations

import asyncio
import socket
import time

import numpy as np
import pytest

from hw_config import bundled
from onboard.pmpc_client import PmpcClient, parse_address
from onboard.supervisor import LinkStatus
from pmpc.crypto.keystore import load_robot_store
from pmpc.provision import fleet_server_name, provision
from pmpc.wire.messages import Join, Welcome
from tests.test_coordinator_service import RawRobot, ServiceThread, _ctx
from tests.test_packed_crypto import fixed_key


@pytest.fixture(scope="module")
def fleet(tmp_path_factory):
    return provision(bundled("fleets/platoon2-robot.yaml"), tmp_path_factory.mktemp("cl") / "f",
                     keypair=fixed_key(1024))


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def test_parse_address():
    assert parse_address("127.0.0.1:7443") == ("127.0.0.1", 7443)
    assert parse_address("[::1]:9") == ("::1", 9)
    for bad in ("nohost", ":1", "h:0", "h:x", "h:70000"):
        with pytest.raises(ValueError):
            parse_address(bad)


def test_unreachable_at_once_then_reconnects_with_backoff(fleet):
    port = _free_port()
    client = PmpcClient(load_robot_store(fleet.robot_dirs["r1"]), f"127.0.0.1:{port}", backoff_s=(0.05, 0.2))
    try:
        t0 = time.monotonic()
        out = client.step(0, np.zeros(19), time.monotonic() + 5)
        assert out.status is LinkStatus.UNREACHABLE and time.monotonic() - t0 < 1.0
        first = ServiceThread([fleet.coordinator_dir], port=port)
        assert client.wait_connected(10) and client.connects == 1
        first.stop()
        deadline = time.monotonic() + 10
        while client.connected and time.monotonic() < deadline:
            time.sleep(0.02)
        assert client.step(1, np.zeros(19), time.monotonic() + 5).status is LinkStatus.UNREACHABLE
        second = ServiceThread([fleet.coordinator_dir], port=port)  # restarted on the same port
        try:
            assert client.wait_connected(10) and client.connects == 2
        finally:
            second.stop()
    finally:
        client.close()


def test_late_when_deadline_passes_then_degraded_from_coordinator(fleet):
    svc = ServiceThread([fleet.coordinator_dir], step_budget_ms=1500)
    client = PmpcClient(load_robot_store(fleet.robot_dirs["r1"]), svc.address)
    try:
        store2 = load_robot_store(fleet.robot_dirs["r2"])
        silent = RawRobot(svc.address, _ctx(store2), fleet_server_name("platoon2-robot"))  # joins, never contributes
        silent.send(Join(fleet_id="platoon2-robot", robot="r2", key_fingerprint=store2.fingerprint))
        assert isinstance(silent.recv(), Welcome)
        assert client.wait_connected(10)
        t0 = time.monotonic()
        out = client.step(0, np.zeros(19), time.monotonic() + 0.3)
        assert out.status is LinkStatus.LATE and time.monotonic() - t0 < 1.0
        # the coordinator closes step 0 degraded at its own deadline; step 1 waits for that, then runs
        out = client.step(1, np.zeros(19), time.monotonic() + 10)
        assert out.status is LinkStatus.DEGRADED and "r2" in out.timings["reason"]
    finally:
        client.close()
        svc.stop()


def test_cpu_factor_stretches_crypto_by_sleeping(fleet, monkeypatch):
    import onboard.pmpc_client as mod

    client = PmpcClient(load_robot_store(fleet.robot_dirs["r1"]), f"127.0.0.1:{_free_port()}", robot_cpu_factor=4.0)
    try:
        slept = []

        async def fake_sleep(s):
            slept.append(s)

        monkeypatch.setattr(mod.asyncio, "sleep", fake_sleep)
        asyncio.run(client._stretch(0.010))
        assert any(abs(s - 0.030) < 1e-12 for s in slept)  # (F - 1) x 10 ms; other entries: reconnect backoff
        with pytest.raises(ValueError):
            PmpcClient(load_robot_store(fleet.robot_dirs["r1"]), "127.0.0.1:1", robot_cpu_factor=0.5)
    finally:
        client.close()
