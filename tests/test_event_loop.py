"""The event loops (pmpc.event_loop): auto, uvloop, asyncio; the CLI's errors; the loop named in reports."""

from __future__ import annotations

import asyncio
import os
import socket
import ssl
import subprocess
import sys
import urllib.request
from pathlib import Path

import pytest

from pmpc import event_loop
from pmpc.crypto.keystore import load_robot_store
from pmpc.crypto.tls import client_context
from pmpc.errors import UserError
from pmpc.provision import fleet_server_name, provision
from pmpc_app.cli import main
from tests.test_coordinator_service import FLEET2, ServiceThread
from tests.test_packed_crypto import fixed_keys

ROOT = Path(__file__).resolve().parents[1]


@pytest.fixture
def no_uvloop(monkeypatch):
    """As if uvloop were not installed: its import raises ImportError."""
    monkeypatch.setitem(sys.modules, "uvloop", None)


async def _kind() -> str:
    return event_loop.loop_kind()


def test_auto_picks_uvloop_where_installed():
    uvloop = pytest.importorskip("uvloop")
    assert event_loop.resolve("auto") == event_loop.resolve("uvloop") == "uvloop"
    assert event_loop.run(_kind()) == event_loop.run(_kind(), "uvloop") == "uvloop"
    loop = event_loop.new_event_loop("auto")
    try:
        assert isinstance(loop, uvloop.Loop) and event_loop.loop_kind(loop) == "uvloop"
    finally:
        loop.close()


def test_asyncio_is_the_standard_loop_and_auto_falls_back_to_it(no_uvloop):
    assert event_loop.run(_kind(), "asyncio") == "asyncio"
    assert event_loop.resolve("auto") == "asyncio" and event_loop.run(_kind()) == "asyncio"
    loop = event_loop.new_event_loop()
    try:
        assert isinstance(loop, asyncio.BaseEventLoop) and event_loop.loop_kind(loop) == "asyncio"
    finally:
        loop.close()


def test_uvloop_asked_for_but_missing_is_a_user_error(no_uvloop):
    with pytest.raises(UserError, match="uvloop package is not installed"):
        event_loop.new_event_loop("uvloop")
    with pytest.raises(ValueError, match="auto, uvloop, asyncio"):
        event_loop.resolve("libuv")


@pytest.mark.parametrize("argv", [
    ["coordinator", "serve", "--bundle", "{t}/missing", "--event-loop", "uvloop"],
    ["onboard", "--robot", "{t}/missing.yaml", "--keystore", "{t}", "--coordinator", "127.0.0.1:1",
     "--event-loop", "uvloop"],
])
def test_the_cli_says_a_missing_uvloop_in_one_line_exit_2(argv, no_uvloop, tmp_path, capsys):
    """Said before any file is read: the missing bundle or robot file is not what is reported."""
    assert main([a.format(t=tmp_path) for a in argv]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and err.startswith(f"pmpc {argv[0]}: error: --event-loop uvloop: "), err
    assert "Traceback" not in err


@pytest.fixture(scope="module")
def fleet(tmp_path_factory):
    return provision(FLEET2, tmp_path_factory.mktemp("loop") / "f", keypairs=fixed_keys(1024, 2))


@pytest.fixture(scope="module")
def bundle(fleet) -> Path:
    return fleet.coordinator_dir


def _handshake_hello_first(address: tuple[str, int], ctx: ssl.SSLContext, server_name: str) -> str:
    """A TLS handshake whose ClientHello is sent the moment TCP connects, as a TLS-passthrough
    router forwards the one it has read; the TLS version agreed."""
    incoming, outgoing = ssl.MemoryBIO(), ssl.MemoryBIO()
    tls = ctx.wrap_bio(incoming, outgoing, server_hostname=server_name)
    with pytest.raises(ssl.SSLWantReadError):
        tls.do_handshake()
    with socket.create_connection(address, timeout=10) as sock:
        sock.sendall(outgoing.read())  # before the server has even accepted the connection
        while True:
            try:
                tls.do_handshake()
                break
            except ssl.SSLWantReadError:
                if outgoing.pending:
                    sock.sendall(outgoing.read())
                data = sock.recv(1 << 16)
                assert data, "the coordinator closed the connection during the handshake"
                incoming.write(data)
        sock.sendall(outgoing.read())
        return tls.version()


@pytest.mark.parametrize("kind", ["asyncio", "uvloop"])
def test_a_client_hello_sent_with_the_connection_is_answered(kind, fleet):
    """The coordinator reads nothing before TLS is in place, on either loop."""
    if kind == "uvloop":
        pytest.importorskip("uvloop")
    svc = ServiceThread([fleet.coordinator_dir], event_loop=kind)
    try:
        t = load_robot_store(next(iter(fleet.robot_dirs.values()))).tls_paths
        ctx = client_context(t["ca"], t["cert"], t["key"])
        name = fleet_server_name("platoon2-robot")
        for _ in range(3):
            assert _handshake_hello_first(("127.0.0.1", svc.service.port), ctx, name) == "TLSv1.3"
    finally:
        svc.stop()


@pytest.mark.parametrize("kind", ["asyncio", "auto"])
def test_the_coordinator_serves_on_the_loop_asked_for_and_says_which(kind, bundle, tmp_path):
    """``--event-loop asyncio`` keeps the fallback working; the kind is in the log line and /metrics."""
    expect = "asyncio" if kind == "asyncio" else event_loop.resolve("auto")
    env = dict(os.environ, PYTHONPATH=str(ROOT))
    log = tmp_path / "log"
    with open(log, "w") as err:
        proc = subprocess.Popen([sys.executable, "-m", "pmpc", "coordinator", "serve", "--bundle", str(bundle),
                                 "--listen", "127.0.0.1:0", "--http", "127.0.0.1:0", "--event-loop", kind],
                                stdout=subprocess.PIPE, stderr=err, text=True, env=env)
    try:
        http = proc.stdout.readline().split()[1]
        assert proc.stdout.readline().startswith("listening 127.0.0.1:")
        with urllib.request.urlopen(f"http://{http}/metrics", timeout=10) as r:
            text = r.read().decode()
        assert f'pmpc_event_loop_info{{kind="{expect}"}} 1.0' in text
    finally:
        proc.terminate()
        assert proc.wait(timeout=20) == 0
    listening = [line for line in log.read_text().splitlines() if "event=listening" in line]
    assert len(listening) == 1 and listening[0].endswith(f" loop={expect}"), listening
    # The fleets' tables were frozen out of the collector's walks before serving (audit off).
    frozen = [line for line in log.read_text().splitlines() if "objects frozen" in line]
    assert len(frozen) == 1 and frozen[0].split("coordinator: ")[1].split()[0].isdigit(), frozen


def test_the_demo_summary_names_the_robots_event_loop():
    from pmpc_app.demo.report import robot_cpu_text

    emu = {"profile": "host", "host_half_ms": 1.6, "board_half_ms": 1.6, "crypto_factor": 1.0,
           "python_factor": 1.0, "method": "none"}
    budget = {"board_cores": 0.1, "busiest_thread": "client", "busiest_board_cores": 0.05}
    cpu = {r: {"emulation": dict(emu, event_loop=k), "budget": budget} for r, k in (("r1", "uvloop"), ("r2", "uvloop"))}
    assert robot_cpu_text({"robot_cpu": cpu}).splitlines()[0].endswith("method none, event loop uvloop")
    cpu["r2"]["emulation"]["event_loop"] = "asyncio"
    assert "event loop asyncio/uvloop" in robot_cpu_text({"robot_cpu": cpu})
    del cpu["r1"]["emulation"]["event_loop"], cpu["r2"]["emulation"]["event_loop"]  # a report without it
    assert "event loop" not in robot_cpu_text({"robot_cpu": cpu})
