"""``pmpc bench`` end to end on a small key (figures are not asserted: timing is not a unit test)."""

from __future__ import annotations

import json

from pmpc_app.cli import main


def test_bench_packed_json(capsys, tmp_path):
    out = tmp_path / "bench.json"
    rc = main(["bench", "--vehicles", "2", "--key-bits", "512", "--iters", "3",
               "--baseline-iters", "1", "--json", str(out)])
    assert rc == 0
    doc = json.loads(out.read_text())
    row = doc["results"]["2"]
    for key in ("baseline_iter_s", "engine_iter_s", "speedup", "engine_coord_iter_s",
                "engine_decrypt_iter_s", "baseline_offline_s", "engine_offline_s"):
        assert row[key] > 0, key
    assert doc["key_bits"] == 512 and doc["keygen_s"] > 0 and doc["gmpy2"] and doc["cpu"]
    assert row["speedup"] == row["baseline_iter_s"] / row["engine_iter_s"]
    assert row["n_mu"] == 19 and row["layout"]["blocks"] >= 2
    assert row["engine_decrypt_first_s"] > 0 and row["baseline_points"] == 1
    text = capsys.readouterr().out
    assert "V=2" in text and "speedup" in text and "keygen_s" in text


def test_bench_decrypt_stdout_json(capsys):
    assert main(["bench", "--decrypt", "--vehicles", "2", "--key-bits", "512", "--reps", "2",
                 "--json", "-"]) == 0
    text = capsys.readouterr().out
    doc = json.loads(text[text.index("{"):])
    row = doc["results"]["2"]
    assert doc["bench"] == "decrypt"
    assert {"half_s", "crt_parallel_s", "crt_serial_s", "phe_raw_decrypt_s"} <= row.keys()
    assert ("tracked_s" in row) == (row["layout_mode"] == "half")  # 512-bit keys: full mode, no tracking
    assert row["round_steps"] == 300 and row["round_first_count"] == 2 * 300  # every robot, every step
    for which in ("first", "later"):
        assert 0 < row[f"round_{which}_median_s"] <= row[f"round_{which}_p99_s"]
    assert row["half_cpu_s"] > 0 and row["later_vs_half_median"] > 0


def test_bench_user_errors(capsys):
    assert main(["bench", "--vehicles", "two"]) == 2
    assert main(["bench", "--vehicles", "1"]) == 2
    assert main(["bench", "--key-bits", "100"]) == 2
    err = capsys.readouterr().err
    assert err.count("pmpc bench: error:") == 3 and "Traceback" not in err


def test_bench_keys_sets_one_key_per_robot_beside_one_for_the_fleet(capsys, tmp_path):
    out = tmp_path / "keys.json"
    assert main(["bench", "--keys", "--vehicles", "2", "--key-bits", "1024", "--iters", "4",
                 "--json", str(out)]) == 0
    row = json.loads(out.read_text())["results"]["2"]
    for key in ("keygen_one_s", "keygen_per_robot_s", "provision_shared_key_s", "provision_per_robot_s",
                "offline_shared_s", "offline_per_robot_s", "iteration_shared_ms", "iteration_per_robot_ms",
                "obfuscator_own_crt_ms", "obfuscator_neighbour_full_ms", "obfuscator_neighbour_short_exp_ms"):
        assert row[key] > 0, key
    assert 0 < row["refill_board_cores_short_exp"] < row["refill_board_cores_full"]
    assert row["obfuscator_neighbour_full_board_ms"] == row["obfuscator_neighbour_full_ms"] * \
        row["tinker_board_crypto_factor"]
    # sizes are exact, not timings: the version-5 blob holds a value below n^2, version 4's below n
    width = 256  # 1024-bit keys: n^2 in 256 bytes
    assert (row["sealed_blob_bytes"], row["sealed_blob_v4_bytes"]) == (28 + width, 28 + width // 2)
    # + the blob's other half, the epoch field, and one more msgpack length byte (bin16, not bin8)
    assert row["contribution_frame_bytes"] - row["contribution_frame_v4_bytes"] == width // 2 + 2
    assert row["welcome_frame_bytes"] > row["welcome_frame_v4_bytes"] + 2 * row["key_statement_bytes"]
    assert "one key per robot vs one for the fleet" in capsys.readouterr().out
