"""``occlugrasp sim``: built-in and hand-written scenes, recorded as sessions, served as a robot,
and run as the paper's Table I."""

from __future__ import annotations

import json
import signal
import sys
from pathlib import Path
from typing import Any

import click

from .options import NonEmptyPath, json_option
from .shell import handle_errors, progress

__all__ = ["sim"]


def _scene_option(fn: Any) -> Any:
    return click.option(
        "--scene",
        "scene_spec",
        required=True,
        help="A built-in scene (see `sim scenes`) or a scene JSON file.",
    )(fn)


def _trial_seed_option(fn: Any) -> Any:
    return click.option(
        "--seed", type=int, default=0, show_default=True, help="Trial seed: perturbation and noise."
    )(fn)


@click.group()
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
    from ..report.text import format_scenes
    from ..sim.catalog import scene_summaries

    rows = scene_summaries()
    click.echo(json.dumps(rows, indent=2) if as_json else format_scenes(rows))


@sim.command("record")
@_scene_option
@_trial_seed_option
@click.option("--out", type=NonEmptyPath(path_type=Path), required=True, help="Session folder to write.")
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
    from ..errors import SimError
    from ..sim import load_scene, record_session

    scene = load_scene(scene_spec)
    if out.exists() and not force:
        raise SimError(f"{out} already exists; give --force to replace it")
    with progress("rendering", as_json) as tick:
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
@_scene_option
@_trial_seed_option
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
    type=NonEmptyPath(path_type=Path),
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
    from ..live.links import load_robot_config
    from ..live.simserve import serve
    from ..sim import load_scene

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
    "--out",
    type=NonEmptyPath(path_type=Path),
    required=True,
    help="Trial set folder (a rerun goes on in it).",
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
    from ..report.text import format_trials
    from ..sim.trials import (
        TrialOptions,
        default_jobs,
        parse_executor,
        parse_methods,
        parse_scenes,
        run_trials,
    )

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
    result = run_trials(options, out, progress=_trials_progress)
    click.echo(format_trials(result, out))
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
    from ..report.text import format_trial_progress

    click.echo(format_trial_progress(p), err=True)
