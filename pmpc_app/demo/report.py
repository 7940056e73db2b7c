"""The demo's report: one PNG a person would rather look at than read.

Per run (one column; two side by side with ``--compare``, sharing the gap
and speed axes): speeds, gaps against ``d_safe`` (collisions marked), each
robot's mode over time and, for an encrypted run, rounds and step latency
per step against the step deadlines. Each column's title names the
controller, the clock (lockstep or real time) and the key size.
:func:`load_run` reads a run folder back, so ``pmpc report DIR`` redraws it
from the traces alone.
"""

from __future__ import annotations

import json
from dataclasses import dataclass
from pathlib import Path

from pmpc_app.demo.metrics import load_onboard_trace

__all__ = ["Run", "load_run", "build_figure", "draw_report", "run_title", "mode_labels", "summary_text",
           "worst_step_text"]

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


def _has_rounds(run: Run) -> bool:
    """Whether the run took part in encrypted steps (the baseline never does)."""
    return any(r.get("rounds") for rows in run.onboard.values() for r in rows)


def mode_labels(controller: str) -> dict[str, str]:
    """What each onboard mode is called in a run of ``controller``.

    The baseline drives the AUTOTRAC law all the time: that is its
    controller, not a fallback from anything.
    """
    if controller == "baseline":
        return {"fallback": "AUTOTRAC", "brake": "brake"}
    return {"pmpc": "pmpc", "fallback": "fallback (AUTOTRAC)", "brake": "brake"}


def run_title(run: Run) -> str:
    """Controller, scenario, size, clock and key size, then the two figures that matter."""
    m = run.metrics
    ctl = m.get("controller", "?")
    clock = {"lockstep": "lockstep", "realtime": "real time"}.get(str(run.trace.header.get("clock")), "?")
    if ctl == "pmpc":
        crypto = f"{m['key_bits']}-bit keys" if m.get("key_bits") else "? keys"
    else:
        crypto = "no encryption"
    name = "AUTOTRAC baseline" if ctl == "baseline" else ctl
    head = f"{name} · {m.get('scenario', '?')} · V={m.get('vehicles', '?')} · {clock} · {crypto}"
    mg = m.get("min_gap_m")
    if mg is None:
        return head
    return f"{head}\n{m.get('collisions', {}).get('count', '?')} collisions, min gap {mg:.3f} m"


def headroom(ax, fraction: float) -> None:
    """Ask for the top ``fraction`` of a panel to be kept for its legend and notes, above every curve.

    A legend or text box placed by ``loc`` alone lands on the curves whenever
    they reach that corner (the speeds start high, the rounds hit the budget);
    a band above the data that only the labels use never does. The band is
    made by :func:`apply_headroom` once every column is drawn, because the
    gap and speed axes are shared across columns and their range is known
    only then.
    """
    ax._pmpc_band = max(getattr(ax, "_pmpc_band", 0.0), fraction)


def apply_headroom(fig) -> None:
    """Raise each panel's top so that its requested band (:func:`headroom`) holds no data; shared axes once."""
    done: set[int] = set()
    for ax in fig.axes:
        band = getattr(ax, "_pmpc_band", 0.0)
        if not band or id(ax) in done:
            continue
        siblings = ax.get_shared_y_axes().get_siblings(ax)
        done |= {id(a) for a in siblings}
        lo, hi = ax.get_ylim()
        ax.set_ylim(lo, hi + (hi - lo) * band / (1.0 - band))


def _legend_row(ax, loc: str = "upper right", **kw) -> None:
    """A one-row legend in the panel's headroom band."""
    handles, labels = kw.pop("handles", None), None
    if handles is None:
        handles, labels = ax.get_legend_handles_labels()
    if not handles:
        return
    ax.legend(handles=handles, **({"labels": labels} if labels else {}), fontsize=7, ncol=len(handles),
              loc=loc, framealpha=0.9, borderaxespad=0.3, **kw)


def _panel_speeds(ax, run: Run) -> None:
    tr = run.trace
    for i, name in enumerate(tr.robots):
        ax.plot(tr.t, _smooth(tr.v[:, i], 10), lw=1, label=name)
    ax.set_ylabel("speed [m/s] (0.1 s mean)")
    from pmpc_app.demo.string_stability import annotate

    ss = run.metrics.get("string_stability")
    headroom(ax, 0.3 if ss and ss.get("followers") else 0.15)
    annotate(ax, ss)
    _legend_row(ax)


def _panel_gaps(ax, run: Run) -> None:
    tr, robots = run.trace, run.trace.robots
    for i in range(tr.gap.shape[1]):
        ax.plot(tr.t, tr.gap[:, i], lw=1, label=f"{robots[i]}-{robots[i + 1]}")
    d_safe = run.metrics.get("d_safe_m")
    if d_safe:
        ax.axhline(d_safe, color="k", ls=":", lw=1, label="d_safe")
        ax.axhline(d_safe - 0.02, color="r", ls=":", lw=0.8, label="d_safe - 2 cm")
    for c in tr.collisions:
        ax.axvline(c["t"], color="r", lw=1.5, alpha=0.6)
    ax.set_ylabel("gap [m]")
    headroom(ax, 0.15)
    _legend_row(ax)


def _panel_modes(ax, run: Run) -> None:
    from matplotlib.patches import Patch

    robots = run.trace.robots
    labels = mode_labels(run.metrics.get("controller", "pmpc"))
    for i, name in enumerate(robots):
        for mode, start, length in _mode_spans(run.onboard.get(name, [])):
            ax.broken_barh([(start, length)], (i - 0.4, 0.8), color=MODE_COLOURS.get(mode, "grey"))
    ax.set_yticks(range(len(robots)), robots)
    ax.set_ylabel("mode")
    handles = [Patch(color=MODE_COLOURS[k], label=label) for k, label in labels.items()]
    ax.set_ylim(-0.6, len(robots) - 0.4)
    headroom(ax, 0.3)
    _legend_row(ax, handles=handles)


def _worst_latency(run: Run) -> tuple[list[float], list[float]]:
    """Per period, the slowest robot's step latency."""
    worst: dict[float, float] = {}
    for rows in run.onboard.values():
        for r in rows:
            worst[r["t"]] = max(worst.get(r["t"], 0.0), r.get("latency_ms", 0.0))
    ts = sorted(worst)
    return ts, [worst[x] for x in ts]


def _deadline_marks(ax, deadlines: dict, top: float) -> None:
    """The step deadlines as lines, or as a note when they are far above every latency (lockstep)."""
    far = []
    for who, ms in sorted((deadlines or {}).items(), key=lambda kv: kv[1]):
        if ms is None:
            continue
        if ms <= 3 * max(top, 1.0):
            ax.axhline(ms, color="k", ls="--" if who == "coordinator" else ":", lw=1,
                       label=f"{who} deadline {ms:g} ms")
        else:
            far.append(f"{who} {ms:g} ms")
    if far:
        ax.text(0.01, 0.97, "deadline " + ", ".join(far) + "\n(above the scale: the lockstep world waits)",
                transform=ax.transAxes, fontsize=7, va="top", bbox={"facecolor": "white", "alpha": 0.9, "lw": 0})


def _panel_latency(ax, run: Run) -> None:
    lead = run.onboard.get(run.trace.robots[0], []) if run.trace.robots else []
    ax.step([r["t"] for r in lead], [r["rounds"] for r in lead], where="post", lw=1, color="tab:blue",
            label="rounds")
    ax.set_ylabel("rounds / step", color="tab:blue")
    ax.set_ylim(0, max((r["rounds"] for r in lead), default=1) + 0.5)
    from matplotlib.ticker import MaxNLocator

    ax.yaxis.set_major_locator(MaxNLocator(integer=True))
    ax2 = ax.twinx()
    ts, lat = _worst_latency(run)
    ax2.plot(ts, lat, lw=0.8, color="tab:red", label="step latency")
    ax2.set_ylabel("latency [ms] (slowest robot)", color="tab:red")
    _deadline_marks(ax2, run.metrics.get("deadline_ms") or {}, max(lat, default=0.0))
    ax2.set_ylim(0, ax2.get_ylim()[1])
    # Both scales keep the same top band free: the deadline note and the legend sit there,
    # above the rounds' steps and the latency curve.
    headroom(ax, 0.35)
    headroom(ax2, 0.35)
    lines = ax.get_lines()[:1] + ax2.get_lines()
    _legend_row(ax2, handles=lines)


def _failover_marks(axes, run: Run) -> None:
    """A two-shard run's kill of the primary and the moment every robot was back on the plan."""
    f = run.metrics.get("failover") or {}
    kill, back = f.get("killed_at_t_s"), f.get("all_back_after_kill_s")
    for ax in axes:
        if kill is not None:
            ax.axvline(kill, color="k", ls="--", lw=1.2, label="primary shard killed")
        if kill is not None and back is not None:
            ax.axvline(kill + back, color="#2a9d8f", ls="--", lw=1.2, label=f"all back on plan (+{back:.2f} s)")
    if kill is not None:
        axes[0].legend(fontsize=7, loc="lower right")


def _panel_run(axes, run: Run) -> None:
    """One column: speeds, gaps, modes and, for an encrypted run, rounds and latency."""
    ax_v, ax_g, ax_m, ax_l = axes
    _panel_speeds(ax_v, run)
    _panel_gaps(ax_g, run)
    _panel_modes(ax_m, run)
    _failover_marks([ax_v, ax_m] + ([ax_l] if _has_rounds(run) else []), run)
    if _has_rounds(run):
        _panel_latency(ax_l, run)
        ax_l.set_xlabel("time [s]")
    else:  # no encrypted steps: no empty panel; the mode panel carries the time axis
        ax_l.remove()
        ax_m.xaxis.set_tick_params(labelbottom=True)
        ax_m.set_xlabel("time [s]")
    ax_v.set_title(run_title(run), fontsize=10)


def build_figure(runs: list[Run]):
    """The report's figure, one column per run; gap (and speed) axes shared across columns."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(4, len(runs), figsize=(7.5 * len(runs), 11), sharex="col", sharey="row",
                             squeeze=False, gridspec_kw={"height_ratios": [3, 3, 1.4, 2]})
    for j, run in enumerate(runs):
        _panel_run(axes[:, j], run)
    for j in range(1, len(runs)):  # each column names its own robots and its own rounds scale
        axes[2, j].yaxis.set_tick_params(labelleft=True)
    apply_headroom(fig)
    fig.tight_layout()
    return fig


def draw_report(runs: list[Run], path: Path | str) -> None:
    """Draw one column per run into ``path`` (PNG)."""
    import matplotlib.pyplot as plt

    fig = build_figure(runs)
    fig.savefig(path, dpi=100)
    plt.close(fig)


def worst_step_text(w: dict) -> str:
    """The slowest step as a sum whose parts partition it (:data:`pmpc_app.demo.run.STEP_PARTS`)."""
    from pmpc_app.demo.run import STEP_PARTS

    parts = " + ".join(f"{label} {w[key]:.1f}" for key, label in STEP_PARTS.items())
    return (f"worst step {w['wall_ms']:.1f} ms (step {w['step']} at t = {w['t_s']:.1f} s, {w['status']}, "
            f"{w['rounds']} rounds) = {parts} ms")


def _modes_text(m: dict) -> str:
    """Time per mode; the baseline's AUTOTRAC is its controller, not a fallback."""
    def per_robot(key: str) -> str:
        return ", ".join(f"{k} {v:.1f}s" for k, v in m.get(key, {}).items() if v)

    brake = per_robot("brake_s")
    text = "AUTOTRAC throughout" if m["controller"] == "baseline" else f"fallback: {per_robot('fallback_s') or 'none'}"
    parked = per_robot("parked_s")
    return text + (f"; brake: {brake}" if brake else "") + (f"; parked before the start: {parked}" if parked else "")


def spacing_text(m: dict) -> str | None:
    """The gap excess after the platoon formed, and who braked before the leader did."""
    ex = m.get("gap_excess_m")
    if not ex:
        return None
    early = {k: v for k, v in (m.get("brake_before_leader") or {}).items() if v["periods"]}
    first = ", ".join(f"{k} {v['s']:.1f}s from {v['first_t_s']:.2f}s" for k, v in early.items())
    lo, hi = ex["window_s"]
    return (f"  largest gap excess {lo:g}-{hi:.1f} s: {ex['max_m']:.3f} m ({ex['robot']} at {ex['t_s']:.1f} s); "
            f"brake before the leader slows: {first or 'none'}")


def _steps_text(m: dict) -> str:
    if m["controller"] != "pmpc":
        return "  no encrypted steps (decentralised: no coordinator, no rounds)"
    lat = m.get("step_latency_ms", {})
    lat_s = (f"step latency median {lat['median']:.1f} ms, p99 {lat['p99']:.1f} ms, max {lat['max']:.1f} ms"
             if lat.get("median") is not None else "no encrypted steps")
    return (f"  iterations {m['iterations_total']} (max {m['iterations_max']}/step, {m['steps_cut']} steps cut), "
            f"{m['deadline_misses']} deadline misses; {lat_s}")


def round_cpu_text(m: dict) -> str:
    """One line per robot: its CPU per round, median / p99 (ms), first of a step and later."""
    def q(x: dict | None) -> str:
        return "-" if not x else f"{x['median']:.3f} / {x['p99']:.3f} ({x['count']})"

    rows = m.get("robot_round_cpu_ms") or {}
    if not rows:
        return ""
    lines = [f"    {name}: first {q(v['first'])}, later {q(v['later'])}" for name, v in rows.items()]
    return "\n".join(["  robot CPU per round, ms median / p99 (rounds):", *lines])


def _lockstep_note(m: dict) -> str:
    """Why a lockstep run has no misses next to a latency above the period."""
    if m["controller"] != "pmpc" or m.get("realtime", True):
        return ""
    coord = (m.get("deadline_ms") or {}).get("coordinator")
    limit = f" (coordinator {coord:g} ms)" if coord else ""
    return ("\n  lockstep: the world waits for every step, so latency is this machine's wall time per step with "
            f"every process sharing its cores, held to no real deadline{limit}; --realtime measures misses")


def robot_cpu_text(m: dict) -> str | None:
    """The robot-CPU emulation applied and each robot's budget in board cores, in two lines."""
    cpu = m.get("robot_cpu") or {}
    if not cpu:
        return None
    e = next(iter(cpu.values()))["emulation"]
    head = (f"  robot CPU {e['profile']}: host half decryption {e['host_half_ms']:.2f} ms, board "
            f"{e['board_half_ms']:.1f} ms, factors crypto x{e['crypto_factor']:.2f} (refill threads, big-number "
            f"steps), Python x{e['python_factor']:.2f} (other threads), method {e['method']}")
    loops = sorted({c["emulation"].get("event_loop") for c in cpu.values()} - {None})
    if loops:
        head += f", event loop {'/'.join(loops)}"
    per = ", ".join(f"{r} {c['budget']['board_cores']:.2f} (busiest {c['budget']['busiest_thread']} "
                    f"{c['budget']['busiest_board_cores']:.2f})" for r, c in cpu.items())
    return head + f"\n  board cores per robot (from /proc): {per}"


def summary_text(m: dict) -> str:
    """The short text summary printed at the end of a demo."""
    tg = ", ".join(f"{x['robot']} {x['median']:.2f}s" for x in m.get("time_gap_s", []) if x["median"] is not None)
    w = m.get("worst_step")
    worst = "" if not w else "\n  " + worst_step_text(w)
    from pmpc_app.demo.string_stability import summary_line

    ss = summary_line(m.get("string_stability"))
    return "\n".join([
        f"{m['controller']} / {m['scenario']} / {m['vehicles']} robots: {m['collisions']['count']} collisions, "
        f"min gap {m['min_gap_m']:.3f} m (d_safe {m['d_safe_m']:.3f} m)",
        f"  time gap medians: {tg}",
        *([spacing_text(m)] if spacing_text(m) else []),
        _steps_text(m) + _lockstep_note(m),
        *([round_cpu_text(m)] if round_cpu_text(m) else []),
        *([robot_cpu_text(m)] if robot_cpu_text(m) else []),
        f"  {_modes_text(m)}; {m['simulated_s']:.1f} s simulated in {m['wall_s']:.1f} s wall" + worst,
        *([ss] if ss else []),
        *([failover_text(m["failover"])] if m.get("failover") else []),
    ])


def failover_text(f: dict) -> str:
    """One line: the primary's kill and when each robot was back on the plan."""
    if f.get("killed_at_t_s") is None:
        return "  failover: the primary shard was not killed"
    backs = ", ".join(f"{n} +{r['back_after_kill_s']:.2f} s" if r["back_after_kill_s"] is not None else f"{n} never"
                      for n, r in f["robots"].items())
    return (f"  failover: primary shard SIGKILLed at t={f['killed_at_t_s']:.1f} s; back on the plan: {backs}; "
            f"standby served {f['standby_steps']['steps']} steps")
