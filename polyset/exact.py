"""Exact rational arithmetic for small polytopes: the oracle for float results.

pycddlib-standalone 3.0 bundles only cddlib's floating-point interface (there is no
``cdd.gmp`` module in that wheel), so polyset carries a small exact engine of its own in
Python ``Fraction`` arithmetic. Every float input is converted to the rational number it
represents exactly, so the answers are exact for the given floats. The engine enumerates
vertices by brute force over all ``n``-subsets of rows; it is meant for small cases
(``C(m, n)`` up to a few ten thousands), as a test oracle and as the last-resort fallback of
:func:`polyset.hv.h_to_v` when a floating-point enumeration fails its validation.
"""

from __future__ import annotations

from fractions import Fraction
from itertools import combinations
from math import comb

import numpy as np

from .errors import InvalidInputError

MAX_SUBSETS = 60_000


def to_fractions(M) -> list:
    arr = np.asarray(M, dtype=float)
    if arr.ndim == 1:
        return [Fraction(float(v)) for v in arr]
    return [[Fraction(float(v)) for v in row] for row in arr]


def solve_exact(M: list[list[Fraction]], rhs: list[Fraction]) -> list[Fraction] | None:
    """Solve the square system ``M x = rhs`` exactly; ``None`` if ``M`` is singular."""
    n = len(M)
    aug = [list(M[i]) + [rhs[i]] for i in range(n)]
    for col in range(n):
        pivot = next((r for r in range(col, n) if aug[r][col] != 0), None)
        if pivot is None:
            return None
        aug[col], aug[pivot] = aug[pivot], aug[col]
        p = aug[col][col]
        for r in range(n):
            if r != col and aug[r][col] != 0:
                f = aug[r][col] / p
                aug[r] = [a - f * c for a, c in zip(aug[r], aug[col])]
    return [aug[i][n] / aug[i][i] for i in range(n)]


def exact_vertices(A, b) -> list[tuple[Fraction, ...]]:
    """All vertices of ``{x : A x <= b}`` exactly (a bounded, full-dimensional set expected)."""
    A_q, b_q = to_fractions(A), to_fractions(b)
    m = len(A_q)
    n = len(A_q[0]) if m else 0
    if comb(m, n) > MAX_SUBSETS:
        raise InvalidInputError(
            f"exact enumeration needs C({m},{n}) = {comb(m, n)} solves; limit is {MAX_SUBSETS}"
        )
    found: set[tuple[Fraction, ...]] = set()
    for rows in combinations(range(m), n):
        x = solve_exact([A_q[i] for i in rows], [b_q[i] for i in rows])
        if x is None:
            continue
        if all(sum(a * v for a, v in zip(A_q[i], x)) <= b_q[i] for i in range(m)):
            found.add(tuple(x))
    return sorted(found)


def exact_contains(A, b, point) -> bool:
    """Exactly whether ``A point <= b``."""
    A_q, b_q, p = to_fractions(A), to_fractions(b), to_fractions(point)
    return all(sum(a * v for a, v in zip(row, p)) <= bi for row, bi in zip(A_q, b_q))


def exact_facet_rows(A, b) -> list[int]:
    """Indices of the rows of ``A x <= b`` that define facets, exactly (bounded, full-dim).

    A row is a facet when the vertices lying exactly on it affinely span dimension ``n - 1``;
    of several identical rows (after exact scaling) only the first is reported.
    """
    A_q, b_q = to_fractions(A), to_fractions(b)
    V = exact_vertices(A, b)
    n = len(A_q[0])
    facets, seen = [], set()
    for i, (row, bi) in enumerate(zip(A_q, b_q)):
        on = [v for v in V if sum(a * x for a, x in zip(row, v)) == bi]
        if len(on) < n:
            continue
        diffs = [[x - y for x, y in zip(v, on[0])] for v in on[1:]]
        if _rank(diffs) != n - 1:
            continue
        key = frozenset(on)
        if key not in seen:
            seen.add(key)
            facets.append(i)
    return facets


def _rank(rows: list[list[Fraction]]) -> int:
    M = [list(r) for r in rows]
    rank, ncol = 0, len(M[0]) if M else 0
    for col in range(ncol):
        pivot = next((r for r in range(rank, len(M)) if M[r][col] != 0), None)
        if pivot is None:
            continue
        M[rank], M[pivot] = M[pivot], M[rank]
        for r in range(len(M)):
            if r != rank and M[r][col] != 0:
                f = M[r][col] / M[rank][col]
                M[r] = [a - f * c for a, c in zip(M[r], M[rank])]
        rank += 1
    return rank
