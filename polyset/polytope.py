"""The :class:`Polytope`: an immutable convex polyhedron in H- and V-representation.

``P = {x in R^n : A x <= b, Ae x = be} = conv(V) + cone(R) + span(L)``

Either representation may be given; the other is computed on first use (cddlib, validated:
see :mod:`polyset.hv`) and cached, as is the minimal H-representation. Despite its name a
``Polytope`` may be unbounded (a polyhedron) wherever an operation makes sense for one;
operations that need boundedness (vertices-only hull, volume, sampling) raise
:class:`UnboundedSetError`. Lower-dimensional sets are kept exact through their equalities.
"""

from __future__ import annotations

import numpy as np

from . import lp
from .errors import EmptySetError, InvalidInputError
from .hv import extreme_points, h_to_v, v_to_h
from .redundancy import _canonical_order, minimal_hrep
from .tolerance import Tolerance, normalize_rows, resolve


def _reject_complex(M, name: str) -> None:
    """:class:`InvalidInputError` if ``M`` holds complex numbers (numpy would drop their
    imaginary parts with only a warning)."""
    if isinstance(M, np.ndarray):
        raw = M
    else:
        try:
            raw = np.asarray(M)
        except (TypeError, ValueError):
            return  # ragged or non-numeric: the float conversion names it
    if raw.dtype.kind == "c" or (raw.dtype.kind == "O"
                                 and any(isinstance(v, complex) for v in raw.ravel().tolist())):
        raise InvalidInputError(f"{name} has complex entries; a real matrix is required")


def as_matrix(M, name: str, cols: int | None = None, rows: int | None = None) -> np.ndarray:
    """``M`` as a finite 2-D float array, or :class:`InvalidInputError` naming ``name``
    (also for complex entries, which a float conversion would silently drop)."""
    _reject_complex(M, name)
    try:
        arr = np.asarray(M, dtype=float)
    except (TypeError, ValueError) as exc:
        raise InvalidInputError(f"{name} is not a numeric array: {exc}") from None
    if arr.ndim == 1 and cols is not None and arr.size == cols:
        arr = arr.reshape(1, cols)
    if arr.ndim != 2:
        raise InvalidInputError(f"{name} must be a 2-D array, got shape {arr.shape}")
    if cols is not None and arr.shape[1] != cols:
        raise InvalidInputError(f"{name} must have {cols} columns, got shape {arr.shape}")
    if rows is not None and arr.shape[0] != rows:
        raise InvalidInputError(f"{name} must have {rows} rows, got shape {arr.shape}")
    if not np.all(np.isfinite(arr)):
        raise InvalidInputError(f"{name} contains NaN or Inf")
    return arr


def as_vector(v, name: str, size: int | None = None) -> np.ndarray:
    """``v`` as a finite 1-D float array, or :class:`InvalidInputError` naming ``name``."""
    _reject_complex(v, name)
    try:
        arr = np.asarray(v, dtype=float)
    except (TypeError, ValueError) as exc:
        raise InvalidInputError(f"{name} is not a numeric array: {exc}") from None
    if arr.ndim == 0:
        arr = arr.reshape(1)
    if arr.ndim != 1:
        raise InvalidInputError(f"{name} must be a 1-D array, got shape {arr.shape}")
    if size is not None and arr.size != size:
        raise InvalidInputError(f"{name} must have {size} entries, got {arr.size}")
    if not np.all(np.isfinite(arr)):
        raise InvalidInputError(f"{name} contains NaN or Inf")
    return arr


def _frozen(a: np.ndarray) -> np.ndarray:
    a = np.array(a, dtype=float, copy=True)
    a.setflags(write=False)
    return a


class Polytope:
    """Convex polyhedron ``{x : A x <= b, Ae x = be}`` (see module docstring).

    Parameters
    ----------
    A, b : inequalities ``A x <= b`` (``A`` is ``m x n``; ``m`` may be 0 with ``A`` of shape
        ``(0, n)``).
    Ae, be : optional equalities ``Ae x = be``.
    tol : tolerance policy (:class:`polyset.Tolerance`) used by every decision on this set.
    """

    __slots__ = ("_n", "_tol", "_A", "_b", "_Ae", "_be", "_min", "_V", "_R", "_L",
                 "_empty", "_bounded", "_cheb", "_vmin", "_member")
    __hash__ = None  # equality is geometric (mutual containment), not hashable

    def __init__(self, A, b, Ae=None, be=None, *, tol: Tolerance | None = None):
        try:
            A = np.asarray(A, dtype=float)
        except (TypeError, ValueError) as exc:
            raise InvalidInputError(f"A is not a numeric array: {exc}") from None
        if A.ndim != 2:
            raise InvalidInputError(f"A must be a 2-D array (m x n), got shape {np.shape(A)}")
        n = A.shape[1]
        if n == 0:
            raise InvalidInputError("A must have at least one column (dimension >= 1)")
        A = as_matrix(A, "A", cols=n)
        b = as_vector(b, "b") if np.size(b) else np.zeros(0)
        if len(b) != len(A):
            raise InvalidInputError(f"A has {len(A)} rows but b has {len(b)} entries")
        if Ae is None:
            Ae, be = np.zeros((0, n)), np.zeros(0)
        else:
            Ae = as_matrix(Ae, "Ae", cols=n) if np.size(Ae) else np.zeros((0, n))
            be = as_vector(be, "be") if np.size(be) else np.zeros(0)
            if len(be) != len(Ae):
                raise InvalidInputError(f"Ae has {len(Ae)} rows but be has {len(be)} entries")
        self._init(n, tol)
        tol_ = self._tol
        An, bn, zero = normalize_rows(A, b, tol_)
        self._A, self._b = _frozen(An), _frozen(bn)
        if len(be):
            Aen, ben, _ = normalize_rows(Ae, be, tol_)
            self._Ae, self._be = _frozen(Aen), _frozen(ben)
        else:
            self._Ae, self._be = _frozen(Ae), _frozen(be)

    def _init(self, n: int, tol: Tolerance | None) -> None:
        self._n = n
        self._tol = resolve(tol)
        self._A = self._b = self._Ae = self._be = None
        self._min = None
        self._V = self._R = self._L = None
        self._empty = None
        self._bounded = None
        self._cheb = None
        self._vmin = False
        self._member = None  # (A, b + tol, Ae, be, tol(be)) for point membership

    # ------------------------------------------------------------------ constructors
    @classmethod
    def from_vertices(cls, V, *, tol: Tolerance | None = None) -> Polytope:
        """``conv(V)`` for the rows of ``V`` (``k x n``, ``k >= 1``)."""
        V = as_matrix(V, "V")
        if len(V) == 0:
            raise InvalidInputError("from_vertices needs at least one point")
        P = cls.__new__(cls)
        P._init(V.shape[1], tol)
        P._V = _frozen(V)
        P._R = P._L = _frozen(np.zeros((0, V.shape[1])))
        P._empty, P._bounded = False, True
        if len(V) == 1:
            P._vmin = True
        return P

    @classmethod
    def from_box(cls, lb, ub, *, tol: Tolerance | None = None) -> Polytope:
        """The box ``{x : lb <= x <= ub}``; infinite bounds are left out (unbounded sides)."""
        lb = np.asarray(lb, dtype=float).ravel()
        ub = np.asarray(ub, dtype=float).ravel()
        if lb.shape != ub.shape:
            raise InvalidInputError(f"lb and ub must have the same size, got {lb.size} and {ub.size}")
        if np.any(np.isnan(lb)) or np.any(np.isnan(ub)):
            raise InvalidInputError("box bounds contain NaN")
        if np.any(lb == np.inf) or np.any(ub == -np.inf):
            raise InvalidInputError("a lower bound is +inf or an upper bound is -inf")
        n = lb.size
        I = np.eye(n)
        up, lo = np.isfinite(ub), np.isfinite(lb)
        A = np.vstack([I[up], -I[lo]])
        b = np.r_[ub[up], -lb[lo]]
        return cls(A.reshape(-1, n), b, tol=tol)

    @classmethod
    def empty(cls, dim: int) -> Polytope:
        """The empty set in ``R^dim``."""
        return cls(np.zeros((1, dim)), [-1.0])

    @classmethod
    def full_space(cls, dim: int) -> Polytope:
        """All of ``R^dim``."""
        return cls(np.zeros((0, dim)), np.zeros(0))

    @classmethod
    def _from_minimal(cls, A, b, Ae, be, tol, V=None) -> Polytope:
        P = cls.__new__(cls)
        P._init(A.shape[1], tol)
        P._A, P._b, P._Ae, P._be = _frozen(A), _frozen(b), _frozen(Ae), _frozen(be)
        P._min = (P._A, P._b, P._Ae, P._be)
        P._empty = False
        if V is not None:
            P._V = _frozen(V)
            P._R = P._L = _frozen(np.zeros((0, A.shape[1])))
            P._bounded = True
            P._vmin = True
        return P

    # ------------------------------------------------------------------ representations
    @property
    def dim(self) -> int:
        """Ambient dimension ``n``."""
        return self._n

    @property
    def tol(self) -> Tolerance:
        return self._tol

    def _raw_h(self):
        """Normalized, not necessarily minimal, inequalities and equalities."""
        if self._A is None:
            # v_to_h's rows are the facets of conv(V): minimal already, put in canonical order.
            A, b, Ae, be = v_to_h(self._V, self._tol)
            A, b = _canonical_order(A, b)
            self._A, self._b, self._Ae, self._be = _frozen(A), _frozen(b), _frozen(Ae), _frozen(be)
            self._min = (self._A, self._b, self._Ae, self._be)
        return self._A, self._b, self._Ae, self._be

    def _minimal(self):
        if self._min is None and self._A is None:
            self._raw_h()  # from vertices: the facets of conv(V), minimal already (sets _min)
        if self._min is None:
            A, b, Ae, be = self._raw_h()
            try:
                A, b, Ae, be = minimal_hrep(A, b, Ae, be, self._tol)
                self._empty = False
            except EmptySetError:
                self._empty = True
                A, b = np.zeros((1, self._n)), np.array([-1.0])
                Ae, be = np.zeros((0, self._n)), np.zeros(0)
            self._min = (_frozen(A), _frozen(b), _frozen(Ae), _frozen(be))
        return self._min

    @property
    def A(self) -> np.ndarray:
        """Inequality matrix of the minimal H-representation (unit-norm rows)."""
        return self._minimal()[0]

    @property
    def b(self) -> np.ndarray:
        """Inequality offsets of the minimal H-representation."""
        return self._minimal()[1]

    @property
    def Ae(self) -> np.ndarray:
        """Equality matrix (the affine hull) of the minimal H-representation."""
        return self._minimal()[2]

    @property
    def be(self) -> np.ndarray:
        return self._minimal()[3]

    def _generators(self):
        if self._V is None:
            A, b, Ae, be = self._minimal()
            if self._empty:
                Z = np.zeros((0, self._n))
                self._V = self._R = self._L = _frozen(Z)
            else:
                V, R, L = h_to_v(A, b, Ae, be, self._tol)
                self._V, self._R, self._L = _frozen(V), _frozen(R), _frozen(L)
                self._bounded = len(R) == 0 and len(L) == 0
            self._vmin = True
        elif not self._vmin:
            self._V = _frozen(self._extreme_points(self._V))
            self._vmin = True
        return self._V, self._R, self._L

    def _extreme_points(self, V: np.ndarray) -> np.ndarray:
        """The points of ``V`` that are vertices of ``conv(V)`` (see :func:`polyset.hv.extreme_points`)."""
        return extreme_points(V, self._tol)

    @property
    def vertices_known(self) -> bool:
        """Whether the V-representation is at hand (given or already computed): then paths
        through the vertices cost no conversion."""
        return self._V is not None

    @property
    def vertices(self) -> np.ndarray:
        """Vertices (``k x n``); for an unbounded set, the vertices of its pointed part."""
        return self._generators()[0]

    @property
    def rays(self) -> np.ndarray:
        """Extreme rays of the recession cone (empty for a bounded set)."""
        return self._generators()[1]

    @property
    def lines(self) -> np.ndarray:
        """Basis of the lineality space (empty for a pointed set)."""
        return self._generators()[2]

    @property
    def n_constraints(self) -> int:
        """Number of facets (inequalities of the minimal representation)."""
        return 0 if self.is_empty else len(self.b)

    # ------------------------------------------------------------------ predicates
    @property
    def is_empty(self) -> bool:
        """Whether ``P`` has no point (an LP decides; lower-dimensional sets are not empty)."""
        if self._empty is None:
            if self._V is not None:
                self._empty = len(self._V) == 0
            else:
                A, b, Ae, be = self._raw_h()
                res = lp.maximize_trusted(np.zeros(self._n), A, b, Ae, be, self._tol)
                self._empty = res.status == lp.INFEASIBLE
        return self._empty

    @property
    def is_bounded(self) -> bool:
        """Whether ``P`` is bounded (empty sets are bounded)."""
        if self._bounded is None:
            if self.is_empty:
                self._bounded = True
            elif self._V is not None:
                self._bounded = len(self._R) == 0 and len(self._L) == 0
            else:
                A, b, Ae, be = self._raw_h()
                I = np.eye(self._n)
                self._bounded = all(
                    lp.maximize(d, A, b, Ae, be, self._tol).status == lp.OPTIMAL
                    for d in np.vstack([I, -I])
                )
        return self._bounded

    @property
    def is_full_dimensional(self) -> bool:
        """Whether ``P`` has a non-empty interior in ``R^n`` (no implicit equality)."""
        if self.is_empty:
            return False
        return len(self.Ae) == 0 and self.chebyshev_ball()[1] > self._tol.bound(
            np.max(np.abs(self.b), initial=1.0))

    def contains(self, other) -> bool | np.ndarray:
        """Membership of points (vectorized) or containment of a polytope, to tolerance.

        ``P.contains(x)`` for ``x`` of shape ``(n,)`` is a bool; for ``(k, n)`` a bool array
        (``A x <= b + tol``, ``|Ae x - be| <= tol``). ``P.contains(Q)`` is ``Q ⊆ P``, decided by
        support functions: ``h_Q(a_i) <= b_i + tol`` for every row of ``P``.
        """
        if isinstance(other, Polytope):
            return self._contains_set(other)
        X = np.asarray(other, dtype=float)
        if X.shape[-1:] != (self._n,) or X.ndim > 2:
            raise InvalidInputError(f"points must have {self._n} coordinates, got shape {X.shape}")
        if not np.isfinite(X).all():
            raise InvalidInputError("points contain NaN or Inf")
        single = X.ndim == 1
        if self.is_empty:
            return False if single else np.zeros(len(X), bool)
        A, b_tol, Ae, be, be_tol = self._membership()
        if single:  # the hot path of closed-loop campaigns: one point, few array operations
            return bool((A @ X <= b_tol).all()) and (
                not len(be) or bool((np.abs(Ae @ X - be) <= be_tol).all()))
        out = np.all(X @ A.T <= b_tol, axis=1)
        if len(be):
            out &= np.all(np.abs(X @ Ae.T - be) <= be_tol, axis=1)
        return out

    def _membership(self):
        """``(A, b + tol(b), Ae, be, tol(be))``: the bounds point membership is judged by."""
        if self._member is None:
            A, b, Ae, be = self._raw_h()
            self._member = (A, b + self._tol.bound(b), Ae, be, self._tol.bound(be))
        return self._member

    def _contains_set(self, Q: Polytope) -> bool:
        if Q.dim != self._n:
            raise InvalidInputError(f"dimension mismatch: {self._n} vs {Q.dim}")
        if Q.is_empty:
            return True
        if self.is_empty:
            return False
        A, b, Ae, be = self._raw_h()
        D = np.vstack([A, Ae, -Ae])
        rhs = np.r_[b, be, -be]
        if len(D) == 0:
            return True
        h = Q.support(D)
        return bool(np.all(h <= rhs + self._tol.bound(rhs)))

    def inequalities(self, minimal: bool = True) -> tuple[np.ndarray, np.ndarray]:
        """``(G, g)`` with ``P = {x : G x <= g}``: the equalities written as two inequalities.

        ``minimal=False`` uses the stored (normalized, possibly redundant) rows and skips the
        redundancy removal.
        """
        A, b, Ae, be = self._minimal() if minimal else self._raw_h()
        return np.vstack([A, Ae, -Ae]), np.concatenate([b, be, -be])

    def row_margin(self, D, rhs) -> tuple[float, np.ndarray | None, str]:
        """``min_j (rhs_j - h_P(D_j))``, a point of ``P`` attaining the worst row, the LP status.

        The margin is ``inf`` for an empty ``P``, ``-inf`` when some ``D_j`` is unbounded over
        ``P`` (then no point is returned), ``nan`` if an LP was not solved.
        """
        A, b, Ae, be = self._raw_h()
        best, arg = np.inf, None
        for d, r in zip(np.atleast_2d(D), np.atleast_1d(rhs)):
            res = lp.maximize_trusted(d, A, b, Ae, be, self._tol)
            if res.status == lp.INFEASIBLE:
                return np.inf, None, res.status
            if res.status == lp.UNBOUNDED:
                return -np.inf, None, res.status
            if r - res.value < best:
                best, arg = r - res.value, res.x
        return float(best), arg, lp.OPTIMAL

    def containment_margin(self, Q: Polytope) -> tuple[float, np.ndarray | None]:
        """Signed margin of ``Q ⊆ P``: ``min_i (b_i - h_Q(a_i))`` and a worst point of ``Q``.

        Margin ``>= 0`` means contained; the returned point of ``Q`` attains the worst row
        (``None`` when ``Q`` is empty or the support is unbounded).
        """
        G, g = self.inequalities(minimal=False)
        margin, x, _ = Q.row_margin(G, g)
        return margin, x

    def with_tolerance(self, tol: Tolerance) -> Polytope:
        """The same set judged with ``tol``; computed representations are kept (no new LPs)."""
        P = Polytope.__new__(Polytope)
        for slot in Polytope.__slots__:
            object.__setattr__(P, slot, getattr(self, slot))
        P._tol = resolve(tol)
        P._member = None  # membership bounds depend on the tolerance
        return P

    def __eq__(self, other) -> bool:
        if not isinstance(other, Polytope):
            return NotImplemented
        return self.contains(other) and other.contains(self)

    def is_disjoint(self, other: Polytope) -> bool:
        """Whether ``P ∩ Q`` is empty."""
        return (self & other).is_empty

    # ------------------------------------------------------------------ functionals
    def support(self, d) -> float | np.ndarray:
        """Support function ``h_P(d) = sup_{x in P} d' x`` (vectorized over rows of ``d``).

        ``-inf`` for the empty set, ``+inf`` where unbounded.
        """
        D = np.asarray(d, dtype=float)
        single = D.ndim == 1
        D = np.atleast_2d(D)
        if D.shape[1] != self._n or not np.all(np.isfinite(D)):
            raise InvalidInputError(f"directions must be finite with {self._n} columns")
        if self.is_empty:
            out = np.full(len(D), -np.inf)
        elif self._V is not None and self._bounded:
            out = np.max(D @ self._V.T, axis=1)
        else:
            A, b, Ae, be = self._raw_h()
            out = np.array([lp.maximize_trusted(di, A, b, Ae, be, self._tol).value for di in D])
        return float(out[0]) if single else out

    def chebyshev_ball(self) -> tuple[np.ndarray, float]:
        """Center and radius of the largest ball in ``P`` (inside its affine hull).

        Raises :class:`EmptySetError` for the empty set; radius ``inf`` when unbounded.
        """
        if self._cheb is None:
            if self.is_empty:
                raise EmptySetError("the Chebyshev ball of an empty set is undefined")
            A, b, Ae, be = self._minimal()
            self._cheb = lp.chebyshev_ball(A, b, Ae, be, self._tol)
        c, r = self._cheb
        return c.copy(), max(r, 0.0)

    def interior_point(self) -> np.ndarray:
        """A point of the relative interior (the Chebyshev center)."""
        return self.chebyshev_ball()[0]

    def bounding_box(self) -> tuple[np.ndarray, np.ndarray]:
        """Tightest box ``[lo, hi]`` around ``P`` (entries ``±inf`` where unbounded)."""
        if self.is_empty:
            raise EmptySetError("the bounding box of an empty set is undefined")
        I = np.eye(self._n)
        hi = self.support(I)
        lo = -self.support(-I)
        return np.atleast_1d(lo), np.atleast_1d(hi)

    def volume(self) -> float:
        """Lebesgue measure in ``R^n``; 0 for empty or lower-dimensional sets.

        See :func:`polyset.measure.volume` (the method chosen, the algorithm and its source,
        an error estimate); this returns its value only. Raises :class:`UnboundedSetError`
        for an unbounded set and :class:`polyset.errors.NumericalError` when the volume could
        not be computed.
        """
        from .measure import volume
        return volume(self).value

    # ------------------------------------------------------------------ operations
    def __and__(self, other: Polytope) -> Polytope:
        from .operations import intersection
        return intersection(self, other)

    def __add__(self, other) -> Polytope:
        from .operations import minkowski_sum, translate
        if isinstance(other, Polytope):
            return minkowski_sum(self, other)
        return translate(self, other)

    __radd__ = __add__

    def __sub__(self, other) -> Polytope:
        from .operations import pontryagin_difference, translate
        if isinstance(other, Polytope):
            return pontryagin_difference(self, other)
        return translate(self, -as_vector(other, "translation", self._n))

    def __rmatmul__(self, M) -> Polytope:
        return self.affine_map(M)

    def affine_map(self, M, t=None) -> Polytope:
        """Image ``{M x + t : x in P}``."""
        from .operations import affine_map
        return affine_map(self, M, t)

    def inverse_affine_map(self, M, t=None) -> Polytope:
        """Pre-image ``{x : M x + t in P}``."""
        from .operations import inverse_affine_map
        return inverse_affine_map(self, M, t)

    def project(self, dims) -> Polytope:
        """Projection onto the coordinates ``dims`` (in the given order)."""
        from .projection import project
        return project(self, dims)

    def cartesian_product(self, other: Polytope) -> Polytope:
        """``P x Q = {(x, y) : x in P, y in Q}``."""
        from .operations import cartesian_product
        return cartesian_product(self, other)

    def translate(self, t) -> Polytope:
        from .operations import translate
        return translate(self, t)

    def scale(self, factor: float) -> Polytope:
        """``{factor * x : x in P}`` for ``factor > 0``."""
        from .operations import affine_map
        if not factor > 0:
            raise InvalidInputError(f"scale factor must be > 0, got {factor}")
        return affine_map(self, factor * np.eye(self._n))

    def sample(self, n: int, rng=None, **kwargs) -> np.ndarray:
        """``n`` points sampled uniformly by hit-and-run (see :func:`polyset.sampling.sample`)."""
        from .sampling import sample
        return sample(self, n, rng, **kwargs)

    def plot(self, ax=None, dims=(0, 1), **kwargs):
        """Draw ``P`` (or its projection onto ``dims``, 2 or 3 of them) on a matplotlib Axes."""
        from .plotting import plot
        return plot(self, ax=ax, dims=dims, **kwargs)

    # ------------------------------------------------------------------ export
    def to_dict(self) -> dict:
        """``{"A": [[...]], "b": [...]}`` (+ ``Ae``, ``be`` if lower-dimensional), minimal."""
        out = {"A": self.A.tolist(), "b": self.b.tolist()}
        if len(self.be):
            out["Ae"], out["be"] = self.Ae.tolist(), self.be.tolist()
        return out

    @classmethod
    def from_dict(cls, data: dict, *, tol: Tolerance | None = None) -> Polytope:
        for key in ("A", "b"):
            if key not in data:
                raise InvalidInputError(f"polytope dict needs key {key!r}")
        n = len(data["A"][0]) if data["A"] else None
        if n is None:
            raise InvalidInputError("polytope dict has an empty 'A'; its dimension is unknown")
        return cls(np.asarray(data["A"], float).reshape(-1, n), data["b"],
                   data.get("Ae"), data.get("be"), tol=tol)

    def __repr__(self) -> str:
        if self._empty:
            return f"Polytope(dim={self._n}, empty)"
        if self._min is not None:
            return f"Polytope(dim={self._n}, facets={len(self._min[1])}, equalities={len(self._min[3])})"
        if self._A is not None:
            return f"Polytope(dim={self._n}, rows={len(self._b)})"
        return f"Polytope(dim={self._n}, points={len(self._V)})"
