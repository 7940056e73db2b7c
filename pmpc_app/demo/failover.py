"""The demo's two-shard coordinator tier: HAProxy in front of a primary and a standby shard.

``pmpc demo --realtime --coordinators 2`` starts, beside the simulator and
the robots, two ``pmpc coordinator serve`` processes holding the same
bundle (the primary on 127.0.0.2, the standby on 127.0.0.3, each with its
``--http`` operations port) and HAProxy on 127.0.0.1 from the placement
that ``pmpc coordinator route`` turns into its configuration. The robots
dial the router only. ``--kill-coordinator-at S`` SIGKILLs the primary's
process group once the robots' clock reaches S; the router's health check
finds it down, the robots reconnect as after a coordinator restart and the
standby serves the fleet from a cold start.

:func:`failover_metrics` reads the robots' traces afterwards: for each
robot when it left the plan after the kill and when it was back on it.
"""

from __future__ import annotations

import json
import os
import signal
import socket
import time
import urllib.request
from dataclasses import dataclass, field
from pathlib import Path

from pmpc.errors import UserError
from pmpc_app.demo.processes import Child, ProcessSet, pmpc_command

__all__ = ["ShardTier", "start_tier", "failover_metrics", "latest_t"]

PRIMARY_HOST, STANDBY_HOST = "127.0.0.2", "127.0.0.3"
HEALTH = {"inter_ms": 100, "fall": 2, "rise": 2}


def _free_port(host: str) -> int:
    with socket.socket() as s:
        s.bind((host, 0))
        return s.getsockname()[1]


@dataclass
class ShardTier:
    """The router and the two shards of one run, and the kill it is to carry out."""

    router: str                      # HOST:PORT the robots dial
    shards: dict[str, Child]         # "primary" / "standby"
    http: dict[str, tuple[str, int]]
    kill_at_s: float | None
    fired: dict[str, float] = field(default_factory=dict)

    def tick(self, procs: ProcessSet, out: Path) -> None:
        """Called while the run is on: SIGKILL the primary once the robots' clock reaches S."""
        if self.kill_at_s is None or "kill_t_s" in self.fired:
            return
        t = latest_t(out)
        if t < self.kill_at_s:
            return
        primary = self.shards["primary"]
        self.fired["kill_wall"] = time.time()
        os.killpg(primary.popen.pid, signal.SIGKILL)
        primary.popen.wait(10)
        procs.children.remove(primary)  # a killed shard is the experiment, not a failure of the run
        self.fired["kill_t_s"] = t


def start_tier(procs: ProcessSet, work: Path, out: Path, bundle: Path, coord_args: list[str],
               router_port: int | None, kill_at_s: float | None) -> ShardTier:
    """Write the placement and HAProxy's configuration, start the shards and the router."""
    from hw_config.placement import placement_from_dict
    from pmpc_app.router import haproxy_argv, haproxy_config
    from coordinator.bundle import load_fleet_bundle

    fleet_id = load_fleet_bundle(bundle).fleet_id
    hosts = {"primary": PRIMARY_HOST, "standby": STANDBY_HOST}
    ports = {role: (_free_port(h), _free_port(h)) for role, h in hosts.items()}
    router = f"127.0.0.1:{router_port or _free_port('127.0.0.1')}"
    doc = {"kind": "placement", "router": {"listen": router}, "health": HEALTH,
           "shards": {role: {"address": f"{hosts[role]}:{p}", "http": f"{hosts[role]}:{h}"}
                      for role, (p, h) in ports.items()},
           "fleets": {fleet_id: {"primary": "primary", "standby": "standby"}}}
    (work / "placement.json").write_text(json.dumps(doc, indent=1))
    cfg = work / "haproxy.cfg"
    cfg.write_text(haproxy_config(placement_from_dict(doc, file=str(work / "placement.json"))))
    shards, http = {}, {}
    for role in ("primary", "standby"):
        port, http_port = ports[role]
        http[role] = (hosts[role], http_port)
        name = "coordinator" if role == "primary" else "coordinator-standby"
        shards[role] = procs.start(name, pmpc_command(
            "coordinator", "serve", "--bundle", str(bundle), "--listen", f"{hosts[role]}:{port}",
            "--http", f"{hosts[role]}:{http_port}", *coord_args))
    router_child = procs.start("router", haproxy_argv(str(cfg)))
    tier = ShardTier(router, shards, http, kill_at_s)
    _wait_ready(tier, router_child)
    return tier


def _ready(addr: tuple[str, int]) -> bool:
    try:
        with urllib.request.urlopen(f"http://{addr[0]}:{addr[1]}/readyz", timeout=1) as r:
            return r.status == 200
    except OSError:
        return False


def _wait_ready(tier: ShardTier, router: Child, timeout_s: float = 60.0) -> None:
    host, port = tier.router.rsplit(":", 1)
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        for child in (*tier.shards.values(), router):
            if not child.alive():
                raise UserError(f"{child.name} exited early:\n{child.tail()}")
        with socket.socket() as s:
            listening = s.connect_ex((host, int(port))) == 0
        if listening and all(_ready(a) for a in tier.http.values()):
            time.sleep(0.1 * (HEALTH["rise"] + 1))  # the router's first checks pass
            return
        time.sleep(0.05)
    raise UserError(f"the coordinator shards or the router were not ready within {timeout_s:.0f} s")


def latest_t(out: Path) -> float:
    """The latest simulated time any robot logged (from the tails of their traces)."""
    best = -1.0
    for path in out.glob("onboard-*.jsonl"):
        try:
            with open(path, "rb") as fh:
                fh.seek(0, 2)
                fh.seek(max(0, fh.tell() - 4096))
                lines = fh.read().decode(errors="replace").splitlines()
        except OSError:
            continue
        for line in reversed(lines):  # the last may be half written
            try:
                best = max(best, float(json.loads(line)["t"]))
                break
            except (ValueError, KeyError, TypeError):
                continue
    return best


def _standby_steps(log: Path) -> dict:
    try:
        lines = [ln for ln in log.read_text(errors="replace").splitlines() if ln.startswith("metrics ")]
    except OSError:
        lines = []
    status = [dict(kv.split("=", 1) for kv in ln.split()[1:] if "=" in kv).get("status") for ln in lines]
    return {"steps": len(status), "ok_or_cut": sum(s in ("ok", "cut") for s in status)}


def failover_metrics(tier: ShardTier, onboard: dict[str, list[dict]], out: Path) -> dict:
    """What the kill cost each robot: when it left the plan after the kill, when it was back."""
    kill = tier.fired.get("kill_t_s")
    doc: dict = {"kill_at_s": tier.kill_at_s, "killed_at_t_s": kill, "router": tier.router,
                 "primary": "127.0.0.2 (SIGKILL)", "standby": "127.0.0.3",
                 "standby_steps": _standby_steps(out / "coordinator-standby.log"),
                 "router_marked_primary_down": _marked_down(out / "router.log")}
    if kill is None:
        doc["robots"] = {}
        return doc
    robots = {}
    for name, rows in onboard.items():
        after = [r for r in rows if r["t"] >= kill]
        left = next((r["t"] for r in after if r["mode"] != "pmpc"), None)
        back = next((r["t"] for r in after if left is not None and r["t"] > left and r["mode"] == "pmpc"), None)
        before = [r for r in rows if r["t"] < kill]
        robots[name] = {"on_plan_at_kill": bool(before) and before[-1]["mode"] == "pmpc", "left_plan_t_s": left, "back_on_plan_t_s": back if left is not None else kill,
                        "back_after_kill_s": None if left is not None and back is None
                        else round((back if left is not None else kill) - kill, 3)}
    doc["robots"] = robots
    backs = [r["back_after_kill_s"] for r in robots.values()]
    doc["all_back_after_kill_s"] = None if None in backs or not backs else max(backs)
    return doc


def _marked_down(log: Path) -> bool:
    try:
        text = log.read_text(errors="replace")
    except OSError:
        return False
    return "primary is DOWN" in text
