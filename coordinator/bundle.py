"""Load a coordinator bundle into what the service runs on (public material only).

The bundle (written by ``pmpc provision``) is verified file by file against
its manifest by :func:`pmpc.crypto.keystore.load_bundle`; here every
encrypted column is parsed through :func:`pmpc.crypto.validate.receive`
(record size, header, the block owner's key fingerprint, ``0 < c < n^2``,
``gcd(c, n) = 1``)
and the fleet facts (robots, solver flags, period) are checked. Nothing
here needs or sees a plaintext model.
"""

from __future__ import annotations

import json
import ssl
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from pmpc.crypto.keystore import CoordinatorBundle, KeyStoreError, load_bundle
from pmpc.crypto.tls import server_context
from pmpc.crypto.validate import receive
from pmpc.wire.packed import KIND_COLUMN, HEADER, PackedError, PackedLayout, ciphertext_bytes

__all__ = ["FleetBundle", "load_fleet_bundle"]


@dataclass(frozen=True)
class FleetBundle:
    """One fleet as the coordinator knows it."""

    bundle: CoordinatorBundle
    layout: PackedLayout
    columns: dict[tuple[int, int], int]
    robots: dict[str, int]
    groups: tuple[tuple[int, ...], ...]
    accelerated: bool
    carry_momentum: bool
    solver: str
    step_period_ms: int
    server_name: str
    tls: dict[str, Path]

    @property
    def fleet_id(self) -> str:
        return self.bundle.fleet_id

    @property
    def vehicles(self) -> int:
        return len(self.robots)

    def ssl_context(self) -> ssl.SSLContext:
        """TLS 1.3 server context that only trusts this fleet's CA."""
        return server_context(self.tls["ca"], self.tls["cert"], self.tls["key"])

    def contribution_blocks(self, robot: int) -> list[int]:
        """Blocks robot ``robot`` contributes to, in the order its Contribution lists them."""
        return self.layout.contribution_blocks(robot)


def _fail(bundle: CoordinatorBundle, what: str) -> KeyStoreError:
    return KeyStoreError(f"{bundle.directory}: {what}")


def _columns(bundle: CoordinatorBundle, layout: PackedLayout, info: dict[str, Any]) -> dict[tuple[int, int], int]:
    data = bundle.read(str(info["file"]))
    size = HEADER.size + ciphertext_bytes(layout.key_bits)
    if len(data) % size or len(data) // size != int(info["count"]):
        raise _fail(bundle, f"{info['file']} is not {info['count']} records of {size} bytes")
    out = {}
    for off in range(0, len(data), size):
        ct = receive(data[off:off + size], bundle.public_keys, layout, KIND_COLUMN)  # owner's key per block
        out[(ct.block, ct.index)] = ct.value
    want = {(b, j) for b, blk in enumerate(layout.blocks) for j in blk.cols}
    if set(out) != want:
        raise _fail(bundle, "encrypted columns do not match the layout's blocks")
    return out


def _groups(layout: PackedLayout, vehicles: int) -> tuple[tuple[int, ...], ...]:
    groups = tuple(tuple(r for b in layout.blocks_of(i) for r in layout.blocks[b].rows)
                   for i in range(vehicles))
    flat = [r for g in groups for r in g]
    if flat != list(range(layout.n_mu)):
        raise PackedError("robots' dual groups must be contiguous and in robot order")
    return groups


def load_fleet_bundle(directory: Path | str) -> FleetBundle:
    """Load and verify one bundle; :class:`KeyStoreError` (a UserError) on any defect."""
    bundle = load_bundle(directory)
    info = bundle.info
    try:
        layout = PackedLayout.from_dict(json.loads(bundle.read(str(info["layout"])).decode()))
        robots = {str(k): int(v) for k, v in dict(info["robots"]).items()}
        if sorted(robots.values()) != list(range(len(robots))) or int(info["vehicles"]) != len(robots):
            raise ValueError("robot indices must be 0..V-1")
        groups = _groups(layout, len(robots))
        if {blk.owner for blk in layout.blocks} != set(range(len(robots))):
            raise ValueError("layout block owners do not match the robots")
        if len(bundle.keys) != len(robots) or any(bundle.keys[i].robot != name for name, i in robots.items()):
            raise ValueError("key statements do not name the bundle's robots in order")
        solver = dict(info["solver"])
        tls = {role: bundle.files[str(name)] for role, name in dict(info["tls"]).items()}
        columns = _columns(bundle, layout, dict(info["columns"]))
        return FleetBundle(bundle, layout, columns, robots, groups, bool(solver["accelerated"]),
                           bool(solver["carry_momentum"]), str(solver["name"]), int(info["step_period_ms"]),
                           str(info["server_name"]), tls)
    except KeyStoreError:
        raise
    except (KeyError, TypeError, ValueError, UnicodeDecodeError) as exc:
        raise _fail(bundle, f"bundle content is malformed: {exc}") from None
