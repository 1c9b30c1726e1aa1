"""The commands over a recorded session: ``info``, the cached stages (``fuse``, ``frontiers``,
``plan``, ``grasp``), ``status`` and ``report``."""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

import click
from click.core import ParameterSource

from occlugrasp_cli import checks
from occlugrasp_cli.choices import BOX_METHODS, METHODS

from .names import flags_named, renamed
from .options import (
    NonEmptyPath,
    force_option,
    json_option,
    run_stage,
    session_argument,
    session_options,
    session_options_from,
    stage_command,
    workdir_option,
)
from .shell import echo_stage_json, handle_errors

__all__ = ["frontiers", "fuse", "grasp", "info", "plan", "report", "status"]


def _echo_stage(out: Any, as_json: bool, text: Any) -> None:
    """A stage's outcome: JSON, or the text of ``text(dir, cached, summary)``."""
    if as_json:
        echo_stage_json(out)
    else:
        click.echo(text(out.dir, out.cached, out.summary))


def _regions_option(help: str) -> Any:
    return click.option("--regions", "n_regions", type=int, default=2, show_default=True, help=help)


def _camera_from_option(help: str) -> Any:
    return click.option("--camera-from", default="last", show_default=True, help=help)


def _seed_option(help: str) -> Any:
    return click.option("--seed", type=int, default=0, show_default=True, help=help)


@click.command()
@session_argument
@session_options
@json_option
@handle_errors
def info(session: Path, as_json: bool, **kw: Any) -> None:
    """What a session holds and what occlugrasp understood of it.

    Like `ros2 bag info`, plus the topics used for depth, intrinsics, joints and poses, the
    frame count and rate, resolution, encoding, depth range, robot, camera mount, and how many
    frames get a pose (and why the others don't).

    \b
    Example:
      occlugrasp info sample_sessions/kitchen --json
    """
    from ..report.text import format_info
    from ..session import open_session

    desc = open_session(session, session_options_from(kw)).describe()
    click.echo(json.dumps(desc, indent=2) if as_json else format_info(desc))


@stage_command()
def fuse(session: Path, workdir: Path | None, force: bool, as_json: bool, **kw: Any) -> None:
    """Fuse the session's posed depth frames into a TSDF map (unknown / free / surface voxels).

    Writes tsdf.npz, surface.ply, mesh.ply, poses.npz, summary.json and fuse.png into
    <workdir>/fuse/; a rerun with the same inputs and options is a cache hit.

    \b
    Example:
      occlugrasp fuse sample_sessions/kitchen
      occlugrasp fuse room.mcap --bounds -3,-3,-1,3,3,2 --voxel-size 0.02
    """
    from ..pipeline import run_fuse
    from ..report.text import format_fuse

    out = run_stage(run_fuse, session, kw, workdir, force, as_json, fuse_as="options")
    _echo_stage(out, as_json, format_fuse)


@stage_command(
    _regions_option("Keep the M largest regions."),
    _camera_from_option("Where the camera is: 'last' (the last fused frame) or a fused frame index."),
    click.option(
        "--box",
        "box_method",
        type=click.Choice(BOX_METHODS),
        default="upright",
        show_default=True,
        help="How occluders' boxes are fitted.",
    ),
)
def frontiers(
    session: Path,
    n_regions: int,
    camera_from: str,
    box_method: str,
    workdir: Path | None,
    force: bool,
    as_json: bool,
    **kw: Any,
) -> None:
    """Find the frontiers (occluders' faces toward the camera) and the occluded regions behind them.

    Runs fuse first when needed. Writes regions.json and frontiers.png into <workdir>/frontiers/.
    An empty result (no table, no clusters, no unknown space) is not an error: it says why.

    \b
    Example:
      occlugrasp frontiers sample_sessions/kitchen --regions 2
    """
    from ..frontiers import FrontierOptions
    from ..pipeline import run_frontiers
    from ..report.text import format_frontiers

    options = FrontierOptions(regions=n_regions, box_method=box_method)
    with flags_named(camera_from="--camera-from", regions="--regions"):
        out = run_stage(
            run_frontiers, session, kw, workdir, force, as_json, options=options, camera_from=camera_from
        )
    _echo_stage(out, as_json, format_frontiers)
    # Fewer regions than asked for is said when --regions was given (the default asks for no number).
    found = len(out.summary.get("regions") or [])
    if _given("n_regions") and 0 < found < n_regions:
        click.echo(f"warning: --regions {n_regions}: only {found} occluded region(s) found", err=True)


def _given(param: str) -> bool:
    """Whether the command line gave ``param`` (not its default)."""
    return click.get_current_context().get_parameter_source(param) is not ParameterSource.DEFAULT


@stage_command(
    click.option(
        "--method",
        type=click.Choice(METHODS),
        default="optimize",
        show_default=True,
        help="SQP trajectory optimization, or the cheapest of N random control sequences.",
    ),
    click.option(
        "--samples", type=int, default=200, show_default=True, help="N sequences for --method sample."
    ),
    click.option("--horizon", type=int, default=5, show_default=True, help="T planning steps."),
    _regions_option("M largest regions to explore."),
    _seed_option("Random seed (sampling, restarts)."),
    _camera_from_option("'last' or a fused frame index: where the plan starts."),
)
def plan(
    session: Path,
    method: str,
    samples: int,
    horizon: int,
    n_regions: int,
    seed: int,
    camera_from: str,
    workdir: Path | None,
    force: bool,
    as_json: bool,
    **kw: Any,
) -> None:
    """Plan the next T joint-space controls that let the wrist camera see into the occluded regions.

    Runs frontiers (and fuse) first when needed. Writes plan/<method>/<method>.json and a figure.
    No region to explore is not an error: the result says there is nothing to explore.

    \b
    Example:
      occlugrasp plan sample_sessions/kitchen --method optimize
      occlugrasp plan sample_sessions/kitchen --method sample --samples 1000 --seed 3
    """
    from ..frontiers import FrontierOptions
    from ..pipeline import PlanStageOptions, run_plan
    from ..report.text import format_plan

    flags = {"seed": "--seed", "horizon": "--horizon", "camera_from": "--camera-from", "regions": "--regions"}
    # Fewer regions than asked for is said when --regions was given: the default asks for no number.
    asked = _given("n_regions")
    from ..planning.errors import PlanningError

    # --samples means nothing to --method optimize, but a bad one is still a mistake to say.
    checks.integer(samples, "--samples", PlanningError, ge=1)
    with flags_named(**flags):
        options = PlanStageOptions(
            method=method, samples=samples, horizon=horizon, regions=n_regions, seed=seed
        )
        out = run_stage(
            run_plan,
            session,
            kw,
            workdir,
            force,
            as_json,
            options=options,
            frontier_options=FrontierOptions(regions=max(n_regions, 1)),
            camera_from=camera_from,
            warn=(lambda line: click.echo(f"warning: {renamed(line, flags)}", err=True)) if asked else None,
        )
    _echo_stage(out, as_json, lambda where, cached, d: format_plan(method, where, cached, d))


@stage_command(
    click.option(
        "--handle",
        "handle_id",
        metavar="ID",
        help="Grasp this handle (h0, h1, ...; default: the best-scored).",
    ),
    _seed_option("Random seed (sampling, IK restarts, OMPL)."),
)
def grasp(
    session: Path,
    handle_id: str | None,
    seed: int,
    workdir: Path | None,
    force: bool,
    as_json: bool,
    **kw: Any,
) -> None:
    """Find grasp handles in the fused map and plan a collision-free grasp of the best one.

    Runs fuse first when needed. Writes grasp/handles.json, grasp/grasp.json and grasp/grasp.png.
    No handle, or a handle that can't be grasped, is not an error: the result says why.

    \b
    Example:
      occlugrasp grasp sample_sessions/kitchen-reveal
      occlugrasp grasp sample_sessions/kitchen-reveal --handle h1 --json
    """
    from ..grasping import GraspOptions
    from ..pipeline import GraspStageOptions, run_grasp
    from ..report.text import format_grasp

    with flags_named(seed="--seed", handle="--handle"):
        options = GraspStageOptions(grasp=GraspOptions(handle=handle_id), seed=seed)
        out = run_stage(run_grasp, session, kw, workdir, force, as_json, options=options)
    _echo_stage(out, as_json, format_grasp)


@click.command()
@session_argument
@workdir_option
@json_option
@handle_errors
def status(session: Path, workdir: Path | None, as_json: bool) -> None:
    """Which stages of a session are up to date, stale (and why) or missing.

    \b
    Example:
      occlugrasp status sample_sessions/kitchen
    """
    from ..cache import WorkFolder, default_workdir
    from ..report.text import format_status
    from ..session.folder import session_files

    session_files(session)  # a recording (its files listed, not read), else a one-line error
    work = WorkFolder(workdir or default_workdir(session))
    rows = work.status(session)
    if as_json:
        out = [{"stage": r.stage, "state": r.state, "reason": r.reason} for r in rows]
        click.echo(json.dumps({"workdir": str(work.root), "stages": out}, indent=2))
    else:
        click.echo(format_status(work.root, rows))


@click.command()
@click.argument("path", type=NonEmptyPath(path_type=Path))
@click.option(
    "--out",
    type=NonEmptyPath(path_type=Path, dir_okay=False),
    help="Also write the page here (default: only the report stage's report.html).",
)
@click.option(
    "--foxglove", is_flag=True, help="Also write <name>.viz.mcap: the 3-D results with Foxglove schemas."
)
@click.option("--open", "open_page", is_flag=True, help="Open the page in the default browser.")
@workdir_option
@force_option
@json_option
@handle_errors
def report(
    path: Path,
    out: Path | None,
    foxglove: bool,
    open_page: bool,
    workdir: Path | None,
    force: bool,
    as_json: bool,
) -> None:
    """One self-contained HTML page of a session's cached stages, a run folder or a trial set.

    PATH is a session (rosbag2 folder or .mcap; its work folder's stages are reported as they are,
    missing or stale ones say so), a run folder (from `run`) or a trial set (a folder with
    trials.jsonl, from `sim trials`). The page goes into the report stage folder (the session's
    <workdir>/report/, or PATH/report/) and is cached like every stage.

    \b
    Example:
      occlugrasp report sample_sessions/kitchen
      occlugrasp report runs/pantry-0 --foxglove --out pantry.html
    """
    from ..report import make_report

    with flags_named(out="--out", workdir="--workdir", foxglove="--foxglove"):
        result = make_report(path, out=out, foxglove=foxglove, workdir=workdir, force=force)
    shown = result.out or result.html
    if as_json:
        doc = {
            "kind": result.kind,
            "html": str(result.html),
            "out": None if result.out is None else str(result.out),
            "viz": None if result.viz is None else str(result.viz),
            "cached": result.cached,
            "seconds": result.seconds,
        }
        click.echo(json.dumps(doc, indent=2))
    else:
        how = "up to date (cached)" if result.cached else f"made in {result.seconds:.2f} s"
        click.echo(f"report ({result.kind}): {shown} {how}")
        if result.viz is not None:
            click.echo(f"  3-D view for Foxglove: {result.viz}")
    if open_page:
        click.launch(str(shown))
