"""The report's error: a path that is no session, run or trial set, or artifacts that can't be read."""

from __future__ import annotations

from ..errors import OcclugraspError

__all__ = ["ReportError"]


class ReportError(OcclugraspError):
    """A report can't be made as asked; the message names the problem and the valid choices."""
