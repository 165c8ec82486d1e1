"""The one tolerance policy of the suite.

All inequality rows are normalized to unit Euclidean norm, ``a_i x <= b_i`` with ``||a_i||_2 = 1``,
before any decision is taken, so a slack is a Euclidean distance to the hyperplane. A slack
``s = b_i - a_i x`` is then judged against

    tol(b_i) = absolute + relative * max(1, |b_i|)

so that a set of size 1e4 is judged with the same relative care as a set of size 1. Every
predicate and every check in polyset, mpcverify and controllers takes its tolerance from a
:class:`Tolerance` (``DEFAULT`` unless the caller passes another), and results report the
tolerance they used.

What a row-wise tolerance means geometrically: a point is accepted when it violates no row by
more than ``tol``, which is within ``tol`` of the set only where the violated facets meet at a
wide angle. Near a vertex where two facets meet at a small angle ``θ`` (a sliver, an acute
corner), an accepted point can lie about ``tol / sin(θ/2)`` away from the set. A set that is
thinner than ``tol`` in some direction is lower-dimensional to tolerance and is represented
with an equality through its vertices' affine hull (see :mod:`polyset.redundancy`).
"""

from __future__ import annotations

from dataclasses import asdict, dataclass

import numpy as np

from .errors import InvalidInputError


@dataclass(frozen=True)
class Tolerance:
    """Absolute and relative parts of the slack tolerance on unit-normalized rows.

    ``absolute``  distance below which two hyperplanes / a point and a hyperplane coincide.
    ``relative``  fraction of the offset ``|b|`` added to ``absolute`` for large sets.
    ``lp``        primal/dual feasibility tolerance asked of the LP solvers (must be smaller
                  than ``absolute`` so that solver answers can be re-verified against it).
    """

    absolute: float = 1e-8
    relative: float = 1e-9
    lp: float = 1e-10

    def __post_init__(self) -> None:
        for name in ("absolute", "relative", "lp"):
            value = getattr(self, name)
            if not np.isfinite(value) or value < 0:
                raise InvalidInputError(f"tolerance {name} must be finite and >= 0, got {value}")
        if self.lp > self.absolute:
            raise InvalidInputError(
                f"LP tolerance {self.lp} must not exceed the absolute tolerance {self.absolute}"
            )

    def bound(self, scale: float | np.ndarray = 1.0) -> np.ndarray | float:
        """Tolerance on a slack whose row has offset ``scale`` (after row normalization)."""
        if isinstance(scale, (float, int, np.floating)):
            return self.absolute + self.relative * max(1.0, abs(float(scale)))
        return self.absolute + self.relative * np.maximum(1.0, np.abs(scale))

    def same_normal_mask(self, A1, A2, scale=1.0) -> np.ndarray:
        """Whether unit normals are equal for a set of size ``scale``, row by row.

        Two hyperplanes with the same offset and normals ``delta`` apart drift by up to
        ``delta * scale`` within a region of radius ``scale``; that drift must stay within
        :meth:`bound`. ``A1``, ``A2`` are rows (or one row, broadcast); ``scale`` is one
        number or one per row.
        """
        D = np.atleast_2d(np.subtract(A1, A2))
        drift2 = np.einsum("ij,ij->i", D, D)
        if np.ndim(scale) == 0:  # one scale: one threshold (the common case, kept cheap)
            limit = self.bound(float(scale)) / max(1.0, abs(float(scale)))
            return drift2 <= limit * limit
        return np.sqrt(drift2) * np.maximum(1.0, np.abs(scale)) <= self.bound(np.asarray(scale, float))

    def same_hyperplane_mask(self, A1, b1, A2, b2) -> np.ndarray:
        """Whether ``a1 x = b1`` and ``a2 x = b2`` (unit normals) are the same hyperplane,
        row by row: the same normal and offsets within :meth:`bound`, both on the scale of
        the larger offset."""
        scale = np.maximum(np.abs(b1), np.abs(b2))
        return self.same_normal_mask(A1, A2, scale) & (np.abs(np.subtract(b1, b2)) <= self.bound(scale))

    def same_hyperplane(self, a1, b1, a2, b2) -> bool:
        """:meth:`same_hyperplane_mask` for one pair."""
        return bool(self.same_hyperplane_mask(a1, b1, a2, b2).all())

    def as_dict(self) -> dict[str, float]:
        return asdict(self)


DEFAULT = Tolerance()


def resolve(tol: Tolerance | None) -> Tolerance:
    """Return ``tol`` or the default policy."""
    return DEFAULT if tol is None else tol


def group_equal_rows(A: np.ndarray, b: np.ndarray, tol: Tolerance | None = None,
                     normals_only: bool = False) -> np.ndarray:
    """Group label per row: rows with the same unit normal (and offset unless
    ``normals_only``) under the policy share a label. Sort-based, ``O(m log m)``.

    Rows are sorted by their rounded coefficients and neighbours compared with
    :meth:`Tolerance.same_normal_mask` / :meth:`Tolerance.same_hyperplane_mask`; a pair that rounding
    separates stays in two groups, which callers must tolerate (a duplicate row is still a
    correct description, and redundancy removal drops it).
    """
    tol = resolve(tol)
    m = len(b)
    labels = np.arange(m)
    if m <= 1:
        return labels
    keys = np.round(A if normals_only else np.column_stack([A, b]), 7)
    order = np.lexsort(keys.T[::-1])
    As, bs = A[order], b[order]
    if normals_only:  # neighbours in the sorted order, on the scale of the whole set
        same = tol.same_normal_mask(As[1:], As[:-1], float(np.max(np.abs(b), initial=1.0)))
    else:
        same = tol.same_hyperplane_mask(As[1:], bs[1:], As[:-1], bs[:-1])
    new_group = np.ones(m, bool)
    new_group[1:] = ~same
    group = np.cumsum(new_group) - 1  # group number along the sorted order
    starts = np.flatnonzero(new_group)  # sorted position of each group's first row
    labels[order] = order[starts][group]
    return labels


def normalize_rows(A: np.ndarray, b: np.ndarray, tol: Tolerance | None = None):
    """Scale every row of ``A x <= b`` to unit norm.

    Returns ``(A_n, b_n, zero_rows)`` where ``zero_rows`` flags rows whose normal vanishes
    (exactly, or below 1e-300 where dividing would overflow; a row of norm 1e-8 is a
    legitimate constraint that normalization makes well-scaled). Zero rows are left unscaled
    for the caller to judge (``0 <= b_i`` is trivially true, or the set is empty).
    """
    norms = np.linalg.norm(A, axis=1)
    zero = norms <= 1e-300
    scale = np.where(zero, 1.0, norms)
    return A / scale[:, None], b / scale, zero
