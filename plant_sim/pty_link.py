"""Pseudo-terminals standing in for the CORE2's UART, served by one selector loop.

Facts about Linux ptys this module is built around:

- Bytes written to a pty before its slave is in raw mode are cooked and
  echoed back, so raw mode is set on the slave (``tty.setraw``) right after
  ``os.openpty()``, before anybody else can open it. The settings live with
  the pty pair and survive the slave being closed and reopened.
- We close our own slave descriptor at once: then reading the master raises
  EIO exactly while no peer has the slave open, which is how a host closing
  the port is noticed. A master in that state is always "readable", so a
  closed link leaves the selector and is polled (a read every
  ``poll_closed_s``) until EAGAIN or data shows that a peer opened it again.
- Bytes written to the master while nobody has the slave open are kept and
  handed to the next opener, so nothing is written while closed and pending
  output is dropped on close (a real UART with no listener loses them too).
- A pty ignores the baud rate; ``bytes_per_s`` throttles output (real-time
  mode: baud / 10 for 8N1). With ``baud`` set, the link behaves like a real
  UART at that rate: bytes from a host whose port is set to another speed
  (the slave's termios, read from the master with TCGETS2) are dropped, as a
  receiver at the wrong baud hears only noise (``baud_mismatch_bytes``), and
  so is what the board sends such a host. Output beyond ``max_buffer`` is dropped a whole
  write at a time (frames are never cut).
- One ``selectors`` loop serves every link; no thread per robot or byte.
"""

from __future__ import annotations

import array
import errno
import fcntl
import os
import selectors
import time
import tty
from pathlib import Path
from typing import Callable

__all__ = ["PtyLink", "LinkLoop"]

READ_CHUNK = 4096


def _open_raw_pty() -> tuple[int, str]:
    """A fresh pty in raw mode: the non-blocking master and the slave's path (the host opens it)."""
    master, slave = os.openpty()
    tty.setraw(slave)
    path = os.ttyname(slave)
    os.close(slave)
    os.set_blocking(master, False)
    return master, path


_TCGETS2 = 0x802C542A  # Linux: struct termios2 with c_ispeed / c_ospeed as ints 9 and 10


def pty_speed(master_fd: int) -> int | None:
    """The baud rate the slave side of a pty is set to (None when the platform cannot tell)."""
    buf = array.array("i", [0] * 16)
    try:
        fcntl.ioctl(master_fd, _TCGETS2, buf)
    except OSError:
        return None
    return int(buf[10]) or None


class PtyLink:
    """One robot's pty: master end for the simulator, slave path for the host.

    ``on_data(bytes)``, ``on_open()`` and ``on_close()`` are called from the
    loop. ``link`` is the optional stable symlink to the slave path.
    """

    def __init__(self, name: str, link: str | Path | None = None, bytes_per_s: float | None = None,
                 max_buffer: int = 65536, baud: int | None = None):
        self.name = name
        self.baud = baud
        self.baud_mismatch_bytes = 0
        self.fd, self.path = _open_raw_pty()
        self.is_open = False
        self.bytes_per_s = bytes_per_s
        self.max_buffer = max_buffer
        self.dropped_bytes = 0
        self.bytes_out = 0
        self.bytes_in = 0
        self._out = bytearray()
        self._budget = 0.0
        self._budget_at: float | None = None
        self.on_data: Callable[[bytes], None] = lambda data: None
        self.on_open: Callable[[], None] = lambda: None
        self.on_close: Callable[[], None] = lambda: None
        self.link = Path(link) if link is not None else None
        if self.link is not None:
            _replace_symlink(self.path, self.link)

    # -- reading -------------------------------------------------------------
    def read_available(self) -> bool:
        """Read what the host sent; returns False once the slave is closed (EIO)."""
        while True:
            try:
                data = os.read(self.fd, READ_CHUNK)
            except BlockingIOError:
                self._mark_open()
                return True
            except OSError as exc:
                if exc.errno == errno.EIO:
                    self._mark_closed()
                    return False
                raise
            if not data:
                self._mark_closed()
                return False
            self._mark_open()
            self.bytes_in += len(data)
            if self.baud is not None and pty_speed(self.fd) not in (None, self.baud):
                self.baud_mismatch_bytes += len(data)
                continue
            self.on_data(data)

    def _mark_open(self) -> None:
        if not self.is_open:
            self.is_open = True
            self.on_open()

    def _mark_closed(self) -> None:
        self._out.clear()
        if self.is_open:
            self.is_open = False
            self.on_close()

    # -- writing -------------------------------------------------------------
    def send(self, data: bytes) -> None:
        """Queue bytes for the host; dropped while closed or when the buffer is full."""
        if not self.is_open:
            return
        if len(self._out) + len(data) > self.max_buffer:
            self.dropped_bytes += len(data)
            return
        self._out += data

    @property
    def pending(self) -> int:
        return len(self._out)

    def flush(self, wall_now: float) -> bool:
        """Write what the throttle allows; True if bytes are still pending."""
        if not self._out or not self.is_open:
            return False
        allowed = self._allowance(wall_now)
        if allowed <= 0:
            return True
        if self.baud is not None and pty_speed(self.fd) not in (None, self.baud):
            # A host at another baud hears noise, not frames: drop what it would have misread.
            self.baud_mismatch_bytes += len(self._out)
            self._out.clear()
            return False
        try:
            n = os.write(self.fd, bytes(self._out[:allowed]))
        except BlockingIOError:
            return True
        except OSError as exc:
            if exc.errno == errno.EIO:
                self._mark_closed()
                return False
            raise
        del self._out[:n]
        self.bytes_out += n
        if self.bytes_per_s is not None:
            self._budget -= n
        return bool(self._out)

    def _allowance(self, wall_now: float) -> int:
        if self.bytes_per_s is None:
            return len(self._out)
        if self._budget_at is None:
            self._budget_at = wall_now
        burst = max(64.0, self.bytes_per_s * 0.01)
        self._budget = min(burst, self._budget + (wall_now - self._budget_at) * self.bytes_per_s)
        self._budget_at = wall_now
        return min(len(self._out), int(self._budget))

    def next_write_delay(self) -> float:
        """Seconds until the throttle lets at least one more byte out."""
        if self.bytes_per_s is None or self._budget >= 1:
            return 0.0
        return (1 - self._budget) / self.bytes_per_s

    def unplug(self) -> None:
        """The device goes away (fault injection): the host sees an I/O error, the path is gone.

        Call :meth:`LinkLoop.forget` first so the selector drops the old descriptor.
        """
        self._mark_closed()
        self.close()

    def plug(self) -> None:
        """A fresh pty appears at the same link path (the device was plugged back in)."""
        if self.fd >= 0:
            return
        self.fd, self.path = _open_raw_pty()
        self._out.clear()
        self._budget, self._budget_at = 0.0, None
        if self.link is not None:
            _replace_symlink(self.path, self.link)

    def close(self) -> None:
        """Close the master (the pty disappears) and remove the symlink."""
        if self.fd >= 0:
            os.close(self.fd)
            self.fd = -1
        if self.link is not None and self.link.is_symlink():
            try:
                if os.readlink(self.link) == self.path:
                    self.link.unlink()
            except OSError:
                pass


def _replace_symlink(target: str, link: Path) -> None:
    """Point ``link`` at ``target`` atomically (a stale link from an old run is replaced)."""
    link.parent.mkdir(parents=True, exist_ok=True)
    tmp = link.with_name(f".{link.name}.{os.getpid()}.tmp")
    if tmp.is_symlink() or tmp.exists():
        tmp.unlink()
    os.symlink(target, tmp)
    os.replace(tmp, link)


class LinkLoop:
    """Serves many links with one selector: reads, throttled writes, closed-port polling."""

    def __init__(self, links: list[PtyLink], poll_closed_s: float = 0.02):
        self.links = list(links)
        self.poll_closed_s = poll_closed_s
        self._sel = selectors.DefaultSelector()
        self._registered: dict[int, int] = {}
        self._last_poll = float("-inf")

    def _want(self, link: PtyLink) -> int:
        if not link.is_open:
            return 0
        return selectors.EVENT_READ | (selectors.EVENT_WRITE if link.pending else 0)

    def _sync(self, link: PtyLink) -> None:
        want = self._want(link)
        have = self._registered.get(link.fd, 0)
        if want == have:
            return
        if have and not want:
            self._sel.unregister(link.fd)
            del self._registered[link.fd]
        elif want and not have:
            self._sel.register(link.fd, want, link)
            self._registered[link.fd] = want
        else:
            self._sel.modify(link.fd, want, link)
            self._registered[link.fd] = want

    def poll_closed(self, wall_now: float) -> None:
        """Probe closed links for a peer that opened them (rate-limited)."""
        if wall_now - self._last_poll < self.poll_closed_s:
            return
        self._last_poll = wall_now
        for link in self.links:
            if not link.is_open and link.fd >= 0:
                link.read_available()

    def run_once(self, timeout: float | None, wall_now: Callable[[], float]) -> None:
        """Wait up to ``timeout`` seconds for I/O and serve it; flushes every link."""
        any_closed = any(not lk.is_open for lk in self.links)
        if any_closed:
            timeout = self.poll_closed_s if timeout is None else min(timeout, self.poll_closed_s)
        for link in self.links:
            self._sync(link)
        throttle_wait = [lk.next_write_delay() for lk in self.links if lk.pending and lk.is_open]
        if throttle_wait:
            wait = max(min(throttle_wait), 0.001)
            timeout = wait if timeout is None else min(timeout, wait)
        if self._registered:
            events = self._sel.select(timeout)
        else:
            events = []
            if timeout:

                time.sleep(timeout)
        for key, mask in events:
            link: PtyLink = key.data
            if mask & selectors.EVENT_READ:
                link.read_available()
        now = wall_now()
        self.poll_closed(now)
        self.flush_all(now)

    def forget(self, link: PtyLink) -> None:
        """Stop watching ``link``'s current descriptor (before it is closed or replaced)."""
        if link.fd in self._registered:
            self._sel.unregister(link.fd)
            del self._registered[link.fd]

    def flush_all(self, wall_now: float) -> None:
        for link in self.links:
            link.flush(wall_now)
            self._sync(link)

    def close(self) -> None:
        for link in self.links:
            if link.fd in self._registered:
                self._sel.unregister(link.fd)
                del self._registered[link.fd]
            link.close()
        self._sel.close()
