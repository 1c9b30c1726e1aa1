"""Opening a robot link from its URI."""

from __future__ import annotations

from .link import LinkError, RobotLink

__all__ = ["SCHEMES", "open_link"]

SCHEMES = ("sim:NAME|PATH[?seed=N]",)


def open_link(uri: str) -> RobotLink:
    """The link a ``--robot`` URI names: ``sim:NAME|PATH[?seed=N]`` (the in-process simulated arm).

    Raises:
        LinkError: an unknown scheme, naming the valid ones; SimError: an unknown scene.
    """
    if uri.startswith("sim:"):
        from .simlink import SimLink

        return SimLink.from_uri(uri)
    if uri.startswith("rosbridge://"):
        raise LinkError(
            f"{uri}: the rosbridge backend is not available yet; valid robot URIs: {', '.join(SCHEMES)}"
        )
    raise LinkError(f"unknown robot URI {uri!r}; valid: {', '.join(SCHEMES)}")
