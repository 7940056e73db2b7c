"""Admission of rounds: start a round only if it will end before the step's deadline.

An iteration budget K alone does not hold a deadline: how long a round takes
depends on the machine, its load, the robots' CPUs and the network (measured
in real time on a 2-core host: K = 8 left 72 % of robot-steps late, K = 4
13.5 %). The coordinator sees every round it runs, so it keeps the recent
durations (the first round of a step apart: the robots' first decryption of a
step costs more) and, before it starts a round, compares a high quantile of
them plus a margin with the time left. A round that would not fit is not
started: the step closes as ``cut`` with the current ``mu`` (the robots apply
it; thesis case 2), instead of ``late`` with the robots already past their own
deadline.

Samples age out after ``max_age_s``: a refused round measures nothing, so
without aging one slow stretch (a 200 ms network delay) left the estimate
high for good, every round of every later step was refused, and the fleet
drove on a frozen ``mu`` (found by the network fault test: the leader's
stop never reached the followers' plans). Once the old samples are gone,
rounds are admitted again and measure the present.

Pure bookkeeping, no clock of its own: the caller passes durations, the
time left and the time now, which keeps it testable without sleeping.
"""

from __future__ import annotations

from collections import deque

__all__ = ["RoundClock"]


class RoundClock:
    """Recent round durations and the admission rule (see the module docstring)."""

    def __init__(self, keep: int = 50, quantile: float = 0.9, margin_s: float = 0.002,
                 min_samples: int = 5, max_age_s: float = 1.0) -> None:
        if not 0.0 < quantile <= 1.0:
            raise ValueError(f"quantile must be in (0, 1], got {quantile}")
        self.quantile = quantile
        self.margin_s = margin_s
        self.min_samples = min_samples
        self.max_age_s = max_age_s
        self._first: deque[tuple[float, float]] = deque(maxlen=keep)   # (when, seconds)
        self._later: deque[tuple[float, float]] = deque(maxlen=keep)
        self.refused = 0

    def record(self, first: bool, seconds: float, now: float) -> None:
        """One finished round: from the start of its computation to the last answer."""
        (self._first if first else self._later).append((float(now), max(0.0, float(seconds))))

    def expected(self, first: bool, now: float) -> float | None:
        """The ``quantile`` of this kind's rounds of the last ``max_age_s`` (None: too few)."""
        seen = self._first if first else self._later
        while seen and now - seen[0][0] > self.max_age_s:
            seen.popleft()
        if len(seen) < self.min_samples:
            return None
        ordered = sorted(d for _, d in seen)
        return ordered[min(len(ordered) - 1, int(self.quantile * len(ordered)))]

    def fits(self, first: bool, remaining_s: float, now: float) -> bool:
        """Whether a round of this kind may start at ``now`` with ``remaining_s`` left.

        Without enough recent history every round is admitted (the deadline
        still bounds the step); a refusal is counted in :attr:`refused`.
        """
        expected = self.expected(first, now)
        if expected is None or expected + self.margin_s <= remaining_s:
            return True
        self.refused += 1
        return False
