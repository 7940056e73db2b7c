"""The placement file: which coordinator shards serve which fleets (``kind: placement``).

Read by ``pmpc coordinator route`` to write the router's configuration. It
is validated here, beside the other configuration files, with the same
rules: every problem at once, each as ``<file>: <key.path>: <reason>``.

```yaml
kind: placement
router: {listen: 127.0.0.1:7443}          # the one public address every robot dials
health: {inter_ms: 100, fall: 2, rise: 2}  # optional: the router's /readyz checks
shards:
  s1: {address: 127.0.0.2:7443, http: 127.0.0.2:9100}   # TLS port, operations port
  s2: {address: 127.0.0.3:7443, http: 127.0.0.3:9100}
fleets:
  platoon4-robot: {primary: s1, standby: s2}
```

A fleet's robots pick it by the TLS server name ``<fleet id>.pmpc``, so a
fleet's entry is keyed by its fleet id; its primary and standby must be two
different shards that both hold its bundle.
"""

from __future__ import annotations

import ipaddress
import re
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from hw_config._check import Checker, describe, join
from hw_config._yaml import read_yaml
from hw_config.issues import ConfigError, ConfigIssue

__all__ = ["Placement", "Shard", "Health", "load_placement", "placement_from_dict", "parse_address"]

_HOST_RE = re.compile(r"[A-Za-z0-9]([A-Za-z0-9.-]{0,251}[A-Za-z0-9])?")


@dataclass(frozen=True)
class Shard:
    name: str
    address: tuple[str, int]   # the coordinator's TLS port
    http: tuple[str, int]      # its operations port (/readyz)


@dataclass(frozen=True)
class Health:
    inter_ms: int = 100
    fall: int = 2
    rise: int = 2


@dataclass(frozen=True)
class Placement:
    listen: tuple[str, int]
    shards: dict[str, Shard]
    fleets: dict[str, tuple[str, str]]   # fleet id -> (primary, standby)
    health: Health = Health()

    def server_name(self, fleet: str) -> str:
        return f"{fleet}.pmpc"

    def to_dict(self) -> dict[str, Any]:
        """The placement as its YAML file writes it (``placement_from_dict`` reads it back)."""
        return {"kind": "placement", "router": {"listen": format_address(self.listen)},
                "health": {"inter_ms": self.health.inter_ms, "fall": self.health.fall, "rise": self.health.rise},
                "shards": {name: {"address": format_address(s.address), "http": format_address(s.http)}
                           for name, s in self.shards.items()},
                "fleets": {fleet: {"primary": primary, "standby": standby}
                           for fleet, (primary, standby) in self.fleets.items()}}


def format_address(address: tuple[str, int]) -> str:
    """``HOST:PORT``, an IPv6 host in brackets (what :func:`parse_address` reads)."""
    host, port = address
    return f"[{host}]:{port}" if ":" in host else f"{host}:{port}"


def parse_address(text: Any) -> tuple[str, int] | str:
    """``HOST:PORT`` as (host, port), or the reason it is not one."""
    if not isinstance(text, str):
        return f"expected HOST:PORT, got {describe(text)}"
    host, sep, port = text.rpartition(":")
    host = host.strip("[]")
    if not sep or not port.isdigit() or not 1 <= int(port) <= 65535:
        return f"expected HOST:PORT with a port 1..65535, got {text!r}"
    try:
        ipaddress.ip_address(host)
    except ValueError:
        if not _HOST_RE.fullmatch(host):
            return f"not a host name or IP address: {host!r}"
    return host, int(port)


def _address(c: Checker, m: dict[str, Any], path: str, key: str) -> tuple[str, int] | None:
    if key not in m:
        return None
    got = parse_address(m[key])
    if isinstance(got, str):
        c.issue(join(path, key), got)
        return None
    return got


def _entries(c: Checker, value: Any, section: str, what: str, fields: list[str]):
    """``(name, key path, mapping)`` of each well-formed entry of a ``name -> {fields}`` section."""
    if not isinstance(value, dict) or not value:
        c.issue(section, f"expected a mapping of {what} -> {{{', '.join(fields)}}}, got {describe(value)}")
        return
    for name, spec in value.items():
        path = join(section, str(name))
        if c.name_value(name, path) is not None:
            m = c.mapping(spec, path, fields)
            if m is not None:
                yield name, path, m


def _shards(c: Checker, value: Any) -> dict[str, Shard]:
    out: dict[str, Shard] = {}
    for name, path, m in _entries(c, value, "shards", "shard name", ["address", "http"]):
        address, http = _address(c, m, path, "address"), _address(c, m, path, "http")
        if address and http:
            if address == http:
                c.issue(join(path, "http"), "must differ from the shard's TLS address")
            out[name] = Shard(name, address, http)
    taken: dict[tuple[str, int], str] = {}
    for s in out.values():
        for key, addr in (("address", s.address), ("http", s.http)):
            other = taken.setdefault(addr, f"{s.name}.{key}")
            if other != f"{s.name}.{key}":
                c.issue(join(join("shards", s.name), key), f"{addr[0]}:{addr[1]} is already {other}")
    return out


def _fleets(c: Checker, value: Any, shards: dict[str, Shard], shards_ok: bool) -> dict[str, tuple[str, str]]:
    out: dict[str, tuple[str, str]] = {}
    for fleet, path, m in _entries(c, value, "fleets", "fleet id", ["primary", "standby"]):
        roles = {}
        for role in ("primary", "standby"):
            got = c.name(m, path, role)
            if got is not None and shards_ok and got not in shards:
                c.issue(join(path, role), f"no shard {got!r} (shards: {', '.join(shards)})")
                got = None
            roles[role] = got
        if roles["primary"] and roles["primary"] == roles["standby"]:
            c.issue(join(path, "standby"), "must be another shard than the primary (it takes over when the "
                                           "primary stops answering)")
        elif roles["primary"] and roles["standby"]:
            out[fleet] = (roles["primary"], roles["standby"])
    return out


def placement_from_dict(data: Any, *, file: str = "<dict>", lines: dict[str, int] | None = None) -> Placement:
    """Validate parsed data; raise :class:`ConfigError` listing every issue."""
    c = Checker(file, lines)
    d = c.mapping(data, "", ["kind", "router", "shards", "fleets"], ["health"])
    if d is None:
        raise ConfigError(c.issues)
    if "kind" in d and d["kind"] != "placement":
        c.issue("kind", f"expected a placement file (kind: placement), got {describe(d['kind'])}")
    router = c.mapping(d.get("router"), "router", ["listen"]) if "router" in d else None
    listen = _address(c, router, "router", "listen") if router is not None else None
    n_issues = len(c.issues)
    shards = _shards(c, d.get("shards")) if "shards" in d else {}
    shards_ok = "shards" in d and len(c.issues) == n_issues
    fleets = _fleets(c, d.get("fleets"), shards, shards_ok) if "fleets" in d else {}
    health = Health()
    if "health" in d:
        h = c.mapping(d["health"], "health", [], ["inter_ms", "fall", "rise"])
        if h is not None:
            health = Health(c.integer(h, "health", "inter_ms", ge=10, le=60_000) or 100,
                            c.integer(h, "health", "fall", ge=1, le=100) or 2,
                            c.integer(h, "health", "rise", ge=1, le=100) or 2)
    if listen is not None and any(listen in (s.address, s.http) for s in shards.values()):
        c.issue("router.listen", "is also a shard's address")
    if c.issues or listen is None:
        raise ConfigError(c.issues or [ConfigIssue(file, "(top)", "does not validate")])
    return Placement(listen, shards, fleets, health)


def load_placement(path: str | Path) -> Placement:
    """Read and validate a placement file."""
    data, lines = read_yaml(path)
    return placement_from_dict(data, file=str(path), lines=lines)
