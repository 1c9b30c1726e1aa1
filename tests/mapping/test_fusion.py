"""fuse_session on sessions: accuracy against simulated ground truth, skipped frames, bounds."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import open3d as o3d
import pytest

from occlugrasp_cli.errors import FusionError
from occlugrasp_cli.mapping import Bounds, FuseOptions, fuse_session, session_bounds
from occlugrasp_cli.session import open_session
from occlugrasp_cli.sim import load_scene, record_session

from ..sim.test_scene import SMALL_SCENE, write_scene


@pytest.fixture(scope="module")
def small_recording(tmp_path_factory) -> Path:
    tmp = tmp_path_factory.mktemp("rec")
    doc = {**SMALL_SCENE, "camera": {**SMALL_SCENE["camera"], "noise": "kinect"}}
    return record_session(load_scene(write_scene(tmp, doc)), tmp / "small", seed=2).path


def test_accuracy_against_the_true_surface(small_recording: Path) -> None:
    voxel = 0.01
    result = fuse_session(open_session(small_recording), FuseOptions(voxel_size=voxel))
    truth = o3d.io.read_triangle_mesh(str(small_recording / "truth_mesh.ply"))
    scene = o3d.t.geometry.RaycastingScene()
    scene.add_triangles(o3d.t.geometry.TriangleMesh.from_legacy(truth))
    pts = result.map.surface_points()
    assert len(pts) > 1000
    dist = scene.compute_distance(o3d.core.Tensor(pts.astype(np.float32))).numpy()
    assert np.median(dist) <= 0.5 * voxel
    assert np.percentile(dist, 95) <= 2 * voxel
    # Free voxels inside true objects: fewer than 0.1 %.
    free = np.argwhere(result.map.free)
    centres = result.map.index_to_world(free).astype(np.float32)
    inside = scene.compute_occupancy(o3d.core.Tensor(centres)).numpy() > 0.5
    assert inside.mean() < 1e-3
    # The wall hides the can: the can's centre voxel is unknown.
    ijk = result.map.world_to_index([[0.85, 0.0, 0.075]])[0]
    assert result.map.unknown[tuple(ijk)]


def test_summary_counts_frames_and_explains_choices(small_recording: Path) -> None:
    session = open_session(small_recording)
    result = fuse_session(session, FuseOptions(max_frames=5))
    s = result.summary
    assert s["frames"]["used"] == 5 and s["frames"]["skipped"] == {
        "beyond --max-frames": len(session.poses.valid) - 5
    }
    assert "reach" in s["bounds"]["why"] and "224" in s["voxel_size"]["why"]
    assert sum(s["voxels"].values()) == int(np.prod(s["shape"]))
    assert result.T_world_camera.shape == (5, 4, 4) and result.joints.shape == (5, 7)
    bounds, _ = session_bounds(session)
    # The wall's front face (x = 0.65) and the table top (z = 0) are inside the automatic bounds.
    assert bounds.lo[0] < 0.65 < bounds.hi[0] and bounds.lo[2] < 0.0 < bounds.hi[2]


def test_frames_without_pose_or_depth_are_counted(make_session) -> None:
    truth = make_session(frames=6, joint_gap=(0.205, 0.455), blank_frames=(1,))
    result = fuse_session(open_session(truth.path), FuseOptions(voxel_size=0.01))
    s = result.summary["frames"]
    assert s["used"] == 3 and s["posed"] == 4
    assert s["skipped"] == {"no joint sample within 20 ms": 2, "no valid depth pixel": 1}
    assert result.stamps_ns.tolist() == truth.stamps_ns[[0, 2, 5]].tolist()


def test_no_usable_frame_is_an_error(make_session) -> None:
    truth = make_session(frames=3, blank_frames=(0, 1, 2))
    with pytest.raises(FusionError, match="all 3 posed frames have no valid depth pixel"):
        fuse_session(
            open_session(truth.path),
            FuseOptions(bounds=Bounds((0, -0.5, -0.2), (1, 0.5, 0.8)), voxel_size=0.02),
        )
    with pytest.raises(FusionError, match="no depth returns"):
        fuse_session(open_session(truth.path))


@pytest.mark.parametrize(
    ("kw", "needle"),
    [
        ({"voxel_size": 0.0}, "voxel size"),
        ({"max_frames": 0}, "max frames"),
        ({"truncation": -1.0}, "truncation"),
        # bools are not numbers (True once passed as a voxel size of 1 m)
        ({"voxel_size": True}, r"voxel size must be a finite number > 0 \[m\], got True"),
        ({"truncation": True}, "truncation must be a finite number"),
        ({"max_frames": True}, "max frames must be an integer >= 1, got True"),
        ({"max_frames": 2.5}, "max frames must be an integer"),
        ({"truncation": 1e300}, r"truncation must be a finite number in \(0, 1\] \[m\]"),
        ({"max_bytes": 0}, "max_bytes"),
    ],
)
def test_bad_options(kw: dict, needle: str) -> None:
    with pytest.raises(FusionError, match=needle):
        FuseOptions(**kw)


def test_frames_read_ahead_come_in_order_and_the_readers_error_is_raised() -> None:
    import threading

    from occlugrasp_cli.errors import SessionError
    from occlugrasp_cli.mapping.fusion import _prefetched

    def frames(n: int, fail: bool):
        yield from range(n)
        if fail:
            raise SessionError("a depth message is malformed")

    assert list(_prefetched(frames(7, False))) == list(range(7))
    got = []
    with pytest.raises(SessionError, match="malformed"):
        for f in _prefetched(frames(5, True)):
            got.append(f)
    assert got == list(range(5))  # what was read before the error is fused first
    before = threading.active_count()
    for f in _prefetched(frames(1000, False)):
        if f == 3:
            break  # a caller that stops early leaves no reader behind
    assert threading.active_count() == before
