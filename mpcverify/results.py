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

:class:`Results` — the checks of one run (each once) with its meta data and sections: the one
JSON document every writer produces and :func:`load_json` reads (``docs/results-schema.md``).
"""

from __future__ import annotations

import json
import math
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from polyset import Polytope, Tolerance
from polyset.errors import InvalidInputError

PASS, FAIL, INCONCLUSIVE = "pass", "fail", "inconclusive"
VERDICTS = (PASS, FAIL, INCONCLUSIVE)
SCHEMA_VERSION = 2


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
    """A counterexample value in a message: booleans, integers and strings as they are,
    numbers to 6 significant digits (small values keep their digits), arrays element-wise."""
    if v is None or isinstance(v, (bool, np.bool_, str, int, np.integer)):
        return str(v)
    try:
        arr = np.asarray(v, float)
    except (TypeError, ValueError):
        return str(v)
    if arr.ndim == 0:
        return f"{float(arr):.6g}"
    return "[" + ", ".join(f"{a:.6g}" for a in arr.ravel()) + "]"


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


class ResultsFormatError(InvalidInputError):
    """A results file that is not in this version's format, or contradicts itself."""


_RESERVED = ("schema_version", "run_id", "verdict", "counts", "meta", "checks")
CHECK_FIELDS = ("id", "subsystem", "verdict", "margin", "tolerance", "counterexample", "details")


@dataclass(frozen=True)
class Results:
    """The results of one run: the one JSON document ``mpcverify report`` (``report.json``),
    ``check --json`` and ``sets --json`` write, :func:`dump_json` writes and :func:`load_json`
    reads back (see ``docs/results-schema.md``).

    ``checks`` — every check once; ``meta`` — configuration, seed, versions, tolerance policy;
    ``sections`` — the rest, by name (``subsystems``, ``nonlinear``, ``data`` …), plain JSON
    values. ``verdict`` is :func:`overall_verdict` of the checks, ``None`` when no check was
    run (a file of sets only is not a "pass").
    """

    checks: tuple = ()
    meta: dict = field(default_factory=dict)
    sections: dict = field(default_factory=dict)
    run_id: str | None = None
    annotations: tuple = ()   # per check: the writer's extra fields (section, assumption, names …)

    def __post_init__(self) -> None:
        object.__setattr__(self, "checks", tuple(self.checks))
        notes = tuple(dict(a) for a in self.annotations) or tuple({} for _ in self.checks)
        if len(notes) != len(self.checks):
            raise ValueError(f"{len(notes)} annotations for {len(self.checks)} checks")
        clash = {k for a in notes for k in a if k in CHECK_FIELDS}
        if clash:
            raise ValueError(f"annotations may not redefine the check fields {sorted(clash)}")
        object.__setattr__(self, "annotations", notes)
        bad = [k for k in self.sections if k in _RESERVED]
        if bad:
            raise ValueError(f"section names {bad} are reserved for the document's own fields")
        seen = set()
        for c in self.checks:
            if not isinstance(c, CheckResult):
                raise TypeError(f"checks must be CheckResult records, got {type(c).__name__}")
            key = (c.subsystem, c.id)
            if key in seen:
                raise ValueError(f"check {c.id!r} of {c.subsystem!r} listed twice")
            seen.add(key)

    @property
    def verdict(self) -> str | None:
        return overall_verdict(list(self.checks)) if self.checks else None

    @property
    def counts(self) -> dict:
        return {v: sum(c.verdict == v for c in self.checks) for v in VERDICTS}

    @property
    def data(self) -> Any:
        """The ``data`` section (what :func:`dump_json` stored for a plain record)."""
        return self.sections.get("data")

    def failures(self) -> list[CheckResult]:
        """The checks that do not pass: failures first, then inconclusive ones."""
        order = {FAIL: 0, INCONCLUSIVE: 1}
        return sorted((c for c in self.checks if c.verdict != PASS), key=lambda c: order[c.verdict])

    def to_dict(self) -> dict:
        return {"schema_version": SCHEMA_VERSION, "run_id": self.run_id, "verdict": self.verdict,
                "counts": self.counts, "meta": _plain(self.meta),
                "checks": [{**c.to_dict(), **_plain(a)} for c, a in zip(self.checks, self.annotations)],
                **_plain(self.sections)}

    @classmethod
    def from_dict(cls, d: dict, source: str = "results") -> Results:
        """Read a document; :class:`ResultsFormatError` if its version differs or its stated
        verdict and counts contradict its checks."""
        if not isinstance(d, dict):
            raise ResultsFormatError(f"{source}: not a results document (a JSON object)")
        version = d.get("schema_version")
        if version != SCHEMA_VERSION:
            raise ResultsFormatError(
                f"{source}: schema version {version!r}, this mpcverify reads version "
                f"{SCHEMA_VERSION}" + (" (rerun the analysis to get the current format)"
                                       if isinstance(version, int) and version < SCHEMA_VERSION else ""))
        try:
            checks = [CheckResult.from_dict(c) for c in d["checks"]]
            notes = [{k: v for k, v in c.items() if k not in CHECK_FIELDS} for c in d["checks"]]
            out = cls(checks, _unplain(d.get("meta", {})),
                      {k: v for k, v in d.items() if k not in _RESERVED}, d.get("run_id"), notes)
        except (KeyError, TypeError, ValueError) as exc:
            raise ResultsFormatError(f"{source}: malformed results document: {exc}") from None
        if d.get("verdict") != out.verdict or d.get("counts") != out.counts:
            raise ResultsFormatError(f"{source}: the stated verdict/counts ({d.get('verdict')}, "
                                     f"{d.get('counts')}) contradict its checks ({out.verdict}, "
                                     f"{out.counts})")
        return out


def results_text(results: Results) -> str:
    """The document as JSON text (one indentation policy for every writer)."""
    return json.dumps(results.to_dict(), indent=1, allow_nan=False) + "\n"


def _to_plain(o: Any) -> Any:
    if hasattr(o, "to_dict"):
        return o.to_dict()
    if isinstance(o, dict):
        return {k: _to_plain(v) for k, v in o.items()}
    if isinstance(o, (list, tuple)):
        return [_to_plain(v) for v in o]
    return _plain(o)


def dump_json(obj: Any, path, *, checks=(), meta: dict | None = None) -> None:
    """Write ``obj`` as a results document, atomically, with the user's umask.

    ``obj`` is a :class:`Results`, or any record (``to_dict``) or list/dict of records, stored
    as the ``data`` section (read back with ``load_json(path).data``) beside ``checks``.
    """
    import os

    doc = obj if isinstance(obj, Results) else Results(checks, meta or {}, {"data": _to_plain(obj)})
    text = results_text(doc)
    path = os.fspath(path)
    directory, name = os.path.split(os.path.abspath(path))
    tmp = os.path.join(directory, f".{name}.{os.getpid()}.tmp")
    fd = os.open(tmp, os.O_WRONLY | os.O_CREAT | os.O_TRUNC, 0o666)   # umask applies
    try:
        with os.fdopen(fd, "w") as fh:
            fh.write(text)
        os.replace(tmp, path)
    except BaseException:
        if os.path.exists(tmp):
            os.unlink(tmp)
        raise


def load_json(path) -> Results:
    """Read a results document written by the command line or :func:`dump_json`."""
    try:
        with open(path, encoding="utf-8") as fh:
            payload = json.load(fh)
    except (OSError, UnicodeDecodeError, ValueError) as exc:
        raise ResultsFormatError(f"{path}: cannot be read as JSON: {exc}") from None
    return Results.from_dict(payload, str(path))
