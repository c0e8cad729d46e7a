"""Exception roots: every package's errors derive from ``HamrlError`` so the CLI reports them in one line."""

from __future__ import annotations


class HamrlError(Exception):
    """Root of every error the project raises on bad input; the message names what and what is allowed."""


class SimError(HamrlError):
    """The simulator or its data was given something it cannot use."""


class RiskDataError(SimError):
    """A risk data file is missing or malformed; the message names the file, the line and the problem."""
