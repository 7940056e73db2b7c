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
from pmpc.errors import UserError
from tests.conftest import step_clients
from tests.test_packed_crypto import fixed_key, fixed_keys


@pytest.fixture(scope="module")
def fleet(tmp_path_factory):
    return provision(bundled("fleets/platoon2-robot.yaml"), tmp_path_factory.mktemp("cl") / "f",
                     keypairs=fixed_keys(1024, 2))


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


def _strip_x25519(store_dir) -> None:
    """Make ``store_dir`` a key store without its X25519 key (as one from before per-robot keys)."""
    import json

    meta = json.loads((store_dir / "meta.json").read_text())
    del meta["files"]["x25519.json"]
    (store_dir / "x25519.json").unlink()
    (store_dir / "meta.json").write_text(json.dumps(meta))


def test_store_without_its_x25519_key_is_refused_in_one_line(tmp_path):
    result = provision(bundled("fleets/platoon2-robot.yaml"), tmp_path / "f", keypairs=fixed_keys(1024, 2))
    _strip_x25519(result.robot_dirs["r2"])
    with pytest.raises(UserError, match="provision the fleet again"):
        PmpcClient(load_robot_store(result.robot_dirs["r2"]), "127.0.0.1:1")


@pytest.mark.parametrize("randomness, own", [("full", "uniform"), ("short-exponent", "uniform"),
                                             ("short-exponent", "short-exponent")])
def test_per_robot_keys_track_every_round(tmp_path, randomness, own):
    """2048 bits (half mode), each robot its own key: r1 encrypts its share of r2's block
    under r2's key and seals its randomness for r2; every round of both robots is tracked,
    the first of each step included. With uniform r^n for the share under r2's key, with
    DJN's short-exponent randomness (the default), and with it for the own key's shares too."""
    result = provision(bundled("fleets/platoon2-robot.yaml"), tmp_path / "f", keypairs=fixed_keys(2048, 2))
    svc = ServiceThread([result.coordinator_dir], step_budget_ms=5000)
    stores = [load_robot_store(result.robot_dirs[n]) for n in ("r1", "r2")]
    assert stores[0].private_key.public_key.n != stores[1].private_key.public_key.n
    clients = [PmpcClient(s, svc.address, neighbour_randomness=randomness, own_randomness=own) for s in stores]
    try:
        assert all(c.wait_connected(10) for c in clients)
        steps = 3
        for k in range(steps):
            outs = step_clients(clients, k)
            assert [o.status for o in outs] == [LinkStatus.OK] * 2, outs
        r1, r2 = (c.rounds.trackers[i] for i, c in enumerate(clients))
        assert (r1.full, r1.first_tracked) == (0, steps) and (r2.full, r2.first_tracked) == (0, steps)
        pool = clients[0].rounds.peers[1][1]  # r1's pool for r2's key
        assert type(pool.key).__name__ == ("ShortExponentRandomness" if randomness != "full" else "RawPublicKey")
        assert type(clients[0].pool.key).__name__ == \
            ("OwnShortExponentRandomness" if own == "short-exponent" else "RawPrivateKey")
    finally:
        for c in clients:
            c.close()
        svc.stop()
