"""A real coordinator process against replayed and reordered messages and wrong certificates.

``pmpc coordinator serve`` runs as its own process for a 2-robot fleet. Robot
r1 is a real :class:`onboard.pmpc_client.PmpcClient`; r2 is a hand-driven
peer with real keys and real crypto (so its honest messages are honest) that
then misbehaves: a replayed round answer, an answer for a round not asked
yet, a contribution replayed for a closed step, an older step after a newer
one. Peers with the wrong certificate (another CA; the right CA but a robot
the fleet does not have; expired) try to connect. Each time: a clear
``Error`` code to the peer, one ``peer_refused`` log line, no traceback, the
process stays up, r1's step closes ``degraded`` at worst, and the next step
with an honest r2 is ``ok`` for both.
"""

from __future__ import annotations

import datetime as dt
import signal
import ssl
import subprocess
import sys
import threading
import time

import numpy as np
import pytest
from cryptography import x509
from cryptography.hazmat.primitives import serialization

from hw_config import bundled
from onboard.pmpc_client import PmpcClient
from onboard.rounds import RobotRounds
from onboard.supervisor import LinkStatus
from pmpc.crypto.keystore import load_robot_store
from pmpc.crypto.paillier_raw import RawPrivateKey
from pmpc.crypto.pool import ObfuscatorPool
from pmpc.crypto.tls import Issued, client_context, create_ca, issue_client_cert, write_cert, write_key
from pmpc.dualstep import robot_update
from pmpc.provision import fleet_server_name, provision, robot_model
from pmpc.wire.messages import Contribution, Error, Join, RoundAnswer, RoundRequest, StepResult, Welcome
from tests.test_coordinator_service import RawRobot
from tests.test_packed_crypto import fixed_key, fixed_keys

FLEET2 = bundled("fleets/platoon2-robot.yaml")
SNI = fleet_server_name("platoon2-robot")


class CoordinatorProcess:
    def __init__(self, bundle, log) -> None:
        self.log = log
        self.proc = subprocess.Popen([sys.executable, "-m", "pmpc", "coordinator", "serve", "--bundle", str(bundle),
                                      "--listen", "127.0.0.1:0", "--step-budget-ms", "5000"],
                                     stdout=subprocess.PIPE, stderr=open(log, "w"), text=True)
        line = self.proc.stdout.readline()
        assert line.startswith("listening "), line
        self.address = line.split()[1]

    def log_text(self) -> str:
        return self.log.read_text()

    def stop(self) -> int:
        self.proc.send_signal(signal.SIGTERM)
        return self.proc.wait(30)


class CryptoRobot(RawRobot):
    """r2 by hand: real key store, real encryptions and decryptions, frames of our choosing."""

    def __init__(self, address, store) -> None:
        t = store.tls_paths
        super().__init__(address, client_context(t["ca"], t["cert"], t["key"]), SNI)
        self.store = store
        self.model = robot_model(store.model)
        self.key = RawPrivateKey(store.public_key, store.private_key)
        m = self.model
        self.rounds = RobotRounds(m.index, m.layout, self.key, m.eta * m.slice.G, ObfuscatorPool(self.key, 4))
        self.send(Join(fleet_id="platoon2-robot", robot="r2", key_fingerprint=store.fingerprint))
        self.welcome = self.recv()
        assert isinstance(self.welcome, Welcome)

    def contribution(self, k: int) -> Contribution:
        m = self.model
        share = m.slice.contribution(m.local_state(0.65, m.slice.v_set))
        cts = self.rounds.encrypt_share(m.eta * share)
        return Contribution(fleet_id="platoon2-robot", step=k, width=self.welcome.ciphertext_width,
                            ciphertexts=tuple(int(c.value) for c in cts))

    def answer(self, req: RoundRequest) -> RoundAnswer:
        own = self.rounds.own_blocks
        mu_tilde = np.concatenate([self.rounds.decrypt_block(b, c) for b, c in zip(own, req.ciphertexts)])
        y = np.asarray(req.y)[self.rounds.own_rows]
        upd = robot_update(mu_tilde, y, y, self.model.eta * self.model.delta, self.model.mu_max)
        return RoundAnswer(fleet_id=req.fleet_id, step=req.step, round=req.round,
                           mu_plus=tuple(map(float, upd.mu_plus)), s=upd.restart_share, converged=upd.converged)

    def close(self) -> None:
        self.sock.close()
        self.key.close()


@pytest.fixture(scope="module")
def rig(tmp_path_factory):
    tmp = tmp_path_factory.mktemp("hostile")
    result = provision(FLEET2, tmp / "fleet", keypairs=fixed_keys(1024, 2))
    coord = CoordinatorProcess(result.coordinator_dir, tmp / "coordinator.log")
    stores = {n: load_robot_store(d) for n, d in result.robot_dirs.items()}
    r1 = PmpcClient(stores["r1"], coord.address)
    assert r1.wait_connected(20)
    rig = {"coord": coord, "r1": r1, "stores": stores, "result": result, "tmp": tmp}
    yield rig
    r1.close()
    assert coord.stop() == 0
    assert "Traceback" not in coord.log_text()


def _r1_step(rig, k: int, out: dict) -> threading.Thread:
    r1 = rig["r1"]
    m = r1.model

    def go() -> None:
        out["r1"] = r1.step(k, m.slice.contribution(m.local_state(None, m.slice.v_set)), time.monotonic() + 15)

    t = threading.Thread(target=go)
    t.start()
    return t


def _next_step(rig) -> int:
    """A step number the coordinator has not closed yet: ask a throw-away Welcome."""
    peer = CryptoRobot(rig["coord"].address, rig["stores"]["r2"])
    k = peer.welcome.next_step
    peer.close()
    time.sleep(0.3)  # let the coordinator see the disconnect
    return k


def _honest_step_is_ok(rig) -> None:
    """The service kept serving: an honest r2 (the real client) and r1 finish a step ``ok``."""
    r2 = PmpcClient(rig["stores"]["r2"], rig["coord"].address)
    try:
        assert r2.wait_connected(20)
        for _ in range(3):
            k = _next_step_of(r2)
            out: dict = {}
            t = _r1_step(rig, k, out)
            m = r2.model
            o2 = r2.step(k, m.slice.contribution(m.local_state(0.65, m.slice.v_set)), time.monotonic() + 15)
            t.join(20)
            if o2.status is LinkStatus.OK and out["r1"].status is LinkStatus.OK:
                return
        raise AssertionError((o2, out))
    finally:
        r2.close()


def _next_step_of(client: PmpcClient) -> int:
    conn = client._conn
    return max(conn.welcome.next_step, conn.side.last_closed_step + 1)


def _misbehave(rig, act, expected_codes: set[str]) -> None:
    coord = rig["coord"]
    k = _next_step(rig)
    r2 = CryptoRobot(coord.address, rig["stores"]["r2"])
    out: dict = {}
    try:
        t = _r1_step(rig, k, out)
        err = act(r2, k)
        assert isinstance(err, Error) and err.code in expected_codes, err
        t.join(20)
        assert out["r1"].status in (LinkStatus.OK, LinkStatus.DEGRADED, LinkStatus.LATE), out
    finally:
        r2.close()
    deadline = time.monotonic() + 10
    while f"peer={r2.local}" not in coord.log_text() or "peer_refused" not in coord.log_text():
        assert time.monotonic() < deadline, coord.log_text()[-2000:]
        time.sleep(0.05)
    assert any("peer_refused" in line and r2.local in line and f"code={err.code}" in line
               for line in coord.log_text().splitlines())
    assert coord.proc.poll() is None
    _honest_step_is_ok(rig)


def _until(r2: CryptoRobot, kind):
    while True:
        msg = r2.recv()
        if msg is None or isinstance(msg, (kind, Error)):
            return msg


def test_replayed_round_answer_is_refused(rig):
    def act(r2, k):
        r2.send(r2.contribution(k))
        req = _until(r2, RoundRequest)
        ans = r2.answer(req)
        r2.send(ans)
        r2.send(ans)  # the same answer again
        return _until(r2, Error)
    _misbehave(rig, act, {"replay", "unexpected"})


def test_answer_for_a_round_not_asked_is_refused(rig):
    def act(r2, k):
        r2.send(r2.contribution(k))
        req = _until(r2, RoundRequest)
        ans = r2.answer(req)
        r2.send(RoundAnswer(fleet_id=ans.fleet_id, step=ans.step, round=req.round + 1, mu_plus=ans.mu_plus,
                            s=ans.s, converged=ans.converged))
        return _until(r2, Error)
    _misbehave(rig, act, {"out_of_order"})


def test_answer_for_another_step_is_refused(rig):
    def act(r2, k):
        r2.send(r2.contribution(k))
        req = _until(r2, RoundRequest)
        ans = r2.answer(req)
        r2.send(RoundAnswer(fleet_id=ans.fleet_id, step=k + 1, round=req.round, mu_plus=ans.mu_plus,
                            s=ans.s, converged=ans.converged))
        return _until(r2, Error)
    _misbehave(rig, act, {"out_of_order"})


def test_contribution_replayed_after_its_step_closed_is_refused(rig):
    def act(r2, k):
        first = r2.contribution(k)
        r2.send(first)
        while (msg := _until(r2, (RoundRequest, StepResult))) is not None and isinstance(msg, RoundRequest):
            r2.send(r2.answer(msg))
        assert isinstance(msg, StepResult) and msg.step == k, msg
        r2.send(first)  # the recorded contribution, replayed into the next step
        return _until(r2, Error)
    _misbehave(rig, act, {"replay"})


def _issued(ca_dir) -> Issued:
    cert = x509.load_pem_x509_certificate((ca_dir / "ca.pem").read_bytes())
    key = serialization.load_pem_private_key((ca_dir / "ca.key").read_bytes(), None)
    return Issued(cert, key)


@pytest.mark.parametrize("which", ["foreign_ca", "unknown_robot", "expired"])
def test_wrong_certificate_is_refused_and_the_others_are_served(rig, which):
    coord, tmp = rig["coord"], rig["tmp"]
    store = rig["stores"]["r2"]
    if which == "foreign_ca":
        issued = issue_client_cert(create_ca("platoon2-robot"), "platoon2-robot", "r2")
    elif which == "unknown_robot":
        issued = issue_client_cert(_issued(rig["result"].ca_dir), "platoon2-robot", "r9")
    else:
        issued = issue_client_cert(_issued(rig["result"].ca_dir), "platoon2-robot", "r2", days=1,
                                   now=dt.datetime.now(dt.timezone.utc) - dt.timedelta(days=3))
    write_cert(tmp / f"{which}.crt", issued.cert)
    write_key(tmp / f"{which}.key", issued.key)
    ctx = client_context(store.tls_paths["ca"], tmp / f"{which}.crt", tmp / f"{which}.key")
    try:
        peer = RawRobot(coord.address, ctx, SNI)
        peer.send(Join(fleet_id="platoon2-robot", robot="r2", key_fingerprint=store.fingerprint))
        reply = peer.recv()
        local = peer.local
    except (ssl.SSLError, ConnectionError) as exc:  # TLS 1.3: refusal may surface on send or recv
        reply, local = exc, None
    assert reply is None or isinstance(reply, (ssl.SSLError, ConnectionError)) or \
        (isinstance(reply, Error) and reply.code == "identity"), reply
    deadline = time.monotonic() + 10
    want = "TLS handshake failed" if which != "unknown_robot" else "code=identity"
    while not [ln for ln in coord.log_text().splitlines() if "peer_refused" in ln and want in ln
               and (local is None or local in ln)]:
        assert time.monotonic() < deadline, coord.log_text()[-2000:]
        time.sleep(0.05)
    assert coord.proc.poll() is None
    _honest_step_is_ok(rig)
