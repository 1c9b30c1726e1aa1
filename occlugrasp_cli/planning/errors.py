"""The planning error class."""

from __future__ import annotations

from occlugrasp_cli.errors import OcclugraspError

__all__ = ["PlanningError"]


class PlanningError(OcclugraspError):
    """A planning request that can't be served: bad options, a start state outside the limits, ..."""
