"""Signed key statements (pmpc/crypto/key_statement.py, docs/protocol.md "Key statements").

The blob is built here from the documented format as well, so a drift of
the code from its specification fails a test.
"""

from __future__ import annotations

import base64
import json
import struct

import pytest
from cryptography.hazmat.primitives import hashes, serialization
from cryptography.hazmat.primitives.asymmetric import ec
from hypothesis import given, settings
from hypothesis import strategies as st

from pmpc.crypto.key_statement import (
    MAGIC, X25519_BYTES, KeySet, KeyStatement, StatementError, ca_public_key, sign_statement, verify_statement,
)
from pmpc.crypto.tls import create_ca
from pmpc.wire.packed import key_fingerprint
from tests.conftest import fuzz_examples

FLEET = "platoon4"
N1 = (1 << 1023) + 12345      # odd, 1024 bits (not a real modulus: the statement does not care)
N2 = (1 << 1023) + 67891
X1, X2 = bytes(range(32)), bytes(range(1, 33))

CA = create_ca(FLEET)
OTHER_CA = create_ca(FLEET)   # same fleet name, another key: a forged fleet owner
CA_PUB = ca_public_key(CA.cert.public_bytes(serialization.Encoding.PEM))


def signed(robot: str = "r2", index: int = 1, n: int = N1, x25519: bytes = X1, serial: int = 0,
           fleet_id: str = FLEET, ca: ec.EllipticCurvePrivateKey = CA.key) -> bytes:
    return sign_statement(ca, fleet_id=fleet_id, robot=robot, index=index, n=n, x25519=x25519, serial=serial)


def blob_of(doc: object, ca: ec.EllipticCurvePrivateKey = CA.key) -> bytes:
    """A blob by the documented format: PMKS, 1, body length (2, BE), canonical JSON body, DER signature."""
    body = json.dumps(doc, sort_keys=True, separators=(",", ":")).encode()
    return MAGIC + struct.pack(">BH", 1, len(body)) + body + ca.sign(body, ec.ECDSA(hashes.SHA256()))


def doc_of(**over: object) -> dict:
    doc = {"format": "pmpc-key-statement", "fleet_id": FLEET, "robot": "r2", "index": 1,
           "n": base64.b64encode(N1.to_bytes(128, "big")).decode(),
           "x25519": base64.b64encode(X1).decode(), "serial": 3}
    return doc | over


def verify(blob: bytes, fleet_id: str = FLEET) -> KeyStatement:
    return verify_statement(blob, CA_PUB, fleet_id)


# --------------------------------------------------------------------------- sign / verify

def test_round_trip_gives_every_field_back() -> None:
    blob = signed(robot="r3", index=2, n=N2, x25519=X2, serial=7)
    st_ = verify(blob)
    assert (st_.fleet_id, st_.robot, st_.index, st_.n, st_.x25519, st_.serial, st_.blob) == (
        FLEET, "r3", 2, N2, X2, 7, blob)
    assert st_.fingerprint == key_fingerprint(N2) and st_.key_bits == 1024
    assert st_.public_key().n == N2


def test_blob_is_the_documented_format() -> None:
    blob = signed(serial=3)
    size = struct.unpack(">H", blob[5:7])[0]
    assert blob[:5] == b"PMKS\x01"
    body = blob[7:7 + size]
    assert body == json.dumps(doc_of(), sort_keys=True, separators=(",", ":")).encode()
    CA.key.public_key().verify(blob[7 + size:], body, ec.ECDSA(hashes.SHA256()))  # DER signature of the body
    assert verify(blob_of(doc_of())).n == N1  # and a blob built from the documentation verifies


def test_a_flipped_byte_anywhere_is_refused() -> None:
    blob = signed(serial=1)
    for i in range(len(blob)):
        for mask in (0x01, 0x80):
            bad = bytearray(blob)
            bad[i] ^= mask
            with pytest.raises(StatementError):
                verify(bytes(bad))


def test_truncated_or_extended_blobs_are_refused() -> None:
    blob = signed()
    for bad in (blob[:-1], blob[:7], blob[:8], blob + b"\x00", b"", blob[:4]):
        with pytest.raises(StatementError):
            verify(bad)
    with pytest.raises(StatementError, match="impossible size"):
        verify(bytearray(blob))  # bytes only
    with pytest.raises(StatementError, match="impossible size"):
        verify(blob + bytes(4097 - len(blob)))


def test_another_cas_signature_is_refused() -> None:
    with pytest.raises(StatementError, match="not signed by this fleet's CA"):
        verify(signed(ca=OTHER_CA.key))
    other_pub = ca_public_key(OTHER_CA.cert.public_bytes(serialization.Encoding.PEM))
    with pytest.raises(StatementError, match="not signed by this fleet's CA"):
        verify_statement(signed(), other_pub, FLEET)


def test_another_fleet_id_is_refused() -> None:
    with pytest.raises(StatementError, match="for fleet 'platoon2'"):
        verify(signed(fleet_id="platoon2"))
    with pytest.raises(StatementError, match="not 'platoon2'"):
        verify(signed(), fleet_id="platoon2")


@pytest.mark.parametrize("over, why", [
    ({"n": base64.b64encode((N1 + 1).to_bytes(128, "big")).decode()}, "impossible"),   # even n
    ({"n": base64.b64encode(((1 << 254) + 1).to_bytes(32, "big")).decode()}, "impossible"),  # 255 bits
    ({"n": base64.b64encode(((1 << 8192) + 1).to_bytes(1025, "big")).decode()}, "impossible"),  # 8193 bits
    ({"x25519": base64.b64encode(bytes(31)).decode()}, "impossible"),
    ({"x25519": base64.b64encode(bytes(33)).decode()}, "impossible"),
    ({"serial": -1}, "impossible"),
    ({"index": -1}, "impossible"),
    ({"n": "not base64!"}, "malformed"),
    ({"x25519": 12}, "malformed"),
    ({"serial": "three"}, "malformed"),
    ({"index": None}, "malformed"),
    ({"format": "pmpc-other"}, "not a pmpc key statement"),
])
def test_impossible_or_malformed_fields_are_refused_even_when_signed(over: dict, why: str) -> None:
    with pytest.raises(StatementError, match=why):
        verify(blob_of(doc_of(**over)))


@pytest.mark.parametrize("drop", ["fleet_id", "robot", "index", "n", "x25519", "serial"])
def test_a_missing_field_is_refused(drop: str) -> None:
    doc = doc_of()
    del doc[drop]
    with pytest.raises(StatementError, match="missing or malformed"):
        verify(blob_of(doc))


@pytest.mark.parametrize("body", [b"\xff\xfe", b"[1, 2]", b"not json", b'"pmpc-key-statement"'])
def test_a_signed_body_that_is_not_a_statement_is_refused(body: bytes) -> None:
    blob = MAGIC + struct.pack(">BH", 1, len(body)) + body + CA.key.sign(body, ec.ECDSA(hashes.SHA256()))
    with pytest.raises(StatementError):
        verify(blob)


@pytest.mark.parametrize("body", [
    json.dumps(doc_of(), sort_keys=True).replace('"index": 1', '"index": Infinity').encode(),
    b"[" * 1900 + b"]" * 1900,
], ids=["index-infinity", "nested-1900"])
def test_a_signed_body_with_infinity_or_deep_nesting_is_a_statement_error(body: bytes) -> None:
    blob = MAGIC + struct.pack(">BH", 1, len(body)) + body + CA.key.sign(body, ec.ECDSA(hashes.SHA256()))
    with pytest.raises(StatementError):
        verify(blob)


def test_sign_refuses_impossible_fields() -> None:
    for bad in (dict(x25519=bytes(31)), dict(index=-1), dict(index=65536), dict(serial=-1)):
        with pytest.raises(ValueError):
            signed(**bad)


def test_ca_public_key_needs_an_ec_certificate() -> None:
    from cryptography import x509
    from cryptography.hazmat.primitives.asymmetric import rsa
    import datetime as dt

    key = rsa.generate_private_key(public_exponent=65537, key_size=1024)
    name = x509.Name([x509.NameAttribute(x509.NameOID.COMMON_NAME, "rsa")])
    now = dt.datetime.now(dt.timezone.utc)
    cert = (x509.CertificateBuilder().subject_name(name).issuer_name(name).public_key(key.public_key())
            .serial_number(1).not_valid_before(now).not_valid_after(now + dt.timedelta(days=1))
            .sign(key, hashes.SHA256()))
    with pytest.raises(StatementError, match="EC key"):
        ca_public_key(cert.public_bytes(serialization.Encoding.PEM))


@settings(max_examples=fuzz_examples(2000))
@given(st.one_of(st.binary(max_size=600),
                 st.binary(max_size=300).map(lambda b: MAGIC + b"\x01" + b),
                 st.tuples(st.integers(0, 600), st.binary(max_size=600)).map(
                     lambda t: MAGIC + struct.pack(">BH", 1, t[0]) + t[1])))
def test_fuzz_arbitrary_bytes_raise_only_statement_error(data: bytes) -> None:
    with pytest.raises(StatementError):
        verify(data)


_JSON = st.recursive(st.none() | st.booleans() | st.integers() | st.text(max_size=8),
                     lambda inner: st.lists(inner, max_size=3) | st.dictionaries(st.text(max_size=4), inner,
                                                                                 max_size=3), max_leaves=6)


@settings(max_examples=fuzz_examples(500))
@given(st.dictionaries(st.sampled_from(["fleet_id", "robot", "index", "n", "x25519", "serial"]), _JSON))
def test_fuzz_signed_bodies_parse_or_raise_statement_error(over: dict) -> None:
    """Past the signature the fields still decide: a statement or StatementError, nothing else."""
    try:
        st_ = verify(blob_of(doc_of(**over)))
    except StatementError:
        return
    assert len(st_.x25519) == X25519_BYTES and st_.n % 2 == 1 and st_.serial >= 0 and st_.index >= 0


# --------------------------------------------------------------------------- KeySet

def stmt(serial: int, **over: object) -> KeyStatement:
    return verify(signed(serial=serial, **over))


def test_keyset_takes_a_newer_statement_and_ignores_the_same_one() -> None:
    ks = KeySet(FLEET, [stmt(0)])
    blob = signed(serial=2, n=N2, x25519=X2)
    newer = verify(blob)
    assert ks.update(newer) is True
    assert ks[1] == newer and ks[1].n == N2 and ks.epoch == 2
    assert ks.update(verify(blob)) is False  # the same blob again (a Welcome, then a KeyUpdate): idempotent
    assert ks[1] == newer


@pytest.mark.parametrize("bad, why", [
    (dict(serial=2, n=N1, x25519=X2), "does not supersede"),   # same serial, another key
    (dict(serial=2, n=N2, x25519=X2), "does not supersede"),   # same fields re-signed: another blob (ECDSA)
    (dict(serial=1), "does not supersede"),                     # older: a replayed, retired key
    (dict(serial=0), "does not supersede"),
    (dict(serial=3, robot="r9"), "is 'r2'"),                    # index 1 is r2, not r9
])
def test_keyset_refuses_what_does_not_supersede(bad: dict, why: str) -> None:
    ks = KeySet(FLEET, [stmt(2, n=N2, x25519=X2)])
    before = ks.statements
    with pytest.raises(StatementError, match=why):
        ks.update(stmt(**bad))
    assert ks.statements == before and ks.epoch == 2


def test_keyset_refuses_another_fleet() -> None:
    other = verify_statement(signed(fleet_id="platoon2"), CA_PUB, "platoon2")
    with pytest.raises(StatementError, match="for fleet 'platoon2'"):
        KeySet(FLEET, [other])


def test_keyset_epoch_moduli_and_lookup() -> None:
    assert KeySet(FLEET).epoch == 0 and len(KeySet(FLEET)) == 0
    ks = KeySet(FLEET, [stmt(4, robot="r1", index=0, n=N1), stmt(9, robot="r3", index=2, n=N2)])
    assert ks.epoch == 9 and len(ks) == 2
    assert ks.moduli(4) == (N1, 0, N2, 0)
    assert ks.moduli(2) == (N1, 0)
    assert 0 in ks and 1 not in ks
    with pytest.raises(StatementError, match="no key statement for robot 1"):
        ks[1]
    copy = ks.statements
    copy.clear()  # a copy: the set in force is unchanged
    assert len(ks) == 2
