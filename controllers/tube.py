"""Robust MPC of the quadcopter: constraint tightening per subsystem against the bounded mismatch.

Each subsystem ``i`` runs the constraint-tightening MPC of :mod:`mpcverify.robust` (Chisci,
Rossiter & Zappa 2001) against ``W_i``, the rigorous bound of what its linear model leaves out
of the nonlinear plant over the region ``R`` (:mod:`controllers.mismatch`). The four inputs are
merged into rotor commands as the nominal design does, ``u = u_hover + Σ t_k v_k``.

The argument, each step a check (:func:`certify_robust_design`):

1. ``mismatch.covered`` — ``W_i`` contains the rigorous mismatch bound over ``R``;
2. ``tightening.*`` — the tightened sets make the MPC recursively feasible for every
   ``w ∈ W_i`` and keep ``x_i ∈ X_i``, ``v_i ∈ U_i``;
3. ``region.closure`` — ``Π_i X_i × U_i ⊆ R`` on every coordinate the mismatch depends on, so
   ``(x, v)`` stays in ``R`` and step 1 keeps applying (induction over time);
4. ``region.rotors`` — over ``R`` every rotor command stays in ``[0, 1.5]`` (the saturation
   is inactive, the smooth model used in 1 is the plant).

Conclusion: from every 12-state whose subsystem parts are feasible for their robust MPCs
(the region certified), the merged robust design on the *nonlinear* plant (exact flow) is
recursively feasible and satisfies all constraints. The simulator's own integration error is
outside the argument (stated in :mod:`controllers.mismatch`).
"""

from __future__ import annotations

from dataclasses import dataclass, replace

import numpy as np

from mpcverify.mismatch import MismatchBound
from mpcverify.protocol import ControlResult
from mpcverify.results import CheckResult, make_check, overall_verdict
from mpcverify.robust import (
    ConstraintTightening,
    certify_tightening,
    check_mismatch_covered,
    check_region_closure,
    design_tightening,
)
from mpcverify.system import LinearSystem
from polyset.errors import InvalidInputError

from .mismatch import (
    RegionSpec,
    decomposed_model,
    direction_matrix,
    mismatch_bound,
    plant_step,
    robust_subsystems,
    rotor_range,
    subsystem_disturbance,
)
from .mpc import checked_state, checked_states, prediction_matrices
from .qp import CondensedQP
from .quadcopter import SUBSYSTEMS, Quadcopter
from .simulation import MergedController

#: Robust-design tunings (Q, R, N) per subsystem: horizons long enough that the seed task (2 m
#: from rest) is feasible on x and y (N = 15 reaches 1.65 m, N = 30 reaches 2.99 m) and
#: weights for which a robust terminal set exists (with the seed's x/y tuning, Q = diag(0,0,0,1),
#: R = 50, the set inside the tightened constraints is empty); z and yaw: the seed's regulators.
ROBUST_TUNING = {
    "x": (np.diag([1.0, 100.0, 1.0, 1.0]), 10.0, 30),
    "y": (np.diag([1.0, 100.0, 1.0, 1.0]), 10.0, 30),
    "z": (np.diag([0.0, 1.0]), 400.0, 10),
    "yaw": (np.diag([0.0, 1.0]), 20.0, 10),
}


class TighteningMPC:
    """The constraint-tightening MPC of one subsystem (:class:`mpcverify.robust.ConstraintTightening`).

    ``solve(x, reference=None)``: ``reference`` is the set point of the subsystem's output
    coordinate (``output``), allowed because every constraint and the dynamics are invariant
    along it (checked at construction); the problem is then solved in ``x − r e_output``.
    Returns the applied input ``u_0 = −K x_0 + c_0``; ``info["c"]`` the decision sequence.
    """

    def __init__(self, design: ConstraintTightening, output: int | None = None, name: str | None = None):
        self.design = d = design
        self.system: LinearSystem = design.system
        self.name = name or design.system.name
        self.N, n, m = d.N, d.system.n, d.system.m
        A_K = d.A_K
        Phi, Gam = prediction_matrices(A_K, d.system.B, d.N)
        Kbar = np.kron(np.eye(d.N), d.K)
        PhiN, GamN = Phi[: d.N * n], Gam[: d.N * n]
        self._Mx = -Kbar @ PhiN                 # U = Mx x + Mc c
        self._Mc = np.eye(d.N * m) - Kbar @ GamN
        Qbar = np.kron(np.eye(d.N + 1), d.Q)
        Qbar[-n:, -n:] = d.P
        Rbar = np.kron(np.eye(d.N), d.R)
        self._Phi, self._Gam, self._Qbar, self._Rbar = Phi, Gam, Qbar, Rbar
        self.H = 2 * (Gam.T @ Qbar @ Gam + self._Mc.T @ Rbar @ self._Mc)
        self.H = 0.5 * (self.H + self.H.T)
        self._F = 2 * (Gam.T @ Qbar @ Phi + self._Mc.T @ Rbar @ self._Mx)
        G0, g0 = d.X_k[0].inequalities()
        rows, rhs, dep = [np.zeros((len(g0), d.N * m))], [g0], [G0]   # x_0 = x ∈ X (no decision)
        for k in range(1, d.N + 1):
            S = d.X_f if k == d.N else d.X_k[k]
            G, g = S.inequalities()
            rows.append(G @ Gam[k * n:(k + 1) * n])
            dep.append(G @ Phi[k * n:(k + 1) * n])
            rhs.append(g)
        for k in range(d.N):
            G, g = d.U_k[k].inequalities()
            rows.append(G @ self._Mc[k * m:(k + 1) * m])
            dep.append(G @ self._Mx[k * m:(k + 1) * m])
            rhs.append(g)
        # G c <= w + E x  (one DAQP workspace, re-verified answers: controllers.qp)
        self._qp = CondensedQP(self.H, np.vstack(rows), np.concatenate(rhs), -np.vstack(dep))
        self.output = output
        if output is not None:
            e = np.eye(n)[output]
            self._shift_ok = bool(np.array_equal(d.system.A @ e, e) and all(
                np.all(S.inequalities()[0][:, output] == 0.0) for S in d.X_k))
        else:
            self._shift_ok = False

    def _state(self, x, reference):
        x = checked_state(x, self.system.n)
        if reference is None or self.output is None:
            if reference is not None:
                raise InvalidInputError(f"{self.name}: no output coordinate to track a reference")
            return x
        if not self._shift_ok:
            raise InvalidInputError(f"{self.name}: constraints are not invariant along the output; "
                                    "a reference cannot be tracked by shifting")
        xs = np.zeros(self.system.n)
        xs[self.output] = float(np.ravel(reference)[0])
        return x - xs

    def _result(self, xd, c, status, seconds) -> ControlResult:
        if c is None:
            return ControlResult(None, False, status, solve_time=seconds)
        U = self._Mx @ xd + self._Mc @ c
        Xp = self._Phi @ xd + self._Gam @ c
        value = float(Xp @ self._Qbar @ Xp + U @ self._Rbar @ U)
        m = self.system.m
        return ControlResult(U[:m].copy(), True, "optimal", value,
                             Xp.reshape(self.N + 1, -1), U.reshape(self.N, m), seconds, {"c": c})

    def solve(self, x, reference=None) -> ControlResult:
        xd = self._state(x, reference)
        c, _, status, dt = self._qp.solve(xd, self._F @ xd)
        return self._result(xd, c, status, dt)

    def solve_many(self, X, reference=None) -> list[ControlResult]:
        """:meth:`solve` for every row of ``X`` (one batch on the same DAQP workspace,
        :meth:`controllers.qp.CondensedQP.solve_many`; predictions, inputs and values
        row-wise with ``einsum``, so a row's numbers do not depend on the batch)."""
        X = checked_states(X, self.system.n)
        # x − r e_output (``_state`` checks that a reference may be tracked by shifting)
        Xd = X if reference is None else X + self._state(np.zeros(self.system.n), reference)
        C, _, statuses, dt = self._qp.solve_many(Xd, np.einsum("ij,kj->ki", self._F, Xd))
        ok = ~np.isnan(C).any(axis=1)
        Cz = np.where(ok[:, None], C, 0.0)
        U = np.einsum("ij,kj->ki", self._Mx, Xd) + np.einsum("ij,kj->ki", self._Mc, Cz)
        Xp = np.einsum("ij,kj->ki", self._Phi, Xd) + np.einsum("ij,kj->ki", self._Gam, Cz)
        # the cost block by block (Qbar = diag(Q, …, Q, P), Rbar = diag(R, …, R)): (N+1) n²
        # per row, not ((N+1) n)²
        m, N, n, d = self.system.m, self.N, self.system.n, self.design
        Xs, Us = Xp.reshape(len(X), N + 1, n), U.reshape(len(X), N, m)
        values = (np.einsum("kti,ij,ktj->k", Xs[:, :N], d.Q, Xs[:, :N])
                  + np.einsum("ki,ij,kj->k", Xs[:, N], d.P, Xs[:, N])
                  + np.einsum("kti,ij,ktj->k", Us, d.R, Us))
        each = dt / max(1, len(X))
        return [ControlResult(U[i, :m].copy(), True, "optimal", float(values[i]),
                              Xp[i].reshape(N + 1, -1), U[i].reshape(N, m), each, {"c": C[i]})
                if ok[i] else ControlResult(None, False, statuses[i], solve_time=each)
                for i in range(len(X))]


class RobustQuadController(MergedController):
    """The four :class:`TighteningMPC` as one controller of the 12-state quadcopter.

    ``solve(x, reference=None)``: ``reference`` = ``[px, py, pz, yaw]`` set points (or None),
    entry ``k`` handed to subsystem ``k``; returns rotor commands ``u = u_hover + Σ t_k v_k``;
    feasible only when all four are (the merging is :class:`MergedController`'s).
    """

    def __init__(self, quad: Quadcopter, controllers: dict[str, TighteningMPC]):
        super().__init__(quad, controllers)
        self.name = "robust (constraint tightening)"

    def _subsystem_reference(self, reference, k: int):
        return None if reference is None else np.asarray(reference, float).ravel()[k]

    def solve(self, x, reference=None) -> ControlResult:
        return super().solve(checked_state(x, 12), reference)


@dataclass(frozen=True)
class RobustQuadDesign:
    """The robust design, its mismatch bound and its certificate."""

    spec: RegionSpec
    mismatch: MismatchBound
    W: dict                     # subsystem -> Polytope used by the design
    designs: dict               # subsystem -> ConstraintTightening
    checks: tuple[CheckResult, ...]

    @property
    def verdict(self) -> str:
        return overall_verdict(list(self.checks))

    def controller(self, quad: Quadcopter) -> RobustQuadController:
        return RobustQuadController(quad, {s.name: TighteningMPC(self.designs[s.name], s.output)
                                           for s in SUBSYSTEMS})


def certify_robust_design(quad: Quadcopter, spec: RegionSpec, mismatch: MismatchBound,
                          W: dict, designs: dict) -> list[CheckResult]:
    """Every check of the argument in the module docstring, in order."""
    A, B = decomposed_model(quad)
    step = plant_step(quad)

    def replay(z):
        z = np.asarray(z, float)
        return step(z) - A @ z[:12] - B @ z[12:]

    checks: list[CheckResult] = []
    for s in SUBSYSTEMS:
        idx = list(s.states)
        def replay_rows(point, idx=idx):
            return replay(point)[idx]

        am = None if mismatch.argmin is None else mismatch.argmin[idx]
        ax = None if mismatch.argmax is None else mismatch.argmax[idx]
        check = check_mismatch_covered(
            W[s.name], mismatch.lower[idx], mismatch.upper[idx], mismatch.sampled_lower[idx],
            mismatch.sampled_upper[idx], name=s.name, argmin=am, argmax=ax, replay=replay_rows)
        if check.counterexample and "point" in check.counterexample:
            z = np.asarray(check.counterexample["point"], float)
            u = quad.p.hover_input + direction_matrix() @ z[12:]
            check = replace(check, counterexample={
                **check.counterexample, "trajectory": [z[:12], step(z)], "rotor_commands": [u],
                "note": "one step of the nonlinear plant (solve_ivp, rtol 1e-12) from a state of "
                        "the region under an admissible input: its mismatch leaves W"})
        checks.append(check)
        checks.extend(certify_tightening(designs[s.name]))
    region = spec.region()
    guaranteed = {}
    for k, s in enumerate(SUBSYSTEMS):
        d = designs[s.name]
        guaranteed[f"X_{s.name}"] = (d.system.X, list(s.states))
        guaranteed[f"U_{s.name}"] = (d.system.U, [12 + k])
    checks.append(check_region_closure(region.lower, region.upper, region.names, guaranteed,
                                       free=mismatch.invariant))
    u_lo, u_hi = rotor_range(quad, spec)
    margin = float(min(np.min(u_lo - quad.p.u_min), np.min(quad.p.u_max - u_hi)))
    i = int(np.argmin(np.minimum(u_lo - quad.p.u_min, quad.p.u_max - u_hi)))
    checks.append(make_check("region.rotors", "merged", margin, 1e-12, statement="over the region "
                             f"every rotor command stays in [{quad.p.u_min}, {quad.p.u_max}] (the "
                             "saturation is inactive)", counterexample={"rotor": i + 1, "range": [
                                 float(u_lo[i]), float(u_hi[i])]}))
    return checks


def robust_design(quad: Quadcopter | None = None, spec: RegionSpec | None = None, *,
                  tuning: dict | None = None, mismatch: MismatchBound | None = None,
                  W_scale: float = 1.0, **bound_options) -> RobustQuadDesign:
    """Bound the mismatch over the region, design the four robust MPCs, certify the whole.

    ``W_scale`` multiplies each ``W_i`` (1: the rigorous box; < 1 plants the fault the
    certificate must catch). ``mismatch`` reuses a computed bound (it must be for ``spec``).
    """
    quad = quad or Quadcopter()
    spec = spec or RegionSpec()
    tuning = tuning or ROBUST_TUNING
    mb = mismatch if mismatch is not None else mismatch_bound(quad, spec, **bound_options)
    subs = robust_subsystems(quad, spec)
    W, designs = {}, {}
    for s in SUBSYSTEMS:
        W[s.name] = subsystem_disturbance(mb, s.name).scale(W_scale)
        Q, R, N = tuning[s.name]
        designs[s.name] = design_tightening(subs[s.name], W[s.name], Q, R, N)
    checks = certify_robust_design(quad, spec, mb, W, designs)
    return RobustQuadDesign(spec, mb, W, designs, tuple(checks))


def closed_loop_counterexample(design: RobustQuadDesign, quad: Quadcopter, starts, steps: int = 75,
                               rtol: float = 1e-10) -> dict | None:
    """Search for a trajectory of the merged robust design on the nonlinear plant (``solve_ivp``,
    ``rtol``) that loses feasibility or leaves a subsystem's ``X_i``/``U_i``, from each start
    state that is feasible. Returns the first one found, replayable (start state, states,
    rotor commands, the step and what failed), or ``None``: a sampled search, never a proof.
    """
    ctrl = design.controller(quad)
    for x0 in np.atleast_2d(np.asarray(starts, float)):
        if not ctrl.solve(x0).feasible:
            continue
        x, X, U = x0.copy(), [x0.copy()], []
        for k in range(steps):
            r = ctrl.solve(x)
            if not r.feasible:
                return {"initial_state": x0, "states": np.array(X), "rotor_commands": np.array(U),
                        "step": k, "failure": f"infeasible ({r.status})"}
            for s in SUBSYSTEMS:
                d = design.designs[s.name]
                if not d.system.U.contains(r.info["v"][s.name]):
                    return {"initial_state": x0, "states": np.array(X), "rotor_commands": np.array(U),
                            "step": k, "failure": f"v_{s.name} outside U_{s.name}"}
            x = quad.step(x, r.u, rtol=rtol, atol=rtol * 1e-2)
            X.append(x.copy())
            U.append(np.asarray(r.u, float))
            for s in SUBSYSTEMS:
                if not design.designs[s.name].system.X.contains(x[list(s.states)]):
                    return {"initial_state": x0, "states": np.array(X), "rotor_commands": np.array(U),
                            "step": k + 1, "failure": f"state outside X_{s.name}"}
    return None


__all__ = ["ROBUST_TUNING", "RobustQuadController", "RobustQuadDesign", "TighteningMPC",
           "closed_loop_counterexample",
           "certify_robust_design", "robust_design"]
