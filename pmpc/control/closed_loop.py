"""The thesis's closed-loop reference scenario (chapter 5), in plaintext.

The plant is the model itself (double integrators), as in the thesis: each
step the platoon's gaps and speeds give ``c_mu`` (gap form), the dual solver
runs warm-started from the previous step's ``mu*``, and every robot applies
the first acceleration of its plan. The step's dual solve is pluggable so
the encrypted engine runs the same loop.
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field
from typing import Callable

import numpy as np

from pmpc.control.dual import DualSolver, StepSolution
from pmpc.control.qp import PlatoonQP, thesis_start

__all__ = ["LoopTrace", "run_closed_loop", "plaintext_step"]

#: ``step(qp, states, mu0, max_iter) -> StepSolution``; a step function
#: keeps whatever state it carries between steps (e.g. momentum) itself.
StepFn = Callable[[PlatoonQP, list, np.ndarray, "int | None"], StepSolution]


@dataclass
class LoopTrace:
    """Everything the closed loop did, step by step (arrays are steps x robots)."""

    dt: float
    positions: np.ndarray
    speeds: np.ndarray
    accels: np.ndarray
    iterations: np.ndarray
    cut: np.ndarray
    converged: np.ndarray
    wall_s: float = 0.0
    extra: dict = field(default_factory=dict)

    @property
    def gaps(self) -> np.ndarray:
        """Gap between robot ``i-1`` and ``i`` (point masses, as the thesis)."""
        return self.positions[:, :-1] - self.positions[:, 1:]

    def summary(self, qp: PlatoonQP, solver: str) -> dict:
        p = qp.params
        gaps = self.gaps
        return {
            "vehicles": p.vehicles,
            "n_mu": p.n_mu,
            "steps": int(len(self.iterations)),
            "solver": solver,
            "iterations_total": int(self.iterations.sum()),
            "iterations_max": int(self.iterations.max()),
            "min_gap_m": float(gaps.min()),
            "min_gap_pair": [int(np.unravel_index(gaps.argmin(), gaps.shape)[1]) + 1,
                             int(np.unravel_index(gaps.argmin(), gaps.shape)[1]) + 2],
            "max_gap_violation_m": float(max(0.0, p.d_safe - gaps.min())),
            "max_leader_speed": float(self.speeds[:, 0].max()),
            "final_speeds": [float(v) for v in self.speeds[-1]],
            "steps_cut": int(self.cut.sum()),
            "steps_not_converged": int((~self.converged).sum()),
            "wall_s": round(self.wall_s, 4),
            "d_safe_m": p.d_safe,
            "delta": p.delta,
        }


def plaintext_step(solver: DualSolver) -> StepFn:
    """A step function that solves the dual in plaintext with ``solver``."""
    momentum = solver.new_momentum()

    def step(qp: PlatoonQP, states: list, mu0: np.ndarray, max_iter: int | None) -> StepSolution:
        return solver.solve_qp(qp, qp.c_mu(states), mu0, max_iter, momentum=momentum)

    return step


def run_closed_loop(
    qp: PlatoonQP,
    step: StepFn,
    steps: int = 300,
    length_scale: float = 1.0,
    max_iter: int | None = None,
    positions: np.ndarray | None = None,
    speeds: np.ndarray | None = None,
) -> LoopTrace:
    """Run ``steps`` control steps from the thesis start (or the given state)."""
    p = qp.params
    pos0, vel0 = thesis_start(p, length_scale)
    pos = np.array(pos0 if positions is None else positions, dtype=float)
    vel = np.array(vel0 if speeds is None else speeds, dtype=float)
    V, dt = p.vehicles, p.dt
    out = {k: [] for k in ("p", "v", "a", "it", "cut", "conv")}
    mu = np.zeros(p.n_mu)
    t0 = time.perf_counter()
    for _ in range(steps):
        out["p"].append(pos.copy())
        out["v"].append(vel.copy())
        states = qp.local_states(pos[:-1] - pos[1:], vel)
        sol = step(qp, states, mu, max_iter)
        mu = sol.mu
        a = np.array([qp.robot_slice(i).inputs(mu, vel[i])[0] for i in range(V)])
        pos = pos + dt * vel
        vel = vel + dt * a
        out["a"].append(a)
        out["it"].append(sol.iterations)
        out["cut"].append(sol.cut)
        out["conv"].append(sol.converged)
    wall = time.perf_counter() - t0
    return LoopTrace(
        dt=dt,
        positions=np.array(out["p"]),
        speeds=np.array(out["v"]),
        accels=np.array(out["a"]),
        iterations=np.array(out["it"]),
        cut=np.array(out["cut"], dtype=bool),
        converged=np.array(out["conv"], dtype=bool),
        wall_s=wall,
    )
