"""Nonlinear MPC of the full 12-state quadcopter (CasADi, multiple shooting, FATROP).

Problem at state ``x`` with target ``(x_s, u_s)`` (hover at the reference position and yaw)::

    min  Σ_{k<N} Δx_k'QΔx_k + Δu_k'RΔu_k  [+ Δx_N'PΔx_N]
    s.t. x_0 = x,  x_{k+1} = RK4(f, x_k, u_k, h),  u_min <= u_k <= u_max,
         H x_k <= h_x  (k = 1..N, configured state rows, none in the seed)
         [Δx_N'PΔx_N <= α]

``Δx = x − x_s``, ``Δu = u − u_s``. Without the bracketed terms it is the seed's NMPC
(Sec. 6: no terminal ingredients); with them, the quasi-infinite-horizon design of Chen &
Allgöwer (1998) whose ingredients :mod:`mpcverify.nonlinear_terminal` certifies
(:func:`terminal_design`). The prediction uses the smooth (unsaturated) model: the input
bounds keep commands in the rotor range, where it equals the saturated plant.

Solver (chosen by measurement, ``bench/bench_nmpc.py``): FATROP (Vanroye et al., 2023), an
interior-point NLP solver that factorizes the KKT system by a Riccati recursion over the
stages, with exact Hessians, on the multiple-shooting problem in stage order
(:class:`StageStructure`), warm-started from the previous solution shifted by one stage;
optionally with the NLP's functions compiled to C (``compiled=True``,
:func:`compiled_nlpsol`). ``solver="sqpmethod"`` (exact-Hessian SQP with a QP solver,
``qrqp`` by default) and ``"ipopt"`` remain available. A solve that does not succeed, or whose
answer does not re-verify on the model, is retried once with IPOPT (exact Hessians, ``tol``
1e-8). The solver's bounds are backed off (:data:`TERMINAL_BACKOFF`, :data:`ROW_BACKOFF`) so
that interior-point answers verify against the true ones. Outcomes are mapped explicitly:

``Solve_Succeeded``                 feasible; the answer is re-verified (inputs in bounds,
                                    the predicted trajectory re-simulated, the terminal and
                                    state constraints re-evaluated) before it is used
``Infeasible_Problem_Detected``     infeasible (IPOPT's local infeasibility certificate)
anything else                       ``solver_failure``: the solve says nothing about
                                    feasibility (``ControlResult.solver_failure``)
interrupt (SIGINT)                  ``KeyboardInterrupt`` is raised, never a verdict
"""

from __future__ import annotations

import time
from dataclasses import dataclass

import casadi as ca
import numpy as np

from mpcverify.protocol import ControlResult
from mpcverify.runtime import interruptible

from .mpc import checked_state
from .quadcopter import Quadcopter

SEED_Q = np.diag([0, 0, 0, 0, 0, 1, 0, 0, 0, 100, 100, 10000.0])
SEED_R = 3 * np.eye(4)
INFEASIBLE_STATUSES = ("Infeasible_Problem_Detected",)
# Back-offs of the solver's bounds (relative). An interior-point answer at tol 1e-8 meets its
# bounds and its gap rows only to about the tolerance, and re-simulating its inputs on the
# model moves x_N by the accumulated gap residuals: measured, in the 1000-trajectory campaign,
# V_f(x_N) on the re-simulation up to 1.1e-4 alpha above the solver's own V_f(x_N) when the
# terminal constraint is active. The solver therefore imposes V_f(x_N) <= alpha (1 - 1e-3)
# and H x <= h - 1e-6 max(1, |h|); the answer is then verified against alpha and h. Omega of
# a smaller level is inside Omega_alpha and inherits its certificate (V_f decreases on all of
# Omega_alpha), so nothing the terminal ingredients guarantee is lost.
TERMINAL_BACKOFF = 1e-3
ROW_BACKOFF = 1e-6
INTERRUPT_STATUSES = ("User_Requested_Stop", "user_interrupt")


def rk4(f, x, u, h):
    """One classical Runge–Kutta step of ``dx/dt = f(x, u)`` over ``h`` (``u`` held)."""
    k1 = f(x, u)
    k2 = f(x + h / 2 * k1, u)
    k3 = f(x + h / 2 * k2, u)
    k4 = f(x + h * k3, u)
    return x + h / 6 * (k1 + 2 * k2 + 2 * k3 + k4)


def rk4_model(quad: Quadcopter, h: float | None = None) -> ca.Function:
    """The NMPC's prediction model ``x⁺ = RK4(f_smooth, x, u, h)`` as an SX function."""
    h = quad.p.Ts if h is None else float(h)
    x, u = ca.SX.sym("x", 12), ca.SX.sym("u", 4)
    return ca.Function("rk4_step", [x, u], [rk4(quad.f_casadi_smooth, x, u, h)], ["x", "u"], ["x_next"])


@dataclass(frozen=True)
class StateConstraints:
    """Rows ``H x <= h`` on the predicted states ``x_1..x_N`` (absolute coordinates)."""

    H: np.ndarray
    h: np.ndarray

    @classmethod
    def box(cls, bounds: dict[int, tuple[float, float]], n: int = 12) -> StateConstraints:
        """``lo <= x_j <= hi`` for ``{j: (lo, hi)}`` (e.g. the linear design's angle limits)."""
        rows, rhs = [], []
        for j, (lo, hi) in bounds.items():
            e = np.zeros(n)
            e[j] = 1.0
            if np.isfinite(hi):
                rows.append(e)
                rhs.append(hi)
            if np.isfinite(lo):
                rows.append(-e)
                rhs.append(-lo)
        return cls(np.array(rows).reshape(-1, n), np.array(rhs, float))


SOLVERS = ("sqpmethod", "fatrop", "ipopt")
QP_SOLVERS = ("hpipm", "qrqp", "osqp", "piqp", "proxqp", "qpoases", "daqp")


@dataclass(frozen=True)
class StageStructure:
    """The multiple-shooting problem's stage layout, as the OCP-structured solvers read it.

    Variables ``[x_0, u_0, x_1, u_1, …, x_{N-1}, u_{N-1}, x_N]``; constraint rows stage by
    stage, ``[x_1 − F(x_0, u_0); x_2 − F(x_1, u_1); H x_1; …; x_N − F(x_{N-1}, u_{N-1});
    H x_{N-1}; H x_N; V_f(x_N)]``: the gap rows of stage ``k`` (identity on ``x_{k+1}``), then
    the ``ng[k]`` path rows that depend on ``(x_k, u_k)`` only. ``nx``, ``nu``, ``ng`` have
    ``N + 1`` entries (``nu[N] = 0``), as HPIPM and FATROP expect.
    """

    N: int
    nx: tuple[int, ...]
    nu: tuple[int, ...]
    ng: tuple[int, ...]


def _solver_options(solver: str, qpsol: str, structure: StageStructure, max_iter: int | None) -> dict:
    """Options of each solver: quiet, tolerance 1e-8, the stage structure where it is used."""
    st = structure
    shape = {"N": st.N, "nx": list(st.nx), "nu": list(st.nu), "ng": list(st.ng)}
    if solver == "ipopt":
        # constr_viol_tol: IPOPT's default 1e-4 (absolute) lets answers miss the terminal level
        return {"print_time": False, "ipopt.print_level": 0, "ipopt.sb": "yes", "ipopt.tol": 1e-8,
                "ipopt.constr_viol_tol": 1e-9, "ipopt.max_iter": max_iter or 500}
    if solver == "fatrop":
        # mu_init 1e-4: the warm start is close to the solution (measured: 5.6 instead of 7.9
        # iterations along the path). No boolean option is set: with one (even
        # warm_start_init_point = false) the first solve of a new solver returns after 0
        # iterations, unsolved (CasADi 3.7's FATROP interface).
        return {"print_time": False, "structure_detection": "manual", **shape,
                "fatrop": {"print_level": 0, "tol": 1e-8, "max_iter": max_iter or 200,
                           "mu_init": 1e-4}}
    qp_opts: dict = {"error_on_fail": False}
    if qpsol == "qrqp":
        qp_opts.update(print_iter=False, print_header=False, print_info=False)
    elif qpsol == "hpipm":
        # "speed": the "robust" mode ends the SQP with Search_Direction_Becomes_Too_Small here
        qp_opts.update(shape, hpipm={"mode": "speed", "iter_max": 100})
    elif qpsol in ("osqp",):
        qp_opts.update(verbose=False, osqp={"verbose": False, "eps_abs": 1e-10, "eps_rel": 1e-10,
                                            "max_iter": 20000, "polish": True})
    return {"print_time": False, "print_header": False, "print_iteration": False,
            "print_status": False, "qpsol": qpsol, "tol_pr": 1e-8, "tol_du": 1e-8,
            "max_iter": max_iter or 50, "error_on_fail": False, "qpsol_options": qp_opts}


def _status(stats: dict, default: str = "unknown") -> str:
    """The solver's return status as a string; FATROP's (an integer) is read from its unified
    status: success -> ``Solve_Succeeded``, limited -> ``Maximum_Iterations_Exceeded``, else
    ``fatrop:<status>`` (a solver failure)."""
    status = stats.get("return_status", default)
    if isinstance(status, str):
        return status
    unified = str(stats.get("unified_return_status", status))
    return {"SOLVER_RET_SUCCESS": "Solve_Succeeded",
            "SOLVER_RET_LIMITED": "Maximum_Iterations_Exceeded"}.get(unified, f"fatrop:{unified}")


class NonlinearMPC:
    """NMPC of the quadcopter (see module docstring).

    Parameters
    ----------
    quad : the model (``f_casadi_smooth``, rotor limits ``p.u_min``/``p.u_max``).
    N : horizon (steps of ``h``); the seed flew 20.
    Q, R : stage weights (default: the seed's, 1 on yaw, 100 on px/py, 10000 on pz; ``3 I``).
    h : RK4 step = sampling time (default ``Ts = 0.2`` s).
    terminal : ``None`` (the seed) or ingredients with ``P`` and ``alpha``
        (:class:`mpcverify.nonlinear_terminal.NonlinearTerminalIngredients`; designed at
        hover, applied at every hover target, since the model does not depend on position
        or yaw).
    state_constraints : :class:`StateConstraints` on ``x_1..x_N`` or ``None``.
    solver : ``"fatrop"`` (default), ``"sqpmethod"`` (with ``qpsol``) or ``"ipopt"`` (the
        reference, no fallback).
    qpsol : the QP solver of ``sqpmethod`` (:data:`QP_SOLVERS`; ``"hpipm"`` gets the stage
        structure).
    max_iter : iteration limit of the solver (default 200 FATROP / 50 SQP / 500 IPOPT).
    fallback : retry a failed solve with IPOPT before reporting a solver failure.
    compiled : evaluate the NLP's functions (objective, constraints, their derivatives, the
        Hessian of the Lagrangian) from C code compiled with the system C compiler instead of
        CasADi's virtual machine (:func:`compiled_nlpsol`: built once per problem, about 20 s
        with ``gcc -O1``, kept in the user cache; measured 2.3 instead of 3.8 ms per warm
        FATROP solve). Without a working compiler the solver runs uncompiled, and
        ``self.compiled`` says so.

    Raises
    ------
    ValueError
        For an unknown solver or QP solver, or a horizon below 1.
    """

    def __init__(self, quad: Quadcopter, N: int = 20, Q=None, R=None, h: float | None = None,
                 max_iter: int | None = None, terminal=None,
                 state_constraints: StateConstraints | None = None, solver: str = "fatrop",
                 name: str | None = None, fallback: bool = True, qpsol: str = "qrqp",
                 compiled: bool = False):
        if solver not in SOLVERS:
            raise ValueError(f"solver must be one of {SOLVERS}, got {solver!r}")
        if qpsol not in QP_SOLVERS:
            raise ValueError(f"qpsol must be one of {QP_SOLVERS}, got {qpsol!r}")
        if int(N) < 1:
            raise ValueError(f"horizon N must be >= 1, got {N}")
        self.quad = quad
        self.N = N = int(N)
        p = quad.p
        self.h = float(h or p.Ts)
        self.Q = SEED_Q.copy() if Q is None else np.asarray(Q, float).reshape(12, 12)
        self.R = SEED_R.copy() if R is None else np.asarray(R, float).reshape(4, 4)
        self.terminal = terminal
        self.state_constraints = state_constraints
        self.model = rk4_model(quad, self.h)
        self.name = name or ("nmpc_terminal" if terminal is not None else "nmpc")
        self.solver_name = solver
        self.qpsol = qpsol
        self.max_iter = max_iter
        self.fallback = bool(fallback)
        self.compiled = bool(compiled)   # set to what is actually used by _build
        self._build()
        self._warm = None

    # ------------------------------------------------------------------ problem
    def _build(self):
        N, F, Q, R = self.N, self.model, self.Q, self.R
        xs, us = ca.SX.sym("xs", 12), ca.SX.sym("us", 4)
        X = [ca.SX.sym(f"x{k}", 12) for k in range(N + 1)]
        U = [ca.SX.sym(f"u{k}", 4) for k in range(N)]
        S = self.state_constraints
        nh = 0 if S is None else len(S.h)
        # the solver sees its bounds backed off, so that its answer re-verifies on the model
        # against the true bounds (see BACKOFF): a tighter constraint keeps every guarantee
        h_solver = None if S is None else S.h - ROW_BACKOFF * np.maximum(1.0, np.abs(S.h))
        w, g, lbg, ubg = [], [], [], []
        rows: dict = {}   # ("gap" | "path", k) or "terminal" -> the rows' indices in g

        def add(key, expr, lo, hi):
            start = len(lbg)
            g.append(expr)
            lbg.extend(lo)
            ubg.extend(hi)
            rows[key] = np.arange(start, len(lbg))

        J = 0
        for k in range(N):
            w += [X[k], U[k]]
            dx, du = X[k] - xs, U[k] - us
            J += ca.mtimes([dx.T, Q, dx]) + ca.mtimes([du.T, R, du])
            # gap row x_{k+1} - F(x_k, u_k): identity on x_{k+1}, as FATROP and HPIPM read it
            add(("gap", k), X[k + 1] - F(X[k], U[k]), [0.0] * 12, [0.0] * 12)
            if nh and k >= 1:
                add(("path", k), ca.mtimes(S.H, X[k]), [-np.inf] * nh, list(h_solver))
        w.append(X[N])
        if nh:
            add(("path", N), ca.mtimes(S.H, X[N]), [-np.inf] * nh, list(h_solver))
        if self.terminal is not None:
            P = np.asarray(self.terminal.P, float)
            dN = X[N] - xs
            J += ca.mtimes([dN.T, P, dN])
            add("terminal", ca.mtimes([dN.T, P, dN]), [-np.inf],
                [float(self.terminal.alpha) * (1 - TERMINAL_BACKOFF)])
        self._nlp = {"x": ca.vertcat(*w), "p": ca.vertcat(xs, us), "f": J, "g": ca.vertcat(*g)}
        self._lbg, self._ubg = np.array(lbg), np.array(ubg)
        ng = [0] + [nh] * (N - 1) + [nh + (self.terminal is not None)]
        self.structure = StageStructure(N, (12,) * (N + 1), (4,) * N + (0,), tuple(ng))
        # warm start: each row takes the multiplier of the same row one stage later (the last
        # stage keeps its own), the variables likewise (u_{N-1}, x_N repeated)
        src = np.arange(len(lbg))
        for (kind, k), idx in ((key, v) for key, v in rows.items() if key != "terminal"):
            nxt = (kind, k + 1)
            if nxt in rows:
                src[idx] = rows[nxt]
        self._shift_g = src
        nw = 16 * N + 12
        self._shift_w = np.r_[np.arange(16, nw), np.arange(nw - 16, nw)]
        opts = _solver_options(self.solver_name, self.qpsol, self.structure, self.max_iter)
        self._solver = None
        if self.compiled:
            self._solver = compiled_nlpsol(self.name, self.solver_name, self._nlp, opts)
            self.compiled = self._solver is not None
        if self._solver is None:
            self._solver = ca.nlpsol(self.name, self.solver_name, self._nlp, opts)
        self._fallback = None
        lbx = np.tile(np.r_[np.full(12, -np.inf), np.full(4, self.quad.p.u_min)], N)
        ubx = np.tile(np.r_[np.full(12, np.inf), np.full(4, self.quad.p.u_max)], N)
        self._lbx = np.r_[lbx, np.full(12, -np.inf)]
        self._ubx = np.r_[ubx, np.full(12, np.inf)]
        assert self._lbx.size == nw
        self._cost = ca.Function("cost", [self._nlp["x"], self._nlp["p"]], [J])
        self._rollout = F.mapaccum("rollout", N)   # x_1..x_N from x_0 and u_0..u_{N-1}

    def _fallback_solver(self):
        if self._fallback is None:
            self._fallback = ca.nlpsol(self.name + "_ipopt", "ipopt", self._nlp,
                                       _solver_options("ipopt", "", self.structure, None))
        return self._fallback

    def reset(self):
        """Forget the warm start: a new trajectory starts from its own initial guess (campaigns
        call this so that each trajectory depends only on its start state)."""
        self._warm = None

    @property
    def solver_label(self) -> str:
        """The solver as a report names it, e.g. ``"fatrop (compiled)"``."""
        base = {"sqpmethod": f"sqpmethod + {self.qpsol}"}.get(self.solver_name, self.solver_name)
        return base + (" (compiled)" if self.compiled else "")

    def target(self, reference=None):
        """``(x_s, u_s)`` for ``reference = [px, py, pz, yaw]`` (hover there)."""
        ref = np.zeros(4) if reference is None else np.asarray(reference, float).ravel()
        if ref.shape != (4,) or not np.all(np.isfinite(ref)):
            raise ValueError(f"reference must be 4 finite numbers [px, py, pz, yaw], got {ref}")
        return self.quad.trim(ref[:3], ref[3])

    def stage_cost(self, x, u, target=None) -> float:
        """``ℓ(x, u) = Δx'QΔx + Δu'RΔu`` about ``target = (x_s, u_s)`` (hover at 0 if None)."""
        xs, us = self.target() if target is None else target
        dx, du = np.asarray(x, float) - xs, np.asarray(u, float) - us
        return float(dx @ self.Q @ dx + du @ self.R @ du)

    def _guess(self, x, us):
        if self._warm is not None:
            wv, lx, lg = self._warm
            w0, lam_x = wv[self._shift_w], lx[self._shift_w]
            w0[:12] = x
            return w0, lam_x, lg[self._shift_g]
        w0 = np.r_[np.tile(np.r_[x, us], self.N), x]
        return w0, None, None

    # ------------------------------------------------------------------ solve
    def solve(self, x, reference=None) -> ControlResult:
        """``reference = [px, py, pz, yaw]`` (hover target; default the origin)."""
        x = checked_state(x, 12)
        xs, us = self.target(reference)
        p = np.r_[xs, us]
        lbx, ubx = self._lbx.copy(), self._ubx.copy()
        lbx[:12] = ubx[:12] = x
        w0, lam_x, lam_g = self._guess(x, us)
        args = {"x0": w0, "p": p, "lbx": lbx, "ubx": ubx, "lbg": self._lbg, "ubg": self._ubg}
        t0 = time.perf_counter()
        c0 = time.process_time()
        warm = dict(args)
        if lam_x is not None:
            warm.update(lam_x0=lam_x, lam_g0=lam_g)
        sol, status, ok, used = self._call(self._solver, warm)
        checked = self._verified(sol, x, xs) if sol is not None and ok else None
        if ((checked is None or checked[3]["violations"]) and self.fallback
                and self.solver_name != "ipopt" and status not in INFEASIBLE_STATUSES):
            # the solver failed, or its answer did not verify on the model: IPOPT, cold duals
            first = status if not ok else "verification_failed"
            sol, status, ok, used = self._call(self._fallback_solver(), args)
            used = f"ipopt (fallback after {self.solver_name}: {first})"
            checked = self._verified(sol, x, xs) if sol is not None and ok else None
        dt = time.perf_counter() - t0
        cpu = time.process_time() - c0
        info = {"solver": used, "cpu_time": cpu}
        if checked is None:
            self._warm = None
            infeasible = status in INFEASIBLE_STATUSES
            return ControlResult(None, False, status, solve_time=dt, info=info,
                                 solver_failure=not infeasible)
        wv, Uv, Xv, problems = checked
        info.update(problems)
        if problems["violations"]:
            self._warm = None
            return ControlResult(None, False, "verification_failed", solve_time=dt, info=info,
                                 solver_failure=True)
        self._warm = (wv, np.array(sol["lam_x"], float).ravel(), np.array(sol["lam_g"], float).ravel())
        value = float(self._cost(wv, p))
        u = np.clip(Uv[0], self.quad.p.u_min, self.quad.p.u_max)
        return ControlResult(u, True, status, value, Xv, Uv, dt, info)

    def _verified(self, sol, x, xs):
        """``(w, U, X, findings)`` of a returned solution, re-verified (:meth:`_verify`)."""
        wv = np.array(sol["x"], float).ravel()
        Uv = np.array([wv[16 * k + 12:16 * k + 16] for k in range(self.N)])
        problems, Xv = self._verify(x, Uv, xs)
        return wv, Uv, Xv, problems

    def _call(self, solver, args):
        try:
            with interruptible():   # a Ctrl-C CasADi swallowed (NonIpopt_Exception_Thrown) is re-raised
                sol = solver(**args)
        except RuntimeError as err:
            if "KeyboardInterrupt" in str(err) or "interrupt" in str(err).lower():
                raise KeyboardInterrupt from err
            return None, _status(solver.stats(), "solver_error"), False, solver.name()
        stats = solver.stats()
        status = _status(stats)
        if status in INTERRUPT_STATUSES:
            raise KeyboardInterrupt(f"{solver.name()}: {status}")
        return sol, status, bool(stats.get("success", False)), solver.name()

    def _simulate(self, x, Uv):
        """``x_0..x_N`` on the model from ``x`` under the inputs ``Uv`` (rows)."""
        Xs = np.array(self._rollout(x, np.asarray(Uv, float).T), float)
        return np.vstack([np.asarray(x, float)[None, :], Xs.T])

    def _verify(self, x, Uv, xs) -> dict:
        """Re-verify a returned solution on the model: inputs in bounds, the predicted states
        re-simulated from ``x`` with the returned inputs, state rows and terminal condition
        on that simulation. Each is judged on its own scale by the tolerance policy's
        ``closed_loop`` fraction (:meth:`polyset.tolerance.Tolerance.judge`): the rotor range
        ``u_max − u_min``, each state row's bound ``|h_j|``, the terminal level ``α``. Returns
        the findings and the re-simulated states ``x_0..x_N``."""
        from polyset.tolerance import resolve

        p = self.quad.p
        tol = resolve(None)
        v = []
        lo = float(np.min(Uv - p.u_min))
        hi = float(np.min(p.u_max - Uv))
        if -min(lo, hi) > tol.judge(p.u_max - p.u_min, closed_loop=True):
            v.append(f"input bound violated by {-min(lo, hi):.3g}")
        X = self._simulate(x, np.clip(Uv, p.u_min, p.u_max))
        if not np.all(np.isfinite(X)):
            v.append("re-simulated trajectory not finite")
            return {"violations": v}, X
        out = {"violations": v}
        if self.state_constraints is not None and len(self.state_constraints.h):
            S = self.state_constraints
            slack = S.h[None, :] - X[1:] @ S.H.T
            m = float(slack.min())
            out["state_slack"] = m
            if np.any(-slack > tol.judge(np.abs(S.h), closed_loop=True)[None, :]):
                v.append(f"state constraint violated by {-m:.3g}")
        if self.terminal is not None:
            dN = X[-1] - xs
            vN = float(dN @ self.terminal.P @ dN)
            out["terminal_value"] = vN
            if vN - self.terminal.alpha > tol.judge(self.terminal.alpha, closed_loop=True):
                v.append(f"terminal constraint violated: V_f(x_N) = {vN:.6g} > alpha")
        return out, X


COMPILE_FLAGS = ("-O1",)   # -O2 compiled for 210 s for a 10 % faster solve; -O0 gained nothing
_COMPILED: dict = {}        # cache path -> loaded solver, per process
_COMPILER_BROKEN: list = []  # the first build error, so that it is not retried per instance


def compiled_nlpsol(name: str, solver: str, nlp: dict, opts: dict):
    """``casadi.nlpsol(name, solver, nlp, opts)`` with the NLP's functions compiled to C.

    CasADi generates C for the functions the solver evaluates (``jit``), the system C compiler
    (``gcc``, or ``$CC``) builds them with :data:`COMPILE_FLAGS` into a shared library in the
    user cache (``$XDG_CACHE_HOME/mpcverify``, else ``~/.cache/mpcverify``), in a directory
    named by a hash of the NLP's serialized expressions, the options, the flags and the CasADi
    version, and the solver is serialized there linking to it. Later calls, in this or another
    process (campaign workers), load it (a fraction of a second) instead of compiling; a file
    lock makes concurrent first builds wait for one another.

    CasADi writes generated source to the working directory whatever its ``directory``
    option says (and, on loading, a placeholder it removes when the solver is unloaded), so
    the working directory is the build directory during the build and the cache's
    ``scratch`` directory during the load.

    Returns the solver, or ``None`` when no compiler works or the build fails (the caller then
    builds the uncompiled solver; the error is remembered for the rest of the process).
    """
    import fcntl
    import os
    import shutil

    fn = ca.Function("nlp", [nlp["x"], nlp["p"]], [nlp["f"], nlp["g"]])
    base = _cache_path("nlpsol", solver, fn.serialize(), sorted(opts.items(), key=str),
                       COMPILE_FLAGS).with_suffix("")
    if base in _COMPILED:
        return _COMPILED[base]
    cc = os.environ.get("CC") or "gcc"
    if _COMPILER_BROKEN or shutil.which(cc) is None:
        return None
    target = base / "solver.casadi"
    scratch = base.parent / "scratch"
    here = os.getcwd()
    try:
        base.mkdir(parents=True, exist_ok=True)
        scratch.mkdir(exist_ok=True)
        with open(base / "lock", "w") as lock:
            fcntl.flock(lock, fcntl.LOCK_EX)   # a concurrent first build: wait, then load it
            try:
                if not target.exists():
                    os.chdir(base)
                    jit = {"jit": True, "compiler": "shell", "jit_serialize": "link",
                           "jit_name": "nmpc_jit",
                           "jit_options": {"compiler": cc, "flags": list(COMPILE_FLAGS),
                                           "verbose": False, "cleanup": False}}
                    built = ca.nlpsol(name, solver, nlp, {**opts, **jit})
                    built.save("solver.part")
                    os.replace("solver.part", target)   # a reader sees no file or the whole one
                    del built
                    for obj in base.glob("*.o"):         # the library is what is linked
                        obj.unlink()
                os.chdir(scratch)
                loaded = ca.Function.load(str(target))
            finally:
                os.chdir(here)
    except (OSError, RuntimeError) as err:
        _COMPILER_BROKEN.append(err)
        return None
    _COMPILED[base] = loaded
    return loaded


def terminal_design(quad: Quadcopter, Q=None, R=None, h: float | None = None,
                    state_constraints: StateConstraints | None = None, cache: bool = False,
                    **kwargs):
    """Certified Chen–Allgöwer ingredients for the NMPC at hover (for whichever constraints
    are configured: the rotor limits plus ``state_constraints``). Keyword arguments go to
    :func:`mpcverify.nonlinear_terminal.design_terminal_ingredients`.

    ``cache=True`` keeps the design (it takes tens of seconds: a bisection over interval
    bounds) in the user cache directory (``$XDG_CACHE_HOME/mpcverify``, else
    ``~/.cache/mpcverify``), keyed by a hash of every input; a cached design is a candidate
    only — :func:`mpcverify.nonlinear_terminal.check_nonlinear_terminal` re-verifies it.

    Returns ``(ingredients, constraints)``.
    """
    from mpcverify.nonlinear_terminal import Constraints, design_terminal_ingredients

    xs, us = quad.trim()
    sc = state_constraints
    # the rows as the NMPC's solver imposes them (backed off, see ROW_BACKOFF), so that
    # Omega_alpha lies inside the constraint set the solver keeps
    cons = Constraints(np.full(4, quad.p.u_min), np.full(4, quad.p.u_max),
                       None if sc is None else sc.H,
                       None if sc is None else sc.h - ROW_BACKOFF * np.maximum(1.0, np.abs(sc.h)))
    Q = SEED_Q if Q is None else np.asarray(Q, float)
    R = SEED_R if R is None else np.asarray(R, float)
    # the Hessian enclosures are tightened by bisecting the cover along roll, pitch and their
    # rates (measured: the certified alpha grows by ~15 % with 16 boxes)
    kwargs.setdefault("split_dims", TILT_COVER)
    kwargs.setdefault("splits", 2)
    path = None
    if cache:
        path = _cache_path("terminal", quad.p, Q, R, h, cons.H, cons.h, sorted(kwargs.items()))
        hit = _cache_load(path)
        if hit is not None:
            return hit, cons
    ing = design_terminal_ingredients(rk4_model(quad, h), xs, us, Q, R, cons, **kwargs)
    if path is not None:
        _cache_store(path, ing)
    return ing, cons


CACHE_VERSION = 1
TILT_COVER = (3, 4, 0, 1)   # α, β, ωα, ωβ: where the closed loop's Hessians vary most


def _cache_path(kind: str, *parts):
    import hashlib
    import os
    from pathlib import Path

    base = Path(os.environ.get("XDG_CACHE_HOME") or Path.home() / ".cache") / "mpcverify"
    h = hashlib.sha256(repr((CACHE_VERSION, ca.__version__, [
        np.asarray(p).tolist() if isinstance(p, np.ndarray) else repr(p) for p in parts])).encode())
    return base / f"{kind}-{h.hexdigest()[:24]}.pkl"


def _cache_load(path):
    import pickle

    try:
        with open(path, "rb") as fh:
            return pickle.load(fh)
    except (OSError, pickle.PickleError, EOFError, AttributeError, ImportError):
        return None


def _cache_store(path, obj) -> None:
    import os
    import pickle
    import tempfile

    try:
        path.parent.mkdir(parents=True, exist_ok=True)
        fd, tmp = tempfile.mkstemp(dir=path.parent, suffix=".tmp")
        with os.fdopen(fd, "wb") as fh:
            pickle.dump(obj, fh)
        os.replace(tmp, path)
    except OSError:   # a read-only home is not an error: the design is just not kept
        pass


# ----------------------------------------------------------------------------- campaigns
def _make_nmpc(N, Q, R, terminal, state_constraints, params, compiled=False):
    return NonlinearMPC(Quadcopter(params), N=N, Q=Q, R=R, terminal=terminal,
                        state_constraints=state_constraints, compiled=compiled)


def _make_model_plant(params, h):
    from mpcverify.campaign import Plant

    model = rk4_model(Quadcopter(params), h)

    def step(x, u):
        return np.array(model(x, u), float).ravel()

    return Plant(step, f"RK4 model (h = {h})")


def nmpc_campaign_spec(quad: Quadcopter, terminal=None, *, N: int = 20, Q=None, R=None,
                       state_constraints: StateConstraints | None = None, steps: int = 50,
                       reference=(0.0, 0.0, 0.0, 0.0), name: str | None = None,
                       compiled: bool = False):
    """A :class:`mpcverify.campaign.CampaignSpec` for the NMPC at a hover target.

    The plant is the NMPC's own prediction model (RK4, ``h = Ts``): recursive feasibility and
    the decrease of the optimal value are properties of the nominal closed loop, and this is
    the loop the terminal certificate speaks about. ``U`` is the rotor box, ``X`` the
    configured state rows (none in the seed). Each trajectory starts cold (``reset``), so
    results do not depend on chunking or on where chunks run. ``compiled``: each worker's
    NMPC loads the compiled solver (:func:`compiled_nlpsol`; build it once beforehand, e.g. by
    constructing the same NMPC with ``compiled=True`` in the parent process).
    """
    from functools import partial

    from mpcverify.campaign import CampaignSpec
    from polyset import Polytope

    p = quad.p
    if state_constraints is not None and len(state_constraints.h):
        X = Polytope(state_constraints.H, state_constraints.h)
    else:
        X = Polytope(np.zeros((0, 12)), np.zeros(0))
    U = Polytope.from_box(np.full(4, p.u_min), np.full(4, p.u_max))
    ref = np.asarray(reference, float)
    target = quad.trim(ref[:3], ref[3])
    return CampaignSpec(
        make_controller=partial(_make_nmpc, N, Q, R, terminal, state_constraints, p, compiled),
        make_plant=partial(_make_model_plant, p, p.Ts), X=X, U=U, steps=steps,
        target=target, reference=ref,
        name=name or ("NMPC with terminal set" if terminal is not None else "seed NMPC"))


def nmpc_start_states(n: int, seed: int = 0, *, position: float = 0.5, velocity: float = 0.3,
                      angle: float = 0.1, rate: float = 0.2, yaw: float = 0.3) -> np.ndarray:
    """``n`` start states uniform in a box about hover: ``|p_i| <= position`` (m),
    ``|v_i| <= velocity`` (m/s), ``|α|, |β| <= angle``, ``|γ| <= yaw`` (rad), body rates
    ``<= rate`` (rad/s). Which of them lie in the NMPC's feasible set is the campaign's
    ``initial_feasibility`` check."""
    half = np.array([rate] * 3 + [angle, angle, yaw] + [velocity] * 3 + [position] * 3)
    rng = np.random.default_rng(seed)
    return rng.uniform(-1, 1, (n, 12)) * half
