"""Simulation trace: JSON lines that ``pmpc report`` plots, and their loader.

Format (``pmpc-sim-trace`` version 1), one JSON object per line, each with a
``kind``; times ``t`` are simulated seconds; units SI; robot order is the
header's ``robots`` (leader first):

- ``header`` (first line): ``format``, ``version``, ``robots``, ``fleet``,
  ``scenario``, ``seed``, ``clock`` ("lockstep"|"realtime"), ``period_s``
  (lockstep control period), ``sample_s``, ``body_length_m``.
- ``sample`` (every ``sample_s``): ``x`` (centre positions), ``v`` (true
  speeds), ``gap`` (true bumper-to-bumper gaps, len V-1: robot i-1's rear to
  robot i's front), ``wheel`` (mean wheel surface speed), ``target`` (the
  linear.x set-point each drive is following after the cap; 0 after a
  watchdog stop).
- ``range``: one robot's four readings at one sensor cycle, ``robot``,
  ``fl``, ``fr``, ``rl``, ``rr`` (firmware values: -1 failed, no_target_m
  when nothing in range).
- ``cmd``: a cmd_vel the board received, ``robot``, ``linear_x``,
  ``angular_z``, ``source`` ("host" or "script").
- ``collision``: ``a``, ``b`` (robot names or "wall"), ``rel_speed_mps``.
- ``event``: ``robot`` (or null), ``what`` (connected, disconnected,
  watchdog, stall, ...), optional ``detail``.
- ``end`` (last line, absent if the run was killed): ``wall_s``,
  ``ratio`` (simulated / wall time), ``collisions``, ``stalls``.

Everything but the ``end`` line is a function of the seed and the commands,
so two lockstep runs with the same inputs give identical lines.
"""

from __future__ import annotations

import json
from dataclasses import dataclass, field
from pathlib import Path
from typing import IO, Any, Sequence

import numpy as np

__all__ = ["TRACE_FORMAT", "TRACE_VERSION", "TraceWriter", "Trace", "load_trace"]

TRACE_FORMAT = "pmpc-sim-trace"
TRACE_VERSION = 1


class TraceWriter:
    """Appends trace records to an open text stream (the caller owns the file)."""

    def __init__(self, stream: IO[str]):
        self._out = stream

    def write(self, kind: str, **fields: Any) -> None:
        """One record; floats are written with full precision (repr)."""
        fields["kind"] = kind
        self._out.write(json.dumps(fields, separators=(",", ":")) + "\n")

    def header(self, **fields: Any) -> None:
        self.write("header", format=TRACE_FORMAT, version=TRACE_VERSION, **fields)

    def close(self) -> None:
        self._out.flush()


@dataclass
class Trace:
    """A loaded trace: arrays for the samples, lists of dicts for the rest."""

    header: dict[str, Any]
    t: np.ndarray
    x: np.ndarray
    v: np.ndarray
    gap: np.ndarray
    wheel: np.ndarray
    target: np.ndarray
    ranges: list[dict[str, Any]] = field(default_factory=list)
    commands: list[dict[str, Any]] = field(default_factory=list)
    collisions: list[dict[str, Any]] = field(default_factory=list)
    events: list[dict[str, Any]] = field(default_factory=list)
    end: dict[str, Any] | None = None

    @property
    def robots(self) -> list[str]:
        return list(self.header.get("robots", []))


def _stack(rows: Sequence[Sequence[float]], width: int) -> np.ndarray:
    if not rows:
        return np.zeros((0, width))
    return np.asarray(rows, dtype=float)


def load_trace(path: str | Path) -> Trace:
    """Read a trace file; raises ValueError on a file that is not a version-1 trace."""
    lines = Path(path).read_text(encoding="utf-8").splitlines()
    if not lines:
        raise ValueError(f"{path}: empty trace")
    try:
        records = [json.loads(line) for line in lines if line.strip()]
    except json.JSONDecodeError as exc:
        raise ValueError(f"{path}: not JSON lines ({exc.msg}, line {exc.lineno})") from None
    head = records[0]
    if not isinstance(head, dict) or head.get("format") != TRACE_FORMAT or head.get("version") != TRACE_VERSION:
        raise ValueError(f"{path}: not a {TRACE_FORMAT} v{TRACE_VERSION} file")
    v_count = len(head.get("robots", []))
    buckets: dict[str, list[dict[str, Any]]] = {}
    for rec in records[1:]:
        buckets.setdefault(rec.get("kind", "?"), []).append(rec)
    samples = buckets.get("sample", [])
    ends = buckets.get("end", [])
    return Trace(
        header=head,
        t=np.asarray([s["t"] for s in samples], dtype=float),
        x=_stack([s["x"] for s in samples], v_count),
        v=_stack([s["v"] for s in samples], v_count),
        gap=_stack([s["gap"] for s in samples], max(0, v_count - 1)),
        wheel=_stack([s["wheel"] for s in samples], v_count),
        target=_stack([s["target"] for s in samples], v_count),
        ranges=buckets.get("range", []),
        commands=buckets.get("cmd", []),
        collisions=buckets.get("collision", []),
        events=buckets.get("event", []),
        end=ends[-1] if ends else None,
    )
