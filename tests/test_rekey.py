"""Re-keying one robot: ``pmpc provision --rekey``, and a running coordinator taking it."""

from __future__ import annotations

import asyncio
import time

import numpy as np
import pytest

from coordinator.bundle import load_fleet_bundle
from hw_config import bundled
from onboard.pmpc_client import PmpcClient
from onboard.supervisor import LinkStatus
from pmpc.crypto.keystore import load_robot_store
from pmpc.crypto.paillier_raw import RawPrivateKey
from pmpc.errors import UserError
from pmpc.provision import provision, robot_model
from pmpc.rekey import rekey
from pmpc.wire.packed import HEADER, ciphertext_bytes, key_fingerprint
from pmpc_app.cli import main as cli_main
from tests.conftest import step_clients
from tests.test_coordinator_service import ServiceThread
from tests.test_packed_crypto import fixed_key, fixed_keys

FLEET2 = bundled("fleets/platoon2-robot.yaml")
FLEET4 = bundled("fleets/platoon4-robot.yaml")


def _records(out):
    fb = load_fleet_bundle(out / "coordinator")
    data = fb.bundle.read("columns.bin")
    size = HEADER.size + ciphertext_bytes(fb.layout.key_bits)
    jobs = [b for b, blk in enumerate(fb.layout.blocks) for _ in blk.cols]
    return fb, [(b, data[k * size:(k + 1) * size]) for k, b in enumerate(jobs)]


def _files(directory):
    return {p.relative_to(directory): p.read_bytes() for p in directory.rglob("*") if p.is_file()}


def _signed(key, c) -> int:
    """The packed value (signed: negatives sit just below ``n``)."""
    m = int(key.decrypt_crt(c))
    return m if m < int(key.n) // 2 else m - int(key.n)


def test_rekey_replaces_one_robots_key_blocks_and_store(tmp_path):
    out = tmp_path / "fleet"
    provision(FLEET4, out, keypairs=fixed_keys(1024, 4))
    before_fb, before = _records(out)
    others = {n: _files(out / "robots" / n) for n in ("r1", "r3", "r4")}
    old_fp = before_fb.bundle.keys[1].fingerprint
    result = rekey(FLEET4, out, "r2", keypair=fixed_key(1024, 9))
    fb, after = _records(out)  # the bundle still verifies: digests, CA, statements
    assert result.serial == 1 == fb.bundle.keys.epoch and fb.bundle.keys[1].serial == 1
    assert fb.bundle.keys[1].fingerprint == key_fingerprint(fixed_key(1024, 9)[0].n) != old_fp
    assert [fb.bundle.keys[i].blob for i in (0, 2, 3)] == [before_fb.bundle.keys[i].blob for i in (0, 2, 3)]
    new_key, old_key = RawPrivateKey(*fixed_key(1024, 9)), RawPrivateKey(*fixed_key(1024, 1))
    changed = 0
    for (b, rec_old), (_, rec_new) in zip(before, after):
        if fb.layout.blocks[b].owner != 1:
            assert rec_new == rec_old  # the other robots' blocks: byte for byte
            continue
        changed += 1
        c_old = int.from_bytes(rec_old[HEADER.size:], "big")
        c_new = int.from_bytes(rec_new[HEADER.size:], "big")
        assert rec_new[12:44] == key_fingerprint(new_key.n)  # the header names the new key
        assert _signed(new_key, c_new) == _signed(old_key, c_old)  # same eta H_mu, under the new key
    assert changed == result.columns_replaced > 0
    store = load_robot_store(out / "robots" / "r2")
    assert store.private_key.p == fixed_key(1024, 9)[1].p and store.statements[1] == fb.bundle.keys[1].blob
    assert robot_model(store.model).index == 1 and not (out / "robots" / "r2.new").exists()
    assert {n: _files(out / "robots" / n) for n in others} == others  # nobody else's store is touched
    ca_key = (out / "ca" / "ca.key").read_bytes()
    assert all(ca_key not in data for data in _files(out / "robots" / "r2").values())
    rekey(FLEET4, out, "r2", keypair=fixed_key(1024, 10))  # again: the next serial
    assert load_fleet_bundle(out / "coordinator").bundle.keys[1].serial == 2


def test_rekey_mistakes_are_one_line_errors(tmp_path, capsys):
    out = tmp_path / "fleet"
    provision(FLEET2, out, keypairs=fixed_keys(1024, 2))
    with pytest.raises(UserError, match="not a robot"):
        rekey(FLEET2, out, "r9", keypair=fixed_key(1024, 9))
    changed = tmp_path / "changed.yaml"  # the controller changed since provisioning
    changed.write_text(FLEET2.read_text().replace("horizon: 10", "horizon: 12").replace(
        "../robots/rosbot2.yaml", str(bundled("robots/rosbot2.yaml"))))
    with pytest.raises(UserError, match="provision the fleet again"):
        rekey(changed, out, "r2", keypair=fixed_key(1024, 9))
    (out / "ca" / "ca.key").unlink()
    with pytest.raises(UserError, match="fleet CA"):
        rekey(FLEET2, out, "r2", keypair=fixed_key(1024, 9))
    assert cli_main(["provision", "--fleet", str(FLEET2), "--out", str(tmp_path / "nowhere"), "--rekey", "r2"]) == 2
    err = capsys.readouterr().err
    assert "no coordinator/ bundle" in err and "Traceback" not in err


def _wait(cond, timeout: float = 15.0) -> bool:
    end = time.monotonic() + timeout
    while time.monotonic() < end:
        if cond():
            return True
        time.sleep(0.02)
    return cond()


def test_rekey_against_a_running_coordinator_keeps_the_other_robot(tmp_path):
    """2048 bits (half mode: r2 tracks every round, r1 seals for r2). r1 contributes to r2's
    block: after the re-key it encrypts under r2's new key and derives a new pair key, from
    the KeyUpdate alone, on the same connection; r2's old store is refused."""
    out = tmp_path / "fleet"
    result = provision(FLEET2, out, keypairs=fixed_keys(2048, 2))
    svc = ServiceThread([result.coordinator_dir], step_budget_ms=5000)
    r1 = PmpcClient(load_robot_store(out / "robots" / "r1"), svc.address)
    old_r2 = PmpcClient(load_robot_store(out / "robots" / "r2"), svc.address)
    new_r2 = None
    try:
        assert r1.wait_connected(10) and old_r2.wait_connected(10)
        for k in range(3):
            assert [o.status for o in step_clients([r1, old_r2], k, 0.65)] == [LinkStatus.OK] * 2
        rekey(FLEET2, out, "r2", keypair=fixed_key(2048, 7))
        fut = asyncio.run_coroutine_threadsafe(svc.service.rekey(load_fleet_bundle(out / "coordinator")), svc.loop)
        assert fut.result(60) == ["r2"]
        assert _wait(lambda: r1.peer_keys.epoch == 1)  # told by KeyUpdate
        assert _wait(lambda: not old_r2.connected)  # its key was replaced: dropped, and refused again
        time.sleep(0.5)
        assert not old_r2.connected
        new_r2 = PmpcClient(load_robot_store(out / "robots" / "r2"), svc.address)
        assert new_r2.wait_connected(10)
        for k in range(3, 7):
            assert [o.status for o in step_clients([r1, new_r2], k, 0.65)] == [LinkStatus.OK] * 2
        assert r1.connects == 1  # never dropped
        new_n = int(fixed_key(2048, 7)[0].n)
        assert int(r1.rounds.peers[1][0].n) == new_n  # r1 encrypts its share of r2's block under the new key
        tracker = new_r2.rounds.trackers[new_r2.rounds.own_blocks[0]]
        assert tracker.full == 0 and tracker.first_tracked == 4  # every round tracked: the new pair key works
    finally:
        for c in (r1, old_r2, new_r2):
            if c is not None:
                c.close()
        svc.stop()


def test_sighup_reloads_the_bundle_of_a_running_coordinator_process(tmp_path):
    """The path a user takes: ``pmpc coordinator serve``, then ``--rekey``, then SIGHUP."""
    import os
    import signal
    import subprocess
    import sys

    out = tmp_path / "fleet"
    provision(FLEET2, out, keypairs=fixed_keys(1024, 2))
    env = dict(os.environ, PYTHONPATH=os.pathsep.join(p for p in sys.path if p))
    proc = subprocess.Popen([sys.executable, "-m", "pmpc", "coordinator", "serve", "--bundle",
                             str(out / "coordinator"), "--listen", "127.0.0.1:0"],
                            stdout=subprocess.PIPE, stderr=subprocess.DEVNULL, text=True, env=env)
    try:
        assert proc.stdout.readline().startswith("listening 127.0.0.1:")
        rekey(FLEET2, out, "r1", keypair=fixed_key(1024, 8))
        proc.send_signal(signal.SIGHUP)
        assert proc.stdout.readline().strip() == f"reloaded {out / 'coordinator'}: re-keyed r1"
        proc.send_signal(signal.SIGHUP)  # nothing new: says so, keeps serving
        assert proc.stdout.readline().strip() == f"reloaded {out / 'coordinator'}: re-keyed nothing"
        (out / "coordinator" / "keys.json").write_text("{}")  # a broken bundle: kept the running keys
        proc.send_signal(signal.SIGHUP)
        line = proc.stdout.readline()
        assert line.startswith(f"reload {out / 'coordinator'}: kept the running keys:") and proc.poll() is None
    finally:
        proc.terminate()
        proc.wait(10)
