"""Linear MPC for one subsystem: regulator, tracking and offset-free forms.

Regulator (Borrelli-Bemporad-Morari 2017, ch. 12)::

    V_N(x) = min  Σ_{k<N} x_k'Q x_k + u_k'R u_k + x_N' P_f x_N
             s.t. x_0 = x, x_{k+1} = A x_k + B u_k, x_k ∈ X, u_k ∈ U, x_N ∈ Xf

with ``P_f = Q`` ("seed", the report's choice) or the DARE solution ``P`` ("textbook"), and
``Xf`` the LQR maximal invariant set unless given. Tracking uses deviation variables around a
steady-state target ``(x_s, u_s)`` and the shifted terminal set ``x_s + Xf``. The offset-free
controller adds an integrating input disturbance, an observer and a disturbance-aware target.

Every controller implements :class:`mpcverify.protocol.Controller`.
"""

from __future__ import annotations

import math

import numpy as np
from scipy.signal import place_poles

from mpcverify.errors import DimensionError, MpcVerifyError
from mpcverify.lqr import lqr
from mpcverify.protocol import ControlResult
from mpcverify.sets import horizon_constraints, lqr_terminal_set
from mpcverify.system import LinearSystem
from polyset import Polytope
from polyset.errors import InvalidInputError
from polyset.polytope import as_matrix

from .qp import CondensedQP


def prediction_matrices(A, B, N):
    """``Φ`` (``(N+1)n x n``) and ``Γ`` (``(N+1)n x Nm``) with ``X = Φ x0 + Γ U``."""
    n, m = B.shape
    Phi = np.zeros(((N + 1) * n, n))
    Gam = np.zeros(((N + 1) * n, N * m))
    Ak = np.eye(n)
    for k in range(N + 1):
        Phi[k * n:(k + 1) * n] = Ak
        for j in range(k):
            Gam[k * n:(k + 1) * n, j * m:(j + 1) * m] = np.linalg.matrix_power(A, k - 1 - j) @ B
        Ak = A @ Ak
    return Phi, Gam


def checked_state(x, n: int) -> np.ndarray:
    """``x`` as a float vector of length ``n``; a typed error for a wrong shape or NaN/Inf."""
    x = np.asarray(x, float).ravel()
    if x.shape != (n,):
        raise DimensionError(f"state has {x.size} entries, the system has n = {n}")
    if not math.isfinite(x.dot(x)) and not np.isfinite(x).all():  # dot: one cheap test
        raise InvalidInputError(f"state has non-finite entries at {np.flatnonzero(~np.isfinite(x)).tolist()}")
    return x


def checked_states(X, n: int) -> np.ndarray:
    """``X`` as a float ``k x n`` array; a typed error for a wrong shape or NaN/Inf."""
    X = np.atleast_2d(np.asarray(X, float))
    if X.ndim != 2 or X.shape[1] != n:
        raise DimensionError(f"states have shape {X.shape}, expected (k, {n})")
    if not np.isfinite(X).all():
        rows = np.flatnonzero(~np.isfinite(X).all(axis=1))
        raise InvalidInputError(f"states have non-finite entries in rows {rows[:10].tolist()}")
    return X


class LinearMPC:
    """MPC on ``system`` with horizon ``N`` (see module docstring).

    ``terminal_cost``: ``"seed"`` (``P_f = Q``), ``"textbook"`` (DARE ``P``) or a matrix.
    ``terminal_set``: ``"lqr"`` (O∞ of the LQR law), ``None`` (no terminal constraint) or a
    :class:`Polytope`. ``shift_terminal_set``: tracking constraint ``x_N ∈ x_s + Xf`` (True)
    or ``x_N ∈ Xf`` (False).
    """

    def __init__(self, system: LinearSystem, Q, R, N: int, *, terminal_cost="textbook",
                 terminal_set="lqr", shift_terminal_set: bool = True, name: str | None = None):
        self.system = system
        self.name = name or system.name
        if isinstance(N, bool) or not isinstance(N, (int, np.integer)) or N < 1:
            raise InvalidInputError(f"the horizon N must be an integer >= 1, got {N!r}")
        self.N = int(N)
        n = system.n
        self.Q = as_matrix(np.atleast_2d(Q), "Q", rows=n, cols=n)
        self.R = as_matrix(np.atleast_2d(R), "R", rows=system.m, cols=system.m)
        self.K, self.P_lqr = lqr(system.A, system.B, self.Q, self.R)
        if isinstance(terminal_cost, str):
            if terminal_cost not in ("seed", "textbook"):
                raise InvalidInputError(f"terminal_cost must be 'seed', 'textbook' or a matrix, "
                                        f"got {terminal_cost!r}")
            self.P = {"seed": self.Q, "textbook": self.P_lqr}[terminal_cost]
        else:
            self.P = as_matrix(np.atleast_2d(terminal_cost), "terminal cost P", rows=n, cols=n)
        self.terminal_result = None
        if isinstance(terminal_set, str):
            if terminal_set != "lqr":
                raise InvalidInputError(f"terminal_set must be 'lqr', None or a Polytope, got "
                                        f"{terminal_set!r}")
            self.terminal_result = lqr_terminal_set(system, self.K)
            self.Xf = self.terminal_result.set
        else:
            if terminal_set is not None and not isinstance(terminal_set, Polytope):
                raise InvalidInputError(f"terminal_set must be 'lqr', None or a Polytope, got "
                                        f"{type(terminal_set).__name__}")
            if terminal_set is not None and terminal_set.dim != n:
                raise DimensionError(f"the terminal set has dimension {terminal_set.dim}; the "
                                     f"system has n = {n} states")
            self.Xf = terminal_set
        self.shift = shift_terminal_set
        Phi, Gam = prediction_matrices(system.A, system.B, self.N)
        self.Phi, self.Gam = Phi, Gam
        Qbar = np.kron(np.eye(self.N + 1), self.Q)
        Qbar[-n:, -n:] = self.P
        Rbar = np.kron(np.eye(self.N), self.R)
        self.Qbar, self.Rbar = Qbar, Rbar
        self.H = 2 * (Gam.T @ Qbar @ Gam + Rbar)
        self._x_cost = Phi.T @ Qbar @ Phi  # V_N(x) = 1/2 U'HU + (F x)'U + x' (Phi'Qbar Phi) x
        self.F = 2 * Gam.T @ Qbar @ Phi
        # f = F x0 + F_xs x_s + F_us u_s  (deviation cost around a target)
        self.F_xs = -2 * Gam.T @ Qbar @ np.tile(np.eye(n), (self.N + 1, 1))
        self.F_us = -2 * Rbar @ np.tile(np.eye(system.m), (self.N, 1))
        self._qp_cache: dict = {}
        self._qp = self._build_qp(np.zeros(n))

    def _build_qp(self, xs):
        key = np.ascontiguousarray(xs, float).tobytes() if self.shift else b""  # exact: a rounded
        # key would hand the QP of a nearby target (x_s + Xf translated elsewhere) to this one
        if key in self._qp_cache:
            return self._qp_cache[key]
        n = self.system.n
        T = self.Xf if self.Xf is not None else Polytope.full_space(n)
        if self.shift and self.Xf is not None and np.any(xs):
            T = self.Xf.translate(xs)
        G, E, w = horizon_constraints(self.system, T, self.N)
        qp = CondensedQP(self.H, G, w, E)
        if len(self._qp_cache) < 64:
            self._qp_cache[key] = qp
        return qp

    def _around(self, reference):
        """``(qp, xs_stack, f_ref, u_cost)`` for a target ``(x_s, u_s)`` (``None``: the origin):
        the QP, ``x_s`` repeated over the horizon, the target's part of the linear term and
        its constant input cost ``U_s' Rbar U_s`` (``None``, ``0`` and ``0`` at the origin)."""
        if reference is None:
            return self._qp, None, 0.0, 0.0
        if len(reference) != 2:
            raise InvalidInputError("reference must be a target pair (x_s, u_s)")
        xs, us = (np.asarray(v, float).ravel() for v in reference)
        if xs.size != self.system.n or us.size != self.system.m:
            raise DimensionError(f"target has x_s of {xs.size} and u_s of {us.size} entries; the "
                                 f"system has n = {self.system.n} and m = {self.system.m}")
        qp = self._qp if not self.shift else self._build_qp(xs)
        Us = np.tile(us, self.N)
        return qp, np.tile(xs, self.N + 1), self.F_xs.dot(xs) + self.F_us.dot(us), float(Us @ self.Rbar @ Us)

    def solve(self, x, reference=None) -> ControlResult:
        """One MPC step from state ``x``; ``reference`` is a target ``(x_s, u_s)`` or None."""
        n, m, N = self.system.n, self.system.m, self.N
        x = checked_state(x, n)
        qp, xs_stack, f_ref, u_cost = self._around(reference)
        f = self.F.dot(x)
        if xs_stack is not None:
            f += f_ref
        U, val, status, dt = qp.solve(x, f)
        if U is None:
            return ControlResult(None, False, status, solve_time=dt)
        free = self.Phi.dot(x)  # the free response: predicted states with U = 0
        if xs_stack is None:
            const = float(x.dot(self._x_cost.dot(x)))
        else:
            d = free - xs_stack
            const = float(d @ self.Qbar @ d) + u_cost
        free += self.Gam.dot(U)
        Up = U.reshape(N, m)
        return ControlResult(Up[0].copy(), True, status, val + const, free.reshape(N + 1, n), Up, dt)

    def solve_many(self, X, reference=None) -> list[ControlResult]:
        """:meth:`solve` from every row of ``X`` (``k x n``), all with the same ``reference``.

        The same problems, each solved by DAQP and verified, and the same results as
        :meth:`solve` row by row, up to rounding; the linear algebra is done once per batch
        (:meth:`controllers.qp.CondensedQP.solve_many`), with row-wise ``einsum`` so that a
        row's numbers do not depend on the other rows. ``solve_time`` of each result is its
        share of the batch's wall time.
        """
        n, m, N = self.system.n, self.system.m, self.N
        X = checked_states(X, n)
        k = len(X)
        qp, xs_stack, f_ref, u_cost = self._around(reference)
        U, values, statuses, dt = qp.solve_many(X, np.einsum("ij,kj->ki", self.F, X) + f_ref)
        free = np.einsum("ij,kj->ki", self.Phi, X)
        if xs_stack is None:
            const = np.einsum("ki,ij,kj->k", X, self._x_cost, X)
        else:
            # d' Qbar d block by block (Qbar = diag(Q, …, Q, P)): (N+1) n² per row, not
            # ((N+1) n)²; row-wise, so a row's value does not depend on the batch
            d = (free - xs_stack).reshape(k, N + 1, n)
            const = (np.einsum("kti,ij,ktj->k", d[:, :N], self.Q, d[:, :N])
                     + np.einsum("ki,ij,kj->k", d[:, N], self.P, d[:, N]) + u_cost)
        Xp = (free + np.einsum("ij,kj->ki", self.Gam, U)).reshape(k, N + 1, n)
        Up = U.reshape(k, N, m)
        values = values + const
        share = dt / max(k, 1)
        return [ControlResult(Up[i, 0].copy(), True, st, float(values[i]), Xp[i], Up[i], share)
                if st == "optimal" else ControlResult(None, False, st, solve_time=share)
                for i, st in enumerate(statuses)]

    def stage_cost(self, x, u, reference=None) -> float:
        if reference is None:
            return float(x @ self.Q @ x + u @ self.R @ u)
        xs, us = reference
        dx, du = x - xs, u - us
        return float(dx @ self.Q @ dx + du @ self.R @ du)

    def stage_cost_many(self, X, U, reference=None) -> np.ndarray:
        """:meth:`stage_cost` for every row of ``X`` (``k x n``) and ``U`` (``k x m``)."""
        if reference is not None:
            X, U = X - np.asarray(reference[0], float), U - np.asarray(reference[1], float)
        return np.einsum("ki,ij,kj->k", X, self.Q, X) + np.einsum("ki,ij,kj->k", U, self.R, U)


class NoAdmissibleTarget(MpcVerifyError):
    """No steady state satisfies the constraints (for the given disturbance estimate)."""


class SteadyStateTarget:
    """The steady-state target problem of one design, set up once and solved for any ``(r, d)``.

    For output reference ``r`` and input disturbance ``d`` (``x⁺ = A x + B (u + d)``): first
    the minimum-norm input problem::

        min  u_s' R_s u_s   s.t.  (I − A) x_s − B u_s = B d,  C x_s = r,  x_s ∈ X,  u_s ∈ U;

    if it is infeasible, the closest admissible steady state::

        min  (C x_s − r)' Q_s (C x_s − r)   s.t.  (I − A) x_s − B u_s = B d,  x_s ∈ X,  u_s ∈ U

    (both with a 1e-9 regularization of the Hessian, which makes the optimum unique). Only
    the right-hand sides of the equalities and the fallback's linear term depend on
    ``(r, d)``, so each problem lives on one DAQP workspace (``H`` factorized once; a
    campaign asks for a new target at every step of every trajectory of the offset-free
    design). Every answer is re-verified against every constraint with the tolerance policy,
    as :func:`controllers.qp.solve_dense_qp` does.
    """

    def __init__(self, system: LinearSystem, C, Rs=None, Qs=None, tol=None):
        from polyset.tolerance import resolve

        n, m = system.n, system.m
        self.system, self.tol = system, resolve(tol)
        self.C = np.atleast_2d(np.asarray(C, float))
        p = len(self.C)
        if self.C.shape[1] != n:
            raise DimensionError(f"C has {self.C.shape[1]} columns; the system has n = {n} states")
        Rs = np.eye(m) if Rs is None else np.atleast_2d(np.asarray(Rs, float))
        self.Qs = np.eye(p) if Qs is None else np.atleast_2d(np.asarray(Qs, float))
        HX, hX = system.X.A, system.X.b
        HU, hU = system.U.A, system.U.b
        self._Ain = np.vstack([np.c_[HX, np.zeros((len(hX), m))], np.c_[np.zeros((len(hU), n)), HU]])
        self._bin = np.r_[hX, hU]
        self._Aeq_ss = np.c_[np.eye(n) - system.A, -system.B]
        reg = 1e-9 * np.eye(n + m)
        H_exact = np.zeros((n + m, n + m))
        H_exact[n:, n:] = 2 * Rs
        H_closest = np.zeros((n + m, n + m))
        H_closest[:n, :n] = 2 * self.C.T @ self.Qs @ self.C
        H_closest[n:, n:] = 2e-6 * Rs
        self._problems = {
            True: (H_exact + reg, np.vstack([self._Aeq_ss, np.c_[self.C, np.zeros((p, m))]])),
            False: (H_closest + reg, self._Aeq_ss)}
        self._models: dict = {}

    def __getstate__(self):
        state = self.__dict__.copy()
        state["_models"] = {}  # DAQP workspaces are rebuilt where the object lands
        return state

    def _solve(self, exact: bool, f, beq):
        import daqp

        H, Aeq = self._problems[exact]
        up = np.concatenate([self._bin, beq])
        lo = np.concatenate([np.full(len(self._bin), -1e30), beq])
        model = self._models.get(exact)
        if model is None:
            A = np.ascontiguousarray(np.vstack([self._Ain, Aeq]))
            sense = np.concatenate([np.zeros(len(self._bin), np.int32),
                                    np.full(len(beq), 5, np.int32)])
            model = daqp.Model()
            flag, _ = model.setup(np.ascontiguousarray(H), np.ascontiguousarray(f, dtype=float), A,
                                  up, lo, sense)
            if flag < 0:
                return None
            model.settings = {"primal_tol": self.tol.lp}
            self._models[exact] = model
        else:
            model.update(f=np.ascontiguousarray(f, dtype=float), bupper=up, blower=lo)
        z, _, flag, _ = model.solve()
        if flag != 1:
            return None
        z = np.asarray(z, float)
        # each row judged on its unit-normalized scale against its own bound of the policy
        for M, rhs, r in ((self._Ain, self._bin, self._Ain @ z - self._bin),
                          (Aeq, beq, np.abs(Aeq @ z - beq))):
            if len(rhs) and not np.all(r <= self.tol.bound(rhs) * np.maximum(
                    np.linalg.norm(M, axis=1), 1e-300)):
                return None
        return z

    def __call__(self, r, d=None):
        """``(x_s, u_s, exact)``; ``exact`` is False for the closest-admissible fallback.

        Raises :class:`NoAdmissibleTarget` when no steady state satisfies the constraints.
        """
        n, m = self.system.n, self.system.m
        r = np.atleast_1d(np.asarray(r, float))
        d = np.zeros(m) if d is None else np.atleast_1d(np.asarray(d, float))
        if r.shape != (len(self.C),) or d.shape != (m,):
            raise DimensionError(f"reference has {r.size} entries (C has {len(self.C)} rows), "
                                 f"disturbance {d.size} (the system has m = {m} inputs)")
        beq_ss = self.system.B @ d
        z = self._solve(True, np.zeros(n + m), np.r_[beq_ss, r])
        if z is not None:
            return z[:n], z[n:], True
        z = self._solve(False, np.r_[-2 * self.C.T @ self.Qs @ r, np.zeros(m)], beq_ss)
        if z is not None:
            return z[:n], z[n:], False
        raise NoAdmissibleTarget("no steady state satisfies the constraints"
                                 + (f" with disturbance {np.array2string(d, precision=6)}"
                                    if np.any(d) else ""))


def steady_state_target(system: LinearSystem, C, r, d=None, Rs=None, Qs=None):
    """Target ``(x_s, u_s)`` for output reference ``r`` (and input disturbance ``d``).

    The problems of :class:`SteadyStateTarget` (first the minimum-norm input target with
    ``C x_s = r``, else the closest admissible steady state), set up and solved once.
    Returns ``(x_s, u_s, exact)``; ``exact`` is False for the closest-admissible fallback.
    Raises :class:`NoAdmissibleTarget` when no steady state satisfies the constraints. A
    design that asks for many targets keeps one :class:`SteadyStateTarget` (as
    :class:`TrackingMPC` does).
    """
    return SteadyStateTarget(system, C, Rs, Qs)(r, d)


class TrackingMPC:
    """Tracking MPC: target by :func:`steady_state_target`, then :class:`LinearMPC` around it."""

    def __init__(self, system: LinearSystem, Q, R, N: int, output: int, **kwargs):
        self.mpc = LinearMPC(system, Q, R, N, **kwargs)
        self.system = system
        self.C = np.eye(system.n)[[output]]
        self.name = self.mpc.name
        self._target = SteadyStateTarget(system, self.C)

    def target(self, r, d=None):
        """``(x_s, u_s, exact)`` for output reference ``r`` (input disturbance ``d``):
        :class:`SteadyStateTarget`, set up once per controller."""
        return self._target([r], d)

    def stage_cost(self, x, u, reference=None) -> float:
        """Deviation stage cost ``(x - x_s)'Q(x - x_s) + (u - u_s)'R(u - u_s)``."""
        return self.mpc.stage_cost(x, u, reference)

    def solve(self, x, reference=None) -> ControlResult:
        r = 0.0 if reference is None else float(np.ravel(reference)[0])
        try:
            xs, us, exact = self.target(r)
        except NoAdmissibleTarget as exc:
            return ControlResult(None, False, f"no_admissible_target: {exc}")
        res = self.mpc.solve(x, (xs, us))
        res.info.update({"x_s": xs, "u_s": us, "target_exact": exact})
        return res

    def solve_many(self, X, reference=None) -> list[ControlResult]:
        """:meth:`solve` for every row of ``X``: one target for the common reference, then
        :meth:`LinearMPC.solve_many` around it."""
        r = 0.0 if reference is None else float(np.ravel(reference)[0])
        try:
            xs, us, exact = self.target(r)
        except NoAdmissibleTarget as exc:
            X = checked_states(X, self.system.n)
            return [ControlResult(None, False, f"no_admissible_target: {exc}") for _ in X]
        results = self.mpc.solve_many(X, (xs, us))
        for res in results:
            res.info.update({"x_s": xs, "u_s": us, "target_exact": exact})
        return results

    def stage_cost_many(self, X, U, reference=None) -> np.ndarray:
        return self.mpc.stage_cost_many(X, U, reference)


class OffsetFreeMPC:
    """Offset-free tracking with an integrating input disturbance ``x+ = A x + B (u + d)``.

    Observer (augmented state ``[x̂; d̂]``, measurement ``y = C x``)::

        [x̂; d̂]+ = [[A, B], [0, I]] [x̂; d̂] + [B; 0] u + L (C x̂ - y)

    with ``L`` placing the eigenvalues of ``A_aug + L C_aug`` at ``poles`` (checked after
    placement and reported in :attr:`observer_eigenvalues`). The target uses ``d̂``.
    """

    def __init__(self, system: LinearSystem, Q, R, N: int, output: int, poles=(0.1, 0.2, 0.3),
                 **kwargs):
        self.tracking = TrackingMPC(system, Q, R, N, output, **kwargs)
        self.system = system
        n, m = system.n, system.m
        self.C = np.eye(n)[[output]]
        self.Aa = np.block([[system.A, system.B], [np.zeros((m, n)), np.eye(m)]])
        self.Ba = np.r_[system.B, np.zeros((m, m))]
        self.Ca = np.c_[self.C, np.zeros((1, m))]
        placed = place_poles(self.Aa.T, -self.Ca.T, np.asarray(poles, float))
        self.L = placed.gain_matrix.T
        self.observer_eigenvalues = np.sort(np.linalg.eigvals(self.Aa + self.L @ self.Ca).real)
        self.requested_poles = np.sort(np.asarray(poles, float))
        self.reset()
        self.name = system.name

    def reset(self, x_hat=None, d_hat=None):
        n, m = self.system.n, self.system.m
        self.z = np.r_[np.zeros(n) if x_hat is None else x_hat, np.zeros(m) if d_hat is None else d_hat]

    def observe(self, y, u):
        """Advance the observer with measurement ``y`` and applied input ``u``
        (:meth:`observe_many` on the one estimate)."""
        self.z = self.observe_many(self.z[None], np.atleast_1d(np.asarray(y, float))[None],
                                   np.atleast_1d(np.asarray(u, float))[None])[0]

    def observe_many(self, Z, Y, U) -> np.ndarray:
        """The observer step for every row: estimates ``Z`` (``k x (n+m)``), measurements ``Y``
        (``k x 1``) and applied inputs ``U`` (``k x m``); row-wise (``einsum``), so a row's
        estimate does not depend on the others."""
        Z, Y, U = (np.atleast_2d(np.asarray(a, float)) for a in (Z, Y, U))
        innovation = np.einsum("ij,kj->ki", self.Ca, Z) - Y
        return (np.einsum("ij,kj->ki", self.Aa, Z) + np.einsum("ij,kj->ki", self.Ba, U)
                + np.einsum("ij,kj->ki", self.L, innovation))

    def solve(self, x=None, reference=None) -> ControlResult:
        """Control from the current estimate (``x`` is ignored: the estimate is used);
        :meth:`solve_estimates` on the one estimate."""
        return self.solve_estimates(self.z[None], reference)[0]

    def solve_estimates(self, Z, reference=None) -> list[ControlResult]:
        """Control from every estimate ``Z[i] = [x̂; d̂]`` (``k x (n+m)``; the observer's own
        estimate is not used nor changed), all with the same output ``reference``.

        Per row, the disturbance-aware target ``(x_s, u_s)`` of :class:`SteadyStateTarget`
        (one workspace for every row and step), then the MPC on ``x⁺ = A x + B (u + d̂)``
        with ``ũ = u + d̂`` (so ``ũ ∈ U + d̂``) around ``(x_s, u_s + d̂)``. Its QP differs from
        the tracking MPC's only in its offsets: the terminal rows move with the target
        (``x_N ∈ x_s + Xf``) and the input rows with ``d̂``, both by translation, so
        ``w(x_s, d̂) = w_0 + W_x x_s + W_d d̂`` (:meth:`_offset_map`) and one batch on one QP
        workspace serves every estimate (:meth:`controllers.qp.CondensedQP.solve_many` with
        per-row offsets). Returns the input ``u = ũ_0 − d̂``; ``info`` holds ``x_hat``,
        ``d_hat``, ``x_s``, ``u_s``.
        """
        mpc = self.tracking.mpc
        n, m, N = self.system.n, self.system.m, mpc.N
        Z = checked_states(Z, n + m)
        k = len(Z)
        r = 0.0 if reference is None else float(np.ravel(reference)[0])
        out: list = [None] * k
        rows, targets = [], []
        for i in range(k):
            xh, dh = Z[i, :n], Z[i, n:]
            try:
                xs, us, _ = self.tracking.target(r, dh)
            except NoAdmissibleTarget as exc:
                out[i] = ControlResult(None, False, f"no_admissible_target: {exc}",
                                       info={"x_hat": xh.copy(), "d_hat": dh.copy()})
                continue
            rows.append(i)
            targets.append((xs, us))
        if not rows:
            return out
        idx = np.array(rows)
        Xh, Dh = Z[idx, :n], Z[idx, n:]
        XS = np.array([t[0] for t in targets])
        UT = np.array([t[1] for t in targets]) + Dh          # the target of ũ = u + d̂
        qp0, w0, Wx, Wd = self._offset_map()
        W = w0 + np.einsum("ij,kj->ki", Wd, Dh)
        if mpc.shift:
            W = W + np.einsum("ij,kj->ki", Wx, XS)
        F = (np.einsum("ij,kj->ki", mpc.F, Xh) + np.einsum("ij,kj->ki", mpc.F_xs, XS)
             + np.einsum("ij,kj->ki", mpc.F_us, UT))
        U, values, statuses, dt = qp0.solve_many(Xh, F, offsets=W)
        free = np.einsum("ij,kj->ki", mpc.Phi, Xh)
        d = free.reshape(len(idx), N + 1, n) - XS[:, None, :]
        Ud = np.repeat(UT[:, None, :], N, axis=1)
        const = (np.einsum("kti,ij,ktj->k", d[:, :N], mpc.Q, d[:, :N])
                 + np.einsum("ki,ij,kj->k", d[:, N], mpc.P, d[:, N])
                 + np.einsum("kti,ij,ktj->k", Ud, mpc.R, Ud))
        Uz = np.where(np.isnan(U), 0.0, U)
        Xp = (free + np.einsum("ij,kj->ki", mpc.Gam, Uz)).reshape(len(idx), N + 1, n)
        share = dt / max(k, 1)
        for j, i in enumerate(rows):
            info = {"x_hat": Xh[j].copy(), "d_hat": Dh[j].copy(), "x_s": targets[j][0],
                    "u_s": targets[j][1]}
            if statuses[j] != "optimal":
                out[i] = ControlResult(None, False, statuses[j], solve_time=share, info=info)
                continue
            Up = U[j].reshape(N, m) - Dh[j]
            out[i] = ControlResult(Up[0].copy(), True, "optimal", float(values[j] + const[j]),
                                   Xp[j], Up, share, info)
        return out

    def _offset_map(self):
        """``(qp_0, w_0, W_x, W_d)``: the tracking MPC's QP at ``x_s = 0``, ``d̂ = 0`` and the
        offsets' affine dependence on ``x_s`` and ``d̂``, built once from
        :func:`~mpcverify.sets.horizon_constraints` at the unit vectors; the rows (``G``,
        ``E``) are checked to be the same at each, so the map is exact up to rounding."""
        if getattr(self, "_offsets_cache", None) is not None:
            return self._offsets_cache
        mpc, system = self.tracking.mpc, self.system
        n, m = system.n, system.m
        Xf = mpc.Xf if mpc.Xf is not None else Polytope.full_space(n)
        G0, E0, w0 = horizon_constraints(system, Xf, mpc.N)

        def offsets(sys_k, T):
            G, E, w = horizon_constraints(sys_k, T, mpc.N)
            if G.shape != G0.shape or not (np.array_equal(G, G0) and np.array_equal(E, E0)):
                raise RuntimeError("translated constraint sets changed their rows: the offset "
                                   "map does not apply")  # an internal invariant, not user input
            return w - w0

        Wx = np.column_stack([offsets(system, Xf.translate(e)) for e in np.eye(n)])
        Wd = np.column_stack([offsets(system.with_sets(U=system.U.translate(e)), Xf)
                              for e in np.eye(m)])
        self._offsets_cache = (CondensedQP(mpc.H, G0, w0, E0), w0, Wx, Wd)
        return self._offsets_cache
