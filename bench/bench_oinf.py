"""O_inf of the quadcopter subsystems and of MPT3's double integrator, against the same
Gilbert-Tan iteration built from peer primitives (same inputs, sets compared).

Run: python bench/bench_oinf.py
"""

from __future__ import annotations

import numpy as np
from common import median_time, oinf_pypoman, table

from controllers import Quadcopter
from mpcverify import LinearSystem, lqr, lqr_terminal_set, max_positive_invariant
from polyset import Polytope
from reports.quadcopter_config import builtin_tunings

REGULATOR_TUNING = builtin_tunings()["regulator"]  # from the built-in TOML


def constraint_rows(system, K):
    Xk = system.X & system.U.inverse_affine_map(-K)
    return Xk.A, Xk.b


def peer_polytope(Acl, H, h, max_iter=200):
    """Gilbert-Tan with python-polytope: stack H Acl^k, reduce each iteration."""
    import polytope as pc

    P = pc.reduce(pc.Polytope(H, h))
    Ak = np.eye(Acl.shape[0])
    for _ in range(max_iter):
        Ak = Ak @ Acl
        new = pc.reduce(pc.Polytope(np.vstack([P.A, H @ Ak]), np.r_[P.b, h]))
        # new is P with more rows, so new <= P always holds: the test that decides is P <= new
        if P <= new:
            return P
        P = new
    return P


def peer_pypoman_dd(Acl, H, h, max_iter=200):
    """Gilbert-Tan as a pypoman user writes it: stack H Acl^k, reduce through cdd (H -> V -> H)."""
    import pypoman

    R, r = H.copy(), h.copy()
    Ak = np.eye(Acl.shape[0])
    for _ in range(max_iter):
        Ak = Ak @ Acl
        V = pypoman.compute_polytope_vertices(np.vstack([R, H @ Ak]), np.r_[r, h])
        Rn, rn = pypoman.compute_polytope_halfspaces(V)
        if len(rn) == len(r) and Polytope(Rn, rn) == Polytope(R, r):
            return R, r
        R, r = Rn, rn
    return R, r


def peer_ampyc(Acl, H, h):
    """ampyc's own ``compute_mpi`` (``pip install --no-deps ampyc``; it prints its progress)."""
    import contextlib
    import io

    from ampyc.utils import Polytope as AmpycPolytope
    from ampyc.utils.set_computation import compute_mpi

    with contextlib.redirect_stdout(io.StringIO()):
        return compute_mpi(AmpycPolytope(A=H, b=h, lazy=True), Acl, max_iter=200)


def cases():
    quad = Quadcopter()
    subs = quad.subsystems()
    for name in ("x", "y", "z", "yaw"):
        s = subs[name]
        yield f"{name} (Q=I, R=1)", s, np.eye(s.n), np.eye(1)
        Q, R, _ = REGULATOR_TUNING[name]
        yield f"{name} (seed)", s, Q, np.atleast_2d(R)
    di = LinearSystem(np.array([[1.0, 1.0], [0.0, 1.0]]), np.array([[1.0], [0.5]]),
                      Polytope.from_box([-5, -5], [5, 5]), Polytope.from_box([-1], [1]))
    yield "MPT3 double integrator", di, np.eye(2), np.eye(1)


def main():
    rows = []
    for label, s, Q, R in cases():
        K, _ = lqr(s.A, s.B, Q, R)
        res = lqr_terminal_set(s, K)
        whole = median_time(lambda: lqr_terminal_set(s, K), repeats=9)
        H, h = constraint_rows(s, K)
        Acl = s.A - s.B @ K
        # The peers' inputs exactly: (A_cl, H, h) in, the set out (ours also minimal).
        ours = median_time(lambda: max_positive_invariant(Acl, Polytope(H, h)), repeats=9)
        row = [label, res.set.n_constraints, res.iterations, res.details["lp_count"],
               f"{whole * 1e3:.2f}", f"{ours * 1e3:.2f}"]
        try:
            t = median_time(lambda: oinf_pypoman(Acl, H, h), repeats=3)
            Rp, rp = oinf_pypoman(Acl, H, h)
            row += [f"{t * 1e3:.1f}", f"{t / ours:.1f}x", "yes" if Polytope(Rp, rp) == res.set else "NO"]
        except ImportError:
            row += ["-", "-", "-"]
        except RuntimeError as err:   # the peer's loop did not determine the set
            row += [str(err), "-", "-"]
        try:
            Rd, rd = peer_pypoman_dd(Acl, H, h)
            t = median_time(lambda: peer_pypoman_dd(Acl, H, h), repeats=3)
            row += [f"{t * 1e3:.1f}", f"{t / ours:.1f}x", "yes" if Polytope(Rd, rd) == res.set else "NO"]
        except ImportError:
            row += ["-", "-", "-"]
        except Exception as err:  # noqa: BLE001 - a peer failing is a result of the benchmark
            row += [f"fails ({type(err).__name__})", "-", "-"]
        try:
            t = median_time(lambda: peer_polytope(Acl, H, h), repeats=3)
            Pp = peer_polytope(Acl, H, h)
            row += [f"{t * 1e3:.1f}", f"{t / ours:.1f}x", "yes" if Polytope(Pp.A, Pp.b) == res.set else "NO"]
        except ImportError:
            row += ["-", "-", "-"]
        try:
            import warnings

            with warnings.catch_warnings():
                warnings.simplefilter("ignore")
                Pa = peer_ampyc(Acl, H, h)
                t = median_time(lambda: peer_ampyc(Acl, H, h), repeats=3)
            row += [f"{t * 1e3:.1f}", f"{t / ours:.1f}x", "yes" if Polytope(Pa.A, Pa.b) == res.set else "NO"]
        except ImportError:
            row += ["-", "-", "-"]
        except Exception as err:  # noqa: BLE001 - a peer failing is a result of the benchmark
            row += [f"fails ({type(err).__name__})", "-", "-"]
        rows.append(row)
    print("Maximal positive invariant set of the LQR closed loop, median ms")
    print("polyset: lqr_terminal_set(system, K) builds X and U's pre-image itself; the ratios use")
    print("max_positive_invariant(A_cl, Polytope(H, h)), the peers' inputs exactly.")
    table(rows, ["case", "facets", "iter", "LPs", "lqr_terminal_set", "polyset",
                 "pypoman-LP loop", "ratio", "same",
                 "pypoman-DD loop", "ratio", "same", "polytope loop", "ratio", "same",
                 "ampyc compute_mpi", "ratio", "same"])


if __name__ == "__main__":
    main()
