"""``pmpc replicate`` as a user runs it: output, JSON keys, errors."""

from __future__ import annotations

import json
import subprocess
import sys

import pytest

from pmpc_app.cli import main

KEYS = {"vehicles", "n_mu", "steps", "solver", "iterations_total", "iterations_max", "min_gap_m",
        "max_gap_violation_m", "max_leader_speed", "final_speeds", "steps_cut", "wall_s"}


def test_json_to_stdout_has_the_documented_keys(capsys):
    assert main(["replicate", "--vehicles", "4", "--solver", "fista", "--json", "-"]) == 0
    data = json.loads(capsys.readouterr().out)
    assert KEYS <= set(data)
    assert data["vehicles"] == 4 and data["n_mu"] == 37 and data["solver"] == "fista"
    assert len(data["final_speeds"]) == 4


def test_json_file_and_plot(tmp_path, capsys):
    out, png = tmp_path / "r.json", tmp_path / "r.png"
    assert main(["replicate", "-V", "2", "--steps", "50", "--json", str(out), "--plot", str(png)]) == 0
    assert json.loads(out.read_text())["steps"] == 50
    assert png.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    assert "iterations:" in capsys.readouterr().out


def test_budget_is_reported(capsys):
    assert main(["replicate", "-V", "4", "--solver", "fista", "--max-iter-per-step", "4", "--json", "-"]) == 0
    data = json.loads(capsys.readouterr().out)
    assert data["iterations_max"] <= 4 and data["steps_cut"] > 0


@pytest.mark.parametrize(
    "argv, needle",
    [
        (["replicate", "--vehicles", "1"], "at least 2"),
        (["replicate", "--solver", "newton"], "invalid choice"),
        (["replicate", "--json", "/nonexistent-dir/x.json"], "does not exist"),
        (["replicate", "--steps", "0"], "at least 1"),
    ],
)
def test_bad_input_exit_code_2_one_clear_line(argv, needle):
    proc = subprocess.run([sys.executable, "-m", "pmpc", *argv], capture_output=True, text=True)
    assert proc.returncode == 2
    assert needle in proc.stderr
    assert "Traceback" not in proc.stderr


def test_encrypted_run_agrees_with_plaintext(capsys):
    argv = ["replicate", "-V", "3", "--solver", "fista", "--steps", "60", "--encrypted",
            "--key-bits", "1024", "--json", "-"]
    assert main(argv) == 0
    data = json.loads(capsys.readouterr().out)
    assert data["key_bits"] == 1024
    assert data["max_accel_diff_vs_plaintext"] <= 1e-9
    assert data["iterations_equal_plaintext"] is True
    for key in ("offline_s", "online_contrib_s_per_step", "coord_s_per_iter", "decrypt_s_per_iter"):
        assert data[key] > 0


def test_key_bits_too_small_is_a_user_error():
    proc = subprocess.run([sys.executable, "-m", "pmpc", "replicate", "--encrypted", "--key-bits", "128"],
                          capture_output=True, text=True)
    assert proc.returncode == 2 and "at least 512" in proc.stderr
