"""The spacing metrics of a demo run: gap excess after the start, brakes before the leader's."""

from __future__ import annotations

from types import SimpleNamespace

import numpy as np
import pytest

from pmpc_app.demo.metrics import brakes_before_leader, gap_excess_after, leader_slows_at


def _trace(behind_m: float = 0.0):
    """Leader at 0.65 m/s braking at 10 s; r2 holds d_safe + h v; r3 is ``behind_m`` farther back."""
    t = np.arange(0.0, 15.0, 0.01)
    v_lead = np.where(t < 10.0, 0.65, np.maximum(0.0, 0.65 - 1.5 * (t - 10.0)))
    v = np.stack([v_lead, v_lead, v_lead], axis=1)
    hold = 0.5 + 0.1 * v_lead
    gap = np.stack([hold, hold + behind_m * (t > 6.0)], axis=1)
    return SimpleNamespace(t=t, v=v, gap=gap, robots=["r1", "r2", "r3"])


def test_a_platoon_that_holds_its_gaps_has_no_excess_and_one_that_came_apart_has():
    assert leader_slows_at(_trace()) == pytest.approx(10.11, abs=0.01)
    held = gap_excess_after(_trace(), 0.5, 0.1)
    assert abs(held["max_m"]) < 1e-9 and held["window_s"][0] == 5.0
    apart = gap_excess_after(_trace(2.0), [0.5, 0.5], [0.1, 0.1])
    assert apart["max_m"] == pytest.approx(2.0) and apart["robot"] == "r3"
    assert apart["per_robot"]["r2"] == pytest.approx(0.0, abs=1e-9)
    # the brake itself is not scored: the gaps the leader's stop leaves are no coming apart
    tr = _trace()
    tr.gap[t_brake := tr.t > 10.5, 1] += 3.0
    assert gap_excess_after(tr, 0.5, 0.1)["max_m"] < 1e-9 and t_brake.any()


def test_a_brake_before_the_leader_slows_is_counted_and_one_after_is_not():
    rows = {"r2": [{"t": 0.3, "mode": "brake"}, {"t": 0.4, "mode": "fallback"}, {"t": 10.5, "mode": "brake"}],
            "r3": [{"t": 10.6, "mode": "brake"}]}
    got = brakes_before_leader(rows, ["r1", "r2", "r3"], 10.1, 0.1)
    assert got["r2"] == {"periods": 1, "s": 0.1, "first_t_s": 0.3}
    assert got["r3"]["periods"] == 0 and got["r3"]["first_t_s"] is None


def test_metrics_json_and_the_summary_carry_them():
    from pmpc_app.demo.metrics import compute_metrics
    from pmpc_app.demo.report import summary_text

    tr = _trace(1.0)
    tr.x = np.cumsum(tr.v, axis=0) * 0.01
    tr.collisions = []
    rows = {"r1": [], "r2": [{"t": 0.3, "mode": "brake", "k": 3, "link": "ok"}], "r3": []}
    m = compute_metrics(tr, rows, scenario="brake", controller="pmpc", key_bits=1024, wall_s=1.0,
                        d_safe=0.5, dt=0.1, headway=[0.1, 0.1], d_safe_each=[0.5, 0.5])
    assert m["gap_excess_m"]["max_m"] == pytest.approx(1.0) and m["gap_excess_m"]["robot"] == "r3"
    assert m["brake_before_leader"]["r2"]["first_t_s"] == 0.3
    assert isinstance(m["windows"]["gap_excess_m"], str)
    text = summary_text(m)
    assert "largest gap excess 5-10.1 s: 1.000 m (r3 at 6.0 s)" in text and "r2 0.1s from 0.30s" in text


def test_the_time_gap_is_a_headway_while_driving_not_while_creeping_up_after_a_stop():
    from pmpc_app.demo.metrics import _time_gaps

    tr = _trace()
    # after the stop r2 creeps the last centimetres at 0.1 m/s: gap / speed would be ~5 s there
    creep = (tr.t > 12.0) & (tr.t < 13.5)
    tr.v[creep, 1] = 0.1
    got = {x["robot"]: x for x in _time_gaps(tr)}
    assert got["r2"]["p90"] == pytest.approx((0.5 + 0.1 * 0.65) / 0.65, rel=1e-6)
    # a follower that really drives with a long time gap is seen
    tr.gap[tr.t < 10.0, 1] += 1.3
    assert _time_gaps(tr)[1]["p90"] > 2.5
