"""Rigorous bound on what a linear sampled-data model leaves out of a nonlinear plant.

Plant: ``ẋ = f(x, v)`` with the input ``v`` held constant over each sampling interval ``h``
(zero-order hold), so one step is the exact flow ``x⁺ = Φ_h(x, v)``. Model:
``x⁺ = A x + B v``. The *mismatch* of the model on the operating region ``R`` is

    w(x, v) = Φ_h(x, v) − A x − B v,     (x, v) ∈ R,

and :func:`bound_mismatch` returns a box ``W ⊇ {w(x, v) : (x, v) ∈ R}`` (rigorous), with the
extremes found by sampling beside it (a lower bound of how large ``W`` must be).

Method (validated Taylor step; Moore 1966, Lohner 1987; Nedialkov, Jackson & Corliss,
"Validated solutions of initial value problems for ordinary differential equations",
Appl. Math. Comput. 105, 1999):

1. **A priori enclosure.** A box ``E`` with ``X₀ + [0, h]·f(E, V) ⊆ E`` (found by iteration)
   contains every trajectory from the region over ``[0, h]`` (Picard–Lindelöf).
2. **Taylor polynomial with Lagrange remainder**, component by component::

       Φ_h(x, v) = Σ_{k=0}^{p} h^k/k! f^[k](x, v) + h^{p+1}/(p+1)! f^[p+1](ξ, v),  ξ ∈ E,

   with the Lie derivatives ``f^[0] = x``, ``f^[k+1] = (∂f^[k]/∂x) f`` built symbolically in
   CasADi. The polynomial part minus ``A x + B v`` is bounded over ``R`` by
   :func:`mpcverify.bounds.enclose_range` (branch-and-bound on the mean-value form); the
   remainder by interval evaluation over ``E``; the rounding of the coefficients
   ``h^k/k!`` (compared exactly, in rationals) is added.
3. **Invariant coordinates.** A set ``S`` of coordinates along which ``f`` is affine with a
   constant Jacobian ``J_S`` whose columns stay in ``span(e_S)``, and with
   ``A[:, S] = e^{J_S h}`` exactly (``J_SS`` nilpotent, the series checked in rational
   arithmetic), leaves ``w`` unchanged: ``Φ_h(x + z_S) = Φ_h(x) + e^{J h} z_S``. Those
   coordinates are found and checked automatically, fixed to 0 and may be unbounded in ``R``
   (positions and velocities of a vehicle, its heading). Every other coordinate needs finite
   bounds.

The result bounds the *exact* flow; a simulator that integrates the flow numerically adds its
own integration error (stated by the simulator, not covered here).
"""

from __future__ import annotations

import math
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from fractions import Fraction

import casadi as ca
import numpy as np

from polyset import Polytope

from .bounds import (
    BoxError,
    IntervalFunction,
    RangeBound,
    _down,
    _mul,
    _up,
    enclose_range,
    interval_eval,
)
from .errors import DimensionError, MpcVerifyError

__all__ = ["MismatchBound", "OperatingRegion", "bound_mismatch", "invariant_coordinates"]


class EnclosureError(MpcVerifyError):
    """No a priori enclosure of the flow was found (the step is too long for the region)."""


@dataclass(frozen=True)
class OperatingRegion:
    """A box over the plant's state and input, ``lower <= (x, v) <= upper`` (``±inf`` allowed
    only on invariant coordinates), with the names and units of its coordinates."""

    lower: np.ndarray
    upper: np.ndarray
    names: tuple[str, ...]
    units: tuple[str, ...]

    def __post_init__(self):
        lo = np.asarray(self.lower, float)
        hi = np.asarray(self.upper, float)
        if lo.shape != hi.shape or lo.ndim != 1 or len(self.names) != lo.size or len(self.units) != lo.size:
            raise DimensionError("region bounds, names and units must have one entry per coordinate")
        if np.any(np.isnan(lo)) or np.any(np.isnan(hi)) or np.any(lo > hi):
            raise BoxError("region bounds must satisfy lower <= upper (no NaN)")
        object.__setattr__(self, "lower", lo)
        object.__setattr__(self, "upper", hi)

    def contains(self, z, tol: float = 0.0) -> bool:
        z = np.asarray(z, float)
        return bool(np.all(z >= self.lower - tol) and np.all(z <= self.upper + tol))

    def describe(self) -> list[str]:
        return [f"{n} ∈ [{a:.6g}, {b:.6g}] {u}" for n, a, b, u in
                zip(self.names, self.lower, self.upper, self.units)]


@dataclass(frozen=True)
class MismatchBound(RangeBound):
    """A :class:`~mpcverify.bounds.RangeBound` of the mismatch ``w(x, v)`` over the region:
    ``lower <= w <= upper`` (rigorous, per state) and the sampled extremes (attained at
    ``argmin``/``argmax``, points ``(x, v)`` a user can replay). ``remainder``: half-width of
    the Taylor remainder included; ``invariant``: coordinates ``w`` was shown not to depend
    on; ``order``, ``h``: the Taylor step's order and length (s); ``region``: where it holds."""

    remainder: np.ndarray
    invariant: tuple[int, ...]
    order: int
    h: float
    region: OperatingRegion

    def box(self, rows: Sequence[int]) -> Polytope:
        """``W`` restricted to the states ``rows`` as a box :class:`Polytope`."""
        rows = list(rows)
        return Polytope.from_box(self.lower[rows], self.upper[rows])



def _fraction_matrix(M) -> list[list[Fraction]]:
    return [[Fraction(float(a)) for a in row] for row in np.atleast_2d(M)]


def _exact_expm_nilpotent(J: np.ndarray, h: float) -> list[list[Fraction]] | None:
    """``e^{J h}`` in rationals when ``J`` is nilpotent (``None`` otherwise)."""
    n = J.shape[0]
    Jf = _fraction_matrix(J) if n else []
    hf = Fraction(h)
    E = [[Fraction(int(i == j)) for j in range(n)] for i in range(n)]
    P = [row[:] for row in E]
    for k in range(1, n + 1):
        P = [[sum(P[i][t] * Jf[t][j] for t in range(n)) for j in range(n)] for i in range(n)]
        if all(v == 0 for row in P for v in row):
            return E
        c = hf**k / math.factorial(k)
        E = [[E[i][j] + c * P[i][j] for j in range(n)] for i in range(n)]
    return None if n else E


def invariant_coordinates(field: ca.Function, n_x: int, A: np.ndarray, h: float) -> tuple[int, ...]:
    """The largest set ``S`` of state coordinates along which the mismatch is invariant.

    Conditions, all checked exactly: ``∂f/∂x_S`` does not depend on ``(x, v)`` (``f`` affine
    along ``S``); its rows outside ``S`` vanish; ``∂f_S/∂x_S`` is nilpotent and
    ``A[:, S]`` equals ``e^{J_SS h}`` (embedded in rows ``S``) in rational arithmetic.
    Candidates failing a condition are removed until the rest satisfy all of them.
    """
    z = ca.SX.sym("z", field.nnz_in(0))
    fz = field(z)
    J = ca.jacobian(fz, z[:n_x])
    S = [j for j in range(n_x) if not ca.depends_on(J[:, j], z)]
    Jn = np.array(ca.DM(ca.substitute(J, z, ca.DM.zeros(z.shape))), dtype=float) if S else None
    while S:
        outside = [i for i in range(n_x) if i not in S]
        bad = [j for j in S if np.any(Jn[outside, j] != 0.0)]
        if bad:
            S = [j for j in S if j not in bad]
            continue
        E = _exact_expm_nilpotent(Jn[np.ix_(S, S)], h)
        if E is None:
            return ()
        Af = _fraction_matrix(A[:, S])
        wrong = []
        for c, j in enumerate(S):
            for i in range(n_x):
                expect = E[S.index(i)][c] if i in S else Fraction(0)
                if Af[i][c] != expect:
                    wrong.append(j)
                    break
        if not wrong:
            return tuple(S)
        S = [j for j in S if j not in wrong]
    return ()


def _lie_derivatives(field: ca.Function, n_x: int, order: int):
    """``[f^[1], …, f^[order+1]]`` as SX expressions in ``z = (x, v)``."""
    z = ca.SX.sym("z", field.nnz_in(0))
    f = field(z)
    F = ca.vertcat(f, ca.SX.zeros(z.numel() - n_x))
    ders = [f]
    for _ in range(order):
        ders.append(ca.jtimes(ders[-1], z, F))
    return z, ders


def _a_priori_enclosure(f_iv: IntervalFunction, lo, hi, n_x: int, h: float, max_iter: int = 50):
    """A box ``E`` (over z) with ``x0 + [0, h]·f(E) ⊆ E`` for every ``x0`` in ``[lo, hi]``."""
    Elo, Ehi = lo.copy(), hi.copy()
    for _ in range(max_iter):
        flo, fhi = interval_eval(f_iv, Elo, Ehi, form="natural")
        nlo = lo.copy()
        nhi = hi.copy()
        nlo[:n_x] = _down(lo[:n_x] + np.minimum(0.0, _down(h * flo)))
        nhi[:n_x] = _up(hi[:n_x] + np.maximum(0.0, _up(h * fhi)))
        if np.all(nlo >= Elo) and np.all(nhi <= Ehi):
            return Elo, Ehi
        grow = 0.1 * (nhi - nlo) + 1e-12
        Elo = np.minimum(Elo, nlo - grow * (nlo < Elo))
        Ehi = np.maximum(Ehi, nhi + grow * (nhi > Ehi))
    raise EnclosureError(f"no a priori enclosure of the flow over h = {h} after {max_iter} "
                         "iterations: shorten the step or shrink the region")


def _restricted(expr: ca.SX, z: ca.SX, candidates: list[int]) -> tuple[IntervalFunction, list[int]]:
    """``expr`` as a function of the coordinates among ``candidates`` it depends on (the
    others fixed at 0), and their indices."""
    used = [i for i in candidates if ca.depends_on(expr, z[i])]
    zu = ca.SX.sym("zu", len(used))
    full = ca.vertcat(*[zu[used.index(i)] if i in used else ca.SX(0) for i in range(z.numel())])
    fun = ca.Function("restricted", [zu], [ca.substitute(expr, z, full)])
    return IntervalFunction(fun), used


def bound_mismatch(field: ca.Function, A, B, region: OperatingRegion, h: float, *,
                   order: int = 4, rtol: float = 0.05, max_boxes: int = 3000,
                   plant_step: Callable[[np.ndarray], np.ndarray] | None = None,
                   samples: int = 400, remainder_boxes: int = 400,
                   seed: int = 0) -> MismatchBound:
    """Rigorous box bound of ``w = Φ_h(x, v) − A x − B v`` over ``region`` (module docstring).

    Parameters
    ----------
    field : casadi.Function ``z = (x, v) ↦ ẋ`` (one input of size ``n + m``, output ``n``),
        smooth on the region (the rigorous engine refuses non-smooth operations in the
        mean-value form; saturations must be inactive on ``R`` and left out of ``field``).
    A, B : the linear model, ``n × n`` and ``n × m``, in the units of ``field``.
    region : :class:`OperatingRegion` over ``(x, v)``.
    h : sampling time (s), the hold interval of ``v``.
    order : Taylor order ``p`` (the remainder is ``O(h^{p+1})``).
    plant_step : optional ``(x, v) ↦ x⁺`` of the simulator; if given, the sampled extremes
        are those of ``plant_step(z) − A x − B v`` at ``samples`` random points of the region
        and at the polynomial's extremal points (so a reader sees the bound against the plant
        as simulated); otherwise those of the Taylor polynomial.

    Raises
    ------
    DimensionError, BoxError (a coordinate that matters has an infinite bound),
    EnclosureError, and the errors of :mod:`mpcverify.bounds`.
    """
    A = np.atleast_2d(np.asarray(A, float))
    B = np.atleast_2d(np.asarray(B, float))
    n = A.shape[0]
    nz = field.nnz_in(0)
    m = nz - n
    if A.shape != (n, n) or B.shape != (n, m) or field.nnz_out(0) != n or region.lower.size != nz:
        raise DimensionError(f"field z ∈ R^{nz} -> R^{field.nnz_out(0)}, A {A.shape}, B {B.shape}, "
                             f"region of {region.lower.size} coordinates do not fit together")
    if order < 1:
        raise ValueError("order must be >= 1")
    S = invariant_coordinates(field, n, A, h)
    lo, hi = region.lower.copy(), region.upper.copy()
    lo[list(S)] = 0.0
    hi[list(S)] = 0.0
    unbounded = [region.names[i] for i in range(nz) if not (np.isfinite(lo[i]) and np.isfinite(hi[i]))]
    if unbounded:
        raise BoxError(f"the mismatch depends on {unbounded}: give them finite bounds in the region")
    z, ders = _lie_derivatives(field, n, order)
    hf = Fraction(h)
    poly = z[:n]
    coef_err = []
    for k, d in enumerate(ders[:order], start=1):
        c = h**k / math.factorial(k)
        poly = poly + c * d
        coef_err.append(float(abs(Fraction(c) - hf**k / math.factorial(k))))
    w_poly = poly - ca.mtimes(ca.DM(A), z[:n]) - ca.mtimes(ca.DM(B), z[n:])
    free = [i for i in range(nz) if i not in S]
    w_fun, used = _restricted(w_poly, z, free)
    rng = enclose_range(w_fun, lo[used], hi[used], rtol=rtol, max_boxes=max_boxes, seed=seed,
                        form="taylor2")
    # remainder over the a priori enclosure (only the coordinates it depends on)
    f_iv = IntervalFunction(ca.Function("field", [z], [ders[0]]))
    Elo, Ehi = _a_priori_enclosure(f_iv, lo, hi, n, h)
    r_fun, r_used = _restricted(ders[order], z, list(range(nz)))
    rem = enclose_range(r_fun, Elo[r_used], Ehi[r_used], rtol=0.1, max_boxes=remainder_boxes,
                        seed=seed)
    c_exact = float(hf ** (order + 1) / math.factorial(order + 1))
    c_lo, c_hi = np.full(n, _down(np.float64(c_exact))), np.full(n, _up(np.float64(c_exact)))
    rem_lo, rem_hi = _mul(c_lo, c_hi, rem.lower, rem.upper)
    slack = np.zeros(n)
    for k, err in enumerate(coef_err, start=1):
        if err:
            dlo, dhi = interval_eval(ca.Function("lie", [z], [ders[k - 1]]), lo, hi, form="natural")
            slack = slack + _up(2 * err * np.maximum(np.abs(dlo), np.abs(dhi)))
    lower = _down(_down(rng.lower + rem_lo) - slack)
    upper = _up(_up(rng.upper + rem_hi) + slack)
    s_lo, s_hi = rng.sampled_lower, rng.sampled_upper
    a_lo, a_hi = np.tile(lo, (n, 1)), np.tile(lo, (n, 1))
    a_lo[:, used], a_hi[:, used] = rng.argmin, rng.argmax
    if plant_step is not None:
        r = np.random.default_rng(seed + 1)
        Z = lo + r.random((samples, nz)) * (hi - lo)
        Z[:, list(S)] = 0.0
        Z = np.vstack([Z, a_lo, a_hi])
        W = np.array([np.asarray(plant_step(zz), float) - A @ zz[:n] - B @ zz[n:] for zz in Z])
        s_lo, s_hi = W.min(axis=0), W.max(axis=0)
        a_lo, a_hi = Z[np.argmin(W, axis=0)], Z[np.argmax(W, axis=0)]
    return MismatchBound(lower, upper, s_lo, s_hi, a_lo, a_hi, rng.boxes, rng.converged,
                         rng.reason, remainder=np.maximum(np.abs(rem_lo), np.abs(rem_hi)),
                         invariant=S, order=order, h=h, region=region)
