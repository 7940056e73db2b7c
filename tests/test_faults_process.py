"""Process faults in a HIL platoon: the coordinator and an onboard stack SIGKILLed and restarted.

One real-time ``join`` run (lockstep would let the world race ahead while the
robots are in fallback, faster than any reconnect) (V = 4, robot scale, 1024-bit keys) carries both
faults one after the other (the second starts once the platoon is back in
pmpc mode, so they do not mask each other).
"""

from __future__ import annotations

import pytest

from tests.faults.harness import Action, analyse, assert_safe, kill, record_result, restart, run_platoon

pytestmark = pytest.mark.slow  # hardware-in-the-loop / long runs: `pytest -m 'not slow'` skips them


def test_coordinator_and_onboard_killed_and_restarted(tmp_path):
    actions = [
        Action("kill coordinator", kill("coordinator"), t_s=4.0),
        Action("restart coordinator", restart("coordinator"), t_s=7.0),
        Action("kill onboard-r3", kill("onboard-r3"), t_s=14.0),
        Action("restart onboard-r3", restart("onboard-r3"), t_s=15.0),
    ]
    run, ctx = run_platoon(tmp_path / "run", duration_s=24.0, actions=actions, realtime=True)
    f = run.fired
    coord = analyse(run, f["kill coordinator"], f["restart coordinator:done"])
    onboard = analyse(run, f["kill onboard-r3"], f["restart onboard-r3:done"])
    test = "tests/test_faults_process.py::test_coordinator_and_onboard_killed_and_restarted"
    record_result(test, "coordinator SIGKILL, restarted on the same port 3 s later", run, coord)
    record_result(test, "onboard r3 SIGKILL, restarted 1 s later", run, onboard)
    assert_safe(run)
    # every robot falls back at its first tick after the kill ...
    for name, p in coord["robots"].items():
        assert p["left_pmpc_after_s"] is not None and p["left_pmpc_after_s"] <= 0.2 + 1e-9, (name, p)
    # ... and is back in pmpc mode after the coordinator is
    assert coord["recovered"], coord
    for name in ("r1", "r2", "r4"):  # the others notice r3 gone (degraded steps)
        assert onboard["robots"][name]["left_pmpc_after_s"] is not None, onboard
    # every robot is back in pmpc mode, the restarted one too: while it restarted its
    # robot stopped (watchdog) and r2 left the sensors' 0.9 m range; "no target" is then a
    # clear road (onboard.fusion), so r3 closes up again and r4 follows ...
    assert onboard["recovered"], onboard
    # ... and the restarted stack rejoined the protocol (a mu every step again)
    rows = [r for r in run.ticks["r3"] if r["t"] >= f["restart onboard-r3:done"] + 3.0]
    assert rows and all(r["link"] != "unreachable" for r in rows), rows[:3]
