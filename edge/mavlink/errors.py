"""Typed errors at the MAVLink boundary: each says what failed and what the operator can do."""

from __future__ import annotations


class LinkError(Exception):
    """The MAVLink link could not be set up or used.

    ``what`` names the part that failed (connection string, dialect, signing key, ...), ``fix``
    says what to do about it; ``str(err)`` carries both.
    """

    def __init__(self, what: str, fix: str) -> None:
        super().__init__(f"{what}; {fix}")
        self.what = what
        self.fix = fix


class DialectError(LinkError):
    """The nutsedge dialect XML could not be generated or imported."""


class SigningKeyError(LinkError):
    """The signing key file is missing, unreadable, readable by others or the wrong size."""
