"""``pmpc provision``: what goes where, and that the coordinator bundle leaks nothing."""

from __future__ import annotations

import json
import os
import re
import stat
import struct
from pathlib import Path

import numpy as np
import pytest

from coordinator.bundle import load_fleet_bundle
from hw_config import bundled, load_fleet
from pmpc_app.cli import main as cli_main
from pmpc.control.qp import build_qp
from pmpc.crypto.keystore import KeyStoreError, load_bundle, load_robot_store
from pmpc.crypto.paillier_raw import RawPrivateKey
from pmpc.errors import UserError
from pmpc.provision import DEFAULT_SOLVER, _params, provision, robot_model
from pmpc.wire.packed import HEADER, KIND_COLUMN, MAGIC, ciphertext_bytes
from tests.conftest import int_byte_forms
from pmpc.wire.packed import key_fingerprint
from tests.test_packed_crypto import fixed_key, fixed_keys

FLEET4 = bundled("fleets/platoon4-robot.yaml")


@pytest.fixture(scope="module")
def fleet4(tmp_path_factory):
    out = tmp_path_factory.mktemp("prov") / "fleet"
    result = provision(FLEET4, out, keypairs=fixed_keys(1024, 4), server_names=["coord.example"])
    return out, result


def _qp():
    return build_qp(_params(load_fleet(FLEET4)))


def test_layout_of_output_and_permissions(fleet4):
    out, result = fleet4
    assert sorted(p.name for p in out.iterdir()) == ["ca", "coordinator", "robots"]
    assert sorted(p.name for p in (out / "robots").iterdir()) == ["r1", "r2", "r3", "r4"]
    assert stat.S_IMODE(os.stat(out / "ca" / "ca.key").st_mode) == 0o600
    assert stat.S_IMODE(os.stat(out / "coordinator" / "tls" / "server.key").st_mode) == 0o600
    ca_key = (out / "ca" / "ca.key").read_bytes()
    for path in [*(out / "coordinator").rglob("*"), *(out / "robots").rglob("*")]:
        if path.is_file():  # the CA key never leaves DIR/ca
            assert ca_key not in path.read_bytes(), path
    assert result.vehicles == 4 and result.n_mu == 37 and "r4" in result.summary()


def test_robot_stores_hold_their_slice_and_identity(fleet4):
    out, _ = fleet4
    qp = _qp()
    for i, name in enumerate(["r1", "r2", "r3", "r4"]):
        store = load_robot_store(out / "robots" / name)
        # its own key, and no other robot's
        assert store.private_key.p == fixed_key(1024, i)[1].p and store.info.fleet_id == "platoon4-robot"
        assert all(store.private_key.public_key.n != fixed_key(1024, j)[0].n for j in range(4) if j != i)
        m = robot_model(store.model)
        ref = qp.robot_slice(i)
        assert m.index == i and m.names == ("r1", "r2", "r3", "r4") and m.eta == qp.eta
        np.testing.assert_array_equal(m.slice.G, ref.G)
        np.testing.assert_array_equal(m.slice.H_inv, ref.H_inv)
        np.testing.assert_array_equal(m.slice.E_cols, ref.E_cols)
        assert m.slice.v_set == ref.v_set and m.delta == qp.params.delta
        assert set(store.tls_paths) == {"cert", "key", "ca"}
        assert f"pmpc://platoon4-robot/robot/{name}".encode() not in store.tls_paths["cert"].read_bytes()  # PEM
        from pmpc.crypto.tls import load_cert
        cert = load_cert(store.tls_paths["cert"])
        assert cert.subject.rfc4514_string().startswith(f"CN={name}")


def test_bundle_columns_decrypt_to_eta_h_mu(fleet4):
    out, _ = fleet4
    qp = _qp()
    fb = load_fleet_bundle(out / "coordinator")
    assert fb.robots == {"r1": 0, "r2": 1, "r3": 2, "r4": 3} and fb.solver == DEFAULT_SOLVER == "fista-carry" and fb.accelerated
    assert fb.step_period_ms == 100 and fb.server_name == "platoon4-robot.pmpc"
    keys = [RawPrivateKey(*fixed_key(1024, i)) for i in range(4)]
    lay = fb.layout
    eta_H = qp.eta * qp.H_mu
    for (b, j), c in list(fb.columns.items())[::4]:
        key = keys[lay.blocks[b].owner]  # block b is under its owner's key
        m = int(key.decrypt_crt(c))
        v = m if m < key.n // 2 else m - int(key.n)  # the packed value is signed mod n
        rows, width, slots = list(lay.blocks[b].rows), lay.slot_width, []
        for _ in rows:  # columns carry no offset: peel signed slots off the bottom
            s = v % (1 << width)
            s -= (1 << width) if s >= 1 << (width - 1) else 0
            slots.append(s)
            v = (v - s) >> width
        assert v == 0
        np.testing.assert_allclose(np.ldexp(np.array(slots, float), -lay.h_frac_bits), eta_H[rows, j], atol=2e-14)


def _encodings(x: float, layout) -> list[bytes]:
    out = [struct.pack("<d", x), struct.pack(">d", x)]
    for frac in (layout.h_frac_bits, layout.frac_bits, layout.y_frac_bits):
        out += int_byte_forms(int(round(x * 2.0 ** frac)))
    return out


def _decimal_patterns(x: float) -> list[re.Pattern]:
    texts = {repr(x), f"{x:.6g}", f"{x:.4f}".rstrip("0"), f"{x:.10g}", json.dumps(x)}
    return [re.compile(rb"(?<![0-9.])" + re.escape(t.encode()) + rb"(?![0-9])") for t in texts if "." in t]


def test_bundle_reveals_no_model_cost_constraint_or_state(fleet4):
    """Every private number, in every encoding we could think of, is absent from every bundle file."""
    out, _ = fleet4
    qp = _qp()
    p = qp.params
    fb = load_fleet_bundle(out / "coordinator")
    secrets_ = [qp.H_mu.ravel(), (qp.eta * qp.H_mu).ravel(), *(G.ravel() for G in qp.G),
                *(qp.eta * G.ravel() for G in qp.G), p.setpoints, [p.d_safe, p.v_platoon, p.delta, qp.eta],
                [p.q_lead, p.q_follow], np.array(load_fleet(FLEET4).start_gaps_m),
                *(qp.robot_slice(i).H_inv.ravel() for i in range(4))]
    values = {float(v) for arr in secrets_ for v in np.asarray(arr, float) if abs(v) > 1e-12}
    values -= {1.0, -1.0, 2.0, 0.5 * 0 + 100.0}  # structural constants, not secrets
    assert len(values) > 300
    files = {path: path.read_bytes() for path in (out / "coordinator").rglob("*") if path.is_file()}
    for path, data in files.items():
        for x in values:
            for enc in _encodings(x, fb.layout):
                assert enc not in data, (path.name, x, enc)
            if path.suffix in (".json", ".jwk", ".pem"):
                # float32 too, where a random ciphertext cannot hit it by chance
                assert struct.pack("<f", x) not in data and struct.pack(">f", x) not in data, (path.name, x)
                for pat in _decimal_patterns(x):
                    assert not pat.search(data), (path.name, x, pat.pattern)
    # columns.bin has no room for anything else: fixed records, each a header of public
    # fields and one ciphertext (already validated by load_fleet_bundle)
    cols = files[out / "coordinator" / "columns.bin"]
    size = HEADER.size + ciphertext_bytes(fb.layout.key_bits)
    assert len(cols) == size * len(fb.columns)
    for off in range(0, len(cols), size):
        magic, _v, kind, block, index, fp = HEADER.unpack_from(cols, off)
        owner = fb.layout.blocks[block].owner
        assert magic == MAGIC and kind == KIND_COLUMN and fp == key_fingerprint(fixed_key(1024, owner)[0].n)
    manifest = json.loads((out / "coordinator" / "manifest.json").read_text())
    assert set(manifest["files"]) == {"keys.json", "columns.bin", "layout.json", "tls/ca.pem",
                                      "tls/server.pem", "tls/server.key"}
    assert "eta" not in json.dumps(manifest) and "d_safe" not in json.dumps(manifest)


def test_refuses_non_empty_dir_unless_forced(tmp_path):
    (tmp_path / "junk").write_text("x")
    with pytest.raises(UserError, match="not empty"):
        provision(FLEET4, tmp_path, keypairs=fixed_keys(1024, 4))
    provision(FLEET4, tmp_path, keypairs=fixed_keys(1024, 4), force=True)
    assert load_bundle(tmp_path / "coordinator").fleet_id == "platoon4-robot"
    assert (tmp_path / "junk").exists()


def test_cli_with_passphrase_and_real_keygen(tmp_path, capsys):
    pw = tmp_path / "pw"
    pw.write_text("correct horse\n")
    out = tmp_path / "out"
    rc = cli_main(["provision", "--fleet", str(bundled("fleets/platoon2-robot.yaml")), "--out", str(out),
                   "--key-bits", "1024", "--passphrase-file", str(pw), "--server-name", "coord.example"])
    assert rc == 0
    text = capsys.readouterr().out
    fp = load_bundle(out / "coordinator").fingerprint.hex()
    assert fp[:4] in text.replace(" ", "") and str(out / "robots" / "r1") in text
    with pytest.raises(KeyStoreError, match="passphrase"):
        load_robot_store(out / "robots" / "r2")
    with pytest.raises(KeyStoreError, match="wrong passphrase"):
        load_robot_store(out / "robots" / "r2", "wrong")
    store = load_robot_store(out / "robots" / "r2", "correct horse")
    assert robot_model(store.model).index == 1
    assert cli_main(["provision", "--fleet", str(bundled("fleets/platoon2-robot.yaml")), "--out", str(out),
                     "--key-bits", "1024"]) == 2
    assert "not empty" in capsys.readouterr().err


def test_cli_user_errors(tmp_path, capsys):
    assert cli_main(["provision", "--fleet", str(tmp_path / "nope.yaml"), "--out", str(tmp_path / "o")]) == 2
    assert cli_main(["provision", "--fleet", str(FLEET4), "--out", str(tmp_path / "o"), "--key-bits", "64"]) == 2
    err = capsys.readouterr().err
    assert "key-bits" in err and "Traceback" not in err


def test_cli_takes_a_bundled_fleet_name_as_pmpc_sim_does(tmp_path, capsys):
    out = tmp_path / "out"
    assert cli_main(["provision", "--fleet", "platoon2-robot", "--out", str(out), "--key-bits", "1024"]) == 0
    assert load_bundle(out / "coordinator").fleet_id == "platoon2-robot"
    assert sorted(p.name for p in (out / "robots").iterdir()) == ["r1", "r2"]
    capsys.readouterr()
    assert cli_main(["provision", "--fleet", "platoon9-nope", "--out", str(tmp_path / "o2")]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "platoon9-nope" in err[0] and "platoon4-robot" in err[0]  # names what exists
    assert not (tmp_path / "o2").exists()


def test_tampered_column_is_refused(tmp_path):
    provision(FLEET4, tmp_path, keypairs=fixed_keys(1024, 4))
    path = tmp_path / "coordinator" / "columns.bin"
    data = bytearray(path.read_bytes())
    data[-1] ^= 1
    path.write_bytes(bytes(data))
    with pytest.raises(KeyStoreError, match="SHA-256"):
        load_fleet_bundle(tmp_path / "coordinator")


def _key_forms(k: bytes) -> list[bytes]:
    """A 32-byte key as it could sit in a file: raw, hex (both cases), base64 and base64url
    with and without padding, and as a big- or little-endian integer in decimal."""
    import base64

    forms = [k, k.hex().encode(), k.hex().upper().encode()]
    for enc in (base64.b64encode, base64.urlsafe_b64encode):
        forms += [enc(k), enc(k).rstrip(b"=")]
    forms += [str(int.from_bytes(k, order)).encode() for order in ("big", "little")]
    return forms


def _pair_keys(store, layout):
    from pmpc.crypto.key_statement import KeySet, ca_public_key, verify_statement
    from pmpc.crypto.sealed import derive_pair_keys

    ca = ca_public_key(store.tls_paths["ca"].read_bytes())
    keys = KeySet(store.info.fleet_id, (verify_statement(b, ca, store.info.fleet_id) for b in store.statements))
    return derive_pair_keys(store.info.fleet_id, robot_model(store.model).index, store.x25519_private, keys, layout)


def test_pair_keys_agree_at_both_ends_and_are_written_nowhere(fleet4):
    """Pair keys come from static X25519 between the two robots' signed keys: both ends
    derive the same key, no third robot can, and no file holds one; each X25519 private
    key is in its own robot's store only."""
    out, _ = fleet4
    stores = {i: load_robot_store(out / "robots" / f"r{i + 1}") for i in range(4)}
    layout = robot_model(stores[0].model).layout
    derived = {i: _pair_keys(s, layout) for i, s in stores.items()}
    pairs = {pair: k for d in derived.values() for pair, k in d.items()}
    assert sorted(pairs) == [(0, 1), (1, 2), (2, 3)]  # each robot seals for the robot behind it
    assert len(set(pairs.values())) == 3
    for i, d in derived.items():
        assert set(d) == {pair for pair in pairs if i in pair}
        assert all(d[pair] == pairs[pair] for pair in d)  # both ends agree
    files = {path: path.read_bytes() for path in out.rglob("*") if path.is_file()}
    for pair, k in pairs.items():
        for form in _key_forms(k):
            assert not any(form in data for data in files.values()), pair
    for i, s in stores.items():
        holders = {path for form in _key_forms(s.x25519_private) for path, data in files.items() if form in data}
        assert holders == {out / "robots" / f"r{i + 1}" / "x25519.json"}, (i, holders)
