"""``pmpc keys reservoir``: fill a robot's sealed obfuscator reservoir while it is parked.

Why a separate step: the own key's uniform obfuscators are the largest
crypto item of a driving robot (~0.3 board cores at 10 Hz); computed while
it is parked or charging they cost the mission nothing (docs/robot-cpu.md,
the reservoir). The file is sealed with a key derived from the robot's
Paillier private key, taken whole by ``pmpc onboard`` at start and never
reused (:mod:`pmpc.crypto.reservoir`).
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

from pmpc.crypto.reservoir import DEFAULT_NAME

DESCRIPTION = f"""\
Compute obfuscators for N control periods (one per key per period: 600 per
minute of mission at 10 Hz) under the robot's own key and under each key it
encrypts shares to, of the kinds pmpc onboard draws, and append them to the
sealed reservoir (default STORE/{DEFAULT_NAME}). Run it while the robot is
parked or charging; pmpc onboard takes the file whole when it starts.
Progress goes to stderr; the last line says how long it took and what that
is in board time (this host's CPU time x the profile's crypto factor).

  pmpc keys reservoir --store fleet/robots/r2 --periods 36000
"""


def add_parser(sub, passphrase_env: str) -> None:
    p = sub.add_parser("reservoir", help="precompute sealed obfuscators for N control periods (while parked)",
                       description=DESCRIPTION, formatter_class=argparse.RawDescriptionHelpFormatter,
                       allow_abbrev=False)
    p.add_argument("--store", type=Path, required=True, metavar="DIR", help="the robot's key store")
    p.add_argument("--periods", type=int, required=True, metavar="N",
                   help="control periods to cover (one obfuscator per key per period; 600 = 1 min at 10 Hz)")
    p.add_argument("--reservoir", type=Path, metavar="PATH", help=f"the reservoir file (default STORE/{DEFAULT_NAME})")
    p.add_argument("--own-randomness", choices=("uniform", "short-exponent"), default="uniform",
                   help="the own key's kind, as pmpc onboard is run (default uniform)")
    p.add_argument("--neighbour-randomness", choices=("short-exponent", "full"), default="short-exponent",
                   help="the neighbours' kind, as pmpc onboard is run (default short-exponent)")
    p.add_argument("--robot-cpu", default="tinker-board", metavar="PROFILE",
                   help="the board the time is converted to (default tinker-board; host: this machine's)")
    p.add_argument("--robot-cpu-host-ms", type=float, metavar="MS", help="this host's half decryption, if measured")
    p.add_argument("--passphrase-file", type=Path, metavar="FILE", help=f"file holding the passphrase (else ${passphrase_env})")


def _progress(started: float):
    last = [started]

    def report(done: int, total: int) -> None:
        now = time.monotonic()
        if now - last[0] >= 5.0 or done == total and now - started >= 5.0:
            last[0] = now
            print(f"reservoir: {done}/{total} obfuscators, {now - started:.0f} s", file=sys.stderr, flush=True)
    return report


def crypto_factor(spec: str, host_ms: float | None) -> tuple[float, float]:
    """(crypto factor of ``spec`` on this host, the host's half-decryption ms)."""
    from hw_config.cpu import parse_cpu_spec
    from onboard.cpu_emulation import derive, host_half_decrypt_ms

    profile = parse_cpu_spec(spec, "--robot-cpu")
    host_ms = host_half_decrypt_ms() if host_ms is None else float(host_ms)
    return derive(profile, host_ms)[0], host_ms


def run(args: argparse.Namespace, passphrase: str | None) -> int:
    from pmpc.crypto.keystore import load_robot_store
    from pmpc.errors import UserError
    from onboard.reservoir_fill import fill_reservoir

    if args.periods < 1:
        raise UserError(f"--periods {args.periods}: must be at least 1")
    f_c, host_ms = crypto_factor(args.robot_cpu, args.robot_cpu_host_ms)
    store = load_robot_store(args.store, passphrase)
    path = args.reservoir or args.store / DEFAULT_NAME
    res = fill_reservoir(store, path, args.periods, own_randomness=args.own_randomness,
                         neighbour_randomness=args.neighbour_randomness, progress=_progress(time.monotonic()))
    print(f"reservoir: {path}: added {args.periods} per key x {res.keys} keys in {res.wall_s:.1f} s "
          f"({res.cpu_s:.1f} s CPU here, {res.cpu_s * f_c:.1f} s of {args.robot_cpu} board time at crypto "
          f"x{f_c:.2f}, host half decryption {host_ms:.2f} ms); {res.total} obfuscators in the file")
    return 0
