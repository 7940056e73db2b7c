"""``pmpc provision``: the fleet owner's one-off set-up (keys, encrypted matrices, PKI).

Writes ``OUT/coordinator`` (public bundle for the untrusted coordinator),
``OUT/robots/<name>`` (each robot's key store: private key, model slice,
TLS client identity) and ``OUT/ca`` (fleet CA; its key stays with the
owner). The passphrase that seals the robots' stores comes from
``--passphrase-file``, never from a command-line value.

Every robot gets its own Paillier key. ``--rekey ROBOT`` gives one robot of
a fleet provisioned in ``--out`` a new key (its store lost or stolen): it
writes the robot's new key store and updates ``OUT/coordinator``; copy that
folder over the running coordinator's and send it SIGHUP, and the other
robots carry on with the new key without being touched.
"""

from __future__ import annotations

import argparse
from pathlib import Path

from pmpc.errors import UserError

NAME = "provision"
HELP = "provision a fleet: Paillier keys, encrypted QP bundle, robot key stores, fleet PKI"
DESCRIPTION = __doc__


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--fleet", required=True, metavar="FLEET",
                        help="fleet YAML file or bundled name (e.g. platoon4-robot, as pmpc sim takes it)")
    parser.add_argument("--out", type=Path, required=True, metavar="DIR", help="output directory")
    parser.add_argument("--key-bits", type=int, default=2048, help="Paillier modulus size (default 2048)")
    parser.add_argument("--passphrase-file", type=Path, metavar="FILE",
                        help="seal the robots' private keys and models with this file's passphrase")
    parser.add_argument("--server-name", action="append", default=[], metavar="NAME",
                        help="extra DNS name of the coordinator for its certificate (repeatable)")
    parser.add_argument("--server-ip", action="append", default=[], metavar="IP",
                        help="extra IP address of the coordinator for its certificate (repeatable)")
    from pmpc.dualstep import DEFAULT_SOLVER, SOLVER_NAMES

    parser.add_argument("--solver", default=DEFAULT_SOLVER, choices=SOLVER_NAMES,
                        help=f"dual solver the coordinator runs (default {DEFAULT_SOLVER}, as pmpc demo)")
    parser.add_argument("--force", action="store_true", help="overwrite a non-empty output directory")
    parser.add_argument("--rekey", metavar="ROBOT",
                        help="give ROBOT of the fleet provisioned in --out a new key (new store, bundle update; "
                             "needs --out's ca/ and coordinator/)")


def run(args: argparse.Namespace) -> int:
    from hw_config import resolve
    from pmpc.provision import provision

    fleet = resolve(args.fleet, "fleets")  # an unknown name is a ConfigError (a UserError): one line, exit 2

    passphrase = None
    if args.passphrase_file is not None:
        try:
            passphrase = args.passphrase_file.read_text(encoding="utf-8").rstrip("\r\n")
        except (OSError, UnicodeDecodeError) as exc:
            raise UserError(f"{args.passphrase_file}: cannot read passphrase file: {exc}") from None
        if not passphrase:
            raise UserError(f"{args.passphrase_file}: passphrase file is empty")
    if args.rekey is not None:
        from pmpc.rekey import rekey

        if not (args.out / "coordinator").is_dir():
            raise UserError(f"{args.out}: no coordinator/ bundle here: --rekey needs the folder of the first "
                            f"provisioning (pmpc provision --out {args.out})")
        print(rekey(fleet, args.out, args.rekey, passphrase=passphrase).summary())
        return 0
    result = provision(fleet, args.out, key_bits=args.key_bits, passphrase=passphrase,
                       server_names=args.server_name, server_ips=args.server_ip, solver=args.solver,
                       force=args.force)
    print(result.summary())
    return 0
