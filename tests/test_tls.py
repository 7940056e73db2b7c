"""Fleet PKI and mutual TLS 1.3: real handshakes on loopback."""

from __future__ import annotations

import os
import socket
import ssl
import stat
import threading

import pytest
from cryptography import x509

from pmpc.crypto.tls import (
    TlsIdentityError, client_context, create_ca, issue_client_cert, issue_server_cert, load_cert,
    load_key, peer_identity, server_context, write_cert, write_key,
)

FLEET = "platoon4"


@pytest.fixture(scope="module")
def pki(tmp_path_factory):
    d = tmp_path_factory.mktemp("pki")
    ca = create_ca(FLEET)
    rogue_ca = create_ca(FLEET)  # same name, different key: must not be trusted
    files = {}
    for label, issued in {"ca": ca, "server": issue_server_cert(ca, FLEET, names=["coord.example"]),
                          "r1": issue_client_cert(ca, FLEET, "r1"),
                          "rogue": issue_client_cert(rogue_ca, FLEET, "r1"),
                          "other_fleet": issue_client_cert(ca, "elsewhere", "r2")}.items():
        write_cert(d / f"{label}.crt", issued.cert)
        write_key(d / f"{label}.key", issued.key)
        files[label] = (d / f"{label}.crt", d / f"{label}.key")
    return files


def handshake(pki, client_cert: str | None):
    """Run one TLS handshake on 127.0.0.1; return (server outcome, client outcome)."""
    ca = pki["ca"][0]
    server_ctx = server_context(ca, *pki["server"])
    if client_cert is None:
        client_ctx = ssl.SSLContext(ssl.PROTOCOL_TLS_CLIENT)
        client_ctx.minimum_version = ssl.TLSVersion.TLSv1_3
        client_ctx.load_verify_locations(cafile=str(ca))
    else:
        client_ctx = client_context(ca, *pki[client_cert])
    listener = socket.create_server(("127.0.0.1", 0))
    port = listener.getsockname()[1]
    result: dict[str, object] = {}

    def serve() -> None:
        conn, _ = listener.accept()
        conn.settimeout(30)
        try:
            with server_ctx.wrap_socket(conn, server_side=True) as tls:
                result["version"] = tls.version()
                result["identity"] = peer_identity(tls, fleet_id=FLEET)
                tls.sendall(b"hello " + str(result["identity"]).encode())
        except (ssl.SSLError, OSError) as exc:
            result["server_error"] = exc
        except TlsIdentityError as exc:
            result["identity_error"] = exc

    thread = threading.Thread(target=serve)
    thread.start()
    try:
        with socket.create_connection(("127.0.0.1", port), timeout=30) as raw:
            with client_ctx.wrap_socket(raw, server_hostname="localhost") as tls:
                result["client_data"] = tls.recv(100)
    except (ssl.SSLError, OSError) as exc:
        result["client_error"] = exc
    thread.join()
    listener.close()
    return result


def test_good_client_gets_tls13_and_identity_from_certificate(pki) -> None:
    result = handshake(pki, "r1")
    assert result["version"] == "TLSv1.3"
    assert result["identity"] == "r1"
    assert result["client_data"] == b"hello r1"


def test_client_from_another_ca_is_refused(pki) -> None:
    result = handshake(pki, "rogue")
    assert isinstance(result["server_error"], ssl.SSLCertVerificationError)
    assert "unknown ca" in str(result["client_error"]).lower()   # the client learns why
    assert "identity" not in result and "client_data" not in result


def test_client_without_certificate_is_refused(pki) -> None:
    result = handshake(pki, None)
    assert "did not return a certificate" in str(result["server_error"]).lower()
    assert "certificate required" in str(result["client_error"]).lower()
    assert "identity" not in result and "client_data" not in result


def test_certificate_of_another_fleet_fails_identity(pki) -> None:
    result = handshake(pki, "other_fleet")
    assert "identity_error" in result and "elsewhere" in str(result["identity_error"])


def test_certificate_contents(pki) -> None:
    server = load_cert(pki["server"][0])
    san = server.extensions.get_extension_for_class(x509.SubjectAlternativeName).value
    assert "localhost" in san.get_values_for_type(x509.DNSName)
    assert "coord.example" in san.get_values_for_type(x509.DNSName)
    assert [str(a) for a in san.get_values_for_type(x509.IPAddress)] == ["127.0.0.1"]
    client = load_cert(pki["r1"][0])
    uris = client.extensions.get_extension_for_class(x509.SubjectAlternativeName).value
    assert uris.get_values_for_type(x509.UniformResourceIdentifier) == ["pmpc://platoon4/robot/r1"]
    ca = load_cert(pki["ca"][0])
    assert ca.extensions.get_extension_for_class(x509.BasicConstraints).value.ca
    assert client.not_valid_after_utc > client.not_valid_before_utc
    assert (client.not_valid_after_utc - client.not_valid_before_utc).days == 825
    for _, key_path in pki.values():
        assert stat.S_IMODE(os.stat(key_path).st_mode) == 0o600
    assert load_key(pki["r1"][1]).public_key().public_numbers() == client.public_key().public_numbers()


def test_contexts_are_tls13_only_and_require_certificates(pki) -> None:
    ctx = server_context(pki["ca"][0], *pki["server"])
    assert ctx.minimum_version == ctx.maximum_version == ssl.TLSVersion.TLSv1_3
    assert ctx.verify_mode == ssl.CERT_REQUIRED
    cctx = client_context(pki["ca"][0], *pki["r1"])
    assert cctx.check_hostname and cctx.verify_mode == ssl.CERT_REQUIRED


def test_bad_names_are_refused() -> None:
    ca = create_ca(FLEET)
    with pytest.raises(ValueError):
        issue_client_cert(ca, FLEET, "r1/../x")
