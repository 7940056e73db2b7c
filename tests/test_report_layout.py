"""The demo report's layout: no legend or text box covers a curve, in any panel.

A synthetic run whose curves reach every corner where a label could go
(the speeds start at their highest, the rounds sit at the budget, the
latency peaks at the start) so a label placed by ``loc`` alone would land
on them; the report must keep its labels in a band above the data.
"""

from __future__ import annotations

from pathlib import Path
from types import SimpleNamespace

import numpy as np
import pytest

pytest.importorskip("matplotlib")

from pmpc_app.demo.report import Run, build_figure  # noqa: E402


def _synthetic_run(controller: str = "pmpc") -> Run:
    t = np.arange(0.0, 30.0, 0.05)
    robots = ["r1", "r2", "r3", "r4"]
    v = np.stack([0.79 - 0.1 * (t / 30.0) + 0.002 * i for i in range(4)], axis=1)
    gap = np.stack([0.75 - 0.25 * (t / 30.0) + 0.01 * j for j in range(3)], axis=1)
    trace = SimpleNamespace(t=t, v=v, gap=gap, robots=robots, collisions=[], header={"clock": "lockstep"})
    rows = [{"t": round(k * 0.1, 1), "mode": "pmpc", "rounds": 8, "latency_ms": 300.0 - 5 * k}
            for k in range(0, 300)] if controller == "pmpc" else \
        [{"t": round(k * 0.1, 1), "mode": "fallback"} for k in range(0, 300)]
    ss = {"window_s": [10.0, 30.0], "excited": True,
          "followers": [{"speed_oscillation_ratio": 0.9, "l2_spacing_error_ratio": None},
                        {"speed_oscillation_ratio": 0.97, "l2_spacing_error_ratio": 0.4},
                        {"speed_oscillation_ratio": 0.95, "l2_spacing_error_ratio": 1.1}]}
    metrics = {"controller": controller, "scenario": "sinusoid", "vehicles": 4, "key_bits": 1024,
               "collisions": {"count": 0}, "min_gap_m": 0.5, "d_safe_m": 0.5, "string_stability": ss,
               "deadline_ms": {"coordinator": 10000, "robot": 30000}}
    return Run(Path("."), trace, {name: rows for name in robots}, metrics)


def _covered_points(fig) -> list[str]:
    """Every (panel, label, curve) where a curve's point lies inside a legend or text box of its panel."""
    fig.canvas.draw()
    renderer = fig.canvas.get_renderer()
    panels: dict[tuple, list] = {}
    for ax in fig.axes:  # a twin axes shares its panel's position
        panels.setdefault(tuple(np.round(ax.get_position().bounds, 4)), []).append(ax)
    found = []
    for axes in panels.values():
        boxes = []
        for ax in axes:
            if ax.get_legend() is not None:
                boxes.append(("legend", ax.get_legend().get_window_extent(renderer)))
            boxes += [(f"text {t.get_text()[:20]!r}", t.get_window_extent(renderer)) for t in ax.texts]
        for ax in axes:
            for line in ax.get_lines():
                xy = line.get_transform().transform(np.asarray(line.get_xydata(), float))
                for what, box in boxes:
                    inside = (xy[:, 0] > box.x0) & (xy[:, 0] < box.x1) & (xy[:, 1] > box.y0) & (xy[:, 1] < box.y1)
                    if inside.any():
                        found.append(f"{ax.get_ylabel()}: {what} covers {line.get_label()}")
    return found


def test_no_label_covers_a_curve_single_run() -> None:
    assert _covered_points(build_figure([_synthetic_run()])) == []


def test_no_label_covers_a_curve_compare() -> None:
    assert _covered_points(build_figure([_synthetic_run(), _synthetic_run("baseline")])) == []


def test_the_mode_legend_sits_above_the_bars() -> None:
    fig = build_figure([_synthetic_run()])
    fig.canvas.draw()
    mode = next(ax for ax in fig.axes if ax.get_ylabel() == "mode")
    legend = mode.get_legend().get_window_extent(fig.canvas.get_renderer())
    top_bar = mode.transData.transform((0.0, 3 + 0.4))[1]  # r4's bar spans 3 +- 0.4
    assert legend.y0 >= top_bar
