"""The two result records every routine returns, and their JSON form.

:class:`CheckResult` — one verified condition::

    id            stable identifier, e.g. "terminal.invariance"
    subsystem     name of the system it was checked on
    verdict       "pass" | "fail" | "inconclusive"
    margin        signed, in the condition's own units: >= 0 holds, < 0 violated
    tolerance     the tolerance the verdict was judged with
    counterexample  plain numbers a user can replay (dict of lists), or None
    details       anything else (solver statuses, the reason of an inconclusive verdict)

Verdict rule (one place: :func:`verdict_from_margin`): ``pass`` if ``margin >= -tolerance``;
``fail`` if ``margin < -tolerance`` *and* a counterexample re-verified by direct evaluation
shows the violation; ``inconclusive`` otherwise, with the reason.

:class:`SetResult` — a computed set with ``iterations``, ``converged``, the tolerance, the
intermediate sets on request and a certificate of convergence in ``details``.
"""

from __future__ import annotations

import json
import math
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from polyset import Polytope, Tolerance

PASS, FAIL, INCONCLUSIVE = "pass", "fail", "inconclusive"
VERDICTS = (PASS, FAIL, INCONCLUSIVE)
SCHEMA_VERSION = 1


def _plain(value: Any) -> Any:
    """Numbers, lists and dicts only (NaN/Inf kept as strings so JSON stays valid)."""
    if isinstance(value, np.ndarray):
        return _plain(value.tolist())
    if isinstance(value, (np.floating, float)):
        v = float(value)
        return v if math.isfinite(v) else ("inf" if v > 0 else "-inf" if v < 0 else "nan")
    if isinstance(value, (np.integer,)):
        return int(value)
    if isinstance(value, (np.bool_,)):
        return bool(value)
    if isinstance(value, dict):
        return {str(k): _plain(v) for k, v in value.items()}
    if isinstance(value, (list, tuple)):
        return [_plain(v) for v in value]
    if isinstance(value, Polytope):
        return value.to_dict()
    return value


def _unplain(value: Any) -> Any:
    if value == "inf":
        return math.inf
    if value == "-inf":
        return -math.inf
    if value == "nan":
        return math.nan
    if isinstance(value, dict):
        return {k: _unplain(v) for k, v in value.items()}
    if isinstance(value, list):
        return [_unplain(v) for v in value]
    return value


@dataclass(frozen=True)
class CheckResult:
    """One verified condition (see module docstring)."""

    id: str
    subsystem: str
    verdict: str
    margin: float
    tolerance: float
    counterexample: dict | None = None
    details: dict = field(default_factory=dict)

    def __post_init__(self) -> None:
        if self.verdict not in VERDICTS:
            raise ValueError(f"verdict must be one of {VERDICTS}, got {self.verdict!r}")

    @property
    def passed(self) -> bool:
        return self.verdict == PASS

    def to_dict(self) -> dict:
        return {
            "id": self.id, "subsystem": self.subsystem, "verdict": self.verdict,
            "margin": _plain(self.margin), "tolerance": _plain(self.tolerance),
            "counterexample": _plain(self.counterexample), "details": _plain(self.details),
        }

    @classmethod
    def from_dict(cls, d: dict) -> CheckResult:
        d = _unplain(d)
        return cls(d["id"], d["subsystem"], d["verdict"], float(d["margin"]),
                   float(d["tolerance"]), d.get("counterexample"), d.get("details", {}))

    def describe(self) -> str:
        """One readable paragraph: verdict, margin, tolerance, counterexample."""
        text = (f"[{self.verdict.upper()}] {self.subsystem}: {self.id} "
                f"(margin {self.margin:.4g}, tolerance {self.tolerance:.1e})")
        if self.details.get("statement"):
            text += f"\n  condition: {self.details['statement']}"
        if self.details.get("reason"):
            text += f"\n  reason: {self.details['reason']}"
        if self.counterexample:
            parts = ", ".join(f"{k} = {_short(v)}" for k, v in self.counterexample.items())
            text += f"\n  counterexample: {parts}"
        return text


def _short(v) -> str:
    try:
        return str(np.round(np.asarray(v, float), 6).tolist())
    except (TypeError, ValueError):
        return str(v)


def verdict_from_margin(margin: float, tolerance: float, violation_confirmed: bool | None = True,
                        reason: str | None = None) -> tuple[str, str | None]:
    """The one verdict rule (see module docstring). Returns ``(verdict, reason)``.

    ``violation_confirmed`` says whether a counterexample was re-evaluated directly and shows
    the violation beyond ``tolerance``; ``None`` means no counterexample could be produced.
    """
    if not math.isfinite(margin) and margin != math.inf:
        return INCONCLUSIVE, reason or "margin could not be computed"
    if margin >= -tolerance:
        return PASS, None
    if violation_confirmed:
        return FAIL, None
    return INCONCLUSIVE, reason or (
        "the margin is negative but no counterexample re-verified the violation")


def make_check(id: str, subsystem: str, margin: float, tol: float, *, statement: str,
               counterexample: dict | None = None, confirmed: bool | None = True,
               reason: str | None = None, **details) -> CheckResult:
    """Build a :class:`CheckResult` through :func:`verdict_from_margin`."""
    verdict, why = verdict_from_margin(margin, tol, confirmed, reason)
    det = {"statement": statement, **details}
    if why:
        det["reason"] = why
    cex = counterexample if verdict != PASS else None
    return CheckResult(id, subsystem, verdict, float(margin), float(tol), cex, det)


@dataclass
class SetResult:
    """A computed set and how it was obtained."""

    set: Polytope
    name: str
    iterations: int
    converged: bool
    tolerance: Tolerance
    intermediates: list[Polytope] | None = None
    details: dict = field(default_factory=dict)

    def to_dict(self) -> dict:
        out = {"name": self.name, **self.set.to_dict(), "iterations": self.iterations,
               "converged": self.converged, "tolerance": self.tolerance.as_dict(),
               "details": _plain(self.details)}
        return out

    @classmethod
    def from_dict(cls, d: dict) -> SetResult:
        d = _unplain(d)
        tol = Tolerance(**d["tolerance"])
        return cls(Polytope.from_dict(d, tol=tol), d["name"], int(d["iterations"]),
                   bool(d["converged"]), tol, None, d.get("details", {}))


def overall_verdict(checks: list[CheckResult]) -> str:
    """``fail`` if any fails, else ``inconclusive`` if any is, else ``pass``."""
    verdicts = {c.verdict for c in checks}
    if FAIL in verdicts:
        return FAIL
    if INCONCLUSIVE in verdicts:
        return INCONCLUSIVE
    return PASS


def dump_json(obj: Any, path) -> None:
    """Write ``obj`` (records, lists/dicts of records) as JSON, atomically."""
    import os
    import tempfile

    def conv(o):
        if hasattr(o, "to_dict"):
            return o.to_dict()
        if isinstance(o, dict):
            return {k: conv(v) for k, v in o.items()}
        if isinstance(o, (list, tuple)):
            return [conv(v) for v in o]
        return _plain(o)

    text = json.dumps({"schema_version": SCHEMA_VERSION, "data": conv(obj)}, indent=1)
    path = os.fspath(path)
    fd, tmp = tempfile.mkstemp(dir=os.path.dirname(os.path.abspath(path)), suffix=".tmp")
    with os.fdopen(fd, "w") as fh:
        fh.write(text)
    os.replace(tmp, path)


def load_json(path) -> Any:
    with open(path) as fh:
        payload = json.load(fh)
    if payload.get("schema_version") != SCHEMA_VERSION:
        raise ValueError(f"{path}: unsupported schema version {payload.get('schema_version')}")
    return payload["data"]
