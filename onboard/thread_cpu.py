"""Per-thread CPU time as the OS counts it, and thread names the OS shows.

Why the OS and not the robot's own timers: a thread's own clock sees only
what it measures, and the budget question is what the whole process takes
from its cores (the control loop, the serial link, the client's event loop,
the obfuscator refills, the interpreter's own threads). Linux keeps
``utime + stime`` for every thread in ``/proc/<pid>/task/<tid>/stat``
(fields 14 and 15, in clock ticks), readable by the process itself and by
its parent, and the thread's name in ``comm`` (15 characters), which is
what ``top -H`` and this reader show. Python's thread names do not reach
``comm`` on Python 3.11, so :func:`name_threads` writes them there.
"""

from __future__ import annotations

import os
import threading
from dataclasses import dataclass
from pathlib import Path

__all__ = ["ThreadTime", "thread_times", "name_threads", "os_name", "thread_kind", "budget"]

_TICK_S = 1.0 / os.sysconf("SC_CLK_TCK")
#: Python thread-name prefixes -> the short names the budget reports.
_NAMES = (("MainThread", "loop"), ("core2-link", "serial"), ("pmpc-client", "client"),
          ("pmpc-refill-", "refill-"), ("cpu-quota", "cpu-quota"))
#: OS-name prefixes of the threads that do big-number work only (GMP): the obfuscator
#: refills and the CRT decryption's second half. Every other thread runs Python.
CRYPTO_THREADS = ("refill-", "pmpc-crt")


@dataclass(frozen=True)
class ThreadTime:
    tid: int
    name: str
    cpu_s: float


def _parse_stat(text: str) -> tuple[str, float]:
    """(comm, utime + stime in seconds) from one ``stat`` line; comm may hold spaces and ')'."""
    head, _, rest = text.rpartition(")")
    fields = rest.split()
    # rest starts at field 3 (state): utime, stime are fields 14, 15 -> indices 11, 12
    return head.partition("(")[2], (int(fields[11]) + int(fields[12])) * _TICK_S


def thread_times(pid: int | str = "self") -> dict[int, ThreadTime]:
    """Every live thread of ``pid``: tid -> (name, CPU seconds so far). Threads that exit
    between the listing and the read are skipped."""
    out = {}
    task = Path(f"/proc/{pid}/task")
    for entry in task.iterdir():
        try:
            name, cpu = _parse_stat((entry / "stat").read_text())
        except (OSError, IndexError, ValueError):
            continue
        out[int(entry.name)] = ThreadTime(int(entry.name), name, cpu)
    return out


def os_name(python_name: str) -> str:
    """The short OS name of a Python thread: ``loop``, ``serial``, ``refill-0``, ... (15 chars)."""
    for prefix, short in _NAMES:
        if python_name.startswith(prefix):
            return (short + python_name[len(prefix):] if short.endswith("-") else short)[:15]
    return python_name[:15]


def name_threads(only: set[int] | None = None) -> None:
    """Give the live Python threads of this process (those in ``only``, default all) their
    short names in ``/proc`` comm."""
    for t in threading.enumerate():
        tid = t.native_id
        if tid is None or (only is not None and tid not in only):
            continue
        try:
            Path(f"/proc/self/task/{tid}/comm").write_text(os_name(t.name))
        except OSError:
            pass


def thread_kind(name: str) -> str:
    """``crypto`` for a thread that only does big-number work, else ``python``: which
    of the profile's two slowdowns its CPU time is scaled by."""
    return "crypto" if name.startswith(CRYPTO_THREADS) else "python"


def budget(before: dict[int, ThreadTime], after: dict[int, ThreadTime], wall_s: float, crypto_factor: float,
           python_factor: float, bignum_s: dict[str, float] | None = None) -> dict:
    """Board cores per thread name between two samples: board CPU seconds / wall seconds.

    Why scaled per kind of work: the board is ``crypto_factor`` times slower
    than this host at big-number arithmetic and ``python_factor`` times at
    interpreting Python, so ``c`` host CPU seconds take ``factor * c`` seconds
    of a board core, whatever the quota made the wall clock do. A crypto
    thread (:func:`thread_kind`) is scaled by the crypto factor; a Python
    thread by the Python factor, except the seconds of big-number work it
    counted itself (``bignum_s``, by thread name: the client's encryptions,
    tracking and any exponentiation), which are scaled by the crypto factor.
    Threads with the same name (none today) are summed; a thread born after
    ``before`` counts from zero.
    """
    per: dict[str, float] = {}
    for tid, t in after.items():
        used = t.cpu_s - (before[tid].cpu_s if tid in before else 0.0)
        per[t.name] = per.get(t.name, 0.0) + used
    wall = max(wall_s, 1e-9)
    board_s, factors = {}, {}
    for name, cpu in sorted(per.items()):
        if thread_kind(name) == "crypto":
            board_s[name], kind = cpu * crypto_factor, "crypto"
        else:
            bn = min(cpu, max(0.0, (bignum_s or {}).get(name, 0.0)))
            board_s[name] = (cpu - bn) * python_factor + bn * crypto_factor
            kind = "mixed" if bn > 0 else "python"
        factors[name] = {"kind": kind, "factor": round(board_s[name] / cpu, 3) if cpu > 0 else
                         (crypto_factor if kind == "crypto" else python_factor), "host_cpu_s": round(cpu, 3)}
    threads = {k: round(v / wall, 4) for k, v in board_s.items()}
    busiest = max(threads.items(), key=lambda kv: kv[1], default=("-", 0.0))
    return {"board_cores": round(sum(board_s.values()) / wall, 4), "threads": threads,
            "busiest_thread": busiest[0], "busiest_board_cores": busiest[1], "host_cpu_s": round(sum(per.values()), 3),
            "wall_s": round(wall_s, 3), "crypto_factor": crypto_factor, "python_factor": python_factor,
            "thread_factors": factors, "bignum_s": {k: round(v, 4) for k, v in (bignum_s or {}).items()}}
