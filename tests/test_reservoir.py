"""The sealed obfuscator reservoir: format, refusals, and that no entry is ever used twice."""

from __future__ import annotations

import os
from pathlib import Path

import pytest
from phe import paillier

from onboard.held_reservoir import HeldReservoir
from pmpc.crypto import reservoir as rsv
from pmpc.crypto.paillier_raw import RawPrivateKey, RawPublicKey
from pmpc.crypto.pool import ObfuscatorPool, key_fingerprint_hex
from pmpc.crypto.short_exp import ShortExponentRandomness
from pmpc.wire.messages import ciphertext_width
from tests.test_packed_crypto import fixed_key


def raw(index: int) -> RawPrivateKey:
    pk, sk = fixed_key(512, index)
    return RawPrivateKey(pk, sk)


OWN, PEER = raw(0), raw(1)
OWNER = key_fingerprint_hex(OWN)
SECRET = rsv.secret_of(OWN)
WIDTH = ciphertext_width(int(OWN.n))


def sections(n_own: int = 5, n_peer: int = 4) -> list[rsv.Section]:
    peer_src = ShortExponentRandomness(PEER.n)
    return [rsv.Section("own", OWNER, "uniform", tuple(int(OWN.obfuscator()) for _ in range(n_own))),
            rsv.Section("neighbour", key_fingerprint_hex(peer_src), "short-exponent",
                        tuple(int(peer_src.obfuscator()) for _ in range(n_peer)))]


def test_encode_decode_round_trip_and_header_is_bound() -> None:
    secs = sections()
    blob = rsv.encode(secs, OWNER, SECRET, WIDTH)
    assert rsv.decode(blob, OWNER, SECRET) == secs
    # Any flipped byte, in the header (associated data) or the body, is refused.
    for pos in (len(rsv.MAGIC) + 10, len(blob) - 40, len(blob) - 1):
        bad = bytearray(blob)
        bad[pos] ^= 1
        with pytest.raises(rsv.ReservoirError):
            rsv.decode(bytes(bad), OWNER, SECRET)
    with pytest.raises(rsv.ReservoirError, match="truncated|integrity"):
        rsv.decode(blob[:-5], OWNER, SECRET)


def test_another_key_is_refused_by_fingerprint_and_by_the_aead() -> None:
    blob = rsv.encode(sections(), OWNER, SECRET, WIDTH)
    with pytest.raises(rsv.ReservoirError, match="re-keyed"):
        rsv.decode(blob, key_fingerprint_hex(PEER), rsv.secret_of(PEER))
    with pytest.raises(rsv.ReservoirError, match="integrity"):
        rsv.decode(blob, OWNER, rsv.secret_of(PEER))


def test_file_is_private_and_a_second_take_gets_nothing(tmp_path: Path) -> None:
    path = tmp_path / "r.sealed"
    assert rsv.write_file(path, sections(), OWNER, SECRET, WIDTH) == 9
    assert oct(os.stat(path).st_mode & 0o777) == "0o600"
    first = rsv.take_file(path, OWNER, SECRET)
    assert sum(len(s.values) for s in first) == 9
    assert not path.exists() and not list(tmp_path.iterdir())
    assert rsv.take_file(path, OWNER, SECRET) == []


def test_readable_by_others_or_tampered_is_refused_with_one_line(tmp_path: Path) -> None:
    path = tmp_path / "r.sealed"
    rsv.write_file(path, sections(), OWNER, SECRET, WIDTH)
    os.chmod(path, 0o640)
    with pytest.raises(rsv.ReservoirError, match="permissions 0640") as exc:
        rsv.take_file(path, OWNER, SECRET)
    assert "\n" not in str(exc.value)
    os.chmod(path, 0o600)
    data = bytearray(path.read_bytes())
    data[-3] ^= 0x10
    path.write_bytes(bytes(data))
    with pytest.raises(rsv.ReservoirError, match="integrity"):
        rsv.take_file(path, OWNER, SECRET)
    assert not path.exists() and (tmp_path / "r.sealed.refused").exists()


def pools() -> list[tuple[str, ObfuscatorPool]]:
    return [("own", ObfuscatorPool(OWN, 2)), ("neighbour", ObfuscatorPool(ShortExponentRandomness(PEER.n), 2))]


def test_pool_takes_reserve_first_and_a_clean_exit_writes_back_exactly_the_unused(tmp_path: Path) -> None:
    path = tmp_path / "r.sealed"
    secs = sections(6, 5)
    stored = {v for s in secs for v in s.values}
    rsv.write_file(path, secs, OWNER, SECRET, WIDTH)
    held, ps = HeldReservoir(path, OWN), pools()
    assert held.take(ps) == 11
    assert not path.exists()           # removed before any entry is used
    own, peer = ps[0][1], ps[1][1]
    used = {int(own.take()) for _ in range(4)} | {int(peer.take()) for _ in range(2)}
    assert used <= stored and len(used) == 6
    assert own.counts()["from_reservoir"] == 4 and own.counts()["computed"] == 0
    assert held.put_back(ps) == 5
    back = {v for s in rsv.take_file(path, OWNER, SECRET) for v in s.values}
    assert back == stored - used       # exactly the unused ones, none of the used
    assert own.take() not in stored    # the reserve is drained: new values from now on


def test_a_used_obfuscator_never_appears_again_across_runs(tmp_path: Path) -> None:
    path = tmp_path / "r.sealed"
    rsv.write_file(path, sections(5, 0), OWNER, SECRET, WIDTH)
    seen: set[int] = set()
    for _run in range(4):
        held, ps = HeldReservoir(path, OWN), pools()
        held.take(ps)
        for _ in range(2):
            value = int(ps[0][1].take())
            assert value not in seen
            seen.add(value)
        held.put_back(ps)
    assert not path.exists()           # 5 entries: 2 + 2 + 1, then computed online


def test_a_crash_loses_the_remainder_rather_than_reusing_it(tmp_path: Path) -> None:
    path = tmp_path / "r.sealed"
    rsv.write_file(path, sections(), OWNER, SECRET, WIDTH)
    held, ps = HeldReservoir(path, OWN), pools()
    held.take(ps)
    ps[0][1].take()                    # ... and the process dies without put_back
    assert HeldReservoir(path, OWN).take(pools()) == 0


def test_pool_refill_waits_for_the_reserve_and_no_miss_at_the_switch() -> None:
    pool = ObfuscatorPool(OWN, 3)
    pool.add_reserve([int(OWN.obfuscator()) for _ in range(5)])
    pool.fill()                        # up to the target: the reserve already covers it
    assert pool.counts()["computed"] == 0
    for _ in range(3):
        pool.take()
    pool.fill()                        # 2 left in the reserve: the refill tops up to 3
    assert pool.counts()["computed"] == 1
    for _ in range(3):
        pool.take()
    assert pool.counts() == {"taken": 6, "computed": 1, "misses": 0, "from_reservoir": 5,
                                  "reserve": 0, "held": 0}


def test_sections_of_another_kind_or_key_are_kept_unused(tmp_path: Path) -> None:
    path = tmp_path / "r.sealed"
    full = RawPublicKey(paillier.PaillierPublicKey(int(PEER.n)))
    odd = rsv.Section("neighbour", key_fingerprint_hex(full), "uniform", (int(full.obfuscator()),))
    rsv.write_file(path, sections(1, 1) + [odd], OWNER, SECRET, WIDTH)
    held, ps = HeldReservoir(path, OWN), pools()
    held.take(ps)
    assert held.put_back(ps) == 3      # nothing used: all three sealed back, the odd one included


def test_a_file_that_cannot_be_removed_is_not_used(tmp_path: Path, monkeypatch) -> None:
    path = tmp_path / "r.sealed"
    rsv.write_file(path, sections(), OWNER, SECRET, WIDTH)

    def read_only(src, dst):
        raise PermissionError(30, "Read-only file system")

    monkeypatch.setattr(rsv.os, "rename", read_only)
    held, ps = HeldReservoir(path, OWN), pools()
    assert held.take(ps) == 0 and "cannot take" in held.refused
    assert len(ps[0][1]) == 0 and path.exists()
