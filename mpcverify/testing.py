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


def _raise(checks: list[CheckResult], what: str):
    bad = [c for c in checks if c.verdict != "pass"]
    if bad:
        body = "\n".join(c.describe() for c in bad)
        raise VerificationFailure(f"{what}: {len(bad)} condition(s) not verified\n{body}")


def assert_invariant(S: Polytope, A_cl, W: Polytope | None = None, name: str = "set") -> None:
    """``A_cl S (⊕ W) ⊆ S``; on failure the message names the state that leaves ``S``."""
    A_cl = np.asarray(A_cl, float)
    image = S.affine_map(A_cl)
    if W is not None:
        image = image + W
    margin, x = S.containment_margin(image)
    if margin < -S.tol.bound(np.max(np.abs(S.b), initial=1.0)):
        pre = None
        if x is not None and W is None:
            pre = np.linalg.lstsq(A_cl, x, rcond=None)[0]
        src = np.round(pre, 6).tolist() if pre is not None else "?"
        dst = np.round(x, 6).tolist() if x is not None else "?"
        raise VerificationFailure(
            f"{name} is not invariant: margin {margin:.4g}; the state {src} in the set maps to "
            f"{dst} outside it")


def assert_terminal_ingredients(*args, **kwargs) -> None:
    """Run :func:`mpcverify.terminal.check_terminal_ingredients`; fail on any non-pass."""
    from .terminal import check_terminal_ingredients

    _raise(check_terminal_ingredients(*args, **kwargs), "terminal ingredients")


def assert_checks_pass(checks: list[CheckResult], what: str = "checks") -> None:
    _raise(list(checks), what)


def assert_recursively_feasible(result) -> None:
    """A campaign result with no recursive-feasibility or constraint failure."""
    checks = [c for c in result.checks() if c.id in (
        "campaign.initial_feasibility", "campaign.recursive_feasibility",
        "campaign.state_constraints", "campaign.input_constraints")]
    _raise(checks, f"campaign {result.name}")


def assert_lyapunov_decrease(result) -> None:
    checks = [c for c in result.checks() if c.id == "campaign.lyapunov_decrease"]
    _raise(checks, f"campaign {result.name}")
