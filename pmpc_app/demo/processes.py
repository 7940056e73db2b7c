"""Child processes of a demo run: started in their own process groups, always reaped.

Every part of the system runs as it would in deployment, as its own
process: the simulator, the coordinator and one onboard stack per robot.
:class:`ProcessSet` starts them, notices when one dies, and stops them all
(SIGTERM, then SIGKILL after a grace period) whatever happens, so a demo
never leaves orphans or open ptys behind; a demo killed outright takes its
``pmpc`` children with it (:mod:`pmpc_app.child_lifetime`).
"""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import time
from dataclasses import dataclass, field
from pathlib import Path

from pmpc_app.child_lifetime import ENV_VAR

__all__ = ["Child", "ProcessSet", "pmpc_command"]


def pmpc_command(*args: str) -> list[str]:
    """``pmpc ARGS`` run by this interpreter (works from a checkout or an install)."""
    return [sys.executable, "-m", "pmpc", *args]


@dataclass
class Child:
    name: str
    popen: subprocess.Popen
    log_path: Path

    def alive(self) -> bool:
        return self.popen.poll() is None

    def tail(self, lines: int = 5) -> str:
        try:
            text = self.log_path.read_text(errors="replace").strip().splitlines()
        except OSError:
            return ""
        return "\n".join(text[-lines:])


@dataclass
class ProcessSet:
    """The demo's children; use as a context manager so they are always stopped."""

    log_dir: Path
    children: list[Child] = field(default_factory=list)

    def start(self, name: str, argv: list[str], env: dict | None = None) -> Child:
        log_path = self.log_dir / f"{name}.log"
        fh = open(log_path, "wb")
        # A pmpc child ends with this process even if it is killed outright (SIGKILL runs no
        # clean-up here): pmpc_app.child_lifetime.
        popen = subprocess.Popen(argv, stdout=fh, stderr=subprocess.STDOUT, stdin=subprocess.DEVNULL,
                                 start_new_session=True,
                                 env={**os.environ, **(env or {}), ENV_VAR: str(os.getpid())})
        fh.close()
        child = Child(name, popen, log_path)
        self.children.append(child)
        return child

    def dead(self) -> list[Child]:
        """Children that exited (any code) while they should still run."""
        return [c for c in self.children if not c.alive()]

    def stop(self, names: list[str] | None = None, grace_s: float = 5.0) -> None:
        """SIGTERM the process groups, wait, then SIGKILL what is left."""
        targets = [c for c in self.children if names is None or c.name in names]
        for c in targets:
            if c.alive():
                _signal_group(c.popen, signal.SIGTERM)
        deadline = time.monotonic() + grace_s
        for c in targets:
            try:
                c.popen.wait(timeout=max(0.1, deadline - time.monotonic()))
            except subprocess.TimeoutExpired:
                _signal_group(c.popen, signal.SIGKILL)
                c.popen.wait(timeout=5)
        # a group may still hold grandchildren: make sure they are gone too
        for c in targets:
            _signal_group(c.popen, signal.SIGKILL)

    def __enter__(self) -> "ProcessSet":
        return self

    def __exit__(self, *exc) -> None:
        self.stop()


def _signal_group(popen: subprocess.Popen, sig: int) -> None:
    try:
        os.killpg(popen.pid, sig)
    except (ProcessLookupError, PermissionError):
        pass
