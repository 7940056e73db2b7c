"""Robot key stores and coordinator bundles on disk.

A **robot key store** is a directory (0700) of 0600 files::

    meta.json        public facts: fingerprint, key size, creation time, robot,
                     fleet, whether sealed, KDF parameters, and a manifest of
                     every other file with its SHA-256
    paillier.jwk     the Paillier private key in python-paillier's JWK form
                     (``kty`` DAJ, base64url ``p``, ``q``, ``pub.n``: what
                     ``pheutil genpkey`` writes), wrapped with the fingerprint;
                     or ``paillier.jwk.sealed`` when a passphrase is used
    model.json       the robot's private model slice (opaque JSON from the
                     provisioning code), or ``model.json.sealed``
    x25519.json      the robot's X25519 private key (its pair keys with the
                     robots it seals contribution randomness for or from are
                     derived from it, :func:`pmpc.crypto.sealed.derive_pair_keys`),
                     or ``x25519.json.sealed``
    keys.json        the fleet owner's signed statements of the robots' public
                     keys at provisioning (:mod:`pmpc.crypto.key_statement`):
                     public, and the floor below which the robot accepts no
                     key statement from the coordinator
    tls/...          optional client certificate, key and fleet CA (PEM); in a
                     sealed store the key is PKCS#8 encrypted with the
                     passphrase, so a stolen store cannot connect as its robot

Sealed files use scrypt (parameters in ``meta.json``) and AES-256-GCM with
the file name and fingerprint as associated data, so a sealed file moved
between stores or renamed fails to open. Every JSON file carries the
fingerprint; PEM files are bound to it through the manifest digests.

A **coordinator bundle** holds only public material: ``manifest.json``
(format, fleet fingerprint = SHA-256 of the fleet CA certificate, fleet,
key size, extra info, file digests), ``keys.json`` (every robot's signed key
statement: one Paillier key per robot) and ``tls/ca.pem``; other files (encrypted matrices, slot layout) are added
by name with :func:`write_bundle` / :func:`add_bundle_files` and verified on
load.

Every problem while loading raises :class:`KeyStoreError` (a
:class:`~pmpc.errors.UserError`) with one line naming the file.
"""

from __future__ import annotations

import base64
import binascii
import datetime as _dt
import hashlib
import json
import os
import re
import secrets
import stat
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Mapping

from phe import PaillierPrivateKey, PaillierPublicKey

from pmpc.errors import UserError
from pmpc.wire.packed import key_fingerprint

__all__ = [
    "KeyStoreError", "STORE_FORMAT", "BUNDLE_FORMAT",
    "fingerprint_bytes", "format_fingerprint", "parse_fingerprint",
    "int_to_b64", "b64_to_int", "public_jwk", "private_jwk", "public_key_from_jwk",
    "private_key_from_jwk", "atomic_write", "fsync_dir", "check_private_permissions",
    "StoreInfo", "RobotKeyStore", "write_robot_store", "read_store_info", "load_robot_store",
    "X25519_FILE", "KEYS_FILE", "ca_fingerprint",
    "CoordinatorBundle", "write_bundle", "add_bundle_files", "load_bundle",
]

STORE_FORMAT = "pmpc-robot-keystore"
BUNDLE_FORMAT = "pmpc-coordinator-bundle"
FORMAT_VERSION = 1
KDF_DEFAULTS = {"name": "scrypt", "n": 2**15, "r": 8, "p": 1, "length": 32}
_B64 = re.compile(r"[A-Za-z0-9_-]+")
_FILE_NAME = re.compile(r"[A-Za-z0-9_][A-Za-z0-9._-]{0,99}(/[A-Za-z0-9_][A-Za-z0-9._-]{0,99}){0,3}")
_MAX_FILE = 256 * 1024 * 1024
X25519_FILE = "x25519.json"
KEYS_FILE = "keys.json"
_MAX_STATEMENTS = 1024


class KeyStoreError(UserError):
    """A key store or bundle that cannot be written or loaded, as one clear line."""


# --------------------------------------------------------------------------- fingerprints, JWK

def fingerprint_bytes(n: int) -> bytes:
    """The key's identity: SHA-256 of ``n`` (one definition: :func:`pmpc.wire.packed.key_fingerprint`)."""
    return key_fingerprint(n)


def format_fingerprint(fp: bytes) -> str:
    """Fingerprint as 16 space-separated groups of 4 hex digits."""
    h = fp.hex()
    return " ".join(h[i:i + 4] for i in range(0, len(h), 4))


def parse_fingerprint(text: str) -> bytes:
    """Inverse of :func:`format_fingerprint` (spaces and colons ignored)."""
    clean = text.replace(" ", "").replace(":", "")
    if len(clean) != 64:
        raise ValueError("a fingerprint has 64 hex digits")
    return bytes.fromhex(clean)


def int_to_b64(value: int) -> str:
    """Base64url (no padding) of a positive int's big-endian bytes, as phe's JWK."""
    if value <= 0:
        raise ValueError("JWK integers are positive")
    raw = value.to_bytes((value.bit_length() + 7) // 8, "big")
    return base64.urlsafe_b64encode(raw).rstrip(b"=").decode("ascii")


def b64_to_int(text: Any) -> int:
    """Strict inverse of :func:`int_to_b64`; ValueError on anything else."""
    if not isinstance(text, str) or not _B64.fullmatch(text):
        raise ValueError("not a base64url string")
    try:
        raw = base64.b64decode(text + "=" * (-len(text) % 4), altchars=b"-_", validate=True)
    except binascii.Error as exc:
        raise ValueError(f"bad base64url: {exc}") from None
    return int.from_bytes(raw, "big")


def public_jwk(public_key: PaillierPublicKey, kid: str) -> dict[str, Any]:
    """python-paillier's public JWK (docs/serialisation.rst)."""
    return {"kty": "DAJ", "alg": "PAI-GN1", "key_ops": ["encrypt"], "n": int_to_b64(public_key.n), "kid": kid}


def private_jwk(private_key: PaillierPrivateKey, kid: str) -> dict[str, Any]:
    """python-paillier's private JWK as ``pheutil genpkey`` writes it (``p``, ``q``, ``pub``)."""
    return {"kty": "DAJ", "key_ops": ["decrypt"], "p": int_to_b64(private_key.p),
            "q": int_to_b64(private_key.q), "pub": public_jwk(private_key.public_key, kid), "kid": kid}


def public_key_from_jwk(jwk: Any) -> PaillierPublicKey:
    """Parse a public JWK; ValueError on any defect."""
    if not isinstance(jwk, dict) or jwk.get("kty") != "DAJ" or jwk.get("alg") != "PAI-GN1":
        raise ValueError("not a Paillier (kty DAJ, alg PAI-GN1) public key")
    if "encrypt" not in (jwk.get("key_ops") or []):
        raise ValueError("public key lacks key_ops 'encrypt'")
    n = b64_to_int(jwk.get("n"))
    if n < 3 or n % 2 == 0:
        raise ValueError("modulus n is not a valid Paillier modulus")
    return PaillierPublicKey(n)


def private_key_from_jwk(jwk: Any) -> PaillierPrivateKey:
    """Parse a private JWK and check ``p * q == n``; ValueError on any defect."""
    if not isinstance(jwk, dict) or jwk.get("kty") != "DAJ" or "decrypt" not in (jwk.get("key_ops") or []):
        raise ValueError("not a Paillier (kty DAJ) private key")
    public = public_key_from_jwk(jwk.get("pub"))
    p, q = b64_to_int(jwk.get("p")), b64_to_int(jwk.get("q"))
    if p < 2 or q < 2 or p == q or p * q != public.n:
        raise ValueError("p * q does not equal the public modulus n")
    return PaillierPrivateKey(public, p, q)


# --------------------------------------------------------------------------- files

def fsync_dir(directory: Path) -> None:
    """Make a rename or unlink in ``directory`` durable (the folder's entry, not only the file)."""
    fd = os.open(directory, os.O_RDONLY)
    try:
        os.fsync(fd)
    finally:
        os.close(fd)


def atomic_write(path: Path, data: bytes, mode: int = 0o600) -> None:
    """Write via a same-directory temp file, fsync, rename: readers never see half a file."""
    path = Path(path)
    tmp = path.with_name(f".{path.name}.{secrets.token_hex(4)}.tmp")
    fd = os.open(tmp, os.O_WRONLY | os.O_CREAT | os.O_EXCL, mode)
    try:
        with os.fdopen(fd, "wb") as fh:
            fh.write(data)
            fh.flush()
            os.fsync(fh.fileno())
        os.chmod(tmp, mode)
        os.replace(tmp, path)
    except BaseException:
        tmp.unlink(missing_ok=True)
        raise
    fsync_dir(path.parent)


def _make_dir(path: Path, mode: int = 0o700) -> None:
    path.mkdir(parents=True, exist_ok=True, mode=mode)
    os.chmod(path, mode)


def check_private_permissions(path: Path) -> str | None:
    """None if ``path`` is private to its owner, else the problem and its fix."""
    mode = stat.S_IMODE(os.stat(path).st_mode)
    if mode & 0o077:
        return (f"{path}: permissions {mode:04o} let group/others access a secret; "
                f"fix with: chmod 600 {path}")
    return None


def _read(path: Path, what: str) -> bytes:
    try:
        if os.stat(path).st_size > _MAX_FILE:
            raise KeyStoreError(f"{path}: {what} is implausibly large")
        return path.read_bytes()
    except FileNotFoundError:
        raise KeyStoreError(f"{path}: {what} is missing") from None
    except OSError as exc:
        raise KeyStoreError(f"{path}: cannot read {what}: {exc.strerror}") from None


def _json(data: bytes, path: Path, what: str) -> dict[str, Any]:
    try:
        obj = json.loads(data.decode("utf-8"))
    except (UnicodeDecodeError, ValueError):
        raise KeyStoreError(f"{path}: {what} is not valid JSON (truncated or corrupted?)") from None
    if not isinstance(obj, dict):
        raise KeyStoreError(f"{path}: {what} must be a JSON object")
    return obj


def _dump(obj: Any) -> bytes:
    return (json.dumps(obj, indent=2, sort_keys=True) + "\n").encode("utf-8")


def _sha256(data: bytes) -> str:
    return hashlib.sha256(data).hexdigest()


def _check_name(name: str) -> str:
    if not _FILE_NAME.fullmatch(name) or ".." in name.split("/"):
        raise KeyStoreError(f"bad file name in store: {name!r}")
    return name


def _verify_manifest(directory: Path, files: Any, owner: str) -> dict[str, Path]:
    """Check every listed file's digest; return name -> path."""
    if not isinstance(files, dict):
        raise KeyStoreError(f"{directory / owner}: 'files' must map names to SHA-256 digests")
    out = {}
    for name, digest in files.items():
        path = directory / _check_name(name)
        if _sha256(_read(path, "a listed file")) != digest:
            raise KeyStoreError(f"{path}: SHA-256 does not match {owner} (file truncated or changed)")
        out[name] = path
    return out


# --------------------------------------------------------------------------- sealing

def _passphrase_bytes(passphrase: str | bytes) -> bytes:
    return passphrase.encode() if isinstance(passphrase, str) else bytes(passphrase)


def _derive(passphrase: str | bytes, kdf: Mapping[str, Any]) -> bytes:
    from cryptography.hazmat.primitives.kdf.scrypt import Scrypt

    secret = passphrase.encode("utf-8") if isinstance(passphrase, str) else passphrase
    try:
        salt = base64.b64decode(kdf["salt"], validate=True)
        return Scrypt(salt=salt, length=int(kdf["length"]), n=int(kdf["n"]), r=int(kdf["r"]),
                      p=int(kdf["p"])).derive(secret)
    except (KeyError, TypeError, ValueError, binascii.Error, OverflowError, MemoryError):
        raise KeyStoreError("meta.json: KDF parameters are invalid") from None


def _aad(name: str, fp: bytes) -> bytes:
    return f"{STORE_FORMAT}/{FORMAT_VERSION}|{name}|{fp.hex()}".encode()


def _seal(key: bytes, name: str, fp: bytes, plaintext: bytes) -> bytes:
    from cryptography.hazmat.primitives.ciphers.aead import AESGCM

    nonce = secrets.token_bytes(12)
    ct = AESGCM(key).encrypt(nonce, plaintext, _aad(name, fp))
    return _dump({"format": "pmpc-sealed", "cipher": "AES-256-GCM", "fingerprint": format_fingerprint(fp),
                  "nonce": base64.b64encode(nonce).decode(), "ciphertext": base64.b64encode(ct).decode()})


def _unseal(key: bytes, path: Path, fp: bytes) -> bytes:
    from cryptography.exceptions import InvalidTag
    from cryptography.hazmat.primitives.ciphers.aead import AESGCM

    obj = _json(_read(path, "sealed file"), path, "sealed file")
    _check_fp(obj, fp, path)
    try:
        nonce = base64.b64decode(obj["nonce"], validate=True)
        ct = base64.b64decode(obj["ciphertext"], validate=True)
        return AESGCM(key).decrypt(nonce, ct, _aad(path.name.removesuffix(".sealed"), fp))
    except InvalidTag:
        raise KeyStoreError(f"{path}: wrong passphrase (or the file was altered)") from None
    except (KeyError, TypeError, ValueError, binascii.Error):
        raise KeyStoreError(f"{path}: sealed file is malformed") from None


def _check_fp(obj: Mapping[str, Any], fp: bytes, path: Path) -> None:
    if obj.get("fingerprint") != format_fingerprint(fp):
        raise KeyStoreError(f"{path}: key fingerprint {obj.get('fingerprint')!r} does not match "
                            f"this store's {format_fingerprint(fp)!r}")


# --------------------------------------------------------------------------- robot store

@dataclass(frozen=True)
class StoreInfo:
    """Public facts of a robot key store (``meta.json``); loading needs no secret."""

    directory: Path
    fingerprint: bytes
    key_bits: int
    created: str
    robot: str
    fleet_id: str
    encrypted: bool
    files: dict[str, str]
    tls: dict[str, str]
    kdf: dict[str, Any] | None

    @property
    def fingerprint_text(self) -> str:
        """Fingerprint in hex groups, as printed by ``pmpc keys show``."""
        return format_fingerprint(self.fingerprint)

    def secret_files(self) -> list[Path]:
        """Files that must be 0600: key, model, pair keys, TLS key."""
        names = [n for n in self.files if n.startswith(("paillier.jwk", "model.json", X25519_FILE))]
        if "key" in self.tls:
            names.append(self.tls["key"])
        return [self.directory / n for n in names]

    def permission_problems(self) -> list[str]:
        """One line per secret file that group/others can access."""
        out = []
        for path in self.secret_files():
            try:
                problem = check_private_permissions(path)
            except FileNotFoundError:
                problem = f"{path}: missing"
            if problem:
                out.append(problem)
        return out


@dataclass(frozen=True)
class RobotKeyStore:
    """A fully loaded robot key store."""

    info: StoreInfo
    private_key: PaillierPrivateKey
    model: dict[str, Any]
    tls_paths: dict[str, Path] = field(default_factory=dict)
    #: The robot's X25519 private key (raw 32 bytes): its pair keys are derived from it.
    x25519_private: bytes | None = None
    #: Signed key statements of the fleet's robots at provisioning (blobs).
    statements: tuple[bytes, ...] = ()
    #: The password of ``tls/key.pem`` (a sealed store's passphrase; in memory only).
    tls_password: bytes | None = None

    @property
    def public_key(self) -> PaillierPublicKey:
        return self.private_key.public_key

    @property
    def fingerprint(self) -> bytes:
        return self.info.fingerprint


def _now() -> str:
    return _dt.datetime.now(_dt.timezone.utc).replace(microsecond=0).isoformat()


def write_robot_store(directory: Path | str, private_key: PaillierPrivateKey, *, robot: str, fleet_id: str,
                      model: Mapping[str, Any], passphrase: str | bytes | None = None,
                      tls: Mapping[str, bytes] | None = None, kdf_n: int = KDF_DEFAULTS["n"],
                      created: str | None = None, x25519_private: bytes | None = None,
                      statements: tuple[bytes, ...] = ()) -> StoreInfo:
    """Write a robot's key store; ``tls`` maps ``cert``/``key``/``ca`` to PEM bytes,
    ``x25519_private`` is sealed like the key, ``statements`` (signed key
    statements, public) go to ``keys.json``.

    ``meta.json`` is written last, so a store interrupted half-way has no
    manifest and refuses to load rather than loading half a key.
    """
    directory = Path(directory)
    _make_dir(directory)
    fp = fingerprint_bytes(private_key.public_key.n)
    fps = format_fingerprint(fp)
    kid = f"pmpc {fleet_id}/{robot} {fps}"
    files: dict[str, bytes] = {}
    key_doc = _dump({"format": STORE_FORMAT, "fingerprint": fps, "jwk": private_jwk(private_key, kid)})
    model_doc = _dump({"format": STORE_FORMAT, "fingerprint": fps, "robot": robot, "model": dict(model)})
    docs = {"paillier.jwk": key_doc, "model.json": model_doc}
    if x25519_private is not None:
        if type(x25519_private) is not bytes or len(x25519_private) != 32:
            raise KeyStoreError("an X25519 private key is 32 bytes")
        docs[X25519_FILE] = _dump({"format": STORE_FORMAT, "fingerprint": fps, "robot": robot,
                                   "x25519": base64.b64encode(x25519_private).decode()})
    kdf = None
    if passphrase is not None:
        kdf = dict(KDF_DEFAULTS, n=kdf_n, salt=base64.b64encode(secrets.token_bytes(16)).decode())
        key = _derive(passphrase, kdf)
        for name, doc in docs.items():
            files[f"{name}.sealed"] = _seal(key, name, fp, doc)
    else:
        files.update(docs)
    if statements:
        files[KEYS_FILE] = _statements_doc(statements, fps, robot)
    tls_names = {}
    if tls:
        _make_dir(directory / "tls")
        for role in ("cert", "key", "ca"):
            if role in tls:
                tls_names[role] = f"tls/{role}.pem"
                files[tls_names[role]] = bytes(tls[role])
        if "key" in tls and passphrase is not None:
            from pmpc.crypto.tls import encrypt_key_pem

            files["tls/key.pem"] = encrypt_key_pem(tls["key"], _passphrase_bytes(passphrase))
    for name, data in files.items():
        atomic_write(directory / name, data)
    meta = {"format": STORE_FORMAT, "version": FORMAT_VERSION, "fingerprint": fps,
            "key_bits": private_key.public_key.n.bit_length(), "created": created or _now(),
            "robot": robot, "fleet_id": fleet_id, "encrypted": passphrase is not None, "kdf": kdf,
            "tls": tls_names, "files": {name: _sha256(data) for name, data in files.items()}}
    atomic_write(directory / "meta.json", _dump(meta))
    return read_store_info(directory)


def read_store_info(directory: Path | str) -> StoreInfo:
    """Parse ``meta.json`` only (no secret read, no passphrase needed)."""
    directory = Path(directory)
    if not directory.exists():
        raise KeyStoreError(f"{directory}: no such directory")
    if not directory.is_dir():
        raise KeyStoreError(f"{directory}: not a key store directory")
    path = directory / "meta.json"
    meta = _json(_read(path, "key store metadata"), path, "key store metadata")
    if meta.get("format") != STORE_FORMAT or meta.get("version") != FORMAT_VERSION:
        raise KeyStoreError(f"{path}: not a pmpc robot key store (format {meta.get('format')!r})")
    try:
        fp = parse_fingerprint(meta["fingerprint"])
        info = StoreInfo(directory, fp, int(meta["key_bits"]), str(meta["created"]), str(meta["robot"]),
                         str(meta["fleet_id"]), bool(meta["encrypted"]), dict(meta["files"]),
                         dict(meta.get("tls") or {}), meta.get("kdf"))
    except (KeyError, TypeError, ValueError, AttributeError):
        raise KeyStoreError(f"{path}: metadata fields are missing or malformed") from None
    if info.encrypted and not isinstance(info.kdf, dict):
        raise KeyStoreError(f"{path}: store is marked encrypted but has no KDF parameters")
    return info


def load_robot_store(directory: Path | str, passphrase: str | bytes | None = None) -> RobotKeyStore:
    """Load and cross-check everything: permissions, digests, fingerprints, key."""
    info = read_store_info(directory)
    problems = info.permission_problems()
    if problems:
        raise KeyStoreError(problems[0], lines=problems)
    paths = _verify_manifest(info.directory, info.files, "meta.json")
    x_name = X25519_FILE + (".sealed" if info.encrypted else "")
    x_doc = None
    if info.encrypted:
        if passphrase is None:
            raise KeyStoreError(f"{info.directory}: key store is encrypted; a passphrase is needed")
        key = _derive(passphrase, info.kdf or {})
        key_doc = _unseal(key, info.directory / "paillier.jwk.sealed", info.fingerprint)
        model_doc = _unseal(key, info.directory / "model.json.sealed", info.fingerprint)
        if x_name in info.files:
            x_doc = _unseal(key, info.directory / x_name, info.fingerprint)
    else:
        key_doc = _read(info.directory / "paillier.jwk", "private key")
        model_doc = _read(info.directory / "model.json", "model slice")
        if x_name in info.files:
            x_doc = _read(info.directory / x_name, "X25519 key")
    private_key = _parse_key(key_doc, info)
    model = _parse_model(model_doc, info)
    x25519 = _parse_x25519(x_doc, info) if x_doc is not None else None
    statements = (_parse_statements(_read(info.directory / KEYS_FILE, "key statements"), info)
                  if KEYS_FILE in info.files else ())
    tls_paths = {role: info.directory / _check_name(name) for role, name in info.tls.items()}
    missing = [str(p) for p in tls_paths.values() if p not in paths.values()]
    if missing:
        raise KeyStoreError(f"{missing[0]}: TLS file is not in the manifest")
    password = _passphrase_bytes(passphrase) if info.encrypted and passphrase is not None else None
    return RobotKeyStore(info, private_key, model, tls_paths, x25519, statements, password)


def _parse_key(data: bytes, info: StoreInfo) -> PaillierPrivateKey:
    path = info.directory / "paillier.jwk"
    doc = _json(data, path, "private key")
    _check_fp(doc, info.fingerprint, path)
    try:
        key = private_key_from_jwk(doc.get("jwk"))
    except ValueError as exc:
        raise KeyStoreError(f"{path}: invalid private key: {exc}") from None
    if fingerprint_bytes(key.public_key.n) != info.fingerprint:
        raise KeyStoreError(f"{path}: the key's modulus does not have the recorded fingerprint")
    if key.public_key.n.bit_length() != info.key_bits:
        raise KeyStoreError(f"{path}: key has {key.public_key.n.bit_length()} bits, meta.json says {info.key_bits}")
    return key


def _parse_x25519(data: bytes, info: StoreInfo) -> bytes:
    path = info.directory / X25519_FILE
    doc = _json(data, path, "X25519 key")
    _check_fp(doc, info.fingerprint, path)
    try:
        if doc.get("robot") != info.robot:
            raise ValueError
        key = base64.b64decode(str(doc["x25519"]), validate=True)
    except (KeyError, ValueError, binascii.Error):
        raise KeyStoreError(f"{path}: X25519 key is not robot {info.robot!r}'s or malformed") from None
    if len(key) != 32:
        raise KeyStoreError(f"{path}: an X25519 private key is 32 bytes")
    return key


def _statements_doc(statements: tuple[bytes, ...], fps: str, robot: str) -> bytes:
    return _dump({"format": STORE_FORMAT, "fingerprint": fps, "robot": robot,
                  "statements": [base64.b64encode(b).decode() for b in statements]})


def _parse_statements(data: bytes, info: StoreInfo) -> tuple[bytes, ...]:
    """The blobs only: the caller verifies them against the fleet CA (it knows the fleet)."""
    path = info.directory / KEYS_FILE
    doc = _json(data, path, "key statements")
    _check_fp(doc, info.fingerprint, path)
    items = doc.get("statements")
    if doc.get("robot") != info.robot or not isinstance(items, list) or not 0 < len(items) <= _MAX_STATEMENTS:
        raise KeyStoreError(f"{path}: key statements are not robot {info.robot!r}'s or malformed")
    try:
        return tuple(base64.b64decode(str(t), validate=True) for t in items)
    except (ValueError, binascii.Error):
        raise KeyStoreError(f"{path}: a key statement is not base64") from None


def _parse_model(data: bytes, info: StoreInfo) -> dict[str, Any]:
    path = info.directory / "model.json"
    doc = _json(data, path, "model slice")
    _check_fp(doc, info.fingerprint, path)
    if doc.get("robot") != info.robot or not isinstance(doc.get("model"), dict):
        raise KeyStoreError(f"{path}: model slice is not robot {info.robot!r}'s")
    return doc["model"]


# --------------------------------------------------------------------------- coordinator bundle

def ca_fingerprint(ca_pem: bytes) -> bytes:
    """The fleet's identity: SHA-256 of its CA certificate (DER). Stable across re-keys."""
    from cryptography import x509
    from cryptography.hazmat.primitives.serialization import Encoding

    try:
        cert = x509.load_pem_x509_certificate(bytes(ca_pem))
    except ValueError:
        raise KeyStoreError("fleet CA certificate is not PEM") from None
    return hashlib.sha256(cert.public_bytes(Encoding.DER)).digest()


@dataclass(frozen=True)
class CoordinatorBundle:
    """A verified coordinator bundle: every robot's signed public key plus named files."""

    directory: Path
    keys: Any            # pmpc.crypto.key_statement.KeySet
    fingerprint: bytes   # the fleet's (its CA certificate's)
    fleet_id: str
    key_bits: int
    created: str
    info: dict[str, Any]
    files: dict[str, Path]

    @property
    def public_keys(self) -> tuple[PaillierPublicKey, ...]:
        """Every robot's Paillier public key, by robot index."""
        return tuple(self.keys[i].public_key() for i in range(len(self.keys)))

    def read(self, name: str) -> bytes:
        """A listed file's bytes, re-checked against the manifest digest."""
        if name not in self.files:
            raise KeyStoreError(f"{self.directory}: bundle has no file {name!r}")
        manifest = _json(_read(self.directory / "manifest.json", "manifest"),
                         self.directory / "manifest.json", "manifest")
        data = _read(self.files[name], "bundle file")
        if _sha256(data) != manifest.get("files", {}).get(name):
            raise KeyStoreError(f"{self.files[name]}: SHA-256 does not match manifest.json")
        return data


BUNDLE_CA = "tls/ca.pem"


def write_bundle(directory: Path | str, statements: tuple[bytes, ...], *, fleet_id: str, ca_pem: bytes,
                 key_bits: int, files: Mapping[str, bytes] | None = None,
                 info: Mapping[str, Any] | None = None, created: str | None = None) -> CoordinatorBundle:
    """Write a bundle; ``statements`` (every robot's signed key, robot order) go to
    ``keys.json``, ``ca_pem`` to ``tls/ca.pem``; ``files`` (name -> bytes) join them."""
    directory = Path(directory)
    _make_dir(directory)
    fps = format_fingerprint(ca_fingerprint(ca_pem))
    all_files = {KEYS_FILE: _bundle_keys_doc(fps, fleet_id, statements), BUNDLE_CA: bytes(ca_pem),
                 **{_check_name(k): bytes(v) for k, v in (files or {}).items()}}
    manifest = {"format": BUNDLE_FORMAT, "version": FORMAT_VERSION, "fingerprint": fps, "fleet_id": fleet_id,
                "key_bits": int(key_bits), "created": created or _now(),
                "info": dict(info or {}), "files": {}}
    _write_bundle_files(directory, manifest, all_files)
    return load_bundle(directory)


def _bundle_keys_doc(fps: str, fleet_id: str, statements: tuple[bytes, ...]) -> bytes:
    return _dump({"format": BUNDLE_FORMAT, "fingerprint": fps, "fleet_id": fleet_id,
                  "statements": [base64.b64encode(b).decode() for b in statements]})


def bundle_statements_doc(bundle: CoordinatorBundle, statements: tuple[bytes, ...]) -> bytes:
    """``keys.json`` of ``bundle`` with ``statements`` in place of its current ones (re-keying)."""
    return _bundle_keys_doc(format_fingerprint(bundle.fingerprint), bundle.fleet_id, statements)


def add_bundle_files(directory: Path | str, files: Mapping[str, bytes],
                     info: Mapping[str, Any] | None = None) -> CoordinatorBundle:
    """Add or replace files (and merge ``info``) in an existing, valid bundle."""
    bundle = load_bundle(directory)
    path = bundle.directory / "manifest.json"
    manifest = _json(_read(path, "manifest"), path, "manifest")
    manifest["info"] = {**manifest.get("info", {}), **dict(info or {})}
    _write_bundle_files(bundle.directory, manifest, {_check_name(k): bytes(v) for k, v in files.items()})
    return load_bundle(directory)


def _write_bundle_files(directory: Path, manifest: dict[str, Any], files: Mapping[str, bytes]) -> None:
    for name, data in files.items():
        if "/" in name:
            _make_dir((directory / name).parent)
        atomic_write(directory / name, data)
        manifest["files"][name] = _sha256(data)
    atomic_write(directory / "manifest.json", _dump(manifest))


def load_bundle(directory: Path | str) -> CoordinatorBundle:
    """Load a bundle, verifying format, every digest, the fleet CA and every key statement."""
    from pmpc.crypto.key_statement import KeySet, ca_public_key, verify_statement

    directory = Path(directory)
    if not directory.exists():
        raise KeyStoreError(f"{directory}: no such directory")
    path = directory / "manifest.json"
    manifest = _json(_read(path, "bundle manifest"), path, "bundle manifest")
    if manifest.get("format") != BUNDLE_FORMAT or manifest.get("version") != FORMAT_VERSION:
        raise KeyStoreError(f"{path}: not a pmpc coordinator bundle (format {manifest.get('format')!r})")
    files = _verify_manifest(directory, manifest.get("files"), "manifest.json")
    try:
        fp = parse_fingerprint(manifest["fingerprint"])
        fleet_id, key_bits = str(manifest["fleet_id"]), int(manifest["key_bits"])
        created, info = str(manifest["created"]), dict(manifest.get("info") or {})
    except (KeyError, TypeError, ValueError):
        raise KeyStoreError(f"{path}: manifest fields are missing or malformed") from None
    for name in (KEYS_FILE, BUNDLE_CA):
        if name not in files:
            raise KeyStoreError(f"{path}: bundle lists no {name} (made by an older pmpc with one shared "
                                f"key? provision the fleet again)")
    ca_pem = _read(files[BUNDLE_CA], "fleet CA")
    if ca_fingerprint(ca_pem) != fp:
        raise KeyStoreError(f"{files[BUNDLE_CA]}: fleet CA does not have the manifest's fingerprint")
    keys_path = files[KEYS_FILE]
    doc = _json(_read(keys_path, "key statements"), keys_path, "key statements")
    _check_fp(doc, fp, keys_path)
    try:
        ca = ca_public_key(ca_pem)
        blobs = [base64.b64decode(str(t), validate=True) for t in doc["statements"]]
        keys = KeySet(fleet_id, (verify_statement(b, ca, fleet_id) for b in blobs))
    except (KeyError, TypeError, ValueError, binascii.Error) as exc:
        raise KeyStoreError(f"{keys_path}: key statements are malformed: {exc}") from None
    if sorted(keys.statements) != list(range(len(blobs))) or not blobs:
        raise KeyStoreError(f"{keys_path}: one key statement per robot 0..V-1 is needed")
    if any(keys[i].key_bits != key_bits for i in range(len(keys))):
        raise KeyStoreError(f"{keys_path}: every robot's key must have the manifest's {key_bits} bits")
    return CoordinatorBundle(directory, keys, fp, fleet_id, key_bits, created, info, files)
