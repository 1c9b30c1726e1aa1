"""Opening a robot link from its URI (and, for a real robot, its robot file)."""

from __future__ import annotations

import json
import sys
from dataclasses import fields
from pathlib import Path
from typing import Any

from .link import LinkError, RobotLink

__all__ = ["SCHEMES", "load_robot_config", "open_link"]

SCHEMES = ("sim:NAME|PATH[?seed=N]", "rosbridge://HOST:PORT")


def load_robot_config(path: str | Path) -> Any:
    """A :class:`~.rosconfig.RobotConfig` from a robot file (TOML or JSON; docs/robot.md).

    TOML is read with the standard library's ``tomllib`` (Python 3.11 on); before that, a TOML robot
    file is a one-line error asking for its JSON form (the same settings).
    """
    from ..files import MAX_JSON_BYTES, require_regular
    from .rosconfig import RobotConfig

    p = Path(path)
    if not p.exists():
        raise LinkError(f"can't read the robot file {p}: it does not exist")
    # Checked before it is read: a FIFO would block, /dev/zero fill the memory.
    st = require_regular(p, "robot file", LinkError)
    if st.st_size > MAX_JSON_BYTES:
        raise LinkError(f"the robot file {p} is {st.st_size >> 20} MiB; a robot file is kilobytes")
    try:
        text = p.read_text(encoding="utf-8")
    except UnicodeDecodeError as err:
        raise LinkError(f"the robot file {p} is not UTF-8 text (byte {err.start})") from err
    except OSError as err:
        raise LinkError(f"can't read the robot file {p}: {err.strerror or err}") from err
    kind = "JSON" if p.suffix.lower() == ".json" else "TOML"
    try:
        doc = json.loads(text) if kind == "JSON" else _toml(text, p)
    except ValueError as err:  # json.JSONDecodeError and tomllib.TOMLDecodeError are ValueErrors
        raise LinkError(f"the robot file {p} is not valid {kind}: {' '.join(str(err).split())}") from err
    except RecursionError as err:
        raise LinkError(f"the robot file {p} is not valid {kind} here: nested too deeply") from err
    if not isinstance(doc, dict):
        raise LinkError(f"the robot file {p} must hold a table of settings")
    known = {f.name for f in fields(RobotConfig)}
    unknown = sorted(set(doc) - known)
    if unknown:
        raise LinkError(
            f"the robot file {p} has unknown settings {', '.join(unknown)}; valid: {', '.join(sorted(known))}"
        )
    return RobotConfig(**doc)


def _toml(text: str, path: Path) -> Any:
    if sys.version_info >= (3, 11):
        import tomllib

        return tomllib.loads(text)
    raise LinkError(
        f"the robot file {path} is TOML, which needs Python 3.11 or later (tomllib); "
        "write the same settings as JSON (a .json robot file)"
    )


def open_link(uri: str, robot_config: str | Path | None = None) -> RobotLink:
    """The link a ``--robot`` URI names: ``sim:NAME|PATH[?seed=N]`` (the in-process simulated arm) or
    ``rosbridge://HOST:PORT`` (a ROS 2 arm; ``robot_config`` is its robot file, else the defaults).

    Raises:
        LinkError: an unknown scheme, naming the valid ones, a bad robot file, or a robot that
            does not answer; SimError: an unknown scene.
    """
    if uri.startswith("sim:"):
        if robot_config is not None:
            raise LinkError(
                "--robot-config is for rosbridge:// robots; a sim: robot is described by its scene"
            )
        from .simlink import SimLink

        return SimLink.from_uri(uri)
    if uri.startswith("rosbridge://"):
        from .roslink import RosbridgeLink, parse_rosbridge_uri

        parse_rosbridge_uri(uri)  # a bad URI before the robot file
        config = load_robot_config(robot_config) if robot_config is not None else None
        return RosbridgeLink(uri, config)
    raise LinkError(f"unknown robot URI {uri!r}; valid: {', '.join(SCHEMES)}")
