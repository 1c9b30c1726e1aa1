"""Options shared by several commands, as decorators, and the library options they make.

Library modules are imported when a command runs, not when the CLI loads: ``occlugrasp --help``
stays fast. Choice lists are the library's own constants (occlugrasp_cli.choices).
"""

from __future__ import annotations

from collections.abc import Callable
from pathlib import Path
from typing import Any, TypeVar

import click

from .shell import handle_errors, progress

__all__ = [
    "NonEmptyPath",
    "force_option",
    "fuse_options",
    "fuse_options_from",
    "json_option",
    "run_stage",
    "session_argument",
    "session_options",
    "session_options_from",
    "stage_command",
    "workdir_option",
]

F = TypeVar("F", bound=Callable[..., Any])


class NonEmptyPath(click.Path):
    """A path option that refuses '' (which would mean the current folder) as a usage error."""

    def convert(self, value: Any, param: click.Parameter | None, ctx: click.Context | None) -> Any:
        if isinstance(value, str) and not value:
            self.fail("an empty path is not a path; give a file or folder name", param, ctx)
        return super().convert(value, param, ctx)


def _apply(fn: F, options: list[Callable[[F], F]]) -> F:
    for option in reversed(options):
        fn = option(fn)
    return fn


def session_argument(fn: F) -> F:
    """The SESSION argument: a rosbag2 folder or a .mcap file (existence is checked by the library)."""
    return click.argument("session", type=NonEmptyPath(path_type=Path))(fn)


def session_options(fn: F) -> F:
    """Options that say how to read a session; shared by every command that opens one."""
    return _apply(
        fn,
        [
            click.option(
                "--depth-topic", help="Depth image topic (default: found by message type and encoding)."
            ),
            click.option(
                "--camera-info-topic", help="CameraInfo topic (default: the one with the depth frame id)."
            ),
            click.option(
                "--joints-topic", help="JointState topic (default: the one with the robot's joints)."
            ),
            click.option(
                "--robot",
                help="Robot model instead of the recording's /robot_description: panda, pr2 or a URDF path.",
            ),
            click.option(
                "--world-frame", help="World frame for sessions posed by tf (default: the tf root)."
            ),
            click.option(
                "--pose-tolerance",
                type=float,
                default=20.0,
                show_default=True,
                help="Max distance [ms] from an image stamp to the nearest joint/tf sample.",
            ),
        ],
    )


def session_options_from(kw: dict[str, Any]) -> Any:
    """The SessionOptions of :func:`session_options`' values (popped from ``kw``)."""
    from ..session import SessionOptions

    return SessionOptions(
        depth_topic=kw.pop("depth_topic"),
        camera_info_topic=kw.pop("camera_info_topic"),
        joints_topic=kw.pop("joints_topic"),
        robot=kw.pop("robot"),
        world_frame=kw.pop("world_frame"),
        pose_tolerance_ms=kw.pop("pose_tolerance"),
    )


def fuse_options(fn: F) -> F:
    """Options of the fuse stage; every command that needs the map takes them."""
    return _apply(
        fn,
        [
            click.option(
                "--voxel-size",
                type=float,
                help="Voxel edge [m] (default: the longest side of the bounds / 224).",
            ),
            click.option(
                "--bounds",
                metavar="XMIN,YMIN,ZMIN,XMAX,YMAX,ZMAX",
                help="Workspace box in the world frame [m] (default: what the frames observe, within the robot's reach).",
            ),
            click.option(
                "--truncation", type=float, help="TSDF truncation distance [m] (default: 4 voxels)."
            ),
            click.option("--max-frames", type=int, help="Fuse at most this many posed frames."),
        ],
    )


def fuse_options_from(kw: dict[str, Any]) -> Any:
    """The FuseOptions of :func:`fuse_options`' values (popped from ``kw``)."""
    from ..mapping import Bounds, FuseOptions

    bounds = kw.pop("bounds")
    return FuseOptions(
        voxel_size=kw.pop("voxel_size"),
        bounds=None if bounds is None else Bounds.parse(bounds),
        truncation=kw.pop("truncation"),
        max_frames=kw.pop("max_frames"),
    )


def json_option(fn: F) -> F:
    return click.option("--json", "as_json", is_flag=True, help="Print JSON instead of text.")(fn)


def workdir_option(fn: F) -> F:
    return click.option(
        "--workdir",
        type=NonEmptyPath(path_type=Path, file_okay=False),
        help="Work folder for artifacts (default: occlugrasp-out/<session name>/).",
    )(fn)


def force_option(fn: F) -> F:
    return click.option(
        "--force", is_flag=True, help="Rerun the stage even if its artifacts are up to date."
    )(fn)


def stage_command(*options: Callable[[Any], Any]) -> Callable[[Callable[..., Any]], click.Command]:
    """A command of a cached stage: SESSION, the session and fuse options, its own ``options``, then
    --workdir, --force and --json; errors as one line."""

    def decorate(fn: Callable[..., Any]) -> click.Command:
        stack = [session_argument, session_options, fuse_options, *options]
        for option in reversed([*stack, workdir_option, force_option, json_option, handle_errors]):
            fn = option(fn)
        return click.command()(fn)

    return decorate


def run_stage(
    stage: Callable[..., Any],
    session: Path,
    kw: dict[str, Any],
    workdir: Path | None,
    force: bool,
    as_json: bool,
    fuse_as: str = "fuse_options",
    **args: Any,
) -> Any:
    """Run a pipeline stage on ``session`` with the session and fuse options in ``kw`` (the fuse
    options passed as ``fuse_as``), a progress bar while it fuses, and its own ``args``."""
    session_opts = session_options_from(kw)
    args[fuse_as] = fuse_options_from(kw)
    with progress("fusing", as_json) as tick:
        return stage(
            session, session_options=session_opts, workdir=workdir, force=force, progress=tick, **args
        )
