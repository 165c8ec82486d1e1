"""polyset against peer libraries on the same seeded random polytopes.

Run: python bench/bench_polyset.py   (peers: pip install polytope cvxopt; pip install --no-deps pypoman)
Prints medians (ms) and ratios peer/ours; every peer result is compared with ours as a set.
"""

from __future__ import annotations

import numpy as np
from common import median_time, table

from polyset import Polytope, minkowski_sum, pontryagin_difference, project


def random_h(n, m, seed):
    rng = np.random.default_rng(seed)
    N = rng.normal(size=(m, n))
    N /= np.linalg.norm(N, axis=1, keepdims=True)
    b = rng.uniform(0.5, 1.5, size=m)
    A = np.vstack([N, np.eye(n), -np.eye(n)])
    return A, np.r_[b, 2 * np.ones(2 * n)]


def main():
    try:
        import polytope as pc
    except ImportError:
        pc = None
    try:
        import pypoman
    except ImportError:
        pypoman = None
    rows = []
    for n, m in [(2, 10), (2, 50), (3, 20), (3, 100), (4, 50), (4, 200), (5, 50), (6, 40),
                 (2, 1000), (3, 1000), (4, 500)]:
        A, b = random_h(n, m, seed=n * 1000 + m)
        ours = median_time(lambda: Polytope(A, b)._minimal())
        P = Polytope(A, b)
        facets = P.n_constraints
        row = [f"{n}D/{len(b)} rows", facets, f"{ours * 1e3:.2f}"]
        correct = []  # times of the peers whose set is ours
        if pc is not None:
            t = median_time(lambda: pc.reduce(pc.Polytope(A, b)), repeats=3)
            R = pc.reduce(pc.Polytope(A, b))
            same = Polytope(R.A, R.b) == P
            correct += [t] if same else []
            row += [f"{t * 1e3:.2f}", f"{t / ours:.1f}x", "yes" if same else "NO"]
        else:
            row += ["-", "-", "-"]
        if pypoman is not None:
            # pypoman has no redundancy removal: its path is H -> V -> H through cdd
            def via_pypoman():
                V = pypoman.compute_polytope_vertices(A, b)
                return pypoman.compute_polytope_halfspaces(V)

            t = median_time(via_pypoman, repeats=3)
            Ah, bh = via_pypoman()
            same = Polytope(Ah, bh) == P
            correct += [t] if same else []
            row += [f"{t * 1e3:.2f}", f"{t / ours:.1f}x", "yes" if same else "NO"]
        else:
            row += ["-", "-", "-"]
        row += [f"{min(correct) / ours:.1f}x" if correct else "-"]
        rows.append(row)
    print("Minimal H-representation (redundancy removal), median ms")
    table(rows, ["case", "facets", "polyset", "polytope", "ratio", "same", "pypoman(H-V-H)",
                 "ratio", "same", "vs fastest correct peer"])

    print("\nConversions and operations (ours; peers where they have the operation), median ms")
    print("case, vertices, H->V, V->H, P+box, P-box, proj 2D | pypoman H->V, ratio | "
          "polytope proj, ratio, same")
    for n, m in [(2, 20), (3, 40), (4, 40), (5, 30)]:
        A, b = random_h(n, m, seed=7 * n + m)
        P = Polytope(A, b)
        P._minimal()
        t_hv = median_time(lambda: Polytope._from_minimal(P.A, P.b, P.Ae, P.be, None).vertices)
        V = P.vertices
        t_vh = median_time(lambda: Polytope.from_vertices(V).A)
        Q = Polytope.from_box(-0.1 * np.ones(n), 0.1 * np.ones(n))
        t_sum = median_time(lambda: minkowski_sum(P, Q).A, repeats=3)
        t_diff = median_time(lambda: pontryagin_difference(P, Q).A, repeats=3)
        t_proj = median_time(lambda: project(Polytope(A, b), [0, 1]).A, repeats=3)
        row = [f"{n}D/{len(b)} rows", len(V), f"{t_hv * 1e3:.2f}", f"{t_vh * 1e3:.2f}",
               f"{t_sum * 1e3:.2f}", f"{t_diff * 1e3:.2f}", f"{t_proj * 1e3:.2f}"]
        if pypoman is not None:
            t = median_time(lambda: pypoman.compute_polytope_vertices(P.A, P.b), repeats=3)
            row += [f"{t * 1e3:.2f}", f"{t / t_hv:.2f}x"]
        if pc is not None:
            t = median_time(lambda: pc.projection(pc.Polytope(A, b), [1, 2]), repeats=3)
            R = pc.projection(pc.Polytope(A, b), [1, 2])
            same = Polytope(R.A, R.b) == project(Polytope(A, b), [0, 1])
            row += [f"{t * 1e3:.2f}", f"{t / t_proj:.1f}x", "yes" if same else "NO"]
        print(", ".join(str(c) for c in row), flush=True)


if __name__ == "__main__":
    main()
