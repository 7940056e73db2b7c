"""Emulating the robot's own computer on a faster host: calibration, factor, method.

The profile (:mod:`hw_config.cpu`) says how long the board takes for a
2048-bit half decryption and how much slower its CPython is than a
reference 2.0 GHz x86 core. At start the robot measures the same
operation on its host (:func:`host_half_decrypt_ms`: a 1024-bit exponent
modulo a fixed 2048-bit odd modulus, the best of 25 runs, ~40 ms in
all on an idle host), so the factor it applies is absolute:

- crypto factor ``F_c = board_half_ms / host_half_ms``;
- Python factor ``F_py = python_slowdown * REFERENCE_HALF_MS / host_half_ms``
  (the host's speed against the reference core, taken from the same
  measurement);
- each thread gets its kind's factor (:func:`onboard.thread_cpu.thread_kind`):
  the refill threads, which only do big-number work, ``F_c``; the Python
  threads (control loop, serial link, the client's event loop) ``F_py``.

Why per kind of work and not one factor for all: the board's GMP is about
6x slower than the reference core and its CPython about 3x, so one factor
would run the robot's Python ``F_c / F_py`` (~2x) slower than the profile
says, and count it that much too. The client thread mixes both: it runs
under the Python quota, and its big-number steps (encryption, validation,
decryption by tracking, any exponentiation) count their own thread CPU
(:attr:`onboard.rounds.RobotRounds.bignum_s`) and are held to ``F_c``
times it by sleeping the difference (:attr:`Emulation.latency_floor`); the
budget scales those seconds by ``F_c`` and the rest of the thread's by
``F_py`` (:func:`onboard.thread_cpu.budget`).

The best run (of at least 25, over at least a second: :data:`CALIBRATION_S`)
is taken because the factor is about the host's speed, not its load; on a
host so loaded that none of the runs has a core to itself
the host looks slower than it is and the factor comes out low (the emulated
board too fast): the line and the reports give the host time measured, so
such a run shows.

Methods: ``cgroup`` (per-thread quotas, :mod:`onboard.cpu_quota`; needs
root and the cgroup v1 cpu controller; a quota is enforced per 10 ms
period, so a burst shorter than the quota, such as one half decryption
after an idle spell, would run at host speed: the client therefore also
holds each critical-path big-number step to ``F_c`` times its CPU time by
sleeping the difference, :attr:`Emulation.latency_floor`), else ``sleep`` (the crypto alone
stretched by sleeping ``F_c - 1`` times its CPU time: the Python work runs
at host speed and the host is not capped; said in one line), or ``none``
(factor 1).
"""

from __future__ import annotations

import random
import time
from dataclasses import asdict, dataclass, field

import gmpy2

from hw_config.cpu import REFERENCE_HALF_MS, CpuProfile
from onboard.thread_cpu import thread_kind

__all__ = ["Emulation", "host_half_decrypt_ms", "derive", "start_emulation", "CALIBRATION_S"]

_SEED = 20  # a fixed modulus and exponent: every host times the same operation


#: How long a calibration runs at least. Virtual hosts have slow spells of 1-2 s (a
#: 2048-bit half decryption here: 1.47 ms, then 2.5-2.7 ms for a second or two, idle),
#: and the best of a burst of runs inside one of them takes the host for 1.8x slower
#: than it is (the emulated board then too fast); the best over a longer window finds
#: the host's own speed.
CALIBRATION_S = 1.0


def host_half_decrypt_ms(reps: int = 25, min_s: float = CALIBRATION_S) -> float:
    """This host's 2048-bit half decryption (``c^(p-1) mod p^2`` shape), in ms: the best of
    at least ``reps`` runs over at least ``min_s`` seconds."""
    rnd = random.Random(_SEED)
    mod = gmpy2.mpz(rnd.getrandbits(2048) | (1 << 2047) | 1)
    exp = gmpy2.mpz(rnd.getrandbits(1024) | (1 << 1023))
    base = gmpy2.mpz(rnd.getrandbits(2047))
    best, n, end = float("inf"), 0, time.perf_counter() + min_s
    while n < reps or time.perf_counter() < end:
        t0 = time.perf_counter()
        gmpy2.powmod(base, exp, mod)
        best = min(best, time.perf_counter() - t0)
        n += 1
    return 1e3 * best


@dataclass(frozen=True)
class Emulation:
    """What a robot process applies: the profile, the calibration and the method."""

    profile: str
    host_half_ms: float
    board_half_ms: float
    crypto_factor: float
    python_factor: float
    factor: float            # the larger of the two (the slowest kind of work)
    method: str              # cgroup | sleep | none
    reason: str = ""         # why not cgroup, when it is not
    #: OS thread name -> {"factor", "period_us", "quota_us"} of each thread placed (cgroup).
    quotas: dict = field(default_factory=dict)
    #: where the host's half-decryption time came from: this process, or the demo/bench (given)
    calibration: str = "own"

    @property
    def sleep_factor(self) -> float:
        """The crypto stretch the client applies by sleeping (1: none, the quota does it)."""
        return self.crypto_factor if self.method == "sleep" else 1.0

    @property
    def latency_floor(self) -> float:
        """Under quotas: the factor a critical-path big-number step is held to (1: none)."""
        return self.crypto_factor if self.method == "cgroup" else 1.0

    @property
    def python_floor(self) -> float:
        """Under quotas: the factor the Python part of a critical-path step is held to (1: none)."""
        return self.python_factor if self.method == "cgroup" else 1.0

    def thread_factor(self, name: str) -> float:
        """The factor a thread with OS name ``name`` is slowed by (its kind's)."""
        if self.method == "none":
            return 1.0
        return self.crypto_factor if thread_kind(name) == "crypto" else self.python_factor

    def line(self) -> str:
        """One line for the log and the demo's output."""
        head = (f"robot CPU {self.profile}: host half decryption {self.host_half_ms:.2f} ms ({self.calibration}), "
                f"board {self.board_half_ms:.1f} ms, factors crypto x{self.crypto_factor:.2f} (refill threads, "
                f"big-number steps), Python x{self.python_factor:.2f} (other threads), method {self.method}")
        if self.method == "cgroup":
            return head + " (a CPU quota per thread, by its kind)"
        return head + (f": {self.reason}" if self.reason else "")

    def as_dict(self) -> dict:
        return asdict(self)


def derive(profile: CpuProfile, host_ms: float) -> tuple[float, float, float]:
    """(crypto, Python, largest) factors for ``profile`` on a host whose half decryption takes ``host_ms``."""
    if not profile.emulated:
        return 1.0, 1.0, 1.0
    f_c = max(1.0, profile.half_decrypt_ms / host_ms)
    f_py = max(1.0, profile.python_slowdown * REFERENCE_HALF_MS / host_ms)
    return f_c, f_py, max(f_c, f_py)


def start_emulation(profile: CpuProfile, expert_factor: float = 1.0, prefer_cgroup: bool = True,
                    host_ms: float | None = None):
    """Calibrate (unless ``host_ms`` is given), choose the method and (cgroup) place this process's threads.

    Returns ``(Emulation, ThreadQuotas | None)``; the caller closes the
    quotas at exit. ``expert_factor`` > 1 (``--robot-cpu-factor``) is the
    host-relative stretch of old: crypto only, by sleeping, no calibration.
    ``host_ms``: the host's half-decryption time measured once by the demo
    or the bench before it starts its robots, so robots that start together
    on few cores do not each time a different share of them.
    """
    from onboard.cpu_quota import ThreadQuotas, quota_unavailable

    if expert_factor > 1.0:
        return Emulation("factor", 0.0, 0.0, expert_factor, 1.0, expert_factor, "sleep",
                         "--robot-cpu-factor stretches the crypto only"), None
    given = host_ms is not None
    host_ms = float(host_ms) if given else host_half_decrypt_ms()
    f_c, f_py, f = derive(profile, host_ms)
    board = profile.half_decrypt_ms if profile.emulated else host_ms
    how = "given" if given else "own"
    if f <= 1.0:
        return Emulation(profile.name, host_ms, board, f_c, f_py, 1.0, "none", calibration=how), None
    why = quota_unavailable() if prefer_cgroup else "cgroups not asked for"
    emu = Emulation(profile.name, host_ms, board, f_c, f_py, f, "cgroup", calibration=how)
    if why is None:
        try:
            quotas = ThreadQuotas(emu.thread_factor)
        except OSError as exc:
            why = f"cgroup placement failed: {exc}"
        else:
            return emu, quotas
    return Emulation(profile.name, host_ms, board, f_c, f_py, f, "sleep",
                     f"{why}; falling back to stretching the crypto by sleeping (Python work at host speed, "
                     f"host not capped)", calibration=how), None
