"""The straightforward element-wise phe implementation of one PMPC iteration.

This is what the thesis did and what the packed engine is measured against:
every entry of ``eta H_mu`` and of ``eta c_mu`` is its own phe
``EncryptedNumber`` (phe's float encoding, obfuscated with a fresh
``r^n``); the coordinator computes, with phe's own operators,

    [[mu~_i]] = y_i + sum_j [[eta H_ij]] * y_j + [[eta c_i]]

for every dual ``i`` (dense, as written), and each robot decrypts the
entries of its own group with phe's ``decrypt``. No shortcut is taken on
its behalf: no packing, no skipping, phe's exponent alignment included.

Encrypting all ``n_mu^2`` entries takes minutes for 10 robots, so the offline
phase can be *sampled*: ``offline_sample=k`` encrypts ``k`` entries the
normal way (timed, then extrapolated to all entries) and the rest without
obfuscation (``r = 1``). That changes neither the numbers nor the cost of
an iteration (the same exponentiations on ciphertexts of the same size), only
how long the set-up takes to *run*; reports say when it was extrapolated.
"""

from __future__ import annotations

import time
from dataclasses import dataclass

import numpy as np

__all__ = ["ElementwiseBaseline", "BaselineTiming"]


@dataclass(frozen=True)
class BaselineTiming:
    """One baseline iteration: coordinator time and the slowest robot's decryption."""

    coord_s: float
    decrypt_s: float
    mu_tilde: np.ndarray

    @property
    def iter_s(self) -> float:
        return self.coord_s + self.decrypt_s


class ElementwiseBaseline:
    """Element-wise phe PMPC (see module docstring) for one QP and key pair."""

    def __init__(self, qp, public_key, private_key, offline_sample: int | None = None) -> None:
        self.qp, self.pk, self.sk = qp, public_key, private_key
        eta_H = qp.eta * np.asarray(qp.H_mu)
        n = eta_H.shape[0]
        total = n * n
        sample = total if offline_sample is None else max(1, min(offline_sample, total))
        t0 = time.perf_counter()
        flat = []
        for k, x in enumerate(eta_H.ravel()):
            if k == sample:
                timed = time.perf_counter() - t0
            flat.append(self.pk.encrypt(float(x)) if k < sample else self.pk.encrypt(float(x), r_value=1))
        if sample == total:
            timed = time.perf_counter() - t0
        self.offline_s = timed * total / sample
        self.offline_extrapolated = sample < total
        self.enc_H = [flat[i * n:(i + 1) * n] for i in range(n)]
        self.enc_c: list | None = None

    def begin_step(self, c_mu: np.ndarray) -> float:
        """Robots encrypt ``eta c_mu`` entry by entry; returns the time taken."""
        t0 = time.perf_counter()
        self.enc_c = [self.pk.encrypt(float(self.qp.eta * x)) for x in c_mu]
        return time.perf_counter() - t0

    def iteration(self, y: np.ndarray) -> BaselineTiming:
        """One element-wise encrypted iteration at public point ``y``."""
        if self.enc_c is None:
            raise RuntimeError("begin_step() must be called before iteration()")
        t0 = time.perf_counter()
        ys = [float(v) for v in y]
        results = []
        for i, row in enumerate(self.enc_H):
            acc = row[0] * ys[0]
            for j in range(1, len(ys)):
                acc = acc + row[j] * ys[j]
            results.append(acc + self.enc_c[i] + ys[i])
        coord = time.perf_counter() - t0
        mu_tilde = np.empty(len(ys))
        slowest = 0.0
        for g in self.qp.groups:
            t1 = time.perf_counter()
            for i in g:
                mu_tilde[i] = self.sk.decrypt(results[i])
            slowest = max(slowest, time.perf_counter() - t1)
        return BaselineTiming(coord, slowest, mu_tilde)
