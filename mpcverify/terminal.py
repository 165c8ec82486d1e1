"""Terminal-ingredient certificates: the standing assumptions of MPC stability, checked.

For terminal set ``Xf``, terminal cost ``Vf(x) = x' P x``, local law ``u = -K x`` and stage
cost ``l(x, u) = x'Qx + u'Ru`` (Rawlings, Mayne & Diehl, *Model Predictive Control: Theory,
Computation, and Design*, 2nd ed., 2017, Assumptions 2.2, 2.3, 2.14; Mayne, Rawlings, Rao &
Scokaert, Automatica 36, 2000), :func:`check_terminal_ingredients` returns one
:class:`CheckResult` per condition:

``stage_cost.Q_psd``        ``Q ⪰ 0``: margin ``λ_min(Q)``
``stage_cost.R_pd``         ``R ≻ 0``: margin ``λ_min(R)``
``stage_cost.Q_pd``         ``Q ≻ 0`` (what "positive definite stage cost" means); when it fails
                            stability rests on the next check (the detectability form of the
                            theorem, RMD 2017 Sec. 2.7; Grimm et al., IEEE TAC 2005)
``stage_cost.detectable``   ``(A, Q^½)`` detectable
``terminal.set_in_X``       ``Xf ⊆ X``: margin ``min_i (b_i - h_Xf(a_i))``
``terminal.origin_interior``  ``0 ∈ int Xf`` (or the target): margin = distance to the boundary
``terminal.input_admissible`` ``-K Xf ⊆ U``: margin ``min_j (d_j - max_{x∈Xf} -g_j'K x)``
``terminal.invariance``     ``(A - BK) Xf (⊕ W) ⊆ Xf``
``tracking.reference_range`` (:func:`check_reference_range`) every reference of a range has
                            an admissible target (x_s + Xf ⊆ X, u_s - K Xf ⊆ U)
``terminal.lyapunov_decrease`` ``Vf(A_K x) - Vf(x) <= -l(x, -Kx)`` on ``Xf``: with
                            ``M = A_K'PA_K - P + Q + K'RK`` the condition is ``x'Mx <= 0`` on
                            ``Xf``; margin ``-max_{x∈Xf} x'Mx`` found exactly by enumerating the
                            faces of ``Xf`` (the maximum of a quadratic over a polytope is attained
                            at a KKT point of some face); global test ``λ_max(M) <= 0`` reported too.

Every failure carries a counterexample that is re-evaluated directly before it is reported.
For tracking and offset-free use pass ``target=(x_s, u_s)``: the checks then concern the
shifted set ``x_s + Xf`` and law ``u = u_s - K (x - x_s)``, and ``target.steady_state``
checks ``x_s = A x_s + B u_s`` (without it the shift is meaningless).
"""

from __future__ import annotations

import numpy as np

from polyset import Polytope, Tolerance, lp
from polyset.errors import InvalidInputError
from polyset.polytope import as_matrix
from polyset.tolerance import resolve

from .lqr import undetectable_unstable_modes
from .results import CheckResult, make_check
from .system import LinearSystem


# ----------------------------------------------------------------------------- helpers
def _faces(S: Polytope, tol: Tolerance):
    """Every non-empty face of a bounded ``S`` as a tuple of vertex indices (incl. ``S``)."""
    V = S.vertices
    A, b = S.A, S.b
    inc = np.abs(V @ A.T - b) <= tol.bound(b)  # vertex x facet incidence
    facets = {frozenset(np.flatnonzero(inc[:, j]).tolist()) for j in range(len(b))}
    faces = set(facets)
    frontier = set(facets)
    while frontier:
        new = set()
        for F in frontier:
            for G in facets:
                H = F & G
                if H and H not in faces:
                    new.add(H)
        faces |= new
        frontier = new
    faces.add(frozenset(range(len(V))))
    return V, [tuple(sorted(F)) for F in faces]


def max_quadratic_on_polytope(M, S: Polytope, tol: Tolerance | None = None):
    """``max_{x∈S} x'Mx`` exactly for bounded ``S`` (any symmetric ``M``), and a maximizer.

    Enumerates the faces of ``S``: on a face ``F`` with affine hull ``v0 + span(N)`` a maximizer
    in the relative interior is a stationary point of ``z -> (v0 + Nz)'M(v0 + Nz)`` with
    ``N'MN ⪯ 0``; vertices are the 0-dimensional faces. The global maximum is the best
    candidate that lies in ``S``.
    """
    tol = resolve(tol)
    M = (M + M.T) / 2
    V, faces = _faces(S, tol)
    vals = np.einsum("ij,jk,ik->i", V, M, V)
    best = int(np.argmax(vals))
    best_val, best_x = float(vals[best]), V[best]
    for F in faces:
        if len(F) < 2:
            continue
        P = V[list(F)]
        v0 = P[0]
        D = P[1:] - v0
        u, s, vt = np.linalg.svd(D, full_matrices=False)
        rank = int(np.sum(s > 1e-9 * max(1.0, s[0])))
        if rank == 0:
            continue
        N = vt[:rank].T
        Hf = N.T @ M @ N
        if np.max(np.linalg.eigvalsh(Hf)) > 1e-12 * max(1.0, np.max(np.abs(Hf))):
            continue  # not concave on the face: its maximum lies on a lower face
        g = N.T @ M @ v0
        z, *_ = np.linalg.lstsq(Hf, -g, rcond=None)
        if np.linalg.norm(Hf @ z + g) > 1e-9 * max(1.0, np.linalg.norm(g)):
            continue  # no stationary point: maximum on the relative boundary
        x = v0 + N @ z
        if S.contains(x):
            val = float(x @ M @ x)
            if val > best_val:
                best_val, best_x = val, x
    return best_val, best_x


# ----------------------------------------------------------------------------- the certificate
def check_terminal_ingredients(
    system: LinearSystem,
    Q,
    R,
    K,
    P,
    Xf: Polytope,
    *,
    target: tuple | None = None,
    tol: Tolerance | None = None,
    name: str | None = None,
) -> list[CheckResult]:
    """Check every standing assumption (see module docstring); one record per condition."""
    tol = resolve(tol if tol is not None else Xf.tol)
    sub = name or system.name
    n, m = system.n, system.m
    Q = as_matrix(np.atleast_2d(Q), "Q", rows=n, cols=n)
    R = as_matrix(np.atleast_2d(R), "R", rows=m, cols=m)
    K = as_matrix(np.atleast_2d(K), "K", rows=m, cols=n)
    P = as_matrix(np.atleast_2d(P), "P", rows=n, cols=n)
    A, B = system.A, system.B
    AK = A - B @ K
    eps = float(tol.absolute)
    out: list[CheckResult] = []

    # 1. stage cost
    wq, Vq = np.linalg.eigh((Q + Q.T) / 2)
    out.append(make_check("stage_cost.Q_psd", sub, wq[0], eps,
                          statement="Q is positive semidefinite",
                          counterexample={"x": Vq[:, 0]}, eigenvalues=wq))
    wr, Vr = np.linalg.eigh((R + R.T) / 2)
    r_margin = wr[0] - eps  # strict: must exceed the tolerance
    out.append(make_check("stage_cost.R_pd", sub, r_margin, 0.0,
                          statement="R is positive definite (smallest eigenvalue > tolerance)",
                          counterexample={"u": Vr[:, 0]}, eigenvalues=wr))
    undetect = undetectable_unstable_modes(A, Q)
    out.append(make_check(
        "stage_cost.Q_pd", sub, wq[0] - eps, 0.0,
        statement="Q ≻ 0: l(x, u) >= c |x|^2 (positive definite in x)",
        counterexample={"x": Vq[:, 0], "stage_cost_at_u0": float(Vq[:, 0] @ Q @ Vq[:, 0])},
        note=("if this fails, stability rests on detectability of (A, Q^1/2) "
              "(Rawlings-Mayne-Diehl 2017, Sec. 2.7 / Grimm et al., IEEE TAC 2005)")))
    out.append(make_check(
        "stage_cost.detectable", sub, 0.0 if not undetect else -1.0, 0.0,
        statement="(A, Q^1/2) is detectable (needed when Q is only PSD)",
        counterexample={"unstable_unobservable_modes_abs": [abs(z) for z in undetect]}
        if undetect else None, undetectable_modes=[str(z) for z in undetect]))

    xs = np.zeros(n) if target is None else np.asarray(target[0], float)
    us = np.zeros(m) if target is None else np.asarray(target[1], float)
    if target is not None:
        resid = A @ xs + B @ us - xs
        r_norm = float(np.linalg.norm(resid))
        out.append(make_check("target.steady_state", sub, -r_norm, float(tol.bound(np.max(np.abs(xs)))),
                              statement="x_s = A x_s + B u_s (the target is an equilibrium)",
                              counterexample={"x_s": xs, "u_s": us, "residual": resid}))
    Xs = Xf.translate(xs)

    # 2. Xf (+ x_s) inside X, and the target in its interior
    HX, hX = system.X.inequalities()
    mX, x_bad, st = Xs.row_margin(HX, hX)
    confirmed = x_bad is not None and not system.X.contains(x_bad)
    out.append(make_check("terminal.set_in_X", sub, mX, float(tol.bound(np.max(np.abs(hX), initial=1))),
                          statement="Xf ⊆ X" if target is None else "x_s + Xf ⊆ X",
                          counterexample={"x": x_bad} if x_bad is not None else None,
                          confirmed=confirmed, lp_status=st))
    HF, hF = Xf.inequalities()
    dist = float(np.min(hF)) if len(hF) else np.inf
    out.append(make_check("terminal.origin_interior", sub, dist - eps, 0.0,
                          statement="the origin (target) lies in the interior of Xf",
                          counterexample={"x": xs}))

    # 3. input admissibility of the local law
    HU, hU = system.U.inequalities()
    D = -(HU @ K)
    rhs = hU - HU @ us
    mU, xu, st = Xf.row_margin(D, rhs)
    confirmed = xu is not None and not system.U.contains(us - K @ xu)
    out.append(make_check(
        "terminal.input_admissible", sub, mU, float(tol.bound(np.max(np.abs(hU), initial=1))),
        statement="-K Xf ⊆ U" if target is None else "u_s - K Xf ⊆ U",
        counterexample=({"x": xu + xs, "u": us - K @ xu} if xu is not None else None),
        confirmed=confirmed, lp_status=st))

    # 4. invariance
    shrink = system.W.support(HF) if system.W is not None else np.zeros(len(hF))
    mI, xi, st = Xf.row_margin(HF @ AK, hF - shrink)
    if xi is not None:
        x_next = AK @ xi
        confirmed = not Xf.contains(x_next) if system.W is None else True
    else:
        x_next, confirmed = None, None
    out.append(make_check(
        "terminal.invariance", sub, mI, float(tol.bound(np.max(np.abs(hF), initial=1))),
        statement="(A - BK) Xf ⊆ Xf" + (" ⊖ W" if system.W is not None else ""),
        counterexample=({"x": xi + xs, "x_next": x_next + xs} if xi is not None else None),
        confirmed=confirmed, lp_status=st))

    # 5. Lyapunov decrease
    Mdec = AK.T @ P @ AK - P + Q + K.T @ R @ K
    Mdec = (Mdec + Mdec.T) / 2
    lam_max = float(np.max(np.linalg.eigvalsh(Mdec)))
    scale = float(max(1.0, np.max(np.abs(P)), np.max(np.abs(Q))))
    ltol = float(tol.bound(scale))
    if lam_max <= ltol:
        out.append(make_check("terminal.lyapunov_decrease", sub, -lam_max, ltol,
                              statement="Vf(A_K x) - Vf(x) <= -l(x, -Kx) for all x (global LMI)",
                              method="global matrix inequality", lambda_max=lam_max))
    elif Xf.is_bounded:
        val, xw = max_quadratic_on_polytope(Mdec, Xf, tol)
        lhs = float(xw @ (AK.T @ P @ AK - P) @ xw)
        stage = float(xw @ Q @ xw + (K @ xw) @ R @ (K @ xw))
        confirmed = lhs + stage > ltol
        out.append(make_check(
            "terminal.lyapunov_decrease", sub, -val, ltol,
            statement="Vf(A_K x) - Vf(x) <= -l(x, -Kx) for all x in Xf",
            method="exact maximum over the faces of Xf", lambda_max=lam_max,
            counterexample={"x": xw + xs, "Vf_decrease": lhs, "stage_cost": stage},
            confirmed=confirmed))
    else:
        out.append(CheckResult("terminal.lyapunov_decrease", sub, "inconclusive", -lam_max, ltol,
                               None, {"reason": "the global test fails and Xf is unbounded"}))
    return out


def admissible_target_set(system: LinearSystem, K, Xf: Polytope) -> Polytope:
    """Targets ``(x_s, u_s)`` for which the shifted ingredients stay admissible:

    ``{(x_s, u_s) : x_s = A x_s + B u_s, x_s + Xf ⊆ X, u_s - K Xf ⊆ U}``
    ``= {(x_s, u_s) : (A - I) x_s + B u_s = 0, x_s ∈ X ⊖ Xf, u_s ∈ U ⊖ (-K Xf)}``
    as a polytope in ``R^{n+m}``.
    """
    K = as_matrix(np.atleast_2d(K), "K", rows=system.m, cols=system.n)
    n = system.n
    Xs = system.X - Xf
    Us = system.U - Xf.affine_map(-K)
    SX = Xs.cartesian_product(Us)
    A1, b1, E1, e1 = SX._raw_h()
    Eq = np.hstack([system.A - np.eye(n), system.B])
    return Polytope(A1, b1, np.vstack([E1, Eq]), np.r_[e1, np.zeros(n)], tol=Xf.tol)


def check_reference_range(system: LinearSystem, K, Xf: Polytope, C, lo: float, hi: float, *,
                          name: str = "") -> CheckResult:
    """``tracking.reference_range``: every output reference ``r ∈ [lo, hi]`` of the scalar
    output ``y = C x`` has an admissible target, i.e. some ``(x_s, u_s)`` in
    :func:`admissible_target_set` with ``C x_s = r``.

    The targets form a convex polytope ``T``, so the references they reach form the interval
    ``[min_T C x_s, max_T C x_s]`` (two LPs). Margin ``min(y_max - hi, lo - y_min)``; on failure
    the counterexample is the end of ``[lo, hi]`` outside that interval, with the interval.
    When no target is admissible at all (the unshifted ingredients already fail), the verdict
    is fail with margin ``-(hi - lo + 1)``, i.e. beyond the whole range (there is no interval
    to measure against). On success, ``details["targets"]`` holds the two extreme targets, which the shifted
    certificate of :func:`check_terminal_ingredients` covers for every target in between
    (invariance and decrease do not depend on the shift of a linear system).
    """
    C = np.atleast_2d(np.asarray(C, float))
    if C.shape != (1, system.n):
        raise InvalidInputError(f"C must be one output row of length {system.n}, got shape {C.shape}")
    if not (np.isfinite(lo) and np.isfinite(hi) and lo <= hi):
        raise InvalidInputError(f"reference range must be finite with lo <= hi, got [{lo}, {hi}]")
    T = admissible_target_set(system, K, Xf)
    tol = Xf.tol
    sub = name or system.name
    statement = (f"every reference in [{lo:.6g}, {hi:.6g}] has a target (x_s, u_s) with "
                 "x_s + Xf ⊆ X and u_s - K Xf ⊆ U")
    eps = float(tol.bound(max(abs(lo), abs(hi), 1.0)))
    if T.is_empty:  # margin: the whole range is missed
        return make_check("tracking.reference_range", sub, -(hi - lo + 1.0), eps,
                          statement=statement, admissible_range=None,
                          counterexample={"reference": lo, "admissible_range": None,
                                          "why": "no target at all is admissible for this Xf, K"})
    A, b, Ae, be = T._raw_h()
    c = np.concatenate([C.ravel(), np.zeros(system.m)])
    top = lp.maximize(c, A, b, Ae, be, tol)
    bottom = lp.maximize(-c, A, b, Ae, be, tol)
    if lp.INFEASIBLE in (top.status, bottom.status):  # T was non-empty: solvers disagree
        return make_check("tracking.reference_range", sub, np.nan, eps, statement=statement,
                          confirmed=False,
                          reason=f"range LPs disagree with the emptiness test ({top.status}, "
                                 f"{bottom.status})")
    y_max, y_min = top.value, -bottom.value  # +-inf where the output is unbounded over T
    margin = min(y_max - hi, lo - y_min)
    worst = hi if y_max - hi <= lo - y_min else lo
    confirmed = True
    if margin < -eps:  # re-check the counterexample: no admissible target reaches it
        pinned = lp.maximize(np.zeros(len(c)), A, b, np.vstack([Ae, c]), np.append(be, worst), tol)
        confirmed = pinned.status == lp.INFEASIBLE
    return make_check("tracking.reference_range", sub, margin, eps, statement=statement,
                      counterexample={"reference": worst, "admissible_range": [y_min, y_max]},
                      confirmed=confirmed, admissible_range=[y_min, y_max],
                      targets=[None if r.x is None else r.x.tolist() for r in (bottom, top)])
