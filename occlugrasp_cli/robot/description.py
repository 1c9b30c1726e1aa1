"""Robot descriptions (URDF text) parsed into full pinocchio models, with one-line errors.

pinocchio parses URDF with urdfdom, which prints its reasons to the process's stderr (file
descriptor 2) and raises a generic error. :func:`parse_urdf` checks the XML first, captures what
urdfdom prints while it runs, and turns a failure into one :class:`RobotError` line naming the
reason.
"""

from __future__ import annotations

import contextlib
import os
import sys
import tempfile
import xml.etree.ElementTree as ET
from collections.abc import Iterator
from dataclasses import dataclass

import pinocchio as pin

from occlugrasp_cli.errors import RobotError

__all__ = ["ParsedUrdf", "parse_urdf"]

_PREFIX = "robot description does not parse as URDF"


@dataclass(frozen=True, eq=False)
class ParsedUrdf:
    """A URDF parsed twice: as XML (for document order) and by pinocchio (for kinematics).

    Attributes:
        model: the full pinocchio model, every joint movable, no root joint added.
        root_link: the URDF's root link (never a joint's child); the world frame.
        link_order: every link name in document order.
    """

    model: pin.Model
    root_link: str
    link_order: tuple[str, ...]


@contextlib.contextmanager
def _native_stderr_captured() -> Iterator[list[str]]:
    """Redirect file descriptor 2 into a temporary file; the list gets its text on exit."""
    captured: list[str] = []
    try:
        sys.stderr.flush()
        saved = os.dup(2)
    except (OSError, ValueError):  # no usable stderr: nothing to capture
        yield captured
        return
    with tempfile.TemporaryFile() as sink:
        os.dup2(sink.fileno(), 2)
        try:
            yield captured
        finally:
            os.dup2(saved, 2)
            os.close(saved)
            sink.seek(0)
            captured.append(sink.read().decode("utf-8", errors="replace"))


def _urdfdom_reason(text: str) -> str | None:
    """The first ``Error:`` line urdfdom printed, without the prefix; None if there is none."""
    for line in text.splitlines():
        stripped = line.strip()
        if stripped.startswith("Error:"):
            reason = stripped[len("Error:") :].strip()
            if reason:
                return reason
    return None


def _local(tag: object) -> str:
    """An XML tag without its ``{namespace}``."""
    return str(tag).rsplit("}", 1)[-1]


def _one_line(text: str) -> str:
    return " ".join(str(text).split())


def parse_urdf(urdf: str) -> ParsedUrdf:
    """Parse URDF text into a full pinocchio model.

    Raises:
        RobotError: ``robot description does not parse as URDF: <reason>`` when the text is not
            XML, has no ``<robot>`` root element, or urdfdom rejects it.
    """
    if not isinstance(urdf, str):
        raise RobotError(f"{_PREFIX}: expected URDF text, got {type(urdf).__name__}")
    try:
        root = ET.fromstring(urdf)
    except ET.ParseError as error:
        raise RobotError(f"{_PREFIX}: {_one_line(str(error))}") from error
    if _local(root.tag) != "robot":
        raise RobotError(f"{_PREFIX}: the root element is <{_local(root.tag)}>, not <robot>")
    link_order = tuple(str(e.get("name")) for e in root if _local(e.tag) == "link")
    children = {
        str(child.get("link"))
        for joint in root
        if _local(joint.tag) == "joint"
        for child in joint
        if _local(child.tag) == "child"
    }
    roots = [name for name in link_order if name not in children]

    with _native_stderr_captured() as printed:
        try:
            model = pin.buildModelFromXML(urdf)
            failure: Exception | None = None
        except (ValueError, RuntimeError) as error:
            failure = error
    text = printed[0] if printed else ""
    if failure is not None:
        reason = _urdfdom_reason(text) or _one_line(str(failure))
        raise RobotError(f"{_PREFIX}: {reason}") from failure
    if text:  # warnings on success are passed on, not hidden
        sys.stderr.write(text)

    if len(roots) != 1:  # urdfdom accepted it, so this is unexpected; ask pinocchio instead
        body_frames = [frame.name for frame in model.frames if frame.type == pin.FrameType.BODY]
        roots = body_frames[:1]
    if not roots:
        raise RobotError(f"{_PREFIX}: it has no links")
    return ParsedUrdf(model=model, root_link=roots[0], link_order=link_order)
