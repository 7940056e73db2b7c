"""The robot's CPU time per round in the onboard trace and the demo's metrics.

The trace (``TickRecord``) carries ``cpu_first_ms`` and ``cpu_later_ms``;
the metrics give, per robot, median and p99 of first and later rounds; a
real 2-robot run through the TLS coordinator fills them for every round.
"""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from onboard.service import TickRecord, round_cpu_ms
from pmpc_app.demo.metrics import WINDOWS, round_cpu
from pmpc_app.demo.report import round_cpu_text


def test_trace_record_has_the_fields():
    names = {f.name for f in dataclasses.fields(TickRecord)}
    assert {"cpu_first_ms", "cpu_later_ms"} <= names


def test_round_cpu_ms_splits_first_from_later():
    assert round_cpu_ms({}) == (None, None)
    first, later = round_cpu_ms({"round_cpu_s": [(1, 0.002), (2, 0.0005), (3, 0.00025)]})
    assert first == pytest.approx(2.0) and later == pytest.approx([0.5, 0.25])
    # a robot that joined mid-step answered no round 1
    assert round_cpu_ms({"round_cpu_s": [(4, 0.001)]}) == (None, [1.0])


def test_metrics_from_a_synthetic_trace():
    rng = np.random.default_rng(0)
    rows = {"r1": [], "r2": [{"k": 0, "link": "unreachable"}]}
    firsts, laters = [], []
    for k in range(200):
        f, l3 = float(rng.uniform(0.05, 0.2)), [float(v) for v in rng.uniform(0.02, 0.1, 3)]
        firsts.append(f)
        laters += l3
        rows["r1"].append({"k": k, "link": "ok", "cpu_first_ms": f, "cpu_later_ms": l3})
        rows["r2"].append({"k": k, "link": "ok", "cpu_first_ms": 2 * f, "cpu_later_ms": None})
    m = round_cpu(rows)
    assert m["r1"]["first"] == {"median": pytest.approx(np.median(firsts)),
                                "p99": pytest.approx(np.percentile(firsts, 99)), "count": 200}
    assert m["r1"]["later"]["count"] == 600
    assert m["r1"]["later"]["p99"] == pytest.approx(np.percentile(laters, 99))
    assert m["r2"]["later"] is None and m["r2"]["first"]["median"] == pytest.approx(2 * np.median(firsts))
    assert round_cpu({"r3": [{"k": 0, "link": "ok"}]}) == {}  # a baseline trace: nothing
    text = round_cpu_text({"robot_round_cpu_ms": m})
    assert "r1: first" in text and "r2: first" in text and "later -" in text
    assert "robot_round_cpu_ms" in WINDOWS


def test_a_real_run_records_every_rounds_cpu(tmp_path):
    """Two clients through the TLS coordinator: each step's timings hold one CPU figure per
    round answered, round 1 first; as trace fields they split into first and later."""
    from hw_config import bundled
    from onboard.pmpc_client import PmpcClient
    from onboard.supervisor import LinkStatus
    from pmpc.crypto.keystore import load_robot_store
    from pmpc.provision import provision
    from tests.test_coordinator_service import ServiceThread
    from tests.conftest import step_clients
    from tests.test_packed_crypto import fixed_keys

    result = provision(bundled("fleets/platoon2-robot.yaml"), tmp_path / "f", keypairs=fixed_keys(1024, 2))
    svc = ServiceThread([result.coordinator_dir], step_budget_ms=5000)
    clients = [PmpcClient(load_robot_store(result.robot_dirs[n]), svc.address) for n in ("r1", "r2")]
    try:
        assert all(c.wait_connected(10) for c in clients)
        for k in range(3):
            outs = step_clients(clients, k)
            for o in outs:
                assert o.status is LinkStatus.OK and o.rounds >= 1
                rounds = o.timings["round_cpu_s"]
                assert [r for r, _ in rounds] == list(range(1, o.rounds + 1))
                assert all(0 < s < 1.0 for _, s in rounds)
                first, later = round_cpu_ms(o.timings)
                assert first is not None and len(later or []) == o.rounds - 1
    finally:
        for c in clients:
            c.close()
        svc.stop()
