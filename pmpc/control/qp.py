"""The platoon QP of thesis chapter 4, condensed over the horizon, and its dual.

Every robot is a double integrator ``p+ = p + t v``, ``v+ = v + t a`` with
its own quadratic cost on the velocity error and the input; the leader's
speed is capped at ``v_platoon`` and neighbours keep ``d_safe`` apart. The
QP in the inputs only (thesis eq. 4-12) is

    min_u 1/2 u'Hu + (F x~0)'u   s.t.  E u <= e(x0)

and its Lagrange dual has the gradient ``H_mu mu + c_mu`` with
``H_mu = -E H^-1 E'`` and ``c_mu = -E H^-1 F x~0 - e``.

Two forms of ``c_mu`` are built, and they are the same numbers:

- the thesis's *absolute* form, from every robot's ``[p, v]``;
- the *gap* form (docs/design.md, method: "positions only enter through gaps"): with zero
  position weight, positions only appear in the coupling rows, as
  ``p_i - p_{i-1} = -gap_i``. Robot ``i``'s local state ``s_i`` is
  ``[v_1, 1]`` for the leader and ``[gap_i, v_i, 1]`` for a follower, and
  ``c_mu = sum_i G[i] @ s_i``. ``G[i]`` is robot ``i``'s private model slice
  (its set-point, ``d_safe`` or ``v_platoon`` and its dynamics live in it),
  so each robot can contribute its own part of ``[[c_mu]]`` without telling
  anyone its state.

Dual ``j`` is *owned* by one robot: the leader owns its ``N`` speed-cap rows,
follower ``i`` owns the ``N - 1`` coupling rows with robot ``i - 1``.
Duals are ordered by owner, so ``groups[i]`` is a contiguous range; a robot
decrypts exactly its own group every iteration.
"""

from __future__ import annotations

from dataclasses import dataclass, field, replace
from functools import cached_property

import numpy as np

__all__ = ["PlatoonParams", "PlatoonQP", "RobotSlice", "build_qp", "dare_velocity_weight", "thesis_start"]


@dataclass(frozen=True)
class PlatoonParams:
    """Parameters of the platoon MPC (thesis section 5-1 defaults, full scale).

    The model is a double integrator: it has no mass and no time constant
    (the input is the acceleration), so there is no such parameter to set.
    """

    vehicles: int
    horizon: int = 10
    dt: float = 0.1
    q_lead: float = 15.0
    q_follow: float = 11.0
    r: float = 1.0
    v_lead: float = 13.0
    v_follow: float = 15.725
    v_platoon: float = 14.0
    d_safe: float = 10.0
    delta: float = 0.01
    #: Soft constraints with an exact L1 penalty ``mu_max`` per unit of violation.
    #: In the dual this is the box ``0 <= mu <= mu_max`` (the projection clips),
    #: so the solution is the hard-constrained one whenever that one needs
    #: ``mu < mu_max``; when a *measured* state already violates a constraint
    #: (a real gap dips below d_safe by sensor noise) the hard QP's dual grows
    #: without useful bound (1 cm below d_safe: mu ~ 900, ~500 iterations)
    #: and the soft one caps the effort instead. ``None``: hard (the thesis).
    mu_max: float | None = None
    #: Time headway ``h`` of the coupling constraint (s):
    #: ``p_i(k) + h v_i(k) <= p_(i-1)(k) - d_safe``, i.e. follower ``i`` keeps
    #: ``d_safe + h v_i`` (Ploeg et al.'s constant time-gap spacing policy, as
    #: in Plexe's ACC/CACC). It only adds the follower's own speed to the rows
    #: it owns, so it lives in its own slice. 0: the thesis's constant spacing.
    headway: float = 0.0
    #: Per-robot values, leader first (``None``: the fleet-wide value above for every
    #: robot). Each robot's weights, set-point, ``d_safe`` and headway only enter its
    #: own slice, which is what lets a key store carry one robot's parameters alone.
    #: ``d_safe_each[0]`` and ``headway_each[0]`` are the leader's and unused by the
    #: QP (it has no coupling row); ``v_platoon`` is the leader's own already.
    q_each: tuple[float, ...] | None = None
    r_each: tuple[float, ...] | None = None
    v_set_each: tuple[float, ...] | None = None
    d_safe_each: tuple[float, ...] | None = None
    headway_each: tuple[float, ...] | None = None

    def __post_init__(self) -> None:
        if self.vehicles < 2:
            raise ValueError(f"a platoon needs at least 2 vehicles, got {self.vehicles}")
        if self.horizon < 2:
            raise ValueError(f"the horizon must be at least 2 steps, got {self.horizon}")
        for name in ("dt", "q_lead", "q_follow", "r", "delta"):
            if not getattr(self, name) > 0:
                raise ValueError(f"{name} must be > 0, got {getattr(self, name)}")
        if not self.headway >= 0:
            raise ValueError(f"headway must be >= 0, got {self.headway}")
        if self.mu_max is not None and not self.mu_max > 0:
            raise ValueError(f"mu_max must be > 0 or None, got {self.mu_max}")
        for name, low in (("q_each", 0.0), ("r_each", 0.0), ("v_set_each", None), ("d_safe_each", None),
                          ("headway_each", None)):
            self._check_each(name, low)

    def _check_each(self, name: str, positive_from: float | None) -> None:
        """A per-robot tuple has one finite value per robot (weights > 0, headways >= 0)."""
        values = getattr(self, name)
        if values is None:
            return
        if len(values) != self.vehicles or not all(np.isfinite(values)):
            raise ValueError(f"{name} needs {self.vehicles} finite values, got {values!r}")
        if positive_from is not None and not all(v > positive_from for v in values):
            raise ValueError(f"{name} must be > 0, got {values!r}")
        if name == "headway_each" and not all(v >= 0 for v in values):
            raise ValueError(f"headway_each must be >= 0, got {values!r}")

    def soft(self, factor: float = 32.0) -> "PlatoonParams":
        """Soft constraints with ``mu_max = factor * V * d_safe``.

        The deployed default: 32 V d_safe is above twice the largest dual of
        the thesis's transients (V=4: 600 vs 1280 full scale; V=10: 1816 vs
        3200), so those stay exactly the hard solution.
        """
        return replace(self, mu_max=factor * self.vehicles * self.d_safe)

    def scaled(self, factor: float) -> "PlatoonParams":
        """The same scenario with every length and speed multiplied by ``factor``.

        With the same weights the scaled QP's solution is exactly the original
        one times ``factor`` (the QP is homogeneous in lengths), so solvers
        take the same iterations. ``delta`` is a length/speed too.
        """
        def times(values: tuple[float, ...] | None) -> tuple[float, ...] | None:
            return None if values is None else tuple(v * factor for v in values)

        return replace(
            self,
            v_lead=self.v_lead * factor,
            v_follow=self.v_follow * factor,
            v_platoon=self.v_platoon * factor,
            d_safe=self.d_safe * factor,
            delta=self.delta * factor,
            mu_max=None if self.mu_max is None else self.mu_max * factor,
            v_set_each=times(self.v_set_each),
            d_safe_each=times(self.d_safe_each),
        )

    def _each(self, values: tuple[float, ...] | None, leader: float, follower: float) -> np.ndarray:
        """One value per robot: the per-robot tuple, else ``leader`` then ``follower`` for the rest."""
        if values is not None:
            return np.array(values, dtype=float)
        return np.array([leader] + [follower] * (self.vehicles - 1), dtype=float)

    @property
    def setpoints(self) -> np.ndarray:
        """Velocity set-point of each robot (leader first)."""
        return self._each(self.v_set_each, self.v_lead, self.v_follow)

    @property
    def qs(self) -> np.ndarray:
        """Speed-error weight of each robot (leader first)."""
        return self._each(self.q_each, self.q_lead, self.q_follow)

    @property
    def rs(self) -> np.ndarray:
        """Input weight of each robot (leader first)."""
        return self._each(self.r_each, self.r, self.r)

    @property
    def d_safes(self) -> np.ndarray:
        """Each robot's ``d_safe`` (entry 0, the leader's, is not used by the QP)."""
        return self._each(self.d_safe_each, self.d_safe, self.d_safe)

    @property
    def headways(self) -> np.ndarray:
        """Each robot's time headway (entry 0, the leader's, is not used by the QP)."""
        return self._each(self.headway_each, self.headway, self.headway)

    @property
    def n_mu(self) -> int:
        """Number of dual variables, ``N + (N-1)(V-1)`` (thesis section 4-2-4)."""
        return self.horizon + (self.horizon - 1) * (self.vehicles - 1)


def thesis_start(params: PlatoonParams, scale: float = 1.0) -> tuple[np.ndarray, np.ndarray]:
    """The thesis's initial positions and speeds: leader at 0, gaps 13 m then 15 m.

    ``scale`` multiplies the lengths (1/20 for robot scale); speeds are the
    set-points, which ``params`` already carries at its scale.
    """
    V = params.vehicles
    pos = np.array([0.0] + [-(13.0 + 15.0 * (i - 1)) * scale for i in range(1, V)])
    return pos, params.setpoints.copy()


def dare_velocity_weight(q: float, r: float, dt: float) -> float:
    """Terminal velocity weight: the DARE solution for the double integrator.

    With zero position weight the Riccati solution is ``diag(0, p)`` where
    ``p`` solves the scalar DARE of ``v+ = v + dt a``:
    ``p = q + p - (dt p)^2 / (r + dt^2 p)``, i.e. ``dt^2 p^2 - q dt^2 p - q r = 0``.
    Checked against scipy's ``solve_discrete_are`` in the tests.
    """
    a, b, c = dt * dt, -q * dt * dt, -q * r
    return float((-b + np.sqrt(b * b - 4 * a * c)) / (2 * a))


def _prediction(horizon: int, dt: float) -> tuple[np.ndarray, np.ndarray]:
    """``P`` (2N x 2) and ``S`` (2N x N) with ``[x(1); ...; x(N)] = P x0 + S u``."""
    A = np.array([[1.0, dt], [0.0, 1.0]])
    B = np.array([[0.0], [dt]])
    P = np.zeros((2 * horizon, 2))
    S = np.zeros((2 * horizon, horizon))
    Ak = np.eye(2)
    for k in range(horizon):
        Ak = A @ Ak
        P[2 * k : 2 * k + 2] = Ak
        for j in range(k + 1):
            S[2 * k : 2 * k + 2, j : j + 1] = np.linalg.matrix_power(A, k - j) @ B
    return P, S


@dataclass(frozen=True)
class RobotSlice:
    """What robot ``index`` must know of the QP, and nothing more.

    This is the private model slice stored in the robot's key store: its
    contribution columns ``G`` (``c_mu = sum_i G_i s_i``), and what it needs
    to turn the final ``mu`` into its own inputs
    ``u_i = -H_i^-1 (E_i' mu + F_i x~0_i)``. ``E_cols`` is its block of
    columns of ``E`` (non-zero only on its own and the next robot's duals).
    """

    index: int
    G: np.ndarray
    H_inv: np.ndarray
    E_cols: np.ndarray
    F_vel: np.ndarray
    v_set: float
    #: The leader's speed-cap rows (1 on its own duals) and the provisioned
    #: cap ``v_platoon``; ``None`` for followers. A leader that must slow
    #: down (an obstacle, a braking order) lowers its cap: a hard limit,
    #: unlike its set-point, which the platoon's joint cost may overrule.
    cap_rows: np.ndarray | None = None
    v_cap: float | None = None

    @property
    def setpoint_column(self) -> np.ndarray:
        """``d c_mu / d v_set``: how this robot's share moves with its set-point."""
        return self.E_cols @ (self.H_inv @ self.F_vel)

    def inputs(self, mu: np.ndarray, speed: float, v_set: float | None = None) -> np.ndarray:
        """The robot's planned accelerations over the horizon for dual ``mu``.

        ``v_set`` overrides the provisioned set-point (a leader whose
        scenario changes its speed, e.g. braking to a stop).
        """
        v_set = self.v_set if v_set is None else v_set
        return -self.H_inv @ (self.E_cols.T @ mu + self.F_vel * (speed - v_set))

    def contribution(self, s: np.ndarray, v_set: float | None = None,
                     v_cap: "float | np.ndarray | None" = None) -> np.ndarray:
        """This robot's additive share of ``c_mu`` for its local state ``s``.

        ``v_set`` / ``v_cap`` override the provisioned set-point and (leader
        only) speed cap; both only move this robot's own share. ``v_cap``
        may be one value or one per prediction step ``k = 1..N`` (a preview
        of the leader's mission: followers then see a coming stop in time).
        """
        share = self.G @ s
        if v_set is not None and v_set != self.v_set:
            share = share + self.setpoint_column * (v_set - self.v_set)
        if v_cap is not None and self.cap_rows is not None:
            rows = np.flatnonzero(self.cap_rows)
            delta = np.zeros_like(share)
            delta[rows] = self.v_cap - np.broadcast_to(np.asarray(v_cap, dtype=float), rows.shape)
            share = share + delta
        return share


@dataclass(frozen=True)
class PlatoonQP:
    """The condensed platoon QP and its dual (see the module docstring)."""

    params: PlatoonParams
    H_blocks: tuple[np.ndarray, ...]
    F_blocks: tuple[np.ndarray, ...]
    E: np.ndarray
    Ex: np.ndarray
    ex: np.ndarray
    P: np.ndarray
    S: np.ndarray
    H_mu: np.ndarray
    eta: float
    owner: np.ndarray
    groups: tuple[np.ndarray, ...]
    G: tuple[np.ndarray, ...]
    Qf_lead: np.ndarray = field(repr=False)
    Qf_follow: np.ndarray = field(repr=False)

    @property
    def vehicles(self) -> int:
        return self.params.vehicles

    @property
    def n_mu(self) -> int:
        return self.params.n_mu

    @cached_property
    def H(self) -> np.ndarray:
        """The full (block-diagonal) Hessian over all robots' inputs."""
        N, V = self.params.horizon, self.vehicles
        H = np.zeros((N * V, N * V))
        for i, Hi in enumerate(self.H_blocks):
            H[i * N : (i + 1) * N, i * N : (i + 1) * N] = Hi
        return H

    @cached_property
    def H_inv_blocks(self) -> tuple[np.ndarray, ...]:
        return tuple(np.linalg.inv(Hi) for Hi in self.H_blocks)

    # --- the two forms of c_mu --------------------------------------------
    def linear_term(self, speeds: np.ndarray) -> np.ndarray:
        """``F x~0`` (only velocity errors enter: the position weight is zero)."""
        err = np.asarray(speeds, float) - self.params.setpoints
        return np.concatenate([Fi[:, 1] * e for Fi, e in zip(self.F_blocks, err)])

    def rhs_absolute(self, positions: np.ndarray, speeds: np.ndarray) -> np.ndarray:
        """``e = e_x - E_x P x0`` from absolute states (thesis form)."""
        x0 = np.column_stack([positions, speeds])
        px = np.concatenate([self.P @ xi for xi in x0])
        return self.ex - self.Ex @ px

    def c_mu_absolute(self, positions: np.ndarray, speeds: np.ndarray) -> np.ndarray:
        """Thesis form of ``c_mu = -E H^-1 F x~0 - e`` from ``[p, v]`` of every robot."""
        Hinv_f = self._hinv_apply(self.linear_term(speeds))
        return -self.E @ Hinv_f - self.rhs_absolute(positions, speeds)

    def local_states(self, gaps: np.ndarray, speeds: np.ndarray) -> list[np.ndarray]:
        """Per-robot local states ``s_i``: ``[v_1, 1]``, then ``[gap_i, v_i, 1]``.

        ``gaps[i-1]`` is the gap between robot ``i-1`` and robot ``i``.
        """
        states = [np.array([speeds[0], 1.0])]
        states += [np.array([gaps[i - 1], speeds[i], 1.0]) for i in range(1, self.vehicles)]
        return states

    def c_mu(self, states: list[np.ndarray]) -> np.ndarray:
        """Gap form: ``c_mu = sum_i G[i] @ s_i`` (each term is one robot's share)."""
        return sum(Gi @ si for Gi, si in zip(self.G, states))

    # --- primal recovery ----------------------------------------------------
    def _hinv_apply(self, w: np.ndarray) -> np.ndarray:
        N = self.params.horizon
        return np.concatenate(
            [Hi @ w[i * N : (i + 1) * N] for i, Hi in enumerate(self.H_inv_blocks)]
        )

    def inputs(self, mu: np.ndarray, speeds: np.ndarray) -> np.ndarray:
        """``u* = -H^-1 (E' mu + F x~0)``, as a (V x N) array of accelerations."""
        u = -self._hinv_apply(self.E.T @ mu + self.linear_term(speeds))
        return u.reshape(self.vehicles, self.params.horizon)

    def robot_slice(self, i: int) -> RobotSlice:
        """Robot ``i``'s private model slice (see :class:`RobotSlice`)."""
        N = self.params.horizon
        leader = i == 0
        return RobotSlice(
            index=i,
            G=self.G[i].copy(),
            H_inv=self.H_inv_blocks[i].copy(),
            E_cols=self.E[:, i * N : (i + 1) * N].copy(),
            F_vel=self.F_blocks[i][:, 1].copy(),
            v_set=float(self.params.setpoints[i]),
            cap_rows=(self.owner == 0).astype(float) if leader else None,
            v_cap=float(self.params.v_platoon) if leader else None,
        )

    def robot_input(self, i: int, mu: np.ndarray, s_i: np.ndarray) -> np.ndarray:
        """Robot ``i``'s planned inputs from ``mu`` and its own state only."""
        return self.robot_slice(i).inputs(mu, float(s_i[-2]))

    def gradient(self, mu: np.ndarray, c_mu: np.ndarray) -> np.ndarray:
        return self.H_mu @ mu + c_mu


def _constraint_rows(params: PlatoonParams) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """``E_x`` (on the stacked predicted states x(1..N) of all robots), ``e_x``, owner."""
    N, V = params.horizon, params.vehicles
    n_x = 2 * N * V
    rows, rhs, owner = [], [], []

    def col(robot: int, k: int, comp: int) -> int:  # state x_robot(k), k = 1..N
        return robot * 2 * N + 2 * (k - 1) + comp

    for k in range(1, N + 1):  # leader speed cap on v_1(1..N)
        row = np.zeros(n_x)
        row[col(0, k, 1)] = 1.0
        rows.append(row)
        rhs.append(params.v_platoon)
        owner.append(0)
    d_safe, headway = params.d_safes, params.headways
    for i in range(1, V):  # p_i(k) + h_i v_i(k) - p_{i-1}(k) <= -d_safe_i for k = 2..N
        for k in range(2, N + 1):
            row = np.zeros(n_x)
            row[col(i, k, 0)] = 1.0
            row[col(i, k, 1)] = float(headway[i])
            row[col(i - 1, k, 0)] = -1.0
            rows.append(row)
            rhs.append(-float(d_safe[i]))
            owner.append(i)
    return np.array(rows), np.array(rhs), np.array(owner)


def _contribution_columns(qp_parts: dict, params: PlatoonParams) -> tuple[np.ndarray, ...]:
    """``G[i]`` such that ``c_mu = sum_i G[i] s_i`` equals the absolute form.

    Derivation (module docstring): the ``F`` term gives each robot a column
    ``-E_i H_i^-1 F_i[:, v]`` on its speed error; ``-e`` adds ``+v_1`` and
    ``-v_platoon`` on the leader's rows, and on follower ``i``'s row for
    step ``k``: ``+d_safe - gap_i + (k t + h) v_i - k t v_{i-1}`` (``h`` the headway).
    """
    N, V, t = params.horizon, params.vehicles, params.dt
    E, owner, Hinv, F = qp_parts["E"], qp_parts["owner"], qp_parts["Hinv"], qp_parts["F"]
    n_mu = E.shape[0]
    ks = np.tile(np.arange(2, N + 1), V - 1)  # prediction step of each coupling row
    kt = np.zeros(n_mu)
    kt[N:] = ks * t
    cols = []
    d_safe, headway = params.d_safes, params.headways
    for i in range(V):
        f_col = -E[:, i * N : (i + 1) * N] @ (Hinv[i] @ F[i][:, 1])
        v_col = f_col.copy()
        const = -f_col * params.setpoints[i]
        if i == 0:
            v_col[owner == 0] += 1.0
            const[owner == 0] -= params.v_platoon
        else:
            v_col[owner == i] += kt[owner == i] + float(headway[i])
            const[owner == i] += float(d_safe[i])
        if i + 1 < V:
            v_col[owner == i + 1] -= kt[owner == i + 1]
        if i == 0:
            cols.append(np.column_stack([v_col, const]))
        else:
            gap_col = np.where(owner == i, -1.0, 0.0)
            cols.append(np.column_stack([gap_col, v_col, const]))
    return tuple(cols)


def build_qp(params: PlatoonParams) -> PlatoonQP:
    """Condense the platoon MPC into the QP and its dual (see module docstring)."""
    N, V = params.horizon, params.vehicles
    P, S = _prediction(N, params.dt)
    qs, rs = params.qs, params.rs
    qfs = [dare_velocity_weight(float(q), float(r), params.dt) for q, r in zip(qs, rs)]
    qf_lead, qf_follow = qfs[0], qfs[1]
    H_blocks, F_blocks = [], []
    for i in range(V):
        q, qf = float(qs[i]), qfs[i]
        Qbar = np.zeros((2 * N, 2 * N))
        for k in range(N):
            Qbar[2 * k + 1, 2 * k + 1] = q if k < N - 1 else qf
        H_blocks.append(S.T @ Qbar @ S + float(rs[i]) * np.eye(N))
        F_blocks.append(S.T @ Qbar @ P)
    Ex, ex, owner = _constraint_rows(params)
    S_all = np.zeros((2 * N * V, N * V))
    for i in range(V):
        S_all[i * 2 * N : (i + 1) * 2 * N, i * N : (i + 1) * N] = S
    E = Ex @ S_all
    Hinv = [np.linalg.inv(Hi) for Hi in H_blocks]
    EHinv = np.hstack([E[:, i * N : (i + 1) * N] @ Hinv[i] for i in range(V)])
    H_mu = -EHinv @ E.T
    H_mu = 0.5 * (H_mu + H_mu.T)
    eta = 1.0 / float(np.linalg.norm(H_mu, 2))
    G = _contribution_columns({"E": E, "owner": owner, "Hinv": Hinv, "F": F_blocks}, params)
    groups = tuple(np.flatnonzero(owner == i) for i in range(V))
    return PlatoonQP(
        params=params,
        H_blocks=tuple(H_blocks),
        F_blocks=tuple(F_blocks),
        E=E,
        Ex=Ex,
        ex=ex,
        P=P,
        S=S,
        H_mu=H_mu,
        eta=eta,
        owner=owner,
        groups=groups,
        G=G,
        Qf_lead=np.diag([0.0, qf_lead]),
        Qf_follow=np.diag([0.0, qf_follow]),
    )
