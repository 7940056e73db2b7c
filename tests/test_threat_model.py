"""The "cannot" rows of the threat model (docs/threat-model.md), on real provisioned fleets.

Each test backs one row of the table in docs/threat-model.md (named there):

- robot i's key decrypts none of robot j's columns, contributions or results,
  while the owner's key does (positive control); a robot without the pair key
  cannot open a sealed blob meant for another robot;
- a key statement the coordinator relays that is not signed by the fleet
  CA, is older than one known, re-uses a serial, is for another fleet, or
  names another key for the robot itself is refused by the robot (through
  :class:`onboard.peer_keys.PeerKeys`, and through a real
  :class:`onboard.pmpc_client.PmpcClient`), and the robot keeps encrypting
  to the CA-signed key;
- a network attacker's server certificate from another CA, for the fleet's
  server name, is refused by the robot's TLS context;
- a passphrase-sealed store holds neither the Paillier key nor the X25519
  key in any encoding (the same search finds both in an unsealed store),
  and what it does hold in the clear: the TLS client key;
- a public shift ``g^D`` of a result passes the tracker's check and un-clips
  the robot's answer (a limit, shown so the threat model's claim is backed), while
  a shift with randomness is refused.

The fleet is ``platoon4-robot`` with four fixed 1024-bit keys (half mode:
robots track and check every result).
"""

from __future__ import annotations

import base64
import collections

import numpy as np
import pytest
from cryptography.hazmat.primitives import serialization

from coordinator.affine import EncryptedAffineMap
from coordinator.bundle import load_fleet_bundle
from hw_config import bundled
from onboard.peer_keys import PeerKeys
from onboard.pmpc_client import PmpcClient, _Refuse
from onboard.rounds import RobotRounds, own_inverses
from pmpc.crypto.key_statement import StatementError, sign_statement, verify_statement, ca_public_key
from pmpc.crypto.keystore import KeyStoreError, int_to_b64, load_robot_store
from pmpc.crypto.paillier_raw import RawPrivateKey
from pmpc.crypto.pool import ObfuscatorPool
from pmpc.crypto.sealed import SealError, new_x25519
from pmpc.crypto.tls import create_ca
from pmpc.crypto.tracked import TrackingError
from pmpc.dualstep import robot_update
from pmpc.errors import UserError
from pmpc.provision import provision, robot_model
from pmpc.wire.packed import KIND_RESULT, CiphertextError, PackedCiphertext, key_fingerprint, pack_signed
from tests.conftest import int_byte_forms
from tests.test_packed_crypto import fixed_key, fixed_keys

FLEET4 = bundled("fleets/platoon4-robot.yaml")
FLEET2 = bundled("fleets/platoon2-robot.yaml")
NAMES = ("r1", "r2", "r3", "r4")


class Robot:
    """What robot ``name``'s client builds from its store (as :class:`PmpcClient` does)."""

    def __init__(self, store) -> None:
        self.store = store
        self.model = m = robot_model(store.model)
        self.key = RawPrivateKey(store.public_key, store.private_key)
        self.pool = ObfuscatorPool(self.key, 4)
        self.peer_keys = PeerKeys(store, m, self.key, self.pool, 4)
        for pool in self.peer_keys.pools():
            pool.fill()
        self.rounds = RobotRounds(m.index, m.layout, self.key, m.eta * m.slice.G, self.pool,
                                  inverses=own_inverses(m), sealer=self.peer_keys.sealer(),
                                  peers=self.peer_keys.peers)


@pytest.fixture(scope="module")
def fleet(tmp_path_factory):
    out = tmp_path_factory.mktemp("threat") / "fleet"
    provision(FLEET4, out, keypairs=fixed_keys(1024, 4))
    fb = load_fleet_bundle(out / "coordinator")
    robots = [Robot(load_robot_store(out / "robots" / name)) for name in NAMES]
    assert fb.layout.mode == "half" and all(r.rounds.sealing for r in robots)
    yield out, fb, robots
    for r in robots:
        r.key.close()


def _signed_slots(m: int, n: int, count: int, width: int) -> tuple[list[int], int]:
    """Peel ``count`` signed slots off the plaintext ``m`` (signed mod ``n``); returns them and the rest.

    An honest column or contribution leaves rest 0 (its packed value is
    ``sum_k v_k 2^(width k)`` with small signed ``v_k``).
    """
    v = m if m < n // 2 else m - n
    slots = []
    for _ in range(count):
        s = v % (1 << width)
        s -= (1 << width) if s >= 1 << (width - 1) else 0
        slots.append(s)
        v = (v - s) >> width
    return slots, v


def _states():
    """Local states of the four robots (leader [v, 1], followers [gap, v, 1]): arbitrary, in range."""
    return [np.array([0.61, 1.0]), np.array([0.66, 0.74, 1.0]), np.array([0.72, 0.70, 1.0]),
            np.array([0.69, 0.77, 1.0])]


# --------------------------------------------------------------------------- (a) one key per robot

def test_robot_i_key_decrypts_no_column_of_robot_j_block(fleet):
    """Every column of ``columns.bin``: its block owner's key gives ``eta H_mu`` (control), every
    other robot's key gives a value that is not a packed column (bits above the last slot)."""
    _, fb, robots = fleet
    lay = fb.layout
    from pmpc.control.qp import build_qp
    from pmpc.provision import _params
    from hw_config import load_fleet

    qp = build_qp(_params(load_fleet(FLEET4)))
    eta_H = qp.eta * qp.H_mu
    tried = collections.Counter()
    for (b, j), c in fb.columns.items():
        rows = list(lay.blocks[b].rows)
        owner = lay.blocks[b].owner
        for i, r in enumerate(robots):
            m = int(r.key.decrypt_crt(c, parallel=False))
            slots, rest = _signed_slots(m, int(r.key.n), len(rows), lay.slot_width)
            if i == owner:
                assert rest == 0
                np.testing.assert_allclose(np.ldexp(np.array(slots, float), -lay.h_frac_bits), eta_H[rows, j],
                                           atol=2e-14)
            else:
                assert rest != 0, (b, j, i)
                assert int(r.key.decrypt_half(c)) != int(robots[owner].key.decrypt_half(c))
            tried[i == owner] += 1
    assert tried[True] == len(fb.columns) and tried[False] == 3 * len(fb.columns)


def test_robot_i_key_decrypts_no_contribution_to_robot_j_block(fleet):
    """Each robot's contributions (fresh packed encryptions, as the client makes them): only the
    block owner's key decodes the share ``eta G_j s_j``; every other key, the sender's own
    included for a share of the next robot's block, does not."""
    _, fb, robots = fleet
    lay = fb.layout
    foreign = set()
    for j, (r, s) in enumerate(zip(robots, _states())):
        share = r.model.eta * r.model.slice.G @ s
        cts = r.rounds.contributions(s, step=7)
        assert [ct.block for ct in cts] == r.rounds.contrib_blocks
        for ct in cts:
            rows = list(lay.blocks[ct.block].rows)
            owner = lay.blocks[ct.block].owner
            assert ct.fingerprint == key_fingerprint(robots[owner].key.n)
            if owner != j:
                foreign.add((j, owner))
            for i, other in enumerate(robots):
                m = int(other.key.decrypt_crt(ct.value, parallel=False))
                slots, rest = _signed_slots(m, int(other.key.n), len(rows), lay.slot_width)
                if i == owner:  # control: the owner reads the share (the predecessor's, for a follower)
                    assert rest == 0
                    np.testing.assert_allclose(np.ldexp(np.array(slots, float), -lay.frac_bits), share[rows],
                                               atol=2.0 ** -lay.frac_bits)
                else:
                    assert rest != 0, (j, ct.block, i)
    assert foreign == {(0, 1), (1, 2), (2, 3)}  # r1 -> r2, r2 -> r3, r3 -> r4 (two blocks each)


def test_only_the_owner_opens_a_sealed_blob(fleet):
    """The randomness r1 seals for r2's block: r2 opens it (control); r3 and r4 hold no pair key
    for it, and r2's pair key with r3 does not open r1's blob for r2 moved to r3."""
    _, fb, robots = fleet
    r1, r2, r3, r4 = robots
    r1.rounds.contributions(_states()[0], step=9)
    sealed = [(b, x) for b, x in zip(r1.rounds.contrib_blocks, r1.rounds.sealed_out) if x]
    assert len(sealed) == 2  # one per block of r2 (half mode splits r2's duals over two)
    b, blob = sealed[0]
    assert fb.layout.blocks[b].owner == 1
    assert 0 < r2.rounds.sealer.open(9, b, 0, blob) < r2.key.n2  # control
    for other in (r3, r4):
        with pytest.raises(SealError):
            other.rounds.sealer.open(9, b, 0, blob)
    with pytest.raises(SealError):  # r3 opening "from r2" (a pair key it has) a blob r1 sealed for r2
        r3.rounds.sealer.open(9, b, 1, blob)


def _step(fb, robots, step):
    """Every robot contributes to ``step``; returns the coordinator map and each owner's relay."""
    amap = EncryptedAffineMap(fb.layout, list(fb.bundle.keys.moduli(fb.vehicles)), fb.columns, window=4)
    by_block, blobs = collections.defaultdict(list), {}
    for r, s in zip(robots, _states()):
        for ct, blob in zip(r.rounds.contributions(s, step), r.rounds.sealed_out):
            by_block[ct.block].append(ct.value)
            blobs[(ct.block, r.model.index)] = blob
    amap.begin_step(by_block)
    return amap, {r.model.index: [blobs[k] for k in r.rounds.sealed_from] for r in robots}


def test_the_decryption_oracle_is_confined_to_a_robot_own_rows(fleet):
    """A result of robot j's block is under j's key: robot i refuses it on the wire (fingerprint),
    and, relabelled as its own block's result, its tracker refuses it (not the honest result)."""
    _, fb, robots = fleet
    lay = fb.layout
    amap, relay = _step(fb, robots, 11)
    try:
        y = np.zeros(lay.n_mu)
        k = lay.quantize_y(y)
        results = amap.apply(y)
        r3 = robots[2]
        r3.rounds.receive_sealed(11, relay[2])
        own_b, foreign_b = r3.rounds.own_blocks[0], robots[1].rounds.own_blocks[0]  # r3's and r2's blocks
        wire = PackedCiphertext(KIND_RESULT, foreign_b, 0, key_fingerprint(robots[1].key.n),
                                int(results[foreign_b])).to_bytes(lay.key_bits)
        with pytest.raises(CiphertextError):  # under another key: refused before any decryption
            PackedCiphertext.from_bytes(wire, int(r3.key.n), lay, KIND_RESULT)
        for c in (results[foreign_b], results[foreign_b] % r3.key.n2):
            with pytest.raises((TrackingError, CiphertextError)):
                r3.rounds.decrypt_block(own_b, int(c), k, 11)
        honest = r3.rounds.decrypt_block(own_b, int(results[own_b]), k, 11)  # control
        np.testing.assert_array_equal(honest, lay.decode_result(own_b, int(r3.key.decrypt_half(results[own_b]))))
    finally:
        amap.close()


# --------------------------------------------------------------------------- key statements

def _ca_key(out):
    return serialization.load_pem_private_key((out / "ca" / "ca.key").read_bytes(), None)


def _statement(ca_key, fleet_id, robot, index, n, serial, x25519=None):
    return sign_statement(ca_key, fleet_id=fleet_id, robot=robot, index=index, n=n,
                          x25519=x25519 or new_x25519()[1], serial=serial)


def test_the_robot_refuses_key_statements_the_fleet_ca_did_not_sign_or_that_go_back(fleet):
    """r2 encrypts its share of r3's block to r3's key: the coordinator relays statements, r2 takes
    only CA-signed, newer ones for other robots, and keeps encrypting to the key in force."""
    out, fb, robots = fleet
    store = robots[1].store
    fleet_id = store.info.fleet_id
    ca = _ca_key(out)
    peers = PeerKeys(store, robots[1].model, robots[1].key, robots[1].pool, 2)
    n3 = int(peers.peers[2][0].n)
    new_n = int(fixed_key(1024, 9)[0].n)
    foreign_ca = create_ca(fleet_id).key
    original = [b for b in store.statements if verify_statement(b, ca_public_key(store.tls_paths["ca"].read_bytes()),
                                                                fleet_id).index == 2]
    refused = {
        "signed by another CA": _statement(foreign_ca, fleet_id, "r3", 2, new_n, 5),
        "another fleet's": _statement(ca, "other-fleet", "r3", 2, new_n, 5),
        "another key for r2 itself": _statement(ca, fleet_id, "r2", 1, new_n, 5),
    }
    good = _statement(ca, fleet_id, "r3", 2, new_n, 5)
    flipped = bytearray(good)
    flipped[20] ^= 1
    refused["altered after signing"] = bytes(flipped)
    for what, blob in refused.items():
        with pytest.raises(StatementError):
            peers.accept([blob], 5)
        assert int(peers.peers[2][0].n) == n3, what
    # control: a CA-signed re-key of r3 is taken, and r2 encrypts to the new key from then on
    assert peers.accept([good], 5) is True and int(peers.peers[2][0].n) == new_n
    later = {
        "the retired key (serial 0)": original[0],
        "an older serial": _statement(ca, fleet_id, "r3", 2, n3, 4),
        "the same serial, another key": _statement(ca, fleet_id, "r3", 2, n3, 5),
    }
    for what, blob in later.items():
        with pytest.raises(StatementError):
            peers.accept([blob], 5)
        assert int(peers.peers[2][0].n) == new_n, what


def test_a_real_client_drops_a_coordinator_relaying_a_forged_key(fleet):
    """The client's handler of Welcome/KeyUpdate statements refuses (drops the connection) and its
    rounds keep the CA-signed key of r3."""
    out, fb, robots = fleet
    store = robots[1].store
    client = PmpcClient(store, "127.0.0.1:9", pool_size=2)
    try:
        n3 = int(client.rounds.peers[2][0].n)
        forged = _statement(create_ca(store.info.fleet_id).key, store.info.fleet_id, "r3", 2,
                            int(fixed_key(1024, 9)[0].n), 7)
        with pytest.raises(_Refuse, match="key statement refused"):
            client._take_keys([forged], 7)
        assert int(client.rounds.peers[2][0].n) == n3
        cts = client.rounds.contributions(_states()[1], step=1)
        assert [ct.fingerprint for ct in cts] == [key_fingerprint(robots[lay_owner].key.n)
                                                  for lay_owner in (fb.layout.blocks[b].owner
                                                                    for b in client.rounds.contrib_blocks)]
    finally:
        client.close()  # its loop thread would go on reconnecting (and logging) past the test


# --------------------------------------------------------------------------- a network attacker

def _handshake(server_ctx, client_ctx, server_name):
    """One TLS handshake on loopback; the client's outcome (its error, or None)."""
    import socket
    import ssl
    import threading

    listener = socket.create_server(("127.0.0.1", 0))
    port = listener.getsockname()[1]

    def serve():
        conn, _ = listener.accept()
        conn.settimeout(30)
        try:
            with server_ctx.wrap_socket(conn, server_side=True) as tls:
                tls.sendall(b"welcome")
        except (ssl.SSLError, OSError):
            pass

    thread = threading.Thread(target=serve)
    thread.start()
    try:
        with socket.create_connection(("127.0.0.1", port), timeout=30) as raw:
            with client_ctx.wrap_socket(raw, server_hostname=server_name) as tls:
                return tls.recv(7)
    except (ssl.SSLError, OSError) as exc:
        return exc
    finally:
        thread.join()
        listener.close()


def test_a_robot_refuses_a_coordinator_impersonated_with_another_ca(fleet, tmp_path):
    """A network attacker with a server certificate for the fleet's server name from its own CA:
    the robot's TLS context (from its store) refuses it; the real coordinator certificate is the
    control. (Clients without a fleet certificate: tests/test_tls.py.)"""
    import ssl

    from pmpc.crypto.tls import client_context, issue_server_cert, server_context, write_cert, write_key
    from pmpc.provision import fleet_server_name

    out, fb, robots = fleet
    store = robots[1].store
    t = store.tls_paths
    client = client_context(t["ca"], t["cert"], t["key"])
    sni = fleet_server_name(store.info.fleet_id)
    rogue_ca = create_ca(store.info.fleet_id)
    rogue = issue_server_cert(rogue_ca, store.info.fleet_id, names=[sni])
    write_cert(tmp_path / "rogue.pem", rogue.cert)
    write_key(tmp_path / "rogue.key", rogue.key)
    write_cert(tmp_path / "rogue-ca.pem", rogue_ca.cert)
    c = out / "coordinator" / "tls"
    honest = server_context(c / "ca.pem", c / "server.pem", c / "server.key")
    assert _handshake(honest, client, sni) == b"welcome"  # control
    result = _handshake(server_context(tmp_path / "rogue-ca.pem", tmp_path / "rogue.pem", tmp_path / "rogue.key"),
                        client, sni)
    assert isinstance(result, ssl.SSLCertVerificationError), result


# --------------------------------------------------------------------------- a stolen robot

def _secret_forms(v: int) -> list[bytes]:
    raw = v.to_bytes((v.bit_length() + 7) // 8, "big")
    return [str(v).encode(), format(v, "x").encode(), int_to_b64(v).encode(), base64.b64encode(raw),
            raw, raw[::-1]] + int_byte_forms(v)


def _x25519_forms(x: bytes) -> list[bytes]:
    return [x, x.hex().encode(), base64.b64encode(x), base64.urlsafe_b64encode(x).rstrip(b"=")]


@pytest.fixture(scope="module")
def stolen(tmp_path_factory):
    tmp = tmp_path_factory.mktemp("stolen")
    provision(FLEET2, tmp / "sealed", keypairs=fixed_keys(1024, 2), passphrase="correct horse")
    provision(FLEET2, tmp / "plain", keypairs=fixed_keys(1024, 2))
    return tmp


def _holders(directory, forms) -> set[str]:
    return {str(p.relative_to(directory)) for p in directory.rglob("*") if p.is_file()
            for f in forms if f in p.read_bytes()}


@pytest.mark.parametrize("i", [0, 1])
def test_a_stolen_sealed_store_without_the_passphrase_holds_neither_key(stolen, i):
    """Every byte of every file of the sealed store is searched for the Paillier factors and the
    X25519 private key; the unsealed store of the same keys is the positive control."""
    name = ("r1", "r2")[i]
    sealed, plain = stolen / "sealed" / "robots" / name, stolen / "plain" / "robots" / name
    with pytest.raises(KeyStoreError, match="passphrase"):
        load_robot_store(sealed)
    with pytest.raises(KeyStoreError, match="wrong passphrase"):
        load_robot_store(sealed, "Correct horse")
    _, sk = fixed_key(1024, i)
    paillier = [f for v in (sk.p, sk.q) for f in _secret_forms(int(v))]
    x25519 = _x25519_forms(load_robot_store(sealed, "correct horse").x25519_private)
    assert load_robot_store(plain).x25519_private != load_robot_store(sealed, "correct horse").x25519_private
    x25519_plain = _x25519_forms(load_robot_store(plain).x25519_private)
    assert _holders(sealed, paillier) == set() and _holders(sealed, x25519) == set()
    assert "paillier.jwk" in _holders(plain, paillier)  # control: the same search finds them unsealed
    assert _holders(plain, x25519_plain) == {"x25519.json"}


def test_a_stolen_sealed_store_does_not_give_the_robot_tls_identity(stolen):
    """A sealed store's TLS client key is PKCS#8-encrypted with the passphrase: without it a thief
    cannot even connect as the robot; with it (positive control) the key matches the certificate."""
    import ssl

    from pmpc.crypto.tls import client_context

    d = stolen / "sealed" / "robots" / "r2"
    pem = (d / "tls" / "key.pem").read_bytes()
    assert b"ENCRYPTED PRIVATE KEY" in pem
    with pytest.raises(TypeError):  # "Password was not given but private key is encrypted"
        serialization.load_pem_private_key(pem, None)
    with pytest.raises(ValueError):
        serialization.load_pem_private_key(pem, b"wrong")
    with pytest.raises((UserError, ssl.SSLError)):
        client_context(d / "tls" / "ca.pem", d / "tls" / "cert.pem", d / "tls" / "key.pem", b"wrong")
    store = load_robot_store(d, "correct horse")
    key = serialization.load_pem_private_key(pem, store.tls_password)
    from cryptography import x509

    cert = x509.load_pem_x509_certificate((d / "tls" / "cert.pem").read_bytes())
    pub = serialization.PublicFormat.SubjectPublicKeyInfo
    assert key.public_key().public_bytes(serialization.Encoding.DER, pub) == \
        cert.public_key().public_bytes(serialization.Encoding.DER, pub)
    client_context(store.tls_paths["ca"], store.tls_paths["cert"], store.tls_paths["key"], store.tls_password)


# --------------------------------------------------------------------------- the public shift

def test_a_public_shift_passes_the_tracker_and_unclips_the_answer(fleet):
    """Multiplying r2's result by ``g^D = 1 + D n`` keeps ``x = 1 mod p``: r2's tracker (built from
    its store's ``T_j^-1`` only) accepts it and returns ``mu~ + D``, so the coordinator reads the
    exact negative ``mu~`` behind ``max(0, .)``. Controls: a shift with randomness (an encrypted
    ``D``) and a re-randomised result are refused."""
    _, fb, robots = fleet
    lay = fb.layout
    amap, relay = _step(fb, robots, 13)
    try:
        y = np.zeros(lay.n_mu)  # the cold-start point: mu~ = eta c_mu
        k = lay.quantize_y(y)
        results = amap.apply(y)
        r2 = robots[1].rounds
        key = robots[1].key
        r2.receive_sealed(13, relay[1])
        D, hidden = 4.0, 0
        for b in r2.own_blocks:
            rows = list(lay.blocks[b].rows)
            honest = r2.decrypt_block(b, int(results[b]), k, 13)
            shift = pack_signed([int(D * 2 ** lay.frac_bits)] * len(rows), lay.slot_width) % key.n
            shifted = int(results[b]) * (1 + shift * key.n) % key.n2
            got = r2.decrypt_block(b, shifted, k, 13)  # accepted: no TrackingError
            np.testing.assert_array_equal(got, honest + D)
            clipped = robot_update(honest, y[rows], y[rows], 0.0).mu_plus
            answered = robot_update(got, y[rows], y[rows], 0.0).mu_plus
            assert (clipped[honest < 0] == 0).all()  # the honest answer hides the negative ones
            hidden += int((honest < 0).sum())
            np.testing.assert_allclose(answered - D, honest, rtol=0, atol=1e-15)  # the shifted one does not
            for bad in (int(results[b]) * key.encrypt(shift) % key.n2,
                        int(results[b]) * key.obfuscator() % key.n2):
                with pytest.raises(TrackingError):
                    r2.decrypt_block(b, bad, k, 13)
        assert hidden > 0  # there were negative mu~ to un-clip
    finally:
        amap.close()


# --------------------------------------------------------------------------- what a robot can infer

def test_a_follower_learns_its_predecessors_weights_speed_and_set_point_from_its_own_rows():
    """The "can infer" row of each robot (not a "cannot"): r2's store holds no ciphertext of
    ``eta H_mu``, yet from its own decrypted ``mu~`` (exact, before ``max(0, .)``), the public
    ``y`` of every round and its own slice it learns the leader's term of its rows of ``H_mu``
    along every direction ``y`` moved within a step, fits the leader's weights to it, and reads
    the leader's share of ``c_mu`` (at a round with ``y = 0`` on the leader's columns), hence
    its speed and set-point. Plaintext arithmetic (the decrypted ``mu~`` is the same up to the
    layout's fixed-point scale), the first 20 steps of the reference run."""
    from dataclasses import replace

    from scipy.optimize import least_squares

    from hw_config import load_fleet
    from pmpc.control.closed_loop import run_closed_loop
    from pmpc.control.dual import FISTA_CARRY
    from pmpc.control.qp import build_qp
    from pmpc.provision import _params

    qp = build_qp(_params(load_fleet(FLEET4)))
    eta, i = qp.eta, 1
    rows = qp.groups[i]
    log, step, momentum = [], [0], FISTA_CARRY.new_momentum()

    def step_fn(q, states, mu0, max_iter):
        c = q.c_mu(states)

        def affine(y):  # the coordinator's map; r2 sees y (whole) and mu~ of its rows
            mt = y + eta * (q.H_mu @ y + c)
            log.append((step[0], y.copy(), mt[rows].copy(), states[i].copy(), states[0].copy()))
            return mt
        step[0] += 1
        return FISTA_CARRY.solve(q.H_mu, c, eta, q.params.delta, q.groups, mu0, max_iter, affine=affine,
                                 momentum=momentum, mu_max=q.params.mu_max)

    run_closed_loop(qp, step_fn, steps=20, length_scale=0.05)
    sl = qp.robot_slice(i)  # what r2's store holds
    own = -(sl.E_cols[rows] @ sl.H_inv @ sl.E_cols.T)  # its own term of its rows of H_mu
    # rest = (mu~ - y)/eta - own term y - own share = (leader's term) y + leader's share
    rest = np.array([(mt - y[rows]) / eta - own @ y - (sl.G @ s)[rows] for _, y, mt, s, _ in log])
    Y, S = np.array([e[1] for e in log]), np.array([e[0] for e in log])
    pairs = [(a, a + 1) for a in range(len(S) - 1) if S[a] == S[a + 1]]  # the shares cancel within a step
    dY = np.array([Y[b] - Y[a] for a, b in pairs])[:, :19]  # the leader's term: columns 0-18 only
    dR = np.array([rest[b] - rest[a] for a, b in pairs])
    proj = np.linalg.pinv(dY) @ dY
    known = [c for c in range(10) if np.allclose(proj[:, c], np.eye(19)[:, c], atol=1e-9)]  # cap columns
    learned = (np.linalg.pinv(dY) @ dR).T[:, known]
    truth = qp.H_mu[rows] - own
    assert len(known) == 7  # cap columns 0-6 after 20 steps (docs/threat-model.md quotes it)
    np.testing.assert_allclose(learned, truth[:, known], atol=1e-9)

    def leader_term(theta):  # candidate leader weights: only the leader's H^-1 enters the term
        q, r = np.exp(theta)
        cand = build_qp(replace(qp.params, q_each=(q,) + qp.params.q_each[1:], r_each=(r,) + qp.params.r_each[1:]))
        cs = cand.robot_slice(i)
        return cand, cand.H_mu[rows] + cs.E_cols[rows] @ cs.H_inv @ cs.E_cols.T

    fit = least_squares(lambda th: (leader_term(th)[1][:, known] - learned).ravel(), x0=np.log([5.0, 3.0]))
    np.testing.assert_allclose(np.exp(fit.x), [qp.params.qs[0], qp.params.rs[0]], rtol=1e-5)
    cand, _ = leader_term(fit.x)
    lead = cand.robot_slice(0)
    assert not Y[0].any()  # round 1 of step 0 (cold start): rest is the leader's share alone
    A = np.column_stack([cand.G[0][rows, 0], lead.setpoint_column[rows]])  # share = g_v v + g_1 + dv/dv_set
    v, dv = np.linalg.lstsq(A, rest[0] - cand.G[0][rows, 1], rcond=None)[0]
    assert abs(v - log[0][4][0]) < 1e-6 and abs(lead.v_set + dv - qp.params.setpoints[0]) < 1e-6
