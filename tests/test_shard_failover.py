"""A fleet on two real coordinator shards behind HAProxy: the primary SIGKILLed mid-run, the
robots reconnect through the router and the standby serves the fleet from a cold start."""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import time
import urllib.request

import pytest
from prometheus_client.parser import text_string_to_metric_families

from hw_config.placement import placement_from_dict
from onboard.pmpc_client import PmpcClient
from onboard.supervisor import LinkStatus
from pmpc.crypto.keystore import load_robot_store
from pmpc.provision import provision
from pmpc_app.router import haproxy_binary, haproxy_config
from tests.conftest import step_clients
from tests.test_coordinator_service import FLEET2
from tests.test_packed_crypto import fixed_keys
from tests.test_router import free_port

pytestmark = pytest.mark.skipif(haproxy_binary() is None, reason="haproxy is not installed (apt-get install haproxy)")


def _steps_served(http: str) -> float:
    with urllib.request.urlopen(f"http://{http}/metrics", timeout=5) as r:
        text = r.read().decode()
    return sum(s.value for fam in text_string_to_metric_families(text) for s in fam.samples
               if s.name == "pmpc_steps_total")


def _ready(http: str) -> bool:
    try:
        with urllib.request.urlopen(f"http://{http}/readyz", timeout=1) as r:
            return r.status == 200
    except OSError:
        return False


def _until_ok(clients, k: int, limit_s: float = 8.0) -> int:
    """Step on (the wall clock's way: a new step number each try) until every robot is OK."""
    deadline = time.monotonic() + limit_s
    while time.monotonic() < deadline:
        outs = step_clients(clients, k, deadline_s=2.0)
        k += 1
        if all(o is not None and o.status is LinkStatus.OK for o in outs):
            return k
        time.sleep(0.1)
    raise AssertionError(f"not back on the plan within {limit_s} s: {[o and o.status for o in outs]}")


def test_a_killed_primary_fails_over_to_the_standby(tmp_path) -> None:
    fleet = provision(FLEET2, tmp_path / "f", keypairs=fixed_keys(1024, 2), solver="fista")
    shards = {"s1": ("127.0.0.2", free_port("127.0.0.2"), free_port("127.0.0.2")),
              "s2": ("127.0.0.3", free_port("127.0.0.3"), free_port("127.0.0.3"))}
    router = f"127.0.0.1:{free_port()}"
    doc = {"kind": "placement", "router": {"listen": router}, "health": {"inter_ms": 100, "fall": 2, "rise": 1},
           "shards": {n: {"address": f"{h}:{p}", "http": f"{h}:{q}"} for n, (h, p, q) in shards.items()},
           "fleets": {"platoon2-robot": {"primary": "s1", "standby": "s2"}}}
    cfg = tmp_path / "haproxy.cfg"
    cfg.write_text(haproxy_config(placement_from_dict(doc)))
    env = {**os.environ, "PYTHONPATH": os.pathsep.join(sys.path)}
    procs = {n: subprocess.Popen([sys.executable, "-m", "pmpc", "coordinator", "serve", "--bundle",
                                  str(fleet.coordinator_dir), "--listen", f"{h}:{p}", "--http", f"{h}:{q}",
                                  "--step-budget-ms", "2000"], env=env, stdout=subprocess.DEVNULL,
                                 stderr=open(tmp_path / f"{n}.log", "w"), start_new_session=True)
             for n, (h, p, q) in shards.items()}
    procs["router"] = subprocess.Popen([haproxy_binary(), "-db", "-f", str(cfg)], stdout=subprocess.DEVNULL,
                                       stderr=open(tmp_path / "router.log", "w"))
    clients = []
    try:
        http = {n: f"{h}:{q}" for n, (h, _p, q) in shards.items()}
        deadline = time.monotonic() + 30
        while not all(_ready(a) for a in http.values()):
            assert time.monotonic() < deadline, (tmp_path / "s1.log").read_text()
            time.sleep(0.1)
        time.sleep(0.3)  # the router's first checks
        clients = [PmpcClient(load_robot_store(fleet.robot_dirs[n]), router) for n in fleet.robot_dirs]
        assert all(c.wait_connected(10) for c in clients)
        k = _until_ok(clients, 0)
        assert _steps_served(http["s1"]) >= 1 and _steps_served(http["s2"]) == 0
        os.killpg(procs["s1"].pid, signal.SIGKILL)
        procs["s1"].wait(10)
        t_kill = time.monotonic()
        _until_ok(clients, k)
        assert time.monotonic() - t_kill < 8.0
        assert _steps_served(http["s2"]) >= 1   # the standby serves the fleet now
    finally:
        for c in clients:
            c.close()
        for p in procs.values():
            if p.poll() is None:
                p.terminate()
        for p in procs.values():
            try:
                p.wait(10)
            except subprocess.TimeoutExpired:
                p.kill()
