"""From the entries of all sections to what a reader acts on: findings, the matrix, passes.

* A **finding** is one distinct shortfall: the failing (or inconclusive) entries of one
  section that share an assumption and a design (a campaign's criteria count as one
  assumption, "the closed loop"), across subsystems and cases. It carries the worst
  counterexample with named states, the margins in their own units, the consequence and the
  fix where the suite knows one.
* The **matrix** crosses assumptions (rows) with subsystems (columns); a cell shows the
  verdict of every design checked there.
* The **passes** are grouped the same way as findings, one appendix row per group.

Every entry lands in exactly one finding or one pass group.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from .sections.base import Entry, design_label, design_short, explanation
from .sections.layout import named_vector, num

STATE_KEYS = {"x", "x0", "state", "initial_state", "x_next", "x_s", "x_hat"}
INPUT_KEYS = {"u", "input", "u_s"}
CAMPAIGN_PREFIXES = ("campaign.", "nonlinear_campaign.", "robust_campaign.")
SYMBOL = {"pass": "✓", "fail": "✗", "inconclusive": "?"}


def family(assumption: str) -> str:
    """Campaign criteria form one family (the closed loop); every other assumption its own."""
    for p in CAMPAIGN_PREFIXES:
        if assumption.startswith(p):
            return p.rstrip(".")
    return assumption


def _is_campaign(e: Entry) -> bool:
    return family(e.assumption) != e.assumption


def failures_of(e: Entry) -> int | None:
    """Failing trajectories of a campaign entry (from its details), else None."""
    d = e.check.details
    if "failures" in d:
        return int(d["failures"])
    if "failure_rate" in d and "trajectories" in d:
        return int(round(float(d["failure_rate"]) * int(d["trajectories"])))
    return None


def format_counterexample(e: Entry, limit: int = 520) -> str:
    """The counterexample of ``e`` in the reader's terms: state vectors with names and units."""
    cex = e.check.counterexample
    if not cex:
        return e.check.details.get("reason", "") if e.verdict != "pass" else ""
    parts = []
    long_state = any(k == "state" and np.size(v) > 6 for k, v in cex.items())
    for k, v in cex.items():
        if k in ("initial_state", "x0") and long_state:
            continue  # a long start vector: it is in the JSON, to replay; the row shows the state
        if k in ("confirmed", "replayed") and v is True:
            continue
        if k in e.labels:
            names, units = e.labels[k]
            text = named_vector(v, names, units)
        elif k in STATE_KEYS and e.names and np.size(v) == len(e.names):
            text = named_vector(v, e.names, e.units)
        elif k in INPUT_KEYS and e.input_names and np.size(v) == len(e.input_names):
            text = named_vector(v, e.input_names, e.input_units)
        elif isinstance(v, (list, tuple, np.ndarray)):
            try:
                arr = np.asarray(v, float).ravel()
                text = "[" + ", ".join(num(a) for a in arr[:12]) + (", …" if arr.size > 12 else "") + "]"
            except (TypeError, ValueError):
                text = str(v)
        else:
            text = num(v) if isinstance(v, (int, float, np.number)) and not isinstance(v, bool) else str(v)
        key = {"x": "at x", "x0": "start", "initial_state": "start", "state": "state"}.get(k, k)
        parts.append(f"{key}: {text}")
    out = "; ".join(parts)
    return out if len(out) <= limit else out[: limit - 1] + "…"


@dataclass
class Finding:
    verdict: str
    section: str
    family: str
    design: str | None
    entries: list[Entry] = field(default_factory=list)

    @property
    def worst(self) -> Entry:
        fails = [e for e in self.entries if e.verdict == self.verdict]
        if _is_campaign(fails[0]):
            return max(fails, key=lambda e: failures_of(e) or 0)
        finite = [e for e in fails if np.isfinite(e.check.margin)]
        return min(finite, key=lambda e: e.check.margin) if finite else fails[0]

    def title(self) -> str:
        if self.family in ("campaign", "nonlinear_campaign", "robust_campaign"):
            where = {"campaign": "linear model", "nonlinear_campaign": "nonlinear plant",
                     "robust_campaign": "nonlinear plant, robust design"}[self.family]
            return f"closed-loop campaign ({where})"
        ex = explanation(self.family)
        return ex.title if ex else self.entries[0].check.details.get("statement", self.family)

    def margins(self, model) -> str:
        """Per subsystem (and case) the margin in its units, or the campaign's failure counts."""
        parts = []
        if len(self.entries) > 6 and all(_is_campaign(e) for e in self.entries):
            # many cases: failing/total summed per subsystem and criterion
            agg: dict = {}
            for e in self.entries:
                crit = e.assumption.split(".", 1)[1].replace("_", " ")
                k, n = failures_of(e) or 0, int(e.check.details.get("trajectories", 0))
                a = agg.setdefault((e.subsystem, crit), [0, 0, 0])
                a[0], a[1], a[2] = a[0] + k, a[1] + n, a[2] + 1
            return ", ".join(f"{sub}: {crit} {k}/{n}" + (f" over {c} cases" if c > 1 else "")
                             for (sub, crit), (k, n, c) in agg.items())
        for e in self.entries:
            where = e.subsystem + (f" {e.case}" if e.case else "")
            if _is_campaign(e):
                k, n = failures_of(e), e.check.details.get("trajectories")
                crit = e.assumption.split(".", 1)[1].replace("_", " ")
                if e.verdict == "inconclusive":
                    parts.append(f"{where}: {crit} undecided ({k or 0}/{n} failing)")
                else:
                    parts.append(f"{where}: {crit} {k}/{n}" if k is not None else f"{where}: {crit}")
            elif e.verdict == "inconclusive":
                parts.append(f"{where}: inconclusive")
            else:
                parts.append(f"{where}: {num(e.check.margin)}")
        e0 = self.entries[0]
        ex = explanation(e0.assumption)
        units = "" if _is_campaign(e0) else (
            e0.check.details.get("margin_meaning") or (ex.margin_units if ex else ""))
        text = ", ".join(parts)
        return text + (f" ({units})" if units else "")

    def consequence_and_fix(self) -> tuple[str, str]:
        ex = explanation(self.worst.assumption)
        if ex is None:
            return self.worst.check.details.get("statement", ""), ""
        return ex.consequence, ex.fix


def group(entries: list[Entry], order: dict[str, int]) -> tuple[list[Finding], list[Finding]]:
    """``(findings, passes)``: non-pass entries grouped into findings, passes into groups."""
    groups: dict[tuple, Finding] = {}
    for e in entries:
        bad = e.verdict != "pass"
        key = (bad, e.section, family(e.assumption) if bad else e.assumption, e.design,
               e.verdict if bad else "pass")
        if key not in groups:
            groups[key] = Finding(e.verdict if bad else "pass", e.section, key[2], e.design)
        groups[key].entries.append(e)
    rank = {"fail": 0, "inconclusive": 1, "pass": 2}
    ordered = sorted(groups.values(), key=lambda f: (rank[f.verdict], order.get(f.section, 999)))
    return [f for f in ordered if f.verdict != "pass"], [f for f in ordered if f.verdict == "pass"]


def matrix(entries: list[Entry], subsystems: list[str], model, order: dict[str, int]):
    """``(rows, columns, cells)``: rows ``(section, assumption)`` in report order, columns the
    subsystems, ``cells[(row, col)] = [(design, verdict counts)]``."""
    cols = list(subsystems) + sorted({e.subsystem for e in entries} - set(subsystems))
    rows: list[tuple[str, str]] = []
    cells: dict = {}
    for e in sorted(entries, key=lambda e: order.get(e.section, 999)):
        row = (e.section, e.assumption)
        if row not in rows:
            rows.append(row)
        by = cells.setdefault((row, e.subsystem), {})
        by.setdefault(e.design, {"pass": 0, "fail": 0, "inconclusive": 0})[e.verdict] += 1
    return rows, cols, cells


def cell_text(by_design: dict, model) -> tuple[str, str]:
    """``(text, worst verdict)`` of a matrix cell."""
    parts, worst = [], "pass"
    for design, counts in by_design.items():
        n = sum(counts.values())
        if counts["fail"]:
            v = "fail"
        elif counts["inconclusive"]:
            v = "inconclusive"
        else:
            v = "pass"
        if v == "fail" or (v == "inconclusive" and worst == "pass"):
            worst = v
        bad = counts["fail"] + counts["inconclusive"]
        count = (f"{bad}/{n}" if bad else f"{n}") if n > 1 else ""
        label = design_short(design, model) if design else ""
        parts.append(f"{label} {SYMBOL[v]}{count}".strip())
    return "  ".join(parts), worst


def design_name(design, model) -> str:
    return "—" if design is None else design_label(design, model)
