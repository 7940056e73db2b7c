"""The coordinator's operations port: /healthz, /readyz, /metrics (Prometheus) and bad clients."""

from __future__ import annotations

import socket
import urllib.error
import urllib.request

import pytest
from prometheus_client.parser import text_string_to_metric_families

from coordinator.ops import OUTCOMES
from onboard.pmpc_client import PmpcClient
from onboard.supervisor import LinkStatus
from pmpc import event_loop
from pmpc.crypto.keystore import load_robot_store
from pmpc.provision import provision
from tests.conftest import step_clients
from tests.test_coordinator_service import FLEET2, ServiceThread
from tests.test_packed_crypto import fixed_keys


@pytest.fixture(scope="module")
def fleet(tmp_path_factory):
    return provision(FLEET2, tmp_path_factory.mktemp("ops") / "a", keypairs=fixed_keys(1024, 2), solver="fista")


def _get(http, path: str) -> tuple[int, str]:
    try:
        with urllib.request.urlopen(f"http://{http[0]}:{http[1]}{path}", timeout=5) as r:
            return r.status, r.read().decode()
    except urllib.error.HTTPError as exc:
        return exc.code, exc.read().decode()


def _samples(text: str) -> dict[tuple[str, tuple], float]:
    return {(s.name, tuple(sorted(s.labels.items()))): s.value
            for fam in text_string_to_metric_families(text) for s in fam.samples}


def _raw(http, data: bytes) -> bytes:
    with socket.create_connection(http, timeout=5) as s:
        s.sendall(data)
        s.shutdown(socket.SHUT_WR)
        return s.recv(4096)


def test_metrics_parse_and_move_with_the_steps_and_bad_requests_do_no_harm(fleet):
    svc = ServiceThread([fleet.coordinator_dir], http=("127.0.0.1", 0), step_budget_ms=10_000)  # no deadline test
    http = svc.service.http
    # one robot on asyncio (the fallback where uvloop is missing), one on the default
    clients = [PmpcClient(load_robot_store(fleet.robot_dirs[n]), svc.address, event_loop=loop)
               for n, loop in zip(fleet.robot_dirs, ("asyncio", "auto"))]
    try:
        assert [c.event_loop for c in clients] == ["asyncio", event_loop.resolve("auto")]
        assert _get(http, "/healthz") == (200, "ok\n")
        assert _get(http, "/readyz")[0] == 200
        assert all(c.wait_connected(10) for c in clients)
        before = _samples(_get(http, "/metrics")[1])
        ok = ("pmpc_steps_total", (("fleet", "platoon2-robot"), ("outcome", "ok")))
        assert before[ok] == 0.0
        for k in range(3):
            assert all(o.status is LinkStatus.OK for o in step_clients(clients, k))
        # garbage, an unknown path, an oversized head: answered or dropped, never a crash
        assert _raw(http, b"\x16\x03\x01garbage\r\n\r\n").startswith(b"HTTP/1.0 400")
        assert _raw(http, b"GET /nope HTTP/1.0\r\n\r\n").startswith(b"HTTP/1.0 404")
        assert _raw(http, b"GET /" + b"a" * 20000 + b" HTTP/1.0\r\n\r\n").startswith(b"HTTP/1.0 431")
        with socket.create_connection(http, timeout=5):
            pass  # a client that connects and says nothing
        status, text = _get(http, "/metrics")
        assert status == 200
        after = _samples(text)
        fleet_label = (("fleet", "platoon2-robot"),)
        steps = [after[("pmpc_steps_total", fleet_label + (("outcome", o),))] for o in OUTCOMES]
        assert sum(steps) == 3.0 and after[ok] >= 1.0  # ok, or cut by the round clock on a busy machine
        assert after[("pmpc_step_latency_seconds_count", fleet_label)] == 3.0
        assert after[("pmpc_rounds_per_step_count", fleet_label)] == 3.0
        assert after[("pmpc_rounds_per_step_sum", fleet_label)] >= 3.0
        assert after[("pmpc_connected_robots", fleet_label)] == 2.0
        assert after[("pmpc_ready", ())] == 1.0
        assert after[("pmpc_event_loop_info", (("kind", "asyncio"),))] == 1.0  # ServiceThread's loop
        assert after[("pmpc_refused_connections_total", (("fleet", "unknown"),))] == 0.0
        # a peer that is not TLS is refused and counted
        with socket.create_connection(("127.0.0.1", svc.service.port), timeout=5) as s:
            s.sendall(b"GET / HTTP/1.0\r\n\r\n")
            s.recv(100)
        refused = _samples(_get(http, "/metrics")[1])
        assert refused[("pmpc_refused_connections_total", (("fleet", "unknown"),))] == 1.0
        assert _get(http, "/healthz")[0] == 200
    finally:
        for c in clients:
            c.close()
        svc.stop()
