"""``pmpc keys reservoir`` on a provisioned fleet, and its reservoir as the onboard client takes it."""

from __future__ import annotations

from pathlib import Path

import pytest

from hw_config import bundled
from onboard.held_reservoir import HeldReservoir
from onboard.reservoir_fill import sources
from pmpc.crypto.keystore import load_robot_store
from pmpc.provision import provision
from pmpc_app.cli import main
from tests.test_packed_crypto import fixed_keys


@pytest.fixture(scope="module")
def fleet(tmp_path_factory) -> Path:
    out = tmp_path_factory.mktemp("reservoir") / "fleet"
    provision(bundled("fleets/platoon4-robot.yaml"), out, keypairs=fixed_keys(1024, 4))
    return out


ARGS = ["--robot-cpu", "tinker-board", "--robot-cpu-host-ms", "1.4"]


def test_fill_appends_and_the_client_pools_take_it_by_key_and_kind(fleet: Path, capsys) -> None:
    store_dir = fleet / "robots" / "r2"
    assert main(["keys", "reservoir", "--store", str(store_dir), "--periods", "7", *ARGS]) == 0
    assert main(["keys", "reservoir", "--store", str(store_dir), "--periods", "5", *ARGS]) == 0
    out = capsys.readouterr().out
    assert "added 5 per key x 2 keys" in out and "24 obfuscators in the file" in out and "x10.00" in out
    store = load_robot_store(store_dir)
    key, pools = sources(store)
    assert [p for p, _ in pools] == ["own", "neighbour"]
    held = HeldReservoir(store_dir / "reservoir.sealed", key)
    assert held.take(pools) == 24
    own, peer = pools[0][1], pools[1][1]
    assert len(own) == 12 and len(peer) == 12
    # each value is an obfuscator of its key: an encryption of 0 under it, invertible mod n^2
    assert key.decrypt_half(int(own.take())) == 0
    assert held.put_back(pools) == 23


def test_the_last_robot_fills_its_own_key_only(fleet: Path, capsys) -> None:
    assert main(["keys", "reservoir", "--store", str(fleet / "robots" / "r4"), "--periods", "3", *ARGS]) == 0
    assert "x 1 keys" in capsys.readouterr().out


def test_mistakes_are_one_line_exit_2(fleet: Path, capsys) -> None:
    store_dir = fleet / "robots" / "r3"
    assert main(["keys", "reservoir", "--store", str(store_dir), "--periods", "0", *ARGS]) == 2
    assert main(["keys", "reservoir", "--store", str(store_dir), "--periods", "2", *ARGS]) == 0
    path = store_dir / "reservoir.sealed"
    data = bytearray(path.read_bytes())
    data[-1] ^= 1
    path.write_bytes(bytes(data))
    capsys.readouterr()
    assert main(["keys", "reservoir", "--store", str(store_dir), "--periods", "2", *ARGS]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "integrity" in err[0] and "Traceback" not in err[0]
