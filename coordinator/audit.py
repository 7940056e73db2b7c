"""Opt-in privacy audit of the coordinator's own process (for tests and reviews).

The coordinator is *untrusted* by design: whatever it holds, an attacker who
owns the cloud host holds too. To check that this is nothing private, the
privacy tests run the real coordinator with ``PMPC_COORDINATOR_AUDIT=DIR``;
then (and only then) the coordinator

- appends every byte it received from each robot (after TLS) to
  ``DIR/received-<conn>.bin``, one file per connection;
- when enabled (the baseline, before any robot connects), on ``SIGUSR1``
  and at shutdown writes a *heap snapshot* of its own
  objects, ``DIR/heap-<tag>-*``: every float, int, str, bytes/bytearray and
  numpy array reachable from :func:`gc.get_objects` (and the live threads'
  frames), split by type so a test can search them exactly:

  ``heap-<tag>-floats.f64``   float64 little-endian (numpy float arrays included)
  ``heap-<tag>-ints.txt``     decimal, one per line (ints up to 512 bits, int arrays)
  ``heap-<tag>-text.txt``     every str (UTF-8), NUL-separated
  ``heap-<tag>-blob.bin``     bytes, bytearray, larger ints (big-endian, signed),
                              other arrays' raw bytes, NUL-separated
  ``heap-<tag>.json``         counts; written last, so its presence means done.

Program text is not data: code objects' constants and ``__doc__`` strings
are skipped (docstrings quote design figures such as the reference
scenario's, which are public). Everything else reachable is dumped.

Without the variable every hook here is a no-op costing one attribute test.
Nothing in this module changes what the coordinator does or sends.
"""

from __future__ import annotations

import gc
import json
import logging
import os
import signal
import struct
import sys
import threading
import types
from pathlib import Path
from typing import Any, Iterator

__all__ = ["ENV_VAR", "enabled", "install", "received", "snapshot", "walk_heap"]

ENV_VAR = "PMPC_COORDINATOR_AUDIT"
_SMALL_INT_BITS = 512

log = logging.getLogger("pmpc.coordinator")


class _Audit:
    """State of an enabled audit: output folder, per-connection files."""

    def __init__(self, directory: Path) -> None:
        self.dir = directory
        self.dir.mkdir(parents=True, exist_ok=True)
        self.lock = threading.Lock()
        self.conns: dict[int, Path] = {}
        self.snapshots = 0


_audit: _Audit | None = None


def enabled() -> bool:
    """True when ``PMPC_COORDINATOR_AUDIT`` was set at :func:`install`."""
    return _audit is not None


def install(loop: Any = None) -> None:
    """Enable the audit if the variable is set; hook SIGUSR1 on ``loop`` (or the signal module)."""
    global _audit
    directory = os.environ.get(ENV_VAR)
    if not directory or _audit is not None:
        return
    _audit = _Audit(Path(directory))
    log.warning("event=audit_enabled dir=%s (heap snapshots and received bytes are written there)", directory)
    snapshot("start")  # the baseline: bundle loaded, no robot seen yet
    try:
        if loop is not None:
            loop.add_signal_handler(signal.SIGUSR1, lambda: snapshot("usr1"))
        else:
            signal.signal(signal.SIGUSR1, lambda *_: snapshot("usr1"))
    except (NotImplementedError, RuntimeError, ValueError):  # pragma: no cover - non-Unix or not main thread
        pass


def received(conn: object, data: bytes) -> None:
    """Record bytes received on connection ``conn`` (no-op unless enabled)."""
    audit = _audit
    if audit is None or not data:
        return
    with audit.lock:
        path = audit.conns.get(id(conn))
        if path is None:
            path = audit.dir / f"received-{len(audit.conns):03d}.bin"
            audit.conns[id(conn)] = path
        with open(path, "ab") as fh:
            fh.write(data)


def snapshot(tag: str) -> Path | None:
    """Write a heap snapshot named ``tag`` (see the module docstring); no-op unless enabled."""
    audit = _audit
    if audit is None:
        return None
    with audit.lock:
        audit.snapshots += 1
        name = f"{tag}-{audit.snapshots}"
        counts = _write_snapshot(audit.dir, name)
        done = audit.dir / f"heap-{name}.json"
        done.write_text(json.dumps({"tag": tag, "pid": os.getpid(), **counts}))
    log.info("event=audit_snapshot file=%s", done)
    return done


def _write_snapshot(directory: Path, name: str) -> dict[str, int]:
    counts = {"floats": 0, "ints": 0, "blobs": 0, "texts": 0, "objects": 0}
    ints: set[int] = set()
    with open(directory / f"heap-{name}-floats.f64", "wb") as ff, \
            open(directory / f"heap-{name}-blob.bin", "wb") as fb, \
            open(directory / f"heap-{name}-text.txt", "wb") as ft:
        for kind, value in walk_heap(counts):
            if kind == "float":
                ff.write(value)
                counts["floats"] += len(value) // 8
            elif kind == "int":
                ints.add(value)
            elif kind == "ints":
                ints.update(value)
            elif kind == "text":
                ft.write(value + b"\0")
                counts["texts"] += 1
            else:
                fb.write(value + b"\0")
                counts["blobs"] += 1
    counts["ints"] = len(ints)
    (directory / f"heap-{name}-ints.txt").write_text("\n".join(map(str, sorted(ints))) + "\n")
    return counts


def _program_text_ids(objects: list[Any]) -> set[int]:
    """ids of code constants (recursively): program text, not data."""
    skip: set[int] = set()
    stack = [o.co_consts for o in objects if isinstance(o, types.CodeType)]
    while stack:
        item = stack.pop()
        if id(item) in skip:
            continue
        skip.add(id(item))
        if isinstance(item, (tuple, frozenset)):
            stack.extend(item)
        elif isinstance(item, types.CodeType):
            stack.append(item.co_consts)
    return skip


_OPAQUE = (types.CodeType, types.FunctionType, types.ModuleType, type)


def walk_heap(counts: dict[str, int] | None = None) -> Iterator[tuple[str, Any]]:
    """Yield ``("float", bytes)``, ``("int", int)``, ``("ints", list)``, ``("text", bytes)``
    or ``("blob", bytes)``."""
    objects = gc.get_objects()
    objects.extend(f for f in sys._current_frames().values())
    skip = _program_text_ids(objects)
    seen: set[int] = set()
    if counts is not None:
        counts["objects"] = len(objects)
    for obj in objects:
        if id(obj) in skip or isinstance(obj, _OPAQUE):
            continue
        if isinstance(obj, dict):
            children = [v for k, v in obj.items() if k != "__doc__"] + list(obj.keys())
        elif isinstance(obj, types.FrameType):
            children = list(obj.f_locals.values())
        else:
            children = gc.get_referents(obj)
        for child in children:
            if id(child) in seen or id(child) in skip:
                continue
            out = _leaf(child)
            if out is not None:
                seen.add(id(child))
                yield out
    del objects


def _leaf(obj: Any) -> tuple[str, Any] | None:
    if isinstance(obj, bool) or obj is None:
        return None
    if isinstance(obj, float):
        return "float", struct.pack("<d", obj)
    if isinstance(obj, int):
        return _int_leaf(int(obj))
    if isinstance(obj, str):
        return "text", obj.encode("utf-8", "surrogatepass")
    if isinstance(obj, (bytes, bytearray)):
        return "blob", bytes(obj)
    kind = type(obj).__name__
    if kind == "mpz":
        return _int_leaf(int(obj))
    if kind == "ndarray":
        return _array_leaf(obj)
    return None


def _int_leaf(value: int) -> tuple[str, Any]:
    if value.bit_length() <= _SMALL_INT_BITS:
        return "int", value
    nbytes = (value.bit_length() + 8) // 8
    return "blob", value.to_bytes(nbytes, "big", signed=True)


def _array_leaf(arr: Any) -> tuple[str, Any] | None:
    import numpy as np

    try:
        if arr.dtype.kind == "f":
            return "float", np.ascontiguousarray(arr, dtype="<f8").tobytes()
        if arr.dtype.kind in "iu":
            return "ints", [int(v) for v in arr.ravel()[:1_000_000]]
        if arr.dtype.kind == "O":
            return "blob", repr(arr.tolist()).encode()
        return "blob", arr.tobytes()
    except (TypeError, ValueError):  # pragma: no cover - exotic dtypes
        return None
