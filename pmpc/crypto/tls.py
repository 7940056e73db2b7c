"""Fleet PKI and TLS 1.3 contexts with mutual authentication.

The fleet owner creates one CA per fleet, a server certificate for the
coordinator and one client certificate per robot, all with ECDSA P-256
keys: OpenSSL 3 (and the older OpenSSL of a robot's Debian) negotiates
``ecdsa_secp256r1_sha256`` in TLS 1.3 for both server and client
authentication, and the keys are small enough to sign on the Tinker Board
quickly. Everything is built with ``cryptography``; nothing shells out.

A robot's identity is its certificate: subject CN = robot name and a SAN
URI ``pmpc://<fleet>/robot/<name>``. :func:`peer_identity` reads them from
the certificate the TLS layer has already verified, never from what the
robot claims in its Join message.
"""

from __future__ import annotations

import datetime as _dt
import ipaddress
import re
import ssl
from dataclasses import dataclass
from pathlib import Path
from typing import Iterable

from cryptography import x509
from cryptography.hazmat.primitives import hashes, serialization
from cryptography.hazmat.primitives.asymmetric import ec
from cryptography.x509.oid import ExtendedKeyUsageOID, NameOID

from pmpc.crypto.keystore import atomic_write

__all__ = [
    "TlsIdentityError", "Issued", "create_ca", "issue_server_cert", "issue_client_cert",
    "robot_uri", "cert_pem", "key_pem", "write_cert", "write_key", "load_cert", "load_key",
    "server_context", "client_context", "peer_identity",
]

_NAME = re.compile(r"[A-Za-z0-9][A-Za-z0-9._-]{0,63}")
_URI = re.compile(r"pmpc://([A-Za-z0-9][A-Za-z0-9._-]{0,63})/robot/([A-Za-z0-9][A-Za-z0-9._-]{0,63})")
CA_DAYS, LEAF_DAYS = 3650, 825


class TlsIdentityError(Exception):
    """The verified peer certificate does not name a robot of the expected fleet."""


@dataclass(frozen=True)
class Issued:
    """A certificate with its private key."""

    cert: x509.Certificate
    key: ec.EllipticCurvePrivateKey


def _name(common_name: str, fleet_id: str) -> x509.Name:
    return x509.Name([x509.NameAttribute(NameOID.ORGANIZATION_NAME, f"pmpc fleet {fleet_id}"),
                      x509.NameAttribute(NameOID.COMMON_NAME, common_name)])


def _check(value: str, what: str) -> str:
    if not _NAME.fullmatch(value):
        raise ValueError(f"{what} {value!r} must be 1-64 characters of [A-Za-z0-9._-]")
    return value


def robot_uri(fleet_id: str, robot: str) -> str:
    """The SAN URI that names ``robot`` of ``fleet_id``."""
    return f"pmpc://{_check(fleet_id, 'fleet id')}/robot/{_check(robot, 'robot name')}"


def _builder(subject: x509.Name, issuer: Issued | None, public_key: ec.EllipticCurvePublicKey,
             days: int, now: _dt.datetime | None) -> x509.CertificateBuilder:
    start = (now or _dt.datetime.now(_dt.timezone.utc)) - _dt.timedelta(minutes=5)  # clock skew
    issuer_key = (issuer.key if issuer else None)
    builder = (x509.CertificateBuilder()
               .subject_name(subject)
               .issuer_name(issuer.cert.subject if issuer else subject)
               .public_key(public_key)
               .serial_number(x509.random_serial_number())
               .not_valid_before(start)
               .not_valid_after(start + _dt.timedelta(days=days))
               .add_extension(x509.SubjectKeyIdentifier.from_public_key(public_key), critical=False))
    aki_source = issuer_key.public_key() if issuer_key else public_key
    return builder.add_extension(x509.AuthorityKeyIdentifier.from_issuer_public_key(aki_source), critical=False)


def create_ca(fleet_id: str, days: int = CA_DAYS, now: _dt.datetime | None = None) -> Issued:
    """A self-signed fleet CA that may sign leaf certificates only (path length 0)."""
    key = ec.generate_private_key(ec.SECP256R1())
    builder = (_builder(_name(f"pmpc fleet CA {_check(fleet_id, 'fleet id')}", fleet_id), None,
                        key.public_key(), days, now)
               .add_extension(x509.BasicConstraints(ca=True, path_length=0), critical=True)
               .add_extension(x509.KeyUsage(False, False, False, False, False, True, True, False, False),
                              critical=True))
    return Issued(builder.sign(key, hashes.SHA256()), key)


def _leaf(ca: Issued, subject: x509.Name, san: list[x509.GeneralName], usage: x509.ObjectIdentifier,
          days: int, now: _dt.datetime | None) -> Issued:
    key = ec.generate_private_key(ec.SECP256R1())
    builder = (_builder(subject, ca, key.public_key(), days, now)
               .add_extension(x509.BasicConstraints(ca=False, path_length=None), critical=True)
               .add_extension(x509.KeyUsage(True, False, False, False, False, False, False, False, False),
                              critical=True)
               .add_extension(x509.ExtendedKeyUsage([usage]), critical=False)
               .add_extension(x509.SubjectAlternativeName(san), critical=False))
    return Issued(builder.sign(ca.key, hashes.SHA256()), key)


def issue_server_cert(ca: Issued, fleet_id: str, names: Iterable[str] = (), ips: Iterable[str] = (),
                      days: int = LEAF_DAYS, now: _dt.datetime | None = None) -> Issued:
    """Coordinator certificate; SAN always has DNS localhost and IP 127.0.0.1."""
    dns = ["localhost", *[n for n in names if n != "localhost"]]
    addrs = ["127.0.0.1", *[a for a in ips if a != "127.0.0.1"]]
    san: list[x509.GeneralName] = [x509.DNSName(n) for n in dns]
    san += [x509.IPAddress(ipaddress.ip_address(a)) for a in addrs]
    return _leaf(ca, _name("pmpc coordinator", fleet_id), san, ExtendedKeyUsageOID.SERVER_AUTH, days, now)


def issue_client_cert(ca: Issued, fleet_id: str, robot: str, days: int = LEAF_DAYS,
                      now: _dt.datetime | None = None) -> Issued:
    """A robot's client certificate: CN = robot name, SAN URI pmpc://fleet/robot/name."""
    san: list[x509.GeneralName] = [x509.UniformResourceIdentifier(robot_uri(fleet_id, robot))]
    return _leaf(ca, _name(robot, fleet_id), san, ExtendedKeyUsageOID.CLIENT_AUTH, days, now)


def cert_pem(cert: x509.Certificate) -> bytes:
    return cert.public_bytes(serialization.Encoding.PEM)


def key_pem(key: ec.EllipticCurvePrivateKey) -> bytes:
    """Unencrypted PKCS#8 PEM: the files holding it are 0600."""
    return key.private_bytes(serialization.Encoding.PEM, serialization.PrivateFormat.PKCS8,
                             serialization.NoEncryption())


def write_cert(path: Path | str, cert: x509.Certificate) -> None:
    atomic_write(Path(path), cert_pem(cert), mode=0o600)


def write_key(path: Path | str, key: ec.EllipticCurvePrivateKey) -> None:
    atomic_write(Path(path), key_pem(key), mode=0o600)


def load_cert(path: Path | str) -> x509.Certificate:
    return x509.load_pem_x509_certificate(Path(path).read_bytes())


def load_key(path: Path | str, password: bytes | None = None) -> ec.EllipticCurvePrivateKey:
    key = serialization.load_pem_private_key(Path(path).read_bytes(), password=password)
    if not isinstance(key, ec.EllipticCurvePrivateKey):
        raise ValueError(f"{path}: not an EC private key")
    return key


def encrypt_key_pem(pem: bytes, password: bytes) -> bytes:
    """The same private key as PKCS#8 PEM encrypted with ``password`` (a sealed robot store's
    TLS key: without the passphrase a stolen store cannot even connect as its robot)."""
    key = serialization.load_pem_private_key(bytes(pem), password=None)
    return key.private_bytes(serialization.Encoding.PEM, serialization.PrivateFormat.PKCS8,
                             serialization.BestAvailableEncryption(bytes(password)))


def _tls13(ctx: ssl.SSLContext, ca: Path | str, cert: Path | str, key: Path | str,
           password: bytes | None = None) -> ssl.SSLContext:
    ctx.minimum_version = ssl.TLSVersion.TLSv1_3
    ctx.maximum_version = ssl.TLSVersion.TLSv1_3
    ctx.verify_mode = ssl.CERT_REQUIRED
    try:  # a damaged or mismatched PEM is the operator's problem to fix: one clear line, no traceback
        ctx.load_verify_locations(cafile=str(ca))
        ctx.load_cert_chain(certfile=str(cert), keyfile=str(key), password=password)
    except (ssl.SSLError, OSError) as exc:
        from pmpc.errors import UserError

        reason = getattr(exc, "reason", None) or getattr(exc, "strerror", None) or str(exc)
        raise UserError(f"cannot load TLS material ({ca}, {cert}, {key}): {reason}") from None
    return ctx


def server_context(ca: Path | str, cert: Path | str, key: Path | str) -> ssl.SSLContext:
    """Coordinator side: TLS 1.3 only, a client certificate from the fleet CA required."""
    return _tls13(ssl.SSLContext(ssl.PROTOCOL_TLS_SERVER), ca, cert, key)


def client_context(ca: Path | str, cert: Path | str, key: Path | str,
                   password: bytes | None = None) -> ssl.SSLContext:
    """Robot side: TLS 1.3 only, server verified against the fleet CA (hostname checked).
    ``password``: the key store's passphrase, when its TLS key is sealed with it."""
    ctx = ssl.SSLContext(ssl.PROTOCOL_TLS_CLIENT)
    ctx.check_hostname = True
    return _tls13(ctx, ca, cert, key, password)


def peer_identity(ssl_object: ssl.SSLObject | ssl.SSLSocket, fleet_id: str | None = None) -> str:
    """The robot name from the peer's *verified* certificate.

    CN and SAN URI must agree, and the URI's fleet must be ``fleet_id`` when
    given; any doubt raises :class:`TlsIdentityError`.
    """
    cert = ssl_object.getpeercert()
    if not cert:
        raise TlsIdentityError("peer presented no verified certificate")
    cns = [v for rdn in cert.get("subject", ()) for k, v in rdn if k == "commonName"]
    uris = [v for k, v in cert.get("subjectAltName", ()) if k == "URI"]
    matches = [m for m in (_URI.fullmatch(u) for u in uris) if m]
    if len(cns) != 1 or len(matches) != 1:
        raise TlsIdentityError("certificate must have one CN and one pmpc:// robot URI")
    fleet, name = matches[0].group(1), matches[0].group(2)
    if name != cns[0]:
        raise TlsIdentityError(f"certificate CN {cns[0]!r} disagrees with its URI {uris[0]!r}")
    if fleet_id is not None and fleet != fleet_id:
        raise TlsIdentityError(f"certificate is for fleet {fleet!r}, not {fleet_id!r}")
    return name
