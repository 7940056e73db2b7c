"""Fleet provisioning (run by the trusted fleet owner): keys, encrypted matrices, PKI.

``provision(fleet_yaml, out)`` builds the fleet's platoon QP, generates the
Paillier key pair, plans the packed layout and encrypts ``eta H_mu`` by
column blocks (the same code paths as the in-process engine:
:func:`pmpc.packing.plan_qp_layout`, :func:`pmpc.packing.encrypt_columns`),
creates the fleet CA with the coordinator's server certificate and one
client certificate per robot, and writes::

    OUT/coordinator/   bundle: public key, columns.bin, layout.json, fleet
                       facts in the manifest (fleet id, robot name -> index,
                       solver, period), tls/{ca,server}.pem, tls/server.key
    OUT/robots/<name>/ robot key store: private key, model slice
                       (model.json, version 2: see below), pair keys
                       (pairkeys.json: the AEAD keys it shares with its
                       neighbours for sealed contribution randomness,
                       :mod:`pmpc.crypto.sealed`), tls/{cert,key,ca}.pem
    OUT/ca/            ca.pem and ca.key (0600): never copied elsewhere

The coordinator bundle holds nothing plaintext-private: no ``H_mu``, no
``G``, no set-point, ``d_safe`` or ``v_platoon``, no pair key, not even ``eta`` (it is
folded into the encrypted columns and the robots' contributions, so the
coordinator does not need it). ``columns.bin`` is a sequence of
fixed-size packed ciphertext records (header + value) and nothing else.

A robot's model slice holds its own things only: its slice of
the QP (``G``, ``H_inv``, ``E_cols``, ``F_vel``, set-point, the leader's cap),
the loop parameters its onboard stack reads (:data:`OWN_KEYS`: horizon,
``dt``, ``delta``, its ``d_safe``, follow margin and fallback speed), the
fleet-wide ``eta`` and ``mu_max``, the public layout and robot names, and
in half mode ``T_j^-1 mod p^2`` for every column of its own blocks
(:func:`tracking_inverses`). No ciphertext (decrypted with the robot's key,
the columns gave ``eta H_mu`` on its rows and from them its predecessor's
``H^-1`` and weights) and no other robot's parameter
(``tests/test_keystore_minimal.py`` searches every store for both). What a
robot can still *infer* from the protocol's public values is in
docs/threat-model.md.

The robot's side of the model file is parsed back by :func:`robot_model`
(one definition for writer and reader); a version-1 slice is refused.
"""

from __future__ import annotations

import json
import math
import shutil
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Mapping, Sequence

import numpy as np

from pmpc.dualstep import DEFAULT_SOLVER
from pmpc.errors import UserError

__all__ = ["ProvisionResult", "RobotModel", "provision", "robot_model", "fleet_server_name", "own_records",
           "robot_tls", "tracking_inverses", "SOLVER_FLAGS", "DEFAULT_SOLVER", "COLUMNS_FILE", "LAYOUT_FILE", "MODEL_FORMAT",
           "MODEL_VERSION", "OWN_KEYS"]

COLUMNS_FILE = "columns.bin"
LAYOUT_FILE = "layout.json"
MODEL_FORMAT = "pmpc-robot-model"
#: Version 2: no column ciphertexts, no fleet-wide ``controller`` dict.
MODEL_VERSION = 2
#: The ``own`` section of a robot's model: what its own control loop reads
#: (onboard/runtime.py: supervisor margins, fallback, follower set-point rule).
#: Its set-point and (leader) speed cap are in the slice (``v_set``, ``v_cap``).
OWN_KEYS = ("horizon", "dt_s", "delta", "d_safe_m", "follow_margin_mps", "fallback_v_mps")
#: Public facts of each solver the coordinator needs (it may not import pmpc.control).
SOLVER_FLAGS = {"pgs": (False, False), "fista": (True, False), "fista-carry": (True, True)}


def fleet_server_name(fleet_id: str) -> str:
    """The TLS server name (SNI and certificate SAN) robots of ``fleet_id`` use.

    One coordinator port serves several fleets; the SNI tells it which
    fleet's certificate to present before any client certificate is seen.
    """
    return f"{fleet_id.lower()}.pmpc"


@dataclass(frozen=True)
class ProvisionResult:
    """Where things went, and the public facts to print."""

    out: Path
    fleet_id: str
    fingerprint: str
    key_bits: int
    vehicles: int
    n_mu: int
    ciphertexts: int
    coordinator_dir: Path
    robot_dirs: dict[str, Path]
    ca_dir: Path
    mode: str

    def summary(self) -> str:
        lines = [f"fleet        {self.fleet_id} ({self.vehicles} robots, {self.n_mu} duals)",
                 f"fingerprint  {self.fingerprint}  (fleet CA)",
                 f"key          {self.key_bits}-bit Paillier, layout mode {self.mode}, "
                 f"{self.ciphertexts} encrypted column blocks",
                 f"coordinator  {self.coordinator_dir}  (public material only; copy to the cloud host)",
                 f"fleet CA     {self.ca_dir}  (keep offline: ca.key signs robot identities)"]
        lines += [f"robot        {name:10s} {path}" for name, path in self.robot_dirs.items()]
        return "\n".join(lines)


# --------------------------------------------------------------------------- model slice

@dataclass(frozen=True)
class RobotModel:
    """A robot's private model slice as loaded from its key store."""

    index: int
    fleet_id: str
    names: tuple[str, ...]
    solver: str
    eta: float
    delta: float
    dt: float
    mu_max: float
    slice: Any           # pmpc.control.qp.RobotSlice
    layout: Any          # pmpc.wire.packed.PackedLayout
    #: This robot's own loop parameters (:data:`OWN_KEYS`), nothing of another robot's.
    own: dict[str, Any]
    #: ``(block, j) -> T_j^-1 mod p^2`` for the columns of this robot's own blocks
    #: (half-mode layouts only; empty otherwise): what its trackers are built from.
    inverses: dict[tuple[int, int], int] = field(default_factory=dict)

    @property
    def vehicles(self) -> int:
        return len(self.names)

    @property
    def leader(self) -> bool:
        return self.index == 0

    def local_state(self, gap: float | None, speed: float) -> np.ndarray:
        """``s_i``: ``[v, 1]`` for the leader, ``[gap, v, 1]`` for a follower."""
        if self.leader:
            return np.array([float(speed), 1.0])
        if gap is None:
            raise ValueError("a follower's local state needs its gap")
        return np.array([float(gap), float(speed), 1.0])


def own_records(layout, index: int, records: Sequence[bytes]) -> list[bytes]:
    """The column records of robot ``index``'s own blocks (``records`` in layout order)."""
    jobs = [(b, j) for b, blk in enumerate(layout.blocks) for j in blk.cols]
    own = set(layout.blocks_of(index))
    return [rec for (b, _), rec in zip(jobs, records) if b in own]


def tracking_inverses(key, layout, records: Sequence[bytes]) -> list[dict[str, Any]]:
    """``T_j^-1 mod p^2`` of each column record given, under the blocks' OWNER's key.

    ``key`` (a :class:`pmpc.crypto.paillier_raw.RawPrivateKey`) must be the
    key the records' block is encrypted under: its owner's. The robot tracks
    its results' randomness (:mod:`pmpc.crypto.tracked`), which needs only
    these inverses. The ciphertexts themselves would be more: decrypted with
    the robot's key they give ``eta H_mu`` on its rows, which couple to its
    predecessor's private model (the leader's ``H^-1`` rows and weights
    can be rebuilt from them), so a key store never carries them. Only
    half-mode layouts are tracked: full mode gets none.
    """
    from pmpc.crypto.keystore import int_to_b64
    from pmpc.crypto.tracked import column_inverse
    from pmpc.wire.packed import KIND_COLUMN, PackedCiphertext

    if layout.mode != "half":
        return []
    out = []
    for rec in records:
        ct = PackedCiphertext.from_bytes(rec, int(key.n), layout, KIND_COLUMN)
        out.append({"block": ct.block, "column": ct.index, "t_inv": int_to_b64(int(column_inverse(key, ct.value)))})
    return out


def _own_params(fleet, index: int) -> dict[str, Any]:
    """The robot's own loop parameters (:data:`OWN_KEYS`): no other robot's, no fleet-wide set."""
    c, p = fleet.controller, fleet.params_of(index)
    return {"horizon": c.horizon, "dt_s": c.dt_s, "delta": c.delta, "d_safe_m": p.d_safe_m,
            "follow_margin_mps": p.follow_margin_mps, "fallback_v_mps": p.fallback_v_mps}


def _model_doc(qp, index: int, fleet, solver: str, layout, inverses: Sequence[Mapping[str, Any]]) -> dict[str, Any]:
    sl = qp.robot_slice(index)
    return {"format": MODEL_FORMAT, "version": MODEL_VERSION, "index": index, "fleet_id": fleet.name,
            "names": list(fleet.robots), "vehicles": fleet.vehicles, "solver": solver,
            "own": _own_params(fleet, index), "eta": float(qp.eta), "mu_max": qp.params.mu_max,
            "slice": {"G": sl.G.tolist(), "H_inv": sl.H_inv.tolist(), "E_cols": sl.E_cols.tolist(),
                      "F_vel": sl.F_vel.tolist(), "v_set": sl.v_set,
                      "cap_rows": None if sl.cap_rows is None else sl.cap_rows.tolist(), "v_cap": sl.v_cap},
            "layout": layout.to_dict(), "tracking": list(inverses)}


def _inverses(doc: Mapping[str, Any], layout, index: int) -> dict[tuple[int, int], int]:
    """Parse ``tracking``: exactly the columns of the robot's own blocks, in half mode."""
    from pmpc.crypto.keystore import b64_to_int

    out = {(int(e["block"]), int(e["column"])): b64_to_int(e["t_inv"]) for e in doc.get("tracking") or ()}
    want = {(b, j) for b in layout.blocks_of(index) for j in layout.blocks[b].cols} if layout.mode == "half" else set()
    if set(out) != want:
        raise ValueError("tracking holds other columns than the robot's own blocks'")
    return out


def robot_model(doc: Mapping[str, Any]) -> RobotModel:
    """Parse a key store's model slice; :class:`UserError` on a malformed one."""
    from pmpc.control.qp import RobotSlice
    from pmpc.wire.packed import PackedError, PackedLayout

    if doc.get("format") == MODEL_FORMAT and doc.get("version") != MODEL_VERSION:
        raise UserError(f"robot model slice is version {doc.get('version')!r}, this pmpc reads version "
                        f"{MODEL_VERSION}: re-provision the fleet (pmpc provision)")
    try:
        if doc.get("format") != MODEL_FORMAT:
            raise ValueError(f"format {doc.get('format')!r} is not {MODEL_FORMAT}")
        layout = PackedLayout.from_dict(doc["layout"])
        s = doc["slice"]
        arrays = {k: np.asarray(s[k], dtype=float) for k in ("G", "H_inv", "E_cols", "F_vel")}
        index, names = int(doc["index"]), tuple(str(n) for n in doc["names"])
        own = {k: doc["own"][k] for k in OWN_KEYS}
        N = int(own["horizon"])
        if not 0 <= index < len(names):
            raise ValueError("index out of range")
        if arrays["G"].shape != (layout.n_mu, 2 if index == 0 else 3) or arrays["H_inv"].shape != (N, N) \
                or arrays["E_cols"].shape != (layout.n_mu, N) or arrays["F_vel"].shape != (N,):
            raise ValueError("slice arrays have the wrong shapes")
        cap_rows = None if s.get("cap_rows") is None else np.asarray(s["cap_rows"], dtype=float)
        if cap_rows is not None and cap_rows.shape != (layout.n_mu,):
            raise ValueError("slice cap_rows has the wrong shape")
        v_cap = None if s.get("v_cap") is None else float(s["v_cap"])
        sl = RobotSlice(index=index, v_set=float(s["v_set"]), cap_rows=cap_rows, v_cap=v_cap, **arrays)
        mu_max = math.inf if doc.get("mu_max") is None else float(doc["mu_max"])
        if not mu_max > 0:
            raise ValueError("mu_max must be > 0")
        eta, delta, dt = float(doc["eta"]), float(own["delta"]), float(own["dt_s"])
        if not all(math.isfinite(v) and v > 0 for v in (eta, delta, dt, float(own["d_safe_m"]))) \
                or not all(np.all(np.isfinite(a)) for a in arrays.values()):  # NaN would only fail mid-run
            raise ValueError("eta, delta, dt_s and d_safe_m must be finite and > 0, the slice arrays finite")
        return RobotModel(index, str(doc["fleet_id"]), names, str(doc["solver"]), eta, delta, dt, mu_max, sl,
                          layout, own, _inverses(doc, layout, index))
    except (KeyError, TypeError, ValueError, AttributeError, PackedError) as exc:
        raise UserError(f"robot model slice is malformed: {exc}") from None


# --------------------------------------------------------------------------- provisioning

def _check_out(out: Path, force: bool) -> None:
    if out.exists() and not out.is_dir():
        raise UserError(f"{out}: exists and is not a directory")
    if out.is_dir() and any(out.iterdir()):
        if not force:
            raise UserError(f"{out}: directory is not empty (use --force to overwrite its "
                            f"coordinator/, robots/ and ca/)")
        for sub in ("coordinator", "robots", "ca"):
            if (out / sub).is_dir():
                shutil.rmtree(out / sub)


def _load_fleet(fleet_path: Path):
    from hw_config import ConfigError, load_fleet

    try:
        return load_fleet(fleet_path)
    except ConfigError as exc:
        raise UserError(str(exc.issues[0]) if exc.issues else str(exc),
                        lines=[str(i) for i in exc.issues] or None) from None
    except OSError as exc:
        raise UserError(f"{fleet_path}: cannot read fleet file: {exc.strerror}") from None


def _params(fleet):
    from pmpc.control.qp import PlatoonParams

    c = fleet.controller
    own = [fleet.params_of(i) for i in range(fleet.vehicles)]
    # Deployed fleets use soft constraints (dual box 0 <= mu <= mu_max): a
    # measured gap below d_safe must not make the dual explode (see PlatoonParams).
    # mu_max scales with the fleet-wide default d_safe (no robot's own value).
    # Each robot's weights, set-point, d_safe and headway only enter its own slice.
    return PlatoonParams(vehicles=fleet.vehicles, horizon=c.horizon, dt=c.dt_s, q_lead=c.q_lead,
                         q_follow=c.q_follow, r=c.r, v_lead=c.v_lead, v_follow=c.v_follow,
                         v_platoon=own[0].v_cap, d_safe=c.d_safe_m, delta=c.delta, headway=c.headway_s,
                         q_each=tuple(p.q for p in own), r_each=tuple(p.r for p in own),
                         v_set_each=tuple(p.v_set for p in own), d_safe_each=tuple(p.d_safe_m for p in own),
                         headway_each=tuple(p.headway_s for p in own)).soft()


def robot_tls(ca, fleet_id: str, robot: str) -> dict[str, bytes]:
    """A robot's TLS identity for its key store: a client certificate from the fleet CA, its key, the CA."""
    from pmpc.crypto.tls import cert_pem, issue_client_cert, key_pem

    client = issue_client_cert(ca, fleet_id, robot)
    return {"cert": cert_pem(client.cert), "key": key_pem(client.key), "ca": cert_pem(ca.cert)}


def _pki(fleet, server_names: Sequence[str], server_ips: Sequence[str]):
    from pmpc.crypto.tls import cert_pem, create_ca, issue_server_cert, key_pem

    ca = create_ca(fleet.name)
    names = [fleet_server_name(fleet.name), *server_names]
    try:
        server = issue_server_cert(ca, fleet.name, names=names, ips=server_ips)
    except ValueError as exc:
        raise UserError(f"--server-name/--server-ip: {exc}") from None
    pem = {"ca": cert_pem(ca.cert), "ca_key": key_pem(ca.key), "server": cert_pem(server.cert),
           "server_key": key_pem(server.key)}
    return pem, {name: robot_tls(ca, fleet.name, name) for name in fleet.robots}, ca


def _keygen_one(key_bits: int):
    from phe import paillier

    return paillier.generate_paillier_keypair(n_length=key_bits)


def generate_keys(count: int, key_bits: int, workers: int = 2) -> list:
    """One fresh Paillier key pair per robot, in parallel processes (phe's keygen holds the GIL)."""
    if workers <= 1 or count <= 1:
        return [_keygen_one(key_bits) for _ in range(count)]
    from concurrent.futures import ProcessPoolExecutor

    with ProcessPoolExecutor(min(workers, count)) as ex:
        return list(ex.map(_keygen_one, [key_bits] * count))


def _statements(fleet, keypairs, x_public: Sequence[bytes], ca_key, serial: int = 0) -> list[bytes]:
    from pmpc.crypto.key_statement import sign_statement

    return [sign_statement(ca_key, fleet_id=fleet.name, robot=name, index=i, n=int(keypairs[i][0].n),
                           x25519=x_public[i], serial=serial) for i, name in enumerate(fleet.robots)]


def provision(fleet_path: Path | str, out: Path | str, *, key_bits: int = 2048,
              passphrase: str | None = None, server_names: Sequence[str] = (),
              server_ips: Sequence[str] = (), solver: str = DEFAULT_SOLVER, force: bool = False,
              keypairs: Sequence | None = None, workers: int = 2) -> ProvisionResult:
    """Provision a fleet (see the module docstring). ``keypairs`` (phe keys, one per robot) is for tests.

    Every robot gets its own Paillier key: block ``b`` is
    encrypted under its owner's key, the others' shares of it too, and the
    fleet owner signs each robot's public keys (:mod:`pmpc.crypto.key_statement`).
    """
    from pmpc.control.qp import build_qp
    from pmpc.crypto.keystore import atomic_write, format_fingerprint, write_bundle, write_robot_store
    from pmpc.crypto.paillier_raw import RawPrivateKey
    from pmpc.crypto.sealed import new_x25519
    from pmpc.packing import encrypt_columns, plan_qp_layout

    out, fleet_path = Path(out), Path(fleet_path)
    if solver not in SOLVER_FLAGS:
        raise UserError(f"unknown solver {solver!r} (choose from {', '.join(SOLVER_FLAGS)})")
    if keypairs is None and not 1024 <= key_bits <= 8192:
        raise UserError(f"--key-bits must be 1024..8192, got {key_bits}")
    fleet = _load_fleet(fleet_path)
    _check_out(out, force)
    qp = build_qp(_params(fleet))
    if keypairs is None:
        keypairs = generate_keys(fleet.vehicles, key_bits, workers)
    elif len(keypairs) != fleet.vehicles:
        raise ValueError(f"{len(keypairs)} key pairs for {fleet.vehicles} robots")
    keys = [RawPrivateKey(pk, sk) for pk, sk in keypairs]
    try:
        if len({k.key_bits for k in keys}) != 1:
            raise ValueError("every robot's key must have the same size")
        layout = plan_qp_layout(qp, keys[0].key_bits)
        columns = encrypt_columns(qp, keys, layout, workers)
        # Each robot's T_j^-1 of its own blocks, under its own key (block b is under its owner's).
        inverses = [tracking_inverses(keys[i], layout, own_records(layout, i, columns))
                    for i in range(fleet.vehicles)]
    finally:
        for k in keys:
            k.close()
    pem, robot_tls, ca = _pki(fleet, server_names, server_ips)
    xkeys = [new_x25519() for _ in fleet.robots]
    statements = _statements(fleet, keypairs, [x[1] for x in xkeys], ca.key)
    accelerated, carry = SOLVER_FLAGS[solver]
    info = {"robots": {name: i for i, name in enumerate(fleet.robots)}, "vehicles": fleet.vehicles,
            "solver": {"name": solver, "accelerated": accelerated, "carry_momentum": carry},
            "step_period_ms": int(round(fleet.controller.dt_s * 1000)),
            "columns": {"file": COLUMNS_FILE, "count": len(columns), "record_bytes": len(columns[0])},
            "layout": LAYOUT_FILE, "server_name": fleet_server_name(fleet.name),
            "tls": {"ca": "tls/ca.pem", "cert": "tls/server.pem", "key": "tls/server.key"}}
    files = {COLUMNS_FILE: b"".join(columns),
             LAYOUT_FILE: (json.dumps(layout.to_dict(), indent=1) + "\n").encode(),
             "tls/server.pem": pem["server"], "tls/server.key": pem["server_key"]}
    bundle = write_bundle(out / "coordinator", tuple(statements), fleet_id=fleet.name, ca_pem=pem["ca"],
                          key_bits=keys[0].key_bits, files=files, info=info)
    robot_dirs = {}
    for i, name in enumerate(fleet.robots):
        robot_dirs[name] = out / "robots" / name
        write_robot_store(robot_dirs[name], keypairs[i][1], robot=name, fleet_id=fleet.name,
                          model=_model_doc(qp, i, fleet, solver, layout, inverses[i]), passphrase=passphrase,
                          tls=robot_tls[name], x25519_private=xkeys[i][0], statements=tuple(statements))
    (out / "ca").mkdir(parents=True, exist_ok=True, mode=0o700)
    atomic_write(out / "ca" / "ca.pem", pem["ca"], mode=0o644)
    atomic_write(out / "ca" / "ca.key", pem["ca_key"], mode=0o600)
    return ProvisionResult(out, fleet.name, format_fingerprint(bundle.fingerprint), keys[0].key_bits,
                           fleet.vehicles, layout.n_mu, len(columns), bundle.directory, robot_dirs,
                           out / "ca", layout.mode)
