"""``pmpc doctor``: check a robot's set-up and say what is wrong, in plain words."""

from __future__ import annotations

import argparse
import os
import platform
import socket
import stat
import sys
import time
from dataclasses import dataclass
from pathlib import Path

NAME = "doctor"
HELP = "check the serial port, permissions, key store, coordinator reachability and gmpy2"
DESCRIPTION = """\
Runs every check a robot needs before `pmpc onboard` can work and prints one
line per check (ok / WARN / FAIL) with what to do about a failure. Exit code 0
when nothing failed, 1 otherwise.

  --port         the CORE2 serial device exists, is a character device, and this
                 user may read and write it (dialout group); --probe also:
                   - names another process holding the port (husarnet-configurator
                     is the known one), from /proc/*/fd;
                   - asks for the board's topics at the configured baud, and at
                     500000, 525000 and 230400 if nothing answers, and says which does;
                   - tells "Unable to sync" (the board answers but never completes
                     the topic negotiation) from no answer at all;
                   - names the firmware version from what the board announces;
                   - warns about a BatteryState md5 a ROS Noetic host would reject
  --keystore     the key store loads (permissions 0600, fingerprints, passphrase),
                 and holds a model slice and a TLS identity
  --coordinator  TCP reachable, and a TLS 1.3 handshake with this robot's
                 certificate succeeds (skipped with --offline)
  gmpy2          installed, its version, and the time of one half decryption

Mistakes (exit code 2, one line): a --coordinator that is not HOST:PORT, a --port
that does not exist.
"""


@dataclass
class Check:
    name: str
    status: str  # ok | WARN | FAIL
    detail: str


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--robot", help="robot description (hw_config robots/*.yaml)")
    parser.add_argument("--keystore", help="this robot's key store directory")
    parser.add_argument("--coordinator", help="coordinator HOST:PORT")
    parser.add_argument("--port", help="serial device of the CORE2 board (default from --robot)")
    parser.add_argument("--baud", type=int, help="serial baud rate (default from --robot, else 500000)")
    parser.add_argument("--probe", action="store_true", help="open the port and diagnose the board's answer")
    parser.add_argument("--probe-timeout", type=float, default=3.0, metavar="S",
                        help="how long to listen at each baud rate (default 3)")
    parser.add_argument("--offline", action="store_true", help="skip the network checks")
    parser.add_argument("--passphrase-file", help="file holding the key store passphrase")


def _port_checks(port: str, probe: bool, baud: int, timeout_s: float = 3.0) -> list[Check]:
    p = Path(port)
    if not p.exists():
        return [Check("serial port", "FAIL", f"{port} does not exist (is the CORE2 cable in? on the "
                                              "Tinker Board the board is /dev/ttyS1)")]
    st = p.stat()
    if not stat.S_ISCHR(st.st_mode):
        return [Check("serial port", "FAIL", f"{port} is not a character device")]
    if not os.access(port, os.R_OK | os.W_OK):
        return [Check("serial port", "FAIL", f"{port}: no read/write permission for this user; "
                                              "add it to the dialout group (sudo usermod -aG dialout $USER)")]
    checks = [Check("serial port", "ok", f"{port} is a readable and writable character device")]
    if probe:
        from onboard.board_probe import diagnose

        checks += [Check(f.name, f.status, f.detail) for f in diagnose(port, baud, timeout_s)]
    return checks


def _keystore_checks(path: str, passphrase: str | None):
    from pmpc.crypto.keystore import load_robot_store, read_store_info
    from pmpc.errors import UserError

    try:
        info = read_store_info(path)
    except UserError as exc:
        return [Check("key store", "FAIL", str(exc))], None
    problems = info.permission_problems()
    if problems:
        return [Check("key store", "FAIL", "; ".join(problems))], None
    try:
        store = load_robot_store(path, passphrase)
    except UserError as exc:
        return [Check("key store", "FAIL", str(exc))], None
    checks = [Check("key store", "ok", f"robot {info.robot} of fleet {info.fleet_id}, "
                                       f"{info.key_bits}-bit key {info.fingerprint_text[:19]}...")]
    if not store.model:
        checks.append(Check("model slice", "FAIL", "the key store holds no model slice (re-provision)"))
    else:
        checks.append(Check("model slice", "ok", f"robot index {store.model.get('index')} of "
                                                 f"{store.model.get('vehicles')}"))
    return checks, store


def _coordinator_check(addr: str, store) -> Check:
    from pmpc.crypto.tls import client_context

    host, _, port_s = addr.rpartition(":")
    try:
        port = int(port_s)
    except ValueError:
        return Check("coordinator", "FAIL", f"{addr!r} is not HOST:PORT")
    try:
        sock = socket.create_connection((host, port), timeout=3.0)
    except OSError as exc:
        return Check("coordinator", "FAIL", f"cannot reach {addr}: {exc.strerror or exc} (network? firewall?)")
    if store is None or not store.tls_paths:
        sock.close()
        return Check("coordinator", "WARN", f"{addr} reachable; no TLS identity to test the handshake")
    try:
        ctx = client_context(store.tls_paths["ca"], store.tls_paths["cert"], store.tls_paths["key"], store.tls_password)
        with ctx.wrap_socket(sock, server_hostname=host) as tls:
            version = tls.version()
    except OSError as exc:
        return Check("coordinator", "FAIL", f"TLS handshake with {addr} failed: {exc} "
                                            "(wrong fleet CA or expired certificate?)")
    return Check("coordinator", "ok", f"{addr} reachable, {version} handshake with this robot's certificate")


def _gmpy2_check(store) -> Check:
    try:
        import gmpy2
    except ImportError:
        return Check("gmpy2", "FAIL", "not installed: decryption would be ~10x slower "
                                      "(sudo apt install python3-gmpy2)")
    detail = f"gmpy2 {gmpy2.version()}"
    if store is not None:
        from pmpc.crypto.paillier_raw import RawPrivateKey

        key = RawPrivateKey(store.public_key, store.private_key)
        c = key.encrypt(12345)
        key.decrypt_half(c)
        t0 = time.perf_counter()
        for _ in range(5):
            key.decrypt_half(c)
        detail += f", half decryption {(time.perf_counter() - t0) / 5 * 1e3:.2f} ms ({key.key_bits}-bit)"
        key.close()
    return Check("gmpy2", "ok", detail)


def run(args: argparse.Namespace) -> int:
    from pmpc_app.commands._args import host_port, serial_port
    from pmpc.errors import UserError

    if args.coordinator is not None:
        host_port(args.coordinator)
    if args.port:
        serial_port(args.port)
    if args.probe_timeout <= 0:
        raise UserError(f"--probe-timeout must be positive, got {args.probe_timeout:g}")
    checks = [Check("python", "ok", f"{platform.python_version()} on {platform.machine()}")]
    baud, port = 500000, args.port
    if args.robot:
        from hw_config import load_robot

        try:
            robot = load_robot(args.robot)
            port, baud = port or robot.serial_device, robot.serial_baud
            checks.append(Check("robot file", "ok", f"{args.robot} ({robot.name})"))
        except UserError as exc:
            checks.append(Check("robot file", "FAIL", "; ".join(exc.lines)))
    if args.baud:
        baud = args.baud
    if port:
        checks += _port_checks(port, args.probe, baud, args.probe_timeout)
    store = None
    if args.keystore:
        passphrase = Path(args.passphrase_file).read_text().rstrip("\n") if args.passphrase_file else \
            os.environ.get("PMPC_KEY_PASSPHRASE")
        more, store = _keystore_checks(args.keystore, passphrase)
        checks += more
    if args.coordinator and not args.offline:
        checks.append(_coordinator_check(args.coordinator, store))
    checks.append(_gmpy2_check(store))
    width = max(len(c.name) for c in checks)
    for c in checks:
        print(f"{c.status:4s}  {c.name:{width}s}  {c.detail}")
    failed = [c for c in checks if c.status == "FAIL"]
    print(f"{len(failed)} problem(s)" if failed else "all checks passed", file=sys.stderr)
    return 1 if failed else 0
