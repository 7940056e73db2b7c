"""Signed key statements: the fleet owner vouches for each robot's current public keys.

Why: every robot has its own Paillier key, and a robot encrypts
its share of another robot's block under that robot's public key. If the
coordinator could hand it a key of its own choosing, it would decrypt the
share. So a robot uses only keys the fleet owner signed: a statement binds
fleet, robot name and index, the Paillier modulus ``n``, the robot's X25519
public key (the pairwise sealing keys are derived from it,
:func:`pmpc.crypto.sealed.derive_pair_keys`) and a serial, signed with the
fleet CA's ECDSA P-256 key (the same key that signs the TLS certificates;
every robot store already holds the CA certificate). A re-keyed robot gets a
statement with a higher serial; the coordinator relays it
(:class:`pmpc.wire.messages.KeyUpdate`) and a robot never goes back to a
lower serial than the one it knows.

Blob: ``b"PMKS" || version (1) || body length (2, big-endian) || body ||
DER signature``; the body is canonical JSON (sorted keys, no spaces). Pure:
no I/O; the caller moves bytes.
"""

from __future__ import annotations

import base64
import binascii
import functools
import json
import struct
from dataclasses import dataclass
from typing import Any, Iterable, Mapping

from cryptography.exceptions import InvalidSignature
from cryptography.hazmat.primitives import hashes
from cryptography.hazmat.primitives.asymmetric import ec

from pmpc.wire.packed import key_fingerprint

__all__ = ["KeyStatement", "KeySet", "StatementError", "sign_statement", "verify_statement",
           "ca_public_key", "MAGIC", "X25519_BYTES"]

MAGIC = b"PMKS"
VERSION = 1
FORMAT = "pmpc-key-statement"
X25519_BYTES = 32
_HEAD = struct.Struct(">4sBH")
_MAX_BLOB = 4096
#: A serial is a key epoch on the wire (``pmpc.wire.messages.MAX_KEY_EPOCH``).
MAX_SERIAL = 2**31 - 1
_MIN_BITS, _MAX_BITS = 256, 8192  # sanity bounds: provisioning itself asks for 1024..8192


class StatementError(ValueError):
    """A key statement is malformed, not signed by the fleet CA, or not for this fleet."""


@dataclass(frozen=True)
class KeyStatement:
    """One robot's public keys, as the fleet owner signed them."""

    fleet_id: str
    robot: str
    index: int
    n: int
    x25519: bytes
    serial: int
    blob: bytes

    @property
    def fingerprint(self) -> bytes:
        """The Paillier key's identity (SHA-256 of ``n``, as in ciphertext headers)."""
        return key_fingerprint(self.n)

    @property
    def key_bits(self) -> int:
        return self.n.bit_length()

    def public_key(self):
        """The phe public key of ``n`` (one object per modulus: the coordinator asks for it
        for every contribution it validates)."""
        return _public_key(self.n)


@functools.lru_cache(maxsize=256)
def _public_key(n: int):
    from phe import PaillierPublicKey

    return PaillierPublicKey(n)


def _b64(data: bytes) -> str:
    return base64.b64encode(data).decode()


def _body(fleet_id: str, robot: str, index: int, n: int, x25519: bytes, serial: int) -> bytes:
    doc = {"format": FORMAT, "fleet_id": fleet_id, "robot": robot, "index": int(index),
           "n": _b64(int(n).to_bytes((int(n).bit_length() + 7) // 8, "big")), "x25519": _b64(x25519),
           "serial": int(serial)}
    return json.dumps(doc, sort_keys=True, separators=(",", ":")).encode()


def sign_statement(ca_key: ec.EllipticCurvePrivateKey, *, fleet_id: str, robot: str, index: int, n: int,
                   x25519: bytes, serial: int) -> bytes:
    """The signed statement blob (fleet owner, at provisioning and re-keying)."""
    if len(x25519) != X25519_BYTES or not 0 <= index < 65536 or not 0 <= serial <= MAX_SERIAL:
        raise ValueError(f"x25519 key must be 32 bytes, index 0..65535, serial 0..{MAX_SERIAL}")
    body = _body(fleet_id, robot, index, n, x25519, serial)
    signature = ca_key.sign(body, ec.ECDSA(hashes.SHA256()))
    return _HEAD.pack(MAGIC, VERSION, len(body)) + body + signature


def _parse_body(body: bytes) -> dict[str, Any]:
    try:
        doc = json.loads(body.decode())
    except (UnicodeDecodeError, ValueError, RecursionError):
        raise StatementError("key statement body is not JSON") from None
    if not isinstance(doc, dict) or doc.get("format") != FORMAT:
        raise StatementError("not a pmpc key statement")
    return doc


def verify_statement(blob: bytes, ca_public_key: ec.EllipticCurvePublicKey, fleet_id: str) -> KeyStatement:
    """Parse ``blob`` and check its signature and fleet; :class:`StatementError` if anything is off."""
    if type(blob) is not bytes or not _HEAD.size < len(blob) <= _MAX_BLOB:
        raise StatementError("key statement has an impossible size")
    magic, version, size = _HEAD.unpack_from(blob)
    if magic != MAGIC or version != VERSION or _HEAD.size + size >= len(blob):
        raise StatementError("not a version-1 key statement")
    body, signature = blob[_HEAD.size:_HEAD.size + size], blob[_HEAD.size + size:]
    try:
        ca_public_key.verify(signature, body, ec.ECDSA(hashes.SHA256()))
    except InvalidSignature:
        raise StatementError("key statement is not signed by this fleet's CA") from None
    doc = _parse_body(body)
    try:
        n = int.from_bytes(base64.b64decode(doc["n"], validate=True), "big")
        x = base64.b64decode(doc["x25519"], validate=True)
        st = KeyStatement(str(doc["fleet_id"]), str(doc["robot"]), int(doc["index"]), n, x,
                          int(doc["serial"]), blob)
    except (KeyError, TypeError, ValueError, OverflowError, binascii.Error):
        raise StatementError("key statement fields are missing or malformed") from None
    if st.fleet_id != fleet_id:
        raise StatementError(f"key statement is for fleet {st.fleet_id!r}, not {fleet_id!r}")
    if not _MIN_BITS <= n.bit_length() <= _MAX_BITS or n % 2 == 0 or len(x) != X25519_BYTES \
            or not 0 <= st.serial <= MAX_SERIAL or not 0 <= st.index < 65536:
        raise StatementError("key statement holds an impossible key, index or serial")
    return st


def ca_public_key(ca_cert_pem: bytes) -> ec.EllipticCurvePublicKey:
    """The fleet CA's public key from its PEM certificate (what robots and coordinators hold)."""
    from cryptography import x509

    key = x509.load_pem_x509_certificate(ca_cert_pem).public_key()
    if not isinstance(key, ec.EllipticCurvePublicKey):
        raise StatementError("fleet CA certificate does not hold an EC key")
    return key


class KeySet:
    """The statements in force, by robot index: what a party encrypts to and checks against.

    ``update`` takes a newer statement of a robot (higher serial) and
    refuses an older one: a coordinator replaying a robot's retired key
    (one a thief may hold) gets nowhere. The epoch is the highest serial:
    it names the key set a contribution was made under.
    """

    def __init__(self, fleet_id: str, statements: Iterable[KeyStatement] = ()) -> None:
        self.fleet_id = fleet_id
        self._by_index: dict[int, KeyStatement] = {}
        for st in statements:
            self.update(st)

    def update(self, st: KeyStatement) -> bool:
        """Take ``st`` if it is new for its robot; False if already known; StatementError if older."""
        if st.fleet_id != self.fleet_id:
            raise StatementError(f"key statement is for fleet {st.fleet_id!r}, not {self.fleet_id!r}")
        old = self._by_index.get(st.index)
        if old is not None:
            if st.serial < old.serial or (st.serial == old.serial and st.blob != old.blob):
                raise StatementError(f"robot {st.robot}: key statement serial {st.serial} does not "
                                     f"supersede serial {old.serial} (a replayed, retired key?)")
            if st.serial == old.serial:
                return False
            if st.robot != old.robot:
                raise StatementError(f"robot {st.index} is {old.robot!r}, a statement says {st.robot!r}")
        self._by_index[st.index] = st
        return True

    def __getitem__(self, index: int) -> KeyStatement:
        try:
            return self._by_index[index]
        except KeyError:
            raise StatementError(f"no key statement for robot {index}") from None

    def __contains__(self, index: int) -> bool:
        return index in self._by_index

    def __len__(self) -> int:
        return len(self._by_index)

    @property
    def statements(self) -> Mapping[int, KeyStatement]:
        return dict(self._by_index)

    @property
    def epoch(self) -> int:
        return max((st.serial for st in self._by_index.values()), default=0)

    def moduli(self, vehicles: int) -> tuple[int, ...]:
        """``n`` of every robot 0..vehicles-1 (0 for a robot whose key this party does not hold)."""
        return tuple(self._by_index[i].n if i in self._by_index else 0 for i in range(vehicles))
