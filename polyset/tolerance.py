"""The one tolerance policy of the suite.

All inequality rows are normalized to unit Euclidean norm, ``a_i x <= b_i`` with ``||a_i||_2 = 1``,
before any decision is taken, so a slack is a Euclidean distance to the hyperplane. A slack
``s = b_i - a_i x`` is then judged against

    tol(b_i) = absolute + relative * max(1, |b_i|)

so that a set of size 1e4 is judged with the same relative care as a set of size 1. Every
predicate and every check in polyset, mpcverify and controllers takes its tolerance from a
:class:`Tolerance` (``DEFAULT`` unless the caller passes another), and results report the
tolerance they used.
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

    def same_normal(self, a1: np.ndarray, a2: np.ndarray, scale: float = 1.0) -> bool:
        """Whether unit normals ``a1``, ``a2`` are equal for a set of size ``scale``.

        Two hyperplanes with the same offset and normals ``delta`` apart drift by up to
        ``delta * scale`` within a region of radius ``scale``; that drift must stay within
        :meth:`bound`.
        """
        return bool(np.linalg.norm(a1 - a2) * max(1.0, abs(scale)) <= self.bound(scale))

    def same_normal_mask(self, A: np.ndarray, a: np.ndarray, scale: float = 1.0) -> np.ndarray:
        """Vectorized :meth:`same_normal` of every row of ``A`` against ``a``."""
        return np.linalg.norm(A - a, axis=1) * max(1.0, abs(scale)) <= self.bound(scale)

    def same_hyperplane(self, a1, b1, a2, b2) -> bool:
        """Whether ``a1 x = b1`` and ``a2 x = b2`` (unit normals) are the same hyperplane."""
        scale = max(abs(b1), abs(b2))
        return self.same_normal(a1, a2, scale) and abs(b1 - b2) <= self.bound(scale)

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
    :meth:`Tolerance.same_normal` / :meth:`Tolerance.same_hyperplane`; a pair that rounding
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
    drift = np.linalg.norm(As[1:] - As[:-1], axis=1)
    if normals_only:
        scale = max(1.0, float(np.max(np.abs(b), initial=1.0)))
        same = drift * scale <= tol.absolute + tol.relative * scale
    else:  # same_hyperplane, pair by pair, vectorized
        scale = np.maximum(1.0, np.maximum(np.abs(bs[1:]), np.abs(bs[:-1])))
        bound = tol.absolute + tol.relative * scale
        same = (drift * scale <= bound) & (np.abs(bs[1:] - bs[:-1]) <= bound)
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
