"""The offline stages as cached steps: each runs the library function of its stage on a session,
writes its artifacts into the work folder through the stage cache, and is skipped when up to date.
A later stage runs the earlier ones it needs, and receives their outcomes."""

from __future__ import annotations

import json
from collections.abc import Callable
from dataclasses import asdict, dataclass, field, replace
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np

from .cache import StageRun, WorkFolder, default_workdir, write_json_atomic
from .errors import FusionError, OcclugraspError
from .frontiers import FrontierError, FrontierOptions, extract_regions, frontier_set_to_dict
from .mapping import FuseOptions, TsdfMap, check_map, fuse_session
from .plyio import read_cloud, read_mesh
from .session import SessionOptions, open_session
from .stage_options import GraspStageOptions, PlanStageOptions

if TYPE_CHECKING:
    from .grasping import GraspOptions, HandleOptions
    from .planning import Planner
    from .robot import RobotModel

__all__ = [
    "FRONTIERS_SCHEMA",
    "FUSE_SCHEMA",
    "GRASP_SCHEMA",
    "HANDLES_SCHEMA",
    "PLAN_SCHEMA",
    "GraspStageOptions",
    "PlanStageOptions",
    "StageOutcome",
    "run_frontiers",
    "run_fuse",
    "run_grasp",
    "run_plan",
]

FUSE_SCHEMA = "occlugrasp/fuse/1"
FRONTIERS_SCHEMA = "occlugrasp/frontiers/1"
PLAN_SCHEMA = "occlugrasp/plan/1"
HANDLES_SCHEMA = "occlugrasp/handles/1"
GRASP_SCHEMA = "occlugrasp/grasp/1"
Progress = Callable[[int, int], None]
Warn = Callable[[str], None]


@dataclass(frozen=True)
class StageOutcome:
    """Where a stage's artifacts are (``dir``), whether they came from the cache, and its summary."""

    stage: str
    dir: Path
    cached: bool
    summary: dict[str, Any]

    def path(self, name: str) -> Path:
        return self.dir / name


@dataclass(frozen=True)
class _Session:
    """What every stage of one session shares: the session, how it is read and mapped, where the
    artifacts go, whether to rerun, and the progress of fusing."""

    path: Path
    options: SessionOptions = field(default_factory=SessionOptions)
    fuse_options: FuseOptions | None = None
    workdir: Path | None = None
    force: bool = False
    progress: Progress | None = None

    def work(self, *under: str) -> WorkFolder:
        root = self.workdir if self.workdir is not None else default_workdir(self.path)
        return WorkFolder(root.joinpath(*under))

    def fuse(self) -> StageOutcome:
        return _fuse(self, self.fuse_options or FuseOptions())

    def robot(self) -> RobotModel:
        """The session's robot (what ``--robot`` or the recording names)."""
        robot = open_session(self.path, self.options).robot
        assert robot is not None
        return robot


def run_fuse(
    session_path: str | Path,
    *,
    session_options: SessionOptions | None = None,
    options: FuseOptions | None = None,
    workdir: Path | None = None,
    force: bool = False,
    progress: Progress | None = None,
) -> StageOutcome:
    """The ``fuse`` stage: ``tsdf.npz``, ``surface.ply``, ``mesh.ply``, ``poses.npz``, ``summary.json``, ``fuse.png``."""
    up = _Session(Path(session_path), session_options or SessionOptions(), options, workdir, force, progress)
    return up.fuse()


def _fuse(up: _Session, options: FuseOptions) -> StageOutcome:
    from .session.bag import session_files

    session_path = up.path
    session_options = up.options
    # Checked before it is hashed: a FIFO or /dev/zero would block or never end.
    session_files(session_path)
    if options.bounds is not None and options.voxel_size is not None:  # refused before anything is read
        check_map(options.bounds, options.voxel_size, options.truncation, max_bytes=options.max_bytes)
    params = {"artifact_schema": FUSE_SCHEMA, "session": asdict(session_options), **options.params()}
    with up.work().run("fuse", params, {"session": session_path}, force=up.force) as run:
        if not run.cached:
            _write_fuse(run, up, options)
    summary = json.loads((run.dir / "summary.json").read_text())
    if summary.get("schema") != FUSE_SCHEMA:
        raise FusionError(f"{run.dir / 'summary.json'} is not a fuse summary")
    return StageOutcome("fuse", run.dir, run.cached, summary)


def _write_fuse(run: StageRun, up: _Session, options: FuseOptions) -> None:
    """Fuse the session and write the fuse stage's artifacts into ``run``."""
    from .plyio import write_cloud, write_mesh
    from .report.figures import fuse_figure

    session = open_session(up.path, up.options)
    result = fuse_session(session, options, up.progress)
    m = result.map
    m.save(run.path("tsdf.npz"))
    cloud = m.surface_cloud()
    # An empty cloud is written too: an empty map is a result (said below), not a failure.
    write_cloud(run.path("surface.ply"), cloud)
    write_mesh(run.path("mesh.ply"), m.mesh())
    with open(run.path("poses.npz"), "wb") as f:
        np.savez(
            f,
            stamps_ns=result.stamps_ns,
            T_world_camera=result.T_world_camera,
            joints=result.joints if result.joints is not None else np.zeros((0, 0)),
        )
    summary = {
        "schema": FUSE_SCHEMA,
        "session": str(up.path.resolve()),
        **result.summary,
        "surface_points": len(cloud.points),
        "warnings": [
            *session.warnings,
            *session.tf.conflicts,
            *_empty_map_warnings(result.summary, len(cloud.points)),
        ],
    }
    write_json_atomic(run.path("summary.json"), summary)
    fuse_figure(result, run.path("fuse.png"))
    run.summary = {
        k: summary[k] for k in ("frames", "fps", "voxel_size", "voxels", "surface_points", "warnings")
    }


def _empty_map_warnings(summary: dict[str, Any], surface_points: int) -> list[str]:
    """Why a map holds no surface, as a warning (an empty map is a result, not a failure)."""
    if surface_points:
        return []
    v = summary["voxels"]
    size = summary["voxel_size"]["value"]
    shape = summary["shape"]
    if min(shape) < 8:  # a TSDF needs a few voxels across a surface's truncation band
        return [
            f"the map has no surface: {size * 1000:.0f} mm voxels make a map of only "
            f"{'×'.join(map(str, shape))} voxels, too coarse to hold a surface; use a smaller --voxel-size"
        ]
    if not v["free"]:
        return [
            "the map is empty: no depth return of the fused frames falls inside the bounds (bounds away "
            "from what the camera saw, depth values out of range, or intrinsics that aim the rays elsewhere)"
        ]
    return [
        f"the map has no surface: the frames observed free space but no surface at {size * 1000:.1f} mm "
        "voxels (a voxel size coarser than the objects, or depth that ends outside the bounds)"
    ]


def _camera_index(camera_from: str, frames: int) -> int:
    """The fused frame ``camera_from`` names: ``last`` or an index in ``0..frames - 1``."""
    if camera_from == "last":
        return frames - 1
    try:
        index = int(camera_from)
    except ValueError:
        index = -1
    if not 0 <= index < frames or str(index) != camera_from.strip():
        raise FrontierError(
            f"camera_from {camera_from!r}: give 'last' or a fused frame index 0..{frames - 1}"
        )
    return index


def run_frontiers(
    session_path: str | Path,
    *,
    session_options: SessionOptions | None = None,
    fuse_options: FuseOptions | None = None,
    options: FrontierOptions | None = None,
    camera_from: str = "last",
    workdir: Path | None = None,
    force: bool = False,
    progress: Progress | None = None,
) -> StageOutcome:
    """The ``frontiers`` stage (runs ``fuse`` first when needed): ``regions.json`` and ``frontiers.png``.

    ``camera_from`` is ``last`` (the last fused frame's camera) or the index of a fused frame.
    """
    up = _Session(
        Path(session_path), session_options or SessionOptions(), fuse_options, workdir, force, progress
    )
    return _frontiers(up, up.fuse(), options or FrontierOptions(), camera_from)


def _frontiers(up: _Session, fused: StageOutcome, options: FrontierOptions, camera_from: str) -> StageOutcome:
    with np.load(fused.path("poses.npz")) as z:
        T_all = z["T_world_camera"]
    index = _camera_index(camera_from, len(T_all))
    T_wc = T_all[index]
    params = {"artifact_schema": FRONTIERS_SCHEMA, **asdict(options), "camera_from": camera_from}
    inputs = {
        "tsdf": fused.path("tsdf.npz"),
        "surface": fused.path("surface.ply"),
        "poses": fused.path("poses.npz"),
    }
    with up.work().run("frontiers", params, inputs, force=up.force) as run:
        if not run.cached:
            from .report.figures import frontiers_figure

            tsdf_map = TsdfMap.load(fused.path("tsdf.npz"))
            surface = np.asarray(read_cloud(fused.path("surface.ply")).points)
            fs = extract_regions(tsdf_map, T_wc[:3, 3], options, surface_points=surface)
            doc = {
                "schema": FRONTIERS_SCHEMA,
                "camera_from": camera_from,
                "camera_frame_index": index,
                "T_world_camera": T_wc.tolist(),
                **frontier_set_to_dict(fs),
                "options": asdict(options),
            }
            write_json_atomic(run.path("regions.json"), doc)
            frontiers_figure(fs, surface, fused.summary["intrinsics"], T_wc, run.path("frontiers.png"))
            run.summary = {
                "regions": len(fs.regions),
                "frontiers": len(fs.frontiers),
                "reason": fs.reason,
                "seconds": fs.seconds,
            }
    doc = json.loads(run.path("regions.json").read_text())
    return StageOutcome("frontiers", run.dir, run.cached, doc)


def _joints(fused: StageOutcome, stage: str, error: type[OcclugraspError]) -> tuple[np.ndarray, np.ndarray]:
    """The fused frames' joints (N, n) [rad] and camera poses (N, 4, 4); ``error`` if the session has no joints."""
    with np.load(fused.path("poses.npz")) as z:
        joints, T_all = z["joints"], z["T_world_camera"]
    if joints.size == 0:
        raise error(f"{stage} needs the arm's joints, but this session is posed by tf (no joint states)")
    return joints, T_all


def run_plan(
    session_path: str | Path,
    options: PlanStageOptions | None = None,
    *,
    session_options: SessionOptions | None = None,
    fuse_options: FuseOptions | None = None,
    frontier_options: FrontierOptions | None = None,
    camera_from: str = "last",
    workdir: Path | None = None,
    force: bool = False,
    progress: Progress | None = None,
    warn: Warn | None = None,
) -> StageOutcome:
    """The ``plan`` stage (runs frontiers, and fuse, first when needed): ``plan/<method>.json`` and a figure.

    Plans from the joints of the fused frame the frontiers were cast from. ``warn`` hears, in one
    line, when fewer regions were found than ``options.regions`` asks for.
    """
    options = options or PlanStageOptions()
    planner = options.planner()
    up = _Session(
        Path(session_path), session_options or SessionOptions(), fuse_options, workdir, force, progress
    )
    fused = up.fuse()
    front = _frontiers(up, fused, frontier_options or FrontierOptions(), camera_from)
    found = len(front.summary["regions"])
    if warn is not None and 0 < found < options.regions:
        warn(f"regions {options.regions}: only {found} occluded region(s) found; planning for {found}")
    params = {"artifact_schema": PLAN_SCHEMA, **options.params()}
    inputs = {"regions": front.path("regions.json"), "poses": fused.path("poses.npz"), "session": up.path}
    # One folder per method (plan/optimize/, plan/sample/): both plans can be kept and compared.
    with up.work("plan").run(options.method, params, inputs, force=up.force) as run:
        if not run.cached:
            _write_plan(run, up, fused, front, options, planner)
    doc = json.loads(run.path(f"{options.method}.json").read_text())
    return StageOutcome("plan", run.dir, run.cached, doc)


def _write_plan(
    run: StageRun,
    up: _Session,
    fused: StageOutcome,
    front: StageOutcome,
    options: PlanStageOptions,
    planner: Planner,
) -> None:
    """Plan from the frontiers' camera frame and write the plan stage's artifacts into ``run``."""
    from .belief import CameraModel
    from .frontiers import frontier_set_from_dict
    from .planning import PlanningError, plan_exploration
    from .report.figures import plan_figure
    from .session import Intrinsics

    joints, _ = _joints(fused, "planning", PlanningError)
    q0 = joints[int(front.summary["camera_frame_index"])]
    robot = up.robot()
    camera = CameraModel(Intrinsics(**fused.summary["intrinsics"]))
    fs = frontier_set_from_dict(front.summary)
    result = plan_exploration(
        robot,
        fs,
        q0,
        planner,
        np.random.default_rng(options.seed),
        horizon=options.horizon,
        regions=options.regions,
        camera=camera,
    )
    doc = {
        "schema": PLAN_SCHEMA,
        **result.to_dict(),
        "seed": options.seed,
        "regions": options.regions,
        "robot": robot.name,
        "joint_names": list(robot.joint_names),
    }
    write_json_atomic(run.path(f"{options.method}.json"), doc)
    surface = np.asarray(read_cloud(fused.path("surface.ply")).points)
    plan_figure(result, fs, surface, run.path(f"{options.method}.png"))
    run.summary = {
        "method": options.method,
        "cost": result.cost,
        "status": result.status,
        "plan_time": result.plan_time,
    }


def run_grasp(
    session_path: str | Path,
    options: GraspStageOptions | None = None,
    *,
    session_options: SessionOptions | None = None,
    fuse_options: FuseOptions | None = None,
    workdir: Path | None = None,
    force: bool = False,
    progress: Progress | None = None,
) -> StageOutcome:
    """The ``grasp`` stage (runs ``fuse`` first when needed): ``handles.json``, ``grasp.json``, ``grasp.png``.

    Detects handles on the fused surface, scores them and plans a grasp of the best one (or of the
    grasp options' ``handle``) from the last fused frame's joints. No handle, or a handle that can't
    be grasped, is a result that says why, not an error; an unknown ``handle`` id is an error
    listing the valid ids.
    """
    from .grasping import GraspOptions, HandleOptions

    options = options or GraspStageOptions()
    options = replace(
        options, handles=options.handles or HandleOptions(), grasp=options.grasp or GraspOptions()
    )
    up = _Session(
        Path(session_path), session_options or SessionOptions(), fuse_options, workdir, force, progress
    )
    fused = up.fuse()
    assert options.handles is not None and options.grasp is not None
    params = {
        "artifact_schema": GRASP_SCHEMA,
        "handles": options.handles.params(),
        "grasp": options.grasp.params(),
        "seed": options.seed,
    }
    inputs = {
        "tsdf": fused.path("tsdf.npz"),
        "surface": fused.path("surface.ply"),
        "mesh": fused.path("mesh.ply"),
        "poses": fused.path("poses.npz"),
        "session": up.path,
    }
    with up.work().run("grasp", params, inputs, force=up.force) as run:
        if not run.cached:
            _write_grasp(run, up, fused, options.handles, options.grasp, options.seed)
    doc = json.loads(run.path("grasp.json").read_text())
    doc["handles_doc"] = json.loads(run.path("handles.json").read_text())
    return StageOutcome("grasp", run.dir, run.cached, doc)


def _write_grasp(
    run: StageRun,
    up: _Session,
    fused: StageOutcome,
    handle_options: HandleOptions,
    grasp_options: GraspOptions,
    seed: int,
) -> None:
    """Detect handles, plan a grasp and write the grasp stage's artifacts into ``run``."""
    from .grasping import GraspError, find_and_plan_grasp, gripper_for
    from .report.figures import grasp_figure
    from .session import Intrinsics

    joints, T_all = _joints(fused, "grasping", GraspError)
    robot = up.robot()
    cloud = read_cloud(fused.path("surface.ply"))
    points = np.asarray(cloud.points)
    detection, plan, table = find_and_plan_grasp(
        robot,
        TsdfMap.load(fused.path("tsdf.npz")),
        points,
        np.asarray(cloud.normals) if cloud.has_normals() else None,
        T_all,
        joints,
        Intrinsics(**fused.summary["intrinsics"]),
        surface_mesh=read_mesh(fused.path("mesh.ply")),
        handle_options=handle_options,
        options=grasp_options,
        rng=np.random.default_rng(seed),
    )
    handles_doc = {
        "schema": HANDLES_SCHEMA,
        **detection.to_dict(),
        "scores": {hid: s.to_dict() for hid, s in plan.scores.items()},
        "options": handle_options.params(),
    }
    for h in handles_doc["handles"]:
        h["score"] = handles_doc["scores"][h["id"]]
    write_json_atomic(run.path("handles.json"), handles_doc)
    gripper = gripper_for(robot.name)
    grasp_doc = {
        "schema": GRASP_SCHEMA,
        **plan.to_dict(),
        "robot": robot.name,
        "joint_names": list(robot.joint_names),
        "tcp_frame": gripper.tcp_frame,
        "speed_m_s": gripper.speed,
        "table": table.to_dict() if table is not None else None,
        "seed": seed,
        "options": grasp_options.params(),
    }
    write_json_atomic(run.path("grasp.json"), grasp_doc)
    grasp_figure(detection, plan, robot, points, run.path("grasp.png"))
    run.summary = {
        "handles": len(detection.handles),
        "found": plan.found,
        "handle": plan.handle,
        "status": plan.status,
    }
