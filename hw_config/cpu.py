"""Robot CPU profiles: how fast a robot's own computer is, in absolute terms.

A profile names the board's 2048-bit half-decryption time (one CRT half of
a Paillier decryption: a 1024-bit exponent modulo a 2048-bit ``p^2``, the
robot's most frequent big-number operation) and its CPython slowdown
against a reference 2.0 GHz x86 server core. At start the onboard process
measures the same operation on its host and derives how much slower the
board is than *this* host (:mod:`onboard.cpu_emulation`), so a profile
describes the same board on every machine.

The Tinker Board figures are estimates (``docs/robot-cpu.md``): GMP's
per-limb cycle counts for Cortex-A15/A17 and sbc-bench single-core scores
give ~6x a 2.0 GHz x86 core for modular exponentiation (4.5-10x), so
~14 ms for a half decryption that takes ~2.3 ms on such a core (10-23 ms),
and ~3x for CPython (2-4x).

Text form (``pmpc onboard/demo --robot-cpu``): a profile name, optionally
with overrides, ``tinker-board:half_ms=28,python=4``. In a robot file::

    cpu:
      profile: tinker-board
      half_decrypt_ms: 28      # optional override (a slower board)
      python_slowdown: 3       # optional override

Every check is here, in the one validator; a mistake names the option or
file, the key and the reason.
"""

from __future__ import annotations

from dataclasses import dataclass, replace
from typing import Any

from hw_config._check import Checker
from hw_config.issues import ConfigError, ConfigIssue

__all__ = ["CpuProfile", "CPU_PROFILES", "REFERENCE_HALF_MS", "parse_cpu_spec", "cpu_from_mapping"]

#: A 2048-bit half decryption on the reference 2.0 GHz x86 server core (gmpy2/GMP).
REFERENCE_HALF_MS = 2.3


@dataclass(frozen=True)
class CpuProfile:
    """An emulated robot computer. ``half_decrypt_ms`` 0 means "the host itself" (no emulation)."""

    name: str
    half_decrypt_ms: float
    python_slowdown: float

    @property
    def emulated(self) -> bool:
        return self.half_decrypt_ms > 0.0

    def spec(self) -> str:
        """The text form that gives this profile back (for child processes and reports)."""
        if not self.emulated:
            return self.name
        return f"{self.name}:half_ms={self.half_decrypt_ms:g},python={self.python_slowdown:g}"


CPU_PROFILES: dict[str, CpuProfile] = {
    "tinker-board": CpuProfile("tinker-board", 14.0, 3.0),
    "host": CpuProfile("host", 0.0, 1.0),
}
_BOUNDS = {"half_decrypt_ms": {"gt": 0, "le": 10000}, "python_slowdown": {"ge": 1, "le": 1000}}
_SPEC_KEYS = {"half_ms": "half_decrypt_ms", "python": "python_slowdown"}


def _profile(c: Checker, name: Any, path: str) -> CpuProfile | None:
    if name not in CPU_PROFILES:
        c.issue(path, f"unknown CPU profile {name!r} (one of {', '.join(CPU_PROFILES)})")
        return None
    return CPU_PROFILES[name]


def _override(c: Checker, base: CpuProfile, given: dict[str, Any], path: str) -> CpuProfile | None:
    vals = {k: c.number(given, path, k, **_BOUNDS[k]) for k in _BOUNDS if k in given}
    if any(v is None for v in vals.values()):
        return None
    if vals and not base.emulated:
        c.issue(path, f"profile {base.name!r} is the host itself: it takes no overrides")
        return None
    return replace(base, **vals)


def cpu_from_mapping(c: Checker, value: Any, path: str = "cpu") -> CpuProfile | None:
    """The ``cpu:`` entry of a robot file (issues recorded on ``c``)."""
    m = c.mapping(value, path, ["profile"], list(_BOUNDS))
    if m is None or "profile" not in m:
        return None
    base = _profile(c, m["profile"], f"{path}.profile")
    return None if base is None else _override(c, base, m, path)


def parse_cpu_spec(text: str, origin: str = "--robot-cpu") -> CpuProfile:
    """``tinker-board``, ``tinker-board:half_ms=28,python=4`` or ``host``; ConfigError naming ``origin``."""
    c = Checker(origin)
    name, _, rest = text.partition(":")
    given: dict[str, Any] = {}
    for item in filter(None, rest.split(",")):
        key, eq, val = item.partition("=")
        if not eq or key.strip() not in _SPEC_KEYS:
            c.issue(key.strip() or item, f"expected KEY=VALUE with KEY one of {', '.join(_SPEC_KEYS)}, got {item!r}")
            continue
        try:
            given[_SPEC_KEYS[key.strip()]] = float(val)
        except ValueError:
            c.issue(key.strip(), f"expected a number, got {val!r}")
    base = _profile(c, name.strip(), "profile")
    out = None if base is None or c.issues else _override(c, base, given, "profile")
    if out is None or c.issues:
        raise ConfigError(c.issues or [ConfigIssue(origin, "profile", "does not validate")])
    return out
