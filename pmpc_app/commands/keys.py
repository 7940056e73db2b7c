"""``pmpc keys show|check DIR``: inspect a robot key store or coordinator bundle;
``pmpc keys reservoir``: fill its sealed obfuscator reservoir (while parked).

``show`` reads only public metadata and never prints a secret; ``check``
loads everything (digests, fingerprints, passphrase, p*q == n, TLS
certificate against its key) and exits 2 on the first problem. The
passphrase comes from ``--passphrase-file`` or ``PMPC_KEY_PASSPHRASE``,
never from a command-line value (it would show in ``ps``).
"""

from __future__ import annotations

import argparse
import os
from pathlib import Path

from pmpc.errors import UserError
from pmpc_app.commands import keys_reservoir

NAME = "keys"
HELP = "show or check a robot key store or coordinator bundle, fill its obfuscator reservoir"
DESCRIPTION = __doc__
PASSPHRASE_ENV = "PMPC_KEY_PASSPHRASE"


SHOW_DESCRIPTION = """\
Print a robot key store's (or a coordinator bundle's) public facts: robot and
fleet, key fingerprint, key size, creation time, whether it is sealed with a
passphrase, its TLS files, and any permission problem. A store's metadata
only (a bundle's file digests are verified too): it needs no passphrase and
prints no secret.

  pmpc keys show fleet/robots/r2
  pmpc keys show fleet/coordinator
"""

CHECK_DESCRIPTION = f"""\
Load a robot key store (or a coordinator bundle) completely, as pmpc onboard
does: file digests and fingerprints, the passphrase if it is sealed, p*q == n,
the TLS certificate against its key and robot. Prints one ok line, or the
first problem and exits 2. The passphrase comes from --passphrase-file or
${PASSPHRASE_ENV}, never from a command-line value (it would show in ps).

  pmpc keys check fleet/robots/r2 --passphrase-file pw.txt
"""


def add_arguments(parser: argparse.ArgumentParser) -> None:
    sub = parser.add_subparsers(dest="keys_command", metavar="ACTION", required=True)
    raw = argparse.RawDescriptionHelpFormatter
    show = sub.add_parser("show", help="print fingerprint, key size, creation time, owner (no secrets)",
                          description=SHOW_DESCRIPTION, formatter_class=raw)
    show.add_argument("directory", type=Path, metavar="DIR", help="a robot key store or coordinator bundle")
    check = sub.add_parser("check", help="load the store fully and report problems (exit 2 on error)",
                           description=CHECK_DESCRIPTION, formatter_class=raw,
                           allow_abbrev=False)  # "--passphrase VALUE" must not match the file flag
    check.add_argument("directory", type=Path, metavar="DIR", help="a robot key store or coordinator bundle")
    check.add_argument("--passphrase-file", type=Path, metavar="FILE",
                       help=f"file holding the passphrase (else ${PASSPHRASE_ENV})")
    keys_reservoir.add_parser(sub, PASSPHRASE_ENV)


def run(args: argparse.Namespace) -> int:
    if args.keys_command == "reservoir":
        return keys_reservoir.run(args, _passphrase(args))
    directory: Path = args.directory
    if (directory / "manifest.json").exists() and not (directory / "meta.json").exists():
        return _bundle(directory, args.keys_command)
    if args.keys_command == "show":
        return _show(directory)
    return _check(directory, _passphrase(args))


def _passphrase(args: argparse.Namespace) -> str | None:
    if args.passphrase_file is not None:
        try:
            return args.passphrase_file.read_text(encoding="utf-8").rstrip("\r\n")
        except (OSError, UnicodeDecodeError) as exc:
            raise UserError(f"{args.passphrase_file}: cannot read passphrase file: {exc}") from None
    return os.environ.get(PASSPHRASE_ENV)


def _show(directory: Path) -> int:
    from pmpc.crypto.keystore import read_store_info

    info = read_store_info(directory)
    problems = info.permission_problems()
    rows = [("store", str(info.directory)), ("robot", info.robot), ("fleet", info.fleet_id),
            ("fingerprint", info.fingerprint_text), ("key size", f"{info.key_bits} bits"),
            ("created", info.created), ("encrypted", "yes (scrypt + AES-256-GCM)" if info.encrypted else "no"),
            ("tls", ", ".join(f"{k}={v}" for k, v in sorted(info.tls.items())) or "none"),
            ("permissions", "ok (secret files 0600)" if not problems else f"{len(problems)} problem(s)")]
    for key, value in rows:
        print(f"{key:12s} {value}")
    for line in problems:
        print(f"  {line}")
    return 0


def _check(directory: Path, passphrase: str | None) -> int:
    from pmpc.crypto.keystore import KeyStoreError, load_robot_store

    store = load_robot_store(directory, passphrase)
    if "cert" in store.tls_paths and "key" in store.tls_paths:
        problem = _tls_problem(store.tls_paths["cert"], store.tls_paths["key"], store.info.robot, store.tls_password)
        if problem:
            raise KeyStoreError(problem)
    print(f"ok: {store.info.directory}: robot {store.info.robot} of fleet {store.info.fleet_id}, "
          f"{store.info.key_bits}-bit key {store.info.fingerprint_text}")
    return 0


def _tls_problem(cert_path: Path, key_path: Path, robot: str, password: bytes | None = None) -> str | None:
    from cryptography.hazmat.primitives import serialization

    from pmpc.crypto.tls import load_cert, load_key

    try:
        cert, key = load_cert(cert_path), load_key(key_path, password)
    except ValueError as exc:
        return f"{cert_path}: cannot parse TLS certificate or key: {exc}"
    fmt = (serialization.Encoding.DER, serialization.PublicFormat.SubjectPublicKeyInfo)
    if cert.public_key().public_bytes(*fmt) != key.public_key().public_bytes(*fmt):
        return f"{cert_path}: certificate does not belong to {key_path}"
    cns = [a.value for a in cert.subject if a.oid.dotted_string == "2.5.4.3"]
    if cns != [robot]:
        return f"{cert_path}: certificate CN {cns} is not the store's robot {robot!r}"
    return None


def _bundle(directory: Path, action: str) -> int:
    from pmpc.crypto.keystore import format_fingerprint, load_bundle

    bundle = load_bundle(directory)  # verifies every digest, also for show
    print(f"{'bundle':12s} {bundle.directory}")
    print(f"{'fleet':12s} {bundle.fleet_id}")
    print(f"{'fingerprint':12s} {format_fingerprint(bundle.fingerprint)}  (fleet CA)")
    print(f"{'key size':12s} {bundle.key_bits} bits, one key per robot (key epoch {bundle.keys.epoch})")
    for i, st in sorted(bundle.keys.statements.items()):
        print(f"{'robot':12s} {st.robot:10s} serial {st.serial}  {format_fingerprint(st.fingerprint)}")
    print(f"{'created':12s} {bundle.created}")
    print(f"{'files':12s} {len(bundle.files)} (digests ok)")
    if action == "check":
        print("ok")
    return 0
