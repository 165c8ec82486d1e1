"""Matplotlib figures of an analysis (returned as PNG bytes for the PDF)."""

from __future__ import annotations

import io
from itertools import combinations

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402


def _png(fig) -> bytes:
    buf = io.BytesIO()
    fig.savefig(buf, format="png", dpi=130, bbox_inches="tight")
    plt.close(fig)
    return buf.getvalue()


def set_figure(sub: dict) -> bytes:
    """Terminal and (computed) feasible set: the set itself in 2-D, pairwise projections else."""
    system = sub["system"]
    n = system.n
    names = system.state_names
    pairs = [(0, 1)] if n == 2 else [p for p in combinations(range(n), 2)][:6]
    cols = min(3, len(pairs))
    rows = -(-len(pairs) // cols)
    fig, axes = plt.subplots(rows, cols, figsize=(3.6 * cols, 3.0 * rows), squeeze=False)
    feas, term = sub["feasible"].set, sub["terminal"].set
    for ax, (i, j) in zip(axes.ravel(), pairs):
        try:
            feas.plot(ax, dims=(i, j), facecolor="tab:orange", alpha=0.3,
                      label=f"K_{sub['feasible'].iterations} ⊆ X_{sub['N']}")
        except Exception:  # noqa: BLE001 - an unbounded or empty projection is skipped
            pass
        term.plot(ax, dims=(i, j), facecolor="tab:blue", alpha=0.5, label="terminal set O∞")
        ax.set_xlabel(names[i])
        ax.set_ylabel(names[j])
        ax.grid(alpha=0.3)
    for ax in axes.ravel()[len(pairs):]:
        ax.axis("off")
    axes[0, 0].legend(fontsize=7, loc="best")
    fig.suptitle(f"subsystem {sub['name']}: sets (projections)")
    return _png(fig)


def closed_loop_figure(sub: dict) -> bytes:
    system = sub["system"]
    fig, axes = plt.subplots(1, 2, figsize=(10, 3.2))
    Ts = system.Ts or 1.0
    for variant, d in sub["variants"].items():
        for run in d["runs"]:
            X, U = run["x"], run["u"]
            t = np.arange(len(X)) * Ts
            axes[0].plot(t, X[:, -1], label=f"{system.state_names[-1]} ({variant}, "
                         f"settles {run['settling_time_s']:.1f} s)")
            if system.n == 4:
                axes[0].plot(t, X[:, 1], "--", label=f"{system.state_names[1]} ({variant})")
            axes[1].step(np.arange(len(U)) * Ts, U[:, 0], where="post", label=variant)
    for ax, S, title in ((axes[0], system.X, "states"), (axes[1], system.U, "input")):
        if title == "input":
            lo, hi = S.bounding_box()
            for v in (lo[0], hi[0]):
                ax.axhline(v, color="r", lw=0.8, ls=":")
        ax.set_title(title)
        ax.set_xlabel("t [s]")
        ax.grid(alpha=0.3)
        ax.legend(fontsize=7)
    if system.n == 4:
        for v in (-0.035, 0.035):
            axes[0].axhline(v, color="r", lw=0.8, ls=":")
    fig.suptitle(f"subsystem {sub['name']}: regulation from the start states")
    return _png(fig)


def path_figure(plant: dict) -> bytes:
    fig = plt.figure(figsize=(11, 3.6))
    for k, (label, log) in enumerate(plant["flights"].items()):
        ax = fig.add_subplot(1, 3, k + 1, projection="3d")
        ax.plot(log.ref[:, 0], log.ref[:, 1], log.ref[:, 2], "k:", lw=0.8, label="reference")
        ax.plot(log.x[:, 9], log.x[:, 10], log.x[:, 11], lw=1.2, label=label)
        ax.set_title(label, fontsize=9)
        ax.set_xlabel("x [m]")
        ax.set_ylabel("y [m]")
        ax.set_zlabel("z [m]")
    return _png(fig)


def states_inputs_figure(plant: dict) -> bytes:
    quad = plant["quad"]
    fig, axes = plt.subplots(2, 3, figsize=(11, 5), sharex="col")
    for k, (label, log) in enumerate(plant["flights"].items()):
        t = log.t
        axes[0, k].plot(t, log.x[:, 3], label="roll α")
        axes[0, k].plot(t, log.x[:, 4], label="pitch β")
        for v in (-0.035, 0.035):
            axes[0, k].axhline(v, color="r", ls=":", lw=0.8)
        axes[0, k].set_title(label, fontsize=9)
        axes[0, k].legend(fontsize=7)
        for i in range(4):
            axes[1, k].step(t[:-1], log.u[:, i], where="post", lw=0.8, label=f"u{i + 1}")
        for v in (quad.p.u_min, quad.p.u_max):
            axes[1, k].axhline(v, color="r", ls=":", lw=0.8)
        axes[1, k].set_xlabel("t [s]")
        axes[1, k].legend(fontsize=6, ncol=2)
    axes[0, 0].set_ylabel("angle [rad]")
    axes[1, 0].set_ylabel("rotor command")
    return _png(fig)


def tracking_steps_figure(steps: dict) -> bytes:
    """The tracking task per subsystem: output against its reference (top), the other states
    with their bounds in X where finite (middle), and the input against U (bottom)."""
    names = list(steps)
    fig, axes = plt.subplots(3, len(names), figsize=(12, 6.4), sharex=True, squeeze=False)
    for k, name in enumerate(names):
        run = steps[name]
        system = run["system"]
        Ts = system.Ts or 1.0
        X, U = run["x"], run["u"]
        t = np.arange(len(X)) * Ts
        out = run["output_index"]
        ax = axes[0, k]
        ax.plot(t, X[:, out], label=system.state_names[out])
        ax.axhline(run["reference"], color="k", ls="--", lw=0.8, label="reference")
        ax.axvline(run["settling_time_s"], color="g", ls=":", lw=0.8,
                   label=f"settles {run['settling_time_s']:.1f} s")
        ax.set_title(f"{name}: step to {run['reference']:.3g}", fontsize=9)
        ax.legend(fontsize=6)
        lo, hi = system.X.bounding_box()
        ax = axes[1, k]
        for i in range(system.n):
            if i == out:
                continue
            line, = ax.plot(t, X[:, i], lw=0.9, label=system.state_names[i])
            for v in (lo[i], hi[i]):
                if np.isfinite(v):
                    ax.axhline(v, color=line.get_color(), ls=":", lw=0.8)
        ax.legend(fontsize=6)
        ax = axes[2, k]
        ulo, uhi = system.U.bounding_box()
        ax.step(t[:-1], U[:, 0], where="post", lw=0.9, label=system.input_names[0])
        for v in (ulo[0], uhi[0]):
            ax.axhline(v, color="r", ls=":", lw=0.8)
        ax.set_xlabel("t [s]")
        ax.legend(fontsize=6)
    axes[0, 0].set_ylabel("output")
    axes[1, 0].set_ylabel("other states")
    axes[2, 0].set_ylabel("input")
    fig.suptitle("Tracking task (seed Table 2 tunings), linear subsystem models; dotted: limits",
                 fontsize=10)
    return _png(fig)
