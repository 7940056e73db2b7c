"""The SNI router in front of the coordinator shards: HAProxy's configuration from a placement.

HAProxy runs in TCP mode and never terminates TLS: it waits for the robot's
ClientHello (``tcp-request inspect-delay``), reads the server name in it
(``req.ssl_sni``, ``<fleet id>.pmpc``) and passes the connection through,
bytes unopened, to the fleet's backend. Mutual TLS stays end to end between
robot and coordinator and the router holds no key, so a fleet moves between
shards without touching its bundle or its robots. A name no fleet has, or a
connection that is not TLS, is refused.

Each backend is the fleet's primary and its standby (``backup``: used only
while the primary is down). Health: HTTP ``GET /readyz`` on each shard's
operations port every ``inter`` ms; ``fall`` failures mark a shard down,
and ``on-marked-down shutdown-sessions`` closes the sessions still open to
it, so robots whose primary hangs (rather than dies) reconnect at once and
land on the standby.
"""

from __future__ import annotations

from hw_config.placement import Placement

__all__ = ["haproxy_config", "moves", "backend_name"]

INSPECT_DELAY_S = 5
TIMEOUT_CONNECT_MS = 200   # also HAProxy's pause before a retry: short, so a dead primary costs little
RETRIES = 3
TIMEOUT_IDLE_S = 30   # a robot's connection carries a frame every 0.1 s; 30 s of silence is a dead peer


def backend_name(fleet: str) -> str:
    return f"fleet_{fleet}"


def _frontend(p: Placement) -> list[str]:
    host, port = p.listen
    names = " ".join(p.server_name(f) for f in p.fleets)
    lines = [
        "frontend robots",
        f"    bind {host}:{port}",
        f"    tcp-request inspect-delay {INSPECT_DELAY_S}s",
        f"    acl known_fleet req.ssl_sni -i {names}",
        "    tcp-request content reject if { req.ssl_hello_type 1 } !known_fleet",
        "    tcp-request content accept if { req.ssl_hello_type 1 }",
        "    tcp-request content reject",
    ]
    lines += [f"    use_backend {backend_name(f)} if {{ req.ssl_sni -i {p.server_name(f)} }}" for f in p.fleets]
    return lines


def _backend(p: Placement, fleet: str) -> list[str]:
    primary, standby = (p.shards[s] for s in p.fleets[fleet])
    h = p.health
    lines = [
        f"backend {backend_name(fleet)}",
        "    option httpchk GET /readyz",
        "    http-check expect status 200",
        f"    default-server inter {h.inter_ms} fastinter {h.inter_ms} downinter {h.inter_ms} fall {h.fall} "
        f"rise {h.rise} on-marked-down shutdown-sessions",
    ]
    for shard, backup in ((primary, ""), (standby, " backup")):
        (host, port), (chost, cport) = shard.address, shard.http
        lines.append(f"    server {shard.name} {host}:{port} check addr {chost} port {cport}{backup}")
    return lines


def haproxy_config(p: Placement, source: str = "the placement file") -> str:
    """The whole ``haproxy.cfg`` for placement ``p``."""
    out = [
        f"# Written by `pmpc coordinator route` from {source}; edit that file, not this one.",
        "global",
        "    maxconn 4096   # robots: one connection each; raise with the file-descriptor limit",
        "",
        "defaults",
        "    mode tcp",
        f"    retries {RETRIES}",
        "    option redispatch 1   # each retry may go to the standby once the primary is marked down",
        f"    timeout connect {TIMEOUT_CONNECT_MS}ms",
        f"    timeout client {TIMEOUT_IDLE_S}s",
        f"    timeout server {TIMEOUT_IDLE_S}s",
        f"    timeout check {max(500, 2 * p.health.inter_ms)}ms   # a busy shard is not a dead one",
        "",
        *_frontend(p),
    ]
    for fleet in p.fleets:
        out += ["", *_backend(p, fleet)]
    return "\n".join(out) + "\n"


def moves(old: Placement, new: Placement) -> list[str]:
    """One line per fleet whose shards a change of placement moves, adds or removes."""
    out = []
    for fleet in sorted(set(old.fleets) | set(new.fleets)):
        a, b = old.fleets.get(fleet), new.fleets.get(fleet)
        if a == b:
            continue
        if a is None:
            out.append(f"{fleet}: added on {b[0]} (standby {b[1]})")
        elif b is None:
            out.append(f"{fleet}: removed from {a[0]} (standby {a[1]})")
        else:
            what = []
            if a[0] != b[0]:
                what.append(f"primary {a[0]} -> {b[0]}")
            if a[1] != b[1]:
                what.append(f"standby {a[1]} -> {b[1]}")
            out.append(f"{fleet}: {', '.join(what)}")
    for shard in sorted(set(old.shards) & set(new.shards)):
        if old.shards[shard] != new.shards[shard]:
            out.append(f"shard {shard}: address changed")
    return out


def haproxy_binary() -> str | None:
    """The installed ``haproxy`` (Debian installs it in /usr/sbin, often not on a user's PATH)."""
    import shutil

    return shutil.which("haproxy") or shutil.which("haproxy", path="/usr/sbin:/usr/local/sbin")


def haproxy_argv(cfg: str) -> list[str]:
    """Run HAProxy in the foreground on ``cfg``; UserError (one line) when it is not installed."""
    from pmpc.errors import UserError

    binary = haproxy_binary()
    if binary is None:
        raise UserError("haproxy is not installed (Debian: apt-get install haproxy); "
                        "the SNI router needs it")
    return [binary, "-db", "-f", cfg]
