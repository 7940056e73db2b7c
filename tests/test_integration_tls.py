"""Coordinator and four robot clients as separate processes over real TLS on loopback.

The test process plays the world (double integrators, thesis reference
scenario at robot scale); every robot process gets its own gap and speed
and answers the acceleration it applies. The encrypted, distributed run
must equal the in-process plaintext run: accelerations to 1e-9, the same
iterations in every step.
"""

from __future__ import annotations

import os
import time

import numpy as np
import pytest

from hw_config import bundled, load_fleet
from pmpc_app.bench.network import ProcessFleet, run_world
from pmpc.control.closed_loop import plaintext_step, run_closed_loop
from pmpc.control.dual import FISTA
from pmpc.control.qp import build_qp, thesis_start
from pmpc.provision import _params, provision
from tests.test_packed_crypto import fixed_key, fixed_keys

pytestmark = pytest.mark.slow  # hardware-in-the-loop / long runs: `pytest -m 'not slow'` skips them

FLEET4 = bundled("fleets/platoon4-robot.yaml")


def _qp():
    return build_qp(_params(load_fleet(FLEET4)))


@pytest.fixture(scope="module")
def fleet1024(tmp_path_factory):
    return provision(FLEET4, tmp_path_factory.mktemp("it") / "fleet", keypairs=fixed_keys(1024, 4), solver="fista")


def _fleet(result, tmp, **kw) -> ProcessFleet:
    return ProcessFleet([result.coordinator_dir], list(result.robot_dirs.values()), log_dir=tmp, **kw)


@pytest.mark.parametrize("steps", [300])
def test_distributed_run_equals_plaintext_closed_loop(fleet1024, tmp_path, steps):
    qp = _qp()
    ref = run_closed_loop(qp, plaintext_step(FISTA), steps=steps, length_scale=1 / 20)
    pos, vel = thesis_start(qp.params, 1 / 20)
    with _fleet(fleet1024, tmp_path, step_budget_ms=60_000) as fleet:
        run = run_world(fleet, pos, vel, qp.params.dt, steps)
        assert fleet.terminate_coordinator() == 0
    assert ref.iterations.sum() > 300  # the transient really iterates
    np.testing.assert_array_equal(run["rounds"], ref.iterations)
    assert np.max(np.abs(run["accels"] - ref.accels)) <= 1e-9
    assert all(s == ["ok"] for s in run["statuses"])
    log = (tmp_path / "coordinator.log").read_text()
    assert "event=stopped" in log and "Traceback" not in log
    assert len(fleet.metrics) == steps and {m["status"] for m in fleet.metrics} == {"ok"}
    for secret in (repr(float(qp.eta)), repr(float(qp.params.d_safe))):  # logs carry no model numbers
        assert secret not in log


def test_2048_bit_run(tmp_path):
    """A shorter run with a production-size key (half decryption at the robots)."""
    qp = _qp()
    result = provision(FLEET4, tmp_path / "fleet", keypairs=fixed_keys(2048, 4), solver="fista")
    assert result.mode == "half"
    steps = 60
    ref = run_closed_loop(qp, plaintext_step(FISTA), steps=steps, length_scale=1 / 20)
    pos, vel = thesis_start(qp.params, 1 / 20)
    with _fleet(result, tmp_path, step_budget_ms=60_000) as fleet:
        run = run_world(fleet, pos, vel, qp.params.dt, steps)
    np.testing.assert_array_equal(run["rounds"], ref.iterations)
    assert np.max(np.abs(run["accels"] - ref.accels)) <= 1e-9


def test_killed_robot_degrades_the_others_then_sigterm_stops_cleanly(fleet1024, tmp_path):
    qp = _qp()
    pos, vel = thesis_start(qp.params, 1 / 20)
    with _fleet(fleet1024, tmp_path, step_budget_ms=2000, deadline_s=10) as fleet:
        run_world(fleet, pos, vel, qp.params.dt, 5)
        fleet.kill_robot(2)
        gaps = [None] + [float(pos[i - 1] - pos[i]) for i in range(1, 4)]
        outs = fleet.step(5, gaps, vel)
        assert outs[2] is None
        live = [o for o in outs if o is not None]
        assert len(live) == 3 and all(o["status"] == "degraded" for o in live), live
        assert all("r3" in o["reason"] for o in live)
        t0 = time.monotonic()
        rc = fleet.terminate_coordinator()
        assert rc == 0 and time.monotonic() - t0 < 15
        outs = fleet.step(6, gaps, vel)  # coordinator gone: robots report it at once, never block
        assert all(o["status"] == "unreachable" for o in outs if o is not None)
    log = (tmp_path / "coordinator.log").read_text()
    assert "status=degraded" in log and "event=stopped" in log and "Traceback" not in log
    assert os.path.getsize(tmp_path / "robot0.log") < 100_000
