"""A sealed reservoir of obfuscators precomputed while the robot is parked.

Why: one own-key uniform obfuscator costs two half-size exponentiations,
~28 ms of a Tinker Board per control period (0.28 board cores at 10 Hz) with
no cheaper exact construction (docs/robot-cpu.md). Computed while the robot
is parked or charging, the same values cost nothing while it drives, and
their distribution is the one the online refill draws from.

An obfuscator is a secret until it is used once (with ``r^n`` and
``c = (1 + m n) r^n`` anyone reads ``m``) and must never be used twice (two
ciphertexts with one ``r`` are linked). So at rest the file is sealed, and in
use it is taken whole:

- **Sealed.** AES-256-GCM; the key is HKDF-SHA256 of the robot's Paillier
  private key (``p`` and ``q``), with a random salt per file. That key is
  the secret the key store already guards (sealed under the store's
  passphrase when it has one), and whoever holds it can decrypt every
  ciphertext of the robot anyway: the reservoir adds no new secret to keep.
  Re-keying the robot makes an old reservoir unopenable, as it should (its
  own-key values belong to the old key). The header (format, owner
  fingerprint, per section the purpose, the key's fingerprint, the kind of
  randomness and the count) is the associated data: an altered header, an
  altered or truncated body fails to open.
- **Never reused.** :func:`take_file` claims the file by renaming it (only
  one process can win), reads it and unlinks it (with an fsync of the
  folder) before returning any entry; a clean exit seals what is left into
  a new file (:func:`put_back`), a crash loses it. An entry is therefore in
  at most one process's memory or on disk, never both.

Encoding and decoding are pure (:func:`encode`, :func:`decode`); the file
functions are thin.
"""

from __future__ import annotations

import base64
import json
import os
import secrets
import stat
from dataclasses import dataclass
from pathlib import Path
from typing import Iterable

from cryptography.hazmat.primitives import hashes
from cryptography.hazmat.primitives.ciphers.aead import AESGCM
from cryptography.hazmat.primitives.kdf.hkdf import HKDF

from pmpc.crypto.keystore import atomic_write, fsync_dir
from pmpc.errors import UserError

__all__ = ["ReservoirError", "Section", "FORMAT_VERSION", "DEFAULT_NAME", "PURPOSES", "KINDS", "encode", "decode",
           "secret_of", "take_file", "write_file", "put_back", "merge", "counts", "attach", "drain"]

FORMAT_VERSION = 1
#: The reservoir's file name in the robot's key store (``pmpc keys reservoir``, ``pmpc onboard``).
DEFAULT_NAME = "reservoir.sealed"
MAGIC = b"PMPC-OBFUSCATOR-RESERVOIR\n"
PURPOSES = ("own", "neighbour")
KINDS = ("uniform", "short-exponent")
_INFO = b"pmpc obfuscator reservoir v1"
_MAX_HEADER = 1 << 20


class ReservoirError(UserError):
    """A reservoir that cannot be used (permissions, tampering, another key): one line."""


@dataclass(frozen=True)
class Section:
    """Obfuscators for one key: ``purpose`` own or neighbour, the key's fingerprint (hex), the kind."""

    purpose: str
    fingerprint: str
    kind: str
    values: tuple[int, ...]

    @property
    def slot(self) -> tuple[str, str, str]:
        return (self.purpose, self.fingerprint, self.kind)


def secret_of(key) -> bytes:
    """The HKDF input: the private key's prime factors (``p``, ``q`` of a RawPrivateKey)."""
    p, q = int(key.p), int(key.q)
    return p.to_bytes((p.bit_length() + 7) // 8, "big") + q.to_bytes((q.bit_length() + 7) // 8, "big")


def _aead(secret: bytes, salt: bytes, owner: str) -> AESGCM:
    hkdf = HKDF(algorithm=hashes.SHA256(), length=32, salt=salt, info=_INFO + b" " + owner.encode())
    return AESGCM(hkdf.derive(secret))


def merge(sections: Iterable[Section]) -> list[Section]:
    """One section per (purpose, fingerprint, kind), values in order, empty ones dropped."""
    out: dict[tuple[str, str, str], list[int]] = {}
    for s in sections:
        out.setdefault(s.slot, []).extend(s.values)
    return [Section(*slot, tuple(vals)) for slot, vals in out.items() if vals]


def counts(sections: Iterable[Section]) -> dict[str, int]:
    """``purpose:fingerprint-prefix:kind`` -> count, for one-line reports."""
    return {f"{s.purpose}:{s.fingerprint[:16]}:{s.kind}": len(s.values) for s in sections}


def encode(sections: Iterable[Section], owner: str, secret: bytes, width: int) -> bytes:
    """The sealed file: magic, header length (4 bytes), header JSON (AAD), AES-GCM body."""
    sections = merge(sections)
    for s in sections:
        if s.purpose not in PURPOSES or s.kind not in KINDS:
            raise ValueError(f"bad section {s.purpose!r}/{s.kind!r}")
    salt, nonce = secrets.token_bytes(16), secrets.token_bytes(12)
    header = {"format": FORMAT_VERSION, "owner": owner, "width": width,
              "salt": base64.b64encode(salt).decode(), "nonce": base64.b64encode(nonce).decode(),
              "sections": [{"purpose": s.purpose, "fingerprint": s.fingerprint, "kind": s.kind,
                            "count": len(s.values)} for s in sections]}
    head = json.dumps(header, sort_keys=True).encode()
    aad = MAGIC + len(head).to_bytes(4, "big") + head
    body = b"".join(int(v).to_bytes(width, "big") for s in sections for v in s.values)
    return aad + _aead(secret, salt, owner).encrypt(nonce, body, aad)


def _header(data: bytes, where: str) -> tuple[dict, bytes, bytes]:
    if not data.startswith(MAGIC) or len(data) < len(MAGIC) + 4:
        raise ReservoirError(f"{where}: not a pmpc obfuscator reservoir")
    n = int.from_bytes(data[len(MAGIC):len(MAGIC) + 4], "big")
    end = len(MAGIC) + 4 + n
    if n > _MAX_HEADER or end > len(data):
        raise ReservoirError(f"{where}: reservoir header is truncated or malformed")
    try:
        header = json.loads(data[len(MAGIC) + 4:end])
        ok = isinstance(header, dict) and isinstance(header.get("sections"), list)
    except ValueError:
        ok = False
    if not ok:
        raise ReservoirError(f"{where}: reservoir header is malformed")
    if header.get("format") != FORMAT_VERSION:
        raise ReservoirError(f"{where}: reservoir format {header.get('format')!r} is not {FORMAT_VERSION}")
    return header, data[:end], data[end:]


def decode(data: bytes, owner: str, secret: bytes, where: str = "reservoir") -> list[Section]:
    """The sections of a sealed file for the robot whose key fingerprint is ``owner``."""
    header, aad, sealed = _header(data, where)
    if header.get("owner") != owner:
        raise ReservoirError(f"{where}: sealed for key {str(header.get('owner'))[:16]}..., not this robot's "
                             f"{owner[:16]}... (re-keyed?); computing obfuscators online")
    try:
        width = int(header["width"])
        salt, nonce = base64.b64decode(header["salt"]), base64.b64decode(header["nonce"])
        meta = [(str(s["purpose"]), str(s["fingerprint"]), str(s["kind"]), int(s["count"]))
                for s in header["sections"]]
        body = _aead(secret, salt, owner).decrypt(nonce, sealed, aad)
    except Exception:   # noqa: BLE001 - InvalidTag, bad base64, missing keys: all one verdict
        raise ReservoirError(f"{where}: reservoir fails its integrity check (altered or truncated); "
                             f"computing obfuscators online") from None
    if width < 1 or len(body) != width * sum(m[3] for m in meta):
        raise ReservoirError(f"{where}: reservoir body does not match its header")
    out, pos = [], 0
    for purpose, fp, kind, count in meta:
        vals = tuple(int.from_bytes(body[pos + i * width:pos + (i + 1) * width], "big") for i in range(count))
        pos += count * width
        out.append(Section(purpose, fp, kind, vals))
    return out


# --------------------------------------------------------------------------- files

def _check_private(path: Path) -> None:
    st = os.lstat(path)
    if not stat.S_ISREG(st.st_mode):
        raise ReservoirError(f"{path}: reservoir is not a regular file; computing obfuscators online")
    mode = stat.S_IMODE(st.st_mode)
    if mode & 0o077:
        raise ReservoirError(f"{path}: reservoir permissions {mode:04o} let group/others read secret "
                             f"obfuscators; not used (delete it and fill a new one); computing online")


def take_file(path: Path | str, owner: str, secret: bytes) -> list[Section]:
    """Claim, read and remove the reservoir at ``path`` (nothing if there is none).

    The file is renamed to a name of this process's first (so two processes
    never both read it), unlinked with an fsync of its folder before any
    entry is returned. A refused file (another key, altered) is moved aside
    to ``<name>.refused`` and :class:`ReservoirError` says why.
    """
    path = Path(path)
    if not path.exists():
        return []
    _check_private(path)
    claimed = path.with_name(f".{path.name}.taken-{os.getpid()}-{secrets.token_hex(4)}")
    try:
        os.rename(path, claimed)
    except FileNotFoundError:
        return []   # another process took it first
    except OSError as exc:   # a read-only folder: an entry that cannot be removed must not be used
        raise ReservoirError(f"{path}: cannot take the reservoir out of its folder ({exc.strerror}); "
                             f"not used, computing obfuscators online") from None
    try:
        data = claimed.read_bytes()
    except OSError as exc:
        os.replace(claimed, path)
        raise ReservoirError(f"{path}: cannot read the reservoir ({exc.strerror}); computing obfuscators "
                             f"online") from None
    try:
        sections = decode(data, owner, secret, str(path))
    except ReservoirError:
        os.replace(claimed, path.with_name(path.name + ".refused"))
        raise
    claimed.unlink()
    fsync_dir(path.parent)
    return sections


def write_file(path: Path | str, sections: Iterable[Section], owner: str, secret: bytes, width: int) -> int:
    """Seal ``sections`` to ``path`` (0600, temp file + fsync + rename + fsync of the folder);
    nothing is written for no entries. Returns the number of entries written."""
    sections = merge(sections)
    total = sum(len(s.values) for s in sections)
    if total:
        path = Path(path)
        path.parent.mkdir(parents=True, exist_ok=True, mode=0o700)
        atomic_write(path, encode(sections, owner, secret, width), mode=0o600)
    return total


def put_back(path: Path | str, sections: Iterable[Section], owner: str, secret: bytes, width: int) -> int:
    """Seal unused entries into ``path``, joining any reservoir written there meanwhile (taken first,
    so no entry is ever in two places)."""
    sections = list(sections)
    try:
        sections = take_file(path, owner, secret) + sections
    except ReservoirError:
        pass   # the bad file was moved aside; write ours alone
    return write_file(path, sections, owner, secret, width)


# --------------------------------------------------------------------------- pools

def attach(sections: Iterable[Section], pools) -> list[Section]:
    """Give each ``(purpose, pool)`` its section as a reserve; return the sections no pool takes
    (a neighbour re-keyed since, another kind of randomness): kept unused, to be sealed back."""
    by_slot = {pool.slot(purpose): pool for purpose, pool in pools}
    left = []
    for s in merge(sections):
        pool = by_slot.get(s.slot)
        if pool is None:
            left.append(s)
        else:
            pool.add_reserve(s.values)
    return left


def drain(pools, left: Iterable[Section] = ()) -> list[Section]:
    """Every unused entry: the pools' reserves (removed from them) and the sections none took."""
    out = list(left)
    for purpose, pool in pools:
        out.append(Section(*pool.slot(purpose), tuple(int(v) for v in pool.drain_reserve())))
    return merge(out)
