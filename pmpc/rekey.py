"""Re-keying one robot (run by the fleet owner): ``pmpc provision --rekey ROBOT``.

Why: every robot has its own Paillier key, so a robot whose
store may be known to someone else (stolen, lost, a board sent for repair)
can be given a new key alone. The fleet owner, holding the fleet file and
the fleet CA of the first provisioning, makes:

- a new Paillier key and X25519 key for the robot, and a key statement
  with the next serial, signed by the fleet CA
  (:mod:`pmpc.crypto.key_statement`);
- the robot's blocks of ``[[eta H_mu]]`` encrypted under the new key (the
  other robots' blocks are left byte for byte as they are);
- the robot's new key store (its new key, new TLS client certificate, new
  ``T_j^-1``; the old store is removed: its key is retired);
- the bundle update: ``keys.json`` and ``columns.bin`` in ``OUT/coordinator``,
  re-signed in its manifest. Copy that folder over the coordinator's and
  send the coordinator SIGHUP: it puts the new key in force between two
  steps, tells the other robots (``KeyUpdate``, verified against the fleet
  CA by each robot) and drops the robot's old connection; its old key's
  fingerprint is refused at Join from then on.

The other robots' stores are not touched: they learn the new key from the
signed statement the coordinator relays, and derive their new pair key with
the robot from it. A coordinator cannot hand them the retired key back: a
robot never goes below the serial it knows.
"""

from __future__ import annotations

import shutil
from dataclasses import dataclass
from pathlib import Path

from pmpc.errors import UserError

__all__ = ["RekeyResult", "rekey"]


@dataclass(frozen=True)
class RekeyResult:
    robot: str
    serial: int
    old_fingerprint: str
    new_fingerprint: str
    store: Path
    bundle: Path
    columns_replaced: int

    def summary(self) -> str:
        return "\n".join([
            f"robot        {self.robot}: new key, serial {self.serial}",
            f"retired      {self.old_fingerprint}",
            f"new key      {self.new_fingerprint}",
            f"store        {self.store}  (copy to the robot; its old store is removed)",
            f"bundle       {self.bundle}  ({self.columns_replaced} column ciphertexts re-encrypted, "
            f"keys.json re-signed)",
            "next         copy the bundle folder over the coordinator's and send it SIGHUP "
            "(kill -HUP <pid>): the other robots stay connected"])


def _load_ca(out: Path):
    from pmpc.crypto.tls import Issued, load_cert, load_key

    try:
        return Issued(load_cert(out / "ca" / "ca.pem"), load_key(out / "ca" / "ca.key"))
    except (OSError, ValueError) as exc:
        raise UserError(f"{out / 'ca'}: cannot load the fleet CA (ca.pem, ca.key) that signed this fleet: "
                        f"{exc}") from None


def _bundle_facts(bundle):
    """Robot names in index order, the layout and the solver, from the bundle (public facts)."""
    import json

    from pmpc.wire.packed import PackedError, PackedLayout

    try:
        robots = sorted(bundle.info["robots"], key=bundle.info["robots"].get)
        layout = PackedLayout.from_dict(json.loads(bundle.read(str(bundle.info["layout"])).decode()))
        return robots, layout, str(bundle.info["solver"]["name"])
    except (KeyError, TypeError, ValueError, PackedError) as exc:
        raise UserError(f"{bundle.directory}: bundle facts are malformed: {exc}") from None


def _check_same_fleet(fleet, bundle, layout, robots, bundle_layout) -> None:
    if fleet.name != bundle.fleet_id or list(fleet.robots) != robots:
        raise UserError(f"the fleet file names fleet {fleet.name!r} with robots {list(fleet.robots)}, the bundle "
                        f"{bundle.fleet_id!r} with {robots}")
    if layout != bundle_layout:
        raise UserError("the fleet file's QP no longer packs to the bundle's layout (its controller or robots "
                        "changed since provisioning): provision the fleet again instead")


def rekey(fleet_path: Path | str, out: Path | str, robot: str, *, passphrase: str | None = None,
          keypair=None, workers: int = 2) -> RekeyResult:
    """Give ``robot`` of the fleet provisioned in ``out`` a new key (see the module docstring).

    ``keypair`` (a phe key pair) is for tests.
    """
    from pmpc.control.qp import build_qp
    from pmpc.crypto.key_statement import sign_statement
    from pmpc.crypto.keystore import (add_bundle_files, bundle_statements_doc, format_fingerprint, load_bundle,
                                      write_robot_store)
    from pmpc.crypto.paillier_raw import RawPrivateKey
    from pmpc.crypto.sealed import new_x25519
    from pmpc.packing import encrypt_columns, plan_qp_layout
    from pmpc.provision import _load_fleet, _model_doc, _params, generate_keys, robot_tls, tracking_inverses
    from pmpc.wire.packed import key_fingerprint

    out = Path(out)
    fleet = _load_fleet(Path(fleet_path))
    bundle = load_bundle(out / "coordinator")  # verifies digests, the CA and every key statement
    robots, bundle_layout, solver = _bundle_facts(bundle)
    if robot not in robots:
        raise UserError(f"--rekey {robot!r}: not a robot of fleet {bundle.fleet_id!r} ({', '.join(robots)})")
    index = robots.index(robot)
    qp = build_qp(_params(fleet))
    layout = plan_qp_layout(qp, bundle.key_bits)
    _check_same_fleet(fleet, bundle, layout, robots, bundle_layout)
    ca = _load_ca(out)
    pk, sk = keypair if keypair is not None else generate_keys(1, bundle.key_bits, workers=1)[0]
    key = RawPrivateKey(pk, sk)
    try:
        if key.key_bits != bundle.key_bits:
            raise UserError(f"the new key has {key.key_bits} bits, the fleet's keys {bundle.key_bits}")
        fresh = encrypt_columns(qp, key, layout, workers, owner=index)  # the robot's blocks only
        records = _merge_columns(bundle, layout, fresh, index)
        inverses = tracking_inverses(key, layout, fresh)
    finally:
        key.close()
    old = bundle.keys[index]
    x_private, x_public = new_x25519()
    serial = bundle.keys.epoch + 1
    statement = sign_statement(ca.key, fleet_id=bundle.fleet_id, robot=robot, index=index, n=int(pk.n),
                               x25519=x_public, serial=serial)
    statements = tuple(statement if i == index else bundle.keys[i].blob for i in range(fleet.vehicles))
    tls = robot_tls(ca, bundle.fleet_id, robot)
    store = _replace_store(out / "robots" / robot, lambda d: write_robot_store(
        d, sk, robot=robot, fleet_id=bundle.fleet_id, passphrase=passphrase, tls=tls,
        model=_model_doc(qp, index, fleet, solver, layout, inverses), x25519_private=x_private,
        statements=statements))
    add_bundle_files(bundle.directory, {str(bundle.info["columns"]["file"]): b"".join(records),
                                        "keys.json": bundle_statements_doc(bundle, statements)})
    return RekeyResult(robot, serial, format_fingerprint(old.fingerprint),
                       format_fingerprint(key_fingerprint(int(pk.n))), store, bundle.directory, len(fresh))


def _merge_columns(bundle, layout, fresh: list[bytes], index: int) -> list[bytes]:
    """The bundle's column records with robot ``index``'s blocks' replaced by ``fresh`` (in order)."""
    from pmpc.wire.packed import HEADER, ciphertext_bytes

    data = bundle.read(str(bundle.info["columns"]["file"]))
    size = HEADER.size + ciphertext_bytes(layout.key_bits)
    old = [data[k:k + size] for k in range(0, len(data), size)]
    jobs = [b for b, blk in enumerate(layout.blocks) for _ in blk.cols]
    mine = [k for k, b in enumerate(jobs) if layout.blocks[b].owner == index]
    if len(old) != len(jobs) or len(fresh) != len(mine):
        raise UserError(f"{bundle.directory}: columns.bin does not match the layout")
    for k, rec in zip(mine, fresh):
        old[k] = rec
    return old


def _replace_store(directory: Path, write) -> Path:
    """Write the new store beside the old one, then swap: never a half-written store in place."""
    staging = directory.with_name(directory.name + ".new")
    if staging.exists():
        shutil.rmtree(staging)
    write(staging)
    if directory.exists():
        shutil.rmtree(directory)
    staging.rename(directory)
    return directory
