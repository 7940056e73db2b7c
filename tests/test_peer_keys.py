"""A robot's view of its neighbours' keys (onboard/peer_keys.py): what it takes, what it refuses.

Fleet: platoon4-robot at 1024 bits (two blocks per robot); robot ``i``
contributes to the blocks of robot ``i + 1``, so r2 (index 1) encrypts to
and seals for r3 (index 2), and opens what r1 (index 0) sealed for it.
"""

from __future__ import annotations

import base64
import json
import os
import stat
from pathlib import Path

import pytest

from hw_config import bundled
from onboard.peer_keys import PeerKeys
from pmpc.crypto.key_statement import KeySet, StatementError, sign_statement, verify_statement
from pmpc.crypto.keystore import load_robot_store
from pmpc.crypto.paillier_raw import RawPrivateKey
from pmpc.crypto.pool import ObfuscatorPool
from pmpc.crypto.sealed import SealError, Sealer, derive_pair_keys, new_x25519
from pmpc.crypto.tls import create_ca, load_key
from pmpc.provision import provision, robot_model
from tests.test_packed_crypto import fixed_key, fixed_keys

V = 4
ME, AHEAD, BEHIND = 1, 0, 2          # r2; r1 (ahead) seals for r2; r2 seals for r3 (behind), whose block it shares
NAMES = ("r1", "r2", "r3", "r4")
FLEET_ID = "platoon4-robot"
NEW_KEY = fixed_key(1024, 11)        # not one of the fleet's keys
NEW_N = int(NEW_KEY[0].n)


@pytest.fixture(scope="module")
def fleet(tmp_path_factory) -> Path:
    out = tmp_path_factory.mktemp("peer_keys") / "fleet"
    provision(bundled("fleets/platoon4-robot.yaml"), out, keypairs=fixed_keys(1024, V))
    return out


def peer_keys(fleet: Path, index: int = ME) -> PeerKeys:
    store = load_robot_store(fleet / "robots" / NAMES[index])
    key = RawPrivateKey(store.public_key, store.private_key)
    return PeerKeys(store, robot_model(store.model), key, ObfuscatorPool(key, 2), pool_size=2)


def statement(fleet: Path, index: int, n: int, x25519: bytes, serial: int, fleet_id: str | None = None,
              ca_key=None) -> bytes:
    """A statement signed with the fleet's CA key (ca/ca.key), as a re-key of the fleet owner makes one."""
    return sign_statement(ca_key or load_key(fleet / "ca" / "ca.key"), fleet_id=fleet_id or FLEET_ID,
                          robot=NAMES[index], index=index, n=n, x25519=x25519, serial=serial)


def rekeyed(fleet: Path, index: int, serial: int = 1) -> tuple[bytes, bytes]:
    """(statement blob, X25519 private) of robot ``index`` re-keyed to NEW_KEY."""
    x_private, x_public = new_x25519()
    return statement(fleet, index, NEW_N, x_public, serial), x_private


def sealer_of(pk: PeerKeys, index: int, x_private: bytes, extra: bytes, n: int) -> Sealer:
    """Robot ``index``'s sealer after its re-key (its new X25519 and Paillier keys)."""
    keys = KeySet(pk.fleet_id, [*pk.keys.statements.values()])
    keys.update(verify_statement(extra, pk.ca, pk.fleet_id))
    return Sealer(pk.fleet_id, index, derive_pair_keys(pk.fleet_id, index, x_private, keys, pk.layout),
                  pk.width, n * n)


def test_the_fleet_is_as_this_file_assumes(fleet: Path) -> None:
    pk = peer_keys(fleet)
    assert pk.index == ME and pk.owners == [BEHIND] and list(pk.peers) == [BEHIND]
    assert pk.epoch == 0 and len(pk.keys) == V
    assert pk.sealer().can_seal_to(BEHIND) and pk.sealer().can_open_from(AHEAD)


def test_a_newer_statement_for_the_block_owner_replaces_its_key_pool_and_pair_key(fleet: Path) -> None:
    pk = peer_keys(fleet)
    old_pub, old_pool = pk.peers[BEHIND]
    old_sealer, own_pool = pk.sealer(), pk.pool
    blob, x_private = rekeyed(fleet, BEHIND)
    assert pk.accept([blob], 1) is True
    pub, pool = pk.peers[BEHIND]
    assert int(pub.n) == NEW_N != int(old_pub.n) and pk.keys[BEHIND].n == NEW_N
    assert pool is not old_pool and int(pool.key.n) == NEW_N  # obfuscators for the new key only
    assert pk.pools() == [own_pool, pool] and pk.epoch == 1
    # The pair key r2 -> r3 is now bound to r3's new keys: r3 (re-keyed) opens the new sealer's
    # blobs and not the old one's.
    r3 = sealer_of(pk, BEHIND, x_private, blob, NEW_N)
    value = 12345
    assert r3.open(7, 4, ME, pk.sealer().seal(7, 4, BEHIND, value)) == value
    with pytest.raises(SealError):
        r3.open(7, 4, ME, old_sealer.seal(7, 4, BEHIND, value))


def test_a_newer_statement_for_the_sender_changes_only_the_pair_key(fleet: Path) -> None:
    pk = peer_keys(fleet)
    peers_before = dict(pk.peers)
    blob, x_private = rekeyed(fleet, AHEAD)
    assert pk.accept([blob], 1) is True
    assert pk.peers == peers_before  # r2 encrypts nothing under r1's key
    r1 = sealer_of(pk, AHEAD, x_private, blob, NEW_N)
    value = 999
    assert pk.sealer().open(3, 2, AHEAD, r1.seal(3, 2, ME, value)) == value


def test_the_same_statements_again_change_nothing(fleet: Path) -> None:
    pk = peer_keys(fleet)
    peers_before = dict(pk.peers)
    store = load_robot_store(fleet / "robots" / NAMES[ME])
    assert pk.accept(store.statements, 0) is False
    assert pk.peers == peers_before
    blob, _ = rekeyed(fleet, BEHIND)
    assert pk.accept([blob], 1) is True
    pool = pk.peers[BEHIND][1]
    assert pk.accept([blob], 1) is False and pk.peers[BEHIND][1] is pool  # the Welcome after a KeyUpdate


def refused(pk: PeerKeys, blobs: list[bytes], why: str) -> None:
    before = (dict(pk.peers), pk.keys.statements, pk.epoch)
    with pytest.raises(StatementError, match=why):
        pk.accept(blobs, 5)
    assert (dict(pk.peers), pk.keys.statements, pk.epoch) == before


def test_an_older_statement_is_refused(fleet: Path) -> None:
    pk = peer_keys(fleet)
    original = load_robot_store(fleet / "robots" / NAMES[ME]).statements[BEHIND]
    newer, _ = rekeyed(fleet, BEHIND, serial=2)
    pk.accept([newer], 2)
    refused(pk, [original], "does not supersede")                       # the retired key, replayed
    x_public = new_x25519()[1]
    refused(pk, [statement(fleet, BEHIND, int(fixed_key(1024, 12)[0].n), x_public, 1)], "does not supersede")
    refused(pk, [statement(fleet, BEHIND, NEW_N, x_public, 2)], "does not supersede")  # same serial


def test_an_unsigned_or_foreign_statement_is_refused(fleet: Path) -> None:
    pk = peer_keys(fleet)
    x_public = new_x25519()[1]
    forged = statement(fleet, BEHIND, NEW_N, x_public, 1, ca_key=create_ca(FLEET_ID).key)
    refused(pk, [forged], "not signed by this fleet's CA")
    refused(pk, [b"PMKS\x01junk"], "not a version-1 key statement")
    good = statement(fleet, BEHIND, NEW_N, x_public, 1)
    refused(pk, [good[:-3] + bytes(3)], "not signed by this fleet's CA")      # signature damaged
    refused(pk, [statement(fleet, BEHIND, NEW_N, x_public, 1, fleet_id="platoon2-robot")], "for fleet")


def test_a_statement_changing_this_robots_own_key_is_refused(fleet: Path) -> None:
    pk = peer_keys(fleet)
    refused(pk, [statement(fleet, ME, NEW_N, new_x25519()[1], 1)], "another key for this robot")


def test_a_refused_batch_leaves_keys_and_peers_consistent(fleet: Path) -> None:
    pk = peer_keys(fleet)
    good, _ = rekeyed(fleet, BEHIND)
    with pytest.raises(StatementError):
        pk.accept([good, b"PMKS\x01junk"], 1)
    assert int(pk.peers[BEHIND][0].n) == pk.keys[BEHIND].n  # either both changed or neither
    pk.accept([good], 1)                                     # the reconnect's Welcome
    assert int(pk.peers[BEHIND][0].n) == NEW_N


def _with_state(fleet: Path, seen: Path) -> PeerKeys:
    store = load_robot_store(fleet / "robots" / NAMES[ME])
    key = RawPrivateKey(store.public_key, store.private_key)
    return PeerKeys(store, robot_model(store.model), key, ObfuscatorPool(key, 2), pool_size=2, seen_path=seen)


def test_a_restarted_robot_keeps_the_newest_key_it_saw(fleet: Path, tmp_path: Path) -> None:
    """The state file raises the floor above the store's: after a neighbour's re-key, a restarted
    robot refuses the neighbour's retired key (the store still holds it), and encrypts to the new."""
    seen = tmp_path / "state" / "keys.json"
    pk = _with_state(fleet, seen)
    retired = load_robot_store(fleet / "robots" / NAMES[ME]).statements[BEHIND]
    newer, _ = rekeyed(fleet, BEHIND, serial=1)
    assert pk.accept([newer], 1) and seen.exists() and stat.S_IMODE(os.stat(seen).st_mode) == 0o600
    restarted = _with_state(fleet, seen)
    assert int(restarted.peers[BEHIND][0].n) == NEW_N and restarted.keys[BEHIND].serial == 1
    with pytest.raises(StatementError, match="does not supersede"):
        restarted.accept([retired], 1)  # the coordinator replays the retired key: refused
    without = peer_keys(fleet)  # control: without the state file the store's floor is all there is
    assert without.accept([retired], 0) is False and int(without.peers[BEHIND][0].n) != NEW_N


def test_a_damaged_state_file_is_ignored_not_fatal(fleet: Path, tmp_path: Path) -> None:
    seen = tmp_path / "keys.json"
    seen.write_text("{not json")
    pk = _with_state(fleet, seen)  # the store's keys, a warning in the log
    assert pk.keys[BEHIND].serial == 0
    forged = statement(fleet, BEHIND, NEW_N, new_x25519()[1], 5, ca_key=create_ca(FLEET_ID).key)
    seen.write_text(json.dumps({"statements": [base64.b64encode(forged).decode()]}))
    assert _with_state(fleet, seen).keys[BEHIND].serial == 0  # not signed by the fleet CA: ignored
