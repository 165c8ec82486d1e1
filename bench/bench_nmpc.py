"""NMPC solve times: the candidate solvers of the same multiple-shooting NLP, and the previous
setup (CasADi Opti, MX, IPOPT tol 1e-6), in the same run, on the same states.

The states are those of one closed-loop flight of the "MPC" path (the first ``--steps`` steps,
plant = the adaptive RK45 model), flown once with a tight IPOPT reference (``tol 1e-10``) so
every solver sees the same sequence. Each solver warm-starts from its own previous solution
(primal and dual, shifted by one stage). Reported per solver: median / 90th percentile / worst
CPU time per solve (``time.process_time``, less sensitive than wall time to the other
processes on a shared machine; the wall median too), the ratio of the previous setup's median
to it, the largest difference of the applied input ``u_0`` from the reference, and failures
(a solve that does not succeed; these rows run without the IPOPT fallback so that a failure
is counted, not repaired).

Candidates (``--candidates``, comma-separated ``solver[+qpsol][/compiled]``): ``fatrop``
(FATROP, an interior-point NLP solver on the stage structure, mu_init 1e-4),
``fatrop/compiled`` (the same with the NLP's functions compiled by gcc -O1, cached:
:func:`controllers.nmpc.compiled_nlpsol`; the one-off build time is printed),
``sqpmethod+qrqp`` (SQP with exact Hessians and the bundled sparse active-set QP, the previous
default), ``sqpmethod+hpipm`` (HPIPM's Riccati-based interior-point QP on the stage
structure), ``ipopt`` (IPOPT on this NLP, tol 1e-8), and any other ``qpsol`` in
:data:`controllers.nmpc.QP_SOLVERS`.

Run: ``python bench/bench_nmpc.py [--steps 200] [--terminal] [--candidates ...]``
"""

from __future__ import annotations

import argparse
import statistics
import sys
import time
from pathlib import Path

import casadi as ca
import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from controllers.nmpc import SEED_Q, SEED_R, NonlinearMPC, rk4, terminal_design  # noqa: E402
from controllers.quadcopter import Quadcopter, mpc_reference  # noqa: E402


class OptiIpopt:
    """The previous implementation (kept here as the peer): Opti + IPOPT, MX graph."""

    def __init__(self, quad, N=20, tol=1e-6):
        self.quad, self.N = quad, N
        opti = ca.Opti()
        X, U = opti.variable(12, N + 1), opti.variable(4, N)
        x0, xs, us = opti.parameter(12), opti.parameter(12), opti.parameter(4)
        cost = 0
        for k in range(N):
            dx, du = X[:, k] - xs, U[:, k] - us
            cost += ca.mtimes([dx.T, SEED_Q, dx]) + ca.mtimes([du.T, SEED_R, du])
            opti.subject_to(X[:, k + 1] == rk4(quad.f_casadi_smooth, X[:, k], U[:, k], quad.p.Ts))
        opti.subject_to(X[:, 0] == x0)
        opti.subject_to(opti.bounded(quad.p.u_min, ca.vec(U), quad.p.u_max))
        opti.minimize(cost)
        opti.solver("ipopt", {"print_time": False}, {"print_level": 0, "tol": tol, "sb": "yes"})
        self.o, self.X, self.U, self.x0, self.xs, self.us = opti, X, U, x0, xs, us
        self.warm = None

    def solve(self, x, ref):
        xs, us = self.quad.trim(ref[:3], ref[3])
        o = self.o
        o.set_value(self.x0, x)
        o.set_value(self.xs, xs)
        o.set_value(self.us, us)
        if self.warm is None:
            o.set_initial(self.X, np.tile(x[:, None], (1, self.N + 1)))
            o.set_initial(self.U, np.tile(us[:, None], (1, self.N)))
        else:
            Xw, Uw = self.warm
            o.set_initial(self.X, np.c_[Xw[:, 1:], Xw[:, -1:]])
            o.set_initial(self.U, np.c_[Uw[:, 1:], Uw[:, -1:]])
        sol = o.solve()
        self.warm = (np.array(sol.value(self.X)), np.array(sol.value(self.U)))
        return self.warm[1][:, 0], bool(sol.stats()["success"])


DEFAULT_CANDIDATES = ("fatrop/compiled,fatrop,sqpmethod+qrqp/compiled,sqpmethod+qrqp,sqpmethod+hpipm,"
                      "sqpmethod+piqp,ipopt")


def _candidate(spec: str) -> dict:
    name, _, mode = spec.partition("/")
    solver, _, qpsol = name.partition("+")
    return {"solver": solver, "qpsol": qpsol or "qrqp", "compiled": mode == "compiled"}


def tight_ipopt(quad, terminal=None):
    """The reference: IPOPT on the same NLP at ``tol 1e-10``, warm-started like the others."""
    ctrl = NonlinearMPC(quad, N=20, solver="ipopt", terminal=terminal, fallback=False)
    ctrl._solver = ca.nlpsol("ref", "ipopt", ctrl._nlp, {
        "print_time": False, "ipopt.print_level": 0, "ipopt.sb": "yes", "ipopt.tol": 1e-10,
        "ipopt.max_iter": 1000})
    return ctrl


def _reference_inputs(ctrl, states, refs):
    out = []
    for x, r in zip(states, refs):
        res = ctrl.solve(x, r)
        if not res.feasible:
            raise RuntimeError(f"reference IPOPT failed: {res.status}")
        out.append(res.u)
    return np.array(out)


def _solve(ctrl, x, r):
    c0, t0 = time.process_time(), time.perf_counter()
    if isinstance(ctrl, OptiIpopt):
        u, ok = ctrl.solve(x, r)
    else:
        res = ctrl.solve(x, r)
        u, ok = (res.u, True) if res.feasible else (np.full(4, np.nan), False)
    return time.process_time() - c0, time.perf_counter() - t0, u, ok


def _time_interleaved(ctrls, states, refs):
    """Every controller solves state k before any solves state k + 1 (each warm-starts from
    its own previous solution), so that the load of a shared machine falls on all alike."""
    out = [([], [], [], 0) for _ in ctrls]
    for x, r in zip(states, refs):
        for j, ctrl in enumerate(ctrls):
            c, w, u, ok = _solve(ctrl, x, r)
            cpu, wall, us, fails = out[j]
            cpu.append(c)
            wall.append(w)
            us.append(u)
            out[j] = (cpu, wall, us, fails + (not ok))
    return out


def _row(cpu, wall, us, fails, u_ref):
    du = float(np.nanmax(np.abs(np.array(us) - u_ref)))
    return (statistics.median(cpu), float(np.percentile(cpu, 90)), max(cpu),
            statistics.median(wall), du, fails)


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--steps", type=int, default=200)
    ap.add_argument("--terminal", action="store_true",
                    help="also time the candidates on the NMPC with terminal set")
    ap.add_argument("--candidates", default=DEFAULT_CANDIDATES)
    args = ap.parse_args()
    quad = Quadcopter()
    ref_ctrl = tight_ipopt(quad)
    x = np.zeros(12)
    states, refs, u_ref = [], [], []
    for k in range(args.steps):
        r = mpc_reference(k * quad.p.Ts)
        res = ref_ctrl.solve(x, r)
        if not res.feasible:
            raise RuntimeError(f"reference IPOPT failed at step {k}: {res.status}")
        states.append(x)
        refs.append(r)
        u_ref.append(res.u)
        x = quad.step(x, res.u)
    u_ref = np.array(u_ref)
    cands = [c for c in args.candidates.split(",") if c]
    designs = [("", None, u_ref)]
    if args.terminal:
        ing, _ = terminal_design(quad, cache=True)
        designs.append((" + terminal set", ing,
                        _reference_inputs(tight_ipopt(quad, ing), states, refs)))
    rows = []
    for suffix, term, u_ref_design in designs:
        labels, ctrls = [], []
        if term is None:
            labels.append("previous: Opti + IPOPT (tol 1e-6)")
            ctrls.append(OptiIpopt(quad))
        for cand in cands:
            t0 = time.perf_counter()
            ctrl = NonlinearMPC(quad, N=20, terminal=term, fallback=False, **_candidate(cand))
            labels.append(ctrl.solver_label + suffix)
            ctrls.append(ctrl)
            if ctrl.compiled:
                print(f"{labels[-1]}: built/loaded in {time.perf_counter() - t0:.1f} s "
                      "(once per problem and machine)")
        for label, timing in zip(labels, _time_interleaved(ctrls, states, refs)):
            rows.append((label, *_row(*timing, u_ref_design)))
    print(f"NMPC, N = 20, 12 states, 4 inputs, RK4 h = 0.2; {args.steps} states of the 'MPC' path "
          "(machine shared: compare rows of this run)")
    print(f"{'solver':38s} {'median':>8s} {'p90':>8s} {'worst':>8s} {'wall med':>9s} "
          f"{'max|du|':>9s} {'fails':>5s}   (CPU ms per solve)")
    base = rows[0][1]
    for name, med, p90, worst, wmed, du, fails in rows:
        print(f"{name:38s} {med * 1e3:8.2f} {p90 * 1e3:8.2f} {worst * 1e3:8.2f} {wmed * 1e3:9.2f} "
              f"{du:9.1e} {fails:5d}   {base / med:4.1f}x")
    print("max|du|: largest |u_0 - u_0(IPOPT tol 1e-10 on the same problem)| over the states "
          "(the terminal-set rows against IPOPT on the terminal-set problem)")


if __name__ == "__main__":
    main()
