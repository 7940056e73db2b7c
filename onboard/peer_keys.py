"""The keys a robot encrypts to and seals with: its neighbours', as the fleet owner signed them.

Every robot has its own Paillier key. Robot ``i`` encrypts its
share of robot ``o``'s block under ``o``'s public key, and seals that
share's randomness for ``o`` with a pair key derived from the two robots'
X25519 keys (:func:`pmpc.crypto.sealed.derive_pair_keys`). Both come from
key statements signed by the fleet CA (:mod:`pmpc.crypto.key_statement`):
the store's, made at provisioning, and newer ones the coordinator relays
after a re-key (Welcome, KeyUpdate). A statement that does not verify, is
older than one already known, or names another key for this robot itself
is refused: an untrusted coordinator can relay keys but not choose them.

The newest statements a robot has seen are kept in ``seen_path`` (a
state file outside the read-only key store, ``pmpc onboard --state-dir``):
without it, a robot restarted after a neighbour's re-key would fall back to
its store's floor, and a coordinator could hand it the retired key again.
The file holds signed, public statements only; each is verified again when
loaded, and one that does not verify or is older is ignored (logged).

Obfuscators for a neighbour's key cost a full exponentiation (no CRT
without its factors), so each owner gets its own pool, filled in idle time
by the client's refill threads. ``short_exponent=True`` (the client's
default) fills them with DJN's short-exponent randomness
(:mod:`pmpc.crypto.short_exp`, ~30x cheaper, DCR plus DJN's short-exponent
assumption, docs/threat-model-randomness.md); ``pmpc onboard
--neighbour-randomness full`` keeps uniform ``r^n`` at a full
exponentiation per share.
"""

from __future__ import annotations

from pathlib import Path
from typing import Sequence

from pmpc.crypto.key_statement import KeySet, StatementError, ca_public_key, verify_statement
from pmpc.crypto.paillier_raw import RawPrivateKey, RawPublicKey
from pmpc.crypto.pool import ObfuscatorPool
from pmpc.crypto.sealed import Sealer, derive_pair_keys
from pmpc.crypto.short_exp import ShortExponentRandomness
from pmpc.errors import UserError
from pmpc.wire.messages import ciphertext_width
from pmpc.wire.packed import key_fingerprint

__all__ = ["PeerKeys"]


class PeerKeys:
    """Robot ``model.index``'s view of the fleet's keys (see the module docstring)."""

    def __init__(self, store, model, key: RawPrivateKey, pool: ObfuscatorPool, pool_size: int = 16,
                 short_exponent: bool = False, seen_path: Path | None = None) -> None:
        self.index, self.layout = model.index, model.layout
        self.fleet_id = store.info.fleet_id
        self.key, self.pool, self.pool_size = key, pool, pool_size
        self.short_exponent = short_exponent
        self.x25519 = store.x25519_private
        ca_path = store.tls_paths.get("ca")
        if ca_path is None or not store.statements or self.x25519 is None:
            raise UserError(f"{store.info.directory}: key store has no fleet CA, key statements or X25519 "
                            f"key (made by an older pmpc: provision the fleet again)")
        self.ca = ca_public_key(Path(ca_path).read_bytes())
        try:
            self.keys = KeySet(self.fleet_id, (verify_statement(b, self.ca, self.fleet_id)
                                               for b in store.statements))
            if self.keys[self.index].fingerprint != key_fingerprint(key.n):
                raise StatementError("the store's statement for this robot names another key")
        except StatementError as exc:
            raise UserError(f"{store.info.directory}: {exc}") from None
        self.seen_path = None if seen_path is None else Path(seen_path)
        self._load_seen()
        self.owners = self.layout.encrypts_to(self.index)
        self.epoch = self.keys.epoch
        self.peers: dict[int, tuple[RawPublicKey, ObfuscatorPool]] = {}
        self._build_peers()

    def _load_seen(self) -> None:
        """Raise the floor to the newest statements this robot saw before (see module doc)."""
        import base64
        import json
        import logging

        if self.seen_path is None or not self.seen_path.exists():
            return
        log = logging.getLogger("pmpc.onboard.keys")
        try:
            blobs = [base64.b64decode(t, validate=True) for t in json.loads(self.seen_path.read_text())["statements"]]
        except (OSError, ValueError, KeyError, TypeError) as exc:
            log.warning("event=seen_keys_unreadable path=%s reason=%r (keeping the store's keys)", self.seen_path, exc)
            return
        for blob in blobs:
            try:
                self.keys.update(self._verified(blob))
            except StatementError as exc:
                log.warning("event=seen_key_ignored path=%s reason=%r", self.seen_path, str(exc))

    def _verified(self, blob: bytes):
        """The statement in ``blob`` if the fleet CA signed it and it keeps this robot's own key."""
        st = verify_statement(blob, self.ca, self.fleet_id)
        if st.index == self.index and st.fingerprint != key_fingerprint(self.key.n):
            raise StatementError("a statement names another key for this robot (not this store's)")
        return st

    def _save_seen(self) -> None:
        import base64
        import json

        from pmpc.crypto.keystore import atomic_write

        if self.seen_path is None:
            return
        doc = {"format": "pmpc-seen-keys", "fleet_id": self.fleet_id,
               "statements": [base64.b64encode(st.blob).decode() for _, st in sorted(self.keys.statements.items())]}
        self.seen_path.parent.mkdir(parents=True, exist_ok=True)
        atomic_write(self.seen_path, (json.dumps(doc, indent=1) + "\n").encode(), mode=0o600)

    @property
    def width(self) -> int:
        """Ciphertext width on the wire (every key of a fleet has the same size)."""
        return ciphertext_width(int(self.key.n))

    def _build_peers(self) -> None:
        """A public key and a pool for each owner whose key is new or changed."""
        for o in self.owners:
            if o not in self.keys:
                continue
            old = self.peers.get(o)
            if old is not None and int(old[0].n) == self.keys[o].n:
                continue
            pub = RawPublicKey(self.keys[o].public_key())
            source = ShortExponentRandomness(pub.n) if self.short_exponent else pub
            self.peers[o] = (pub, ObfuscatorPool(source, self.pool_size))

    def pools(self) -> list[ObfuscatorPool]:
        """Every pool the refill thread keeps full: own first."""
        return [self.pool] + [pool for _, pool in self.peers.values()]

    def sealer(self) -> Sealer:
        """Pair keys with every robot this one seals for or opens from, under the keys in force."""
        pairs = derive_pair_keys(self.fleet_id, self.index, self.x25519, self.keys, self.layout)
        return Sealer(self.fleet_id, self.index, pairs, self.width, self.key.n2)

    def accept(self, blobs: Sequence[bytes], epoch: int) -> bool:
        """Take the statements of a Welcome or KeyUpdate; True if a key in use changed.

        Raises :class:`StatementError` for a statement that does not verify,
        is older than one known, or would change this robot's own key.
        """
        # All or nothing: every statement is checked against a copy before any is used, so a
        # bad one behind a good one cannot leave the keys changed and the pools not.
        trial = KeySet(self.fleet_id, self.keys.statements.values())
        changed = False
        for blob in blobs:
            changed |= trial.update(self._verified(blob))
        self.keys = trial
        self.epoch = max(self.epoch, int(epoch))
        if changed:
            self._build_peers()
            self._save_seen()
        return changed
