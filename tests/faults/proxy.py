"""A small TCP proxy between robots and the coordinator that adds delay and cuts connections.

Why a proxy and not a patched client: the fault must be on the wire, where
the robots' reconnect logic and the coordinator's deadlines really meet it.
It forwards bytes blindly (TLS passes through untouched), one proxy per
robot, so a single robot can be made slow.

- ``delay_s``: every chunk is forwarded ``delay_s`` after it arrived, in
  order, in both directions (a slow link, not a slow peer);
- ``drop_rate``: every 0.1 s each connection is cut (both sides closed) with
  this probability — what a lossy mobile link does to a TCP session;
- ``cut()``: cut every open connection now.

Settings are plain attributes read by the proxy's loop thread, so the test
thread may change them at any time.
"""

from __future__ import annotations

import asyncio
import random
import threading
import time

__all__ = ["FaultProxy"]

_CHECK_S = 0.1


class FaultProxy:
    """Listens on 127.0.0.1:<port>, forwards to ``target``; see the module docstring."""

    def __init__(self, target_port: int, seed: int = 0) -> None:
        self.target_port = target_port
        self.delay_s = 0.0
        self.drop_rate = 0.0
        self.connections = 0
        self.drops = 0
        self._rng = random.Random(seed)
        self._writers: set[asyncio.StreamWriter] = set()
        self._loop = asyncio.new_event_loop()
        self._ready = threading.Event()
        self.port = 0
        self._thread = threading.Thread(target=self._main, name="fault-proxy", daemon=True)
        self._thread.start()
        self._ready.wait(10)

    @property
    def address(self) -> str:
        return f"127.0.0.1:{self.port}"

    def cut(self) -> None:
        """Close every open connection (both directions) now."""
        self._loop.call_soon_threadsafe(self._cut_all)

    def close(self) -> None:
        """Cut every connection, cancel the loop's tasks (the dropper, the pipes) and
        wait for them, then stop the loop: stopping it with tasks pending left
        "Task was destroyed but it is pending!" warnings at interpreter exit."""
        if self._thread.is_alive():
            try:
                asyncio.run_coroutine_threadsafe(self._shutdown(), self._loop).result(5)
            except (TimeoutError, RuntimeError):
                pass
            self._loop.call_soon_threadsafe(self._loop.stop)
            self._thread.join(5)
        if not self._loop.is_running() and not self._loop.is_closed():
            self._loop.close()

    async def _shutdown(self) -> None:
        self._cut_all()
        tasks = [t for t in asyncio.all_tasks() if t is not asyncio.current_task()]
        for t in tasks:
            t.cancel()
        await asyncio.gather(*tasks, return_exceptions=True)

    # --- loop thread -------------------------------------------------------------
    def _main(self) -> None:
        asyncio.set_event_loop(self._loop)
        server = self._loop.run_until_complete(asyncio.start_server(self._client, "127.0.0.1", 0))
        self.port = server.sockets[0].getsockname()[1]
        self._loop.create_task(self._dropper())
        self._ready.set()
        try:
            self._loop.run_forever()
        finally:
            server.close()

    def _cut_all(self) -> None:
        for w in list(self._writers):
            w.transport.abort()
        self._writers.clear()

    async def _dropper(self) -> None:
        while True:
            await asyncio.sleep(_CHECK_S)
            if self.drop_rate <= 0:
                continue
            pairs: dict[int, list[asyncio.StreamWriter]] = {}
            for w in list(self._writers):
                pairs.setdefault(getattr(w, "_pair_id", id(w)), []).append(w)
            for ws in pairs.values():
                if self._rng.random() < self.drop_rate:
                    self.drops += 1
                    for w in ws:
                        w.transport.abort()
                        self._writers.discard(w)

    async def _client(self, reader: asyncio.StreamReader, writer: asyncio.StreamWriter) -> None:
        try:
            up_r, up_w = await asyncio.open_connection("127.0.0.1", self.target_port)
        except OSError:
            writer.transport.abort()
            return
        self.connections += 1
        pair = self.connections
        for w in (writer, up_w):
            w._pair_id = pair  # type: ignore[attr-defined]
            self._writers.add(w)
        await asyncio.gather(self._pipe(reader, up_w, writer), self._pipe(up_r, writer, up_w),
                             return_exceptions=True)

    async def _pipe(self, src: asyncio.StreamReader, dst: asyncio.StreamWriter,
                    other: asyncio.StreamWriter) -> None:
        """Forward ``src`` to ``dst``, each chunk held back by the delay at its arrival."""
        queue: asyncio.Queue = asyncio.Queue()

        async def writer_task() -> None:
            while True:
                due, data = await queue.get()
                wait = due - time.monotonic()
                if wait > 0:
                    await asyncio.sleep(wait)
                if data is None or dst.transport.is_closing():
                    break
                dst.write(data)
        task = asyncio.get_running_loop().create_task(writer_task())
        try:
            while True:
                data = await src.read(1 << 16)
                if not data:
                    break
                queue.put_nowait((time.monotonic() + self.delay_s, data))
        except (OSError, ConnectionError):
            pass
        finally:
            queue.put_nowait((time.monotonic() + self.delay_s, None))
            try:
                await task
            finally:
                for w in (dst, other):
                    self._writers.discard(w)
                    if not w.transport.is_closing():
                        w.transport.abort()
