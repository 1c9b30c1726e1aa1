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
import open3d as o3d

from .cache import WorkFolder, default_workdir, write_json_atomic
from .errors import FusionError, InternalError
from .frontiers import FrontierError, FrontierOptions, extract_regions, frontier_set_to_dict
from .mapping import FuseOptions, TsdfMap, fuse_session
from .session import SessionOptions, open_session

__all__ = ["FRONTIERS_SCHEMA", "FUSE_SCHEMA", "StageOutcome", "run_frontiers", "run_fuse"]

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
    if not session_path.exists():
        from .errors import SessionError

        raise SessionError(f"{session_path} does not exist; give a rosbag2 folder or a .mcap file")
    if options.bounds is not None and options.voxel_size is not None:
        # Refuse an impossible map before reading anything.
        side = float(np.max(options.bounds.extent))
        res = int(np.ceil(side / options.voxel_size - 1e-9))
        if TsdfMap.bytes_needed(res) > options.max_bytes:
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
            if not o3d.io.write_point_cloud(str(run.path("surface.ply")), cloud):
                raise InternalError(f"could not write {run.path('surface.ply')}")
            if not o3d.io.write_triangle_mesh(str(run.path("mesh.ply")), m.mesh()):
                raise InternalError(f"could not write {run.path('mesh.ply')}")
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
            }
            write_json_atomic(run.path("summary.json"), summary)
            from .report.figures import fuse_figure

            fuse_figure(result, run.path("fuse.png"))
            run.summary = {k: summary[k] for k in ("frames", "fps", "voxel_size", "voxels", "surface_points")}
    summary = json.loads((run.dir / "summary.json").read_text())
    if summary.get("schema") != FUSE_SCHEMA:
        raise FusionError(f"{run.dir / 'summary.json'} is not a fuse summary")
    return StageOutcome("fuse", run.dir, run.cached, summary)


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
            surface = np.asarray(o3d.io.read_point_cloud(str(fused.path("surface.ply"))).points)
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
