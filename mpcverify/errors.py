"""Typed errors of mpcverify (polyset's errors pass through unchanged)."""

from __future__ import annotations

from polyset.errors import PolysetError


class MpcVerifyError(PolysetError):
    """Base class of the errors raised by mpcverify."""


class DimensionError(MpcVerifyError, ValueError):
    """Matrices or sets whose dimensions do not fit together."""


class UnstableClosedLoopError(MpcVerifyError):
    """An invariant-set iteration was given a closed loop that is not strictly stable."""


class NotStabilizableError(MpcVerifyError):
    """``(A, B)`` is not stabilizable, or ``(A, Q^1/2)`` not detectable, for an LQR design."""
