"""The public part of one dual iteration: projection, stop test, momentum.

One iteration of the dual projected gradient splits into

1. the *affine map* ``mu~ = y + eta (H_mu y + c_mu)`` at the public point
   ``y``: this needs ``H_mu`` and ``c_mu``, which are private, so in the
   encrypted system the coordinator computes it over ciphertexts;
2. per robot, on its own group of duals (it decrypts ``mu~`` of its group):
   projection ``mu+ = max(0, mu~)``, the stop test
   ``||mu+ - y||_inf <= eta delta`` and its share ``s_i`` of the restart test;
3. momentum (FISTA with gradient-based adaptive restart) on public vectors.

Parts 2 and 3 only touch public values (``mu``, ``y`` and the projected
result are public in the thesis's scheme), so this module holds no model and
is imported by the plaintext solvers, the robots and the coordinator alike.
The restart test ``(y - mu+)'(mu+ - mu) > 0`` is a sum over every robot's
duals: each robot reports its share and the coordinator adds them up, which
is why momentum is applied on the coordinator side of the protocol (it needs
only public numbers; the robots can recompute and check it).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

__all__ = ["RobotUpdate", "Momentum", "robot_update", "combine", "SOLVER_NAMES", "DEFAULT_SOLVER"]

#: The dual solvers a fleet can be provisioned with (public: the coordinator runs their momentum).
SOLVER_NAMES = ("pgs", "fista", "fista-carry")
#: What ``pmpc provision`` and ``pmpc demo`` provision unless told otherwise: the
#: fewest iterations per step (docs/performance.md, V = 4: 726 against fista's 976, pgs's 2230).
#: ``pmpc replicate`` defaults to pgs, the thesis's algorithm it replicates.
DEFAULT_SOLVER = "fista-carry"


@dataclass(frozen=True)
class RobotUpdate:
    """What one robot reports for its group after one iteration."""

    mu_plus: np.ndarray
    converged: bool
    restart_share: float


def robot_update(mu_tilde: np.ndarray, y: np.ndarray, mu: np.ndarray, tol: float,
                 mu_max: float = math.inf) -> RobotUpdate:
    """Project a group of ``mu~`` and run the stop and restart tests on it.

    ``tol`` is ``eta * delta``. For the plain projected gradient ``y == mu``,
    so the stop test is the thesis's ``||mu+ - mu||_inf <= eta delta``.
    ``mu_max`` (finite: soft constraints, see :class:`pmpc.control.qp.PlatoonParams`)
    makes the projection onto the box ``[0, mu_max]``.
    """
    mu_plus = np.clip(mu_tilde, 0.0, mu_max)
    step = mu_plus - y
    converged = bool(step.size == 0 or float(np.max(np.abs(step))) <= tol)
    share = float(np.dot(y - mu_plus, mu_plus - mu))
    return RobotUpdate(mu_plus=mu_plus, converged=converged, restart_share=share)


@dataclass
class Momentum:
    """Nesterov momentum state with gradient-based adaptive restart.

    ``accelerated=False`` gives the thesis's plain projected gradient
    (``y = mu+`` every iteration).
    """

    accelerated: bool = True
    t: float = 1.0
    restarts: int = 0

    def next_point(self, mu_plus: np.ndarray, mu: np.ndarray, restart_sum: float) -> np.ndarray:
        """The next extrapolated point ``y`` from the new and previous iterates."""
        if not self.accelerated:
            return mu_plus
        if restart_sum > 0.0:
            self.t = 1.0
            self.restarts += 1
            return mu_plus
        t_next = 0.5 * (1.0 + math.sqrt(1.0 + 4.0 * self.t * self.t))
        beta = (self.t - 1.0) / t_next
        self.t = t_next
        return mu_plus + beta * (mu_plus - mu)


def combine(updates: list[RobotUpdate]) -> tuple[np.ndarray, bool, float]:
    """Join the robots' group updates (in group order) into the full vector."""
    mu_plus = np.concatenate([u.mu_plus for u in updates])
    return mu_plus, all(u.converged for u in updates), sum(u.restart_share for u in updates)
