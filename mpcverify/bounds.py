"""Rigorous range bounds of CasADi expressions: interval arithmetic and branch-and-bound.

An *enclosure* of ``f`` over the box ``B = [l, u] ⊂ Rⁿ`` is a box ``[lo, hi]`` with
``lo <= f(x) <= hi`` for every ``x ∈ B`` (entry by entry). This module computes enclosures of
the function a :class:`casadi.Function` evaluates, by walking its SX algorithm instruction by
instruction (``n_instructions``, ``instruction_id``, ``instruction_input``,
``instruction_output``, ``instruction_constant``; MX functions are ``expand()``-ed first) and
replacing every floating-point operation by its interval extension (Moore, Kearfott & Cloud,
*Introduction to Interval Analysis*, SIAM 2009, ch. 5–6).

Rigour
------
* **Outward rounding.** Every computed endpoint is moved outward with ``numpy.nextafter``:
  by one ulp for the IEEE-754 correctly rounded operations (``+ − × ÷ √``) and by
  :data:`LIBM_ULPS` ulps for the library functions (``exp log sin cos tan pow …``), whose
  accuracy the C library documents as within a few ulp (glibc: ≤ 2 ulp for these on x86-64).
  Results that are mathematically sign-definite (``x²``, ``|x|``, ``exp``, ``cosh``, ``√``) are
  clipped to their range after rounding.
* **Periodic functions** use their critical points: ``sin``/``cos`` over an interval reach ±1
  exactly when a point ``π/2 + kπ`` lies inside (tested with a margin, so a critical point is
  never missed); ``tan`` over an interval that may contain a pole is the whole real line.
* **Division** by an interval that contains 0 gives the whole real line ``[−∞, ∞]`` (the
  enclosure of the values where the quotient is defined); a denominator that is exactly
  ``[0, 0]`` raises :class:`IntervalDomainError`.
* **Domains.** ``√``, ``log``, ``asin``, ``acos``, ``acosh``, ``atanh``, ``log1p`` and
  non-integer powers of a base that may be negative raise :class:`IntervalDomainError` when
  the box leaves the domain (CasADi would return NaN there; a NaN is never enclosed).
* **Unsupported operations** (``fmod``, ``atan2`` with an abscissa that may be <= 0, calls,
  …) raise :class:`UnsupportedOperationError` naming the operation. There is no fallback
  that could return a non-rigorous answer.

Forms
-----
Naive ("natural") interval evaluation overestimates: every occurrence of a variable is
treated as independent (the *dependency problem*), and on deep expressions such as an RK4
step the overestimate grows with the depth. The **mean-value form** (Moore et al., §6.4)

    f(B) ⊆ f(c) + J(B) · (B − c),    c = midpoint of B,

with ``J(B)`` an interval enclosure of the Jacobian over ``B`` (CasADi's symbolic Jacobian,
evaluated by the same interval arithmetic), has an overestimate of order ``width²`` instead of
``width``. ``form="best"`` (the default) intersects both, which is still an enclosure. The
mean-value form is used only when the expression is smooth (no ``fabs``, ``fmin``, ``fmax``,
comparisons, ``if_else``, ``sign``, ``floor``/``ceil``): for those only the natural form is
rigorous without further argument.

Branch-and-bound
----------------
:func:`bound_maximum` bisects the box (best-first on the upper bound), prunes boxes whose
upper bound is below the best value found by sampling and local search, and stops when the
gap is below ``atol + rtol·max(1, |sampled|)`` or the box budget is spent. It returns a
:class:`MaximumBound` with the rigorous upper bound, the sampled lower bound and where it was
attained.

Raises
------
:class:`UnsupportedOperationError`, :class:`IntervalDomainError`, :class:`BoxError` (a box
with ``lower > upper``, NaN, or the wrong shape), all subclasses of :class:`BoundsError`.
"""

from __future__ import annotations

import heapq
import math
from collections import OrderedDict
from collections.abc import Callable
from dataclasses import dataclass
from typing import Literal

import casadi as ca
import numpy as np

from .errors import DimensionError, MpcVerifyError

__all__ = [
    "BoundsError", "BoxError", "IntervalDomainError", "IntervalFunction", "LIBM_ULPS",
    "MaximumBound", "RangeBound", "UnsupportedOperationError", "bound_maximum", "enclose_range",
    "interval_eval",
    "interval_eval_many",
]

LIBM_ULPS = 4
"""Ulps by which library-function results are widened (see module docstring)."""

Form = Literal["natural", "mean_value", "best", "taylor2"]


class BoundsError(MpcVerifyError):
    """Base class of the errors raised by the bounds engine."""


class UnsupportedOperationError(BoundsError, NotImplementedError):
    """The expression uses an operation this engine cannot bound rigorously."""


class IntervalDomainError(BoundsError, ArithmeticError):
    """The box leaves the domain of an operation (the function is undefined somewhere)."""


class BoxError(BoundsError, ValueError):
    """A box with ``lower > upper``, NaN bounds, or a shape that does not fit the function."""


# ---------------------------------------------------------------------------- rounding
_INF = np.inf


def _down(x: np.ndarray, ulps: int = 1) -> np.ndarray:
    for _ in range(ulps):
        x = np.nextafter(x, -_INF)
    return x


def _up(x: np.ndarray, ulps: int = 1) -> np.ndarray:
    for _ in range(ulps):
        x = np.nextafter(x, _INF)
    return x


def _nan_low(x):
    return np.where(np.isnan(x), -_INF, x)


def _nan_high(x):
    return np.where(np.isnan(x), _INF, x)


def _domain(op: str, bad: np.ndarray, lo, hi, what: str) -> None:
    if np.any(bad):
        i = int(np.argmax(bad))
        raise IntervalDomainError(
            f"{op}: argument interval [{lo[i]!r}, {hi[i]!r}] leaves the domain ({what}); "
            "the function is undefined (NaN) on part of the box")


# ---------------------------------------------------------------------------- arithmetic
def _add(alo, ahi, blo, bhi):
    return _nan_low(_down(alo + blo)), _nan_high(_up(ahi + bhi))


def _sub(alo, ahi, blo, bhi):
    return _nan_low(_down(alo - bhi)), _nan_high(_up(ahi - blo))


def _products(alo, ahi, blo, bhi):
    with np.errstate(invalid="ignore", over="ignore"):
        p = np.stack([alo * blo, alo * bhi, ahi * blo, ahi * bhi])
    return np.where(np.isnan(p), 0.0, p)  # 0 · ∞ = 0 over the reals


def _mul(alo, ahi, blo, bhi):
    p = _products(alo, ahi, blo, bhi)
    return _down(p.min(axis=0)), _up(p.max(axis=0))


def _div(alo, ahi, blo, bhi):
    zero = (blo <= 0.0) & (bhi >= 0.0)
    _domain("div", (blo == 0.0) & (bhi == 0.0), blo, bhi, "denominator identically 0")
    with np.errstate(divide="ignore", invalid="ignore", over="ignore"):
        q = np.stack([alo / blo, alo / bhi, ahi / blo, ahi / bhi])
    lo = _down(np.nanmin(np.where(np.isnan(q), -_INF, q), axis=0))
    hi = _up(np.nanmax(np.where(np.isnan(q), _INF, q), axis=0))
    return np.where(zero, -_INF, lo), np.where(zero, _INF, hi)


def _neg(alo, ahi):
    return -ahi, -alo


def _twice(alo, ahi):
    return 2.0 * alo, 2.0 * ahi  # exact (scaling by 2), overflow goes to ±inf


def _mig_mag(alo, ahi):
    """Smallest and largest |x| over the interval."""
    mag = np.maximum(np.abs(alo), np.abs(ahi))
    mig = np.where((alo <= 0.0) & (ahi >= 0.0), 0.0, np.minimum(np.abs(alo), np.abs(ahi)))
    return mig, mag


def _sq(alo, ahi):
    mig, mag = _mig_mag(alo, ahi)
    with np.errstate(over="ignore"):   # 0·0 = 0 exactly: no outward step there
        return np.maximum(_down(mig * mig), 0.0), np.where(mag == 0.0, 0.0, _up(mag * mag))


def _fabs(alo, ahi):
    return _mig_mag(alo, ahi)


def _sqrt(alo, ahi):
    _domain("sqrt", alo < 0.0, alo, ahi, "x >= 0")
    return np.maximum(_down(np.sqrt(alo)), 0.0), _up(np.sqrt(ahi))


def _monotone(fun, name, ulps=LIBM_ULPS, floor=None, ceil=None, increasing=True):
    def op(alo, ahi):
        with np.errstate(over="ignore", divide="ignore", invalid="ignore"):
            a, b = (fun(alo), fun(ahi)) if increasing else (fun(ahi), fun(alo))
        if np.any(np.isnan(a)) or np.any(np.isnan(b)):
            _domain(name, np.isnan(a) | np.isnan(b), alo, ahi, "NaN result")
        lo, hi = _down(a, ulps), _up(b, ulps)
        if floor is not None:
            lo = np.maximum(lo, floor)
        if ceil is not None:
            hi = np.minimum(hi, ceil)
        return lo, hi
    op.__name__ = f"_{name}"
    return op


_exp = _monotone(np.exp, "exp", floor=0.0)
_expm1 = _monotone(np.expm1, "expm1", floor=-1.0)
_atan = _monotone(np.arctan, "atan", floor=-np.pi / 2 - 1e-15, ceil=np.pi / 2 + 1e-15)
_sinh = _monotone(np.sinh, "sinh")
_tanh = _monotone(np.tanh, "tanh", floor=-1.0, ceil=1.0)
_asinh = _monotone(np.arcsinh, "asinh")
_erf = _monotone(np.vectorize(math.erf, otypes=[float]), "erf", floor=-1.0, ceil=1.0)
_floor = _monotone(np.floor, "floor", ulps=0)
_ceil = _monotone(np.ceil, "ceil", ulps=0)
_sign = _monotone(np.sign, "sign", ulps=0)


def _with_domain(op, name, bad, what):
    def checked(alo, ahi):
        _domain(name, bad(alo, ahi), alo, ahi, what)
        return op(alo, ahi)
    return checked


_log = _with_domain(_monotone(np.log, "log"), "log", lambda lo, hi: lo < 0.0, "x >= 0")
_log1p = _with_domain(_monotone(np.log1p, "log1p"), "log1p", lambda lo, hi: lo < -1.0, "x >= -1")
_asin = _with_domain(_monotone(np.arcsin, "asin", floor=-np.pi / 2 - 1e-15, ceil=np.pi / 2 + 1e-15),
                     "asin", lambda lo, hi: (lo < -1.0) | (hi > 1.0), "-1 <= x <= 1")
_acos = _with_domain(_monotone(np.arccos, "acos", floor=0.0, ceil=np.pi + 1e-15, increasing=False),
                     "acos", lambda lo, hi: (lo < -1.0) | (hi > 1.0), "-1 <= x <= 1")
_acosh = _with_domain(_monotone(np.arccosh, "acosh", floor=0.0), "acosh",
                      lambda lo, hi: lo < 1.0, "x >= 1")
_atanh = _with_domain(_monotone(np.arctanh, "atanh"), "atanh",
                      lambda lo, hi: (lo < -1.0) | (hi > 1.0), "-1 <= x <= 1")


def _cosh(alo, ahi):
    mig, mag = _mig_mag(alo, ahi)
    with np.errstate(over="ignore"):
        return np.maximum(_down(np.cosh(mig), LIBM_ULPS), 1.0), _up(np.cosh(mag), LIBM_ULPS)


_PERIODIC_LIMIT = 1e6   # beyond |x| > 1e6 periodic functions return their whole range
_K_MARGIN = 1e-9        # margin (in periods) when testing whether a critical point is inside


def _contains_point(alo, ahi, offset, period):
    """Whether ``[alo, ahi]`` may contain ``offset + k·period`` for an integer k (never misses)."""
    ka = np.ceil((alo - offset) / period - _K_MARGIN)
    kb = np.floor((ahi - offset) / period + _K_MARGIN)
    return kb >= ka


def _sin_like(fun, max_at, min_at):
    def op(alo, ahi):
        wide = (ahi - alo >= 2 * np.pi) | (np.abs(alo) > _PERIODIC_LIMIT) | (np.abs(ahi) > _PERIODIC_LIMIT)
        wide |= ~np.isfinite(alo) | ~np.isfinite(ahi)
        a = np.where(wide, 0.0, alo)
        b = np.where(wide, 0.0, ahi)
        fa, fb = fun(a), fun(b)
        lo = _down(np.minimum(fa, fb), LIBM_ULPS)
        hi = _up(np.maximum(fa, fb), LIBM_ULPS)
        hi = np.where(_contains_point(a, b, max_at, 2 * np.pi) | wide, 1.0, np.minimum(hi, 1.0))
        lo = np.where(_contains_point(a, b, min_at, 2 * np.pi) | wide, -1.0, np.maximum(lo, -1.0))
        return lo, hi
    return op


_sin = _sin_like(np.sin, np.pi / 2, -np.pi / 2)
_cos = _sin_like(np.cos, 0.0, np.pi)


def _tan(alo, ahi):
    pole = (ahi - alo >= np.pi) | (np.abs(alo) > _PERIODIC_LIMIT) | (np.abs(ahi) > _PERIODIC_LIMIT)
    pole |= ~np.isfinite(alo) | ~np.isfinite(ahi)
    a = np.where(pole, 0.0, alo)
    b = np.where(pole, 0.0, ahi)
    pole |= _contains_point(a, b, np.pi / 2, np.pi)
    lo, hi = _down(np.tan(a), LIBM_ULPS), _up(np.tan(b), LIBM_ULPS)
    return np.where(pole, -_INF, lo), np.where(pole, _INF, hi)


def _fmin(alo, ahi, blo, bhi):
    return np.minimum(alo, blo), np.minimum(ahi, bhi)


def _fmax(alo, ahi, blo, bhi):
    return np.maximum(alo, blo), np.maximum(ahi, bhi)


def _hypot(alo, ahi, blo, bhi):
    amig, amag = _mig_mag(alo, ahi)
    bmig, bmag = _mig_mag(blo, bhi)
    return np.maximum(_down(np.hypot(amig, bmig), LIBM_ULPS), 0.0), _up(np.hypot(amag, bmag), LIBM_ULPS)


def _atan2(ylo, yhi, xlo, xhi):
    if np.any(xlo <= 0.0):
        raise UnsupportedOperationError(
            "atan2(y, x) is bounded only where x > 0 over the whole box (branch cut)")
    # for x > 0 atan2 increases in y; at fixed y its monotonicity in x is fixed by sign(y)
    lo = np.minimum(np.arctan2(ylo, xlo), np.arctan2(ylo, xhi))
    hi = np.maximum(np.arctan2(yhi, xlo), np.arctan2(yhi, xhi))
    return _down(lo, LIBM_ULPS), _up(hi, LIBM_ULPS)


def _int_power(alo, ahi, n: int):
    if n == 0:
        return np.ones_like(alo), np.ones_like(alo)
    if n == 1:
        return alo, ahi
    if n == 2:
        return _sq(alo, ahi)
    with np.errstate(over="ignore", divide="ignore", invalid="ignore"):
        if n > 0:
            if n % 2:
                return _down(np.power(alo, n), LIBM_ULPS), _up(np.power(ahi, n), LIBM_ULPS)
            mig, mag = _mig_mag(alo, ahi)
            return np.maximum(_down(np.power(mig, n), LIBM_ULPS), 0.0), _up(np.power(mag, n), LIBM_ULPS)
        _domain("pow", (alo == 0.0) & (ahi == 0.0), alo, ahi, f"x != 0 for the exponent {n}")
        zero = (alo <= 0.0) & (ahi >= 0.0)
        if n % 2:
            lo, hi = np.power(ahi, n), np.power(alo, n)
        else:
            mig, mag = _mig_mag(alo, ahi)
            lo, hi = np.power(mag, n), np.power(mig, n)
        lo, hi = _down(lo, LIBM_ULPS), _up(hi, LIBM_ULPS)
    if n % 2:
        return np.where(zero, -_INF, lo), np.where(zero, _INF, hi)
    return np.where(zero, 0.0, np.maximum(lo, 0.0)), np.where(zero, _INF, hi)


def _pow(alo, ahi, blo, bhi):
    if np.all(blo == bhi) and np.all(blo == blo[0]):
        p = float(blo[0])
        if p.is_integer() and abs(p) <= 2**31:
            return _int_power(alo, ahi, int(p))
        if p > 0:
            _domain("pow", alo < 0.0, alo, ahi, f"x >= 0 for the exponent {p}")
            return (np.maximum(_down(np.power(alo, p), LIBM_ULPS), 0.0), _up(np.power(ahi, p), LIBM_ULPS))
    _domain("pow", alo <= 0.0, alo, ahi, "x > 0 for a non-constant or negative non-integer exponent")
    return _exp(*_mul(*_log(alo, ahi), blo, bhi))


def _as_bool(alo, ahi):
    """Truth value of an interval: 1 (surely ≠ 0), 0 (surely 0) or [0, 1]."""
    surely_false = (alo == 0.0) & (ahi == 0.0)
    surely_true = (alo > 0.0) | (ahi < 0.0)
    return np.where(surely_true, 1.0, 0.0), np.where(surely_false, 0.0, 1.0)


def _compare(true_if, false_if):
    def op(alo, ahi, blo, bhi):
        t, f = true_if(alo, ahi, blo, bhi), false_if(alo, ahi, blo, bhi)
        return np.where(t, 1.0, 0.0), np.where(f, 0.0, 1.0)
    return op


_lt = _compare(lambda al, ah, bl, bh: ah < bl, lambda al, ah, bl, bh: al >= bh)
_le = _compare(lambda al, ah, bl, bh: ah <= bl, lambda al, ah, bl, bh: al > bh)
_eq = _compare(lambda al, ah, bl, bh: (al == ah) & (bl == bh) & (al == bl),
               lambda al, ah, bl, bh: (ah < bl) | (al > bh))
_ne = _compare(lambda al, ah, bl, bh: (ah < bl) | (al > bh),
               lambda al, ah, bl, bh: (al == ah) & (bl == bh) & (al == bl))


def _not(alo, ahi):
    lo, hi = _as_bool(alo, ahi)
    return 1.0 - hi, 1.0 - lo


def _and(alo, ahi, blo, bhi):
    al, ah = _as_bool(alo, ahi)
    bl, bh = _as_bool(blo, bhi)
    return np.minimum(al, bl), np.minimum(ah, bh)


def _or(alo, ahi, blo, bhi):
    al, ah = _as_bool(alo, ahi)
    bl, bh = _as_bool(blo, bhi)
    return np.maximum(al, bl), np.maximum(ah, bh)


def _if_else_zero(clo, chi, xlo, xhi):
    cl, ch = _as_bool(clo, chi)
    lo = np.where(ch == 0.0, 0.0, np.where(cl == 1.0, xlo, np.minimum(xlo, 0.0)))
    hi = np.where(ch == 0.0, 0.0, np.where(cl == 1.0, xhi, np.maximum(xhi, 0.0)))
    return lo, hi


def _copysign(alo, ahi, blo, bhi):
    mig, mag = _mig_mag(alo, ahi)
    positive = blo > 0.0
    negative = bhi < 0.0
    lo = np.where(positive, mig, -mag)
    hi = np.where(negative, -mig, mag)
    return lo, hi


_UNARY = {
    ca.OP_NEG: _neg, ca.OP_EXP: _exp, ca.OP_LOG: _log, ca.OP_SQRT: _sqrt, ca.OP_SQ: _sq,
    ca.OP_TWICE: _twice, ca.OP_SIN: _sin, ca.OP_COS: _cos, ca.OP_TAN: _tan, ca.OP_ASIN: _asin,
    ca.OP_ACOS: _acos, ca.OP_ATAN: _atan, ca.OP_FABS: _fabs, ca.OP_SINH: _sinh, ca.OP_COSH: _cosh,
    ca.OP_TANH: _tanh, ca.OP_ASINH: _asinh, ca.OP_ACOSH: _acosh, ca.OP_ATANH: _atanh,
    ca.OP_ERF: _erf, ca.OP_FLOOR: _floor, ca.OP_CEIL: _ceil, ca.OP_SIGN: _sign, ca.OP_NOT: _not,
    ca.OP_LOG1P: _log1p, ca.OP_EXPM1: _expm1,
    ca.OP_INV: lambda lo, hi: _div(np.ones_like(lo), np.ones_like(lo), lo, hi),
}
_BINARY = {
    ca.OP_ADD: _add, ca.OP_SUB: _sub, ca.OP_MUL: _mul, ca.OP_DIV: _div, ca.OP_POW: _pow,
    ca.OP_CONSTPOW: _pow, ca.OP_FMIN: _fmin, ca.OP_FMAX: _fmax, ca.OP_HYPOT: _hypot,
    ca.OP_ATAN2: _atan2, ca.OP_LT: _lt, ca.OP_LE: _le, ca.OP_EQ: _eq, ca.OP_NE: _ne,
    ca.OP_AND: _and, ca.OP_OR: _or, ca.OP_IF_ELSE_ZERO: _if_else_zero, ca.OP_COPYSIGN: _copysign,
}
_NONSMOOTH = {ca.OP_FABS, ca.OP_FMIN, ca.OP_FMAX, ca.OP_LT, ca.OP_LE, ca.OP_EQ, ca.OP_NE,
              ca.OP_NOT, ca.OP_AND, ca.OP_OR, ca.OP_IF_ELSE_ZERO, ca.OP_SIGN, ca.OP_FLOOR,
              ca.OP_CEIL, ca.OP_COPYSIGN}
_OP_NAMES = {getattr(ca, n): n[3:].lower() for n in dir(ca) if n.startswith("OP_")}


# ---------------------------------------------------------------------------- the tape
@dataclass(frozen=True)
class _Tape:
    """A function's SX algorithm as a list of ``(op, out, in0, in1, constant)``."""

    n_in: int
    n_out: int
    out_rows: tuple[int, ...]   # nonzero index -> dense output entry
    size_w: int
    code: tuple
    smooth: bool


def _tape(fun: ca.Function) -> _Tape:
    if not isinstance(fun, ca.Function):
        raise TypeError(f"expected a casadi.Function, got {type(fun).__name__}")
    if fun.n_in() != 1 or fun.n_out() != 1:
        raise DimensionError(
            f"{fun.name()}: the bounds engine takes one vector input and one output, got "
            f"{fun.n_in()} inputs and {fun.n_out()} outputs (wrap it: x = vertcat(...))")
    if not fun.sparsity_in(0).is_dense():
        raise DimensionError(f"{fun.name()}: the input must be dense")
    if not fun.is_a("SXFunction"):
        try:
            fun = fun.expand()
        except RuntimeError as err:
            raise UnsupportedOperationError(f"{fun.name()}: cannot expand to SX: {err}") from err
    sp_out = fun.sparsity_out(0)
    rows = tuple(int(r) + int(c) * sp_out.size1() for r, c in zip(*sp_out.get_triplet()))
    code = []
    smooth = True
    for k in range(fun.n_instructions()):
        op = fun.instruction_id(k)
        out = fun.instruction_output(k)
        arg = fun.instruction_input(k)
        if op == ca.OP_CONST:
            code.append((op, out[0], -1, -1, float(fun.instruction_constant(k))))
        elif op == ca.OP_INPUT:
            code.append((op, out[0], arg[1], -1, 0.0))
        elif op == ca.OP_OUTPUT:
            code.append((op, out[1], arg[0], -1, 0.0))
        elif op == ca.OP_ASSIGN:
            code.append((op, out[0], arg[0], -1, 0.0))
        elif op in _UNARY:
            code.append((op, out[0], arg[0], -1, 0.0))
        elif op in _BINARY:
            code.append((op, out[0], arg[0], arg[1], 0.0))
        else:
            raise UnsupportedOperationError(
                f"{fun.name()}: operation '{_OP_NAMES.get(op, op)}' (instruction {k}) has no "
                "rigorous interval extension here")
        smooth &= op not in _NONSMOOTH
    return _Tape(fun.nnz_in(0), sp_out.numel(), rows, fun.sz_w(), tuple(code), smooth)


def _run(tape: _Tape, lo: np.ndarray, hi: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Interval evaluation over the boxes ``lo[j] <= x <= hi[j]`` (arrays ``(k, n)``)."""
    k = lo.shape[0]
    wl = np.zeros((tape.size_w, k))
    wh = np.zeros((tape.size_w, k))
    olo = np.zeros((tape.n_out, k))
    ohi = np.zeros((tape.n_out, k))
    xl, xh = lo.T, hi.T
    for op, o, a, b, c in tape.code:
        if op == ca.OP_CONST:
            wl[o] = c
            wh[o] = c
        elif op == ca.OP_INPUT:
            wl[o] = xl[a]
            wh[o] = xh[a]
        elif op == ca.OP_OUTPUT:
            olo[tape.out_rows[o]] = wl[a]
            ohi[tape.out_rows[o]] = wh[a]
        elif op == ca.OP_ASSIGN:
            wl[o] = wl[a]
            wh[o] = wh[a]
        elif b < 0:
            wl[o], wh[o] = _UNARY[op](wl[a], wh[a])
        elif op == ca.OP_MUL and a == b:
            wl[o], wh[o] = _sq(wl[a], wh[a])   # x·x: one variable, not two
        elif op == ca.OP_SUB and a == b:
            wl[o] = 0.0
            wh[o] = 0.0
        else:
            wl[o], wh[o] = _BINARY[op](wl[a], wh[a], wl[b], wh[b])
    return olo.T, ohi.T


class IntervalFunction:
    """A :class:`casadi.Function` compiled for interval evaluation (tape + Jacobian tape).

    ``fun`` takes one dense vector ``x ∈ Rⁿ`` and returns one vector (or matrix, flattened
    column-major) output. Build once, evaluate on many boxes.
    """

    def __init__(self, fun: ca.Function):
        self.fun = fun if fun.is_a("SXFunction") else _expand(fun)
        self.tape = _tape(self.fun)
        self.n = self.tape.n_in
        self.m = self.tape.n_out
        self._jac_tape: _Tape | None = None
        self._hess_tape: _Tape | None = None

    @property
    def smooth(self) -> bool:
        return self.tape.smooth

    def jacobian_tape(self) -> _Tape:
        if self._jac_tape is None:
            x = ca.SX.sym("x", self.n)
            y = ca.vec(ca.densify(self.fun(x)))
            J = ca.densify(ca.jacobian(y, x))
            self._jac_tape = _tape(ca.Function(f"{self.fun.name()}_jac", [x], [ca.vec(J)]))
        return self._jac_tape

    def hessian_tape(self) -> _Tape:
        if self._hess_tape is None:
            x = ca.SX.sym("x", self.n)
            y = ca.vec(ca.densify(self.fun(x)))
            H = [ca.vec(ca.densify(ca.hessian(y[i], x)[0])) for i in range(self.m)]
            self._hess_tape = _tape(ca.Function(f"{self.fun.name()}_hess", [x], [ca.vertcat(*H)]))
        return self._hess_tape

    def __call__(self, lowers, uppers, form: Form = "best"):
        return self.eval_many(lowers, uppers, form)

    def eval_many(self, lowers, uppers, form: Form = "best") -> tuple[np.ndarray, np.ndarray]:
        lo, hi = _check_boxes(lowers, uppers, self.n)
        if form not in ("natural", "mean_value", "best", "taylor2"):
            raise ValueError(f"form must be 'natural', 'mean_value', 'best' or 'taylor2', got {form!r}")
        if form in ("mean_value", "taylor2") and not self.smooth:
            raise UnsupportedOperationError(
                f"{self.fun.name()}: the mean-value form needs a smooth expression (it uses "
                "fabs/fmin/fmax/comparisons); use form='natural' or 'best'")
        if form == "natural" or not self.smooth:
            return _run(self.tape, lo, hi)
        mv = self._mean_value(lo, hi)
        if form == "mean_value":
            if mv is None:
                raise IntervalDomainError(f"{self.fun.name()}: the Jacobian is undefined on the box")
            return mv
        nlo, nhi = _run(self.tape, lo, hi)
        if mv is not None:
            nlo, nhi = np.maximum(nlo, mv[0]), np.minimum(nhi, mv[1])
        if form == "taylor2":
            t2 = self._second_order(lo, hi)
            if t2 is not None:
                nlo, nhi = np.maximum(nlo, t2[0]), np.minimum(nhi, t2[1])
        return nlo, nhi

    def _second_order(self, lo, hi):
        """``f(c) + ∇f(c)(B − c) + ½ (B − c)ᵀ H(B) (B − c)`` (Taylor's theorem, Lagrange form)."""
        c = 0.5 * lo + 0.5 * hi
        c = np.minimum(np.maximum(c, lo), hi)
        r = np.maximum(_up(hi - c), _up(c - lo))
        k, n, m = lo.shape[0], self.n, self.m
        try:
            flo, fhi = _run(self.tape, c, c)
            gl, gh = self.jacobian_enclosure(c, c)                     # (k, m, n) at the centre
            hl, hh = _run(self.hessian_tape(), lo, hi)                 # (k, m·n·n)
        except IntervalDomainError:
            return None
        if not (np.all(np.isfinite(r)) and np.all(np.isfinite(hl)) and np.all(np.isfinite(hh))):
            return None
        hl = hl.reshape(k, m, n, n)
        hh = hh.reshape(k, m, n, n)
        hmag = np.maximum(np.abs(hl), np.abs(hh))
        rr = r[:, None, :, None] * r[:, None, None, :]                # r_i r_j
        off = ~np.eye(n, dtype=bool)
        # off-diagonal terms H_ij d_i d_j ∈ ±|H_ij| r_i r_j; diagonal H_ii d_i² ∈ H_ii·[0, r_i²]
        q_off = np.where(off, hmag * rr, 0.0).sum(axis=(2, 3))
        dr = np.diagonal(rr, axis1=2, axis2=3)
        d_lo = np.minimum(np.diagonal(hl, axis1=2, axis2=3), 0.0) * dr
        d_hi = np.maximum(np.diagonal(hh, axis1=2, axis2=3), 0.0) * dr
        lin = (np.maximum(np.abs(gl), np.abs(gh)) * r[:, None, :]).sum(axis=2)
        grow = 1.0 + (n * n + n + 4) * 2.0**-52                        # upper-rounded sums
        q_lo = _down(0.5 * (d_lo.sum(axis=2) * grow - q_off * grow))
        q_hi = _up(0.5 * (d_hi.sum(axis=2) * grow + q_off * grow))
        lin = _up(lin * grow)
        return _down(_down(flo - lin) + q_lo), _up(_up(fhi + lin) + q_hi)

    def jacobian_enclosure(self, lo, hi) -> tuple[np.ndarray, np.ndarray]:
        """Interval enclosure of the Jacobian, arrays ``(k, m, n)``."""
        jl, jh = _run(self.jacobian_tape(), lo, hi)
        k = lo.shape[0]
        return (jl.reshape(k, self.n, self.m).transpose(0, 2, 1),
                jh.reshape(k, self.n, self.m).transpose(0, 2, 1))

    def _mean_value(self, lo, hi):
        c = 0.5 * lo + 0.5 * hi
        c = np.where(np.isfinite(c), c, 0.0)
        c = np.minimum(np.maximum(c, lo), hi)
        r = np.maximum(_up(hi - c), _up(c - lo))       # radius, rounded up: B ⊆ c ± r
        try:
            jl, jh = self.jacobian_enclosure(lo, hi)
            flo, fhi = _run(self.tape, c, c)
        except IntervalDomainError:   # derivative or centre value undefined: no centred form
            return None
        mag = np.maximum(np.abs(jl), np.abs(jh))       # |J_ij| over the box
        with np.errstate(invalid="ignore", over="ignore"):
            terms = mag * r[:, None, :]
        terms = np.where(np.isnan(terms), 0.0, terms)  # 0 · ∞ = 0
        # upper-rounded sum of n non-negative terms: relative error <= n·u (Higham, Thm 4.2)
        s = terms.sum(axis=2)
        s = _up(s * (1.0 + (self.n + 2) * 2.0**-52))
        return _down(flo - s), _up(fhi + s)


def _expand(fun: ca.Function) -> ca.Function:
    try:
        return fun.expand()
    except RuntimeError as err:
        raise UnsupportedOperationError(f"{fun.name()}: cannot expand to SX: {err}") from err


def _check_boxes(lowers, uppers, n: int) -> tuple[np.ndarray, np.ndarray]:
    lo = np.atleast_2d(np.asarray(lowers, dtype=float))
    hi = np.atleast_2d(np.asarray(uppers, dtype=float))
    if lo.shape != hi.shape or lo.ndim != 2 or lo.shape[1] != n:
        raise BoxError(f"boxes must be arrays of shape (k, {n}); got {lo.shape} and {hi.shape}")
    if np.any(np.isnan(lo)) or np.any(np.isnan(hi)):
        raise BoxError("box bounds contain NaN")
    if np.any(lo > hi):
        i, j = np.argwhere(lo > hi)[0]
        raise BoxError(f"box {i}: lower[{j}] = {lo[i, j]!r} > upper[{j}] = {hi[i, j]!r}")
    return lo, hi


_CACHE: OrderedDict = OrderedDict()


def _compiled(fun) -> IntervalFunction:
    if isinstance(fun, IntervalFunction):
        return fun
    key = id(fun)
    hit = _CACHE.get(key)
    if hit is not None and hit[0] is fun:
        _CACHE.move_to_end(key)
        return hit[1]
    compiled = IntervalFunction(fun)
    _CACHE[key] = (fun, compiled)
    if len(_CACHE) > 32:
        _CACHE.popitem(last=False)
    return compiled


def interval_eval(fun: ca.Function | IntervalFunction, lower, upper, *,
                  form: Form = "best") -> tuple[np.ndarray, np.ndarray]:
    """Rigorous enclosure ``[lo, hi]`` of every output entry of ``fun`` over one box.

    Parameters
    ----------
    fun : casadi.Function (one dense vector input ``x ∈ Rⁿ``, one output; SX, or MX that
        expands) or a compiled :class:`IntervalFunction`.
    lower, upper : arrays ``(n,)``, ``lower <= upper`` (``±inf`` allowed).
    form : ``"natural"``, ``"mean_value"`` or ``"best"`` (their intersection; default).

    Returns
    -------
    lo, hi : arrays ``(m,)`` (the output flattened column-major), ``lo <= f(x) <= hi`` for
        every ``x`` in the box.

    Raises
    ------
    UnsupportedOperationError, IntervalDomainError, BoxError (see module docstring).
    """
    f = _compiled(fun)
    lo, hi = f.eval_many(np.reshape(np.asarray(lower, float), (1, -1)),
                         np.reshape(np.asarray(upper, float), (1, -1)), form)
    return lo[0], hi[0]


def interval_eval_many(fun: ca.Function | IntervalFunction, lowers, uppers, *,
                       form: Form = "best") -> tuple[np.ndarray, np.ndarray]:
    """:func:`interval_eval` for ``k`` boxes at once: ``lowers``, ``uppers`` of shape
    ``(k, n)``, results of shape ``(k, m)``. Vectorized in numpy (one pass over the tape)."""
    return _compiled(fun).eval_many(lowers, uppers, form)


# ---------------------------------------------------------------------------- branch and bound
@dataclass(frozen=True)
class MaximumBound:
    """Result of :func:`bound_maximum`.

    ``upper``     rigorous: ``max_{x ∈ box, keep} f(x) <= upper``
    ``sampled``   largest value of ``f`` found by sampling and local search (a lower bound of
                  the maximum, attained at ``argmax``; ``-inf`` if no sample was kept)
    ``argmax``    where ``sampled`` was attained (replay: ``fun(argmax)``)
    ``boxes``     boxes evaluated; ``converged`` whether the gap met the tolerance;
    ``reason``    why the search stopped
    """

    upper: float
    sampled: float
    argmax: np.ndarray
    boxes: int
    converged: bool
    reason: str

    @property
    def gap(self) -> float:
        return self.upper - self.sampled


def _point_values(f: IntervalFunction, X: np.ndarray, output: int) -> np.ndarray:
    vals = np.asarray(f.fun.map(X.shape[0])(X.T), dtype=float).reshape(f.m, -1, order="F")
    return vals[output]


def _local_search(f: IntervalFunction, output: int, x0: np.ndarray, lo, hi) -> tuple[float, np.ndarray]:
    from scipy.optimize import minimize

    x = ca.SX.sym("x", f.n)
    y = ca.vec(ca.densify(f.fun(x)))[output]
    fg = ca.Function("fg", [x], [y, ca.gradient(y, x)])

    def neg(z):
        v, g = fg(z)
        v = float(v)
        if not np.isfinite(v):
            return 1e300, np.zeros(f.n)
        return -v, -np.asarray(g, float).ravel()

    try:
        res = minimize(neg, x0, jac=True, method="L-BFGS-B", bounds=list(zip(lo, hi)),
                       options={"maxiter": 60})
    except (ValueError, RuntimeError):
        return -np.inf, x0
    z = np.clip(res.x, lo, hi)
    return float(np.asarray(f.fun(z)).ravel()[output]), z


def bound_maximum(fun: ca.Function | IntervalFunction, lower, upper, *, output: int | None = None,
                  rtol: float = 1e-3, atol: float = 1e-12, max_boxes: int = 20_000,
                  batch: int = 64, samples: int = 256, local_search: bool = True,
                  keep: Callable[[np.ndarray, np.ndarray], bool] | None = None,
                  form: Form = "best", seed: int = 0) -> MaximumBound:
    """Branch-and-bound for ``max f(x)`` over the box ``lower <= x <= upper``.

    ``f`` is the scalar output of ``fun`` (or its entry ``output``). Boxes are kept in a
    priority queue by their rigorous upper bound (:func:`interval_eval_many`, ``form``); the
    ``batch`` most promising are bisected along the coordinate with the largest smear
    ``max|∂f/∂x_j|·width_j`` (their largest relative width if the expression is not smooth),
    and children whose upper bound is below the best sampled value are pruned. The lower bound
    comes from ``samples`` uniform points, the box centres, and an L-BFGS-B local search from
    the best point (``local_search``).

    ``keep(lo, hi) -> bool`` restricts the maximum to a region inside the box: it must return
    ``True`` for every box that meets the region (it may return ``True`` for others); boxes
    for which it returns ``False`` are discarded, and sample points ``x`` with
    ``keep(x, x) == False`` are not used.

    Stops when ``upper − sampled <= atol + rtol·max(1, |sampled|)`` (``converged``), when no
    box is left, or after ``max_boxes`` evaluated boxes (``converged=False``). ``upper`` is
    rigorous in every case: the largest bound among the boxes still open, or the sampled
    value where every other box was pruned below it.

    Raises
    ------
    DimensionError if ``fun`` has several outputs and ``output`` is not given; the errors of
    :func:`interval_eval`.
    """
    f = _compiled(fun)
    lo0, hi0 = _check_boxes(lower, upper, f.n)
    lo0, hi0 = lo0[0], hi0[0]
    if output is None:
        if f.m != 1:
            raise DimensionError(f"{f.fun.name()} has {f.m} outputs: pass output=<index>")
        output = 0
    if not 0 <= output < f.m:
        raise DimensionError(f"output {output} out of range for {f.m} outputs")
    if not np.all(np.isfinite(lo0)) or not np.all(np.isfinite(hi0)):
        raise BoxError("bound_maximum needs a bounded box")
    rng = np.random.default_rng(seed)
    width0 = np.where(hi0 > lo0, hi0 - lo0, 1.0)

    def kept(lo, hi):
        return keep is None or bool(keep(lo, hi))

    best_val, best_x = -np.inf, 0.5 * (lo0 + hi0)

    def consider(X: np.ndarray):
        nonlocal best_val, best_x
        if keep is not None:
            mask = np.array([kept(x, x) for x in X], dtype=bool)
            X = X[mask]
        if len(X) == 0:
            return
        v = _point_values(f, X, output)
        v = np.where(np.isnan(v), -np.inf, v)
        i = int(np.argmax(v))
        if v[i] > best_val:
            best_val, best_x = float(v[i]), X[i].copy()

    consider(np.vstack([0.5 * (lo0 + hi0), lo0 + rng.random((samples, f.n)) * (hi0 - lo0)]))
    if local_search and np.isfinite(best_val):
        v, x = _local_search(f, output, best_x, lo0, hi0)
        if v > best_val and kept(x, x):
            best_val, best_x = v, x

    def bounds_of(L, H):
        blo, bhi = f.eval_many(L, H, form)
        return bhi[:, output]

    def split_dims(L, H):
        rel = (H - L) / width0
        if f.smooth and form != "natural":
            try:
                jl, jh = f.jacobian_enclosure(L, H)
                smear = np.maximum(np.abs(jl[:, output]), np.abs(jh[:, output])) * (H - L)
                smear = np.where(np.isfinite(smear), smear, np.inf)
                ok = np.any(smear > 0, axis=1) & np.all(np.isfinite(smear) | (H > L), axis=1)
                return np.where(ok, np.argmax(np.where(H > L, smear, -1.0), axis=1),
                                np.argmax(rel, axis=1))
            except IntervalDomainError:
                pass
        return np.argmax(rel, axis=1)

    heap: list = []
    counter = 0
    ub0 = float(bounds_of(lo0[None], hi0[None])[0])
    boxes = 1
    if kept(lo0, hi0):
        heapq.heappush(heap, (-ub0, counter, lo0, hi0))
    reason = ""
    closed = -np.inf   # largest bound of boxes reduced to points (final, not split further)
    while True:
        if not heap:
            upper_bound = max(best_val, closed)
            reason = "every box pruned below the sampled maximum"
            break
        top = -heap[0][0]
        tol = atol + rtol * max(1.0, abs(best_val)) if np.isfinite(best_val) else 0.0
        if np.isfinite(best_val) and top - best_val <= tol:
            upper_bound = max(top, best_val, closed)
            reason = "gap within tolerance"
            break
        if boxes >= max_boxes:
            upper_bound = max(top, best_val, closed)
            reason = f"box budget ({max_boxes}) spent"
            break
        take = [heapq.heappop(heap) for _ in range(min(batch, len(heap)))]
        L = np.array([t[2] for t in take])
        H = np.array([t[3] for t in take])
        d = split_dims(L, H)
        rows = np.arange(len(L))
        mid = 0.5 * L[rows, d] + 0.5 * H[rows, d]
        H1 = H.copy()
        H1[rows, d] = mid
        L2 = L.copy()
        L2[rows, d] = mid
        CL = np.vstack([L, L2])
        CH = np.vstack([H1, H])
        ub = bounds_of(CL, CH)
        boxes += len(CL)
        consider(0.5 * CL + 0.5 * CH)
        for lo, hi, u in zip(CL, CH, ub):
            if u < best_val or not kept(lo, hi):
                continue
            if np.all(hi == lo):
                closed = max(closed, float(u))
            else:
                counter += 1
                heapq.heappush(heap, (-float(u), counter, lo, hi))
    tol = atol + rtol * max(1.0, abs(best_val)) if np.isfinite(best_val) else 0.0
    converged = bool(np.isfinite(best_val) and upper_bound - best_val <= tol)
    return MaximumBound(float(upper_bound), float(best_val), np.asarray(best_x, float), boxes,
                        converged, reason)


# ---------------------------------------------------------------------------- ranges of vectors
@dataclass(frozen=True)
class RangeBound:
    """Result of :func:`enclose_range`: per output entry ``j``,

    ``lower[j] <= f_j(x) <= upper[j]`` for every ``x`` in the box (rigorous), and
    ``sampled_lower[j]``, ``sampled_upper[j]`` the extremes found by sampling (attained at
    ``argmin[j]``, ``argmax[j]``), so ``[sampled_lower, sampled_upper] ⊆ range ⊆ [lower, upper]``.
    """

    lower: np.ndarray
    upper: np.ndarray
    sampled_lower: np.ndarray
    sampled_upper: np.ndarray
    argmin: np.ndarray
    argmax: np.ndarray
    boxes: int
    converged: bool
    reason: str

    def ratio(self) -> np.ndarray:
        """Tightness per entry: rigorous width / sampled width (1 is exact; NaN where the
        sampled width is 0)."""
        ws = self.sampled_upper - self.sampled_lower
        return (self.upper - self.lower) / np.where(ws > 0, ws, np.nan)


def enclose_range(fun: ca.Function | IntervalFunction, lower, upper, *, rtol: float = 0.05,
                  atol: float = 1e-12, max_boxes: int = 4000, batch: int = 64, samples: int = 512,
                  form: Form = "best", seed: int = 0) -> RangeBound:
    """Rigorous range of every output of ``fun`` over a box, refined by branch-and-bound.

    One partition of the box serves all outputs: the enclosure is the hull of the boxes'
    enclosures (:func:`interval_eval_many`). A box is *critical* while its bound on some
    output lies beyond that output's sampled extreme by more than
    ``tol_j = atol + rtol·max|sampled_j|``; the ``batch`` most critical boxes are bisected
    along their widest coordinate (relative to the box) each round. Stops when no box is
    critical (``converged``) or after ``max_boxes`` boxes; the hull is rigorous either way.
    Samples: ``samples`` uniform points plus every box centre.
    """
    f = _compiled(fun)
    lo0, hi0 = _check_boxes(lower, upper, f.n)
    lo0, hi0 = lo0[0], hi0[0]
    if not np.all(np.isfinite(lo0)) or not np.all(np.isfinite(hi0)):
        raise BoxError("enclose_range needs a bounded box")
    rng = np.random.default_rng(seed)
    width0 = np.where(hi0 > lo0, hi0 - lo0, 1.0)
    smin = np.full(f.m, np.inf)
    smax = np.full(f.m, -np.inf)
    amin = np.tile(0.5 * (lo0 + hi0), (f.m, 1))
    amax = amin.copy()

    def consider(X):
        v = np.asarray(f.fun.map(X.shape[0])(X.T), dtype=float).reshape(f.m, -1, order="F")
        i_lo, i_hi = np.argmin(v, axis=1), np.argmax(v, axis=1)
        r = np.arange(f.m)
        better = v[r, i_lo] < smin
        smin[better] = v[r, i_lo][better]
        amin[better] = X[i_lo[better]]
        better = v[r, i_hi] > smax
        smax[better] = v[r, i_hi][better]
        amax[better] = X[i_hi[better]]

    consider(np.vstack([0.5 * (lo0 + hi0), lo0, hi0, lo0 + rng.random((samples, f.n)) * (hi0 - lo0)]))
    L, H = lo0[None].copy(), hi0[None].copy()
    blo, bhi = f.eval_many(L, H, form)
    boxes = 1
    reason = "no critical box left"
    converged = True
    while True:
        tol = atol + rtol * np.maximum(np.abs(smin), np.abs(smax))
        excess = np.maximum((smin - tol - blo) / tol, (bhi - smax - tol) / tol)   # (k, m)
        score = np.max(excess, axis=1)
        critical = np.flatnonzero(score > 0)
        if critical.size == 0:
            break
        if boxes >= max_boxes:
            converged, reason = False, f"box budget ({max_boxes}) spent"
            break
        pick = critical[np.argsort(-score[critical])[:batch]]
        PL, PH = L[pick], H[pick]
        d = np.argmax((PH - PL) / width0, axis=1)
        rows = np.arange(len(pick))
        if np.all(PH[rows, d] == PL[rows, d]):
            converged, reason = False, "critical boxes reduced to points"
            break
        mid = 0.5 * PL[rows, d] + 0.5 * PH[rows, d]
        H1, L2 = PH.copy(), PL.copy()
        H1[rows, d] = mid
        L2[rows, d] = mid
        CL, CH = np.vstack([PL, L2]), np.vstack([H1, PH])
        clo, chi = f.eval_many(CL, CH, form)
        consider(0.5 * CL + 0.5 * CH)
        keep = np.ones(len(L), dtype=bool)
        keep[pick] = False
        L, H = np.vstack([L[keep], CL]), np.vstack([H[keep], CH])
        blo, bhi = np.vstack([blo[keep], clo]), np.vstack([bhi[keep], chi])
        boxes += len(CL)
    return RangeBound(blo.min(axis=0), bhi.max(axis=0), smin, smax, amin, amax, boxes, converged,
                      reason)
