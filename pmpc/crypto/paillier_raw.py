"""Raw Paillier on phe keys with gmpy2: CRT obfuscators, half and CRT decryption.

phe's ``encrypt``/``decrypt`` add a float encoding and, for ``r^n``, a full
exponentiation modulo ``n^2`` on every call. The packed engine works on
integers it encodes itself (:mod:`pmpc.wire.packed`), so it needs the raw
layer, and it can be faster where the key holder knows ``p`` and ``q``:

- :meth:`RawPrivateKey.obfuscator_for`: ``r^n mod n^2`` by CRT, computing
  modulo ``p^2`` and ``q^2`` separately with exponents ``n mod p(p-1)`` and
  ``n mod q(q-1)`` (the orders of those groups), then recombining: the same
  value as phe's, about half the cost, and the halves can run in parallel.
  :meth:`RawPrivateKey.obfuscator` draws a random one with half-length
  exponents (same distribution, see its docstring): about a quarter of phe's cost.
- :meth:`RawPrivateKey.decrypt_half`: ``m mod p`` from
  ``L(c^(p-1) mod p^2) * hp mod p``: one exponentiation with a half-size
  modulus. It *is* ``m`` when the packed value was made to stay below ``p``
  (layout mode ``"half"``).
- :meth:`RawPrivateKey.decrypt_crt`: both halves, the ``q`` half on a worker
  thread. gmpy2 releases the GIL only if the *calling thread's* context has
  ``allow_release_gil`` set (contexts are per thread), so the worker sets it
  in its initializer and the caller runs its half inside a local context.

Encryption uses ``g = n + 1``, so ``g^m = 1 + m n mod n^2`` (no
exponentiation); ciphertexts are exactly phe's (phe decrypts them).
"""

from __future__ import annotations

import secrets
from concurrent.futures import ThreadPoolExecutor

import gmpy2
from gmpy2 import mpz

__all__ = ["RawPublicKey", "RawPrivateKey", "release_gil_in_this_thread"]


def release_gil_in_this_thread() -> None:
    """Let gmpy2 release the GIL in the current thread (its own context)."""
    gmpy2.get_context().allow_release_gil = True


class RawPublicKey:
    """``n``, ``n^2`` as mpz, and the operations anyone may do with them."""

    def __init__(self, public_key) -> None:
        self.phe = public_key
        self.n = mpz(public_key.n)
        self.n2 = self.n * self.n
        self.key_bits = int(self.n.bit_length())

    def plain(self, m: int) -> mpz:
        """``g^m mod n^2 = 1 + (m mod n) n``: a deterministic, *unobfuscated* encoding.

        Only for public plaintexts (the coordinator adding public ``y``).
        """
        return (1 + (mpz(m) % self.n) * self.n) % self.n2

    def encrypt_with(self, m: int, obfuscator: int) -> mpz:
        """Encrypt ``m mod n`` with a precomputed ``r^n mod n^2``."""
        return self.plain(m) * obfuscator % self.n2

    def obfuscator(self, parallel: bool = False) -> mpz:
        """A fresh random ``r^n mod n^2`` with the public key only: one full exponentiation.

        What a robot pays for a share of another robot's block (one key per
        robot): without ``p`` and ``q`` there is no CRT, so it costs
        about 4x the key holder's :meth:`RawPrivateKey.obfuscator`; pools fill
        it in idle time. ``parallel`` is ignored (no halves).
        """
        return gmpy2.powmod(self.random_unit(), self.n, self.n2)

    def random_unit(self) -> mpz:
        """A uniformly random ``r`` in ``Z_n^*`` (from the OS CSPRNG)."""
        while True:
            r = mpz(secrets.randbelow(int(self.n) - 1) + 1)
            if gmpy2.gcd(r, self.n) == 1:
                return r


class RawPrivateKey(RawPublicKey):
    """The key holder's view: ``p < q`` (phe's order), ``p^2``, ``q^2``, CRT constants."""

    def __init__(self, public_key, private_key) -> None:
        super().__init__(public_key)
        self.p, self.q = mpz(private_key.p), mpz(private_key.q)
        self.p2, self.q2 = self.p * self.p, self.q * self.q
        self.hp, self.hq = mpz(private_key.hp), mpz(private_key.hq)
        self.p_inverse = mpz(private_key.p_inverse)  # p^-1 mod q
        self.p2_inverse = gmpy2.invert(self.p2, self.q2)  # (p^2)^-1 mod q^2
        self.exp_p = self.n % (self.p * (self.p - 1))
        self.exp_q = self.n % (self.q * (self.q - 1))
        #: Plaintexts below this many bits are recovered by :meth:`decrypt_half`.
        self.half_bits = int(self.p.bit_length()) - 1
        self._pool: ThreadPoolExecutor | None = None

    # --- parallel halves ---------------------------------------------------
    def _executor(self) -> ThreadPoolExecutor:
        if self._pool is None:
            self._pool = ThreadPoolExecutor(1, thread_name_prefix="pmpc-crt",
                                            initializer=release_gil_in_this_thread)
        return self._pool

    def close(self) -> None:
        """Stop the worker thread (if one was started)."""
        if self._pool is not None:
            self._pool.shutdown(wait=True)
            self._pool = None

    def _both(self, fp, fq, parallel: bool) -> tuple[mpz, mpz]:
        if not parallel:
            return fp(), fq()
        fut = self._executor().submit(fq)
        # The calling thread must release the GIL too, or the halves serialise.
        # Set it on this thread's context directly: gmpy2 2.1 (Debian bookworm,
        # the robot's) has no context(ctx, **kw) and does not restore on exit.
        release_gil_in_this_thread()
        return fp(), fut.result()

    # --- obfuscators -----------------------------------------------------------
    def obfuscator(self, parallel: bool = False) -> mpz:
        """A fresh random ``r^n mod n^2``, by CRT on Teichmueller lifts.

        For uniform ``r`` in ``Z_n^*``, ``r^n mod p^2`` is uniform on the
        order-``(p-1)`` subgroup of ``Z_{p^2}^*``, which is exactly the set of
        ``t^p mod p^2`` for ``t`` in ``Z_p^*`` (``t -> t^q`` permutes ``Z_p^*``
        because ``gcd(n, phi(n)) = 1``). So drawing ``t_p``, ``t_q`` uniformly
        and combining ``t_p^p mod p^2`` and ``t_q^q mod q^2`` gives the same
        distribution with a half-length exponent per half.
        """
        tp = mpz(secrets.randbelow(int(self.p) - 1) + 1)
        tq = mpz(secrets.randbelow(int(self.q) - 1) + 1)
        xp, xq = self._both(lambda: gmpy2.powmod(tp, self.p, self.p2),
                            lambda: gmpy2.powmod(tq, self.q, self.q2), parallel)
        return self._crt_square(xp, xq)

    def obfuscator_for(self, r: int, parallel: bool = False) -> mpz:
        """``r^n mod n^2`` for a given ``r`` by CRT (bit-for-bit phe's; known answers)."""
        r = mpz(r)
        xp, xq = self._both(lambda: gmpy2.powmod(r % self.p2, self.exp_p, self.p2),
                            lambda: gmpy2.powmod(r % self.q2, self.exp_q, self.q2), parallel)
        return self._crt_square(xp, xq)

    def _crt_square(self, xp: mpz, xq: mpz) -> mpz:
        return xp + self.p2 * ((xq - xp) * self.p2_inverse % self.q2)

    def encrypt(self, m: int, r: int | None = None) -> mpz:
        """Fresh encryption with an obfuscator computed now (``r`` for known answers)."""
        return self.encrypt_with(m, self.obfuscator() if r is None else self.obfuscator_for(r))

    # --- decryption ------------------------------------------------------------
    def _half_p(self, c: mpz) -> mpz:
        u = gmpy2.powmod(c, self.p - 1, self.p2)
        return (u - 1) // self.p * self.hp % self.p

    def _half_q(self, c: mpz) -> mpz:
        u = gmpy2.powmod(c, self.q - 1, self.q2)
        return (u - 1) // self.q * self.hq % self.q

    def decrypt_half(self, c: int) -> mpz:
        """``m mod p``: the plaintext itself when it is known to be below ``p``."""
        return self._half_p(mpz(c))

    def decrypt_crt(self, c: int, parallel: bool = True) -> mpz:
        """``m mod n`` by CRT, the two halves in parallel unless ``parallel=False``."""
        c = mpz(c)
        mp, mq = self._both(lambda: self._half_p(c), lambda: self._half_q(c), parallel)
        return mp + self.p * ((mq - mp) * self.p_inverse % self.q)
