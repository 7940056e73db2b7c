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
- applied factor ``F = max(F_c, F_py)``, never below 1.

One quota slows a thread's GMP and Python work alike, and a thread mixes
both (the loop thread decrypts and runs the projection; the refill
threads are all GMP; the serial thread is all Python). The larger factor
is applied to all of it: the emulated board is then never faster than the
estimate in any part, and the crypto, most of the robot's CPU, is exact;
the Python parts are slowed by ``F / F_py`` (~2x) more than estimated.
The alternative, a quota at ``F_py`` plus a sleep for the crypto's
difference, would need every GMP call timed and would make the budget's
conversion to board cores depend on a split /proc cannot see.

The best run is taken because the factor is about the host's speed, not
its load; on a host so loaded that none of the 25 runs has a core to itself
the host looks slower than it is and the factor comes out low (the emulated
board too fast): the line and the reports give the host time measured, so
such a run shows.

Methods: ``cgroup`` (per-thread quotas, :mod:`onboard.cpu_quota`; needs
root and the cgroup v1 cpu controller; a quota is enforced per 10 ms
period, so a burst shorter than the quota, such as one half decryption
after an idle spell, would run at host speed: the client therefore also
holds each critical-path crypto step to ``F`` times its CPU time by
sleeping the difference, :attr:`Emulation.latency_floor`), else ``sleep`` (the crypto alone
stretched by sleeping ``F - 1`` times its CPU time: the Python work runs
at host speed and the host is not capped; said in one line), or ``none``
(factor 1).
"""

from __future__ import annotations

import random
import time
from dataclasses import asdict, dataclass

import gmpy2

from hw_config.cpu import REFERENCE_HALF_MS, CpuProfile

__all__ = ["Emulation", "host_half_decrypt_ms", "derive", "start_emulation"]

_SEED = 20  # a fixed modulus and exponent: every host times the same operation


def host_half_decrypt_ms(reps: int = 25) -> float:
    """This host's 2048-bit half decryption (``c^(p-1) mod p^2`` shape), best of ``reps``, in ms."""
    rnd = random.Random(_SEED)
    mod = gmpy2.mpz(rnd.getrandbits(2048) | (1 << 2047) | 1)
    exp = gmpy2.mpz(rnd.getrandbits(1024) | (1 << 1023))
    base = gmpy2.mpz(rnd.getrandbits(2047))
    best = float("inf")
    for _ in range(reps):
        t0 = time.perf_counter()
        gmpy2.powmod(base, exp, mod)
        best = min(best, time.perf_counter() - t0)
    return 1e3 * best


@dataclass(frozen=True)
class Emulation:
    """What a robot process applies: the profile, the calibration and the method."""

    profile: str
    host_half_ms: float
    board_half_ms: float
    crypto_factor: float
    python_factor: float
    factor: float
    method: str              # cgroup | sleep | none
    reason: str = ""         # why not cgroup, when it is not
    period_us: int = 0
    quota_us: int = 0

    @property
    def sleep_factor(self) -> float:
        """The crypto stretch the client applies by sleeping (1: none, the quota does it)."""
        return self.factor if self.method == "sleep" else 1.0

    @property
    def latency_floor(self) -> float:
        """Under quotas: the factor a critical-path crypto step is held to at least (1: none)."""
        return self.factor if self.method == "cgroup" else 1.0

    def line(self) -> str:
        """One line for the log and the demo's output."""
        head = (f"robot CPU {self.profile}: host half decryption {self.host_half_ms:.2f} ms, board "
                f"{self.board_half_ms:.1f} ms, factor {self.factor:.2f} (crypto {self.crypto_factor:.2f}, "
                f"Python {self.python_factor:.2f}), method {self.method}")
        if self.method == "cgroup":
            return head + f" (quota {self.quota_us}/{self.period_us} us per thread)"
        return head + (f": {self.reason}" if self.reason else "")

    def as_dict(self) -> dict:
        return asdict(self)


def derive(profile: CpuProfile, host_ms: float) -> tuple[float, float, float]:
    """(crypto, Python, applied) factors for ``profile`` on a host whose half decryption takes ``host_ms``."""
    if not profile.emulated:
        return 1.0, 1.0, 1.0
    f_c = max(1.0, profile.half_decrypt_ms / host_ms)
    f_py = max(1.0, profile.python_slowdown * REFERENCE_HALF_MS / host_ms)
    return f_c, f_py, max(f_c, f_py)


def start_emulation(profile: CpuProfile, expert_factor: float = 1.0, prefer_cgroup: bool = True):
    """Calibrate, choose the method and (cgroup) place this process's threads.

    Returns ``(Emulation, ThreadQuotas | None)``; the caller closes the
    quotas at exit. ``expert_factor`` > 1 (``--robot-cpu-factor``) is the
    host-relative stretch of old: crypto only, by sleeping, no calibration.
    """
    from onboard.cpu_quota import ThreadQuotas, quota_unavailable

    if expert_factor > 1.0:
        return Emulation("factor", 0.0, 0.0, expert_factor, 1.0, expert_factor, "sleep",
                         "--robot-cpu-factor stretches the crypto only"), None
    host_ms = host_half_decrypt_ms()
    f_c, f_py, f = derive(profile, host_ms)
    board = profile.half_decrypt_ms if profile.emulated else host_ms
    if f <= 1.0:
        return Emulation(profile.name, host_ms, board, f_c, f_py, 1.0, "none"), None
    why = quota_unavailable() if prefer_cgroup else "cgroups not asked for"
    if why is None:
        try:
            quotas = ThreadQuotas(f)
        except OSError as exc:
            why = f"cgroup placement failed: {exc}"
        else:
            return Emulation(profile.name, host_ms, board, f_c, f_py, f, "cgroup", "",
                             quotas.period_us, quotas.quota_us), quotas
    return Emulation(profile.name, host_ms, board, f_c, f_py, f, "sleep",
                     f"{why}; falling back to stretching the crypto by sleeping (Python work at host speed, "
                     f"host not capped)"), None
