"""Checks of command-line values shared by several commands (one line, exit 2 on a mistake).

Private to the CLI layer (a leading underscore: not a sub-command). They run
before anything is started, so a typo never becomes a traceback or a stack
that runs forever on a port that is not there.
"""

from __future__ import annotations

from pathlib import Path

from pmpc.errors import UserError

__all__ = ["host_port", "serial_port"]


def host_port(text: str, flag: str = "--coordinator") -> tuple[str, int]:
    """``HOST:PORT`` -> (host, port); UserError naming ``flag`` and the bad value otherwise."""
    host, sep, port = text.rpartition(":")
    if not sep or not host.strip("[]") or not port.isdigit() or not 0 < int(port) < 65536:
        raise UserError(f"{flag} must be HOST:PORT with a port 1-65535, got {text!r}")
    return host.strip("[]"), int(port)


def serial_port(path: str, source: str = "--port") -> str:
    """``path`` if it names a device that exists (or is a pyserial URL such as ``loop://``).

    ``source`` says where the value came from, for the message (``--port`` or
    the robot file's ``serial_device``).
    """
    if "://" in path:
        return path
    if not Path(path).exists():
        raise UserError(f"{source} {path} does not exist (is the CORE2 cable in? on a ROSbot 2.0's "
                        "Tinker Board the board is /dev/ttyS1; with pmpc sim use the printed pty or link)")
    return path
