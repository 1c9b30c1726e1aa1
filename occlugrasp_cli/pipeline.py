"""The offline stages as cached steps: each runs the library function of its stage on a session,
writes its artifacts into the work folder through the stage cache, and is skipped when up to date.
A later stage runs the earlier ones it needs."""

from __future__ import annotations

import json
from collections.abc import Callable
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Any

import numpy as np

from .cache import WorkFolder, default_workdir, write_json_atomic
from .errors import FusionError
from .frontiers import FrontierError, FrontierOptions, extract_regions, frontier_set_to_dict
from .mapping import FuseOptions, TsdfMap, fuse_session
from .plyio import read_cloud, read_mesh
from .session import SessionOptions, open_session

__all__ = [
    "FRONTIERS_SCHEMA",
    "FUSE_SCHEMA",
    "GRASP_SCHEMA",
    "HANDLES_SCHEMA",
    "PLAN_SCHEMA",
    "StageOutcome",
    "run_frontiers",
    "run_fuse",
    "run_grasp",
    "run_plan",
]

FUSE_SCHEMA = "occlugrasp/fuse/1"
Progress = Callable[[int, int], None]


@dataclass(frozen=True)
class StageOutcome:
    """Where a stage's artifacts are (``dir``), whether they came from the cache, and its summary."""

    stage: str
    dir: Path
    cached: bool
    summary: dict[str, Any]

    def path(self, name: str) -> Path:
        return self.dir / name


def _work(session_path: Path, workdir: Path | None) -> WorkFolder:
    return WorkFolder(workdir if workdir is not None else default_workdir(session_path))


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
    session_path = Path(session_path)
    session_options = session_options or SessionOptions()
    options = options or FuseOptions()
    from .session.bag import session_files

    # Checked before it is hashed: a FIFO or /dev/zero would block or never end.
    session_files(session_path)
    if (
        options.bounds is not None
        and options.voxel_size is not None
        and TsdfMap.bytes_needed(options.bounds, options.voxel_size) > options.max_bytes
    ):
        # Refused with the map's own message, before anything is read.
        TsdfMap(options.bounds, options.voxel_size, options.truncation, max_bytes=options.max_bytes)
    params = {"artifact_schema": FUSE_SCHEMA, "session": asdict(session_options), **options.params()}
    work = _work(session_path, workdir)
    with work.run("fuse", params, {"session": session_path}, force=force) as run:
        if not run.cached:
            session = open_session(session_path, session_options)
            result = fuse_session(session, options, progress)
            m = result.map
            m.save(run.path("tsdf.npz"))
            cloud = m.surface_cloud()
            from .plyio import write_cloud, write_mesh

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
                "session": str(session_path.resolve()),
                **result.summary,
                "surface_points": len(cloud.points),
                "warnings": [
                    *session.warnings,
                    *session.tf.conflicts,
                    *_empty_map_warnings(result.summary, len(cloud.points)),
                ],
            }
            write_json_atomic(run.path("summary.json"), summary)
            from .report.figures import fuse_figure

            fuse_figure(result, run.path("fuse.png"))
            run.summary = {
                k: summary[k] for k in ("frames", "fps", "voxel_size", "voxels", "surface_points", "warnings")
            }
    summary = json.loads((run.dir / "summary.json").read_text())
    if summary.get("schema") != FUSE_SCHEMA:
        raise FusionError(f"{run.dir / 'summary.json'} is not a fuse summary")
    return StageOutcome("fuse", run.dir, run.cached, summary)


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


FRONTIERS_SCHEMA = "occlugrasp/frontiers/1"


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
    options = options or FrontierOptions()
    fused = run_fuse(
        session_path,
        session_options=session_options,
        options=fuse_options,
        workdir=workdir,
        force=force,
        progress=progress,
    )
    with np.load(fused.path("poses.npz")) as z:
        T_all = z["T_world_camera"]
    if camera_from == "last":
        index = len(T_all) - 1
    else:
        try:
            index = int(camera_from)
        except ValueError:
            index = -1
        if not 0 <= index < len(T_all) or str(index) != camera_from.strip():
            raise FrontierError(
                f"--camera-from {camera_from!r}: give 'last' or a fused frame index 0..{len(T_all) - 1}"
            )
    T_wc = T_all[index]
    params = {"artifact_schema": FRONTIERS_SCHEMA, **asdict(options), "camera_from": camera_from}
    inputs = {
        "tsdf": fused.path("tsdf.npz"),
        "surface": fused.path("surface.ply"),
        "poses": fused.path("poses.npz"),
    }
    work = _work(Path(session_path), workdir)
    with work.run("frontiers", params, inputs, force=force) as run:
        if not run.cached:
            tsdf_map = TsdfMap.load(fused.path("tsdf.npz"))
            surface = np.asarray(read_cloud(fused.path("surface.ply")).points)
            fs = extract_regions(tsdf_map, T_wc[:3, 3], options, surface_points=surface)
            doc = frontier_set_to_dict(fs)
            doc = {
                "schema": FRONTIERS_SCHEMA,
                "camera_from": camera_from,
                "camera_frame_index": index,
                "T_world_camera": T_wc.tolist(),
                **doc,
                "options": asdict(options),
            }
            write_json_atomic(run.path("regions.json"), doc)
            from .report.figures import frontiers_figure

            frontiers_figure(fs, surface, fused.summary["intrinsics"], T_wc, run.path("frontiers.png"))
            run.summary = {
                "regions": len(fs.regions),
                "frontiers": len(fs.frontiers),
                "reason": fs.reason,
                "seconds": fs.seconds,
            }
    doc = json.loads(run.path("regions.json").read_text())
    return StageOutcome("frontiers", run.dir, run.cached, doc)


PLAN_SCHEMA = "occlugrasp/plan/1"


def run_plan(
    session_path: str | Path,
    *,
    method: str = "optimize",
    samples: int = 200,
    horizon: int = 5,
    regions: int = 2,
    seed: int = 0,
    session_options: SessionOptions | None = None,
    fuse_options: FuseOptions | None = None,
    frontier_options: FrontierOptions | None = None,
    camera_from: str = "last",
    workdir: Path | None = None,
    force: bool = False,
    progress: Progress | None = None,
) -> StageOutcome:
    """The ``plan`` stage (runs frontiers, and fuse, first when needed): ``plan/<method>.json`` and a figure.

    Plans from the joints of the fused frame the frontiers were cast from.
    """
    from .planning import METHODS, PlanningError, make_planner, plan_exploration

    if method not in METHODS:
        raise PlanningError(f"unknown planning method {method!r}; valid: {', '.join(METHODS)}")
    planner = make_planner(method, samples=samples)  # validates N before any work
    if isinstance(horizon, bool) or horizon < 1:
        raise PlanningError(f"the horizon T (steps) must be an integer >= 1, got {horizon!r}")
    from .limits import HORIZON

    # Refused before any stage runs: the planning problem checks again, but only after fusing.
    HORIZON.check(horizon, f"--horizon {horizon}", option="--horizon")
    if isinstance(regions, bool) or regions < 1:
        raise PlanningError(f"the number of regions M must be an integer >= 1, got {regions!r}")
    if isinstance(seed, bool) or not isinstance(seed, (int, np.integer)) or seed < 0:
        raise PlanningError(f"--seed must be an integer >= 0, got {seed!r}")
    session_options = session_options or SessionOptions()
    front = run_frontiers(
        session_path,
        session_options=session_options,
        fuse_options=fuse_options,
        options=frontier_options,
        camera_from=camera_from,
        workdir=workdir,
        force=force,
        progress=progress,
    )
    fuse_dir = front.dir.parent / "fuse"
    params = {
        "artifact_schema": PLAN_SCHEMA,
        "method": method,
        "samples": samples if method == "sample" else None,
        "horizon": horizon,
        "regions": regions,
        "seed": seed,
    }
    inputs = {
        "regions": front.path("regions.json"),
        "poses": fuse_dir / "poses.npz",
        "session": Path(session_path),
    }
    # One folder per method (plan/optimize/, plan/sample/): both plans can be kept and compared.
    work = WorkFolder(_work(Path(session_path), workdir).root / "plan")
    with work.run(method, params, inputs, force=force) as run:
        if not run.cached:
            with np.load(fuse_dir / "poses.npz") as z:
                joints = z["joints"]
            if joints.size == 0:
                raise PlanningError(
                    "planning needs the arm's joints, but this session is posed by tf (no joint states)"
                )
            q0 = joints[int(front.summary["camera_frame_index"])]
            session = open_session(session_path, session_options)
            robot = session.robot
            assert robot is not None
            from .belief import CameraModel
            from .frontiers import frontier_set_from_dict
            from .session import Intrinsics

            fuse_summary = json.loads((fuse_dir / "summary.json").read_text())
            camera = CameraModel(Intrinsics(**fuse_summary["intrinsics"]))
            fs = frontier_set_from_dict(front.summary)
            result = plan_exploration(
                robot,
                fs,
                q0,
                planner,
                np.random.default_rng(seed),
                horizon=horizon,
                regions=regions,
                camera=camera,
            )
            doc = {
                "schema": PLAN_SCHEMA,
                **result.to_dict(),
                "seed": seed,
                "regions": regions,
                "robot": robot.name,
                "joint_names": list(robot.joint_names),
            }
            write_json_atomic(run.path(f"{method}.json"), doc)
            from .report.figures import plan_figure

            surface = np.asarray(read_cloud(fuse_dir / "surface.ply").points)
            plan_figure(result, fs, surface, run.path(f"{method}.png"))
            run.summary = {
                "method": method,
                "cost": result.cost,
                "status": result.status,
                "plan_time": result.plan_time,
            }
    doc = json.loads(run.path(f"{method}.json").read_text())
    return StageOutcome("plan", run.dir, run.cached, doc)


HANDLES_SCHEMA = "occlugrasp/handles/1"
GRASP_SCHEMA = "occlugrasp/grasp/1"


def run_grasp(
    session_path: str | Path,
    *,
    handle: str | None = None,
    seed: int = 0,
    session_options: SessionOptions | None = None,
    fuse_options: FuseOptions | None = None,
    handle_options: Any = None,
    grasp_options: Any = None,
    workdir: Path | None = None,
    force: bool = False,
    progress: Progress | None = None,
) -> StageOutcome:
    """The ``grasp`` stage (runs ``fuse`` first when needed): ``handles.json``, ``grasp.json``, ``grasp.png``.

    Detects handles on the fused surface, scores them and plans a grasp of the best one (or of
    ``handle``) from the last fused frame's joints. No handle, or a handle that can't be grasped, is
    a result that says why, not an error; an unknown ``handle`` id is an error listing the valid ids.
    """
    from dataclasses import replace

    from .grasping import GraspError, GraspOptions, HandleOptions, find_and_plan_grasp, gripper_for

    handle_options = handle_options or HandleOptions()
    grasp_options = replace(grasp_options or GraspOptions(), handle=handle)
    if isinstance(seed, bool) or not isinstance(seed, int) or seed < 0:
        raise GraspError(f"--seed must be an integer >= 0, got {seed!r}")
    session_options = session_options or SessionOptions()
    fused = run_fuse(
        session_path,
        session_options=session_options,
        options=fuse_options,
        workdir=workdir,
        force=force,
        progress=progress,
    )
    params = {
        "artifact_schema": GRASP_SCHEMA,
        "handles": handle_options.params(),
        "grasp": grasp_options.params(),
        "seed": seed,
    }
    inputs = {
        "tsdf": fused.path("tsdf.npz"),
        "surface": fused.path("surface.ply"),
        "mesh": fused.path("mesh.ply"),
        "poses": fused.path("poses.npz"),
        "session": Path(session_path),
    }
    work = _work(Path(session_path), workdir)
    with work.run("grasp", params, inputs, force=force) as run:
        if not run.cached:
            with np.load(fused.path("poses.npz")) as z:
                joints = z["joints"]
                T_all = z["T_world_camera"]
            if joints.size == 0:
                raise GraspError(
                    "grasping needs the arm's joints, but this session is posed by tf (no joint states)"
                )
            robot = open_session(session_path, session_options).robot
            assert robot is not None
            cloud = read_cloud(fused.path("surface.ply"))
            points = np.asarray(cloud.points)
            from .session import Intrinsics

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
            grasp_doc = {
                "schema": GRASP_SCHEMA,
                **plan.to_dict(),
                "robot": robot.name,
                "joint_names": list(robot.joint_names),
                "tcp_frame": gripper_for(robot.name).tcp_frame,
                "speed_m_s": gripper_for(robot.name).speed,
                "table": table.to_dict() if table is not None else None,
                "seed": seed,
                "options": grasp_options.params(),
            }
            write_json_atomic(run.path("grasp.json"), grasp_doc)
            from .report.figures import grasp_figure

            grasp_figure(detection, plan, robot, points, run.path("grasp.png"))
            run.summary = {
                "handles": len(detection.handles),
                "found": plan.found,
                "handle": plan.handle,
                "status": plan.status,
            }
    doc = json.loads(run.path("grasp.json").read_text())
    doc["handles_doc"] = json.loads(run.path("handles.json").read_text())
    return StageOutcome("grasp", run.dir, run.cached, doc)
