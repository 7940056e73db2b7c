"""A process a demo or a bench starts ends with it, however the parent dies.

``pmpc demo`` and ``pmpc bench`` run the simulator, the coordinators and the
robots as processes of their own. A parent killed outright (SIGKILL, the OOM
killer) runs no clean-up of its own, and its robots would go on driving an
empty world and holding their CPU-quota groups. Linux's ``PR_SET_PDEATHSIG``
makes the kernel send the child SIGTERM when the thread that started it
ends; the child's own SIGTERM handling then shuts it down cleanly. The
parent starts its children from its main thread, which ends only with it.
"""

from __future__ import annotations

import os
import signal
import sys

__all__ = ["ENV_VAR", "end_with_parent", "apply_from_env"]

#: Set by :class:`pmpc_app.demo.processes.ProcessSet` to its own pid for each ``pmpc`` child.
ENV_VAR = "PMPC_END_WITH_PARENT"
PR_SET_PDEATHSIG = 1


def end_with_parent(parent: int) -> None:
    """Ask for SIGTERM when ``parent`` dies; end at once if it already has (no signal would come)."""
    if sys.platform.startswith("linux"):
        import ctypes

        libc = ctypes.CDLL(None, use_errno=True)
        libc.prctl(PR_SET_PDEATHSIG, signal.SIGTERM, 0, 0, 0)
    if os.getppid() != parent:
        os._exit(1)


def apply_from_env() -> None:
    """In a ``pmpc`` process a demo or a bench started: end with that parent.

    The variable is removed first, so this process's own children (a
    coordinator's part workers) do not take the wrong parent for theirs.
    """
    value = os.environ.pop(ENV_VAR, None)
    if value is None or not value.isdigit():
        return
    end_with_parent(int(value))
