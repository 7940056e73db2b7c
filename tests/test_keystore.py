"""Robot key stores and coordinator bundles: format, permissions, tamper detection, CLI."""

from __future__ import annotations

import base64
import hashlib
import json
import os
import stat

import phe
import pytest

from pmpc_app.cli import main
from pmpc.crypto.keystore import (
    KeyStoreError, add_bundle_files, b64_to_int, fingerprint_bytes, format_fingerprint, int_to_b64,
    load_bundle, load_robot_store, parse_fingerprint, read_store_info, write_bundle, write_robot_store,
)

PUB, PRIV = phe.generate_paillier_keypair(n_length=512)
MODEL = {"G": [[1.5, -2.0], [0.25, 3.0]], "controller": {"kp": 0.7}}
KDF_N = 2**12  # fast in tests; the default is 2**15


def signed_bundle(d, **kw):
    """A bundle with one robot's key statement signed by a fresh fleet CA."""
    from pmpc.crypto.key_statement import sign_statement
    from pmpc.crypto.tls import cert_pem, create_ca

    ca = create_ca("platoon4")
    st = sign_statement(ca.key, fleet_id="platoon4", robot="r1", index=0, n=PUB.n, x25519=bytes(32), serial=0)
    return write_bundle(d, (st,), fleet_id="platoon4", ca_pem=cert_pem(ca.cert), key_bits=PUB.n.bit_length(), **kw)


def store(tmp_path, **kw):
    d = tmp_path / "robots" / "r1"
    write_robot_store(d, PRIV, robot="r1", fleet_id="platoon4", model=MODEL, kdf_n=KDF_N, **kw)
    return d


def test_fingerprint_is_sha256_of_big_endian_modulus() -> None:
    n = 0x0102030405
    assert fingerprint_bytes(n) == hashlib.sha256(bytes([1, 2, 3, 4, 5])).digest()
    text = format_fingerprint(fingerprint_bytes(n))
    assert len(text.split(" ")) == 16 and all(len(g) == 4 for g in text.split(" "))
    assert parse_fingerprint(text) == fingerprint_bytes(n)


def test_base64url_ints_match_phe() -> None:
    for value in (1, 255, 256, PUB.n, PRIV.p):
        assert int_to_b64(value) == phe.util.int_to_base64(value)
        assert b64_to_int(phe.util.int_to_base64(value)) == value
    for bad in ("ab=c", "a b", "", 12, "ab+/"):
        with pytest.raises(ValueError):
            b64_to_int(bad)


def test_plain_store_round_trip_layout_and_modes(tmp_path) -> None:
    d = store(tmp_path)
    loaded = load_robot_store(d)
    assert (loaded.private_key.p, loaded.private_key.q) == (PRIV.p, PRIV.q)
    assert loaded.model == MODEL and loaded.public_key.n == PUB.n
    assert stat.S_IMODE(os.stat(d).st_mode) == 0o700
    for name in ("meta.json", "paillier.jwk", "model.json"):
        assert stat.S_IMODE(os.stat(d / name).st_mode) == 0o600
    assert not [p for p in d.iterdir() if p.name.endswith(".tmp")]
    meta = json.loads((d / "meta.json").read_text())
    assert meta["key_bits"] == 512 and meta["robot"] == "r1" and meta["fleet_id"] == "platoon4"
    assert meta["fingerprint"] == format_fingerprint(fingerprint_bytes(PUB.n))
    for name in ("paillier.jwk", "model.json"):
        assert json.loads((d / name).read_text())["fingerprint"] == meta["fingerprint"]


def test_private_jwk_is_what_pheutil_reads(tmp_path) -> None:
    """phe's own CLI (pheutil) decrypts with our key file: the JWK is faithful."""
    CliRunner = pytest.importorskip("click.testing", reason="pheutil needs click").CliRunner
    from phe.command_line import cli

    d = store(tmp_path)
    jwk = json.loads((d / "paillier.jwk").read_text())["jwk"]
    assert jwk["kty"] == "DAJ" and jwk["key_ops"] == ["decrypt"] and jwk["pub"]["alg"] == "PAI-GN1"
    (tmp_path / "priv.json").write_text(json.dumps(jwk))
    (tmp_path / "pub.json").write_text(json.dumps(jwk["pub"]))
    runner = CliRunner()
    enc = runner.invoke(cli, ["encrypt", str(tmp_path / "pub.json"), "3.25"])
    (tmp_path / "ct.json").write_text(enc.stdout.strip().splitlines()[-1])
    dec = runner.invoke(cli, ["decrypt", str(tmp_path / "priv.json"), str(tmp_path / "ct.json")])
    assert dec.exit_code == 0 and float(dec.stdout.strip().splitlines()[-1]) == 3.25


def test_sealed_store_needs_the_right_passphrase(tmp_path) -> None:
    d = store(tmp_path, passphrase="correct horse")
    assert not (d / "paillier.jwk").exists()
    raw = (d / "paillier.jwk.sealed").read_text() + (d / "model.json.sealed").read_text()
    assert int_to_b64(PRIV.p) not in raw and "1.5" not in raw
    assert load_robot_store(d, "correct horse").private_key.q == PRIV.q
    with pytest.raises(KeyStoreError, match="wrong passphrase"):
        load_robot_store(d, "wrong")
    with pytest.raises(KeyStoreError, match="passphrase is needed"):
        load_robot_store(d)
    meta = json.loads((d / "meta.json").read_text())
    assert meta["encrypted"] and meta["kdf"]["name"] == "scrypt" and meta["kdf"]["n"] == KDF_N


def test_group_readable_key_is_refused_with_the_fix(tmp_path) -> None:
    d = store(tmp_path)
    os.chmod(d / "paillier.jwk", 0o640)
    with pytest.raises(KeyStoreError) as info:
        load_robot_store(d)
    assert str(d / "paillier.jwk") in str(info.value) and "chmod 600" in str(info.value)


@pytest.mark.parametrize("damage", ["truncate", "json", "fingerprint", "swap_model"])
def test_tampered_store_fails_with_one_clear_error(tmp_path, damage) -> None:
    d = store(tmp_path)
    key_file = d / "paillier.jwk"
    if damage == "truncate":
        key_file.write_bytes(key_file.read_bytes()[:100])
    elif damage == "json":
        (d / "meta.json").write_text("{not json")
    elif damage == "fingerprint":
        other_pub, other_priv = phe.generate_paillier_keypair(n_length=512)
        other = tmp_path / "other"
        write_robot_store(other, other_priv, robot="r1", fleet_id="platoon4", model=MODEL)
        meta = json.loads((d / "meta.json").read_text())
        (d / "paillier.jwk").write_bytes((other / "paillier.jwk").read_bytes())
        meta["files"]["paillier.jwk"] = hashlib.sha256(key_file.read_bytes()).hexdigest()
        (d / "meta.json").write_text(json.dumps(meta))  # digest fixed: only the fingerprint disagrees
    else:
        sealed = tmp_path / "sealed"
        write_robot_store(sealed, PRIV, robot="r1", fleet_id="platoon4", model=MODEL, passphrase="pw",
                          kdf_n=KDF_N)
        meta = json.loads((sealed / "meta.json").read_text())
        (sealed / "paillier.jwk.sealed").write_bytes((sealed / "model.json.sealed").read_bytes())
        meta["files"]["paillier.jwk.sealed"] = meta["files"]["model.json.sealed"]
        (sealed / "meta.json").write_text(json.dumps(meta))
        d = sealed
    with pytest.raises(KeyStoreError) as info:
        load_robot_store(d, "pw" if damage == "swap_model" else None)
    message = str(info.value)
    assert str(d) in message and "\n" not in message
    expected = {"truncate": "SHA-256", "json": "not valid JSON", "fingerprint": "fingerprint",
                "swap_model": "wrong passphrase"}[damage]
    assert expected in message


def test_tls_material_is_stored_and_listed(tmp_path) -> None:
    d = store(tmp_path, tls={"cert": b"CERT PEM", "key": b"KEY PEM", "ca": b"CA PEM"})
    loaded = load_robot_store(d)
    assert loaded.tls_paths["key"].read_bytes() == b"KEY PEM"
    assert stat.S_IMODE(os.stat(loaded.tls_paths["key"]).st_mode) == 0o600
    os.chmod(loaded.tls_paths["key"], 0o644)
    with pytest.raises(KeyStoreError, match="chmod 600"):
        load_robot_store(d)


def test_bundle_round_trip_extension_and_tamper(tmp_path) -> None:
    d = tmp_path / "coordinator"
    bundle = signed_bundle(d, files={"layout.json": b'{"slots": [10, 9]}'}, info={"eta": 0.01})
    assert bundle.public_keys[0].n == PUB.n and bundle.read("layout.json") == b'{"slots": [10, 9]}'
    text = "".join(p.read_text() for p in d.rglob("*") if p.is_file())
    assert int_to_b64(PRIV.p) not in text and int_to_b64(PRIV.q) not in text
    bundle = add_bundle_files(d, {"matrices/H.bin": b"\x01\x02"}, info={"slots_per_ct": 30})
    assert set(bundle.files) == {"keys.json", "tls/ca.pem", "layout.json", "matrices/H.bin"}
    assert bundle.info == {"eta": 0.01, "slots_per_ct": 30}
    (d / "matrices" / "H.bin").write_bytes(b"\x01\x03")
    with pytest.raises(KeyStoreError, match="SHA-256"):
        load_bundle(d)


# --------------------------------------------------------------------------- CLI

def test_keys_show_prints_facts_but_no_secret(tmp_path, capsys) -> None:
    d = store(tmp_path)
    assert main(["keys", "show", str(d)]) == 0
    out = capsys.readouterr().out
    assert format_fingerprint(fingerprint_bytes(PUB.n)) in out and "512 bits" in out and "r1" in out
    assert "encrypted    no" in out and "permissions  ok" in out
    for secret in (PRIV.p, PRIV.q):
        assert str(secret) not in out and int_to_b64(secret) not in out and f"{secret:x}" not in out
    os.chmod(d / "model.json", 0o644)
    main(["keys", "show", str(d)])
    assert "chmod 600" in capsys.readouterr().out


def test_keys_check_passphrase_sources_and_exit_codes(tmp_path, capsys, monkeypatch) -> None:
    d = store(tmp_path, passphrase="s3cret")
    monkeypatch.delenv("PMPC_KEY_PASSPHRASE", raising=False)
    assert main(["keys", "check", str(d)]) == 2
    assert "passphrase is needed" in capsys.readouterr().err
    (tmp_path / "pw").write_text("s3cret\n")
    assert main(["keys", "check", str(d), "--passphrase-file", str(tmp_path / "pw")]) == 0
    assert capsys.readouterr().out.startswith("ok:")
    monkeypatch.setenv("PMPC_KEY_PASSPHRASE", "nope")
    assert main(["keys", "check", str(d)]) == 2
    assert "wrong passphrase" in capsys.readouterr().err
    with pytest.raises(SystemExit):
        main(["keys", "check", str(d), "--passphrase", "s3cret"])  # no such flag by design


def test_keys_show_and_check_a_bundle(tmp_path, capsys) -> None:
    d = tmp_path / "coordinator"
    signed_bundle(d)
    assert main(["keys", "check", str(d)]) == 0
    out = capsys.readouterr().out
    assert "digests ok" in out and "one key per robot" in out and "r1" in out
    (d / "keys.json").write_text("{}")
    assert main(["keys", "show", str(d)]) == 2


def test_read_store_info_rejects_non_store(tmp_path) -> None:
    with pytest.raises(KeyStoreError, match="missing: no such directory"):
        read_store_info(tmp_path / "missing")
    (tmp_path / "file").write_text("")
    with pytest.raises(KeyStoreError, match="not a key store"):
        read_store_info(tmp_path / "file")
    (tmp_path / "meta.json").write_text(json.dumps({"format": "other"}))
    with pytest.raises(KeyStoreError, match="not a pmpc robot key store"):
        read_store_info(tmp_path)


X25519 = bytes(range(32))
STATEMENTS = (b"statement of r1", b"statement of r2")


@pytest.mark.parametrize("passphrase", [None, "correct horse"])
def test_x25519_key_round_trips_with_the_key_s_protection(tmp_path, passphrase) -> None:
    d = store(tmp_path, passphrase=passphrase, x25519_private=X25519, statements=STATEMENTS)
    name = "x25519.json" + (".sealed" if passphrase else "")
    assert stat.S_IMODE(os.stat(d / name).st_mode) == 0o600 and d / name in read_store_info(d).secret_files()
    loaded = load_robot_store(d, passphrase)
    assert loaded.x25519_private == X25519 and loaded.statements == STATEMENTS
    if passphrase:  # sealed like the private key: no key in any form on disk
        raw = (d / name).read_bytes()
        assert not (d / "x25519.json").exists()
        assert X25519 not in raw and X25519.hex().encode() not in raw and base64.b64encode(X25519) not in raw
    os.chmod(d / name, 0o644)
    with pytest.raises(KeyStoreError, match="chmod 600"):
        load_robot_store(d, passphrase)


def test_a_store_without_x25519_key_loads_and_says_so(tmp_path) -> None:
    loaded = load_robot_store(store(tmp_path))
    assert loaded.x25519_private is None and loaded.statements == ()


@pytest.mark.parametrize("field, value", [("x25519", "AAAA"), ("x25519", "not base64!"), ("x25519", None),
                                          ("robot", "r2")])
def test_malformed_x25519_key_is_one_clear_error(tmp_path, field, value) -> None:
    d = store(tmp_path, x25519_private=X25519)
    doc = json.loads((d / "x25519.json").read_text())
    doc[field] = value
    (d / "x25519.json").write_text(json.dumps(doc))
    meta = json.loads((d / "meta.json").read_text())
    meta["files"]["x25519.json"] = hashlib.sha256((d / "x25519.json").read_bytes()).hexdigest()
    (d / "meta.json").write_text(json.dumps(meta))
    with pytest.raises(KeyStoreError) as info:
        load_robot_store(d)
    assert "x25519.json" in str(info.value) and "\n" not in str(info.value)


def test_bad_x25519_key_is_not_written(tmp_path) -> None:
    with pytest.raises(KeyStoreError, match="X25519"):
        store(tmp_path, x25519_private=b"short")
