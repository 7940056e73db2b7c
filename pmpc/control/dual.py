"""Dual solvers for the platoon QP: the thesis's PGS and accelerated FISTA.

Both run the same iteration (see :mod:`pmpc.dualstep`): an affine map at
the public point ``y`` (``mu~ = y + eta (H_mu y + c_mu)``), then per robot
group projection, stop test and restart share, then public momentum. The
affine map is a parameter, so the encrypted engine runs *this* loop with the
map computed over ciphertexts, and the iteration counts cannot drift apart.

- :data:`PGS`: the thesis's Algorithm 1: ``eta = 1/sigma_max(H_mu)``, stop
  when ``||mu+ - mu||_inf <= eta delta``, warm start ``mu0(k+1) = mu*(k)``.
- :data:`FISTA`: Nesterov extrapolation ``y = mu + beta (mu - mu_prev)`` with
  gradient-based adaptive restart and the stop test at the extrapolated
  point, ``||mu+ - y||_inf <= eta delta`` (docs/design.md, lever 4).

An optional iteration budget per step (real-time iteration, docs/design.md,
lever 11) stops after ``max_iter`` iterations with the current ``mu``; the step is
then reported as cut and the next step warm-starts from that ``mu``.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Callable, Sequence

import numpy as np

from pmpc.dualstep import Momentum, combine, robot_update

__all__ = ["DualSolver", "StepSolution", "PGS", "FISTA", "FISTA_CARRY", "SOLVERS", "run_iterations", "HARD_ITERATION_CAP"]

#: Without a budget a step still never runs away: this many iterations at most.
HARD_ITERATION_CAP = 20_000

Affine = Callable[[np.ndarray], np.ndarray]


@dataclass(frozen=True)
class StepSolution:
    """The dual solution of one control step."""

    mu: np.ndarray
    iterations: int
    converged: bool
    cut: bool
    restarts: int


def run_iterations(
    affine: Affine,
    groups: Sequence[np.ndarray],
    tol: float,
    mu0: np.ndarray,
    momentum: Momentum,
    max_iter: int | None = None,
    mu_max: float = math.inf,
) -> StepSolution:
    """Iterate the split dual step until every group converges or the budget ends.

    ``affine(y)`` returns ``mu~`` for the whole vector (the coordinator's
    part); projection, stop and restart tests run per group, as each robot
    would run them on its own decrypted group. ``momentum`` is the
    (public) momentum state; pass the same object every step to carry the
    Nesterov sequence across steps, a fresh one to restart it each step.
    """
    limit = HARD_ITERATION_CAP if max_iter is None else min(max_iter, HARD_ITERATION_CAP)
    restarts0 = momentum.restarts
    mu = np.array(mu0, dtype=float)
    y = mu.copy()
    iterations = 0
    converged = False
    while iterations < limit:
        mu_tilde = affine(y)
        iterations += 1
        updates = [robot_update(mu_tilde[g], y[g], mu[g], tol, mu_max) for g in groups]
        mu_plus, converged, restart_sum = combine(updates)
        if converged:
            mu = mu_plus
            break
        y = momentum.next_point(mu_plus, mu, restart_sum)
        mu = mu_plus
    cut = not converged and max_iter is not None and iterations >= max_iter
    return StepSolution(mu=mu, iterations=iterations, converged=converged, cut=cut,
                        restarts=momentum.restarts - restarts0)


@dataclass(frozen=True)
class DualSolver:
    """A named dual solver (plain or accelerated projected gradient)."""

    name: str
    accelerated: bool
    carry_momentum: bool = False

    def new_momentum(self) -> Momentum:
        """Momentum state for a new run (or a new step, if not carried)."""
        return Momentum(accelerated=self.accelerated)

    def solve(
        self,
        H_mu: np.ndarray,
        c_mu: np.ndarray,
        eta: float,
        delta: float,
        groups: Sequence[np.ndarray],
        mu0: np.ndarray,
        max_iter: int | None = None,
        affine: Affine | None = None,
        momentum: Momentum | None = None,
        mu_max: float | None = None,
    ) -> StepSolution:
        """Solve one step's dual; ``affine`` overrides the plaintext map.

        ``momentum`` is the state to continue from when the solver carries
        momentum across steps; ``None`` starts afresh.
        """
        if affine is None:
            def affine(y: np.ndarray) -> np.ndarray:
                return y + eta * (H_mu @ y + c_mu)
        if momentum is None or not self.carry_momentum:
            momentum = self.new_momentum()
        cap = math.inf if mu_max is None else mu_max
        return run_iterations(affine, groups, eta * delta, mu0, momentum, max_iter, cap)

    def solve_qp(self, qp, c_mu: np.ndarray, mu0: np.ndarray, max_iter: int | None = None,
                 momentum: Momentum | None = None) -> StepSolution:
        """Convenience: solve with the matrices of a :class:`~pmpc.control.qp.PlatoonQP`."""
        return self.solve(qp.H_mu, c_mu, qp.eta, qp.params.delta, qp.groups, mu0, max_iter,
                          momentum=momentum, mu_max=qp.params.mu_max)


PGS = DualSolver("pgs", accelerated=False)
FISTA = DualSolver("fista", accelerated=True)
#: FISTA whose Nesterov sequence ``t`` carries on from step to step (restart
#: still resets it): measured fewer iterations on the reference scenario.
FISTA_CARRY = DualSolver("fista-carry", accelerated=True, carry_momentum=True)
SOLVERS = {s.name: s for s in (PGS, FISTA, FISTA_CARRY)}
