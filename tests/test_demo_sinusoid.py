"""The encrypted platoon is string stable on Plexe's sinusoid, hardware-in-the-loop.

A lockstep `pmpc demo` (1024-bit keys for CI time; the controller does not
depend on the key size) of the first 30 s of `sinusoid`: the platoon forms in
~6 s, the figures are scored over 10-30 s (four periods of the leader's
oscillation; the full run scores 20-60 s).
"""

from __future__ import annotations

import json
import subprocess
import sys


def test_sinusoid_pmpc_is_string_stable_and_keeps_the_gap(tmp_path):
    proc = subprocess.run([sys.executable, "-m", "pmpc", "demo", "--scenario", "sinusoid", "--key-bits", "1024",
                           "--duration", "30", "--out", str(tmp_path), "--quiet"], capture_output=True, text=True)
    assert proc.returncode == 0, proc.stderr
    m = json.loads((tmp_path / "metrics.json").read_text())
    ss = m["string_stability"]
    assert ss["window_s"] == [10.0, 30.0] and ss["excited"]
    ratios = [f["speed_oscillation_ratio"] for f in ss["followers"]]
    assert len(ratios) == 3 and max(ratios) <= 1.0, ratios
    assert ss["worst_speed_oscillation_ratio"] == max(ratios)
    assert m["collisions"]["count"] == 0
    assert m["min_gap_m"] >= m["d_safe_m"] - 0.02
    assert "string stability 10-30 s" in proc.stdout
