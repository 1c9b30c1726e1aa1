"""The ``occlugrasp`` command: a thin click shell over the library.

Each command parses its options, calls one library function, and turns an
:class:`~occlugrasp_cli.errors.OcclugraspError` into one line ``Error: ...`` with exit code 2
(1 for internal failures). The commands live by group: :mod:`.stages` (a recorded session),
:mod:`.sim` (the simulator), :mod:`.run` (an arm); :mod:`.options` holds the shared options,
:mod:`.shell` the error, pipe and progress handling.
"""

from __future__ import annotations

import click

from .. import __version__
from .options import (
    force_option,
    fuse_options,
    json_option,
    session_argument,
    session_options,
    workdir_option,
)
from .run import run_command
from .shell import OneLineErrors, handle_errors
from .sim import sim
from .stages import frontiers, fuse, grasp, info, plan, report, status

__all__ = [
    "OneLineErrors",
    "cli",
    "force_option",
    "fuse_options",
    "handle_errors",
    "json_option",
    "main",
    "session_argument",
    "session_options",
    "workdir_option",
]


@click.group(
    cls=OneLineErrors, context_settings={"help_option_names": ["-h", "--help"], "max_content_width": 100}
)
@click.version_option(__version__, prog_name="occlugrasp")
def cli() -> None:
    """Find and grasp objects hidden behind other objects, with a wrist depth camera.

    Stages run on a recorded session (a rosbag2 folder in MCAP storage, or a .mcap file) and
    cache their artifacts in occlugrasp-out/<session>/.

    \b
    Example:
      occlugrasp info sample_sessions/kitchen
    """


for _command in (info, fuse, frontiers, plan, grasp, status, report, sim, run_command):
    cli.add_command(_command)


def main() -> None:
    cli(prog_name="occlugrasp")
