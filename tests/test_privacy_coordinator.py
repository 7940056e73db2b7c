"""Privacy: what a real coordinator process holds, logs, loads and receives reveals no robot's secrets.

One encrypted run: the coordinator (``pmpc coordinator
serve``, with the opt-in audit ``PMPC_COORDINATOR_AUDIT``) and four robot
client processes over mutual TLS, 30 closed-loop steps of the reference
scenario at robot scale, then 4 steps with the world frozen (every robot's
state identical from step to step). Afterwards we have the coordinator's

- heap snapshots (SIGUSR1 while everything is connected, and at exit),
- log output (stderr) and metrics lines (stdout),
- bundle directory (everything it loads),
- every byte each robot sent it (after TLS),

and every private number: each robot's state (the gaps and speeds it
contributed, step by step), its plaintext share of ``c_mu`` and ``eta`` times
it, the model (``G_i``, ``H_inv``, ``E_cols``, ``F_vel``, ``H_mu``,
``eta H_mu``, ``eta``), cost (weights, set-points) and constraints
(``d_safe``, ``v_platoon``, ``delta``). Each is searched as float64 and
float32 values and bytes (both byte orders), as ``repr`` text, and as its
fixed-point integer ``round(x * 2**frac)`` for every scale of the packed
layout (``h_frac``, ``y_frac``, ``h_frac + y_frac``), with the result offset
too, as Python ints and as 8/16-byte integers. Also the
key material behind the sealed contribution randomness (protocol version
4): every contribution's obfuscator ``r^n mod n^2``, its randomness modulo
``p^2`` and that value's inverse (the sealed payload), as big- and
little-endian bytes; the fleet's pair keys and the AEAD keys derived from
them, raw, hex and base64. The key is 2048-bit, so the layout is the
deployed half-decryption one and the robots really seal and relay.
The sealed blobs themselves are checked fresh (no two equal) and
byte-uniform.

The search is shown able to fail (positive controls): a planted secret is
found in every haystack and in every encoding, the robot's own key store
(which does hold its model) is flagged, and the capture really holds what
the coordinator holds (its public key, encrypted columns, the public ``mu``).
"""

from __future__ import annotations

import json
import math
import re
import signal
import struct
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Hashable, Mapping

import msgpack
import numpy as np
import pytest

from coordinator.audit import ENV_VAR
from coordinator.bundle import load_fleet_bundle
from hw_config import bundled, load_fleet
from pmpc_app.bench.network import ProcessFleet
from pmpc.control.qp import build_qp, thesis_start
from pmpc.crypto.keystore import load_robot_store
from pmpc.crypto.paillier_raw import RawPrivateKey
from pmpc.provision import _params, provision, robot_model
from pmpc.wire.framing import FrameDecoder
from pmpc.wire.messages import Contribution, Join, RoundAnswer, decode_message
from tests.conftest import int_byte_forms
from tests.test_packed_crypto import fixed_key, fixed_keys

pytestmark = pytest.mark.slow  # hardware-in-the-loop / long runs: `pytest -m 'not slow'` skips them

FLEET4 = bundled("fleets/platoon4-robot.yaml")
STEPS, FROZEN = 30, 4
KEY_BITS = 2048  # half mode: the robots track every round from sealed randomness
#: Values any program holds for its own reasons (0, +-1, 2, ...): searching
#: them would only find noise. No secret of this fleet is among them except
#: ``r = 1`` (the input weight, identical for every robot and fleet).
TRIVIAL = {0.0, 1.0, -1.0, 2.0, -2.0}
_TIMING = re.compile(rb"\b(compute|network|wait|contrib|wall)_ms=[0-9.]+|^\S+ \S+ ", re.M)


# --------------------------------------------------------------------------- the run

@dataclass
class Capture:
    """Everything the coordinator had, plus what the robots put into the run."""

    audit: Path
    log: bytes
    bundle: Path
    robot_dirs: dict[str, Path]
    states: list[np.ndarray] = field(default_factory=list)    # gaps and speeds sent, per step
    shares: list[np.ndarray] = field(default_factory=list)    # c_mu shares, per step and robot


def _wait_for(pattern: str, folder: Path, timeout: float = 120.0) -> Path:
    end = time.monotonic() + timeout
    while time.monotonic() < end:
        found = sorted(folder.glob(pattern))
        if found:
            return found[-1]
        time.sleep(0.1)
    raise AssertionError(f"no {pattern} in {folder}")


@pytest.fixture(scope="module")
def capture(tmp_path_factory) -> Capture:
    tmp = tmp_path_factory.mktemp("privacy")
    result = provision(FLEET4, tmp / "fleet", keypairs=fixed_keys(KEY_BITS, 4))
    audit = tmp / "audit"
    qp = build_qp(_params(load_fleet(FLEET4)))
    models = [robot_model(load_robot_store(d).model) for d in result.robot_dirs.values()]
    mp = pytest.MonkeyPatch()
    mp.setenv(ENV_VAR, str(audit))  # inherited by the coordinator process
    try:
        with ProcessFleet([result.coordinator_dir], list(result.robot_dirs.values()), log_dir=tmp / "logs",
                          step_budget_ms=60_000) as fleet:
            cap = Capture(audit, b"", result.coordinator_dir, dict(result.robot_dirs))
            _drive(fleet, qp, models, cap)
            fleet.coordinator.send_signal(signal.SIGUSR1)
            _wait_for("heap-usr1-*.json", audit)
            assert fleet.terminate_coordinator() == 0
            metrics = "".join(" ".join(f"{k}={v}" for k, v in m.items()) + "\n" for m in fleet.metrics)
    finally:
        mp.undo()
    _wait_for("heap-exit-*.json", audit, 10)
    cap.log = (tmp / "logs" / "coordinator.log").read_bytes() + metrics.encode()
    assert len(fleet.metrics) == STEPS + FROZEN and {m["status"] for m in fleet.metrics} == {"ok"}
    return cap


def _drive(fleet: ProcessFleet, qp, models, cap: Capture) -> None:
    pos, vel = thesis_start(qp.params, 1 / 20)
    for k in range(STEPS + FROZEN):
        gaps = [None] + [float(pos[i - 1] - pos[i]) for i in range(1, len(pos))]
        outs = fleet.step(k, gaps, vel)
        assert all(o is not None and o["status"] == "ok" for o in outs), outs
        cap.states.append(np.array([g for g in gaps[1:]] + list(vel)))
        for i, m in enumerate(models):
            cap.shares.append(m.slice.contribution(m.local_state(gaps[i], float(vel[i]))))
        if k < STEPS:  # then the world freezes: the same state every step
            a = np.array([o["accel"] for o in outs])
            pos, vel = pos + qp.params.dt * vel, vel + qp.params.dt * a


# --------------------------------------------------------------------------- secrets

def _secrets(qp, cap: Capture) -> dict[str, np.ndarray]:
    p = qp.params
    out = {"H_mu": qp.H_mu, "eta*H_mu": qp.eta * qp.H_mu, "eta": [qp.eta],
           "weights": [p.q_lead, p.q_follow, p.r], "setpoints": p.setpoints,
           "constraints": [p.d_safe, p.v_platoon, p.delta], "states": cap.states,
           "shares": cap.shares, "eta*shares": [qp.eta * s for s in cap.shares]}
    for i in range(p.vehicles):
        sl = qp.robot_slice(i)
        out.update({f"G_{i}": sl.G, f"eta*G_{i}": qp.eta * sl.G, f"H_inv_{i}": sl.H_inv,
                    f"E_cols_{i}": sl.E_cols, f"F_vel_{i}": sl.F_vel})
    return {k: np.unique(np.concatenate([np.ravel(np.asarray(a, float)) for a in
                                         (v if isinstance(v, list) else [v])])) for k, v in out.items()}


def _searchable(values: np.ndarray) -> np.ndarray:
    return np.array([v for v in values if math.isfinite(v) and v not in TRIVIAL and abs(v) > 1e-12])


@dataclass(frozen=True)
class Scales:
    fracs: tuple[int, ...]
    frac_bits: int
    offset: int


def _fixed_points(x: float, sc: Scales) -> set[int]:
    out = set()
    for frac in sc.fracs:
        v = int(round(x * 2.0 ** frac))
        out |= {v, -v}
    v = int(round(x * 2.0 ** sc.frac_bits))
    return out | {v + sc.offset}


def _binary_encodings(x: float, sc: Scales) -> list[bytes]:
    out = [struct.pack("<d", x), struct.pack(">d", x)]
    for v in _fixed_points(x, sc):
        out += int_byte_forms(v)
    return out


def _text_forms(x: float) -> set[bytes]:
    """How ``x`` is written as text (decimal forms with a point or exponent: bare integers are noise)."""
    texts = {repr(x), repr(float(np.float32(x))), f"{x:.6g}", f"{x:.10g}", json.dumps(x)}
    return {t.encode() for t in texts if _DECIMAL.fullmatch(t)}


# --------------------------------------------------------------------------- haystacks

_DECIMAL = re.compile(r"-?[0-9]*\.[0-9]+(?:e[-+]?[0-9]+)?|-?[0-9]+(?:\.[0-9]+)?e[-+]?[0-9]+")
#: Number tokens, maximal: a version "0.26.0" or an address "127.0.0.1" is one token, not "0.26".
_NUMBER = re.compile(rb"-?[0-9][0-9.]*(?:[eE][-+]?[0-9]+)?|-?\.[0-9][0-9.]*(?:[eE][-+]?[0-9]+)?")


@dataclass
class Haystack:
    """One place to search: exact floats, exact ints, binary bytes, text (its number tokens)."""

    name: str
    floats: np.ndarray = field(default_factory=lambda: np.zeros(0))
    ints: set[int] = field(default_factory=set)
    binary: bytes = b""
    text: bytes = b""
    #: A process heap: its whole-number floats include counts (prometheus_client keeps
    #: every counter as a float, so "11 steps cut" is 11.0), and a secret that is a small
    #: whole number (a cost weight of 11) matches them by chance. Such a secret is still
    #: searched there in its fixed-point, byte and text forms, and as a float everywhere else.
    counts_are_floats: bool = False

    def hits(self, x: float, sc: Scales) -> list[str]:
        """Every way ``x`` shows up here (empty = not found)."""
        return self.scan([x], sc).get(float(x), [])

    def scan(self, values, sc: Scales) -> dict[float, list[str]]:
        """``{value: [how it was found, ...]}`` for every value found (one pass per haystack)."""
        found: dict[float, list[str]] = {}
        vals = np.asarray(list(values), dtype=float)
        floats = np.sort(self.floats)
        if self.counts_are_floats:
            floats = floats[~((floats == np.round(floats)) & (np.abs(floats) <= 2 ** 20))]
        for x in vals[_member(vals, floats)]:
            found.setdefault(float(x), []).append("float64 value")
        v32 = vals.astype(np.float32).astype(float)  # a float32 copy is dumped as float64
        for x in vals[(v32 != vals) & _member(v32, floats)]:
            found.setdefault(float(x), []).append("float32 value")
        for x in map(float, vals):
            for v in _fixed_points(x, sc) & self.ints:
                found.setdefault(x, []).append(f"fixed-point int {v}")
        for x, enc in _find_bytes(self.binary, {float(x): _binary_encodings(float(x), sc) for x in vals}):
            found.setdefault(x, []).append(f"bytes {enc.hex()}")
        tokens = {t.rstrip(b".") for t in _NUMBER.findall(self.text)}  # "... is 0.5." ends a sentence
        for x in map(float, vals):
            for t in _text_forms(x) & tokens:
                found.setdefault(x, []).append(f"text {t!r}")
        return found


_PADDING = bytes.maketrans(bytes(range(256)), bytes(0 if b in (0, 255) else 1 for b in range(256)))
_CHUNK: dict[bytes, int] = {}


def _hash(words: np.ndarray, bits: int) -> np.ndarray:
    """A ``bits``-bit multiplicative hash of 64-bit words (wrapping multiply, top bits)."""
    return ((words * np.uint64(0x9E3779B97F4A7C15)) >> np.uint64(64 - bits)).astype(np.intp)


def _member(values: np.ndarray, sorted_keys: np.ndarray) -> np.ndarray:
    """``np.isin(values, sorted_keys)`` without sorting ``values``: the haystacks are tens
    of MB and ``np.isin`` sorts them on every call. A few keys are compared directly;
    for many, a hash table of the keys (16 slots per key) passes a few candidates and
    a binary search among the keys confirms them."""
    out = np.zeros(len(values), dtype=bool)
    if len(sorted_keys) <= 8:
        for k in sorted_keys:
            out |= values == k
        return out
    if values.dtype == np.uint64:
        bits = min(24, max(10, int(len(sorted_keys) * 16).bit_length()))
        table = np.zeros(1 << bits, dtype=bool)
        table[_hash(sorted_keys, bits)] = True
        idx = np.flatnonzero(table[_hash(values, bits)])
    else:
        idx = np.arange(len(values))
    cand = values[idx]
    pos = np.minimum(np.searchsorted(sorted_keys, cand), len(sorted_keys) - 1)
    out[idx[sorted_keys[pos] == cand]] = True
    return out


def _distinctive_chunk(enc: bytes) -> int:
    """Offset of ``enc``'s 8-byte window with the fewest 0x00/0xff padding bytes (cached:
    every scan indexes the same encodings)."""
    k = _CHUNK.get(enc)
    if k is None:
        flags = enc.translate(_PADDING)
        k = _CHUNK[enc] = max(range(len(enc) - 7), key=lambda i: flags.count(1, i, i + 8))
    return k


def _find_bytes(data: bytes, encodings: Mapping[Hashable, list[bytes]]) -> list[tuple[Hashable, bytes]]:
    """Occurrences of any encoding (all >= 8 bytes) in ``data``.

    Each encoding is indexed by its most distinctive 8-byte chunk (fewest
    0x00/0xff padding bytes); ``data`` is scanned as 8-byte windows at all
    eight alignments and every window hit is verified in full.
    """
    by_chunk: dict[int, list[tuple[Hashable, bytes, int]]] = {}
    for x, encs in encodings.items():
        for enc in encs:
            k = _distinctive_chunk(enc)
            by_chunk.setdefault(int.from_bytes(enc[k:k + 8], "little"), []).append((x, enc, k))
    keys = np.array(sorted(by_chunk), dtype=np.uint64)
    out = []
    for off in range(min(8, len(data))):
        windows = np.frombuffer(data, dtype="<u8", count=(len(data) - off) // 8, offset=off)
        for idx in np.flatnonzero(_member(windows, keys)):
            pos = off + 8 * int(idx)
            out += [(x, enc) for x, enc, k in by_chunk[int(windows[idx])]
                    if pos >= k and data.startswith(enc, pos - k)]
    return out


def _heap(audit: Path, tag: str) -> Haystack:
    meta = sorted(audit.glob(f"heap-{tag}-*.json"))[-1]
    base = str(meta)[:-len(".json")]
    ints = {int(v) for v in Path(base + "-ints.txt").read_text().split()}
    return Haystack(f"heap snapshot ({tag})", np.fromfile(base + "-floats.f64", "<f8"), ints,
                    Path(base + "-blob.bin").read_bytes(), Path(base + "-text.txt").read_bytes(),
                    counts_are_floats=True)


def _walk(obj, floats: list, texts: list) -> None:
    if isinstance(obj, float):
        floats.append(obj)
    elif isinstance(obj, str):
        texts.append(obj.encode())
    elif isinstance(obj, list):
        for item in obj:
            _walk(item, floats, texts)


def _frames(audit: Path) -> tuple[Haystack, dict[str, list]]:
    """All received bytes, their decoded floats and strings, and the messages per robot."""
    raw, floats, texts, per_robot = b"", [], [], {}
    for path in sorted(audit.glob("received-*.bin")):
        data = path.read_bytes()
        raw += data
        dec, msgs = FrameDecoder(), []
        dec.feed(data)
        while (body := dec.next_body()) is not None:
            _walk(msgpack.unpackb(body, raw=False), floats, texts)
            msgs.append(decode_message(body))
        joins = [m for m in msgs if isinstance(m, Join)]
        if joins:
            per_robot[joins[0].robot] = msgs
    return Haystack("received frames", np.array(floats), set(), raw, b"\0".join(texts)), per_robot


def _bundle(directory: Path) -> Haystack:
    binary, text = b"", b""
    for path in sorted(directory.rglob("*")):
        if path.is_file():
            data = path.read_bytes()
            binary += data + b"\0"
            if path.suffix in (".json", ".jwk", ".pem"):
                text += data + b"\0"
    return Haystack(f"bundle {directory.name}", binary=binary, text=text)


def _log(data: bytes) -> Haystack:
    return Haystack("log output", text=_TIMING.sub(b" ", data))


# --------------------------------------------------------------------------- tests

@pytest.fixture(scope="module")
def world(capture):
    qp = build_qp(_params(load_fleet(FLEET4)))
    fb = load_fleet_bundle(capture.bundle)
    lay = fb.layout
    sc = Scales((lay.h_frac_bits, lay.y_frac_bits, lay.frac_bits), lay.frac_bits, lay.offset)
    frames, per_robot = _frames(capture.audit)
    stacks = [_heap(capture.audit, "usr1"), _heap(capture.audit, "exit"), _log(capture.log),
              _bundle(capture.bundle), frames]
    return qp, fb, sc, stacks, per_robot


def _leaks(hay: Haystack, secrets: dict[str, np.ndarray], sc: Scales,
           baseline: dict[float, list[str]] | None = None) -> tuple[list[str], set[float]]:
    """Findings of every secret in ``hay`` (one scan), minus those the baseline already had."""
    found = hay.scan(np.unique(np.concatenate(list(secrets.values()))), sc)
    leaks, masked = [], set()
    for what, values in secrets.items():
        for x in map(float, values):
            for how in found.get(x, []):
                if baseline is not None and how in baseline.get(x, []):
                    masked.add((x, how))
                else:
                    leaks.append(f"{what} {x!r} in {hay.name}: {how}")
    return leaks, masked


def test_no_secret_appears_anywhere_the_coordinator_can_look(world, capture):
    qp, _, sc, stacks, _ = world
    secrets = {k: _searchable(v) for k, v in _secrets(qp, capture).items()}
    assert sum(len(v) for v in secrets.values()) > 1500  # states and shares of 34 steps, whole model
    # Heap values already there at start-up (bundle loaded, no robot seen) are program
    # constants (e.g. asyncio's 0.5): they cannot have come from a robot. Only short
    # decimals may be masked so; their fixed-point and byte encodings stay searched.
    baseline = _heap(capture.audit, "start").scan(np.unique(np.concatenate(list(secrets.values()))), sc)
    leaks, masked = [], set()
    for hay in stacks:
        found, hidden = _leaks(hay, secrets, sc, baseline if hay.name.startswith("heap") else None)
        leaks += found
        masked |= hidden
    assert not leaks, "\n".join(leaks[:40]) + f"\n... {len(leaks)} in all"
    # A start-up finding may be masked only if what matched is short: a short decimal
    # (0.5 as a float), or a short number in program text ('0.05' in a help string
    # matching 0.05000000000000001, the headway's dt-product): never a long
    # encoding, which would be a leak through the bundle.
    # Or a byte pattern with at most two non-zero bytes (0.75 at 2^34 is 00 00 00 03 00 00 00 00):
    # such a pattern is in any heap of small ints and carries no secret's bits.
    def short(x: float, how: str) -> bool:
        if how.startswith("text "):
            return len(how) - len("text b''") <= 4
        if how.startswith("bytes "):
            return sum(b != 0 for b in bytes.fromhex(how.split()[1])) <= 2
        if how == "float32 value":  # what matched is x to float32 precision: a state of exactly 0.75 m
            return len(repr(float(np.float32(x)))) <= 4   # is program text's 0.75 at that precision
        return len(repr(x)) <= 4

    values = {x for x, _ in masked}
    assert len(values) <= 16 and all(short(x, how) for x, how in masked), repr(sorted(masked))[:3000]
    print(f"searched {sum(len(v) for v in secrets.values())} secret values in {len(stacks)} haystacks; "
          f"masked as start-up constants: {sorted(masked)}")


def test_search_finds_a_planted_secret_in_every_haystack_and_encoding(world, capture):
    """Positive control: the search above can fail."""
    qp, _, sc, stacks, _ = world
    x = float(_searchable(qp.robot_slice(2).G.ravel())[-1])  # a real (non-zero) model entry
    fp = int(round(x * 2.0 ** sc.frac_bits))
    plants = {
        "float64 value": lambda h: np.append(h.floats, x),
        "float32 value": lambda h: np.append(h.floats, float(np.float32(x))),
    }
    for hay in stacks:
        assert not hay.hits(x, sc), hay.name
        for how, plant in plants.items():
            got = Haystack(hay.name, plant(hay), hay.ints, hay.binary, hay.text, hay.counts_are_floats).hits(x, sc)
            assert how in got, (hay.name, how, got)
        got = Haystack(hay.name, hay.floats, hay.ints | {fp}, hay.binary, hay.text).hits(x, sc)
        assert f"fixed-point int {fp}" in got
        for enc in (struct.pack(">d", x), fp.to_bytes(16, "little", signed=True)):
            got = Haystack(hay.name, hay.floats, hay.ints, hay.binary + b"junk" + enc, hay.text).hits(x, sc)
            assert f"bytes {enc.hex()}" in got, (hay.name, got)
        got = Haystack(hay.name, hay.floats, hay.ints, hay.binary,
                       hay.text + f"gap={x!r} ".encode()).hits(x, sc)
        assert any(h.startswith("text") for h in got), (hay.name, got)
        got = Haystack(hay.name, hay.floats, hay.ints, hay.binary,
                       hay.text + b"x=127.0.0.1 y=" + repr(x).encode() + b"5").hits(x, sc)
        assert not got, got  # a longer number is not the secret


def test_search_flags_the_robot_key_store_that_does_hold_the_model(world, capture):
    """Positive control on real files: a robot's store holds its slice, and the search says so."""
    qp, _, sc, _, _ = world
    store = _bundle(capture.robot_dirs["r3"])
    sl = qp.robot_slice(2)
    flagged = [x for x in _searchable(sl.G.ravel()) if store.hits(float(x), sc)]
    assert len(flagged) == len(_searchable(sl.G.ravel())) > 20
    assert store.hits(qp.params.d_safe, sc)  # its own coupling constraint
    # the leader's speed cap is the leader's alone: in r1's store, not in r3's
    assert not store.hits(qp.params.v_platoon, sc) and _bundle(capture.robot_dirs["r1"]).hits(qp.params.v_platoon, sc)


def test_capture_holds_what_the_coordinator_holds(world, capture):
    """Positive control on the capture: public things the coordinator must hold are in it."""
    _, fb, sc, stacks, per_robot = world
    for heap in stacks[:2]:
        for pk in fb.bundle.public_keys:  # every robot's own key
            n = int(pk.n)
            assert n.to_bytes((n.bit_length() + 7) // 8, "big") in heap.binary, heap.name
        col = next(iter(fb.columns.values()))
        assert int(col).to_bytes((int(col).bit_length() + 7) // 8, "big") in heap.binary, heap.name
        assert fb.fleet_id.encode() in heap.text
    # the final mu of the last step (public; the coordinator keeps it as its warm start)
    last = [m for m in per_robot["r1"] if isinstance(m, RoundAnswer)][-1]
    mu_last = np.concatenate([[m for m in per_robot[r] if isinstance(m, RoundAnswer)][-1].mu_plus
                              for r in ("r1", "r2", "r3", "r4")])
    assert last.converged and np.count_nonzero(mu_last) > 3
    for heap in stacks[:2]:
        assert all(np.any(heap.floats == v) for v in mu_last if v != 0.0), heap.name
    assert len(per_robot) == 4 and all(len(msgs) > 2 * (STEPS + FROZEN) for msgs in per_robot.values())


def test_contributions_are_fresh_encryptions(world, capture):
    """Same state, new ciphertext (fresh randomness); no ciphertext ever repeats, within or across robots."""
    _, fb, _, _, per_robot = world
    keys = [RawPrivateKey(*fixed_key(KEY_BITS, i)) for i in range(4)]
    seen: dict[int, tuple[str, int]] = {}
    for robot, msgs in per_robot.items():
        contribs = [m for m in msgs if isinstance(m, Contribution)]
        assert [m.step for m in contribs] == list(range(STEPS + FROZEN))
        for m in contribs:
            for c in m.ciphertexts:
                assert c not in seen, f"{robot} step {m.step} repeats {seen[c]}"
                seen[c] = (robot, m.step)
        frozen = contribs[STEPS:]
        owners = [keys[fb.layout.blocks[b].owner] for b in fb.contribution_blocks(fb.robots[robot])]

        def plaintexts(m) -> tuple[int, ...]:  # each ciphertext under its block owner's key
            return tuple(int(k.decrypt_crt(c)) for k, c in zip(owners, m.ciphertexts))

        plain = {plaintexts(m) for m in frozen}
        assert len(plain) == 1, robot  # control: the plaintexts really are the same ...
        assert len({m.ciphertexts for m in frozen}) == FROZEN  # ... and every ciphertext differs
        moving = [plaintexts(m) for m in contribs[:STEPS]]
        assert len(set(moving)) >= 2, robot  # the moving steps carried changing shares (and any
        # repeated plaintext among them was still a new ciphertext: ``seen`` above)
    assert not set(seen) & {int(c) for c in fb.columns.values()}
    for k in keys:
        k.close()


# --------------------------------------------------------------------------- sealed randomness

def _contributions(per_robot) -> list[tuple[str, Contribution]]:
    return [(r, m) for r, msgs in per_robot.items() for m in msgs if isinstance(m, Contribution)]


def _randomness_secrets(fb, per_robot) -> dict[str, list[int]]:
    """Per contribution, under its block owner's key: ``r^n mod n^2``, its inverse (the sealed
    payload), and the randomness ``T`` mod ``p^2`` with its inverse (what the owner tracks with)."""
    import gmpy2

    keys = [RawPrivateKey(*fixed_key(KEY_BITS, i)) for i in range(4)]
    out: dict[str, list[int]] = {"obfuscator r^n mod n^2": [], "inverse obfuscator mod n^2 (sealed payload)": [],
                                 "randomness mod p^2": [], "inverse randomness mod p^2": []}
    for robot, m in _contributions(per_robot):
        blocks = fb.contribution_blocks(fb.robots[robot])
        for b, c in zip(blocks, m.ciphertexts):
            key = keys[fb.layout.blocks[b].owner]
            g_m = key.plain(key.decrypt_crt(c))
            obf = int(c) * int(gmpy2.invert(g_m, key.n2)) % int(key.n2)
            t = obf % int(key.p2)
            out["obfuscator r^n mod n^2"].append(obf)
            out["inverse obfuscator mod n^2 (sealed payload)"].append(int(gmpy2.invert(obf, key.n2)))
            out["randomness mod p^2"].append(t)
            out["inverse randomness mod p^2"].append(int(gmpy2.invert(t, key.p2)))
    for k in keys:
        k.close()
    return out


def _key_forms(k: bytes) -> list[bytes]:
    import base64

    forms = [k, k.hex().encode(), k.hex().upper().encode()]
    for enc in (base64.b64encode, base64.urlsafe_b64encode):
        forms += [enc(k), enc(k).rstrip(b"=")]
    return forms


def _pair_key_secrets(robot_dirs) -> dict[str, bytes]:
    """Every robot's X25519 private key, and every pair key and AEAD key derived from them."""
    from pmpc.crypto.sealed import _aead_key
    from pmpc.provision import robot_model
    from tests.test_provision import _pair_keys

    out = {}
    for d in robot_dirs.values():
        store = load_robot_store(d)
        out[f"X25519 key of {store.info.robot}"] = store.x25519_private
        for pair, k in _pair_keys(store, robot_model(store.model).layout).items():
            out[f"pair key {pair}"] = k
            out[f"AEAD key of pair {pair}"] = _aead_key(k)
    return out


def _big_int_forms(v: int, width: int) -> list[bytes]:
    """Minimal and fixed-width big-endian (``width`` bytes for values below ``n``, twice that
    below ``n^2``), minimal little-endian."""
    minimal = (v.bit_length() + 7) // 8
    fixed = width if minimal <= width else 2 * width
    return [v.to_bytes(minimal, "big"), v.to_bytes(fixed, "big"), v.to_bytes(minimal, "little")]


def test_no_obfuscator_randomness_or_pair_key_reaches_the_coordinator(world, capture):
    """The sealed field's contents and keys are nowhere in the coordinator's heap, logs, bundle or frames."""
    _, fb, _, stacks, per_robot = world
    width = (int(fb.bundle.public_keys[0].n).bit_length() + 7) // 8
    needles: dict[bytes, str] = {}
    for what, values in _randomness_secrets(fb, per_robot).items():
        assert len(values) == sum(len(m.ciphertexts) for _, m in _contributions(per_robot)) > 200
        for v in values:
            for form in _big_int_forms(v, width):
                needles[form] = what
    keys = _pair_key_secrets(capture.robot_dirs)
    assert len(keys) == 10  # four X25519 keys; three pairs (each robot seals for the one behind), key and AEAD key
    for what, k in keys.items():
        for form in _key_forms(k):
            needles[form] = what
    assert min(map(len, needles)) >= 8
    leaks = []
    for hay in stacks:
        data = hay.binary + b"\0" + hay.text
        leaks += [f"{needles[form]} in {hay.name}" for form, _ in _find_bytes(data, {f: [f] for f in needles})]
    assert not leaks, leaks[:20]
    # Positive control: the same search finds a needle planted in a haystack.
    planted = next(iter(needles))
    assert _find_bytes(stacks[0].binary + b"junk" + planted, {planted: [planted]})
    # Positive controls: the same forms find what is there. A contribution ciphertext (as
    # big a number, public) is in the frames received, and r2's store holds its X25519 key.
    c = _contributions(per_robot)[-1][1].ciphertexts[-1]
    assert all(form in stacks[-1].binary for form in _big_int_forms(int(c), 2 * width)[:2])
    store = _bundle(capture.robot_dirs["r2"])
    held = sorted(what for what, k in keys.items() if any(form in store.binary for form in _key_forms(k)))
    assert held == ["X25519 key of r2"]  # its own key, and no pair or AEAD key on disk at all


def test_sealed_blobs_are_fresh_per_step_and_look_uniform(world):
    """Every follower receives one blob per step from the robot ahead: all distinct, of the
    fixed size, empty exactly where the sender owns the block, and the bytes near-uniform.

    The byte-frequency chi-square is a weak but honest complement to the AEAD
    argument: it would catch a constant or counter nonce, an unencrypted value or
    padding, or a blob reused across steps; it cannot show that AES-GCM output is
    pseudo-random (the cipher's assumption), and it says nothing about a
    coordinator that also holds a pair key (it never does: the tests above).
    """
    from pmpc.wire.messages import ciphertext_width, sealed_blob_size

    _, fb, _, _, per_robot = world
    lay = fb.layout
    assert lay.mode == "half"
    size = sealed_blob_size(ciphertext_width(int(fb.bundle.public_keys[0].n)))
    index = {name: i for name, i in fb.robots.items()}
    blobs = []
    for robot, m in _contributions(per_robot):
        i = index[robot]
        for b, blob in zip(fb.contribution_blocks(i), m.sealed):
            owner = lay.blocks[b].owner
            assert len(blob) == (0 if owner == i else size), (robot, m.step, b)
            if blob:
                blobs.append(blob)
    assert len(blobs) == 3 * (STEPS + FROZEN)  # r1 -> r2, r2 -> r3, r3 -> r4 every step
    assert len(set(blobs)) == len(blobs)  # fresh per step: the frozen steps' too
    assert len({b[:12] for b in blobs}) == len(blobs)  # no nonce repeats
    data = np.frombuffer(b"".join(blobs), dtype=np.uint8)
    counts = np.bincount(data, minlength=256)
    expected = data.size / 256
    chi2 = float(((counts - expected) ** 2 / expected).sum())
    assert chi2 < 400, chi2  # 255 degrees of freedom: mean 255, sd 22.6
    columns = data.reshape(len(blobs), -1)
    assert min(len(set(columns[:, j])) for j in range(columns.shape[1])) > 40  # no stuck byte position


def test_a_whole_number_float_is_a_count_in_a_heap_but_a_finding_everywhere_else():
    sc = Scales((20,), 20, 0)
    heap = Haystack("heap", np.array([11.0, 3.5]), counts_are_floats=True)
    frames = Haystack("frames", np.array([11.0, 3.5]))
    assert heap.hits(11.0, sc) == [] and heap.hits(3.5, sc) == ["float64 value"]
    assert frames.hits(11.0, sc) == ["float64 value"]
    # in the heap the weight is still found in its fixed-point form
    assert Haystack("heap", np.array([11.0]), {11 << 20}, counts_are_floats=True).hits(11.0, sc)
