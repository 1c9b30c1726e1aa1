"""Errors. Library code raises subclasses of :class:`OcclugraspError`; the CLI prints them as one line.

``exit_code`` is 2 for a user's mistake (bad path, bad option, a recording that lacks what is
needed) and 1 for an internal failure.
"""

from __future__ import annotations

__all__ = [
    "CacheError",
    "FusionError",
    "InternalError",
    "OcclugraspError",
    "RobotError",
    "SessionError",
    "SimError",
]


class OcclugraspError(Exception):
    """Root of every error occlugrasp raises on purpose. The message is one line for the user."""

    exit_code = 2


class SessionError(OcclugraspError):
    """A recording can't be read or lacks what a stage needs."""


class RobotError(OcclugraspError):
    """A robot description can't be loaded, or joints don't match it."""


class FusionError(OcclugraspError):
    """A map can't be built as asked: bad bounds or voxel size, too much memory, no usable frame."""


class SimError(OcclugraspError):
    """A scene file is malformed or impossible, or a simulated recording can't be made."""


class CacheError(OcclugraspError):
    """The work folder can't be used."""


class InternalError(OcclugraspError):
    """A failure that is occlugrasp's fault, not the input's."""

    exit_code = 1
