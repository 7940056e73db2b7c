"""The clipped-input count from onboard traces (pmpc_app.demo.plan_limits)."""

from __future__ import annotations

from pmpc_app.demo.plan_limits import clipped_inputs


def _row(t, mode, accel, gap):
    return {"t": t, "mode": mode, "accel": accel, "gap": gap}


def test_counts_clipped_plans_and_flags_the_clips_that_close_a_gap():
    onboard = {
        "r1": [_row(0.0, "pmpc", -3.2, None), _row(0.1, "pmpc", -1.0, None),        # the leader's brake
               _row(0.2, "pmpc", 1.6, None)],                                      # speed-up, r2 near
        "r2": [_row(0.0, "pmpc", -2.0, 0.55), _row(0.1, "pmpc", -2.0, 0.9),          # near / far
               _row(0.2, "pmpc", 1.8, 0.5), _row(0.3, "fallback", -5.0, 0.5),       # speeding up / not the plan
               _row(0.4, "pmpc", None, 0.5)],
    }
    out = clipped_inputs(onboard, ["r1", "r2"], ramp_mps2=1.5, d_safe_m=0.5)
    r1, r2 = out["robots"]["r1"], out["robots"]["r2"]
    assert (r1["plan_periods"], r1["beyond_ramp"], r1["mattered"]) == (3, 2, 1)
    assert r1["extreme_accel_mps2"] == -3.2 and r1["extreme_at_s"] == 0.0
    assert (r2["plan_periods"], r2["beyond_ramp"], r2["mattered"]) == (3, 3, 1)
    assert out["mattered_total"] == 2
    assert clipped_inputs({}, ["r1"], 1.5, 0.5)["robots"]["r1"]["extreme_accel_mps2"] is None
