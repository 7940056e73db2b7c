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


def test_the_onboard_client_takes_the_file_at_start_and_seals_back_the_unused_at_close(fleet: Path) -> None:
    import socket

    from onboard.pmpc_client import PmpcClient
    from pmpc.crypto import reservoir as rsv
    from pmpc.crypto.pool import key_fingerprint_hex

    store_dir = fleet / "robots" / "r1"
    assert main(["keys", "reservoir", "--store", str(store_dir), "--periods", "20", *ARGS]) == 0
    path = store_dir / "reservoir.sealed"
    store = load_robot_store(store_dir)
    key, _ = sources(store)
    owner, secret = key_fingerprint_hex(key), rsv.secret_of(key)
    stored = {v for s in rsv.decode(path.read_bytes(), owner, secret) for v in s.values}
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        port = s.getsockname()[1]
    client = PmpcClient(store, f"127.0.0.1:{port}", backoff_s=(0.05, 0.2), reservoir=path)
    try:
        assert not path.exists()                      # taken whole before any entry is used
        used = {int(client.pool.take()) for _ in range(3)}
        used |= {int(pool.take()) for _k, pool in client.peer_keys.peers.values() for _ in range(2)}
        assert used <= stored
        counts = client.pool_counts()
        assert counts["own"]["from_reservoir"] == 3 and counts["peer-1"]["from_reservoir"] == 2
    finally:
        client.close()
    back = {v for s in rsv.decode(path.read_bytes(), owner, secret) for v in s.values}
    assert back == stored - used and len(back) == 35


def test_demo_metrics_count_reservoir_and_online_per_robot() -> None:
    from pmpc_app.demo.reservoir import periods_with_margin
    from pmpc_app.demo.run import reservoir_use

    assert periods_with_margin(100) == 150 and periods_with_margin(1000) == 1100
    cpu = {"r1": {"obfuscators": {"own": {"taken": 9, "from_reservoir": 5, "computed": 3, "misses": 1},
                                  "peer-1": {"taken": 9, "from_reservoir": 9, "computed": 0, "misses": 0}}}}
    assert reservoir_use(None, cpu)["robots"] == {"r1": {"from_reservoir": 14, "computed_online": 4}}
