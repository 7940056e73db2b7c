"""Coordinator service in-process: refusals, replay, degraded steps, two fleets at once.

The service runs on its own asyncio loop in a thread; robots are real
:class:`onboard.pmpc_client.PmpcClient` instances or raw TLS sockets that
send hand-made frames (a misbehaving peer the client library would never
produce).
"""

from __future__ import annotations

import asyncio
import logging
import socket
import ssl
import subprocess
import sys
import threading
import time
from pathlib import Path

import numpy as np
import pytest

from coordinator.bundle import load_fleet_bundle
from coordinator.service import CoordinatorService
from hw_config import bundled, load_fleet
from onboard.pmpc_client import PmpcClient
from onboard.supervisor import LinkStatus
from pmpc.control.closed_loop import plaintext_step, run_closed_loop
from pmpc.control.dual import FISTA
from pmpc.control.qp import build_qp
from pmpc.crypto.keystore import load_robot_store
from pmpc.crypto.tls import client_context, create_ca, issue_client_cert, write_cert, write_key
from pmpc.event_loop import new_event_loop
from pmpc.provision import _params, fleet_server_name, provision
from pmpc.wire.framing import FrameDecoder, encode_frame
from pmpc.wire.messages import (Contribution, Error, Join, StepResult, Welcome, decode_message,
                                encode_message)
from tests.test_packed_crypto import fixed_key, fixed_keys

FLEET2 = bundled("fleets/platoon2-robot.yaml")


class ServiceThread:
    """A CoordinatorService on its own loop in a daemon thread."""

    def __init__(self, bundles, port: int = 0, event_loop: str = "asyncio", **kw) -> None:
        self.metrics = []
        self.service = CoordinatorService([load_fleet_bundle(b) for b in bundles], "127.0.0.1", port,
                                          on_metrics=self.metrics.append, **kw)
        self.loop = new_event_loop(event_loop)
        self._stop = None
        ready = threading.Event()

        def main() -> None:
            asyncio.set_event_loop(self.loop)
            self._stop = asyncio.Event()
            self.loop.run_until_complete(self.service.start())
            ready.set()
            self.loop.run_until_complete(self.service.serve(self._stop))

        self.thread = threading.Thread(target=main, daemon=True)
        self.thread.start()
        assert ready.wait(30)
        self.address = f"127.0.0.1:{self.service.port}"

    def stop(self) -> None:
        self.loop.call_soon_threadsafe(self._stop.set)
        self.thread.join(30)
        assert not self.thread.is_alive()


def _second_fleet_file(tmp: Path, name: str) -> Path:
    text = FLEET2.read_text().replace("name: platoon2-robot", f"name: {name}")
    text = text.replace("../robots/rosbot2.yaml", str(bundled("robots/rosbot2.yaml")))
    path = tmp / f"{name}.yaml"
    path.write_text(text)
    return path


@pytest.fixture(scope="module")
def fleets(tmp_path_factory):
    tmp = tmp_path_factory.mktemp("coord")
    a = provision(FLEET2, tmp / "a", keypairs=fixed_keys(1024, 2), solver="fista")
    b = provision(_second_fleet_file(tmp, "platoon2-b"), tmp / "b", keypairs=fixed_keys(1024, 2), solver="pgs")
    return a, b


class RawRobot:
    """A TLS peer that sends whatever frames the test hands it."""

    def __init__(self, address: str, ctx: ssl.SSLContext, server_name: str) -> None:
        host, port = address.split(":")
        raw = socket.create_connection((host, int(port)), timeout=10)
        self.sock = ctx.wrap_socket(raw, server_hostname=server_name)
        self.local = "%s:%d" % self.sock.getsockname()[:2]
        self.dec = FrameDecoder()

    def send(self, msg) -> None:
        self.sock.sendall(encode_frame(encode_message(msg)))

    def recv(self):
        while True:
            body = self.dec.next_body()
            if body is not None:
                return decode_message(body)
            data = self.sock.recv(65536)
            if not data:
                return None
            self.dec.feed(data)


def _store(result, name):
    return load_robot_store(result.robot_dirs[name])


def _ctx(store):
    t = store.tls_paths
    return client_context(t["ca"], t["cert"], t["key"])


def test_coordinator_modules_import_no_plaintext_model():
    code = ("import sys, coordinator.service, coordinator.fleet, coordinator.bundle, pmpc_app.commands.coordinator; "
            "bad = [m for m in sys.modules if m.startswith(('pmpc.control', 'hw_config', 'onboard', "
            "'pmpc_app.engine', 'pmpc.provision'))]; print(bad); sys.exit(1 if bad else 0)")
    proc = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True)
    assert proc.returncode == 0, proc.stdout + proc.stderr


def test_foreign_ca_and_missing_cert_are_refused_and_logged(fleets, tmp_path, caplog):
    a, _ = fleets
    svc = ServiceThread([a.coordinator_dir])
    caplog.set_level(logging.INFO, logger="pmpc.coordinator")
    try:
        store = _store(a, "r1")
        rogue = issue_client_cert(create_ca("platoon2-robot"), "platoon2-robot", "r1")
        write_cert(tmp_path / "rogue.crt", rogue.cert)
        write_key(tmp_path / "rogue.key", rogue.key)
        bad_ctx = client_context(store.tls_paths["ca"], tmp_path / "rogue.crt", tmp_path / "rogue.key")
        nocert = ssl.SSLContext(ssl.PROTOCOL_TLS_CLIENT)
        nocert.load_verify_locations(cafile=str(store.tls_paths["ca"]))
        for ctx in (bad_ctx, nocert):
            peer = RawRobot(svc.address, ctx, fleet_server_name("platoon2-robot"))
            try:  # TLS 1.3: the client learns of the refusal on its first read
                assert peer.recv() is None
            except (ssl.SSLError, ConnectionError):
                pass
            deadline = time.monotonic() + 10
            while peer.local not in caplog.text and time.monotonic() < deadline:
                time.sleep(0.05)
            lines = [r.getMessage() for r in caplog.records if peer.local in r.getMessage()]
            assert any("peer_refused" in m and "TLS handshake failed" in m for m in lines), caplog.text
        assert svc.service.refused == 2
    finally:
        svc.stop()


def test_identity_comes_from_certificate_and_replay_is_refused(fleets, caplog):
    a, _ = fleets
    svc = ServiceThread([a.coordinator_dir])
    caplog.set_level(logging.INFO, logger="pmpc.coordinator")
    try:
        store = _store(a, "r2")
        sni = fleet_server_name("platoon2-robot")
        liar = RawRobot(svc.address, _ctx(store), sni)  # r2's certificate claiming to be r1
        liar.send(Join(fleet_id="platoon2-robot", robot="r1", key_fingerprint=store.fingerprint))
        err = liar.recv()
        assert isinstance(err, Error) and err.code == "identity"
        peer = RawRobot(svc.address, _ctx(store), sni)
        peer.send(Join(fleet_id="platoon2-robot", robot="r2", key_fingerprint=store.fingerprint))
        welcome = peer.recv()
        assert isinstance(welcome, Welcome) and welcome.robot_index == 1 and welcome.next_step == 0
        n = int(store.public_key.n)
        contrib = Contribution(fleet_id="platoon2-robot", step=0, width=welcome.ciphertext_width,
                               ciphertexts=tuple([n + 1] * welcome.ciphertexts_per_contribution), mode="brake")
        peer.send(contrib)  # r1 is not connected: the step closes degraded at once
        result = peer.recv()
        assert isinstance(result, StepResult) and result.status == "degraded" and "r1" in result.reason
        assert result.modes == ("absent", "brake")  # every robot's stated mode, relayed
        peer.send(contrib)  # the same step again
        err = peer.recv()
        assert isinstance(err, Error) and err.code == "replay"
        time.sleep(0.2)
        lines = [r.getMessage() for r in caplog.records if peer.local in r.getMessage()]
        assert any("peer_refused" in m and "code=replay" in m for m in lines), caplog.text
        assert any("code=identity" in r.getMessage() and liar.local in r.getMessage() for r in caplog.records)
    finally:
        svc.stop()


def test_bad_ciphertext_drops_peer_and_others_get_degraded(fleets):
    a, _ = fleets
    svc = ServiceThread([a.coordinator_dir], step_budget_ms=5000)
    good = PmpcClient(_store(a, "r1"), svc.address)
    try:
        assert good.wait_connected(10)
        store = _store(a, "r2")
        bad = RawRobot(svc.address, _ctx(store), fleet_server_name("platoon2-robot"))
        bad.send(Join(fleet_id="platoon2-robot", robot="r2", key_fingerprint=store.fingerprint))
        w = bad.recv()
        n = int(store.public_key.n)
        result = {}
        t = threading.Thread(target=lambda: result.update(o=good.step(0, np.zeros(sum(w.slot_counts)),
                                                                       time.monotonic() + 10)))
        t.start()
        time.sleep(0.3)
        bad.send(Contribution(fleet_id="platoon2-robot", step=0, width=w.ciphertext_width,
                              ciphertexts=tuple([n * 3] * w.ciphertexts_per_contribution)))  # gcd(c, n) = n
        err = bad.recv()
        assert isinstance(err, Error) and err.code == "bad_ciphertext"
        t.join(15)
        assert result["o"].status is LinkStatus.DEGRADED and result["o"].mu is not None
        deadline = time.monotonic() + 5  # the metrics callback runs just after the result is sent
        while not svc.metrics and time.monotonic() < deadline:
            time.sleep(0.01)
        m = svc.metrics[-1]
        assert m.status == "degraded" and m.misses == 1
        # it ended while waiting for the contributions: that is where its time went
        assert m.contrib_s >= 0.5 * m.wall_s and m.contrib_s + m.compute_s + m.wait_s <= m.wall_s
    finally:
        good.close()
        svc.stop()


def drive_fleet(clients, steps: int, deadline_s: float, check) -> list[list]:
    """The 2-robot thesis start driven through real clients for ``steps`` steps, both robots
    stepping concurrently; ``check(outs)`` vets each step's outcomes before the world
    integrates their first inputs. Returns every step's outcomes."""
    pos = np.array([0.0, -0.65])
    vel = np.array([c.model.slice.v_set for c in clients])  # each robot's own set-point
    history = []
    for k in range(steps):
        gap = pos[0] - pos[1]
        outs = [None, None]

        def go(i):
            m = clients[i].model
            s = m.local_state(None if i == 0 else gap, vel[i])
            outs[i] = clients[i].step(k, m.slice.contribution(s), time.monotonic() + deadline_s)

        ts = [threading.Thread(target=go, args=(i,)) for i in range(2)]
        [t.start() for t in ts]
        [t.join() for t in ts]
        check(outs)
        a = np.array([clients[i].model.slice.inputs(outs[i].mu, vel[i])[0] for i in range(2)])
        history.append((outs, a))
        pos, vel = pos + 0.1 * vel, vel + 0.1 * a
    return history


def _run_fleet(result, address, steps, out):
    clients = [PmpcClient(_store(result, n), address) for n in result.robot_dirs]
    try:
        assert all(c.wait_connected(10) for c in clients)

        def all_ok(outs):
            assert all(o.status is LinkStatus.OK for o in outs), [o.status for o in outs]

        history = drive_fleet(clients, steps, 20.0, all_ok)
        out["accels"] = np.array([a for _, a in history])
        out["rounds"] = np.array([outs[0].rounds for outs, _ in history])
    finally:
        for c in clients:
            c.close()


def test_two_fleets_at_once_isolated_while_a_bad_peer_misbehaves(fleets):
    from pmpc.control.dual import PGS

    a, b = fleets
    svc = ServiceThread([a.coordinator_dir, b.coordinator_dir], step_budget_ms=10000)
    try:
        outs = {"a": {}, "b": {}}
        runs = [threading.Thread(target=_run_fleet, args=(r, svc.address, 25, outs[k]))
                for k, r in (("a", a), ("b", b))]
        [t.start() for t in runs]
        store = _store(a, "r1")
        for _ in range(5):  # garbage on fleet a's port and a wrong-SNI peer: neither fleet notices
            peer = RawRobot(svc.address, _ctx(store), fleet_server_name("platoon2-robot"))
            peer.sock.sendall(b"\x00\x00\x00\x05garbage")
            assert isinstance(peer.recv(), Error)
            peer.sock.close()
        [t.join(120) for t in runs]
        qp = build_qp(_params(load_fleet(FLEET2)))
        for key, solver in (("a", FISTA), ("b", PGS)):
            ref = run_closed_loop(qp, plaintext_step(solver), steps=25, length_scale=1 / 20)
            np.testing.assert_array_equal(outs[key]["rounds"], ref.iterations)
            assert np.max(np.abs(outs[key]["accels"] - ref.accels)) <= 1e-9
        assert {m.fleet for m in svc.metrics} == {"platoon2-robot", "platoon2-b"}
        assert svc.service.refused >= 5
    finally:
        svc.stop()


def test_robot_of_one_fleet_cannot_join_another(fleets, tmp_path):
    a, b = fleets
    svc = ServiceThread([a.coordinator_dir, b.coordinator_dir])
    try:
        store = _store(a, "r1")  # fleet a's robot asking for fleet b: b's certificate is not from a's CA
        with pytest.raises(ssl.SSLCertVerificationError):
            RawRobot(svc.address, _ctx(store), fleet_server_name("platoon2-b"))
        # and a client that trusts b's CA but holds a's certificate is refused by b's context
        t = store.tls_paths
        mixed = client_context(b.coordinator_dir / "tls" / "ca.pem", t["cert"], t["key"])
        peer = RawRobot(svc.address, mixed, fleet_server_name("platoon2-b"))
        with pytest.raises((ssl.SSLError, ConnectionError)):
            if peer.recv() is None:
                raise ConnectionError("closed by the coordinator")
        deadline = time.monotonic() + 5  # the second refusal is counted when its handshake ends
        while svc.service.refused < 2 and time.monotonic() < deadline:
            time.sleep(0.02)
        assert svc.service.refused == 2  # both handshakes fail, both are logged
    finally:
        svc.stop()
