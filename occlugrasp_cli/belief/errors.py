"""The belief model's error class."""

from __future__ import annotations

from occlugrasp_cli.errors import OcclugraspError

__all__ = ["BeliefError"]


class BeliefError(OcclugraspError):
    """The belief model was given inputs it can't use: bad shapes, bad options, no camera frame."""
