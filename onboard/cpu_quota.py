"""Per-thread CPU quotas with cgroup v1's ``cpu`` controller: every thread held to 1/F of a core.

Each thread's factor is its kind's (:func:`onboard.thread_cpu.thread_kind`):
a thread that only does big-number work (the obfuscator refills) is held
to the profile's crypto factor, every other thread (the control loop, the
serial link, the client's event loop) to its Python factor; the client's
big-number steps are stretched to the crypto factor on top by sleeping
(:mod:`onboard.cpu_emulation`).

Why per thread and not per process: the board has four cores and the
robot's threads run in parallel on them; a process quota of 4/F would let
one thread run F/4 times too fast while the others idle. One group per
thread, quota ``period / F``, slows each thread to the board's speed and
caps what the robot takes from a host that also runs the coordinator and
the simulator.

Layout: ``<root>/pmpc-robot-<pid>/t<tid>`` with ``cpu.cfs_period_us`` and
``cpu.cfs_quota_us``; the thread's id is written to the group's ``tasks``.
A thread starts in its creator's group, so :class:`ThreadQuotas` rescans
``/proc/self/task`` every ``scan_s`` (0.5 s) and moves new threads (refills
started later, the interpreter's own) into groups of their own.

The period is 10 ms (not the kernel's 100 ms default): CFS enforces a
quota per period, so a burst shorter than the quota runs at full host
speed; at 10 ms a 2.5 ms half decryption at F = 5.5 already spans two
periods and comes out at ~10 ms instead of 2.5. The kernel's smallest
quota is 1 ms, so for F > 10 the period grows to F ms.

Clean-up: :meth:`ThreadQuotas.close` moves the threads back to the group
the process started in and removes the groups (the onboard command calls
it on SIGTERM/SIGINT and at exit, also after an exception). A process
killed outright leaves empty groups behind; :func:`reap_stale` (called at
every start, and by the demo after its robots end) removes the groups of
every ``pmpc-robot-<pid>`` whose process is gone.
"""

from __future__ import annotations

import logging
import os
import threading
from pathlib import Path

from typing import Callable

from onboard.thread_cpu import name_threads, os_name

__all__ = ["CGROUP_CPU_ROOT", "PERIOD_US", "ThreadQuotas", "quota_unavailable", "reap_stale", "quota_for"]

CGROUP_CPU_ROOT = Path("/sys/fs/cgroup/cpu")
PERIOD_US = 10_000
_MIN_QUOTA_US = 1000
_PREFIX = "pmpc-robot-"

log = logging.getLogger("pmpc.onboard.cpu")


def quota_for(factor: float, period_us: int = PERIOD_US) -> tuple[int, int]:
    """(period, quota) in microseconds for a thread ``factor`` times slower than the host."""
    period = max(period_us, int(round(_MIN_QUOTA_US * factor)))
    return period, max(_MIN_QUOTA_US, int(round(period / factor)))


def quota_unavailable(root: Path = CGROUP_CPU_ROOT) -> str | None:
    """Why per-thread quotas cannot be used here, or None if they can."""
    if not (root / "cpu.cfs_quota_us").exists():
        return f"no cgroup v1 cpu controller at {root}"
    if not os.access(root, os.W_OK):
        return f"{root} is not writable (needs root)"
    return None


def _alive(pid: int) -> bool:
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except PermissionError:
        return True
    return True


def _remove_group(top: Path) -> bool:
    """rmdir every thread group under ``top`` and ``top`` itself; False if one is still in use."""
    ok = True
    for sub in top.iterdir():
        if sub.is_dir():
            try:
                sub.rmdir()
            except OSError:
                ok = False
    try:
        top.rmdir()
    except OSError:
        ok = False
    return ok


def reap_stale(root: Path = CGROUP_CPU_ROOT) -> int:
    """Remove the groups of onboard processes that no longer run; how many were removed."""
    n = 0
    try:
        tops = [p for p in root.iterdir() if p.name.startswith(_PREFIX)]
    except OSError:
        return 0
    for top in tops:
        pid = top.name[len(_PREFIX):]
        if pid.isdigit() and not _alive(int(pid)) and _remove_group(top):
            n += 1
    return n


def _own_cgroup(root: Path) -> Path:
    """The cpu-controller group this process runs in (where threads go back to)."""
    for line in Path("/proc/self/cgroup").read_text().splitlines():
        _, controllers, path = line.split(":", 2)
        if "cpu" in controllers.split(","):
            return root / path.lstrip("/")
    return root


def _python_names() -> dict[int, str]:
    """tid -> the OS name of every live Python thread (what its quota is chosen by)."""
    return {t.native_id: os_name(t.name) for t in threading.enumerate() if t.native_id is not None}


class ThreadQuotas:
    """Every thread of this process in its own group at quota ``period / factor``.

    ``factor``: one factor for every thread, or a function of the thread's OS
    name (``loop``, ``refill-0``, ...) giving its own.
    """

    def __init__(self, factor: float | Callable[[str], float], *, root: Path = CGROUP_CPU_ROOT,
                 scan_s: float = 0.5) -> None:
        self.root, self.scan_s = root, scan_s
        self.factor_of: Callable[[str], float] = factor if callable(factor) else (lambda _name: float(factor))
        #: tid -> (OS name, factor, period us, quota us) of every thread placed.
        self.quotas: dict[int, tuple[str, float, int, int]] = {}
        reap_stale(root)
        self.home = _own_cgroup(root)
        self.top = root / f"{_PREFIX}{os.getpid()}"
        self.top.mkdir(exist_ok=True)
        self.placed: set[int] = set()
        self._stop = threading.Event()
        self._lock = threading.Lock()
        self.place_all()
        self._thread = threading.Thread(target=self._scan, name="cpu-quota", daemon=True)
        self._thread.start()

    def place(self, tid: int, name: str = "") -> None:
        """Put thread ``tid`` (OS name ``name``) in a group of its own, at its kind's quota."""
        factor = self.factor_of(name)
        period, quota = quota_for(factor)
        group = self.top / f"t{tid}"
        group.mkdir(exist_ok=True)
        # Lower the quota before a shorter period is set, or the kernel may refuse the pair.
        (group / "cpu.cfs_quota_us").write_text("-1")
        (group / "cpu.cfs_period_us").write_text(str(period))
        (group / "cpu.cfs_quota_us").write_text(str(quota))
        (group / "tasks").write_text(str(tid))
        self.placed.add(tid)
        self.quotas[tid] = (name, factor, period, quota)

    def by_name(self) -> dict[str, dict]:
        """OS name -> the factor and quota its thread was given (for the reports)."""
        return {name: {"factor": round(f, 3), "period_us": per, "quota_us": q}
                for name, f, per, q in sorted(self.quotas.values())}

    def place_all(self) -> None:
        """Place every thread not yet placed; drop groups of threads that ended."""
        with self._lock:
            if self._stop.is_set():
                return
            live = {int(t) for t in os.listdir("/proc/self/task")}
            new = live - self.placed
            if new:
                name_threads(new)
            names = _python_names()
            for tid in sorted(new):
                try:
                    self.place(tid, names.get(tid, ""))
                except OSError as exc:  # the thread ended between listing and placing
                    log.debug("event=quota_place_failed tid=%d reason=%r", tid, exc)
            for tid in sorted(self.placed - live):
                self.placed.discard(tid)
                self.quotas.pop(tid, None)
                try:
                    (self.top / f"t{tid}").rmdir()
                except OSError:
                    pass

    def _scan(self) -> None:
        while not self._stop.wait(self.scan_s):
            self.place_all()

    def close(self) -> None:
        """Threads back to the process's own group; every group of this process removed."""
        with self._lock:
            if self._stop.is_set():
                return
            self._stop.set()
            for tid in os.listdir("/proc/self/task"):
                try:
                    (self.home / "tasks").write_text(tid)
                except OSError:
                    pass
            _remove_group(self.top)
