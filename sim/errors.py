"""Exception roots: every error derives from ``HamrlError``, which the CLI shows in one line."""

from __future__ import annotations


class HamrlError(Exception):
    """Root of every error raised on bad input; the message names what is allowed."""


class SimError(HamrlError):
    """The simulator or its data was given something it cannot use."""


class RiskDataError(SimError):
    """A risk data file is missing or malformed; the message names the file, line and problem."""
