"""Damaged robot key stores and coordinator bundles, as ``pmpc provision`` writes them.

``test_keystore.py`` covers the format on a synthetic 512-bit store (one
truncated key file, bad JSON, a foreign key, swapped sealed files, group
readable key files, a wrong passphrase). Here every file of *real*
provisioned stores and bundles is truncated, emptied or removed; permissions
are opened up; fingerprints are swapped with their digests re-computed (so
only the deeper check can catch it); content is made malformed behind a
valid digest; sealed stores get wrong or missing passphrases. Every case
must give one :class:`KeyStoreError` / :class:`UserError` line naming the
file, and the CLI (``pmpc keys check``, ``pmpc coordinator serve``) must exit
2 without a traceback.
"""

from __future__ import annotations

import hashlib
import json
import os
import shutil
import subprocess
import sys
from pathlib import Path

import pytest

from coordinator.bundle import load_fleet_bundle
from hw_config import bundled
from pmpc.crypto.keystore import load_robot_store
from pmpc.errors import UserError
from pmpc.provision import provision, robot_model
from tests.test_packed_crypto import fixed_key, fixed_keys

FLEET2 = bundled("fleets/platoon2-robot.yaml")


@pytest.fixture(scope="module")
def fleets(tmp_path_factory):
    tmp = tmp_path_factory.mktemp("stores")
    plain = provision(FLEET2, tmp / "plain", keypairs=fixed_keys(1024, 2))
    sealed = provision(FLEET2, tmp / "sealed", keypairs=fixed_keys(1024, 2), passphrase="correct horse")
    other = provision(FLEET2, tmp / "other", keypairs=fixed_keys(512, 2))
    return plain, sealed, other


def _copy(src: Path, dst: Path) -> Path:
    shutil.copytree(src, dst)  # copy2: permissions kept
    return dst


def _rehash(directory: Path, manifest: str, name: str) -> None:
    """Re-compute ``name``'s digest in ``manifest`` (an attacker who rewrites both)."""
    doc = json.loads((directory / manifest).read_text())
    doc["files"][name] = hashlib.sha256((directory / name).read_bytes()).hexdigest()
    (directory / manifest).write_text(json.dumps(doc))


def _load_robot(d: Path, passphrase: str | None = None) -> str:
    with pytest.raises(UserError) as info:
        store = load_robot_store(d, passphrase)
        robot_model(store.model)
    message = str(info.value)
    assert "\n" not in message and len(message) < 500, message
    return message


def _store_files(d: Path) -> list[str]:
    return sorted(str(p.relative_to(d)) for p in d.rglob("*") if p.is_file())


def test_every_file_of_a_real_store_truncated_emptied_or_removed(fleets, tmp_path):
    plain, _, _ = fleets
    src = plain.robot_dirs["r2"]
    names = _store_files(src)
    assert {"meta.json", "paillier.jwk", "model.json", "tls/key.pem"} <= set(names), names
    for name in names:
        for damage in ("truncate", "empty", "remove"):
            d = _copy(src, tmp_path / f"{name.replace('/', '_')}-{damage}")
            f = d / name
            if damage == "truncate":
                f.write_bytes(f.read_bytes()[: len(f.read_bytes()) // 2])
            elif damage == "empty":
                f.write_bytes(b"")
            else:
                f.unlink()
            message = _load_robot(d)
            assert str(d) in message, (name, damage, message)


@pytest.mark.parametrize("name,mode", [("paillier.jwk", 0o644), ("model.json", 0o640), ("tls/key.pem", 0o604)])
def test_private_files_with_open_permissions_are_refused(fleets, tmp_path, name, mode):
    d = _copy(fleets[0].robot_dirs["r1"], tmp_path / "s")
    os.chmod(d / name, mode)
    message = _load_robot(d)
    assert str(d / name) in message and "chmod 600" in message


def test_foreign_key_behind_valid_digests_is_refused_by_fingerprint(fleets, tmp_path):
    plain, _, other = fleets
    d = _copy(plain.robot_dirs["r1"], tmp_path / "s")
    shutil.copy2(other.robot_dirs["r1"] / "paillier.jwk", d / "paillier.jwk")
    _rehash(d, "meta.json", "paillier.jwk")
    assert "fingerprint" in _load_robot(d)
    d2 = _copy(plain.robot_dirs["r1"], tmp_path / "s2")  # the fingerprint in meta.json itself edited
    meta = json.loads((d2 / "meta.json").read_text())
    meta["fingerprint"] = json.loads((other.robot_dirs["r1"] / "meta.json").read_text())["fingerprint"]
    (d2 / "meta.json").write_text(json.dumps(meta))
    assert "fingerprint" in _load_robot(d2)


@pytest.mark.parametrize("edit", ["wrong_shape", "not_a_model", "index_out_of_range", "nan"])
def test_malformed_model_behind_a_valid_digest_is_refused(fleets, tmp_path, edit):
    d = _copy(fleets[0].robot_dirs["r2"], tmp_path / "s")
    doc = json.loads((d / "model.json").read_text())
    model = doc["model"] if "model" in doc else doc
    if edit == "wrong_shape":
        model["slice"]["G"] = model["slice"]["G"][:-1]
    elif edit == "not_a_model":
        model["format"] = "something-else"
    elif edit == "index_out_of_range":
        model["index"] = 7
    else:
        model["eta"] = "NaN"
    (d / "model.json").write_text(json.dumps(doc))
    os.chmod(d / "model.json", 0o600)
    _rehash(d, "meta.json", "model.json")
    _load_robot(d)


def test_sealed_store_with_wrong_or_missing_passphrase(fleets, tmp_path, monkeypatch):
    _, sealed, _ = fleets
    d = sealed.robot_dirs["r1"]
    assert "wrong passphrase" in _load_robot(d, "Correct horse")
    assert "passphrase" in _load_robot(d, None)
    assert "wrong passphrase" in _load_robot(d, "")
    assert robot_model(load_robot_store(d, "correct horse").model).index == 0  # control
    monkeypatch.setenv("PMPC_KEY_PASSPHRASE", "nope")
    proc = subprocess.run([sys.executable, "-m", "pmpc", "keys", "check", str(d)], capture_output=True, text=True,
                          timeout=120)
    assert proc.returncode == 2 and "wrong passphrase" in proc.stderr and "Traceback" not in proc.stderr


@pytest.mark.parametrize("name", ["manifest.json", "keys.json", "columns.bin", "layout.json", "tls/server.key"])
@pytest.mark.parametrize("damage", ["truncate", "remove", "garbage_rehashed"])
def test_damaged_coordinator_bundle_is_refused_by_loader_and_cli(fleets, tmp_path, name, damage):
    plain, _, _ = fleets
    d = _copy(plain.coordinator_dir, tmp_path / "bundle")
    f = d / name
    if damage == "truncate":
        f.write_bytes(f.read_bytes()[: len(f.read_bytes()) // 2 + 1])
    elif damage == "remove":
        f.unlink()
    else:
        f.write_bytes(b"\x00\xff garbage {" * 7)
        os.chmod(f, 0o600)
        if name != "manifest.json":
            _rehash(d, "manifest.json", name)
    with pytest.raises(UserError) as info:
        fb = load_fleet_bundle(d)
        fb.ssl_context()
    assert "\n" not in str(info.value), str(info.value)
    proc = subprocess.run([sys.executable, "-m", "pmpc", "coordinator", "serve", "--bundle", str(d),
                           "--listen", "127.0.0.1:0"], capture_output=True, text=True, timeout=120)
    assert proc.returncode == 2, (proc.stdout, proc.stderr)
    assert "Traceback" not in proc.stderr and proc.stderr.strip(), proc.stderr
