"""The feasible set X_N of every subsystem: how it was computed, step by step, its facets
certified, its size, and 2-D projections with the terminal set and the start states."""

from __future__ import annotations

from itertools import combinations

import numpy as np

from polyset import volume
from polyset.errors import PolysetError

from .. import figures
from .base import Context, Section, register
from .layout import esc, num


def _projection_figure(system, units, term, feas, starts, label_feas: str) -> bytes:
    """Pairwise projections (at most six; the set itself in 2-D) of X_N and O∞, start states
    as points. Projections of sets with many facets go through polyset's iterative hull
    (support points), not through the vertices of the 4-D set."""
    import matplotlib.pyplot as plt

    n = system.n
    names = system.state_names
    pairs = [(0, 1)] if n == 2 else list(combinations(range(n), 2))[:6]
    cols = min(3, len(pairs))
    rows = -(-len(pairs) // cols)
    width = figures.TEXT_WIDTH_IN if cols > 1 else figures.TEXT_WIDTH_IN * 0.45
    fig, axes = plt.subplots(rows, cols, figsize=(width, 1.95 * rows + 0.35), squeeze=False)
    for ax, (i, j) in zip(axes.ravel(), pairs):
        for P, color, alpha, lab in ((feas, "tab:orange", 0.3, label_feas),
                                     (term, "tab:blue", 0.55, "terminal set O∞")):
            try:
                P.plot(ax, dims=(i, j), facecolor=color, alpha=alpha, label=lab)
            except (PolysetError, ValueError):  # an empty or unbounded projection
                pass
        if len(starts):
            S = np.asarray(starts)
            ax.plot(S[:, i], S[:, j], "k^", ms=4, label="start states")
        ax.set_xlabel(figures.label(names[i], units[i] if units else ""))
        ax.set_ylabel(figures.label(names[j], units[j] if units else ""))
    for ax in axes.ravel()[len(pairs):]:
        ax.axis("off")
    fig.tight_layout(rect=(0, 0.06 if rows == 1 else 0.035, 1, 1))
    figures._legend_below(fig, axes)
    return figures.png(fig)


_METHOD_NAMES = {
    "vertices": "triangulation of its vertices",
    "halfspaces": "Qhull's halfspace intersection",
    "facets": "facet decomposition, Lasserre 1983, with 3-D facets by Qhull",
    "exact": "exact",
}


@register
class FeasibleSets(Section):
    key = "feasible_sets"
    title = "Feasible sets X_N"
    order = 25
    requires = ("sets",)

    def compute(self, ctx: Context) -> None:
        sets = ctx.section("sets")
        self.rows = {}
        self.subsystems = sets.subsystems
        for name, s in sets.subsystems.items():
            feas = s.feasible
            try:  # facet decomposition in 4-D: no vertex enumeration of the whole set
                vol, why = volume(feas.set), None
            except PolysetError as exc:
                vol, why = None, f"not computed ({type(exc).__name__}: {exc})"
            self.rows[name] = {"details": feas.details, "volume": vol, "volume_note": why,
                               "facets": feas.set.n_constraints, "converged": feas.converged}

    def data(self) -> dict:
        out = {}
        for name, r in self.rows.items():
            d = r["details"]
            certs = d.get("certificates", [])
            out[name] = {"facets_per_step": d.get("facets"), "seconds_per_step": d.get("seconds"),
                         "methods": d.get("methods"), "returned": d.get("returned"),
                         "reason": d.get("reason"),
                         "volume": None if r["volume"] is None else r["volume"].value,
                         "volume_error": None if r["volume"] is None else r["volume"].error,
                         "volume_method": None if r["volume"] is None else r["volume"].method,
                         "volume_note": r["volume_note"],
                         "certified_per_step": [c["certified"] for c in certs],
                         "max_excess": max((c["max_excess"] for c in certs), default=None),
                         "max_gap": max((c["max_gap"] for c in certs), default=None)}
        return out

    def flowables(self, doc) -> list:
        out = [doc.heading(self.title), doc.p(
            "X_N = K_N(O∞) by K_{i+1} = Pre(K_i) ∩ X. The pre-set is the projection of the lifted "
            "set {(x, u) : A x + B u ∈ K_i, u ∈ U}, computed as {x : A x ∈ K_i ⊕ (−B U)}: for box "
            "inputs −B U is a sum of segments, and each sum keeps the facets of K_i and adds "
            "the facets of K_i's shadow along the segment (found by an iterative hull of "
            "support points), without the vertices of the growing set. Every facet of every "
            "K_i is certified against the definition: one LP over the lifted set shows the row "
            "valid for the whole projection and attained by a witness (x, u) of the lifted set. "
            "Where a step cannot be completed the table says what the set shown is.")]
        for name, r in self.rows.items():
            d = r["details"]
            certs = d.get("certificates", [])
            facets, secs = d.get("facets", []), d.get("seconds", [])
            table = [["step", "facets", "seconds", "method", "facets certified"]]
            for i, f in enumerate(facets):
                c = certs[i - 1] if 0 < i <= len(certs) else None
                table.append([str(i), str(f), f"{secs[i]:.2f}" if i < len(secs) else "",
                              d["methods"][i - 1] if 0 < i <= len(d.get("methods", [])) else
                              ("target ∩ X" if i == 0 else ""),
                              f"{c['certified']} / {c['facets']}" if c else ""])
            v = r["volume"]
            units = "·".join(u for u in self.subsystems[name].spec.state_units if u)
            vol = (f"volume {num(v.value)}{' ' + esc(units) if units else ''} (estimated "
                   f"relative error {v.relative_error:.0e}; {_METHOD_NAMES[v.method]})"
                   if v is not None else f"volume {esc(r['volume_note'])}")
            text = (f"Subsystem {esc(name)}: {esc(d.get('returned', ''))}; {r['facets']} facets; "
                    f"{vol}.")
            if d.get("reason"):
                text += f" Stopped: {esc(d['reason'])}."
            if certs:
                text += (f" Largest certificate residuals: row above the lifted set's support "
                         f"{max(c['max_excess'] for c in certs):.1e}, below it "
                         f"{max(c['max_gap'] for c in certs):.1e} (both within tolerance).")
            out += [doc.heading(f"X_N of subsystem {name}", 2), doc.p(text),
                    doc.table(table, [2, 3, 3, 4, 4])]
            sub = self.subsystems[name]
            spec = sub.spec
            label = f"X_{spec.N}" if r["converged"] else f"K_{len(facets) - 1} ⊆ X_{spec.N}"
            out.append(doc.figure(
                _projection_figure(spec.system, spec.state_units, sub.terminal.set,
                                   sub.feasible.set, list(spec.start_states), label),
                f"Subsystem {esc(name)}: {esc(label)} (orange), terminal set O∞ (blue) and the "
                f"start states (triangles)"
                f"{'' if spec.system.n == 2 else ', projections onto pairs of states'}.",
                width_frac=1.0 if spec.system.n > 2 else 0.5))
        return out
