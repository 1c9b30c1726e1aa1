"""``occlugrasp run``: the closed loop on an arm (simulated or behind rosbridge)."""

from __future__ import annotations

import json
import sys
from pathlib import Path
from typing import Any

import click

from occlugrasp_cli.choices import METHODS

from .options import NonEmptyPath, json_option
from .shell import handle_errors

__all__ = ["run_command"]


def _drop_joints(text: str | None) -> tuple[float, ...] | None:
    """``--drop-joints Q1,...,Qn`` as joint angles [rad]."""
    from ..live import LinkError

    try:
        return None if text is None else tuple(float(v) for v in text.split(","))
    except ValueError as err:
        raise LinkError(f"--drop-joints must be comma-separated joint angles [rad], got {text!r}") from err


@click.command("run")
@click.option(
    "--robot",
    "robot_uri",
    required=True,
    help="The arm: sim:NAME|PATH[?seed=N] (a simulated trial of a scene, as `sim record --seed N`) "
    "or rosbridge://HOST:PORT (a ROS 2 arm behind rosbridge_server, or `sim serve`).",
)
@click.option(
    "--robot-config",
    type=NonEmptyPath(path_type=Path),
    help="Robot file (TOML or JSON) of a rosbridge:// robot: topics, actions, timeouts (docs/robot.md).",
)
@click.option(
    "--method",
    type=click.Choice(METHODS),
    default="optimize",
    show_default=True,
)
@click.option("--samples", type=int, default=10, show_default=True, help="N sampled plans (--method sample).")
@click.option(
    "--horizon",
    type=int,
    default=5,
    show_default=True,
    help="T steps per plan; the first T - 1 (at least one) are executed.",
)
@click.option("--regions", type=int, default=2, show_default=True, help="M occluded regions planned for.")
@click.option("--budget", type=float, default=300.0, show_default=True, help="Most robot time [s].")
@click.option("--max-plans", type=int, default=40, show_default=True, help="Most exploration plans.")
@click.option(
    "--bounds",
    metavar="XMIN,YMIN,ZMIN,XMAX,YMAX,ZMAX",
    help="Map box in the robot base frame [m] (default: the arm's reach above the table, toward the start view).",
)
@click.option("--voxel-size", type=float, help="Map voxel [m] (default: as `fuse` chooses for the bounds).")
@click.option(
    "--drop-joints", metavar="Q1,...,Qn", help="Where grasped objects go [rad] (default: the robot's)."
)
@click.option(
    "--seed", type=int, default=0, show_default=True, help="Randomness of planners, detector, IK, OMPL."
)
@click.option(
    "--out", type=NonEmptyPath(path_type=Path), required=True, help="Run folder to write (new or empty)."
)
@click.option(
    "--dry-run", is_flag=True, help="Plan one iteration and print what would be sent; send nothing."
)
@json_option
@handle_errors
def run_command(robot_uri: str, robot_config: Path | None, out: Path, as_json: bool, **kw: Any) -> None:
    """Explore until a handle is seen, grasp it, go on: the paper's closed loop on an arm.

    Model-predictive exploration (plan T steps, execute T - 1 at <= 5 cm/s camera speed, fuse,
    replan) with handle detection after each execution and a grasp (<= 8 cm/s tool speed) as soon
    as one is planned; every trajectory passes the safety checks first. Everything seen and sent is
    recorded in OUT/session (a session the offline commands read); OUT/run.json holds the outcome,
    attempts and time split, OUT/run.png the picture, OUT/iterations/ each iteration's artifacts.
    Exit code 0 when the run ends done or out of budget, 1 on a robot fault (a collision), 130 on Ctrl-C.

    \b
    Example:
      occlugrasp run --robot sim:pantry --method optimize --out runs/pantry-0
      occlugrasp run --robot 'sim:kitchen?seed=3' --method sample --samples 50 --budget 120 --out runs/k3
      occlugrasp run --robot rosbridge://127.0.0.1:9090 --robot-config franka.toml --dry-run --out runs/f0
    """
    from ..files import check_output_folder
    from ..live import LinkError, RunOptions, open_link, run
    from ..mapping import Bounds
    from ..report.text import format_run

    drop_joints = _drop_joints(kw.pop("drop_joints"))
    bounds = kw.pop("bounds")
    options = RunOptions(
        drop_joints=drop_joints, bounds=None if bounds is None else Bounds.parse(bounds), **kw
    )
    check_output_folder(out, "--out", LinkError)
    link = open_link(robot_uri, robot_config)
    say = (lambda line: None) if as_json else (lambda line: click.echo(line, err=True))
    try:
        n = link.describe().robot.n_joints
        if drop_joints is not None and len(drop_joints) != n:
            raise LinkError(f"--drop-joints needs {n} joint angles [rad], got {len(drop_joints)}")
        result = run(link, options, out, progress=say)
    finally:
        link.close()
    doc = result.doc
    click.echo(json.dumps(doc, indent=2) if as_json else format_run(doc, result.out))
    code = {"fault": 1, "interrupted": 130}.get(doc["outcome"]["outcome"], 0)
    if code:
        sys.exit(code)
