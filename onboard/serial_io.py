"""The byte pipe under the CORE2 link: one pyserial port, opened by path or URL.

Kept apart from :mod:`onboard.core2_link` so the link's logic never touches
pyserial directly and the few facts about ports live in one place:

- ``serial.serial_for_url`` opens a device path (``/dev/ttyS1``, a pty) or a
  pyserial URL (``loop://``, ``rfc2217://...``, ``spy://...``) alike.
- A port that went away raises ``SerialException`` (a pty whose master closed
  "reports readiness to read but returned no data"), ``OSError`` (EIO) or,
  when the path is gone, ``SerialException`` on open. :data:`PORT_ERRORS` is
  that set; anything else is a bug, not a port fault.
- ``read`` with a timeout returns as soon as one byte arrived; ``cancel_read``
  (posix: a byte on an internal pipe, ``loop://``: a sentinel) makes a blocked
  read return at once. A cancel issued before the read starts is not lost:
  the next read returns immediately. That is how a caller's command wakes the
  I/O thread without the caller ever touching the port.
- ``flush`` drains the output (``tcdrain``); on a pty it returns at once.
"""

from __future__ import annotations

import errno
import threading

import serial

__all__ = ["PORT_ERRORS", "SerialPort", "hung_up"]

#: What a missing, closed or failing port raises (ValueError: a bad URL or baud).
PORT_ERRORS: tuple[type[BaseException], ...] = (serial.SerialException, OSError, ValueError)


def hung_up(exc: BaseException) -> bool:
    """Whether a read error means the other end closed the port (EOF or hang-up), not a fault of ours.

    pyserial reports a readable descriptor that returns no bytes (a pty whose
    master closed, a USB adapter unplugged) as "readiness to read but returned
    no data"; Linux reports a pty whose master closed as EIO. Either is what
    a board or simulator that stopped looks like from here; pyserial wraps
    the EIO of a read or write in a ``SerialException`` raised from it.
    """
    seen: BaseException | None = exc
    for _ in range(4):  # the error, and what it was raised from
        if seen is None:
            return False
        if isinstance(seen, serial.SerialException) and "returned no data" in str(seen):
            return True
        if isinstance(seen, OSError) and seen.errno == errno.EIO:
            return True
        seen = seen.__cause__ or seen.__context__
    return False


class SerialPort:
    """An open port with a thread-safe ``wake`` for the one thread that reads it.

    Only the I/O thread calls ``read_available``, ``write``, ``flush`` and
    ``close``; any thread may call ``wake``. The lock only orders ``wake``
    against ``close`` (so a wake never writes to a recycled descriptor); it
    is never held during a read or a write.
    """

    def __init__(self, url: str, baud: int, read_timeout_s: float, write_timeout_s: float) -> None:
        self.url = url
        self._ser = serial.serial_for_url(url, baudrate=baud, timeout=read_timeout_s,
                                          write_timeout=write_timeout_s)
        self._lock = threading.Lock()
        self._closed = False

    def read_available(self) -> bytes:
        """Wait up to the read timeout for a first byte, then take what is buffered."""
        data = self._ser.read(1)
        if data:
            waiting = self._ser.in_waiting
            if waiting:
                data += self._ser.read(waiting)
        return data

    def write(self, data: bytes) -> None:
        """Write all of ``data`` (bounded by the write timeout)."""
        if data:
            self._ser.write(data)

    def flush(self) -> None:
        """Wait until written bytes have left (a no-op wait on a pty)."""
        self._ser.flush()

    def wake(self) -> None:
        """Make a blocked ``read_available`` return now (any thread; never raises)."""
        with self._lock:
            if self._closed:
                return
            try:
                self._ser.cancel_read()
            except PORT_ERRORS + (AttributeError, NotImplementedError):
                pass  # a port type without cancel: the read timeout bounds the delay

    def close(self) -> None:
        """Close the port; errors on close are irrelevant (it is going away anyway)."""
        with self._lock:
            if self._closed:
                return
            self._closed = True
            try:
                self._ser.close()
            except PORT_ERRORS:
                pass
