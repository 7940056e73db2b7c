"""A robot's key store holds its own parameters and no other robot's, and no ciphertext.

The rig provisions a 4-robot fleet whose robots all differ (every per-robot
parameter of ``robot_params`` set, to values no other robot and no default
shares), with passphrase-sealed stores. Each store is opened with the
keystore loaders (which decrypt the sealed files) and everything in it is
parsed: JSON numbers, numeric tokens of every text, base64 and hex strings
as bytes and as integers, PEM bodies as DER. The search then looks for every
other robot's parameter and the entries of its slice matrices (``G``,
``H_inv``, ``E_cols``, ``F_vel``) that the robot's own slice does not share,
in every encoding: the float as a JSON number, its ``repr``/``str``/``%g``
tokens, its float64 bytes in both byte orders, and its fixed-point integers
at the layout's scales (as numbers, decimal tokens and 8/16-byte integers).
Positive controls: the same search finds the robot's own parameters in its
own store, and finds another robot's value planted in each encoding.

Ciphertexts: every integer in the store that could be a ciphertext under the
robot's key (``0 < c < n^2``, ``gcd(c, n) = 1``, wider than a prime factor)
must be one of the tracking inverses ``T_j^-1``, which are ``< p^2`` and
carry no plaintext (they half-decrypt to 0: ``T_j`` lies in the order-``(p-1)``
subgroup).
"""

from __future__ import annotations

import base64
import binascii
import dataclasses
import json
import math
import re
import struct
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Iterable

import pytest

from hw_config import bundled, load_fleet
from pmpc.control.qp import build_qp
from pmpc.crypto.keystore import b64_to_int, int_to_b64, load_robot_store, private_jwk
from pmpc.crypto.paillier_raw import RawPrivateKey
from pmpc.errors import UserError
from pmpc.provision import _params, provision, robot_model
from pmpc.wire.packed import KIND_COLUMN, PackedCiphertext
from tests.conftest import int_byte_forms
from tests.test_packed_crypto import fixed_key, fixed_keys

PASS = "correct horse"
ROBOTS = ("r1", "r2", "r3", "r4")
#: Every value distinct from every other robot's, from the controller defaults and from 0/1.
ROBOT_PARAMS = {
    "r1": {"q": 14.37, "r": 1.13, "v_set": 0.6431, "v_cap": 0.6917, "d_safe_m": 0.4873},
    "r2": {"q": 10.61, "r": 0.917, "v_set": 0.7713, "d_safe_m": 0.5127, "headway_s": 0.0937,
           "follow_margin_mps": 0.1073, "fallback_v_mps": 0.6377},
    "r3": {"q": 8.93, "r": 1.271, "v_set": 0.7929, "d_safe_m": 0.5311, "headway_s": 0.1171,
           "follow_margin_mps": 0.0893, "fallback_v_mps": 0.6619},
    "r4": {"q": 12.19, "r": 0.863, "v_set": 0.8057, "d_safe_m": 0.5419, "headway_s": 0.0761,
           "follow_margin_mps": 0.1219, "fallback_v_mps": 0.6533},
}
#: Own parameters a robot's store must carry (q, r and headway only enter its matrices).
STORED = ("v_set", "v_cap", "d_safe_m", "follow_margin_mps", "fallback_v_mps")
_TOKEN = re.compile(rb"[-+]?(?:\d+\.?\d*|\.\d+)(?:[eE][-+]?\d+)?")


def _fleet_yaml(tmp: Path) -> Path:
    text = bundled("fleets/platoon4-robot.yaml").read_text()
    text = text.replace("../robots/rosbot2.yaml", str(bundled("robots/rosbot2.yaml")))
    lines = ["robot_params:"] + [f"  {name}: {json.dumps(p)}" for name, p in ROBOT_PARAMS.items()]
    path = tmp / "fleet.yaml"
    path.write_text(text + "\n" + "\n".join(lines) + "\n")
    return path


@pytest.fixture(scope="module")
def fleet(tmp_path_factory):
    tmp = tmp_path_factory.mktemp("minimal")
    path = _fleet_yaml(tmp)
    cfg = load_fleet(path)
    result = provision(path, tmp / "out", keypairs=fixed_keys(1024, 4), passphrase=PASS)
    assert result.mode == "half"  # the tracking inverses are only written in half mode
    return cfg, build_qp(_params(cfg)), result


# ----------------------------------------------------------------- what a store holds

@dataclass
class Contents:
    """Everything parsed out of one store: numbers, numeric tokens, byte blobs, big integers."""

    numbers: set = field(default_factory=set)
    tokens: set = field(default_factory=set)
    blobs: list = field(default_factory=list)
    ints: list = field(default_factory=list)    # (where, value) of every integer-like value
    windows: set = field(default_factory=set)   # every 8- and 16-byte window of every blob

    def add_blob(self, data: bytes, where: str, as_int: bool = False) -> None:
        """Raw bytes; ``as_int``: they are a decoded string, so also an integer (big-endian)."""
        self.blobs.append(data)
        self.tokens.update(m.group() for m in _TOKEN.finditer(data))
        for width in (8, 16):
            self.windows.update(data[i:i + width] for i in range(len(data) - width + 1))
        if as_int and data:
            self.ints.append((where, int.from_bytes(data, "big")))

    def add_json(self, value: Any, where: str) -> None:
        if isinstance(value, dict):
            for k, v in value.items():
                self.add_json(k, f"{where}.key")
                self.add_json(v, f"{where}.{k}")
        elif isinstance(value, list):
            for i, v in enumerate(value):
                self.add_json(v, f"{where}[{i}]")
        elif isinstance(value, bool) or value is None:
            return
        elif isinstance(value, (int, float)):
            self.numbers.add(value)
            if isinstance(value, int):
                self.ints.append((where, value))
        elif isinstance(value, str):
            self.add_blob(value.encode(), where)
            for raw in _decodings(value):
                self.add_blob(raw, f"{where}(decoded)", as_int=True)


def _decodings(text: str) -> Iterable[bytes]:
    """``text`` read as base64url (the JWK and tracking form), standard base64 and hex."""
    out = []
    try:
        out.append(b64_to_int(text).to_bytes((b64_to_int(text).bit_length() + 7) // 8 or 1, "big"))
    except ValueError:
        pass
    try:
        out.append(base64.b64decode(text, validate=True))
    except (binascii.Error, ValueError):
        pass
    try:
        out.append(bytes.fromhex(text.replace(" ", "")))
    except ValueError:
        pass
    return out


def _pem_der(data: bytes) -> list[bytes]:
    return [base64.b64decode(b"".join(body.split()))
            for body in re.findall(rb"-----BEGIN [A-Z ]+-----(.*?)-----END", data, re.S)]


def store_contents(directory: Path, store=None) -> Contents:
    """Open the store with the keystore loaders (decrypting its sealed files) and parse it all."""
    store = store if store is not None else load_robot_store(directory, PASS)
    c = Contents()
    c.add_json(store.model, "model")
    c.add_blob(json.dumps(store.model).encode(), "model (decrypted JSON text)")
    c.add_json(private_jwk(store.private_key, "kid"), "paillier.jwk")
    if store.x25519_private is not None:
        c.add_blob(store.x25519_private, "x25519.json")
    for i, blob in enumerate(store.statements):  # other robots' public keys: public, and parsed too
        c.add_blob(blob, f"keys.json[{i}]")
    for path in sorted(p for p in directory.rglob("*") if p.is_file()):
        raw, name = path.read_bytes(), str(path.relative_to(directory))
        c.add_blob(raw, name)  # sealed files too: their raw bytes must not hold a value either
        if path.suffix == ".json":
            c.add_json(json.loads(raw), name)
        for der in _pem_der(raw):
            c.add_blob(der, f"{name}(DER)")
    return c


# ----------------------------------------------------------------- the search

def encodings(x: float, scales: Iterable[int]) -> dict[str, Any]:
    """The forms a value could take in a store."""
    forms: dict[str, Any] = {"number": x, "tokens": {repr(x).encode(), str(x).encode(), f"{x:g}".encode(),
                                                     f"{x:.17g}".encode(), json.dumps(x).encode()},
                             "bytes": {struct.pack(">d", x), struct.pack("<d", x)}, "fixed": set()}
    for s in scales:
        v = round(x * 2 ** s)
        forms["fixed"].update({v, -v})
        forms["tokens"].add(str(v).encode())
        forms["bytes"].update(int_byte_forms(v))
    return forms


def hits(c: Contents, values: dict[str, float], scales: Iterable[int]) -> list[str]:
    """Every (label, encoding) of ``values`` found in ``c``."""
    found = []
    ints = {v for _, v in c.ints}
    for label, x in values.items():
        f = encodings(x, scales)
        if x in c.numbers:
            found.append(f"{label}: JSON number")
        found += [f"{label}: token {t!r}" for t in f["tokens"] if t in c.tokens]
        found += [f"{label}: bytes {b.hex()}" for b in f["bytes"] if b in c.windows]
        found += [f"{label}: fixed-point integer {v}" for v in f["fixed"] if v in ints or v in c.numbers]
    return found


def _scales(layout) -> tuple[int, ...]:
    return (layout.h_frac_bits, layout.y_frac_bits, layout.h_frac_bits + layout.y_frac_bits)


def _slice_values(sl) -> set[float]:
    vals = {float(v) for a in (sl.G, sl.H_inv, sl.E_cols, sl.F_vel) for v in a.ravel()}
    vals.add(float(sl.v_set))
    return vals


def _own_params(cfg, i: int) -> dict[str, float]:
    """Robot ``i``'s parameters (the leader has no headway: its 0 is no parameter)."""
    p = cfg.params_of(i)
    keys = ("q", "r", "v_set", "v_cap", "d_safe_m", "follow_margin_mps", "fallback_v_mps")
    keys += () if i == 0 else ("headway_s",)
    return {k: getattr(p, k) for k in keys if getattr(p, k) is not None}


def forbidden(cfg, qp, i: int) -> dict[str, float]:
    """Robot ``i`` must hold none of these: the other robots' parameters, and the entries of
    their slices that its own slice does not share (structural ones, like -1 or k dt, it does)
    and that are not the fleet-wide values every store holds (dt, delta, horizon, eta, mu_max)."""
    c = cfg.controller
    public = {c.dt_s, c.delta, float(c.horizon), float(qp.eta), float(qp.params.mu_max)}
    own = _slice_values(qp.robot_slice(i)) | set(_own_params(cfg, i).values()) | public
    out: dict[str, float] = {}
    for j in range(cfg.vehicles):
        if j == i:
            continue
        out.update({f"{ROBOTS[j]}.{k}": v for k, v in _own_params(cfg, j).items()})
        entries = sorted(_slice_values(qp.robot_slice(j)) - own)
        out.update({f"{ROBOTS[j]}.slice[{n}]": v for n, v in enumerate(entries) if not float(v).is_integer()})
    return out


# ----------------------------------------------------------------- tests

def test_the_rig_robots_all_differ(fleet):
    cfg, _, _ = fleet
    seen: dict[float, str] = {}
    for i in range(cfg.vehicles):
        for k, v in _own_params(cfg, i).items():
            assert v not in seen or seen[v] == f"{ROBOTS[i]}.{k}", (v, seen.get(v), ROBOTS[i], k)
            seen[v] = f"{ROBOTS[i]}.{k}"
    assert len(seen) == sum(len(p) for p in ROBOT_PARAMS.values())


@pytest.mark.parametrize("i", range(4))
def test_no_other_robots_parameter_in_any_encoding(fleet, i):
    cfg, qp, result = fleet
    store = load_robot_store(result.robot_dirs[ROBOTS[i]], PASS)
    c = store_contents(result.robot_dirs[ROBOTS[i]], store)
    bad = forbidden(cfg, qp, i)
    assert len(bad) > 20  # the other robots' parameters and slice entries
    assert hits(c, bad, _scales(robot_model(store.model).layout)) == []


@pytest.mark.parametrize("i", range(4))
def test_positive_control_own_parameters_and_slice_are_found(fleet, i):
    cfg, qp, result = fleet
    c = store_contents(result.robot_dirs[ROBOTS[i]])
    own = {k: v for k, v in _own_params(cfg, i).items() if k in STORED}
    found = hits(c, own, ())
    assert {h.split(":")[0] for h in found} == set(own), found
    sl = qp.robot_slice(i)
    entries = {f"H_inv[{n}]": float(v) for n, v in enumerate(sl.H_inv.ravel()[:5])}
    assert len({h.split(":")[0] for h in hits(c, entries, ())}) == len(entries)


@pytest.mark.parametrize("form", ["json", "text", "float64-be", "float64-le", "fixed-h", "fixed-y", "matrix"])
def test_positive_control_a_planted_other_robots_value_is_found(fleet, form):
    cfg, qp, result = fleet
    directory = result.robot_dirs["r2"]
    store = load_robot_store(directory, PASS)
    layout = robot_model(store.model).layout
    x = ROBOT_PARAMS["r3"]["v_set"]
    plant: Any = {
        "json": x,
        "text": f"note {x!r} here",
        "float64-be": base64.b64encode(struct.pack(">d", x)).decode(),
        "float64-le": base64.b64encode(struct.pack("<d", x)).decode(),
        "fixed-h": round(x * 2 ** layout.h_frac_bits),
        "fixed-y": int_to_b64(round(x * 2 ** layout.y_frac_bits)),
        "matrix": float(qp.robot_slice(2).H_inv[0, 0]),
    }[form]
    store.model["planted"] = plant
    c = store_contents(directory, store)
    bad = forbidden(cfg, qp, 1)
    found = hits(c, bad, _scales(layout))
    want = "r3.v_set" if form != "matrix" else None
    assert found and (want is None or any(h.startswith(want) for h in found)), found


def _columns(result, layout, n: int) -> list[int]:
    """The values of the coordinator's column ciphertexts (its ``columns.bin``), each block
    under its owner's key (``n``: unused, the moduli come from the fleet's fixed keys)."""
    data = (result.coordinator_dir / "columns.bin").read_bytes()
    width = len(data) // sum(len(b.cols) for b in layout.blocks)
    moduli = tuple(int(pk.n) for pk, _ in fixed_keys(1024, len(ROBOTS)))
    return [PackedCiphertext.from_bytes(data[k:k + width], moduli, layout, KIND_COLUMN).value
            for k in range(0, len(data), width)]


def _first_column_of(layout, robot: int) -> int:
    """Position in ``columns.bin`` of the first column of ``robot``'s own blocks (under its key)."""
    jobs = [b for b, blk in enumerate(layout.blocks) for _ in blk.cols]
    return next(k for k, b in enumerate(jobs) if layout.blocks[b].owner == robot)


def _column_hits(c: Contents, result, layout, n: int) -> list[int]:
    """Indices of the column ciphertexts whose bytes (first or last 16) are anywhere in ``c``."""
    hits = []
    for k, v in enumerate(_columns(result, layout, n)):
        raw = v.to_bytes((v.bit_length() + 7) // 8, "big")
        if raw[:16] in c.windows or raw[-16:] in c.windows or v in {x for _, x in c.ints}:
            hits.append(k)
    return hits


def _ciphertext_like(c: Contents, key: RawPrivateKey) -> dict[int, str]:
    n, n2 = int(key.n), int(key.n) ** 2
    return {v: where for where, v in c.ints
            if v.bit_length() > key.half_bits + 8 and 0 < v < n2 and math.gcd(v, n) == 1}


@pytest.mark.parametrize("i", range(4))
def test_no_ciphertext_in_a_store_only_the_tracking_inverses_below_p2(fleet, i):
    _, _, result = fleet
    directory = result.robot_dirs[ROBOTS[i]]
    store = load_robot_store(directory, PASS)
    model = robot_model(store.model)
    key = RawPrivateKey(store.public_key, store.private_key)
    try:
        inverses = set(model.inverses.values())
        assert inverses and len(model.inverses) == sum(len(model.layout.blocks[b].cols)
                                                       for b in model.layout.blocks_of(i))
        for t in inverses:
            assert 0 < t < int(key.p2) and key.decrypt_half(t) == 0  # no plaintext in T_j^-1
        contents = store_contents(directory, store)
        suspects = _ciphertext_like(contents, key)
        assert set(suspects) - inverses == set(), {v.bit_length(): w for v, w in suspects.items()}
        # The coordinator's column ciphertexts are nowhere in the store, in any byte form.
        assert _column_hits(contents, result, model.layout, int(key.n)) == []
    finally:
        key.close()


def test_positive_control_a_planted_column_ciphertext_is_found(fleet):
    """Planted as a tracking value, or as version 1 held them (base64 wire records), it is found."""
    _, _, result = fleet
    directory = result.robot_dirs["r2"]
    store = load_robot_store(directory, PASS)
    model = robot_model(store.model)
    n = int(store.public_key.n)
    k = _first_column_of(model.layout, 1)  # one under r2's own key
    value = _columns(result, model.layout, n)[k]
    key = RawPrivateKey(store.public_key, store.private_key)
    try:
        planted = dict(store.model, tracking=store.model["tracking"] + [{"block": 0, "column": 0,
                                                                         "t_inv": int_to_b64(value)}])
        c = store_contents(directory, dataclasses.replace(store, model=planted))
        assert value in _ciphertext_like(c, key) and _column_hits(c, result, model.layout, n) == [k]
        record = (result.coordinator_dir / "columns.bin").read_bytes()
        width = len(record) // len(_columns(result, model.layout, n))
        old = dict(store.model, columns=[base64.b64encode(record[k * width:(k + 1) * width]).decode()])
        c = store_contents(directory, dataclasses.replace(store, model=old))
        assert _column_hits(c, result, model.layout, n) == [k]
    finally:
        key.close()


def test_each_store_carries_only_its_own_loop_parameters(fleet):
    cfg, qp, result = fleet
    from onboard.runtime import _fallback_speeds

    for i, name in enumerate(ROBOTS):
        m = robot_model(load_robot_store(result.robot_dirs[name], PASS).model)
        p = cfg.params_of(i)
        assert "controller" not in m.own and set(m.own) == {"horizon", "dt_s", "delta", "d_safe_m",
                                                            "follow_margin_mps", "fallback_v_mps"}
        assert m.own["d_safe_m"] == p.d_safe_m and m.slice.v_set == p.v_set and m.slice.v_cap == p.v_cap
        assert m.own["follow_margin_mps"] == p.follow_margin_mps and m.own["fallback_v_mps"] == p.fallback_v_mps
        assert _fallback_speeds(m) == ((p.v_set, p.v_set) if i == 0 else (p.fallback_v_mps, p.v_set))
        assert (m.slice.G == qp.robot_slice(i).G).all()


def test_a_version_1_store_is_refused_with_one_line(fleet):
    _, _, result = fleet
    doc = dict(load_robot_store(result.robot_dirs["r2"], PASS).model, version=1)
    with pytest.raises(UserError) as info:
        robot_model(doc)
    text = str(info.value)
    assert "\n" not in text and "re-provision" in text and "version 1" in text


def test_tracking_for_other_columns_than_the_robots_own_is_refused(fleet):
    _, _, result = fleet
    doc = load_robot_store(result.robot_dirs["r2"], PASS).model
    other = next(b for b in range(len(doc["layout"]["blocks"])) if doc["layout"]["blocks"][b]["owner"] != 1)
    for tracking in (doc["tracking"][1:], doc["tracking"] + [dict(doc["tracking"][0], block=other)]):
        with pytest.raises(UserError, match="tracking holds other columns"):
            robot_model(dict(doc, tracking=tracking))
