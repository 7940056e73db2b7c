"""String stability of a run, scored from the simulator's trace alone.

A platoon is string stable when a disturbance of the leader is attenuated,
not amplified, on its way down the string. Ploeg et al. (Lp string
stability of cascaded systems, IEEE TCST 2014) call it strict L2 string
stability: ``||y_i||_2 <= ||y_(i-1)||_2`` for every follower ``i``, with
``y`` a signal of each vehicle (its speed, acceleration or spacing error)
and the string started at its equilibrium. Plexe's sinusoid scenario shows
it as speed oscillations that shrink (or grow) towards the tail.

Two figures per follower, over one window of the run (its steady part):

- **speed-oscillation ratio** ``std(v_i) / std(v_(i-1))``, from the 0.1 s
  (one control period) mean of the trace's speed samples: the body speed
  jitters a few mm/s at 25-100 Hz with the wheel PID, which is not platoon
  dynamics and would bias small ratios towards 1;
- **L2 spacing-error ratio** ``||e_i||_2 / ||e_(i-1)||_2`` for the second
  follower on, with ``e_i = gap_i - mean(gap_i)`` over the window: the
  gap's deviation from its steady value. Ploeg's spacing error is the gap
  minus the spacing policy's desired distance, measured as the response
  from an equilibrium; neither controller here has ``d_safe`` as its
  equilibrium (the MPC holds ``d_safe`` as a constraint and settles a few
  mm above it, the AUTOTRAC controller's distance grows with its speed), so
  the steady mean is the equilibrium the string oscillates about, and the
  norm over whole periods of the leader's oscillation is the gain at its
  frequency. Whether the gaps stay above ``d_safe`` is the min gap's job.

The window is the last :data:`STEADY_S` seconds of the run, but never its
first third (a 30 s run is scored from 10 s on): the sinusoid's 60 s give
20-60 s, eight whole periods of its 5 s oscillation after the platoon has
formed. The figures are made for such a periodic excitation. A leader that
holds its speed over the window excites nothing and gets none
(:data:`MIN_EXCITATION_MPS`); on a single stop (``brake``: 10-30 s) the std
ratio mostly measures *when* each robot stops within the window (a 0.1 s
later stop of a 0.65 m/s step near the window's start adds ~10 %), not an
amplification.
"""

from __future__ import annotations

import numpy as np

__all__ = ["STEADY_S", "MIN_EXCITATION_MPS", "steady_window", "string_stability", "trace_string_stability",
           "summary_line", "annotate"]

#: Length of the scored window at the end of a run (s).
STEADY_S = 40.0
#: Speeds are averaged over this long before their oscillation is measured (s).
SPEED_MEAN_S = 0.1
#: Below this speed std of the leader over the window nothing excites the string
#: (a constant-speed cruise): the ratios would compare sensor noise, so none are given.
MIN_EXCITATION_MPS = 0.01


def steady_window(t_end: float, t_start: float = 0.0) -> tuple[float, float]:
    """The scored window of a run from ``t_start`` to ``t_end`` (see the module docstring)."""
    span = t_end - t_start
    return (t_start + max(span - STEADY_S, span / 3.0), t_end)


def _moving_mean(x: np.ndarray, n: int) -> np.ndarray:
    if n <= 1 or len(x) < n:
        return x
    return np.convolve(x, np.ones(n) / n, mode="valid")


def _ratio(num: float, den: float) -> float | None:
    return float(num / den) if den > 0 else None


def string_stability(t: np.ndarray, v: np.ndarray, gap: np.ndarray, names: list[str],
                     window: tuple[float, float] | None = None) -> dict:
    """String-stability figures of one run (see the module docstring).

    ``t`` (samples), ``v`` (samples x robots, leader first) and ``gap``
    (samples x followers: gap ``i`` is robot ``i``'s to robot ``i - 1``) as a
    simulator trace holds them; ``window`` defaults to :func:`steady_window`.
    """
    t, v, gap = np.asarray(t, float), np.asarray(v, float), np.asarray(gap, float)
    if t.size < 2 or v.shape[1] < 2:
        return {"window_s": None, "excited": False, "followers": [], "worst_speed_oscillation_ratio": None,
                "worst_l2_spacing_error_ratio": None}
    lo, hi = steady_window(float(t[-1])) if window is None else window
    sel = (t >= lo - 1e-9) & (t <= hi + 1e-9)
    ts = t[sel]
    dt = float(np.median(np.diff(ts))) if ts.size > 1 else 0.0
    n_mean = max(1, int(round(SPEED_MEAN_S / dt))) if dt > 0 else 1
    speed_std = [float(np.std(_moving_mean(v[sel, i], n_mean))) for i in range(v.shape[1])]
    err = gap[sel] - gap[sel].mean(axis=0)
    l2 = [float(np.sqrt(np.sum(err[:, j] ** 2) * dt)) for j in range(gap.shape[1])]
    excited = speed_std[0] >= MIN_EXCITATION_MPS
    followers = []
    for i in range(1, v.shape[1]):
        followers.append({
            "robot": names[i], "predecessor": names[i - 1],
            "speed_std_mps": speed_std[i],
            "speed_oscillation_ratio": _ratio(speed_std[i], speed_std[i - 1]) if excited else None,
            "gap_min_m": float(gap[sel, i - 1].min()), "gap_mean_m": float(gap[sel, i - 1].mean()),
            "spacing_error_l2": l2[i - 1],
            "l2_spacing_error_ratio": _ratio(l2[i - 1], l2[i - 2]) if i >= 2 and excited else None,
        })
    speed_ratios = [f["speed_oscillation_ratio"] for f in followers if f["speed_oscillation_ratio"] is not None]
    l2_ratios = [f["l2_spacing_error_ratio"] for f in followers if f["l2_spacing_error_ratio"] is not None]
    return {
        "window_s": [round(lo, 3), round(hi, 3)],
        "window_rule": f"the last {STEADY_S:g} s of the mission (the run before its closing stop), "
                       "never its first third",
        "speed": f"std of the {SPEED_MEAN_S:g} s mean of the true speed",
        "spacing_error": "gap minus its mean over the window (L2 norm in m*s^0.5)",
        "leader_speed_std_mps": speed_std[0],
        "excited": bool(excited),
        "followers": followers,
        "worst_speed_oscillation_ratio": max(speed_ratios) if speed_ratios else None,
        "worst_l2_spacing_error_ratio": max(l2_ratios) if l2_ratios else None,
    }


def trace_string_stability(trace, window: tuple[float, float] | None = None) -> dict:
    """:func:`string_stability` of a loaded simulator trace (:class:`plant_sim.trace.Trace`)."""
    return string_stability(trace.t, trace.v, trace.gap, trace.robots, window)


def _fmt(values) -> str:
    return " / ".join("-" if x is None else f"{x:.3f}" for x in values)


def summary_line(figures: dict | None) -> str | None:
    """One line for the demo's text summary (None when the run has no figures)."""
    if not figures or not figures.get("followers") or not figures.get("window_s"):
        return None
    lo, hi = figures["window_s"]
    if not figures.get("excited"):
        return f"  string stability {lo:g}-{hi:g} s: leader not excited (speed std < {MIN_EXCITATION_MPS:g} m/s)"
    fol = figures["followers"]
    return (f"  string stability {lo:g}-{hi:g} s: speed-oscillation ratios {_fmt(f['speed_oscillation_ratio'] for f in fol)}"
            f", L2 spacing-error ratios {_fmt(f['l2_spacing_error_ratio'] for f in fol[1:])}")


def annotate(ax, figures: dict | None) -> None:
    """Write the figures into a report panel (the speed panel), upper left, in its headroom band."""
    line = summary_line(figures)
    if line is None:
        return
    text = line.strip().replace(": speed", ":\nspeed").replace(", L2", "\nL2")
    ax.text(0.01, 0.98, text, transform=ax.transAxes, fontsize=7, va="top", ha="left",
            bbox={"facecolor": "white", "alpha": 0.7, "edgecolor": "none"})
