"""The demo's report: one PNG a person would rather look at than read.

Per run (one column; two side by side with ``--compare``): speeds, gaps
against ``d_safe`` (collisions marked), each robot's mode over time, and
rounds and step latency per step. :func:`load_run` reads a run folder back,
so ``pmpc report DIR`` redraws it from the traces alone.
"""

from __future__ import annotations

import json
from dataclasses import dataclass
from pathlib import Path

from pmpc.demo.metrics import load_onboard_trace

__all__ = ["Run", "load_run", "draw_report", "summary_text"]

MODE_COLOURS = {"pmpc": "#2a9d8f", "fallback": "#e9c46a", "brake": "#e76f51"}


@dataclass
class Run:
    """One run's traces and metrics, as found in its folder."""

    folder: Path
    trace: object
    onboard: dict[str, list[dict]]
    metrics: dict


def load_run(folder: Path | str) -> Run:
    """Read ``sim-trace.jsonl``, ``onboard-<robot>.jsonl`` and ``metrics.json`` of a run.

    ``folder`` may also be a bare simulator trace (``pmpc sim --trace FILE``):
    then only the physical panels have data.
    """
    from plant_sim.trace import load_trace

    folder = Path(folder)
    if folder.is_file():
        trace = load_trace(folder)
        metrics = {"scenario": trace.header.get("scenario", "?"), "controller": "sim trace",
                   "vehicles": len(trace.robots), "collisions": {"count": len(trace.collisions)},
                   "min_gap_m": float(trace.gap.min()) if trace.gap.size else None}
        return Run(folder.parent, trace, {name: [] for name in trace.robots}, metrics)
    trace = load_trace(folder / "sim-trace.jsonl")
    onboard = {}
    for name in trace.robots:
        p = folder / f"onboard-{name}.jsonl"
        onboard[name] = load_onboard_trace(p) if p.exists() else []
    m = folder / "metrics.json"
    metrics = json.loads(m.read_text()) if m.exists() else {}
    return Run(folder, trace, onboard, metrics)


def _smooth(x, n: int):
    """Moving mean over ``n`` samples: the body speed jitters with the wheel PID."""
    import numpy as np

    if len(x) < n:
        return x
    padded = np.concatenate([np.full(n // 2, x[0]), x, np.full(n - 1 - n // 2, x[-1])])
    return np.convolve(padded, np.ones(n) / n, mode="valid")


def _mode_spans(rows: list[dict], dt: float = 0.1) -> list[tuple[str, float, float]]:
    """Contiguous runs of one mode as ``(mode, start, length)``."""
    spans: list[list] = []
    for r in rows:
        if spans and spans[-1][0] == r["mode"]:
            spans[-1][2] = r["t"] + dt - spans[-1][1]
        else:
            spans.append([r["mode"], r["t"], dt])
    return [tuple(s) for s in spans]


def _panel_run(axes, run: Run) -> None:
    tr, m = run.trace, run.metrics
    robots = tr.robots
    ax_v, ax_g, ax_m, ax_l = axes
    for i, name in enumerate(robots):
        ax_v.plot(tr.t, _smooth(tr.v[:, i], 10), lw=1, label=name)
    ax_v.set_ylabel("speed [m/s] (0.1 s mean)")
    from pmpc.demo.string_stability import annotate

    annotate(ax_v, m.get("string_stability"))
    ax_v.legend(fontsize=7, ncol=min(5, len(robots)), loc="lower right")
    for i in range(tr.gap.shape[1]):
        ax_g.plot(tr.t, tr.gap[:, i], lw=1, label=f"{robots[i]}-{robots[i + 1]}")
    d_safe = m.get("d_safe_m")
    if d_safe:
        ax_g.axhline(d_safe, color="k", ls=":", lw=1, label="d_safe")
        ax_g.axhline(d_safe - 0.02, color="r", ls=":", lw=0.8, label="d_safe - 2 cm")
    for c in tr.collisions:
        ax_g.axvline(c["t"], color="r", lw=1.5, alpha=0.6)
    ax_g.set_ylabel("gap [m]")
    ax_g.legend(fontsize=7, ncol=3, loc="upper right")
    from matplotlib.patches import Patch

    for i, name in enumerate(robots):
        for mode, start, length in _mode_spans(run.onboard.get(name, [])):
            ax_m.broken_barh([(start, length)], (i - 0.4, 0.8), color=MODE_COLOURS.get(mode, "grey"))
    ax_m.set_yticks(range(len(robots)), robots)
    ax_m.set_ylabel("mode")
    handles = [Patch(color=c, label=k) for k, c in MODE_COLOURS.items()]
    ax_m.legend(handles=handles, fontsize=7, ncol=3, loc="upper right")
    lead = run.onboard.get(robots[0], []) if robots else []
    if lead:
        t = [r["t"] for r in lead]
        ax_l.step(t, [r["rounds"] for r in lead], where="post", lw=1, color="tab:blue", label="rounds")
        ax_l.set_ylabel("rounds / step", color="tab:blue")
        ax2 = ax_l.twinx()
        worst = {}
        for rows in run.onboard.values():
            for r in rows:
                worst[r["t"]] = max(worst.get(r["t"], 0.0), r.get("latency_ms", 0.0))
        ts = sorted(worst)
        ax2.plot(ts, [worst[x] for x in ts], lw=0.8, color="tab:red", label="step latency")
        ax2.set_ylabel("latency [ms]", color="tab:red")
    ax_l.set_xlabel("time [s]")
    coll = m.get("collisions", {}).get("count", "?")
    mg = m.get("min_gap_m")
    ax_v.set_title(f"{m.get('controller', '?')} · {m.get('scenario', '?')} · V={m.get('vehicles', '?')}: "
                   f"{coll} collisions, min gap {mg:.3f} m" if mg is not None else "", fontsize=10)


def draw_report(runs: list[Run], path: Path | str) -> None:
    """Draw one column per run into ``path`` (PNG)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(4, len(runs), figsize=(7.5 * len(runs), 11), sharex="col", squeeze=False,
                             gridspec_kw={"height_ratios": [3, 3, 1.4, 2]})
    for j, run in enumerate(runs):
        _panel_run(axes[:, j], run)
    fig.tight_layout()
    fig.savefig(path, dpi=100)
    plt.close(fig)


def summary_text(m: dict) -> str:
    """The short text summary printed at the end of a demo."""
    tg = ", ".join(f"{x['robot']} {x['median']:.2f}s" for x in m.get("time_gap_s", []) if x["median"] is not None)
    lat = m.get("step_latency_ms", {})
    lat_s = (f"step latency median {lat['median']:.1f} ms, p99 {lat['p99']:.1f} ms, max {lat['max']:.1f} ms"
             if lat.get("median") is not None else "no encrypted steps")
    fb = ", ".join(f"{k} {v:.1f}s" for k, v in m.get("fallback_s", {}).items() if v)
    w = m.get("worst_step")
    worst = ("" if not w else
             f"\n  worst step {w['wall_ms']:.1f} ms ({w['status']}, {w['rounds']} rounds): coordinator compute "
             f"{w['compute_ms']:.1f} ms, waiting for the robots' decryption and answers {w['wait_ms']:.1f} ms, "
             f"contributions {w['contrib_ms']:.1f} ms, network {w['network_ms']:.1f} ms")
    from pmpc.demo.string_stability import summary_line

    ss = summary_line(m.get("string_stability"))
    return "\n".join([
        f"{m['controller']} / {m['scenario']} / {m['vehicles']} robots: {m['collisions']['count']} collisions, "
        f"min gap {m['min_gap_m']:.3f} m (d_safe {m['d_safe_m']:.3f} m)",
        f"  time gap medians: {tg}",
        f"  iterations {m['iterations_total']} (max {m['iterations_max']}/step, {m['steps_cut']} steps cut), "
        f"{m['deadline_misses']} deadline misses; {lat_s}",
        f"  fallback: {fb or 'none'}; {m['simulated_s']:.1f} s simulated in {m['wall_s']:.1f} s wall" + worst,
        *([ss] if ss else []),
    ])

