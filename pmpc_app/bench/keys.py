"""``pmpc bench --keys``: one key per robot against one key for the fleet, in one run.

Every robot has its own Paillier key. What that costs, measured
side by side on this machine, same problem, same points:

- **keygen**: one key pair vs one per robot (``pmpc provision``'s keygen,
  two processes);
- **offline set-up**: ``pmpc provision`` with the per-robot keys vs with
  one key repeated for every robot (what the fleet had before; the same
  code, so the difference is the keys alone), keygen excluded;
- **iteration**: the in-process engine (:mod:`pmpc_app.engine`, the
  coordinator's map plus the slowest robot's tracked decryption) with
  per-robot keys vs one shared key, on the hardest step's points,
  alternating point by point so both see the same machine state;
- **robot's per-step randomness**: an obfuscator for its own key (CRT,
  it holds the factors), for a neighbour's key (full ``r^n``: it does not),
  and DJN's short-exponent randomness for the neighbour's key (the default),
  each also on the emulated Tinker Board (x the calibrated factor) and as the
  board cores a middle robot's refill takes at 10 Hz;
- **message sizes**: a contribution, a Welcome and a KeyUpdate frame, the
  sealed blob, and the bundle's and a robot store's key files, each
  against protocol version 4 (one key) where it existed.
"""

from __future__ import annotations

import tempfile
import time
from pathlib import Path
from typing import Callable

import numpy as np

__all__ = ["run_keys_bench", "format_report"]


def _timed(fn: Callable[[], object]) -> tuple[object, float]:
    t = time.perf_counter()
    out = fn()
    return out, time.perf_counter() - t


def _median_s(fn: Callable[[], object], reps: int) -> float:
    times = []
    for _ in range(reps):
        times.append(_timed(fn)[1])
    return float(np.median(times))


def _keygen(V: int, key_bits: int) -> tuple[list, dict]:
    from pmpc.provision import generate_keys

    one, t_one = _timed(lambda: generate_keys(1, key_bits, workers=1))
    many, t_many = _timed(lambda: generate_keys(V, key_bits))
    return many, {"keygen_one_s": t_one, "keygen_per_robot_s": t_many}


def _provision(fleet_file: Path, keypairs: list, work: Path) -> dict:
    from pmpc.provision import provision

    shared = [keypairs[0]] * len(keypairs)
    t_shared, t_per, result = [], [], None
    for k in range(3):  # alternating, best of three each: the first run also pays imports
        t_shared.append(_timed(lambda: provision(fleet_file, work / f"shared{k}", keypairs=shared))[1])
        result, t = _timed(lambda: provision(fleet_file, work / f"per{k}", keypairs=keypairs))
        t_per.append(t)
    return {"provision_shared_key_s": min(t_shared), "provision_per_robot_s": min(t_per),
            "provision_ratio": min(t_per) / min(t_shared), "_result": result}


def _iterations(V: int, keypairs: list, iters: int) -> dict:
    """Per-robot vs shared engine on the same points, alternating point by point."""
    from pmpc_app.commands.bench import _problem
    from pmpc_app.engine import Engine

    qp, states, _, ys = _problem(V, True, iters)
    engines = {"shared": Engine(qp, [keypairs[0]], coord_workers=1, pool_size=4),
               "per_robot": Engine(qp, keypairs[:V], coord_workers=1, pool_size=4)}
    try:
        out: dict = {f"offline_{k}_s": e.stats.offline_s + e.stats.pool_fill_s for k, e in engines.items()}
        per_point = {k: [] for k in engines}
        for _ in range(3):  # three fresh steps over the same points: every pass pays its first round
            for e in engines.values():
                e.begin_step(states)
            for y in ys:
                for k, e in engines.items():
                    n0 = len(e.stats.coord_s)
                    e.affine(y)
                    per_point[k].append(e.stats.coord_s[n0] + e.stats.decrypt_s[n0])
        for k, v in per_point.items():
            out[f"iteration_{k}_ms"] = 1e3 * float(np.median(v))
        out["iteration_ratio"] = out["iteration_per_robot_ms"] / out["iteration_shared_ms"]
        out["offline_ratio"] = out["offline_per_robot_s"] / out["offline_shared_s"]
        return out
    finally:
        for e in engines.values():
            e.close()


def _randomness(keypairs: list, reps: int) -> dict:
    from pmpc.crypto.paillier_raw import RawPrivateKey, RawPublicKey
    from pmpc.crypto.short_exp import ShortExponentRandomness

    own = RawPrivateKey(*keypairs[0])
    neighbour = RawPublicKey(keypairs[1][0])
    short = ShortExponentRandomness(neighbour.n)
    try:
        out = {"obfuscator_own_crt_ms": 1e3 * _median_s(own.obfuscator, reps),
               "obfuscator_neighbour_full_ms": 1e3 * _median_s(neighbour.obfuscator, reps),
               "obfuscator_neighbour_short_exp_ms": 1e3 * _median_s(short.obfuscator, reps)}
    finally:
        own.close()
    # A middle robot encrypts two shares a step: its own block's and the robot behind's.
    out["robot_refill_per_step_ms"] = out["obfuscator_own_crt_ms"] + out["obfuscator_neighbour_short_exp_ms"]
    out["robot_refill_per_step_full_ms"] = out["obfuscator_own_crt_ms"] + out["obfuscator_neighbour_full_ms"]
    out["robot_refill_per_step_today_ms"] = 2 * out["obfuscator_own_crt_ms"]
    out.update(_on_the_board(out))
    return out


def _on_the_board(out: dict, period_s: float = 0.1) -> dict:
    """The obfuscator costs on the emulated Tinker Board: host ms x the calibrated factor, and the
    board cores a refill takes at one share of each kind per control period."""
    from hw_config.cpu import CPU_PROFILES
    from onboard.cpu_emulation import derive, host_half_decrypt_ms

    host = host_half_decrypt_ms()
    factor = derive(CPU_PROFILES["tinker-board"], host)[0]
    board = {k.replace("_ms", "_board_ms"): v * factor for k, v in out.items() if k.startswith("obfuscator_")}
    own = board["obfuscator_own_crt_board_ms"]
    return {"host_half_decrypt_ms": host, "tinker_board_crypto_factor": factor, **board,
            "refill_board_cores_full": (own + board["obfuscator_neighbour_full_board_ms"]) / (1e3 * period_s),
            "refill_board_cores_short_exp": (own + board["obfuscator_neighbour_short_exp_board_ms"]) / (1e3 * period_s)}


def _sizes(result, key_bits: int) -> dict:
    """Wire and disk sizes of what changed, against protocol version 4 (one key)."""
    import msgpack

    from pmpc.crypto.keystore import load_bundle
    from pmpc.wire.framing import encode_frame
    from pmpc.wire.messages import (SEALED_OVERHEAD, Contribution, KeyUpdate, Welcome, ciphertext_width,
                                    encode_message, sealed_blob_size)
    from pmpc.wire.messages import _to_wire as _wire

    bundle = load_bundle(result.coordinator_dir)
    width = ciphertext_width(bundle.keys[0].n)
    blobs = [bundle.keys[i].blob for i in range(min(3, len(bundle.keys)))]  # a middle robot's peers
    v4_blob = SEALED_OVERHEAD + (width + 1) // 2

    def frame(msg) -> int:
        return len(encode_frame(encode_message(msg)))

    def v4_frame(msg, drop: int, sealed: tuple[bytes, ...] | None = None) -> int:
        """The same message as version 4 framed it: its fields without the last ``drop``, v4 blobs."""
        body = [4, msg.TYPE] + [_wire(msg, name) for name, _ in msg._SPEC][:len(msg._SPEC) - drop]
        if sealed is not None:
            body[-1] = list(sealed)
        return len(encode_frame(msgpack.packb(body, use_bin_type=True)))

    cts = tuple(int(bundle.keys[0].n) ** 2 - k for k in (3, 5))  # full-width ciphertexts
    contrib = Contribution(fleet_id=bundle.fleet_id, step=1, width=width, ciphertexts=cts,
                           sealed=(b"", bytes(sealed_blob_size(width))), key_epoch=0)
    contrib_v4 = v4_frame(contrib, 1, (b"", bytes(v4_blob)))
    welcome = Welcome(fleet_id=bundle.fleet_id, robot_index=1, slot_counts=(10, 9, 9, 9), ciphertext_width=width,
                      ciphertexts_per_contribution=2, step_period_ms=100, step_budget_ms=80, max_iter_per_step=0,
                      next_step=0, keys=tuple(blobs), key_epoch=0)
    store = result.robot_dirs[next(iter(result.robot_dirs))]
    return {"sealed_blob_bytes": sealed_blob_size(width), "sealed_blob_v4_bytes": v4_blob,
            "contribution_frame_bytes": frame(contrib), "contribution_frame_v4_bytes": contrib_v4,
            "welcome_frame_bytes": frame(welcome),
            "welcome_frame_v4_bytes": v4_frame(welcome, 2),
            "key_update_frame_bytes": frame(KeyUpdate(fleet_id=bundle.fleet_id, keys=tuple(blobs), key_epoch=1)),
            "key_statement_bytes": len(blobs[0]),
            "bundle_keys_json_bytes": (result.coordinator_dir / "keys.json").stat().st_size,
            "robot_keys_json_bytes": (store / "keys.json").stat().st_size,
            "robot_x25519_bytes": sum(p.stat().st_size for p in store.glob("x25519.json*"))}


def run_keys_bench(vehicles: int, key_bits: int, iters: int = 40, reps: int = 20) -> dict:
    """Every figure of the module docstring for a ``vehicles``-robot fleet (robot scale)."""
    from hw_config import bundled

    fleet_file = bundled(f"fleets/platoon{vehicles}-robot.yaml")
    if not fleet_file.exists():
        raise ValueError(f"no bundled robot-scale fleet with {vehicles} robots")
    keypairs, out = _keygen(vehicles, key_bits)
    with tempfile.TemporaryDirectory(prefix="pmpc-keybench-") as tmp:
        prov = _provision(fleet_file, keypairs, Path(tmp))
        result = prov.pop("_result")
        out.update(prov)
        out.update(_sizes(result, key_bits))
    out.update(_iterations(vehicles, keypairs, iters))
    out.update(_randomness(keypairs, reps))
    return out


def format_report(V: int, r: dict) -> str:
    lines = [f"V={V}  one key per robot vs one for the fleet (same run)"]
    rows = [("keygen", "keygen_one_s", "keygen_per_robot_s", "s"),
            ("provision (no keygen)", "provision_shared_key_s", "provision_per_robot_s", "s"),
            ("engine offline set-up", "offline_shared_s", "offline_per_robot_s", "s"),
            ("engine iteration", "iteration_shared_ms", "iteration_per_robot_ms", "ms"),
            ("robot refill per step", "robot_refill_per_step_today_ms", "robot_refill_per_step_ms", "ms"),
            ("contribution frame", "contribution_frame_v4_bytes", "contribution_frame_bytes", "B"),
            ("welcome frame", "welcome_frame_v4_bytes", "welcome_frame_bytes", "B"),
            ("sealed blob", "sealed_blob_v4_bytes", "sealed_blob_bytes", "B")]
    lines.append(f"  {'':24s} {'one key':>12s} {'per robot':>12s} {'ratio':>7s}")
    for name, a, b, unit in rows:
        ratio = r[b] / r[a] if r[a] else float("nan")
        lines.append(f"  {name:24s} {r[a]:10.4g}{unit:>2s} {r[b]:10.4g}{unit:>2s} {ratio:7.2f}")
    lines.append(f"  neighbour obfuscator: full r^n {r['obfuscator_neighbour_full_ms']:.3g} ms, short-exponent "
                 f"{r['obfuscator_neighbour_short_exp_ms']:.3g} ms, own key by CRT {r['obfuscator_own_crt_ms']:.3g} ms")
    lines.append(f"  on the Tinker Board (x{r['tinker_board_crypto_factor']:.2f} from a {r['host_half_decrypt_ms']:.2f} ms "
                 f"half decryption here): full r^n {r['obfuscator_neighbour_full_board_ms']:.3g} ms, short-exponent "
                 f"{r['obfuscator_neighbour_short_exp_board_ms']:.3g} ms, own by CRT {r['obfuscator_own_crt_board_ms']:.3g} "
                 f"ms; refill of a middle robot at 10 Hz: {r['refill_board_cores_full']:.2f} board cores with full r^n, "
                 f"{r['refill_board_cores_short_exp']:.2f} with short exponents (the default)")
    lines.append(f"  key statement {r['key_statement_bytes']} B, KeyUpdate frame {r['key_update_frame_bytes']} B")
    return "\n".join(lines)
