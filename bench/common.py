"""Shared timing helpers for the benchmarks (medians over repeats, one run, one machine)."""

from __future__ import annotations

import statistics
import time


def median_time(fn, repeats: int = 7, warmup: int = 1) -> float:
    for _ in range(warmup):
        fn()
    times = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        fn()
        times.append(time.perf_counter() - t0)
    return statistics.median(times)


def table(rows, headers):
    widths = [max(len(str(h)), *(len(str(r[i])) for r in rows)) for i, h in enumerate(headers)]
    line = "  ".join(str(h).rjust(w) for h, w in zip(headers, widths))
    print(line)
    print("-" * len(line))
    for r in rows:
        print("  ".join(str(c).rjust(w) for c, w in zip(r, widths)))


def run_capped(fn, args=(), cap: float = 60.0, memory_gb: float = 3.0):
    """Run ``fn(*args)`` in a forked child with a wall-clock cap and a memory limit.

    Returns ``(status, value, cpu, wall)``: ``status`` is ``"ok"`` (``value`` is what ``fn``
    returned, ``cpu`` its CPU seconds in the child), ``"timeout"`` (the child was killed after
    ``cap`` s), ``"error"`` (``value`` names the exception) or ``"crashed"`` (the child died,
    e.g. out of memory). A peer that hangs in C code cannot hang the benchmark.
    """
    import multiprocessing as mp
    import resource

    ctx = mp.get_context("fork")
    recv, send = ctx.Pipe(duplex=False)

    def child():
        limit = int(memory_gb * 2**30)
        resource.setrlimit(resource.RLIMIT_AS, (limit, limit))
        t0, c0 = time.perf_counter(), time.process_time()
        try:
            out = ("ok", fn(*args))
        except BaseException as err:  # noqa: BLE001 - reported to the parent as a result
            out = ("error", f"{type(err).__name__}: {str(err)[:60]}")
        try:
            send.send((*out, time.process_time() - c0, time.perf_counter() - t0))
        except BaseException as err:  # noqa: BLE001 - e.g. an unpicklable result
            send.send(("error", f"result not sent ({type(err).__name__})",
                       time.process_time() - c0, time.perf_counter() - t0))

    proc = ctx.Process(target=child, daemon=True)
    t0 = time.perf_counter()
    proc.start()
    send.close()
    if recv.poll(cap):
        try:
            status, value, cpu, wall = recv.recv()
        except EOFError:
            status, value, cpu, wall = "crashed", f"exit code {proc.exitcode}", None, None
        proc.join(5)
        if proc.is_alive():
            proc.kill()
    else:
        proc.kill()
        status, value, cpu, wall = "timeout", None, None, time.perf_counter() - t0
    proc.join()
    return status, value, cpu, wall


def oinf_pypoman(Acl, H, h, max_iter=500):
    """Gilbert-Tan on pypoman's LP (cvxopt), the peer loop of ``bench_oinf.py`` and
    ``bench_sets.py``: one LP per new row, as in ours; raises when ``max_iter`` steps do not
    determine the set (never returns an unfinished one)."""
    import numpy as np
    from pypoman.lp import solve_lp

    R, r = H.copy(), h.copy()
    Ak = np.eye(Acl.shape[0])
    for _ in range(max_iter):
        Ak = Ak @ Acl
        added = False
        for a, beta in zip(H @ Ak, h):
            x = solve_lp(-a, np.vstack([R, a]), np.r_[r, beta + 1.0])
            if a @ x > beta + 1e-8:
                R, r = np.vstack([R, a]), np.r_[r, beta]
                added = True
        if not added:
            return R, r
    raise RuntimeError("no finite determination")
