"""The ``occlugrasp`` command: a thin click shell over the library.

Each command parses its options, calls one library function, and turns an
:class:`~occlugrasp_cli.errors.OcclugraspError` into one line ``Error: ...`` with exit code 2
(1 for internal failures).
"""

from __future__ import annotations

import contextlib
import functools
import json
import os
import signal
import sys
import warnings
from collections.abc import Callable, Iterator
from pathlib import Path
from typing import Any, TypeVar

import click

from . import __version__
from .errors import OcclugraspError

F = TypeVar("F", bound=Callable[..., Any])


def _quiet_broken_pipe() -> None:
    """The reader of our output went away (``status | head -1``): stop without a word.

    stdout is pointed at /dev/null so that Python's own flush at exit does not fail again.
    """
    with contextlib.suppress(OSError):
        devnull = os.open(os.devnull, os.O_WRONLY)
        os.dup2(devnull, sys.stdout.fileno())
    sys.exit(141)  # 128 + SIGPIPE, as a shell tool killed by the signal


class OneLineErrors(click.Group):
    """The command group, with click's usage errors as one ``Error:`` line (exit 2) like ours.

    click prints a usage block, a blank line and the error over four lines; the message itself
    already names the option and, for a choice, the valid values.
    """

    def main(self, *args: Any, standalone_mode: bool = True, **kwargs: Any) -> Any:  # type: ignore[override]
        if not standalone_mode:
            return super().main(*args, standalone_mode=False, **kwargs)
        try:
            rv = super().main(*args, standalone_mode=False, **kwargs)
        except click.UsageError as err:
            where = err.ctx.command_path if err.ctx is not None else "occlugrasp"
            choices = ""
            group = err.ctx.command if err.ctx is not None else None
            if isinstance(group, click.Group) and "No such command" in err.format_message():
                choices = f"; valid: {', '.join(group.list_commands(err.ctx))}"  # type: ignore[arg-type]
            message = " ".join(err.format_message().split())
            if choices:
                message = message.rstrip(".") + choices
            click.echo(f"Error: {message} (see '{where} --help')", err=True)
            sys.exit(err.exit_code)
        except click.ClickException as err:
            click.echo(f"Error: {' '.join(err.format_message().split())}", err=True)
            sys.exit(err.exit_code)
        except click.Abort:
            click.echo("Interrupted; nothing half-written was kept.", err=True)
            sys.exit(130)
        except BrokenPipeError:
            _quiet_broken_pipe()
        sys.exit(rv if isinstance(rv, int) else 0)


def handle_errors(fn: F) -> F:
    """Run a command body; an OcclugraspError becomes ``Error: <message>`` and its exit code."""

    @functools.wraps(fn)
    def wrapper(*args: Any, **kwargs: Any) -> Any:
        try:
            with warnings.catch_warnings():
                # numpy's floating-point warnings (NaN in a mean, a division by zero) are about
                # inputs the library checks and reports itself; printed, they precede the one line.
                warnings.simplefilter("ignore", RuntimeWarning)
                return fn(*args, **kwargs)
        except BrokenPipeError:
            _quiet_broken_pipe()
        except OcclugraspError as err:
            click.echo(f"Error: {' '.join(str(err).split())}", err=True)
            sys.exit(err.exit_code)
        except KeyboardInterrupt:
            click.echo("Interrupted; nothing half-written was kept.", err=True)
            sys.exit(130)
        except Exception as err:
            # occlugrasp's own fault, not the input's: say so in one line; OCCLUGRASP_DEBUG=1 shows where.
            if os.environ.get("OCCLUGRASP_DEBUG"):
                raise
            click.echo(
                f"Internal error: {type(err).__name__}: {' '.join(str(err).split())} "
                "(rerun with OCCLUGRASP_DEBUG=1 for the traceback, and please report it)",
                err=True,
            )
            sys.exit(1)

    return wrapper  # type: ignore[return-value]


def session_argument(fn: F) -> F:
    """The SESSION argument: a rosbag2 folder or a .mcap file (existence is checked by the library)."""
    return click.argument("session", type=click.Path(path_type=Path))(fn)


def session_options(fn: F) -> F:
    """Options that say how to read a session; shared by every command that opens one."""
    options = [
        click.option(
            "--depth-topic", help="Depth image topic (default: found by message type and encoding)."
        ),
        click.option(
            "--camera-info-topic", help="CameraInfo topic (default: the one with the depth frame id)."
        ),
        click.option("--joints-topic", help="JointState topic (default: the one with the robot's joints)."),
        click.option(
            "--robot",
            help="Robot model instead of the recording's /robot_description: panda, pr2 or a URDF path.",
        ),
        click.option("--world-frame", help="World frame for sessions posed by tf (default: the tf root)."),
        click.option(
            "--pose-tolerance",
            type=float,
            default=20.0,
            show_default=True,
            help="Max distance [ms] from an image stamp to the nearest joint/tf sample.",
        ),
    ]
    for option in reversed(options):
        fn = option(fn)
    return fn


def json_option(fn: F) -> F:
    return click.option("--json", "as_json", is_flag=True, help="Print JSON instead of text.")(fn)


def workdir_option(fn: F) -> F:
    return click.option(
        "--workdir",
        type=click.Path(path_type=Path, file_okay=False),
        help="Work folder for artifacts (default: occlugrasp-out/<session name>/).",
    )(fn)


def _open(session: Path, kw: dict[str, Any]) -> Any:
    from .session import open_session

    return open_session(session, _session_options(kw))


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


@cli.command()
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
    from .report.text import format_info

    desc = _open(session, kw).describe()
    click.echo(json.dumps(desc, indent=2) if as_json else format_info(desc))


def _session_options(kw: dict[str, Any]) -> Any:
    from .session import SessionOptions

    return SessionOptions(
        depth_topic=kw.pop("depth_topic"),
        camera_info_topic=kw.pop("camera_info_topic"),
        joints_topic=kw.pop("joints_topic"),
        robot=kw.pop("robot"),
        world_frame=kw.pop("world_frame"),
        pose_tolerance_ms=kw.pop("pose_tolerance"),
    )


def force_option(fn: F) -> F:
    return click.option(
        "--force", is_flag=True, help="Rerun the stage even if its artifacts are up to date."
    )(fn)


def fuse_options(fn: F) -> F:
    """Options of the fuse stage; every command that needs the map takes them."""
    options = [
        click.option(
            "--voxel-size", type=float, help="Voxel edge [m] (default: the longest side of the bounds / 224)."
        ),
        click.option(
            "--bounds",
            metavar="XMIN,YMIN,ZMIN,XMAX,YMAX,ZMAX",
            help="Workspace box in the world frame [m] (default: what the frames observe, within the robot's reach).",
        ),
        click.option("--truncation", type=float, help="TSDF truncation distance [m] (default: 4 voxels)."),
        click.option("--max-frames", type=int, help="Fuse at most this many posed frames."),
    ]
    for option in reversed(options):
        fn = option(fn)
    return fn


def _fuse_options(kw: dict[str, Any]) -> Any:
    from .mapping import Bounds, FuseOptions

    bounds = kw.pop("bounds")
    return FuseOptions(
        voxel_size=kw.pop("voxel_size"),
        bounds=None if bounds is None else Bounds.parse(bounds),
        truncation=kw.pop("truncation"),
        max_frames=kw.pop("max_frames"),
    )


@cli.command()
@session_argument
@session_options
@fuse_options
@workdir_option
@force_option
@json_option
@handle_errors
def fuse(session: Path, workdir: Path | None, force: bool, as_json: bool, **kw: Any) -> None:
    """Fuse the session's posed depth frames into a TSDF map (unknown / free / surface voxels).

    Writes tsdf.npz, surface.ply, mesh.ply, poses.npz, summary.json and fuse.png into
    <workdir>/fuse/; a rerun with the same inputs and options is a cache hit.

    \b
    Example:
      occlugrasp fuse sample_sessions/kitchen
      occlugrasp fuse room.mcap --bounds -3,-3,-1,3,3,2 --voxel-size 0.02
    """
    from .pipeline import run_fuse

    options = _fuse_options(kw)
    with _progress("fusing", as_json) as tick:
        out = run_fuse(
            session,
            session_options=_session_options(kw),
            options=options,
            workdir=workdir,
            force=force,
            progress=tick,
        )
    s = out.summary
    if as_json:
        _echo_stage_json(out)
        return
    how = "up to date (cached)" if out.cached else f"fused at {s['fps']:.1f} frames/s"
    f, v = s["frames"], s["voxels"]
    click.echo(f"fuse: {out.dir} {how}")
    click.echo(
        f"  frames: {f['used']} used of {f['total']}"
        + "".join(f"; {n} skipped: {r}" for r, n in f["skipped"].items())
    )
    click.echo(
        f"  map: {s['shape'][0]}×{s['shape'][1]}×{s['shape'][2]} voxels of {s['voxel_size']['value'] * 1000:.1f} mm"
        f" ({s['voxel_size']['why']})"
    )
    click.echo(
        f"  voxels: {v['free']:,} free, {v['surface']:,} surface, {v['unknown']:,} unknown;"
        f" {s['surface_points']:,} surface points"
    )
    for w in s.get("warnings", []):
        click.echo(f"  warning: {w}")


@cli.command()
@session_argument
@session_options
@fuse_options
@click.option(
    "--regions", "n_regions", type=int, default=2, show_default=True, help="Keep the M largest regions."
)
@click.option(
    "--camera-from",
    default="last",
    show_default=True,
    help="Where the camera is: 'last' (the last fused frame) or a fused frame index.",
)
@click.option(
    "--box",
    "box_method",
    type=click.Choice(["upright", "minimal", "pca"]),
    default="upright",
    show_default=True,
    help="How occluders' boxes are fitted.",
)
@workdir_option
@force_option
@json_option
@handle_errors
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
    from .frontiers import FrontierOptions
    from .pipeline import run_frontiers

    options = FrontierOptions(regions=n_regions, box_method=box_method)
    with _progress("fusing", as_json) as tick:
        out = run_frontiers(
            session,
            session_options=_session_options(kw),
            fuse_options=_fuse_options(kw),
            options=options,
            camera_from=camera_from,
            workdir=workdir,
            force=force,
            progress=tick,
        )
    doc = out.summary
    if as_json:
        _echo_stage_json(out)
        return
    took = doc["seconds"].get("total", 0) * 1000
    click.echo(
        f"frontiers: {out.dir} " + ("up to date (cached)" if out.cached else f"extracted in {took:.0f} ms")
    )
    cam = doc["camera_position"]
    click.echo(
        f"  camera at ({cam[0]:.3f}, {cam[1]:.3f}, {cam[2]:.3f}) m (fused frame {doc['camera_frame_index']})"
    )
    t = doc["table"]
    if t is None:
        click.echo("  table: none")
    else:
        n = ", ".join(f"{v:.3f}" for v in t["normal"])
        click.echo(f"  table: normal ({n}), {t['inliers']} points")
    reason = f": {doc['reason']}" if doc["reason"] else ""
    click.echo(f"  {len(doc['frontiers'])} occluders, {len(doc['regions'])} regions{reason}")
    for i, r in enumerate(doc["regions"]):
        m = r["mean"]
        click.echo(
            f"  region {i + 1}: mean ({m[0]:.3f}, {m[1]:.3f}, {m[2]:.3f}) m, trace {r['trace']:.4f} m², "
            f"{r['voxels']} voxels"
        )
    for d in doc["dropped"]:
        click.echo(f"  dropped: {d['reason']}")


@cli.command()
@session_argument
@session_options
@fuse_options
@click.option(
    "--method",
    type=click.Choice(["optimize", "sample"]),
    default="optimize",
    show_default=True,
    help="SQP trajectory optimization, or the cheapest of N random control sequences.",
)
@click.option("--samples", type=int, default=200, show_default=True, help="N sequences for --method sample.")
@click.option("--horizon", type=int, default=5, show_default=True, help="T planning steps.")
@click.option(
    "--regions", "n_regions", type=int, default=2, show_default=True, help="M largest regions to explore."
)
@click.option("--seed", type=int, default=0, show_default=True, help="Random seed (sampling, restarts).")
@click.option(
    "--camera-from",
    default="last",
    show_default=True,
    help="'last' or a fused frame index: where the plan starts.",
)
@workdir_option
@force_option
@json_option
@handle_errors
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
    from .frontiers import FrontierOptions
    from .pipeline import run_plan

    with _progress("fusing", as_json) as tick:
        out = run_plan(
            session,
            method=method,
            samples=samples,
            horizon=horizon,
            regions=n_regions,
            seed=seed,
            session_options=_session_options(kw),
            fuse_options=_fuse_options(kw),
            frontier_options=FrontierOptions(regions=max(n_regions, 1)),
            camera_from=camera_from,
            workdir=workdir,
            force=force,
            progress=tick,
        )
    d = out.summary
    if as_json:
        _echo_stage_json(out)
        return
    how = "up to date (cached)" if out.cached else f"planned in {d['plan_time'] * 1000:.0f} ms"
    click.echo(f"plan ({method}): {out.dir} {how}")
    if d["status"] == "nothing_to_explore":
        click.echo(f"  {d['reason']}")
        return
    click.echo(
        f"  {d['status']}: cost {d['cost']:.5g} (initial {d['initial_cost']:.5g}), {d['iterations']} iterations"
    )
    tr = d["trace"]
    if tr:
        click.echo(f"  predicted covariance trace: {tr[0]:.4g} → {tr[-1]:.4g} m² over {d['horizon']} steps")
    if d["reason"]:
        click.echo(f"  {d['reason']}")


@cli.command()
@session_argument
@session_options
@fuse_options
@click.option(
    "--handle", "handle_id", metavar="ID", help="Grasp this handle (h0, h1, ...; default: the best-scored)."
)
@click.option(
    "--seed", type=int, default=0, show_default=True, help="Random seed (sampling, IK restarts, OMPL)."
)
@workdir_option
@force_option
@json_option
@handle_errors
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
    from .pipeline import run_grasp

    with _progress("fusing", as_json) as tick:
        out = run_grasp(
            session,
            handle=handle_id,
            seed=seed,
            session_options=_session_options(kw),
            fuse_options=_fuse_options(kw),
            workdir=workdir,
            force=force,
            progress=tick,
        )
    d = out.summary
    if as_json:
        _echo_stage_json(out)
        return
    hd = d["handles_doc"]
    took = hd["seconds"].get("total", 0.0) + d["seconds"].get("total", 0.0)
    how = "up to date (cached)" if out.cached else f"done in {took:.2f} s (detection and planning)"
    click.echo(f"grasp: {out.dir} {how}")
    if not hd["found"]:
        click.echo(f"  no handle: {hd['reason']}")
        return
    click.echo(f"  {len(hd['handles'])} handle(s):")
    for h in hd["handles"]:
        s = h["score"]
        click.echo(
            f"    {h['id']}: r {h['radius'] * 100:.1f} cm, {h['length'] * 100:.0f} cm long, {h['inliers']} shells, "
            f"score {s['score']:.2f}{'' if s['reachable'] else ' (unreachable)'}"
        )
    if d["found"]:
        tr = d["trajectory"]
        click.echo(
            f"  grasp {d['handle']}: {len(tr['q'])} waypoints, {tr['duration_s']:.1f} s at "
            f"{d['speed_m_s'] * 100:.0f} cm/s; map collision-free: {d['checks']['map_collision_free']}"
        )
    else:
        click.echo(f"  {d['status']}")


@cli.command()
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
    from .cache import WorkFolder, default_workdir
    from .errors import SessionError

    if not session.exists():
        raise SessionError(f"{session} does not exist; give a rosbag2 folder or a .mcap file")
    from .files import require_regular

    require_regular(session, "session", SessionError, folder_ok=True)
    work = WorkFolder(workdir or default_workdir(session))
    rows = work.status()
    if as_json:
        out = [{"stage": r.stage, "state": r.state, "reason": r.reason} for r in rows]
        click.echo(json.dumps({"workdir": str(work.root), "stages": out}, indent=2))
        return
    click.echo(f"work folder: {work.root}")
    width = max(len(r.stage) for r in rows)
    for r in rows:
        line = f"  {r.stage:<{width}}  {r.state}"
        click.echo(line + (f" ({r.reason})" if r.reason and r.state != "up to date" else ""))


@cli.command()
@click.argument("path", type=click.Path(path_type=Path))
@click.option(
    "--out",
    type=click.Path(path_type=Path, dir_okay=False),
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
    from .report import make_report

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


@cli.group()
def sim() -> None:
    """The simulator: built-in and hand-written scenes, recorded as sessions.

    \b
    Example:
      occlugrasp sim record --scene kitchen --seed 3 --out kitchen-3
    """


@sim.command("scenes")
@json_option
@handle_errors
def sim_scenes(as_json: bool) -> None:
    """List the built-in scenes.

    \b
    Example:
      occlugrasp sim scenes --json
    """
    from .sim import BUILTIN_SCENES, load_scene

    rows = []
    for name in BUILTIN_SCENES:
        scene = load_scene(name)
        roles: dict[str, list[str]] = {}
        for obj in scene.objects:
            roles.setdefault(obj.role, []).append(obj.name)
        rows.append({"name": name, "robot": scene.robot, "objects": roles, "handles": len(scene.handles())})
    if as_json:
        click.echo(json.dumps(rows, indent=2))
        return
    for r in rows:
        hidden = ", ".join(r["objects"].get("graspable", []))
        occl = ", ".join(r["objects"].get("occluder", []) + r["objects"].get("support", []))
        click.echo(f"{r['name']:<9} {r['robot']}: graspable {hidden}; among {occl}")


@sim.command("record")
@click.option(
    "--scene", "scene_spec", required=True, help="A built-in scene (see `sim scenes`) or a scene JSON file."
)
@click.option("--seed", type=int, default=0, show_default=True, help="Trial seed: perturbation and noise.")
@click.option("--out", type=click.Path(path_type=Path), required=True, help="Session folder to write.")
@click.option(
    "--motion",
    default="sweep",
    show_default=True,
    help="sweep (5 cm sideways and back at 5 cm/s), hold (1 s still), reveal (a view of each "
    "graspable's handle in turn, 0.3 s at each) or a JSON waypoint file.",
)
@click.option("--force", is_flag=True, help="Replace --out if it exists.")
@json_option
@handle_errors
def sim_record(scene_spec: str, seed: int, out: Path, motion: str, force: bool, as_json: bool) -> None:
    """Record a simulated session of a scene: depth, camera info, joints, tf, URDF, and ground truth.

    \b
    Example:
      occlugrasp sim record --scene kitchen --seed 0 --out sessions/kitchen-0
      occlugrasp sim record --scene kitchen --seed 3 --motion reveal --out sessions/kitchen-3-reveal
      occlugrasp sim record --scene my_scene.json --motion waypoints.json --out sessions/mine
    """
    from .errors import SimError
    from .sim import load_scene, record_session

    scene = load_scene(scene_spec)
    if out.exists() and not force:
        raise SimError(f"{out} already exists; give --force to replace it")
    with _progress("rendering", as_json) as tick:
        rec = record_session(scene, out, seed=seed, motion=motion, overwrite=force, progress=tick)
    summary = {
        "session": str(rec.path),
        "scene": scene.name,
        "seed": seed,
        "frames": rec.frames,
        "duration_s": rec.duration_s,
    }
    if as_json:
        click.echo(json.dumps(summary, indent=2))
    else:
        click.echo(f"wrote {rec.path}: {rec.frames} frames over {rec.duration_s:.1f} s of scene {scene.name}")


@sim.command("serve")
@click.option(
    "--scene", "scene_spec", required=True, help="A built-in scene (see `sim scenes`) or a scene JSON file."
)
@click.option("--seed", type=int, default=0, show_default=True, help="Trial seed: perturbation and noise.")
@click.option(
    "--host",
    default="127.0.0.1",
    show_default=True,
    help="Address to listen on (127.0.0.1: this machine only).",
)
@click.option(
    "--port", type=click.IntRange(0, 65535), default=9090, show_default=True, help="0: any free port."
)
@click.option("--speed", type=float, default=1.0, show_default=True, help="Simulated seconds per second.")
@click.option("--rate-hz", type=float, help="Camera rate [Hz] (default: the scene's).")
@click.option(
    "--robot-config",
    type=click.Path(path_type=Path),
    help="Robot file (TOML or JSON) whose topic and action names to serve under (default: the client's defaults).",
)
@handle_errors
def sim_serve(
    scene_spec: str,
    seed: int,
    host: str,
    port: int,
    speed: float,
    rate_hz: float | None,
    robot_config: Path | None,
) -> None:
    """Serve a simulated trial over the rosbridge protocol, as a ROS 2 robot with a depth camera.

    Joint states, depth and camera info (realsense-ros names), /tf_static and /robot_description;
    a FollowJointTrajectory action and the controller's JointTrajectory topic; franka_msgs' grasp
    and move actions and control_msgs' GripperCommand; each grasp's outcome.

    \b
    Example:
      occlugrasp sim serve --scene pantry --seed 0 --port 9090
      occlugrasp sim serve --scene kitchen --seed 3 --speed 2 --robot-config franka-fr3.toml
    """
    from .live.links import load_robot_config
    from .live.simserve import serve
    from .sim import load_scene

    names = load_robot_config(robot_config) if robot_config is not None else None
    # A server started in the background (`... &` in a script) inherits SIGINT ignored: Ctrl-C,
    # `kill -INT` and `kill` (SIGTERM) all stop it the same clean way.
    signal.signal(signal.SIGINT, signal.default_int_handler)
    signal.signal(signal.SIGTERM, signal.default_int_handler)
    serve(
        load_scene(scene_spec),
        seed,
        host=host,
        port=port,
        speed=speed,
        rate_hz=rate_hz,
        names=names,
        say=click.echo,
    )


@sim.command("trials")
@click.option(
    "--scenes",
    default="bathroom,kitchen,shelf",
    show_default=True,
    help="Comma-separated built-in scenes (see `sim scenes`) and scene JSON files: the table's scenes.",
)
@click.option(
    "--methods",
    default="sample:10,sample:50,sample:100,sample:200,optimize",
    show_default=True,
    help="Comma-separated exploration methods: optimize, sample:N (N sampled trajectories).",
)
@click.option(
    "--trials", type=int, default=10, show_default=True, help="Trial seeds 0..N-1 per scene and method."
)
@click.option("--jobs", type=int, help="Trials at a time (default: the cores).")
@click.option(
    "--executor",
    default="local",
    show_default=True,
    help="local (a process pool), dask (a Dask LocalCluster on 127.0.0.1) or dask://HOST:PORT (a running "
    "Dask scheduler; needs pip install 'occlugrasp[dask]').",
)
@click.option("--budget", type=float, default=300.0, show_default=True, help="Most robot time per trial [s].")
@click.option(
    "--max-plans", type=int, default=40, show_default=True, help="Most exploration plans per trial."
)
@click.option("--keep-runs", is_flag=True, help="Keep each trial's run folder in OUT/runs/ (else deleted).")
@click.option("--force", is_flag=True, help="Discard OUT's trials of other settings and start over.")
@click.option(
    "--out", type=click.Path(path_type=Path), required=True, help="Trial set folder (a rerun goes on in it)."
)
@handle_errors
def sim_trials(
    scenes: str,
    methods: str,
    trials: int,
    jobs: int | None,
    executor: str,
    budget: float,
    max_plans: int,
    keep_runs: bool,
    force: bool,
    out: Path,
) -> None:
    """The paper's Table I in simulation: the run loop for every scene × method × trial seed.

    Writes OUT/trials.jsonl (one line per trial, as it finishes), OUT/settings.json and Table I as
    OUT/table.md, table.csv, table.json and table.png. A rerun with the same settings runs only the
    trials still missing (Ctrl-C loses no finished trial); other settings are refused unless --force.
    Progress (trials done, grasp rate per method) goes to stderr. Exit code 1 if a trial raised.

    \b
    Example:
      occlugrasp sim trials --out trials/table1
      occlugrasp sim trials --scenes pantry,my_scene.json --methods optimize,sample:10 --trials 3 --out t3
      occlugrasp sim trials --executor dask://10.0.0.5:8786 --trials 10 --out trials/table1
    """
    from .sim.trials import TrialOptions, default_jobs, parse_executor, parse_methods, parse_scenes

    options = TrialOptions(
        scenes=parse_scenes(scenes),
        methods=parse_methods(methods),
        trials=trials,
        budget=budget,
        max_plans=max_plans,
        jobs=default_jobs() if jobs is None else jobs,
        executor=parse_executor(executor),
        keep_runs=keep_runs,
        force=force,
    )
    from .sim.trials import run_trials

    result = run_trials(options, out, progress=_trials_progress)
    cols = result.table["columns"]
    for method in dict.fromkeys(c["method"] for c in cols):
        mine = [c["cells"] for c in cols if c["method"] == method]
        g, n = sum(c["grasped"]["value"] for c in mine), sum(c["objects"]["value"] for c in mine)
        m = sum(c["missed"]["value"] for c in mine)
        click.echo(f"  {method:<11} grasped {g} of {n} objects, missed {m}")
    click.echo(
        f"{result.done} of {result.total} trials done ({result.ran} run now, {result.skipped} before) in "
        f"{result.seconds:.0f} s; Table I: {out / 'table.md'} (.csv .json .png), trials: {out / 'trials.jsonl'}"
    )
    if result.interrupted:
        click.echo(
            f"Interrupted: the {result.done} finished trials are kept; rerun the same command to go on.",
            err=True,
        )
        sys.exit(130)
    if result.errors:
        click.echo(
            f"Error: {result.errors} trial(s) raised (their 'error' in {out / 'trials.jsonl'}); a rerun retries them",
            err=True,
        )
        sys.exit(1)


def _trials_progress(p: Any) -> None:
    """One stderr line per finished trial: done / total and the running grasp rate per method."""
    rates = ", ".join(
        f"{m} {g}/{n}" + (f" ({100 * g / n:.0f} %)" if n else "") for m, (g, n) in p.rates.items()
    )
    if p.record is None:
        click.echo(
            f"{p.total} trials: {p.total - p.to_run} done before, {p.to_run} to run, "
            + (
                f"on the workers of {p.executor}"
                if "://" in p.executor
                else f"{p.jobs} at a time ({p.executor})"
            ),
            err=True,
        )
        return
    r = p.record
    what = (
        f"error: {r['error']}"
        if r.get("error")
        else f"{r['outcome']}, grasped {r['grasped']} of {r['objects']}, missed {r['missed']}"
        + (f", collisions {r['collisions']}" if r.get("collisions") else "")
    )
    wall = f" ({r['wall_s']:.0f} s)" if r.get("wall_s") is not None else ""
    click.echo(
        f"[{p.done}/{p.total}] {r['scene']} {r['method']} seed {r['seed']}: {what}{wall}; grasped: {rates}",
        err=True,
    )


@cli.command("run")
@click.option(
    "--robot",
    "robot_uri",
    required=True,
    help="The arm: sim:NAME|PATH[?seed=N] (a simulated trial of a scene, as `sim record --seed N`) "
    "or rosbridge://HOST:PORT (a ROS 2 arm behind rosbridge_server, or `sim serve`).",
)
@click.option(
    "--robot-config",
    type=click.Path(path_type=Path),
    help="Robot file (TOML or JSON) of a rosbridge:// robot: topics, actions, timeouts (docs/robot.md).",
)
@click.option("--method", type=click.Choice(["optimize", "sample"]), default="optimize", show_default=True)
@click.option("--samples", type=int, default=10, show_default=True, help="N sampled plans (--method sample).")
@click.option(
    "--horizon", type=int, default=5, show_default=True, help="T steps per plan; T - 1 are executed."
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
    "--out", type=click.Path(path_type=Path), required=True, help="Run folder to write (new or empty)."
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
    from .live import LinkError, RunOptions, open_link, run
    from .mapping import Bounds

    drop = kw.pop("drop_joints")
    bounds = kw.pop("bounds")
    try:
        drop_joints = None if drop is None else tuple(float(v) for v in drop.split(","))
    except ValueError as err:
        raise LinkError(f"--drop-joints must be comma-separated joint angles [rad], got {drop!r}") from err
    options = RunOptions(
        drop_joints=drop_joints, bounds=None if bounds is None else Bounds.parse(bounds), **kw
    )
    from .files import check_output_folder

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
    if as_json:
        click.echo(json.dumps(doc, indent=2))
    else:
        t = doc["time_s"]
        o = doc["outcome"]
        click.echo(
            f"{o['outcome']}: {o['reason']}\n"
            f"  grasped {doc['grasped']}"
            + (f" of {doc['objects']}" if doc["objects"] is not None else "")
            + f", missed {doc['missed']}, collisions {doc['collisions']}; {doc['plans']} plans, "
            f"camera {doc['distance_m']:.2f} m\n"
            f"  time {t['total']:.1f} s: robot {t['robot']:.1f} s, computing {t['computing']:.1f} s "
            f"(frontiers {t['frontiers']:.1f}, planning {t['planning']:.1f}, fusing {t['fusing']:.1f}, "
            f"detecting {t['detecting']:.1f}, grasp planning {t['grasp_planning']:.1f}, "
            f"safety map {t['checking']:.1f})\n"
            f"  report {result.out / 'run.json'} and {result.out / 'run.png'}; recording {result.out / 'session'}"
        )
    code = {"fault": 1, "interrupted": 130}.get(doc["outcome"]["outcome"], 0)
    if code:
        sys.exit(code)


@contextlib.contextmanager
def _progress(label: str, quiet: bool) -> Iterator[Callable[[int, int], None]]:
    """A progress callback (done, total): a bar on a terminal, nothing otherwise."""
    if quiet or not sys.stderr.isatty():
        yield lambda done, total: None
        return
    bar: Any = None

    def tick(done: int, total: int) -> None:
        nonlocal bar
        if bar is None:
            bar = click.progressbar(length=total, label=label, file=sys.stderr)
            bar.__enter__()
        bar.update(done - bar.pos)

    try:
        yield tick
    finally:
        if bar is not None:
            bar.__exit__(None, None, None)


def _echo_stage_json(out: Any) -> None:
    """A stage's outcome as JSON: where its artifacts are, whether they came from the cache, its document."""
    click.echo(json.dumps({"dir": str(out.dir), "cached": out.cached, **out.summary}, indent=2))


def main() -> None:
    cli(prog_name="occlugrasp")


if __name__ == "__main__":
    main()
