"""Assertion helpers for users' own pytest suites: silent on success, readable on failure.

>>> from mpcverify.testing import assert_invariant
>>> assert_invariant(O_inf, A_cl)            # doctest: +SKIP
"""

from __future__ import annotations

import numpy as np

from polyset import Polytope

from .results import CheckResult


class VerificationFailure(AssertionError):
    """A verified condition does not hold (or could not be decided)."""


def _raise(checks: list[CheckResult], what: str, allow_inconclusive: bool = False):
    """Raise unless every check passed. An inconclusive check raises too (an undecided
    condition is not verified) unless ``allow_inconclusive``; no checks at all raise."""
    __tracebackhide__ = True   # pytest shows the user's assertion, not this helper
    checks = list(checks)
    if not checks:
        raise VerificationFailure(f"{what}: no condition was checked")
    bad = [c for c in checks if c.verdict == "fail"
           or (c.verdict == "inconclusive" and not allow_inconclusive)]
    if bad:
        body = "\n".join(c.describe() for c in bad)
        raise VerificationFailure(f"{what}: {len(bad)} condition(s) not verified\n{body}")


def assert_invariant(S: Polytope, A_cl, W: Polytope | None = None, name: str = "set", *,
                     tol=None) -> None:
    """``A_cl S (⊕ W) ⊆ S``; on failure the message names a state of ``S`` that leaves it.

    Judged row by row on the row's own scale (the policy's ``verdict`` fraction of the
    extent of ``S`` across the row), so the verdict does not depend on units.
    """
    __tracebackhide__ = True
    from polyset.tolerance import resolve

    tol = resolve(tol if tol is not None else S.tol)
    A_cl = np.asarray(A_cl, float)
    G, g = S.inequalities()
    if not len(g):
        return
    sup = S.support(G @ A_cl) + (W.support(G) if W is not None else 0.0)
    ext = S.support(G) + S.support(-G)
    ext = np.where(np.isfinite(ext) & (ext > 0), ext, np.maximum(np.abs(g), 1.0))
    slack = g - sup
    i = int(np.argmin(slack / ext))
    if slack[i] < -tol.judge(ext[i]):
        src = dst = "?"
        if np.isfinite(sup[i]):
            from polyset import lp

            A, b = S.inequalities(minimal=False)
            res = lp.maximize(G[i] @ A_cl, A, b, tol=tol)
            if res.x is not None:
                src = np.array2string(res.x, precision=6)
                dst = np.array2string(A_cl @ res.x, precision=6)
        raise VerificationFailure(
            f"{name} is not invariant: margin {slack[i]:.4g} on row {i} (0-based) of its "
            f"H-representation [{', '.join(f'{a:.6g}' for a in G[i])}] x <= {g[i]:.6g} (tolerance "
            f"{tol.judge(ext[i]):.2g}); the state {src} in the set maps to {dst}"
            + (" (before the disturbance)" if W is not None else "") + " outside it")


def assert_terminal_ingredients(*args, allow_inconclusive: bool = False, **kwargs) -> None:
    """Run :func:`mpcverify.terminal.check_terminal_ingredients`; fail on any fail, and on any
    inconclusive check unless ``allow_inconclusive``."""
    __tracebackhide__ = True
    from .terminal import check_terminal_ingredients

    _raise(check_terminal_ingredients(*args, **kwargs), "terminal ingredients", allow_inconclusive)


def assert_checks_pass(checks: list[CheckResult], what: str = "checks", *,
                       allow_inconclusive: bool = False) -> None:
    """Every check passed (inconclusive ones raise unless ``allow_inconclusive``)."""
    __tracebackhide__ = True
    _raise(list(checks), what, allow_inconclusive)


def assert_recursively_feasible(result, *, allow_inconclusive: bool = False) -> None:
    """A campaign result with no recursive-feasibility or constraint failure; an empty or
    zero-step campaign (inconclusive checks) raises unless ``allow_inconclusive``."""
    __tracebackhide__ = True
    checks = [c for c in result.checks() if c.id in (
        "campaign.initial_feasibility", "campaign.recursive_feasibility",
        "campaign.state_constraints", "campaign.input_constraints")]
    _raise(checks, f"campaign {result.name!r}", allow_inconclusive)


def assert_lyapunov_decrease(result, *, allow_inconclusive: bool = False) -> None:
    """The campaign's Lyapunov-decrease check passed (see :func:`assert_recursively_feasible`)."""
    __tracebackhide__ = True
    checks = [c for c in result.checks() if c.id == "campaign.lyapunov_decrease"]
    _raise(checks, f"campaign {result.name!r}", allow_inconclusive)
