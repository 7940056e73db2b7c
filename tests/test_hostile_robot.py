"""Tampered ciphertexts reaching a robot through a real coordinator-robot exchange.

A real coordinator (:class:`coordinator.service.CoordinatorService`) serves a
2-robot fleet; robot r1 talks to it directly, robot r2 through a
man-in-the-middle that terminates r2's TLS with the coordinator's own server
certificate and re-connects upstream with r2's client certificate (an
attacker who owns the cloud host holds both ends). When armed it rewrites
the ciphertext of the next ``RoundRequest`` to r2:

- ``zero`` / ``n_squared``: out of range (``c = 0``, ``c = n**2``);
- ``non_unit``: ``c * p mod n**2`` (shares the factor ``p`` with ``n``);
- ``bit_flip``: one bit of the real ciphertext flipped (the plaintext is
  then a random residue: the guard fields catch it);
- ``slot_overflow``: a *well-formed* homomorphic change that pushes slot 0
  of the real ``mu~`` into its guard bits (``c * (1+n)**(2**value_bits)``);
- ``replay_request``: the same ``RoundRequest`` delivered twice;
- ``rerandomise``: the real result times a fresh ``r^n`` (same plaintext,
  other randomness): what any ciphertext of the coordinator's choice looks
  like to the robot. Before sealed randomness a step's first round was
  decrypted blindly, so this passed there (the first-round decryption
  oracle); now every round is checked;
- ``blob_flip`` / ``blob_strip`` / ``blob_replay`` / ``blob_drop``: the
  sealed randomness r1 sent r2 for the round, bit-flipped, emptied (a
  downgrade to blind decryption), the previous step's, or left out.

Each time r2 must refuse (an ``Error`` frame with code ``bad_ciphertext``,
``invalid_field`` for a missing blob,
no ``RoundAnswer`` for that round, no ``mu`` returned to its control loop),
the coordinator must close that step degraded for r1 and keep serving: r2
reconnects and the next step is ``ok`` for both. The unarmed proxy is the
control (steps are ``ok`` through it), and the one attack the robots
*cannot* detect, a small well-formed change of ``mu~`` inside the slot
bounds, is shown to be accepted (it is in the threat model).
"""

from __future__ import annotations

import asyncio
import threading
import time

import numpy as np
import pytest

from coordinator.bundle import load_fleet_bundle
from hw_config import bundled
from onboard.pmpc_client import PmpcClient
from onboard.supervisor import LinkStatus
from pmpc.crypto.keystore import load_robot_store
from pmpc.crypto.tls import client_context
from pmpc.provision import fleet_server_name, provision
from pmpc.wire.framing import FrameDecoder, encode_frame
from pmpc.wire.messages import Error, RoundAnswer, RoundRequest, decode_message, encode_message
from tests.test_coordinator_service import ServiceThread
from tests.test_packed_crypto import fixed_key, fixed_keys

FLEET2 = bundled("fleets/platoon2-robot.yaml")
SNI = fleet_server_name("platoon2-robot")
#: 2048 bits: the deployed half-decryption layout, where robots track (and so check) every
#: result; a 1024-bit key's blocks do not fit below p, and full-mode results are CRT-decrypted
#: unchecked (only the guard bits catch a tampered one).
KEY_BITS = 2048


class Mitm:
    """TLS man-in-the-middle for one robot, with an armable RoundRequest rewriter."""

    def __init__(self, bundle_dir, upstream: str, robot_store) -> None:
        fb = load_fleet_bundle(bundle_dir)
        self.n = int(robot_store.private_key.public_key.n)  # the robot's own key: its blocks are under it
        self.p = int(robot_store.private_key.p)
        self.value_bits = fb.layout.value_bits
        self.server_ctx = fb.ssl_context()
        t = robot_store.tls_paths
        self.client_ctx = client_context(t["ca"], t["cert"], t["key"])
        self.upstream = upstream.split(":")
        self.mode: str | None = None
        self.last_blobs: tuple[bytes, ...] = ()  # the last round-1 blobs relayed untouched
        self.tampered: list[RoundRequest] = []
        self.from_robot: list = []
        self.loop = asyncio.new_event_loop()
        ready = threading.Event()
        threading.Thread(target=self._main, args=(ready,), daemon=True).start()
        assert ready.wait(10)

    def _main(self, ready: threading.Event) -> None:
        asyncio.set_event_loop(self.loop)
        server = self.loop.run_until_complete(
            asyncio.start_server(self._accept, "127.0.0.1", 0, ssl=self.server_ctx))
        self.address = "127.0.0.1:%d" % server.sockets[0].getsockname()[1]
        ready.set()
        self.loop.run_forever()

    def arm(self, mode: str) -> None:
        self.mode = mode

    async def _accept(self, r_reader, r_writer) -> None:
        try:
            u_reader, u_writer = await asyncio.open_connection(
                self.upstream[0], int(self.upstream[1]), ssl=self.client_ctx, server_hostname=SNI)
        except OSError:
            r_writer.close()
            return
        await asyncio.gather(self._pump(u_reader, r_writer, self._down), self._pump(r_reader, u_writer, self._up),
                             return_exceptions=True)
        for w in (r_writer, u_writer):
            w.close()

    async def _pump(self, reader, writer, on_body) -> None:
        dec = FrameDecoder()
        while True:
            data = await reader.read(1 << 16)
            if not data:
                writer.close()
                return
            dec.feed(data)
            while (body := dec.next_body()) is not None:
                for out in on_body(body):
                    writer.write(encode_frame(out))

    def _up(self, body: bytes) -> list[bytes]:
        self.from_robot.append(decode_message(body))
        return [body]

    def _down(self, body: bytes) -> list[bytes]:
        msg = decode_message(body)
        if not isinstance(msg, RoundRequest) or self.mode is None:
            if isinstance(msg, RoundRequest) and msg.round == 1:
                self.last_blobs = msg.sealed
            return [body]
        mode, self.mode = self.mode, None
        if mode == "replay_request":  # the same request again, right behind the original
            self.tampered.append(msg)
            return [body, body]
        c, sealed = msg.ciphertexts[0], msg.sealed
        if mode.startswith("blob_"):
            blob = msg.sealed[0]
            sealed = {"blob_flip": (blob[:40] + bytes([blob[40] ^ 4]) + blob[41:],), "blob_strip": (b"",),
                      "blob_replay": self.last_blobs, "blob_drop": ()}[mode]
        else:
            c = self.tamper(mode, c)
        bad = RoundRequest(fleet_id=msg.fleet_id, step=msg.step, round=msg.round, width=msg.width,
                           ciphertexts=(c,) + msg.ciphertexts[1:], y=msg.y, deadline_ms=msg.deadline_ms,
                           sealed=sealed)
        self.tampered.append(bad)
        return [encode_message(bad)]

    def tamper(self, mode: str, c: int) -> int:
        n, n2 = self.n, self.n * self.n
        p = self.p
        return {"zero": lambda: 0, "n_squared": lambda: n2, "non_unit": lambda: c * p % n2,
                "bit_flip": lambda: c ^ (1 << 1400),
                "slot_overflow": lambda: c * pow(1 + n, 1 << self.value_bits, n2) % n2,
                "rerandomise": lambda: c * pow(0x1234567 + len(self.tampered), n, n2) % n2,
                "small_shift": lambda: c * pow(1 + n, 1 << 20, n2) % n2}[mode]()

    def stop(self) -> None:
        self.loop.call_soon_threadsafe(self.loop.stop)


@pytest.fixture(scope="module")
def rig(tmp_path_factory):
    result = provision(FLEET2, tmp_path_factory.mktemp("mitm") / "fleet", keypairs=fixed_keys(KEY_BITS, 2))
    svc = ServiceThread([result.coordinator_dir], step_budget_ms=5000)
    stores = {n: load_robot_store(d) for n, d in result.robot_dirs.items()}
    mitm = Mitm(result.coordinator_dir, svc.address, stores["r2"])
    clients = [PmpcClient(stores["r1"], svc.address),
               PmpcClient(stores["r2"], mitm.address, server_name=SNI, backoff_s=(0.05, 0.2))]
    assert all(c.wait_connected(10) for c in clients)
    state = {"k": 0, "clients": clients, "mitm": mitm, "svc": svc}
    yield state
    for c in clients:
        c.close()
    mitm.stop()
    svc.stop()


def _step(rig) -> list:
    """One step of both robots (thesis start state); returns their outcomes."""
    k = rig["k"]
    rig["k"] += 1
    outs: list = [None, None]

    def go(i: int) -> None:
        c = rig["clients"][i]
        m = c.model
        s = m.local_state(None if i == 0 else 0.65, m.slice.v_set)
        outs[i] = c.step(k, m.slice.contribution(s), time.monotonic() + 10)

    ts = [threading.Thread(target=go, args=(i,)) for i in range(2)]
    [t.start() for t in ts]
    [t.join(30) for t in ts]
    return outs


def _errors(mitm, timeout_s: float = 5.0) -> list:
    """The Error frames r2 sent, waiting for the first to cross the proxy.

    r2's control loop learns of the refusal when its connection drops, which
    can be before the proxy has relayed the Error frame written just before.
    """
    deadline = time.monotonic() + timeout_s
    while True:
        errors = [m for m in mitm.from_robot if isinstance(m, Error)]
        if errors or time.monotonic() > deadline:
            return errors
        time.sleep(0.02)


def _ready(rig) -> None:
    """Both robots joined and ready for the next step (r2 reconnects after a refusal)."""
    assert all(c.wait_connected(10) for c in rig["clients"])
    for _ in range(5):  # a step right after a reconnect may be refused as before its Welcome's next_step
        outs = _step(rig)
        if all(o.status is LinkStatus.OK for o in outs):
            return
        time.sleep(0.2)
    raise AssertionError([o.status for o in outs])


def test_untampered_exchange_through_the_proxy_is_ok(rig):
    _ready(rig)
    outs = _step(rig)
    assert all(o.status is LinkStatus.OK and o.mu is not None for o in outs)
    assert any(isinstance(m, RoundAnswer) for m in rig["mitm"].from_robot)


@pytest.mark.parametrize("mode", ["zero", "n_squared", "non_unit", "bit_flip", "slot_overflow", "rerandomise",
                                  "blob_flip", "blob_strip", "blob_replay", "blob_drop"])
def test_tampered_round_ciphertext_is_refused_and_never_acted_on(rig, mode):
    mitm = rig["mitm"]
    _ready(rig)
    mitm.from_robot.clear()
    mitm.arm(mode)
    outs = _step(rig)
    bad = mitm.tampered[-1]
    assert mitm.mode is None and (bad.step, bad.round) == (rig["k"] - 1, 1)
    r1, r2 = outs
    assert r2.status is not LinkStatus.OK and r2.mu is None  # the control loop gets nothing to apply
    assert r1.status is LinkStatus.DEGRADED and "r2" in r1.timings["reason"]
    errors = _errors(mitm)
    expected = "invalid_field" if mode == "blob_drop" else "bad_ciphertext"
    assert errors and errors[0].code == expected, mitm.from_robot
    assert not [m for m in mitm.from_robot if isinstance(m, RoundAnswer) and m.step == bad.step]
    _ready(rig)  # the coordinator kept serving: r2 rejoins, both ok again


def test_every_round_of_r2_is_tracked_from_its_pair_key(rig):
    """r2 holds the pair key (r1 -> r2): not one of its results costs a half decryption."""
    _ready(rig)
    tracker = rig["clients"][1].rounds.trackers[1]
    assert rig["clients"][1].rounds.sealing and tracker.full == 0 and tracker.first_tracked > 3


def test_replayed_round_request_is_refused_by_the_robot(rig):
    mitm = rig["mitm"]
    _ready(rig)
    mitm.from_robot.clear()
    mitm.arm("replay_request")
    r1, r2 = _step(rig)
    req = mitm.tampered[-1]
    assert r2.status is not LinkStatus.OK and r2.mu is None
    assert r1.status in (LinkStatus.OK, LinkStatus.DEGRADED)
    answers = [m for m in mitm.from_robot if isinstance(m, RoundAnswer) and m.step == req.step]
    assert len(answers) == 1  # the original was answered, the copy never
    errors = _errors(mitm)
    assert errors and errors[0].code == "replay", mitm.from_robot
    _ready(rig)


def test_well_formed_small_change_of_mu_tilde_is_not_detectable(rig):
    """The limit of what the robots can check (threat model): a small, in-range change is accepted."""
    mitm = rig["mitm"]
    _ready(rig)
    mitm.from_robot.clear()
    mitm.arm("small_shift")
    outs = _step(rig)
    assert mitm.tampered and all(o.status is LinkStatus.OK for o in outs)
    assert not [m for m in mitm.from_robot if isinstance(m, Error)]
