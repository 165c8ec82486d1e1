"""Invariant, controllable and feasible sets of constrained linear systems.

Notation (Borrelli, Bemporad & Morari, *Predictive Control for Linear and Hybrid Systems*,
2017, ch. 10; Blanchini & Miani, *Set-Theoretic Methods in Control*, 2015):

* autonomous pre-set      ``Pre(S) = {x : A x ∈ S}``
* controlled pre-set      ``Pre(S) = {x : ∃u ∈ U, A x + B u ∈ S}``
* robust pre-set          ``Pre_W(S) = {x : ∃u ∈ U, ∀w ∈ W, A x + B u + w ∈ S} = Pre(S ⊖ W)``
* successor set           ``Suc(S) = A S ⊕ B U ⊕ W``
* maximal positive invariant set of ``x+ = A_cl x`` in ``X``:
  ``O∞ = {x : A_cl^k x ∈ X ∀k >= 0}``; robust: ``{x : A_cl^k x + Σ_{j<k} A_cl^j w_j ∈ X ∀k, w}``
* maximal control invariant set ``C∞``: the limit of ``Ω_{k+1} = Pre(Ω_k) ∩ Ω_k``, ``Ω_0 = X``
* N-step controllable set ``K_N(T)``: ``K_0 = T``, ``K_{i+1} = Pre(K_i) ∩ X`` — the feasible
  set ``X_N`` of an MPC with horizon ``N`` and terminal set ``T``.

Every routine returns a :class:`SetResult`; an iteration that reaches its limit says so with
``converged=False`` and the margin by which it failed to close.
"""

from __future__ import annotations

import numpy as np

from polyset import Polytope, Tolerance, lp, minkowski_sum, project
from polyset.errors import (
    EmptySetError,
    InvalidInputError,
    NumericalError,
    UnboundedSetError,
    UncertifiedLPError,
)
from polyset.operations import sum_with_segment
from polyset.polytope import as_matrix
from polyset.redundancy import minimal_hrep
from polyset.support import support_points
from polyset.tolerance import resolve

from .errors import DimensionError, UnstableClosedLoopError
from .results import SetResult
from .system import LinearSystem


# ----------------------------------------------------------------------------- one-step sets
def pre_set_autonomous(S: Polytope, A) -> Polytope:
    """``{x : A x ∈ S}``."""
    return S.inverse_affine_map(as_matrix(A, "A", rows=S.dim))


def _box_halfwidths(U: Polytope):
    """``(center, halfwidths)`` if ``U`` is a bounded axis-aligned box, else ``None``."""
    if U.is_empty or not U.is_bounded or len(U.Ae):
        return None
    A = U.A
    if not np.all(np.sum(np.abs(A) > 1e-12, axis=1) == 1):
        return None
    lo, hi = U.bounding_box()
    return 0.5 * (lo + hi), 0.5 * (hi - lo)


PRE_SET_METHODS = ("segment-sum", "vertex", "projection")


def _pre_set(system: LinearSystem, S: Polytope, method: str | None = None) -> tuple[Polytope, str]:
    """Nominal controlled pre-set of a non-empty ``S`` and the method that computed it."""
    n = system.n
    if method is not None and method not in PRE_SET_METHODS:
        raise InvalidInputError(f"unknown pre-set method {method!r}; one of {PRE_SET_METHODS}")
    if method == "projection":
        return project(_lifted(system, S), list(range(n))), "projection"
    box = _box_halfwidths(system.U)
    if method == "segment-sum" and (box is None or not S.is_bounded):
        raise InvalidInputError("the segment-sum pre-set needs a bounded target and box inputs")
    if method == "vertex" or (method is None and S.vertices_known):
        pass  # vertices cached already: the vertex path below is the cheap one
    elif S.is_bounded and box is not None:
        # Pre(S) = {x : A x ∈ S ⊕ (-B U)}: the sum with the zonotope -B U as segment sums
        # (polyset.sum_with_segment: facets of S plus the shadows' facets, no vertices).
        try:
            center, half = box
            T = S.translate(-system.B @ center)
            for j in range(system.m):
                g = system.B[:, j] * half[j]
                if np.max(np.abs(g)) > 0:
                    T = sum_with_segment(T, -g, g)
            return T.inverse_affine_map(system.A), "segment-sum"
        except NumericalError:
            if method is not None:
                raise
            # a flat shadow or a failed hull: the general paths below
    if (S.is_bounded and system.U.is_bounded and np.linalg.cond(system.A) < 1e8):
        try:
            Ainv = np.linalg.inv(system.A)
            VS, VU = S.vertices, system.U.vertices
            pts = (VS[:, None, :] - (VU @ system.B.T)[None, :, :]).reshape(-1, n) @ Ainv.T
            return Polytope.from_vertices(pts, tol=S.tol), "vertex"
        except NumericalError:
            if method is not None:
                raise
    return project(_lifted(system, S), list(range(n))), "projection"


def _lifted(system: LinearSystem, S: Polytope) -> Polytope:
    """``{(x, u) : A x + B u ∈ S, u ∈ U}`` in ``R^(n+m)``."""
    n = system.n
    SA, Sb, SE, Se = S._raw_h()
    UA, Ub, UE, Ue = system.U._raw_h()
    AB = np.hstack([system.A, system.B])
    return Polytope(
        np.vstack([SA @ AB, np.c_[np.zeros((len(UA), n)), UA]]), np.r_[Sb, Ub],
        np.vstack([SE @ AB, np.c_[np.zeros((len(UE), n)), UE]]), np.r_[Se, Ue],
        tol=S.tol,
    )


def pre_set(system: LinearSystem, S: Polytope, *, robust: bool = True,
            method: str | None = None) -> Polytope:
    """Controlled pre-set ``{x : ∃u ∈ U, A x + B u (+ w) ∈ S}`` (robust if ``system.W``).

    The pre-set is the projection onto ``x`` of the lifted polytope
    ``L = {(x, u) : A x + B u ∈ S, u ∈ U}``; equivalently ``{x : A x ∈ S ⊕ (-B U)}``, the
    pre-image under ``A`` (any ``A``, singular or not) of a Minkowski sum. Methods, chosen
    in this order:

    * **segment sums** (bounded ``S``, box ``U``): ``-B U`` is a zonotope, the sum of ``m``
      segments; each sum keeps the facets of the summand and adds the facets of its shadow
      along the segment (:func:`polyset.operations.sum_with_segment`). Its cost grows with
      the facets of the result, not with the vertices of ``S``; measured on the quadcopter
      x-subsystem it reaches ``K_15`` (3338 facets) where the vertex path fails at ``K_5``;
    * **vertices** (bounded ``S`` and ``U``, well-conditioned ``A``, or ``S``'s vertices already
      known): ``conv{A^-1 (v - B u)}`` over the vertices of ``S`` and ``U``;
    * **projection** of ``L`` (:func:`polyset.project`) otherwise.

    ``method`` forces one of ``PRE_SET_METHODS`` (for comparisons; a forced method that does
    not apply raises :class:`InvalidInputError`, one that fails numerically its error).
    Robust: ``Pre_W(S) = Pre(S ⊖ W)``.
    """
    if S.dim != system.n:
        raise DimensionError(f"target set has dimension {S.dim}, system has {system.n} states")
    if robust and system.W is not None:
        S = S - system.W
        if S.is_empty:
            return Polytope.empty(system.n)
    if S.is_empty:
        return Polytope.empty(system.n)
    return _pre_set(system, S, method)[0]


def successor_set(system: LinearSystem, S: Polytope) -> Polytope:
    """``A S ⊕ B U (⊕ W)`` (bounded ``S`` and ``U``)."""
    out = minkowski_sum(S.affine_map(system.A), system.U.affine_map(system.B))
    return out if system.W is None else out + system.W


# ----------------------------------------------------------------------------- helpers
def _rows(P: Polytope, minimal: bool = True):
    """Inequality rows of a non-empty ``P`` (equalities as two inequalities); minimal unless
    the caller copes with redundant rows itself."""
    if P.is_empty:
        raise EmptySetError("the constraint set is empty")
    return P.inequalities(minimal)


def _spectral_radius(A) -> float:
    return float(max(abs(np.linalg.eigvals(A)))) if len(A) else 0.0


# ----------------------------------------------------------------------------- O∞

def max_positive_invariant(
    A_cl,
    X: Polytope,
    W: Polytope | None = None,
    *,
    max_iter: int = 500,
    tol: Tolerance | None = None,
    keep_intermediates: bool = False,
    name: str = "O_inf",
) -> SetResult:
    """Maximal (robust) positive invariant set of ``x+ = A_cl x (+ w)`` inside ``X``.

    Finite determination (Gilbert & Tan, IEEE TAC 36(9), 1991; robust: Kolmanovsky & Gilbert
    1998): with ``X = {H x <= h}``, ``O_k = {x : H A^j x <= h - Σ_{i<j} h_W(A^i' H') , j <= k}``.
    The iteration stops at the first ``k`` for which every row of step ``k+1`` is redundant
    over ``O_k``; then ``O∞ = O_k`` and ``k`` is the determination index. The certificate
    (``details["certificate_margin"]``) is the smallest slack of those rows.

    LPs are spent only where needed: a row redundant at step ``k`` stays redundant at every
    later step (``x ∈ O_k`` implies ``A x ∈ O_{k-1}``), so only shifts of rows that were not
    redundant are candidates (``details["lp_count"]`` counts the LPs).

    ``A_cl`` must be strictly stable (spectral radius < 1), otherwise
    :class:`UnstableClosedLoopError`. For a strictly stable ``A_cl`` and bounded ``X`` with 0
    in its interior finite determination is guaranteed; otherwise the iteration may hit
    ``max_iter`` and says so with ``converged=False``.
    """
    tol = resolve(tol if tol is not None else X.tol)
    A_cl = as_matrix(A_cl, "A_cl", rows=X.dim, cols=X.dim)
    rho = _spectral_radius(A_cl)
    if rho >= 1.0:
        raise UnstableClosedLoopError(
            f"the closed loop A_cl has spectral radius {rho:.6g} >= 1: no finitely determined "
            "invariant set (is the gain u = -K x with the right sign?)")
    # Redundant rows of X need no removal first: a row implied by others has every shift
    # implied by their shifts, so it changes no iterate; it costs a few LPs, fewer than removing it.
    H, h = _rows(X, minimal=False)
    if W is not None:
        if W.dim != X.dim:
            raise DimensionError(f"W has dimension {W.dim}, X has {X.dim}")
        if not W.is_bounded:
            raise UnboundedSetError("the disturbance set W must be bounded")

    n = X.dim
    # Rows of the current iterate O_{k-1} (unit normals) live in a growing buffer; the LP for a
    # candidate sees the buffer's first ``count`` rows plus the candidate itself as a cap row.
    norms = np.linalg.norm(H, axis=1)
    nonzero = norms > 1e-300  # a zero row reads 0 <= h_j, true since X is not empty
    H, h, norms = H[nonzero], h[nonzero], norms[nonzero]
    buf_A = np.zeros((max(64, 4 * len(h)), n))
    buf_b = np.zeros(len(buf_A))
    count = len(h)
    buf_A[:count], buf_b[:count] = H / norms[:, None], h / norms
    Ak = np.eye(n)
    shrink = np.zeros(len(h))
    intermediates = [Polytope(buf_A[:count], buf_b[:count], tol=tol)] if keep_intermediates else None
    optima: list[np.ndarray] = []  # LP optima: they spread over the set, targets for ray shooting
    # Row j of step k is only a candidate if row j of step k-1 was not redundant: if
    # H_j A^k x <= h_j holds on O_{k-1}, then for x in O_k (so A x in O_{k-1}, robustly
    # A x + w in O_{k-1}) H_j A^{k+1} x <= h_j holds too (with the shrink of W).
    active = np.ones(len(h), bool)
    lp_count = undecided = 0
    for k in range(1, max_iter + 1):
        if W is not None:
            shrink = shrink + W.support(H @ Ak)
        Ak = Ak @ A_cl
        cand, cand_b = H @ Ak, h - shrink
        cnorms = np.linalg.norm(cand, axis=1)
        R, r = buf_A[:count], buf_b[:count]
        added, margins = [], []
        for j in np.flatnonzero(active):
            a, beta, nrm = cand[j], cand_b[j], cnorms[j]
            if nrm <= 1e-300:
                if beta < -tol.bound(beta):
                    return SetResult(Polytope.empty(n), name, k, True, tol, intermediates,
                                     {"reason": "robust tightening made the set empty"})
                active[j] = False
                continue
            an, bn = a / nrm, beta / nrm
            # The cap row a'x <= beta + 1 keeps the LP bounded (the iterate may be unbounded
            # early on); redundancy is decided below the cap, so the cap changes no verdict.
            buf_A[count], buf_b[count] = an, bn + 1.0
            lp_count += 1
            try:
                res = lp.maximize_trusted(an, buf_A[:count + 1], buf_b[:count + 1], tol=tol,
                                          unit_rows=True)
            except UncertifiedLPError:
                # Undecided: the row is kept. A redundant row changes no iterate, so the
                # result stays exact; it only stays a candidate (reported in details).
                undecided += 1
                added.append((an, bn))
                continue
            if res.status == lp.INFEASIBLE:
                return SetResult(Polytope.empty(n), name, k, True, tol, intermediates,
                                 {"reason": "the constraints have no common point"})
            slack = bn - res.value
            margins.append(slack)
            if slack < -tol.bound(bn):
                added.append((an, bn))
            else:
                active[j] = False  # redundant now, so redundant at every later step
            optima.append(res.x)
        if not added:
            try:
                S = Polytope._from_minimal(*minimal_hrep(R, r, tol=tol, ray_targets=optima[-256:],
                                                         dedupe=False), tol=tol)
            except EmptySetError:
                S = Polytope.empty(n)
            return SetResult(S, name, k - 1, True, tol, intermediates, {
                "determination_index": k - 1,
                "certificate_margin": float(min(margins)) if margins else float("inf"),
                "lp_count": lp_count, "spectral_radius": rho, "undecided_lps": undecided,
                "statement": "every row of O_{k+1} is redundant over O_k",
            })
        if count + len(added) + 1 > len(buf_A):
            grow = max(len(buf_A), len(added) + 1)
            buf_A = np.vstack([buf_A, np.zeros((grow, n))])
            buf_b = np.r_[buf_b, np.zeros(grow)]
        for an, bn in added:
            buf_A[count], buf_b[count] = an, bn
            count += 1
        if keep_intermediates:
            intermediates.append(Polytope(buf_A[:count], buf_b[:count], tol=tol))
    S = Polytope(buf_A[:count], buf_b[:count], tol=tol)
    return SetResult(S, name, max_iter, False, tol, intermediates, {
        "reason": f"iteration limit {max_iter} reached; the last iterate is an outer "
                  "approximation of O_inf, not O_inf", "lp_count": lp_count,
    })


# ----------------------------------------------------------------------------- C∞ and K_N
def max_control_invariant(
    system: LinearSystem,
    *,
    max_iter: int = 100,
    tol: Tolerance | None = None,
    keep_intermediates: bool = False,
    name: str = "C_inf",
) -> SetResult:
    """Maximal (robust) control invariant set by ``Ω_{k+1} = Pre(Ω_k) ∩ Ω_k``, ``Ω_0 = X``.

    Stops when ``Ω_k ⊆ Ω_{k+1}`` to tolerance (then ``Ω_{k+1} = Ω_k``) and, where the
    recursion converges only asymptotically (geometrically, as in BBM Example 10.6), when
    the distance still to go, estimated from the rate of the last steps, is within half the
    tolerance; the number of iterations then depends on the tolerance, and
    ``converged=False`` is returned at ``max_iter`` with the last containment gap. On
    convergence ``details["invariance_margin"]`` certifies ``Ω ⊆ Pre(Ω)`` by one more pre-set.

    Raises :class:`UnboundedSetError` if ``X`` is unbounded (the pre-sets are then projections
    of unbounded sets, which this iteration does not handle: bound every state).
    """
    tol = resolve(tol if tol is not None else system.X.tol)
    if not system.X.is_bounded:
        lo, hi = system.X.bounding_box()
        free = [system.state_names[i] for i in range(system.n)
                if not (np.isfinite(lo[i]) and np.isfinite(hi[i]))]
        raise UnboundedSetError(
            f"C_inf needs a bounded state set X; X is unbounded in {', '.join(free) or 'some direction'}"
            " (add bounds on those states)")
    omega = system.X
    inter = [omega] if keep_intermediates else None
    gap = float("-inf")
    shrinks: list[float] = []  # how far each Omega_k sticks out of Omega_{k+1}
    for k in range(1, max_iter + 1):
        nxt = pre_set(system, omega) & omega
        if nxt.is_empty:
            return SetResult(nxt, name, k, True, tol, inter, {"reason": "C_inf is empty"})
        nxt = nxt.with_tolerance(tol)
        if keep_intermediates:
            inter.append(nxt)
        gap, _ = nxt.containment_margin(omega)
        bound = tol.bound(np.max(np.abs(nxt.b), initial=1.0))
        # An asymptotic recursion shrinks about geometrically (BBM Example 10.6: by 2/3 per
        # step, the worst row alternating); Omega_k is then still about gap * rho / (1 - rho)
        # from the limit, so it stops when that estimate (rho the larger of the last two
        # ratios), not only the last step, is within half the tolerance.
        shrinks.append(max(-gap, 0.0))
        rho = max((a / b if 0 < a < b else (0.0 if a == 0 else 1.0))
                  for a, b in zip(shrinks[-2:], shrinks[-3:-1])) if len(shrinks) > 1 else 1.0
        if gap >= -bound and (gap >= -bound * 1e-2 or (rho < 1 and -gap * rho / (1 - rho) <= bound / 2)):
            inv_margin, _ = pre_set(system, nxt).containment_margin(nxt)
            return SetResult(nxt, name, k, True, tol, inter, {
                "invariance_margin": float(inv_margin),
                "statement": "Omega_k ⊆ Pre(Omega_k) ∩ Omega_k to tolerance",
            })
        omega = nxt
    return SetResult(omega, name, max_iter, False, tol, inter, {
        "reason": f"iteration limit {max_iter} reached; last containment gap {gap:.3e} "
                  "(an outer approximation of C_inf)", "last_gap": float(gap),
    })


def certify_pre_set_facets(system: LinearSystem, S: Polytope, P: Polytope,
                           tol: Tolerance | None = None) -> dict:
    """Certify every facet of ``P = Pre(S) ∩ X`` against the definition of the pre-set.

    For each facet ``a'x <= β`` of ``P`` one certified LP over the lifted polytope
    ``L = {(x, u) : A x + B u ∈ S (⊖ W), u ∈ U, x ∈ X}`` gives ``v = max {a'x : (x, u) ∈ L}``
    and its maximizer ``(x*, u*)``: the row is **valid** for the whole projection if
    ``v <= β + tol`` and **tight** (``x*`` is a witness of the lifted set on it) if
    ``v >= β - tol`` (``tol = tol.bound(β)``). Independent of how ``P`` was computed.

    Returns ``{"facets", "certified", "max_excess", "max_gap", "lp_count", "failures"}``:
    ``max_excess = max(v - β)`` (a positive value beyond tolerance means ``P`` cuts a state
    that can reach ``S``: ``P`` is not an outer bound), ``max_gap = max(β - v)`` (beyond
    tolerance: the row is not a facet, ``P`` is larger than the pre-set there) and up to ten
    ``failures`` as ``(row, β, v)``.
    """
    tol = resolve(tol if tol is not None else P.tol)
    if system.W is not None:
        S = S - system.W
    L = _lifted(system, S) & Polytope(np.c_[system.X.A, np.zeros((len(system.X.b), system.m))],
                                      system.X.b, tol=tol)
    LA, Lb, LE, _ = L._raw_h()
    if len(LE):
        raise InvalidInputError("certify_pre_set_facets: sets with equalities are not supported")
    A, b = P.A, P.b
    D = np.c_[A, np.zeros((len(b), system.m))]
    v, _, count = support_points(LA, Lb, D, tol)
    bound = tol.bound(b)
    excess, gap = v - b, b - v
    bad = np.flatnonzero((excess > bound) | (gap > bound))
    return {"facets": int(len(b)), "certified": int(len(b) - len(bad)),
            "max_excess": float(np.max(excess, initial=-np.inf)),
            "max_gap": float(np.max(gap, initial=-np.inf)), "lp_count": int(count),
            "failures": [(int(i), float(b[i]), float(v[i])) for i in bad[:10]]}


def controllable_set(
    system: LinearSystem,
    target: Polytope,
    N: int,
    *,
    tol: Tolerance | None = None,
    keep_intermediates: bool = False,
    max_facets: int = 20_000,
    certify: bool = True,
    name: str = "feasible_set",
) -> SetResult:
    """N-step (robust) controllable set ``K_N(target)`` = MPC feasible set ``X_N``.

    ``K_0 = target ∩ X``, ``K_{i+1} = Pre(K_i) ∩ X`` (:func:`pre_set`: segment sums for box
    inputs, no vertex enumeration of the growing set); ``intermediates`` holds
    ``K_0 … K_i``. With ``certify`` every facet of every ``K_{i+1}`` is certified by
    :func:`certify_pre_set_facets` (valid for the whole projection of the lifted set and
    attained by a witness of it).

    ``details``: per step ``facets``, ``seconds``, ``methods`` and ``certificates``;
    ``nested`` (``K_0 ⊆ K_1``, i.e. the target is control invariant, so every ``K_i ⊆ K_N``);
    ``returned``: what the returned set is. When a step cannot be completed (more than
    ``max_facets`` facets, a conversion or a certificate fails) the iteration stops with
    ``converged=False``, the last certified ``K_i`` as ``set`` and ``returned`` saying whether it
    is an inner approximation of ``X_N`` (nested case) or only ``K_i`` of the recursion.
    Membership of single states in ``X_N`` is decided exactly for any horizon by
    :func:`feasible_set_contains`.
    """
    import time

    if int(N) != N or N < 0:
        raise InvalidInputError(f"horizon N must be a non-negative integer, got {N}")
    tol = resolve(tol if tol is not None else system.X.tol)
    K = target & system.X
    sets = [K]
    reason = None
    nested = None
    facets, seconds, methods, certificates = [K.n_constraints], [0.0], [], []
    for i in range(int(N)):
        if K.is_empty:
            break
        t0 = time.perf_counter()
        try:
            S = K - system.W if system.W is not None else K
            if S.is_empty:
                nxt, method = Polytope.empty(system.n), "empty"
            else:
                pre, method = _pre_set(system, S)
                nxt = (pre & system.X).with_tolerance(tol)
                nxt.n_constraints  # noqa: B018 -- the minimal form, inside the timed step
        except NumericalError as exc:
            reason = f"step {i + 1}: {exc}"
            break
        if nxt.n_constraints > max_facets:
            reason = (f"step {i + 1}: K_{i + 1} has {nxt.n_constraints} facets > max_facets "
                      f"{max_facets}")
            break
        if certify and not nxt.is_empty:
            cert = certify_pre_set_facets(system, K, nxt, tol)
            certificates.append(cert)
            if cert["certified"] < cert["facets"]:
                reason = (f"step {i + 1}: {cert['facets'] - cert['certified']} of "
                          f"{cert['facets']} facets of K_{i + 1} failed their certificate "
                          f"(max excess {cert['max_excess']:.3e}, max gap {cert['max_gap']:.3e})")
                break
        if i == 0 and not nxt.is_empty:
            nested = bool(nxt.contains(K))
        methods.append(method)
        seconds.append(time.perf_counter() - t0)
        facets.append(nxt.n_constraints)
        K = nxt
        sets.append(K)
    steps = len(sets) - 1
    if reason is None:
        returned = f"X_{steps} = K_{steps}, computed exactly" + (
            ", every facet certified" if certify else "")
    elif nested:
        returned = (f"K_{steps}, an inner approximation of X_{int(N)} (the target is control "
                    f"invariant, so K_{steps} ⊆ X_{int(N)}); not X_{int(N)}")
    else:
        returned = f"K_{steps} of the recursion, not X_{int(N)} (no inclusion between them is known)"
    details = {"facets": facets, "seconds": seconds, "methods": methods, "steps_computed": steps,
               "horizon": int(N), "nested": nested, "returned": returned}
    if certify:
        details["certificates"] = certificates
    if reason:
        details["reason"] = reason
    return SetResult(K, name, steps, reason is None, tol, sets if keep_intermediates else None,
                     details)


def horizon_constraints(system: LinearSystem, target: Polytope, N: int):
    """``(G, E, w)`` with ``{u : G u <= w + E x0}`` the admissible input sequences from ``x0``.

    ``u = (u_0, …, u_{N-1})``; ``x_k = A^k x0 + Σ_{j<k} A^{k-1-j} B u_j``; constraints
    ``x_k ∈ X`` for ``k = 0..N-1``, ``u_k ∈ U``, ``x_N ∈ target`` (equalities as two rows).
    """
    n, m = system.n, system.m
    HX, hX = _rows(system.X)
    HU, hU = _rows(system.U)
    HT, hT = _rows(target)
    powers = [np.eye(n)]
    for _ in range(N):
        powers.append(system.A @ powers[-1])
    Gs, Es, ws = [], [], []
    for k in range(N + 1):
        H, h = (HT, hT) if k == N else (HX, hX)
        Sk = np.zeros((n, N * m))
        for j in range(k):
            Sk[:, j * m:(j + 1) * m] = powers[k - 1 - j] @ system.B
        Gs.append(H @ Sk)
        Es.append(-H @ powers[k])
        ws.append(h)
    for k in range(N):
        row = np.zeros((len(hU), N * m))
        row[:, k * m:(k + 1) * m] = HU
        Gs.append(row)
        Es.append(np.zeros((len(hU), n)))
        ws.append(hU)
    return np.vstack(Gs), np.vstack(Es), np.concatenate(ws)


def feasible_set_contains(system: LinearSystem, target: Polytope, N: int, x0,
                          tol: Tolerance | None = None):
    """Whether ``x0 ∈ X_N`` (exact, one LP), and a witness input sequence (``N x m``) or None.

    The witness is re-verified by simulating the nominal model against every constraint.
    """
    tol = resolve(tol)
    x0 = np.asarray(x0, float).ravel()
    G, E, w = horizon_constraints(system, target, N)
    if N == 0:
        return bool(target.contains(x0) and system.X.contains(x0)), np.zeros((0, system.m))
    res = lp.maximize(np.zeros(G.shape[1]), G, w + E @ x0, tol=tol)
    if res.status != lp.OPTIMAL:
        return False, None
    u = res.x.reshape(N, system.m)
    x = x0
    for k in range(N):
        if not (system.X.contains(x) and system.U.contains(u[k])):
            return False, None
        x = system.A @ x + system.B @ u[k]
    return bool(target.contains(x)), u


# ----------------------------------------------------------------------------- mRPI
def _zonotope_of(W: Polytope):
    """``W`` as a :class:`polyset.zonotope.Zonotope` if it is a box or a segment, else None."""
    from polyset.zonotope import Zonotope

    try:
        return Zonotope.from_polytope(W)
    except InvalidInputError:
        return None


def _rakovic_s_alpha(A_cl, W: Polytope, eps: float, max_s: int):
    """Smallest ``s`` with ``α(s) <= ε / (ε + M(s))`` (Raković et al. 2005, Algorithm 1), or None."""
    F, g = W.A, W.b
    Zw = _zonotope_of(W)
    if Zw is not None:
        W = Zw  # exact support without LPs
    n = W.dim
    I = np.eye(n)
    Ak = np.eye(n)
    sum_pos = np.zeros(n)
    sum_neg = np.zeros(n)
    for s in range(1, max_s + 1):
        sum_pos += W.support(I @ Ak)
        sum_neg += W.support(-I @ Ak)
        Ak = Ak @ A_cl  # A^s
        alpha = float(np.max(W.support(F @ Ak) / g))
        M = float(max(np.max(sum_pos), np.max(sum_neg)))
        if alpha <= eps / (eps + M):
            return s, alpha, M
    return None


def _check_mrpi_inputs(A_cl, W: Polytope, eps: float, tol):
    tol = resolve(tol if tol is not None else W.tol)
    A_cl = as_matrix(A_cl, "A_cl", rows=W.dim, cols=W.dim)
    rho = _spectral_radius(A_cl)
    if rho >= 1.0:
        raise UnstableClosedLoopError(f"A_cl has spectral radius {rho:.6g} >= 1: no mRPI set")
    if not (eps > 0):
        raise InvalidInputError(f"eps must be > 0, got {eps}")
    if not W.is_bounded or W.is_empty:
        raise UnboundedSetError("W must be bounded and non-empty")
    if len(W.Ae) or np.any(W.b <= tol.absolute):
        raise InvalidInputError("the mRPI approximation needs W with the origin in its interior")
    return A_cl, tol


def mrpi_zonotope(A_cl, W: Polytope, eps: float = 1e-2, *, max_s: int = 1000,
                  tol: Tolerance | None = None):
    """``(F(α, s), s, α)`` of Raković et al. (2005) with ``F(α, s)`` a :class:`polyset.zonotope.Zonotope`.

    ``W`` must be a box or a segment (:meth:`Zonotope.from_polytope`); then
    ``F_s = ⊕_{i<s} A^i W`` is a zonotope with ``s`` times ``W``'s generators and
    ``F(α, s) = (1 - α)^{-1} F_s`` exactly, with exact support function. Returns ``None``
    for ``F`` if no ``s <= max_s`` meets the condition.
    """
    from polyset.zonotope import Zonotope

    A_cl, tol = _check_mrpi_inputs(A_cl, W, eps, tol)
    Zw = _zonotope_of(W)
    if Zw is None:
        raise InvalidInputError("mrpi_zonotope needs W to be a box or a segment")
    found = _rakovic_s_alpha(A_cl, W, eps, max_s)
    if found is None:
        return None, max_s, float("nan")
    s, alpha, _ = found
    n = W.dim
    blocks, Ai, c = [], np.eye(n), np.zeros(n)
    for _ in range(s):
        blocks.append(Ai @ Zw.generators)
        c = c + Ai @ Zw.center
        Ai = Ai @ A_cl
    Fs = Zonotope(c, np.hstack(blocks), tol=tol)
    return Fs.scale(1.0 / (1.0 - alpha)), s, alpha


def template_directions(A_cl, n_facets: int) -> np.ndarray:
    """``± e_i' A_cl^k / ||e_i' A_cl^k||`` for ``k = 0, 1, …`` up to ``n_facets`` rows.

    Closed under ``d -> A_cl' d`` up to the last power, so the support of ``A_cl Ω`` in a
    template direction is (up to scaling) the support of ``Ω`` in the next one: the template
    polytope of an RPI set is then close to RPI itself.
    """
    A_cl = np.asarray(A_cl, float)
    n = len(A_cl)
    rows, Ak = [], np.eye(n)
    while len(rows) + 2 * n <= max(n_facets, 2 * n):
        for i in range(n):
            d = Ak[i]
            nrm = np.linalg.norm(d)
            if nrm > 0:
                rows += [d / nrm, -d / nrm]
        Ak = Ak @ A_cl
        if len(rows) >= n_facets:
            break
    return np.array(rows[:max(n_facets, 2 * n)])


# rpi_outer closes its iteration by a scaling once that scaling is at most 1 + this (the
# set then grows by at most 0.1 %), or at the last round whatever it is.
_CLOSING_SCALE = 1e-3


def rpi_outer(A_cl, W: Polytope, eps: float = 1e-2, *, max_facets: int = 200,
              directions=None, max_s: int = 1000, max_iter: int = 200,
              tol: Tolerance | None = None, name: str = "RPI_outer") -> SetResult:
    """A robust positively invariant polytope ``Ω ⊇ F∞`` with at most ``max_facets`` facets.

    1. ``F(α, s)`` of Raković et al. (2005) as a zonotope (:func:`mrpi_zonotope`, ``W`` a box
       or segment): RPI and ``F∞ ⊆ F(α, s) ⊆ F∞ ⊕ B_ε^∞``.
    2. ``Ω_0 = {x : D x <= h_F(D)}`` for template directions ``D`` (``directions`` or
       :func:`template_directions`; offsets the exact support values): the tightest polytope
       with those normals around ``F(α, s)``, so ``Ω_0 ⊇ F∞``.
    3. ``h <- max(h, h_Ω(A_cl' D) + h_W(D))`` (certified LPs) until
       ``h_Ω(A_cl' d_j) + h_W(d_j) <= h_j`` for every row: that is exactly
       ``A_cl Ω ⊕ W ⊆ Ω``, robust invariance, checked row by row.

    ``details``: ``s``, ``alpha``, ``eps``, ``template_gap = max_j (h_j - h_F(d_j))`` (how
    far the invariance iteration moved the facets beyond ``F(α, s)``; so
    ``h_Ω(d_j) <= h_F∞(d_j) + ε ||d_j||_1 + template_gap`` in every template direction),
    ``invariance_margin = min_j (h_j - h_Ω(A_cl' d_j) - h_W(d_j))`` (``>= -tol``: RPI).
    The iteration of step 3 converges only asymptotically, so each round also tries to close
    it by one scaling: ``h_Ω(A_cl' d)`` is homogeneous in ``h``, so with the residual
    ``r = (h_Ω(A_cl' D) + h_W(D) - h)^+ < h_W(D)``, ``λ = max_j h_W(d_j) / (h_W(d_j) - r_j)``
    makes ``λ h`` satisfy the invariance condition, which is then checked with its own LPs
    (``details["closing_scale"]`` is ``λ``, 1 if not needed).
    ``converged=False`` (with the last ``Ω``, an outer set whose invariance is not proven)
    if ``max_iter`` rounds do not close.
    """
    A_cl, tol = _check_mrpi_inputs(A_cl, W, eps, tol)
    F, s, alpha = mrpi_zonotope(A_cl, W, eps, max_s=max_s, tol=tol)
    if F is None:
        return SetResult(W, name, max_s, False, tol, None,
                         {"reason": f"no s <= {max_s} met the alpha condition"})
    D = template_directions(A_cl, max_facets) if directions is None else \
        as_matrix(directions, "directions", cols=W.dim)
    D = D / np.linalg.norm(D, axis=1, keepdims=True)
    h0 = F.support(D)
    h = h0.copy()
    Zw = _zonotope_of(W)
    hW = (Zw if Zw is not None else W).support(D)
    DA = D @ A_cl
    # Row j whose A_cl' d_j = c_j d_k is a template direction: h_Ω(A_cl' d_j) <= c_j h_k, since
    # d_k' x <= h_k is a row of Ω -- an upper bound that certifies as well as the LP. Only the
    # other rows (the last power block of the default template) need LPs.
    scale = np.linalg.norm(DA, axis=1)
    U = DA / np.where(scale > 0, scale, 1.0)[:, None]
    cos = U @ D.T
    succ = np.argmax(cos, axis=1)
    matched = (cos[np.arange(len(D)), succ] >= 1.0 - 1e-12) | (scale == 0)
    open_rows = np.flatnonzero(~matched)
    lps = 0
    margin = -np.inf
    def image_support(h):
        """``h_Ω(A_cl' d_j)`` for ``Ω = {D x <= h}``: a row of Ω or a certified LP each."""
        nonlocal lps
        vals = np.where(scale == 0, 0.0, scale * h[succ])
        if len(open_rows):
            v, _, count = support_points(D, h, DA[open_rows], tol, unit_rows=True)
            lps += count
            vals[open_rows] = v
        return vals

    scaled = 1.0
    for it in range(1, max_iter + 1):
        g = image_support(h) + hW
        if not np.all(g <= h + tol.bound(h)):
            # Close the iteration by one scaling: h_Ω(A' d) is homogeneous in h, so with the
            # residual r = (g - h)^+ < h_W, λ = max_j h_W,j / (h_W,j - r_j) >= 1 gives
            # λ s + h_W <= λ h (s = g - h_W); re-checked with its own LPs below.
            r = np.maximum(g - h, 0.0)
            lam = float(np.max(hW / np.maximum(hW - r, 1e-300))) * (1.0 + 1e-9)
            if np.all(r < 0.5 * hW) and (lam <= 1.0 + _CLOSING_SCALE or it == max_iter):
                g_lam = image_support(lam * h) + hW
                if np.all(g_lam <= lam * h + tol.bound(lam * h)):
                    h, g, scaled = lam * h, g_lam, lam
        margin = float(np.min(h - g))
        if np.all(g <= h + tol.bound(h)):
            Omega = Polytope(D, h, tol=tol)
            return SetResult(Omega, name, it, True, tol, None, {
                "s": s, "alpha": alpha, "eps": eps, "facets_template": len(D),
                "template_gap": float(np.max(h - h0)),
                "relative_template_gap": float(np.max((h - h0) / np.maximum(np.abs(h0), 1e-300))),
                "invariance_margin": margin,
                "lp_count": lps, "representation": "template", "closing_scale": scaled,
                "statement": "A_cl Ω ⊕ W ⊆ Ω (every row's support bounded by a certified LP "
                             "or by a row of Ω) and Ω ⊇ F(α, s) ⊇ F∞"})
        h = np.maximum(h, g)
    return SetResult(Polytope(D, h, tol=tol), name, max_iter, False, tol, None, {
        "s": s, "alpha": alpha, "eps": eps, "invariance_margin": margin, "lp_count": lps,
        "reason": f"the template invariance iteration did not close in {max_iter} rounds; the "
                  "set contains F∞ but its robust invariance is not proven"})


def mrpi_outer(A_cl, W: Polytope, eps: float = 1e-2, *, max_s: int = 1000,
               tol: Tolerance | None = None, name: str = "mRPI_outer",
               max_facets: int = 20_000, too_large: str = "template",
               template_facets: int = 200) -> SetResult:
    """ε-outer approximation of the minimal robust positively invariant set ``F∞``.

    Raković, Kerrigan, Kouramas & Mayne, "Invariant approximations of the minimal robust
    positively invariant set", IEEE TAC 50(3), 2005, Algorithm 1: find the smallest ``s`` with
    ``α(s) = max_i h_W(A^s' f_i) / g_i <= ε / (ε + M(s))`` for ``W = {f_i' w <= g_i}``, then
    ``F(α, s) = (1 - α)^{-1} ⊕_{i<s} A^i W`` is robust positively invariant and
    ``F∞ ⊆ F(α, s) ⊆ F∞ ⊕ B_ε^∞``.

    What is returned (``details["representation"]`` says which):

    * ``"zonotope facets"`` — ``W`` a box or segment and the exact H-form of the zonotope
      ``F(α, s)`` has at most ``max_facets`` facets (always in 2-D;
      :meth:`polyset.zonotope.Zonotope.to_polytope`): ``F(α, s)`` itself, exactly.
    * ``"Minkowski sum"`` — any other ``W``: ``F(α, s)`` by the general Minkowski sum, exactly.
    * ``"template"`` — ``W`` a box or segment whose ``F(α, s)`` has too many facets (a 4-D loop
      at ``ε = 1e-3`` has millions of candidates) and ``too_large="template"``: the RPI
      polytope of :func:`rpi_outer` with ``template_facets`` facets. It is robust positively
      invariant (checked row by row), contains ``F(α, s) ⊇ F∞``, and is **not** within
      ``ε`` of ``F∞``: in each template direction ``h_Ω(d) <= h_F∞(d) + ε ||d||_1 +
      template_gap`` (``details``). ``details["exact"]`` is ``False`` then.

    ``too_large="raise"`` raises :class:`polyset.errors.NumericalError` instead of the
    template (then use :func:`mrpi_zonotope`, the same set as a zonotope with exact support).
    ``details`` also holds ``s``, ``alpha``, ``M``, ``eps`` and ``statement``.
    """
    from polyset.zonotope import Zonotope

    if too_large not in ("template", "raise"):
        raise InvalidInputError(f"too_large must be 'template' or 'raise', got {too_large!r}")
    A_cl, tol = _check_mrpi_inputs(A_cl, W, eps, tol)
    found = _rakovic_s_alpha(A_cl, W, eps, max_s)
    if found is None:
        return SetResult(W, name, max_s, False, tol, None,
                         {"reason": f"no s <= {max_s} met the alpha condition"})
    s, alpha, M = found
    try:
        Zonotope.from_polytope(W)
        zonotopic = True
    except InvalidInputError:
        zonotopic = False
    exact = "F∞ ⊆ F(α, s) ⊆ F∞ ⊕ B_ε^∞ (Raković et al. 2005), F(α, s) robust positively invariant"
    if zonotopic:
        Z, _, _ = mrpi_zonotope(A_cl, W, eps, max_s=max_s, tol=tol)
        bound = Z.facet_count_bound()
        if bound > max_facets and too_large == "template":
            rpi = rpi_outer(A_cl, W, eps, max_facets=template_facets, max_s=max_s, tol=tol,
                            name=name)
            return SetResult(rpi.set, name, s, rpi.converged, tol, None, {
                **rpi.details, "s": s, "alpha": alpha, "M": M, "eps": eps, "exact": False,
                "representation": "template",
                "reason": f"the exact H-form of F(α, s) has up to {bound} facets > max_facets "
                          f"{max_facets}: returned an RPI template outer approximation with "
                          f"{rpi.set.n_constraints} facets, not F(α, s)",
                "statement": "A_cl Ω ⊕ W ⊆ Ω and Ω ⊇ F(α, s) ⊇ F∞; in each template "
                             "direction h_Ω(d) <= h_F∞(d) + ε ||d||_1 + template_gap"})
        S = Z.to_polytope(max_facets=max_facets)
        representation = "zonotope facets"
    else:
        Fs, Ai = W, np.eye(W.dim)
        for _ in range(1, s):
            Ai = Ai @ A_cl
            Fs = Fs + W.affine_map(Ai)
        S = Fs.scale(1.0 / (1.0 - alpha))
        representation = "Minkowski sum"
    return SetResult(S, name, s, True, tol, None, {"s": s, "alpha": alpha, "M": M, "eps": eps,
                                                  "representation": representation,
                                                  "exact": True, "statement": exact})


def max_robust_positive_invariant(A_cl, X: Polytope, W: Polytope, **kwargs) -> SetResult:
    """Maximal robust positive invariant set (see :func:`max_positive_invariant`)."""
    kwargs.setdefault("name", "O_inf_robust")
    return max_positive_invariant(A_cl, X, W, **kwargs)


def robust_controllable_set(system: LinearSystem, target: Polytope, N: int, **kwargs) -> SetResult:
    """N-step robust controllable set; ``system.W`` must be given."""
    if system.W is None:
        raise InvalidInputError("robust_controllable_set needs a system with a disturbance set W")
    kwargs.setdefault("name", "robust_feasible_set")
    return controllable_set(system, target, N, **kwargs)


def lqr_terminal_set(system: LinearSystem, K, **kwargs) -> SetResult:
    """O∞ of ``x+ = (A - B K) x`` inside ``X ∩ {x : -K x ∈ U}`` (robust with ``system.W``)."""
    K = as_matrix(K, "K", rows=system.m, cols=system.n)
    Xk = system.X & system.U.inverse_affine_map(-K)
    kwargs.setdefault("name", "terminal_set")
    return max_positive_invariant(system.A - system.B @ K, Xk, system.W, **kwargs)
