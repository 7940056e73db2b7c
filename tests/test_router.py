"""The SNI router: placement validation, the written HAProxy configuration, and HAProxy itself
routing TLS connections by server name without opening them (skipped where haproxy is missing)."""

from __future__ import annotations

import socket
import ssl
import subprocess
import threading
import time
from http.server import BaseHTTPRequestHandler, ThreadingHTTPServer
from pathlib import Path

import pytest
import yaml

from hw_config import ConfigError
from hw_config.placement import load_placement, placement_from_dict
from pmpc_app.router import haproxy_binary, haproxy_config, moves

HAPROXY = haproxy_binary()
needs_haproxy = pytest.mark.skipif(HAPROXY is None, reason="haproxy is not installed (apt-get install haproxy)")


def free_port(host: str = "127.0.0.1") -> int:
    with socket.socket() as s:
        s.bind((host, 0))
        return s.getsockname()[1]


def placement_doc(router_port: int, ports: dict[str, tuple[int, int]]) -> dict:
    return {"kind": "placement", "router": {"listen": f"127.0.0.1:{router_port}"},
            "health": {"inter_ms": 50, "fall": 2, "rise": 1},
            "shards": {"s1": {"address": f"127.0.0.2:{ports['s1'][0]}", "http": f"127.0.0.2:{ports['s1'][1]}"},
                       "s2": {"address": f"127.0.0.3:{ports['s2'][0]}", "http": f"127.0.0.3:{ports['s2'][1]}"}},
            "fleets": {"fleet-a": {"primary": "s1", "standby": "s2"},
                       "fleet-b": {"primary": "s2", "standby": "s1"}}}


def test_placement_errors_name_file_key_and_reason(tmp_path) -> None:
    doc = placement_doc(7443, {"s1": (7443, 9100), "s2": (7443, 9100)})
    doc["shards"]["s2"]["http"] = "127.0.0.3:99999"
    doc["fleets"]["fleet-a"] = {"primary": "s1", "standby": "s1"}
    doc["fleets"]["fleet-b"]["primary"] = "s9"
    doc["fleets"]["fleet-c"] = {"primary": "s1"}
    doc["extra"] = 1
    path = tmp_path / "placement.yaml"
    path.write_text(yaml.safe_dump(doc))
    with pytest.raises(ConfigError) as err:
        load_placement(path)
    issues = {(i.key_path, i.reason.split(" (line")[0]) for i in err.value.issues}
    assert all(i.file == str(path) for i in err.value.issues)
    keys = {k for k, _ in issues}
    assert {"extra", "shards.s2.http", "fleets.fleet-a.standby", "fleets.fleet-c.standby"} <= keys, issues
    doc = placement_doc(7443, {"s1": (7443, 9100), "s2": (7443, 9100)})
    doc["fleets"]["fleet-b"]["primary"] = "s9"
    with pytest.raises(ConfigError) as err:
        placement_from_dict(doc, file="p.yaml")
    assert [str(i) for i in err.value.issues] == ["p.yaml: fleets.fleet-b.primary: no shard 's9' (shards: s1, s2)"]
    doc = placement_doc(7443, {"s1": (7443, 9100), "s2": (7443, 9100)})
    doc["shards"]["s2"]["address"] = doc["shards"]["s1"]["address"]
    with pytest.raises(ConfigError, match="shards.s2.address: 127.0.0.2:7443 is already s1.address"):
        placement_from_dict(doc)


def test_config_has_a_backup_per_fleet_and_a_change_says_what_moves() -> None:
    ports = {"s1": (7443, 9100), "s2": (7443, 9100)}
    old = placement_from_dict(placement_doc(7443, ports))
    text = haproxy_config(old)
    assert "use_backend fleet_fleet-a if { req.ssl_sni -i fleet-a.pmpc }" in text
    assert "server s2 127.0.0.3:7443 check addr 127.0.0.3 port 9100 backup" in text
    assert "on-marked-down shutdown-sessions" in text and "option httpchk GET /readyz" in text
    doc = placement_doc(7443, ports)
    doc["fleets"]["fleet-a"] = {"primary": "s2", "standby": "s1"}
    doc["fleets"]["fleet-c"] = {"primary": "s1", "standby": "s2"}
    assert moves(old, placement_from_dict(doc)) == ["fleet-a: primary s1 -> s2, standby s2 -> s1",
                                                    "fleet-c: added on s1 (standby s2)"]
    assert moves(old, old) == []


class _Shard:
    """A stand-in shard: a TCP port that answers its own name to whatever arrives (the
    router must pass the ClientHello through, unopened), and an HTTP /readyz."""

    def __init__(self, name: str, host: str, port: int, http_port: int) -> None:
        self.name, self.hellos = name, []
        self.sock = socket.create_server((host, port))
        threading.Thread(target=self._serve, daemon=True).start()
        shard = self

        class Ready(BaseHTTPRequestHandler):
            def do_GET(self) -> None:  # noqa: N802 - http.server's name
                self.send_response(200 if self.path == "/readyz" else 404)
                self.end_headers()

            def log_message(self, *_a) -> None:
                pass

        self.http = ThreadingHTTPServer((host, http_port), Ready)
        threading.Thread(target=self.http.serve_forever, daemon=True).start()
        del shard

    def _serve(self) -> None:
        while True:
            try:
                conn, _ = self.sock.accept()
            except OSError:
                return
            with conn:
                conn.settimeout(5)
                try:
                    self.hellos.append(conn.recv(4096))
                    conn.sendall(self.name.encode())
                except OSError:
                    pass

    def close(self) -> None:
        self.sock.close()
        self.http.shutdown()


def client_hello(server_name: str) -> bytes:
    """The bytes of a real TLS ClientHello carrying ``server_name``."""
    ctx = ssl.create_default_context()
    incoming, outgoing = ssl.MemoryBIO(), ssl.MemoryBIO()
    obj = ctx.wrap_bio(incoming, outgoing, server_hostname=server_name)
    with pytest.raises(ssl.SSLWantReadError):
        obj.do_handshake()
    return outgoing.read()


def _through_router(port: int, data: bytes) -> bytes:
    try:
        s = socket.create_connection(("127.0.0.1", port), timeout=5)
    except ConnectionRefusedError:  # the router is still starting
        return b"not listening"
    with s:
        s.sendall(data)
        try:
            return s.recv(100)
        except ConnectionResetError:
            return b""


@needs_haproxy
def test_haproxy_routes_by_server_name_and_refuses_unknown_names(tmp_path) -> None:
    ports = {s: (free_port(h), free_port(h)) for s, h in (("s1", "127.0.0.2"), ("s2", "127.0.0.3"))}
    router_port = free_port()
    shards = [_Shard("s1", "127.0.0.2", *ports["s1"]), _Shard("s2", "127.0.0.3", *ports["s2"])]
    cfg = tmp_path / "haproxy.cfg"
    cfg.write_text(haproxy_config(placement_from_dict(placement_doc(router_port, ports))))
    proc = subprocess.Popen([HAPROXY, "-db", "-f", str(cfg)], stdout=subprocess.DEVNULL,
                            stderr=open(tmp_path / "haproxy.log", "w"))
    try:
        hello_a, hello_b = client_hello("fleet-a.pmpc"), client_hello("fleet-b.pmpc")
        deadline = time.monotonic() + 10
        while _through_router(router_port, hello_a) != b"s1":
            assert time.monotonic() < deadline, (tmp_path / "haproxy.log").read_text()
            time.sleep(0.1)
        assert _through_router(router_port, hello_b) == b"s2"
        assert _through_router(router_port, client_hello("fleet-z.pmpc")) == b""   # unknown name refused
        assert _through_router(router_port, b"GET / HTTP/1.0\r\n\r\n") == b""    # not TLS: refused
        assert hello_a in shards[0].hellos and hello_b in shards[1].hellos  # passed through, byte for byte
        shards[0].close()   # s1 stops answering its health check: fleet-a goes to its standby
        deadline = time.monotonic() + 5
        while _through_router(router_port, hello_a) != b"s2":
            assert time.monotonic() < deadline
            time.sleep(0.05)
    finally:
        proc.terminate()
        proc.wait(10)
        for s in shards:
            s.close()


def test_without_haproxy_the_demo_says_so_in_one_line(monkeypatch, tmp_path, capsys) -> None:
    from pmpc_app import router
    from pmpc_app.cli import main

    monkeypatch.setattr(router, "haproxy_binary", lambda: None)
    rc = main(["demo", "--realtime", "--coordinators", "2", "--kill-coordinator-at", "10",
               "--out", str(tmp_path / "out")])
    err = capsys.readouterr().err.strip().splitlines()
    assert rc == 2 and len(err) == 1 and "haproxy is not installed" in err[0], err
    assert not (tmp_path / "out").exists()   # found before anything is provisioned or created
