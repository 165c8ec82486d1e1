"""Feasible sets K_N, O∞ and mRPI sets against the peers, step by step, in one run.

Run: PYTHONPATH=. python bench/bench_sets.py [--kn N] [--budget S] [--cap S] [--ns 2,4,...]
[--only kn,oinf,mrpi]  (peers: pip install polytope cvxopt; pip install --no-deps pypoman ampyc)

* **K_N of the quadcopter x-subsystem** (seed tuning Q = diag(0,0,0,1), R = 50 and Q = I,
  R = 1; target O∞ of the LQR loop): per step the facets and seconds of polyset (segment
  sums, every facet certified; the certificate's own time apart), of polyset's vertex method
  (the method of the previous release), of a cdd loop (pycddlib: H -> V, pre-image of the
  vertices, V -> H), of a Qhull loop (scipy HalfspaceIntersection and ConvexHull), of
  python-polytope's projection of the lifted set and of pypoman's cdd projection. A peer
  stops at its first failure or when a step takes longer than the budget; where it stops is
  printed.
* **O∞ of a spring-mass chain against n = 2 … 40** (n/2 unit masses, unit springs, one force
  per mass, LQR Q = I, R = I, |x_i| <= 4, |u_j| <= 0.5): polyset against Gilbert-Tan loops
  on pypoman's LP, python-polytope (stopping when ``P <= new``: the new iterate is P
  intersected with more rows, so ``new <= P`` always holds and tests nothing), cddlib's and
  Qhull's redundancy removal, and ampyc's ``compute_mpi``.
* **mRPI against n** (the same chains' closed loops, W = [-0.1, 0.1]^n, ε = 1e-3):
  polyset's Raković zonotope, its RPI template polytope (200 facets) and ``mrpi_outer``
  against Qhull and cdd loops over the summed vertices of A^i W and ampyc's ``eps_min_RPI``
  (the same Algorithm 1). pypoman and python-polytope have no mRPI routine.

Every O∞/mRPI computation (ours too) runs in a forked child with a wall-clock cap and a
3 GB memory limit (``common.run_capped``): a peer that exceeds its cap is reported as
"> cap s" and not run at larger n, so the whole run is bounded. Times are CPU seconds in
the child.
Every peer's set is compared with ours by support functions (our facet normals and 64
random directions, relative to the set's size) before a difference is printed: "same" means
within 1e-6, otherwise the largest relative gap and its sign (peer larger/smaller).
The machine is shared: compare ratios within one run, not absolute times across runs.
"""

from __future__ import annotations

import argparse
import contextlib
import io
import time
import warnings

import numpy as np
from common import oinf_pypoman, run_capped, table

from controllers import Quadcopter
from mpcverify import LinearSystem, controllable_set, lqr, lqr_terminal_set, max_positive_invariant
from mpcverify.sets import mrpi_outer, mrpi_zonotope, pre_set, rpi_outer
from polyset import Polytope, Zonotope
from polyset.support import support_points

DIRS = 64


# ----------------------------------------------------------------------------- comparison
def compare(ours_A, ours_b, support_of_peer, n, seed=0, tol=1e-6) -> str:
    """'same' or the largest relative support gap (peer - ours) in our facet normals and
    random directions; ``support_of_peer(D)`` returns the peer set's support values."""
    D = np.vstack([ours_A, np.random.default_rng(seed).normal(size=(DIRS, n))])
    D = D / np.linalg.norm(D, axis=1, keepdims=True)
    h_ours, _, _ = support_points(ours_A, ours_b, D)
    h_peer = support_of_peer(D)
    scale = max(1.0, float(np.max(np.abs(h_ours))))
    gap = (h_peer - h_ours) / scale
    worst = int(np.argmax(np.abs(gap)))
    if abs(gap[worst]) <= tol:
        return "same"
    return f"DIFF {gap[worst]:+.1e}"


def h_support(A, b):
    return lambda D: support_points(A, b, D)[0]


def v_support(V):
    return lambda D: np.max(D @ np.asarray(V).T, axis=1)


class StepTimeout(Exception):
    pass


@contextlib.contextmanager
def _time_limit(seconds: float):
    """Interrupt a peer's step after ``seconds`` (SIGALRM; C code is interrupted when it
    returns to Python)."""
    import signal

    def handler(signum, frame):
        raise StepTimeout

    old = signal.signal(signal.SIGALRM, handler)
    signal.setitimer(signal.ITIMER_REAL, seconds)
    try:
        yield
    finally:
        signal.setitimer(signal.ITIMER_REAL, 0)
        signal.signal(signal.SIGALRM, old)


# ----------------------------------------------------------------------------- K_N peers
def x_subsystem(tuning):
    s = Quadcopter().subsystems()["x"]
    Q, R = ((np.diag([0.0, 0.0, 0.0, 1.0]), np.array([[50.0]])) if tuning == "seed"
            else (np.eye(4), np.eye(1)))
    K, _ = lqr(s.A, s.B, Q, R)
    return s, lqr_terminal_set(s, K).set


def _pre_vertices(system, V):
    Ainv = np.linalg.inv(system.A)
    VU = system.U.vertices
    return (V[:, None, :] - (VU @ system.B.T)[None, :, :]).reshape(-1, system.n) @ Ainv.T


def kn_cdd(system, A, b):
    """One step with pycddlib: H -> V, pre-image vertices, V -> H, + X rows."""
    import cdd

    mat = cdd.matrix_from_array(np.c_[b, -A], rep_type=cdd.RepType.INEQUALITY)
    gen = cdd.copy_generators(cdd.polyhedron_from_matrix(mat))
    V = np.array(gen.array)[:, 1:]
    P = _pre_vertices(system, V)
    vmat = cdd.matrix_from_array(np.c_[np.ones(len(P)), P], rep_type=cdd.RepType.GENERATOR)
    H = np.array(cdd.copy_inequalities(cdd.polyhedron_from_matrix(vmat)).array)
    A2, b2 = -H[:, 1:], H[:, 0]
    A2 = np.vstack([A2, system.X.A])
    b2 = np.r_[b2, system.X.b]
    mat = cdd.matrix_from_array(np.c_[b2, -A2], rep_type=cdd.RepType.INEQUALITY)
    cdd.matrix_canonicalize(mat)
    M = np.array(mat.array)
    return -M[:, 1:], M[:, 0]


def kn_qhull(system, A, b):
    """One step with Qhull: halfspace intersection, pre-image vertices, hull, + X rows."""
    from scipy.spatial import ConvexHull, HalfspaceIntersection

    c = Polytope(A, b).chebyshev_ball()[0]
    V = HalfspaceIntersection(np.c_[A, -b], c).intersections
    hull = ConvexHull(_pre_vertices(system, V))
    A2, b2 = hull.equations[:, :-1], -hull.equations[:, -1]
    A2 = np.vstack([A2, system.X.A])
    b2 = np.r_[b2, system.X.b]
    c2 = Polytope(A2, b2).chebyshev_ball()[0]
    hs = HalfspaceIntersection(np.c_[A2, -b2], c2)
    keep = np.unique(np.concatenate(hs.dual_facets)) if hs.dual_facets else np.arange(len(b2))
    return A2[keep], b2[keep]


def _lifted(system, A, b):
    n = system.n
    AB = np.hstack([system.A, system.B])
    LA = np.vstack([A @ AB, np.c_[np.zeros((len(system.U.b), n)), system.U.A],
                    np.c_[system.X.A, np.zeros((len(system.X.b), system.m))]])
    return LA, np.r_[b, system.U.b, system.X.b]


def kn_python_polytope(system, A, b):
    import polytope as pc

    LA, Lb = _lifted(system, A, b)
    with contextlib.redirect_stdout(io.StringIO()), warnings.catch_warnings():
        warnings.simplefilter("ignore")
        P = pc.projection(pc.Polytope(LA, Lb), list(range(1, system.n + 1)))
        P = pc.reduce(P)
    return P.A, P.b


def kn_pypoman(system, A, b):
    import pypoman

    LA, Lb = _lifted(system, A, b)
    n, m = system.n, system.m
    E = np.c_[np.eye(n), np.zeros((n, m))]
    proj = (E, np.zeros(n))
    V = pypoman.project_polytope(proj, (LA, Lb), method="cdd")
    Ah, bh = pypoman.compute_polytope_halfspaces(np.array(V))
    return Ah, bh


KN_PEERS = {"polyset vertex method": None, "cdd loop": kn_cdd, "Qhull loop": kn_qhull,
            "python-polytope projection": kn_python_polytope, "pypoman cdd projection": kn_pypoman}


def bench_kn(N: int, budget: float):
    for tuning in ("seed", "unit"):
        s, T = x_subsystem(tuning)
        t0 = time.perf_counter()
        ours = controllable_set(s, T, N, keep_intermediates=True, certify=False)
        wall = time.perf_counter() - t0
        cert_t = []
        for i in range(1, len(ours.intermediates)):
            from mpcverify import certify_pre_set_facets

            t1 = time.perf_counter()
            cert = certify_pre_set_facets(s, ours.intermediates[i - 1], ours.intermediates[i])
            cert_t.append((time.perf_counter() - t1, cert["certified"] == cert["facets"]))
        print(f"\nK_N of the x-subsystem, {tuning} tuning: polyset {wall:.1f} s for "
              f"K_{ours.iterations} ({ours.details['returned']}); certificates "
              f"{sum(t for t, _ in cert_t):.1f} s, all facets certified: "
              f"{all(ok for _, ok in cert_t)}")
        cols = {"step": list(range(ours.iterations + 1)),
                "facets": ours.details["facets"],
                "polyset s": [f"{t:.2f}" for t in ours.details["seconds"]],
                "certify s": ["-"] + [f"{t:.2f}" for t, _ in cert_t]}
        for label, fn in KN_PEERS.items():
            out, A, b = [], T.A, T.b
            K0 = ours.intermediates[0]
            A, b = K0.A, K0.b
            out.append("-")
            stopped = None
            for i in range(1, ours.iterations + 1):
                if stopped:
                    out.append("")
                    continue
                t1 = time.perf_counter()
                try:
                    with warnings.catch_warnings(), _time_limit(4 * budget):
                        warnings.simplefilter("ignore")
                        if fn is None:
                            P = (pre_set(s, Polytope(A, b), method="vertex") & s.X)
                            A, b = P.A, P.b
                        else:
                            A, b = fn(s, A, b)
                except ImportError:
                    stopped = "not installed"
                    out.append(stopped)
                    continue
                except StepTimeout:
                    stopped = f"stopped: step > {4 * budget:.0f} s, interrupted"
                    out.append(stopped)
                    continue
                except Exception as err:  # noqa: BLE001 - a peer failing is a result
                    stopped = f"fails ({type(err).__name__}: {str(err)[:40]})"
                    out.append(stopped)
                    continue
                dt = time.perf_counter() - t1
                ref = ours.intermediates[i]
                verdict = compare(ref.A, ref.b, h_support(A, b), s.n)
                out.append(f"{dt:.2f} {len(b)}f {verdict}")
                print(f"   {tuning} {label} step {i}: {out[-1]}", flush=True)
                if dt > budget:
                    stopped = f"stopped: step > {budget:.0f} s"
            cols[label] = out
        rows = list(zip(*cols.values()))
        table(rows, list(cols))


# ----------------------------------------------------------------------------- O∞ and mRPI
def spring_mass(n: int, Ts: float = 0.1):
    """n/2 unit masses in a chain of unit springs (walls at both ends), one force per mass."""
    from scipy.linalg import expm

    k = n // 2
    L = 2 * np.eye(k) - np.eye(k, k=1) - np.eye(k, k=-1)
    Ac = np.block([[np.zeros((k, k)), np.eye(k)], [-L, -0.1 * np.eye(k)]])
    Bc = np.vstack([np.zeros((k, k)), np.eye(k)])
    M = expm(np.block([[Ac, Bc], [np.zeros((k, 2 * k + k))]]) * Ts)
    A, B = M[:n, :n], M[:n, n:]
    X = Polytope.from_box(-4 * np.ones(n), 4 * np.ones(n))
    U = Polytope.from_box(-0.5 * np.ones(k), 0.5 * np.ones(k))
    return LinearSystem(A, B, X, U)


def oinf_python_polytope(Acl, H, h, max_iter=500):
    """Gilbert-Tan with python-polytope, stopping when ``P <= new`` (P ⊆ new, so P = new)."""
    import polytope as pc

    P = pc.reduce(pc.Polytope(H, h))
    Ak = np.eye(Acl.shape[0])
    for _ in range(max_iter):
        Ak = Ak @ Acl
        new = pc.reduce(pc.Polytope(np.vstack([P.A, H @ Ak]), np.r_[P.b, h]))
        if P <= new:
            return P.A, P.b
        P = new
    raise RuntimeError("no finite determination")


def oinf_ampyc(Acl, H, h):
    from ampyc.utils import Polytope as AmpycPolytope
    from ampyc.utils.set_computation import compute_mpi

    with contextlib.redirect_stdout(io.StringIO()), warnings.catch_warnings():
        warnings.simplefilter("ignore")
        P = compute_mpi(AmpycPolytope(A=H, b=h, lazy=True), Acl, max_iter=500)
    return P.A, P.b


def oinf_cdd(Acl, H, h, max_iter=500):
    """Gilbert-Tan with cddlib's redundancy removal (``matrix_canonicalize``) every step;
    stops when every row of the new step is redundant."""
    import cdd

    def canonical(R, r):
        mat = cdd.matrix_from_array(np.c_[r, -R], rep_type=cdd.RepType.INEQUALITY)
        _, redundant, _ = cdd.matrix_canonicalize(mat)
        M = np.array(mat.array).reshape(-1, R.shape[1] + 1)
        return -M[:, 1:], M[:, 0], redundant

    R, r, _ = canonical(H, h)
    Ak = np.eye(Acl.shape[0])
    for _ in range(max_iter):
        Ak = Ak @ Acl
        S, t = np.vstack([R, H @ Ak]), np.r_[r, h]
        R2, r2, redundant = canonical(S, t)
        if set(range(len(r), len(t))) <= set(redundant):
            return R, r
        R, r = R2, r2
    raise RuntimeError("no finite determination")


def oinf_qhull(Acl, H, h, max_iter=500):
    """Gilbert-Tan with Qhull's redundancy removal (the rows that carry a vertex of the
    halfspace intersection around the origin, interior to every iterate)."""
    from scipy.spatial import HalfspaceIntersection

    def essential(R, r):
        hs = HalfspaceIntersection(np.c_[R, -r], np.zeros(R.shape[1]))
        return np.unique(np.concatenate(hs.dual_facets))

    keep = essential(H, h)
    R, r = H[keep], h[keep]
    Ak = np.eye(Acl.shape[0])
    for _ in range(max_iter):
        Ak = Ak @ Acl
        S, t = np.vstack([R, H @ Ak]), np.r_[r, h]
        keep = essential(S, t)
        if not np.any(keep >= len(r)):
            return R, r
        R, r = S[keep], t[keep]
    raise RuntimeError("no finite determination")


# Wall-clock cap (s) per point; after a cap a peer is not run at larger n.
OINF_PEERS = {"pypoman LP loop": (oinf_pypoman, 1.0), "python-polytope loop": (oinf_python_polytope, 0.5),
              "ampyc compute_mpi": (oinf_ampyc, 1.0), "cdd loop": (oinf_cdd, 0.5),
              "Qhull loop": (oinf_qhull, 0.5)}
NS = (2, 4, 8, 16, 24, 32, 40)


def ours_oinf(Acl, H, h):
    res = max_positive_invariant(Acl, Polytope(H, h))
    return res.set.A, res.set.b, res.iterations, res.details.get("lp_count")


def compare_h(ours_A, ours_b, peer_A, peer_b, n, seed=0, tol=1e-6) -> str:
    """:func:`compare` for two H-sets, our facets' supports taken from ``ours_b`` (our rows
    are facets of a minimal representation, so ``h_ours(a_i) = b_i``), and the peer's facets
    and random directions by LPs over both."""
    R = np.random.default_rng(seed).normal(size=(DIRS, n))
    R /= np.linalg.norm(R, axis=1, keepdims=True)
    pn = np.linalg.norm(peer_A, axis=1)
    PA, pb = peer_A[pn > 0] / pn[pn > 0, None], peer_b[pn > 0] / pn[pn > 0]
    D = np.vstack([R, PA])
    h_ours = np.r_[ours_b, support_points(ours_A, ours_b, D, unit_rows=True)[0]]
    h_peer = np.r_[support_points(PA, pb, ours_A, unit_rows=True)[0],
                   support_points(PA, pb, D, unit_rows=True)[0]]
    scale = max(1.0, float(np.max(np.abs(h_ours))))
    gap = (h_peer - h_ours) / scale
    worst = int(np.argmax(np.abs(gap)))
    if not np.isfinite(gap[worst]):
        return "DIFF (unbounded)"
    return "same" if abs(gap[worst]) <= tol else f"DIFF {gap[worst]:+.1e}"


def _cell(status, value, cpu, wall, cap, t_ours=None):
    if status == "timeout":
        return f"> {cap:.0f} s"
    if status != "ok":
        return f"fails ({value})" if status == "error" else f"crashed ({value})"
    ratio = f" ({cpu / t_ours:.1f}x)" if t_ours else ""
    return f"{cpu:.2f}{ratio}"


def _warm_imports():
    """Import the peers once in the parent, so that a forked child's CPU time is the
    computation's, not the import's."""
    for module in ("cdd", "pypoman", "pypoman.lp", "polytope", "ampyc.utils",
                   "ampyc.utils.set_computation", "scipy.spatial"):
        try:
            with contextlib.redirect_stdout(io.StringIO()), warnings.catch_warnings():
                warnings.simplefilter("ignore")
                __import__(module)
        except ImportError:
            pass


def bench_oinf(ns, cap: float):
    """O∞ of the spring-mass chains: ours and every peer in a capped child process each."""
    _warm_imports()
    rows = []
    stopped: dict[str, str] = {}
    for n in ns:
        s = spring_mass(n)
        K, _ = lqr(s.A, s.B, np.eye(n), np.eye(s.m))
        Acl = s.A - s.B @ K
        Xk = s.X & s.U.inverse_affine_map(-K)
        H, h = Xk.inequalities(False)
        status, value, cpu, wall = run_capped(ours_oinf, (Acl, H, h), cap=20 * cap)
        if status != "ok":
            rows.append([n, "-", "-", _cell(status, value, cpu, wall, 20 * cap)] + ["-"] * len(OINF_PEERS))
            print("  ", " | ".join(map(str, rows[-1])), flush=True)
            continue
        A, b, index, lps = value
        row = [n, len(b), index, f"{cpu:.2f} (wall {wall:.1f})"]
        for label, (fn, share) in OINF_PEERS.items():
            if label in stopped:
                row.append(stopped[label])
                continue
            c = cap * share
            st, val, pcpu, pwall = run_capped(fn, (Acl, H, h), cap=c)
            cell = _cell(st, val, pcpu, pwall, c, cpu)
            if st == "ok":
                cell += f" {len(val[1])}r " + compare_h(A, b, *val, n)
            elif st == "timeout" or st == "crashed" or "MemoryError" in str(val):
                stopped[label] = f"(stopped at n={n}: {cell})"
            elif "ImportError" in str(val) or "ModuleNotFound" in str(val):
                stopped[label] = cell = "not installed"
            row.append(cell)
        rows.append(row)
        print("  ", " | ".join(map(str, row)), flush=True)
    print("\nO∞ of the spring-mass chain (LQR Q = I, R = I): CPU s in a child process (ratio to "
          "polyset), rows returned, set compared with ours by support functions")
    table(rows, ["n", "facets", "index", "polyset CPU s", *OINF_PEERS])


def _mrpi_vertex_loop(Acl, W: Polytope, s: int, alpha: float, reduce):
    """F(α, s) through its vertices: V <- reduce(V ⊕ A^i vert W) for i = 1 … s-1, then scaled
    by 1/(1 - α); ``reduce`` keeps the extreme points of a point set (the peer's hull)."""
    VW = W.vertices
    V = VW.copy()
    Ai = np.eye(len(Acl))
    for _ in range(1, s):
        Ai = Ai @ Acl
        V = reduce((V[:, None, :] + (VW @ Ai.T)[None, :, :]).reshape(-1, V.shape[1]))
    return V / (1.0 - alpha)


def mrpi_qhull(Acl, W: Polytope, s: int, alpha: float):
    """F(α, s) by a Qhull loop: V <- hull vertices of (V ⊕ A^i vert W), then scaled."""
    from scipy.spatial import ConvexHull

    return _mrpi_vertex_loop(Acl, W, s, alpha, lambda S: S[ConvexHull(S).vertices])


def mrpi_cdd(Acl, W: Polytope, s: int, alpha: float):
    """F(α, s) by a cdd loop: V <- cdd's irredundant generators of (V ⊕ A^i vert W)."""
    import cdd

    def generators(S):
        mat = cdd.matrix_from_array(np.c_[np.ones(len(S)), S], rep_type=cdd.RepType.GENERATOR)
        cdd.matrix_canonicalize(mat)
        return np.array(mat.array).reshape(-1, S.shape[1] + 1)[:, 1:]

    return _mrpi_vertex_loop(Acl, W, s, alpha, generators)


def mrpi_ampyc(Acl, W: Polytope, eps: float):
    from types import SimpleNamespace

    from ampyc.utils import Polytope as AmpycPolytope
    from ampyc.utils.set_computation import eps_min_RPI

    n = len(Acl)
    with contextlib.redirect_stdout(io.StringIO()), warnings.catch_warnings():
        warnings.simplefilter("ignore")
        # ampyc's convention is u = K x with A + B K: pass the closed loop, K = 0
        sysa = SimpleNamespace(A=Acl, B=np.zeros((n, 1)), W=AmpycPolytope(A=W.A, b=W.b))
        Pa, info = eps_min_RPI(sysa, np.zeros((1, n)), epsilon=eps, s_max=1000)
    return np.asarray(Pa.A), np.asarray(Pa.b), info.get("s")


def ours_mrpi(Acl, W, eps):
    t0 = time.process_time()
    F, s, alpha = mrpi_zonotope(Acl, W, eps)
    tz = time.process_time() - t0
    t0 = time.process_time()
    rpi = rpi_outer(Acl, W, eps, max_facets=200)
    tr = time.process_time() - t0
    t0 = time.process_time()
    try:
        res = mrpi_outer(Acl, W, eps)
        outer = (res.set.n_constraints, res.details.get("representation")
                 + ("" if res.converged else " (not closed)"))
    except Exception as err:  # noqa: BLE001 - reported in the table
        outer = ("-", f"raises {type(err).__name__}")
    to = time.process_time() - t0
    return ((F.center, F.generators), s, alpha, tz,
            (rpi.set.A, rpi.set.b, rpi.converged, rpi.details.get("relative_template_gap")),
            tr, outer, to)


MRPI_PEERS = ("Qhull loop F(α,s)", "cdd loop F(α,s)", "ampyc eps_min_RPI")


def bench_mrpi(ns, cap: float, eps: float = 1e-3):
    _warm_imports()
    rows = []
    stopped: dict[str, str] = {}
    for n in ns:
        sm = spring_mass(n)
        K, _ = lqr(sm.A, sm.B, np.eye(n), np.eye(sm.m))
        Acl = sm.A - sm.B @ K
        W = Polytope.from_box(-0.1 * np.ones(n), 0.1 * np.ones(n))
        st, val, cpu, wall = run_capped(ours_mrpi, (Acl, W, eps), cap=20 * cap)
        if st != "ok":
            rows.append([n, "-", "-", _cell(st, val, cpu, wall, 20 * cap)] + ["-"] * (2 + len(MRPI_PEERS)))
            print("  ", " | ".join(map(str, rows[-1])), flush=True)
            continue
        (Fc, FG), s, alpha, tz, (RA, Rb, closed, gap_t), tr, (facets, rep), to = val
        F = Zonotope(Fc, FG)
        row = [n, s, F.n_generators, f"{tz:.3f}",
               f"{tr:.2f} {len(Rb)}f " + (f"RPI gap {gap_t:.1e}" if closed else "not closed"),
               f"{to:.2f} {facets}f {rep}"]
        D = np.vstack([np.eye(n), -np.eye(n),
                       np.random.default_rng(0).normal(size=(DIRS, n))])
        D /= np.linalg.norm(D, axis=1, keepdims=True)
        hF = F.support(D)
        peers = {"Qhull loop F(α,s)": (mrpi_qhull, (Acl, W, s, alpha)),
                 "cdd loop F(α,s)": (mrpi_cdd, (Acl, W, s, alpha)),
                 "ampyc eps_min_RPI": (mrpi_ampyc, (Acl, W, eps))}
        for label, (fn, args) in peers.items():
            if label in stopped:
                row.append(stopped[label])
                continue
            pst, pval, pcpu, pwall = run_capped(fn, args, cap=cap)
            cell = _cell(pst, pval, pcpu, pwall, cap, tz)
            if pst == "ok":
                if label.startswith("ampyc"):
                    PA, pb, ps = pval
                    hp = support_points(PA, pb, D)[0]
                    cell += f" s={ps} {len(pb)}f"
                else:
                    hp = v_support(pval)(D)
                    cell += f" {len(pval)}v"
                # the same Algorithm 1: compare with the exact support of F(α, s)
                g = np.max(np.abs(hp - hF)) / np.max(hF)
                cell += " same" if g <= 1e-6 else f" DIFF {g:.1e}"
            elif pst == "timeout" or pst == "crashed" or "MemoryError" in str(pval):
                stopped[label] = f"(stopped at n={n}: {cell})"
            row.append(cell)
        rows.append(row)
        print("  ", " | ".join(map(str, row)), flush=True)
    print(f"\nmRPI of the spring-mass chain loops, W = 0.1 box, ε = {eps}: CPU s in a child "
          "process (peers: ratio to polyset's zonotope), compared with the exact support of "
          "F(α, s)")
    table(rows, ["n", "s", "generators", "zonotope F(α,s) s", "RPI template (200 facets)",
                 "mrpi_outer", *MRPI_PEERS])


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--kn", type=int, default=15)
    ap.add_argument("--budget", type=float, default=60.0, help="K_N: seconds per peer step")
    ap.add_argument("--cap", type=float, default=60.0,
                    help="O∞/mRPI: wall-clock cap per peer and point (s; some peers get half, "
                         "polyset 20 times)")
    ap.add_argument("--ns", default=",".join(map(str, NS)), help="O∞/mRPI chain sizes")
    ap.add_argument("--only", default="kn,oinf,mrpi")
    args = ap.parse_args()
    parts = args.only.split(",")
    ns = [int(v) for v in args.ns.split(",")]
    if "mrpi" in parts:
        bench_mrpi(ns, args.cap)
    if "oinf" in parts:
        bench_oinf(ns, args.cap)
    if "kn" in parts:
        bench_kn(args.kn, args.budget)


if __name__ == "__main__":
    main()
