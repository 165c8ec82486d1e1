"""Sampled closed-loop verification campaigns.

A campaign runs the real controller (its solver, its tolerances) in closed loop from many
initial states and checks at every step ``k``:

``initial_feasibility``    the controller's problem is solved at the start state (a start state
                           outside the feasible set is not a *recursive* feasibility failure)
``recursive_feasibility``  feasible at ``k`` implies feasible at ``k+1`` (status reported)
``solver_failure``         the solver stopped without an answer (``ControlResult.solver_failure``:
                           iteration limit, numerical failure, an answer that failed its
                           re-verification): counted apart and never as infeasible; the
                           trajectory ends there and the check is inconclusive, not a fail
``state_constraints``      ``x_k ∈ X`` (tolerance policy of ``X``); a plant that returns a
                           non-finite state fails it and ends the trajectory
``input_constraints``      ``u_k ∈ U``
``lyapunov_decrease``      ``V(x_{k+1}) - V(x_k) + l(x_k, u_k) <= tol · (|V(x_k)| + |V(x_{k+1})| + l + V̄)``
                           (``V`` = optimal value; ``tol`` = the policy's ``closed_loop`` fraction;
                           ``V̄`` = the largest ``|V|`` along the trajectory so far: an optimal
                           value's rounding error is of the size of the terms summed into it,
                           so near the target a value of 1e-16 is judged on the trajectory's
                           scale, not its own)
``value_decrease``         ``V(x_{k+1}) - V(x_k) <= tol · (|V(x_k)| + |V(x_{k+1})| + V̄)``
``convergence``            per state: ``|x_T,i - x_s,i| <= convergence_tol · r_i`` at the end, with
                           ``r_i`` the state's range: the width of ``X`` in coordinate ``i``, else
                           (unconstrained) the spread of the campaign's start states in it, else
                           the state's largest excursion along the trajectory; or absolute
                           per-state tolerances ``convergence_atol`` (the user's units) from the
                           config. A trajectory outside the band whose range-normalized distance
                           ``max_i |x_i - x_s,i| / r_i`` has not decreased from ``x_0`` to ``x_T``
                           fails; one that has decreased but not yet entered the band makes the
                           check inconclusive ("did not converge within the steps run").

Constraints ``x ∈ X``, ``u ∈ U`` are judged row by row on their own scale: a violation counts
when it exceeds ``closed_loop`` times the extent of the set across that row (the policy of
:mod:`polyset.tolerance`), so the verdicts do not depend on units.

A check with nothing to judge (no start states, no steps, every problem infeasible from the
start) is ``inconclusive`` with its reason, never a pass. Each failing check keeps at least
one counterexample; every kept counterexample is re-evaluated directly (the violated
quantity recomputed from the recorded state, input and values) and the first of each failing
check is replayed from its initial state before it is reported (``details["replayed"]``).

Failure rates come with a one-sided 95 % Clopper–Pearson upper bound (0 failures in ``n``
trials: about ``3/n``). Each trajectory depends only on its initial state, so the verdicts and
counts do not depend on how the start states are chunked; for a given ``chunk_size`` the
numbers are bit-identical wherever the chunks run (in process, a local pool, a dask cluster
with ``scheduler=``), whatever the number of BLAS threads: the per-row products are row-wise
``einsum`` loops, not BLAS calls. (Across *different* chunk sizes the last digits of optimal
values may differ for a controller whose solver warm-starts each solve from the previous
one.)
Every failure is a counterexample
``{initial_state, step, state, quantity, value}`` replayable with :func:`replay`.
"""

from __future__ import annotations

import math
import time
from collections.abc import Callable
from dataclasses import dataclass, field, replace
from typing import Any

import numpy as np
from scipy.stats import beta

from polyset import Polytope, Tolerance
from polyset.tolerance import resolve

from .errors import DimensionError
from .results import FAIL, INCONCLUSIVE, PASS, CheckResult

CHECKS = ("initial_feasibility", "recursive_feasibility", "solver_failure", "state_constraints",
          "input_constraints", "lyapunov_decrease", "value_decrease", "convergence")


def _unsolved(result, check: str) -> str:
    """``solver_failure`` for a result whose solver stopped without an answer, else ``check``:
    a failed solve is never counted as infeasible."""
    return "solver_failure" if getattr(result, "solver_failure", False) else check


def clopper_pearson_upper(failures: int, trials: int, confidence: float = 0.95) -> float:
    """One-sided upper confidence bound on a failure probability."""
    if trials <= 0:
        return 1.0
    if failures >= trials:
        return 1.0
    return float(beta.ppf(confidence, failures + 1, trials - failures))


@dataclass
class Plant:
    """``step(x, u) -> x+``; for a linear model use :func:`linear_plant`.

    ``step_many(X, U) -> X+`` (optional) advances every row of ``X`` (``k x n``) with the
    matching row of ``U`` at once (a campaign steps its trajectories in lockstep; without it,
    one ``step`` per row).
    """

    step: Callable
    name: str = "plant"
    step_many: Callable | None = None


def linear_plant(system) -> Plant:
    """``x+ = A x + B u``; ``step_many`` works row-wise (``einsum``), so a row's next state
    does not depend on the other rows of the batch."""
    A, B = system.A, system.B
    return Plant(lambda x, u: A @ x + B @ u, f"linear({system.name})",
                 lambda X, U: np.einsum("ij,kj->ki", A, X) + np.einsum("ij,kj->ki", B, U))


@dataclass
class CampaignSpec:
    """Everything a worker needs (picklable). ``make_controller`` builds the controller in
    the worker (solvers are not picklable); ``make_plant`` likewise."""

    make_controller: Callable
    make_plant: Callable
    X: Polytope
    U: Polytope
    steps: int = 50
    lyapunov_tol: float | None = None  # None: the policy's closed_loop fraction
    convergence_tol: float = 0.05      # fraction of each state's range
    convergence_floor: float = 1e-3    # kept for old configs; unused (ranges are per state)
    target: Any = None           # (x_s, u_s) or None for the origin
    reference: Any = None        # passed to controller.solve
    name: str = "campaign"
    check_lyapunov: bool = True
    convergence_atol: Any = None  # per-state absolute tolerances (user's units), or None
    convergence_range: Any = None  # per-state ranges r_i; run_campaign fills them in
    tol: Tolerance | None = None

    def decrease_tol(self) -> float:
        return resolve(self.tol).closed_loop if self.lyapunov_tol is None else float(self.lyapunov_tol)


def convergence_ranges(spec: CampaignSpec, X0: np.ndarray) -> np.ndarray:
    """Per-state ranges ``r_i`` of the convergence criterion (module docstring): the width of
    ``X`` in coordinate ``i``, else the spread of the start states, else ``nan`` (the state's
    excursion along each trajectory is used)."""
    n = spec.X.dim
    r = np.full(n, np.nan)
    if spec.X.n_constraints or len(spec.X.be):
        lo, hi = spec.X.bounding_box()
        w = hi - lo
        ok = np.isfinite(w) & (w > 0)
        r[ok] = w[ok]
    if len(X0):
        spread = X0.max(axis=0) - X0.min(axis=0)
        fill = np.isnan(r) & (spread > 0)
        r[fill] = spread[fill]
    return r


class _RowScales:
    """``x ∈ S`` judged row by row on the row's own scale: the slack of row ``i`` must be at
    least ``-frac · extent_i`` (extent of ``S`` across the row; ``|b_i|`` or 1 where unbounded).
    """

    def __init__(self, S: Polytope, frac: float):
        self.G, self.g = S.inequalities(minimal=False)
        if len(self.g):
            ext = S.support(self.G) + S.support(-self.G)
            ext = np.where(np.isfinite(ext) & (ext > 0), ext,
                           np.where(np.abs(self.g) > 0, np.abs(self.g), 1.0))
        else:
            ext = np.zeros(0)
        self.ext = np.atleast_1d(ext)
        self.limit = frac * self.ext

    def slack(self, Z: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Per row of ``Z``: the relative margin ``min_i slack_i / extent_i`` and membership."""
        if not len(self.g):
            return np.full(len(Z), math.inf), np.ones(len(Z), bool)
        sl = self.g - np.einsum("ij,kj->ki", self.G, Z)
        inside = np.all(sl >= -self.limit, axis=1)
        return (sl / self.ext).min(axis=1), inside


def _batches(ctrl, plant, X0: np.ndarray):
    """``(solve_many, step_many, batches)``; ``solve_many(X, reference, rows)`` where ``rows``
    are the positions in the batch of the trajectories whose states are the rows of ``X``.

    A controller without internal state advances the whole chunk in lockstep, through its
    ``solve_many`` if it has one (else one ``solve`` per row), and the plant's ``step_many``
    likewise. A controller with internal state per trajectory that has ``reset_many(k)``
    (:class:`~mpcverify.protocol.StatefulBatchController`) also runs in lockstep, told which
    trajectory each row belongs to. Any other controller with internal state (it has
    ``reset``: observers, warm starts) runs one trajectory at a time, a batch of one after
    each ``reset``.
    """
    def solve_rows(X, reference, rows=None):
        return [ctrl.solve(x, reference) for x in X]

    def step_rows(X, U):
        return np.array([np.asarray(plant.step(x, u), float) for x, u in zip(X, U)])

    step_many = getattr(plant, "step_many", None) or step_rows
    if hasattr(ctrl, "reset_many"):
        return (lambda X, reference, rows: ctrl.solve_many(X, reference, rows=rows)), step_many, [X0]
    if hasattr(ctrl, "reset"):
        return solve_rows, step_rows, [X0[i:i + 1] for i in range(len(X0))]
    if hasattr(ctrl, "solve_many"):
        return (lambda X, reference, rows: ctrl.solve_many(X, reference)), step_many, [X0]
    return solve_rows, step_many, [X0]


def _stage_costs(ctrl, X, U, ref) -> np.ndarray:
    if hasattr(ctrl, "stage_cost_many"):
        return np.asarray(ctrl.stage_cost_many(X, U, ref), float)
    if hasattr(ctrl, "stage_cost"):
        return np.array([ctrl.stage_cost(x, u, ref) for x, u in zip(X, U)])
    raise TypeError(f"{type(ctrl).__name__} has no stage_cost(x, u, target): the "
                    "Lyapunov check needs it (or set check_lyapunov=False)")


def _run_batch(ctrl, solve_many, step_many, spec: CampaignSpec, X0: np.ndarray):
    """The trajectories from the rows of ``X0`` advanced together, one ``solve_many`` per step.

    Each trajectory is judged on its own: the first failure of each check is recorded, a lost
    feasibility or a non-finite plant state ends it. Returns ``(failed sets, failure lists,
    worst margins, steps)`` with one set and one list per trajectory.
    """
    k, n = X0.shape
    xs = np.zeros(n) if spec.target is None else np.asarray(spec.target[0], float)
    us = None if spec.target is None else np.asarray(spec.target[1], float)
    ref = None if us is None else (xs, us)
    failed: list[set] = [set() for _ in range(k)]
    fails: list[list] = [[] for _ in range(k)]
    judged: list[set] = [set() for _ in range(k)]
    worst = {c: math.inf for c in CHECKS}
    x = np.array(X0, float)
    steps = 0
    tol = resolve(spec.tol)
    in_X, in_U = _RowScales(spec.X, tol.closed_loop), _RowScales(spec.U, tol.closed_loop)
    dec_tol = spec.decrease_tol()
    vpeak = np.zeros(k)  # largest |V| seen along each trajectory
    peak = np.abs(x - xs)  # largest excursion of each state along each trajectory

    def record(i, check, **fields):
        if check not in failed[i]:
            failed[i].add(check)
            fails[i].append({"check": check, "initial_state": X0[i], **fields})

    def stop(i):
        active[i] = False
        converge[i] = False

    res = list(solve_many(x, spec.reference, np.arange(k)))
    for i in range(k):
        judged[i].update(("initial_feasibility", "solver_failure"))
    active = np.array([r.feasible for r in res], bool)
    converge = active.copy()  # trajectories whose convergence is judged at the end
    for i in np.flatnonzero(~active).tolist():
        record(i, _unsolved(res[i], "initial_feasibility"), step=0, state=x[i].copy(),
               quantity="solver status", value=res[i].status)
    for step in range(spec.steps):
        idx = np.flatnonzero(active)
        if not len(idx):
            break
        # the realized state is judged first: a plant that leaves X is reported as such even
        # when the controller then also fails
        xa = x[idx]
        sm, inside = in_X.slack(xa)
        worst["state_constraints"] = min(worst["state_constraints"], float(sm.min()))
        for i in idx.tolist():
            judged[i].add("state_constraints")
        for j in np.flatnonzero(~inside).tolist():
            record(int(idx[j]), "state_constraints", step=step, state=xa[j].copy(),
                   quantity="min slack of X / extent of X across the row", value=float(sm[j]))
        ok = np.array([res[i].feasible for i in idx.tolist()], bool)
        for i in idx[~ok].tolist():
            record(i, _unsolved(res[i], "recursive_feasibility"), step=step, state=x[i].copy(),
                   quantity="solver status", value=res[i].status)
            stop(i)
        idx = idx[ok]
        if not len(idx):
            continue
        xa = x[idx]
        ua = np.array([np.asarray(res[i].u, float) for i in idx.tolist()])
        um, inside = in_U.slack(ua)
        worst["input_constraints"] = min(worst["input_constraints"], float(um.min()))
        for i in idx.tolist():
            judged[i].add("input_constraints")
        for j in np.flatnonzero(~inside).tolist():
            record(int(idx[j]), "input_constraints", step=step, state=xa[j].copy(),
                   input=ua[j].copy(), quantity="min slack of U / extent of U across the row",
                   value=float(um[j]))
        x_next = np.asarray(step_many(xa, ua), float)
        finite = np.isfinite(x_next).all(axis=1)
        for j in np.flatnonzero(~finite).tolist():  # the plant diverged: a failure, not a crash
            record(int(idx[j]), "state_constraints", step=step + 1, state=x_next[j].copy(),
                   quantity="state from the plant", value="non-finite")
            stop(int(idx[j]))
        idx, xa, ua, x_next = idx[finite], xa[finite], ua[finite], x_next[finite]
        if not len(idx):
            continue
        nxt = solve_many(x_next, spec.reference, idx)
        steps += len(idx)
        for i in idx.tolist():
            judged[i].add("recursive_feasibility")
        if spec.check_lyapunov:
            V = np.array([res[i].value for i in idx.tolist()], float)
            Vn = np.array([r.value if r.feasible else np.nan for r in nxt], float)
            judged_now = np.array([r.feasible for r in nxt], bool) & np.isfinite(V)
            if judged_now.any():
                ell = _stage_costs(ctrl, xa, ua, ref)
                # elementwise over the judged rows: the same IEEE operations, row by row, as
                # one scalar expression per row
                J = np.flatnonzero(judged_now)
                I = idx[J]
                Vj, Vnj, ellj = V[J], Vn[J], ell[J]
                dec = Vnj - Vj + ellj
                vpeak[I] = np.maximum(vpeak[I], np.abs(Vj))
                vp = vpeak[I]
                # optimal values carry rounding errors of the size of the terms summed into
                # them, which is the trajectory's value scale, not the (tiny) value near the
                # target: the scale includes the largest |V| along the trajectory
                scale = np.abs(Vj) + np.abs(Vnj) + np.abs(ellj) + vp
                vscale = np.abs(Vj) + np.abs(Vnj) + vp
                pd = Vnj - Vj
                with np.errstate(invalid="ignore", divide="ignore"):
                    rel = np.where(scale > 0, -dec / scale, 0.0)
                    vrel = np.where(vscale > 0, -pd / vscale, 0.0)
                for key, r in (("lyapunov_decrease", rel), ("value_decrease", vrel)):
                    r = r[~np.isnan(r)]
                    if len(r):
                        worst[key] = min(worst[key], float(r.min()))
                bad_l = dec > dec_tol * scale
                bad_v = pd > dec_tol * vscale
                for i in I.tolist():
                    judged[i].update(("lyapunov_decrease", "value_decrease"))
                for t in np.flatnonzero(bad_l | bad_v).tolist():
                    i, j = int(I[t]), int(J[t])
                    if bad_l[t]:
                        record(i, "lyapunov_decrease", step=step, state=xa[j].copy(),
                               input=ua[j].copy(), quantity="V(x+) - V(x) + l(x,u)",
                               value=float(dec[t]), V=float(Vj[t]), V_next=float(Vnj[t]),
                               stage_cost=float(ellj[t]), scale=float(scale[t]),
                               V_peak=float(vp[t]))
                    if bad_v[t]:
                        record(i, "value_decrease", step=step, state=xa[j].copy(),
                               input=ua[j].copy(), quantity="V(x+) - V(x)", value=float(pd[t]),
                               V=float(Vj[t]), V_next=float(Vnj[t]), scale=float(vscale[t]),
                               V_peak=float(vp[t]))
        x[idx] = x_next
        for j, i in enumerate(idx.tolist()):
            res[i] = nxt[j]
        peak[idx] = np.maximum(peak[idx], np.abs(x_next - xs))
    undecided: list[bool] = [False] * k
    for i in (np.flatnonzero(converge).tolist() if spec.steps > 0 else []):
        judged[i].add("convergence")
        band, rng = _band(spec, peak[i])
        err = np.abs(x[i] - xs)
        with np.errstate(invalid="ignore", divide="ignore"):
            margin = float(np.min(np.where(band > 0, (band - err) / np.where(rng > 0, rng, 1.0),
                                           np.where(err > 0, -np.inf, 0.0))))
        worst["convergence"] = min(worst["convergence"], margin)
        if np.all(err <= band):
            continue
        e0 = _normalized_distance(X0[i] - xs, rng)
        eT = _normalized_distance(x[i] - xs, rng)
        if eT < e0:  # progress, but not yet in the band: the steps were too few to decide
            undecided[i] = True
            continue
        record(i, "convergence", step=spec.steps, state=x[i].copy(),
               quantity="|x_T,i - x_s,i| per state", value=err.tolist(), band=band.tolist(),
               normalized_distance_start=e0, normalized_distance_end=eT)
    return failed, fails, worst, steps, judged, undecided


def _band(spec: CampaignSpec, peak: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """``(band, range)`` per state: the allowed final error and the state's range."""
    n = len(peak)
    rng = (np.full(n, np.nan) if spec.convergence_range is None
           else np.asarray(spec.convergence_range, float).copy())
    rng = np.where(np.isnan(rng), peak, rng)  # unconstrained and no spread: own excursion
    if spec.convergence_atol is not None:
        band = np.broadcast_to(np.asarray(spec.convergence_atol, float), (n,)).copy()
    else:
        band = spec.convergence_tol * rng
    return band, rng


def _normalized_distance(e: np.ndarray, rng: np.ndarray) -> float:
    with np.errstate(invalid="ignore", divide="ignore"):
        q = np.where(rng > 0, np.abs(e) / np.where(rng > 0, rng, 1.0), 0.0)
    return float(np.max(q, initial=0.0))


def _run_trajectories(ctrl, plant, spec: CampaignSpec, X0: np.ndarray):
    """Every trajectory of ``X0``: ``(failed sets, failure lists, worst margins, steps,
    judged sets, undecided flags)``, one set/list/flag per trajectory."""
    solve_many, step_many, batches = _batches(ctrl, plant, np.asarray(X0, float))
    failed_sets, fail_lists, judged, undecided, steps = [], [], [], [], 0
    worst = {c: math.inf for c in CHECKS}
    for B in batches:
        if hasattr(ctrl, "reset_many"):
            ctrl.reset_many(len(B))  # one fresh internal state per trajectory of the batch
        elif hasattr(ctrl, "reset"):
            ctrl.reset()  # controllers with internal state (observers) start each trajectory fresh
        f, fl, w, s, jd, ud = _run_batch(ctrl, solve_many, step_many, spec, B)
        failed_sets += f
        fail_lists += fl
        judged += jd
        undecided += ud
        steps += s
        for c in CHECKS:
            worst[c] = min(worst[c], w[c])
    return failed_sets, fail_lists, worst, steps, judged, undecided


def _run_chunk(spec: CampaignSpec, X0: np.ndarray):
    failed_sets, fail_lists, worst, steps, judged, undecided = _run_trajectories(
        spec.make_controller(), spec.make_plant(), spec, X0)
    counts = {c: 0 for c in CHECKS}
    evaluated = {c: 0 for c in CHECKS}
    failures: list[dict] = []
    for failed, fails, jd in zip(failed_sets, fail_lists, judged):
        for c in failed:
            counts[c] += 1
        for c in jd:
            evaluated[c] += 1
        failures.extend(fails)
    return counts, worst, failures, steps, evaluated, int(sum(undecided))


@dataclass
class CampaignResult:
    """What a campaign found: failure counts per check, worst margins (in each check's units,
    see :meth:`checks`), counterexamples, and how many trajectories each check judged."""

    name: str
    trajectories: int
    steps: int
    failures: dict
    worst_margins: dict
    counterexamples: list
    seconds: float
    settings: dict = field(default_factory=dict)
    judged: dict = field(default_factory=dict)  # trajectories on which each check was evaluated
    unconverged: int = 0  # trajectories that made progress but had not entered the band

    def rate(self, check: str) -> float:
        return self.failures.get(check, 0) / max(self.trajectories, 1)

    def upper_bound(self, check: str) -> float:
        return clopper_pearson_upper(self.failures.get(check, 0),
                                     self.judged.get(check, self.trajectories))

    def _statement(self, c: str) -> str:
        st = self.settings
        if c == "convergence":
            if st.get("convergence_atol") is not None:
                crit = f"|x_T,i - x_s,i| <= {st['convergence_atol']} (absolute, per state)"
            else:
                rng = st.get("convergence_range")
                crit = (f"|x_T,i - x_s,i| <= {st.get('convergence_tol')} x r_i per state, r = "
                        f"{_fmt(rng)} (width of X, else spread of the start states, else the "
                        "state's own excursion)")
            return (f"convergence after {st.get('steps_per_trajectory')} steps: {crit}; outside "
                    "the band without reducing max_i |x_i - x_s,i| / r_i: fail; reduced but not "
                    "yet inside: inconclusive (too few steps)")
        if c in ("lyapunov_decrease", "value_decrease"):
            what = ("V(x+) - V(x) + l(x,u) <= tol (|V(x)| + |V(x+)| + l + max |V| so far)"
                    if c == "lyapunov_decrease" else
                    "V(x+) - V(x) <= tol (|V(x)| + |V(x+)| + max |V| so far)")
            return f"{what} at every step, tol = {st.get('lyapunov_tol')}"
        if c in ("state_constraints", "input_constraints"):
            S = "X" if c.startswith("state") else "U"
            return (f"x_k ∈ {S} at every step: each row's slack >= -{st.get('constraint_tol')} x the "
                    f"extent of {S} across the row" if S == "X" else
                    f"u_k ∈ U at every step: each row's slack >= -{st.get('constraint_tol')} x the "
                    "extent of U across the row")
        return f"{c.replace('_', ' ')} on every sampled trajectory"

    def checks(self, subsystem: str | None = None) -> list[CheckResult]:
        """One :class:`CheckResult` per campaign criterion.

        Verdict: ``fail`` if any trajectory failed the check (with a counterexample),
        ``inconclusive`` if the check judged no trajectory (the reason says why) or, for
        convergence, some trajectories had not entered the band within the steps; else
        ``pass``. ``margin`` is the worst margin over every judged step in the check's units
        (relative slack for constraints, relative decrease for the value checks, fraction of
        the state's range for convergence; 0 / -1 for the feasibility checks), ``tolerance``
        the tolerance it was judged with; the failure count and the 95 % upper bound are in
        ``details``.
        """
        out = []
        st = self.settings
        tols = {"state_constraints": st.get("constraint_tol", 0.0),
                "input_constraints": st.get("constraint_tol", 0.0),
                "lyapunov_decrease": st.get("lyapunov_tol", 0.0),
                "value_decrease": st.get("lyapunov_tol", 0.0)}
        for c in CHECKS:
            if c in st.get("skip", ()):
                continue
            judged = int(self.judged.get(c, self.trajectories))
            nfail = int(self.failures.get(c, 0))
            cex = next((f for f in self.counterexamples if f["check"] == c), None)
            worst = self.worst_margins.get(c, math.inf)
            if c in ("initial_feasibility", "recursive_feasibility", "solver_failure"):
                worst = -1.0 if nfail else (0.0 if judged else math.nan)
            details = {"statement": self._statement(c), "trajectories": self.trajectories,
                       "judged": judged, "failures": nfail, "failure_rate": self.rate(c),
                       "upper_95": self.upper_bound(c)}
            reason = None
            if nfail and c == "solver_failure":   # no answer is not a violation
                verdict = INCONCLUSIVE
                reason = (f"the solver stopped without an answer on {nfail} trajectories (status "
                          f"{cex.get('value') if cex else '?'}); their later steps were not judged")
            elif nfail:
                verdict = FAIL
                if cex is None:
                    verdict, reason = INCONCLUSIVE, "failures counted but no counterexample kept"
                elif cex.get("replayed") is False:
                    verdict = INCONCLUSIVE
                    reason = "the counterexample did not reproduce when replayed"
            elif judged == 0:
                verdict, reason = INCONCLUSIVE, _nothing_to_judge(c, self)
            elif c == "convergence" and self.unconverged:
                verdict = INCONCLUSIVE
                reason = (f"{self.unconverged} of {judged} trajectories were still approaching "
                          f"the target but had not entered the band after "
                          f"{st.get('steps_per_trajectory')} steps: run more steps to decide")
                cex = None
            else:
                verdict = PASS
            if reason:
                details["reason"] = reason
            out.append(CheckResult(f"campaign.{c}", subsystem or self.name, verdict,
                                   float(worst) if worst is not None else math.nan,
                                   float(tols.get(c, 0.0) or 0.0),
                                   cex if verdict != PASS else None, details))
        return out

    def to_dict(self) -> dict:
        from .results import _plain

        return _plain({"name": self.name, "trajectories": self.trajectories, "steps": self.steps,
                       "failures": self.failures, "worst_margins": self.worst_margins,
                       "upper_95": {c: self.upper_bound(c) for c in CHECKS},
                       "counterexamples": self.counterexamples, "seconds": self.seconds,
                       "settings": self.settings, "judged": self.judged,
                       "unconverged": self.unconverged})

    @classmethod
    def from_dict(cls, d: dict) -> CampaignResult:
        from .results import _unplain

        d = _unplain(d)
        return cls(d["name"], d["trajectories"], d["steps"], d["failures"], d["worst_margins"],
                   d["counterexamples"], d["seconds"], d.get("settings", {}),
                   d.get("judged", {}), int(d.get("unconverged", 0)))


def _fmt(v) -> str:
    if v is None:
        return "?"
    return "[" + ", ".join("own excursion" if (isinstance(x, float) and math.isnan(x)) or x is None
                           else f"{x:.4g}" for x in v) + "]"


def _nothing_to_judge(c: str, res: CampaignResult) -> str:
    if res.trajectories == 0:
        return "the campaign has no start states: nothing to judge"
    if res.settings.get("steps_per_trajectory") == 0:
        return "the campaign ran zero steps: nothing to judge"
    return (f"no trajectory reached a point where {c.replace('_', ' ')} could be judged "
            "(every problem infeasible before it)")


def run_campaign(spec: CampaignSpec, initial_states, *, workers: int = 1, chunk_size: int = 250,
                 scheduler=None, progress: bool = False, max_counterexamples: int = 50,
                 executor=None) -> CampaignResult:
    """Run ``spec`` from every initial state (rows). Deterministic in the inputs.

    ``workers > 1`` uses a local process pool: ``executor`` (anything with ``map(fn, *its)``),
    else the pool of an enclosing :func:`mpcverify.runtime.worker_pool` block (one pool per
    run, workers ignore SIGINT), else one made for this call; ``scheduler`` (an address
    string or a ``dask.distributed.Client``) sends chunks to a dask cluster instead. The numbers do not
    depend on where chunks run nor on BLAS threads: every per-trajectory product is a
    row-wise ``einsum`` (no BLAS), so each row's arithmetic is the same in any batch.

    Raises :class:`DimensionError` if the start states do not have ``X``'s dimension.
    """
    from .runtime import current_pool, worker_pool

    n = spec.X.dim
    X0 = np.asarray(initial_states, float)
    if X0.size == 0:
        X0 = np.zeros((0, n))
    X0 = np.atleast_2d(X0)
    if X0.ndim != 2 or X0.shape[1] != n:
        raise DimensionError(f"start states have shape {X0.shape}; the state has {n} entries")
    if int(spec.steps) < 0:
        raise DimensionError(f"steps must be >= 0, got {spec.steps}")
    if spec.convergence_range is None:
        spec = replace(spec, convergence_range=convergence_ranges(spec, X0))
    chunks = [X0[i:i + chunk_size] for i in range(0, len(X0), chunk_size)]
    t0 = time.perf_counter()
    if not chunks:
        results = []
    elif scheduler is not None:
        from dask.distributed import Client

        client = scheduler if isinstance(scheduler, Client) else Client(scheduler)
        futures = client.map(_run_chunk, [spec] * len(chunks), chunks, pure=False)
        results = client.gather(futures)
        if not isinstance(scheduler, Client):
            client.close()
    elif executor is not None or (workers > 1 and current_pool() is not None):
        pool = executor if executor is not None else current_pool()
        results = list(_progress(pool.map(_run_chunk, [spec] * len(chunks), chunks),
                                 len(chunks), progress, spec.name))
    elif workers > 1:
        with worker_pool(workers) as pool:
            results = list(_progress(pool.map(_run_chunk, [spec] * len(chunks), chunks),
                                     len(chunks), progress, spec.name))
    else:
        results = [_run_chunk(spec, c) for c in _progress(chunks, len(chunks), progress, spec.name)]
    counts = {c: 0 for c in CHECKS}
    evaluated = {c: 0 for c in CHECKS}
    worst = {c: math.inf for c in CHECKS}
    cex: list[dict] = []
    steps, unconverged = 0, 0
    for cnt, w, f, s, ev, ud in results:
        for c in CHECKS:
            counts[c] += cnt[c]
            evaluated[c] += ev[c]
            worst[c] = min(worst[c], w[c])
        cex.extend(f)
        steps += s
        unconverged += ud
    for c in CHECKS:
        if not evaluated[c]:
            worst[c] = math.nan  # nothing judged: no margin
    kept = _keep_counterexamples(cex, max_counterexamples)
    kept = _reverify(spec, kept)
    tol = resolve(spec.tol)
    settings = {"steps_per_trajectory": spec.steps, "lyapunov_tol": spec.decrease_tol(),
                "constraint_tol": tol.closed_loop,
                "convergence_tol": spec.convergence_tol,
                "convergence_atol": None if spec.convergence_atol is None
                else np.broadcast_to(np.asarray(spec.convergence_atol, float), (n,)).tolist(),
                "convergence_range": [None if math.isnan(r) else float(r)
                                      for r in np.asarray(spec.convergence_range, float)],
                "chunk_size": chunk_size, "tolerance_policy": tol.as_dict(),
                "skip": [] if spec.check_lyapunov else ["lyapunov_decrease", "value_decrease"]}
    return CampaignResult(spec.name, len(X0), steps, counts, worst,
                          [_plain_cex(f) for f in kept], time.perf_counter() - t0, settings,
                          evaluated, unconverged)


def _keep_counterexamples(cex: list[dict], limit: int) -> list[dict]:
    """At least the first counterexample of every failing check, then the others in order,
    up to ``max(limit, number of failing checks)``."""
    first: dict[str, int] = {}
    for j, f in enumerate(cex):
        first.setdefault(f["check"], j)
    keep = sorted(first.values())
    firsts = set(keep)
    rest = [j for j in range(len(cex)) if j not in firsts]
    keep = sorted(keep + rest[:max(0, limit - len(keep))])
    return [cex[j] for j in keep]


def _reverify(spec: CampaignSpec, cex: list[dict]) -> list[dict]:
    """Re-evaluate every counterexample directly and replay the first of each check.

    Direct re-evaluation recomputes the violated quantity from the recorded numbers
    (``confirmed``); the replay runs the trajectory from its initial state again, with a fresh
    controller and plant, and asks whether the same check fails at the same step
    (``replayed``). All replays share one controller, one batch of trajectories.
    """
    if not cex:
        return cex
    tol = resolve(spec.tol)
    in_X, in_U = _RowScales(spec.X, tol.closed_loop), _RowScales(spec.U, tol.closed_loop)
    dec_tol = spec.decrease_tol()
    out = []
    for f in cex:
        f = dict(f)
        c = f["check"]
        if c == "state_constraints":
            st = np.asarray(f["state"], float)
            f["confirmed"] = (not np.isfinite(st).all()) or not bool(in_X.slack(st[None])[1][0])
        elif c == "input_constraints":
            f["confirmed"] = not bool(in_U.slack(np.asarray(f["input"], float)[None])[1][0])
        elif c == "lyapunov_decrease":
            dec = f["V_next"] - f["V"] + f["stage_cost"]
            f["confirmed"] = bool(dec > dec_tol * (abs(f["V"]) + abs(f["V_next"]) + abs(f["stage_cost"])
                                                   + f["V_peak"]))
        elif c == "value_decrease":
            f["confirmed"] = bool(f["V_next"] - f["V"] > dec_tol * (abs(f["V"]) + abs(f["V_next"])
                                                                    + f["V_peak"]))
        elif c == "convergence":
            f["confirmed"] = bool(np.any(np.asarray(f["value"]) > np.asarray(f["band"])))
        else:
            f["confirmed"] = isinstance(f.get("value"), str) and f["value"] != "optimal"
        out.append(f)
    firsts = {}
    for j, f in enumerate(out):
        firsts.setdefault(f["check"], j)
    idx = sorted(firsts.values())
    X0 = np.array([np.asarray(out[j]["initial_state"], float) for j in idx])
    failed, fails, *_ = _run_trajectories(spec.make_controller(), spec.make_plant(), spec, X0)
    for j, fs, fl in zip(idx, failed, fails):
        f = out[j]
        again = next((g for g in fl if g["check"] == f["check"]), None)
        f["replayed"] = bool(f["check"] in fs and again is not None and again["step"] == f["step"]
                             and f["confirmed"])
    return out


def _plain_cex(f: dict) -> dict:
    return {k: (np.asarray(v).tolist() if isinstance(v, np.ndarray) else v) for k, v in f.items()}


def _progress(it, total, enabled, desc):
    from .runtime import progress_iter

    return progress_iter(it, total, desc, enabled)


def replay(spec: CampaignSpec, counterexample: dict):
    """Re-run the trajectory of a counterexample; returns ``(failed_checks, failures)``.

    It takes the path the campaign took, so the same numbers. A convergence counterexample
    carries its band; pass the campaign's ranges (``result.settings["convergence_range"]``)
    as ``spec.convergence_range`` to judge convergence exactly as the campaign did.
    """
    x0 = np.asarray(counterexample["initial_state"], float)
    failed, fails, *_ = _run_trajectories(spec.make_controller(), spec.make_plant(), spec, x0[None, :])
    return failed[0], fails[0]


def initial_states(S: Polytope, n: int, *, method: str = "uniform", seed: int = 0) -> np.ndarray:
    """Start states from a set: ``uniform`` (hit-and-run), ``vertices``, ``facet_midpoints``,
    or ``hard`` (vertices, then facet centroids, then uniform) — the boundary is where
    campaigns find failures."""
    if method == "uniform":
        return S.sample(n, seed)
    V = S.vertices
    if method == "vertices":
        return V[:n]
    A, b = S.A, S.b
    inc = np.abs(V @ A.T - b) <= S.tol.bound(b)
    mids = np.array([V[inc[:, j]].mean(axis=0) for j in range(len(b)) if inc[:, j].any()])
    if method == "facet_midpoints":
        return mids[:n]
    if method == "hard":
        pts = np.vstack([V, mids])
        rest = max(0, n - len(pts))
        if rest:
            pts = np.vstack([pts, S.sample(rest, seed)])
        return pts[:n]
    raise ValueError(f"unknown initial-state method {method!r}")


def settling_time(y, Ts: float, band: float = 0.05, target: float = 0.0) -> float:
    """First time [s] after which ``|y - target| <= band·|y_0 - target|`` for good."""
    e = np.asarray(y, float) - target
    bad = np.flatnonzero(np.abs(e) > band * abs(e[0]))
    return float((bad[-1] + 1) * Ts) if len(bad) else 0.0


def nominal_closed_loop(system, solve, x0, steps: int):
    """``x+ = A x + B u`` with ``u = solve(x).u`` from ``x0`` for up to ``steps`` steps.

    Returns ``(X, U, feasible)``: the states (``k+1 x n``), the inputs (``k x m``) and whether
    every problem was solved; the run stops at the first infeasible problem.
    """
    x = np.asarray(x0, float)
    X, U = [x], []
    for _ in range(steps):
        res = solve(x)
        if not res.feasible:
            return np.array(X), np.array(U).reshape(-1, system.m), False
        x = system.A @ x + system.B @ res.u
        X.append(x)
        U.append(res.u)
    return np.array(X), np.array(U).reshape(-1, system.m), True
