"""`sim record`: sessions that the reader and rosbags open, every frame posed, reproducible."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import open3d as o3d
from click.testing import CliRunner
from rosbags.highlevel import AnyReader
from rosbags.typesys import Stores, get_typestore

from occlugrasp_cli.cli import cli
from occlugrasp_cli.session import open_session
from occlugrasp_cli.sim import SimWorld, load_scene, record_session

from .test_scene import SMALL_SCENE, write_scene


def frames_of(path: Path) -> list:
    return list(open_session(path).frames())


def test_recorded_session_opens_everywhere_and_is_posed(tmp_path: Path) -> None:
    scene = load_scene(write_scene(tmp_path, SMALL_SCENE))
    rec = record_session(scene, tmp_path / "s", seed=4)
    session = open_session(rec.path)
    assert session.pose_source == "joints" and session.mount_parent == "panda_link8"
    assert session.poses.valid.all() and len(session.poses.valid) == rec.frames > 10
    truth = json.loads((rec.path / "truth.json").read_text())
    assert truth["schema"] == "occlugrasp/truth/1" and truth["seed"] == 4
    (handle,) = truth["handles"]
    assert handle["object"] == "can" and handle["radius"] == 0.03
    # Frames carry the exact world pose of the simulated camera and its exact (noise-free) depth.
    world = SimWorld(rec.scene)
    for f in session.frames(max_frames=3):
        np.testing.assert_allclose(f.T_world_camera, world.T_world_camera(f.joints), atol=1e-9)
        np.testing.assert_allclose(f.depth, world.render(f.joints, None), atol=0.5e-3 + 1e-6)
    mesh = o3d.io.read_triangle_mesh(str(rec.path / "truth_mesh.ply"))
    assert len(mesh.triangles) > 0
    lo, hi = mesh.get_min_bound(), mesh.get_max_bound()
    assert lo[2] < -0.03 and hi[2] > 0.29  # table underside and wall top, in the world frame
    with AnyReader([rec.path], default_typestore=get_typestore(Stores.ROS2_HUMBLE)) as reader:
        counts = {c.topic: c.msgcount for c in reader.connections}
    assert counts["/camera/camera/depth/image_rect_raw"] == rec.frames
    assert counts["/joint_states"] >= 100 * rec.duration_s
    assert counts["/tf_static"] == counts["/robot_description"] == 1


def test_same_seed_same_content(tmp_path: Path) -> None:
    scene = load_scene("kitchen")
    a = record_session(scene, tmp_path / "a", seed=7, motion="hold")
    b = record_session(scene, tmp_path / "b", seed=7, motion="hold")
    c = record_session(scene, tmp_path / "c", seed=8, motion="hold")
    fa, fb, fc = frames_of(a.path), frames_of(b.path), frames_of(c.path)
    assert len(fa) == len(fb) == 11
    for x, y in zip(fa, fb, strict=True):
        assert x.stamp_ns == y.stamp_ns
        np.testing.assert_array_equal(x.depth, y.depth)
        np.testing.assert_array_equal(x.T_world_camera, y.T_world_camera)
    assert (a.path / "truth.json").read_text() == (b.path / "truth.json").read_text()
    assert (a.path / "truth.json").read_text() != (c.path / "truth.json").read_text()
    assert not np.array_equal(fa[0].depth, fc[0].depth)
    # Kinect noise: consecutive frames of a still camera differ.
    assert not np.array_equal(fa[0].depth, fa[1].depth)


def test_waypoint_motion_file(tmp_path: Path) -> None:
    scene = load_scene(write_scene(tmp_path, SMALL_SCENE))
    q0 = scene.start_joints
    q1 = q0 + np.array([0.15, 0.1, 0, 0.1, 0, -0.1, 0])
    motion = tmp_path / "motion.json"
    motion.write_text(json.dumps({"waypoints": [q1.tolist(), q0.tolist()], "speed": 0.1}))
    rec = record_session(scene, tmp_path / "w", seed=0, motion=str(motion))
    session = open_session(rec.path)
    joints = np.array([f.joints for f in session.frames()])
    # The arm starts at the (perturbed) start, goes out to q1 and ends at the last waypoint.
    np.testing.assert_allclose(joints[0], rec.scene.start_joints, atol=1e-9)
    assert np.abs(joints - q1).min(axis=0).max() < 0.03
    np.testing.assert_allclose(joints[-1], q0, atol=1e-9)
    cams = np.array([f.T_world_camera[:3, 3] for f in session.frames()])
    speed = np.linalg.norm(np.diff(cams, axis=0), axis=1) * 10.0  # 10 Hz frames
    assert speed.max() <= 0.1 * 1.05


def test_cli_record_and_bad_motion(tmp_path: Path) -> None:
    scene = write_scene(tmp_path, SMALL_SCENE)
    out = tmp_path / "rec"
    result = CliRunner().invoke(
        cli,
        [
            "sim",
            "record",
            "--scene",
            str(scene),
            "--seed",
            "1",
            "--out",
            str(out),
            "--motion",
            "hold",
            "--json",
        ],
    )
    assert result.exit_code == 0, result.stderr
    assert json.loads(result.output)["frames"] == 11
    again = CliRunner().invoke(cli, ["sim", "record", "--scene", str(scene), "--out", str(out)])
    assert again.exit_code == 2 and "--force" in again.stderr
    bad = CliRunner().invoke(
        cli, ["sim", "record", "--scene", str(scene), "--out", str(tmp_path / "x"), "--motion", "zigzag"]
    )
    assert bad.exit_code == 2 and "sweep, hold" in bad.stderr and not (tmp_path / "x").exists()
    unknown = CliRunner().invoke(cli, ["sim", "record", "--scene", "garage", "--out", str(tmp_path / "y")])
    assert unknown.exit_code == 2 and "bathroom, kitchen, kitchen-pr2, pantry, shelf" in unknown.stderr


def record_error(tmp_path: Path, *args: str, scene: dict | None = None) -> tuple[str, float]:
    """The one ``Error:`` line of ``sim record`` with ``args`` (exit code 2), and the seconds it took."""
    import time

    path = write_scene(tmp_path, SMALL_SCENE if scene is None else scene, "bad_record.json")
    t0 = time.perf_counter()
    result = CliRunner().invoke(
        cli, ["sim", "record", "--scene", str(path), "--out", str(tmp_path / "o"), *args]
    )
    seconds = time.perf_counter() - t0
    assert result.exit_code == 2, result.output + result.stderr
    lines = result.stderr.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("Error: "), result.stderr
    assert not (tmp_path / "o").exists()
    return lines[0], seconds


def test_a_motion_file_of_200000_waypoints_is_refused_before_it_is_timed(tmp_path: Path) -> None:
    q0 = SMALL_SCENE["start_joints"]
    motion = tmp_path / "long.json"
    motion.write_text(json.dumps({"waypoints": [q0] * 200_000}))
    line, seconds = record_error(tmp_path, "--motion", str(motion))
    assert "200,000 waypoints" in line and "OCCLUGRASP_MAX_MOTION_WAYPOINTS" in line, line
    assert seconds < 30, seconds  # it took minutes when every waypoint was timed first


def test_an_integer_too_large_for_a_float_in_a_waypoint_is_a_one_line_error(tmp_path: Path) -> None:
    motion = tmp_path / "huge.json"
    motion.write_text('{"waypoints": [[' + ", ".join(["1" + "0" * 400] + ["0"] * 6) + "]]}")
    line, _ = record_error(tmp_path, "--motion", str(motion))
    assert "field 'waypoints' must hold finite joint angles" in line, line


def test_a_seed_beyond_the_largest_trial_seed_is_a_one_line_error(tmp_path: Path) -> None:
    line, _ = record_error(tmp_path, "--seed", "99999999999999999999999")
    assert "--seed must be at most 9,007,199,254,740,991 (2**53 - 1)" in line, line
    line, _ = record_error(tmp_path, "--seed", "1" + "0" * 1000)
    assert "a 1001-digit number" in line and len(line) < 200, line
    from occlugrasp_cli.sim import MAX_SEED, check_seed

    assert check_seed(MAX_SEED) == MAX_SEED


def test_a_999_hz_camera_is_bounded_by_the_frame_limits_before_any_frame(tmp_path: Path) -> None:
    import copy

    fast = copy.deepcopy(SMALL_SCENE)
    fast["camera"]["rate_hz"] = 999  # within the camera rate limit (1000 Hz)
    motion = tmp_path / "hold.json"
    motion.write_text(json.dumps({"waypoints": [fast["start_joints"]], "hold_s": 30}))
    line, seconds = record_error(tmp_path, "--motion", str(motion), scene=fast)
    assert "frames in one recording, over the limit of 20,000" in line and "OCCLUGRASP_MAX_FRAMES" in line, (
        line
    )
    assert seconds < 30, seconds  # refused before rendering: 30,000 frames would take minutes
    vga = copy.deepcopy(fast)
    vga["camera"].update(width=640, height=480, fx=525, fy=525, cx=319.5, cy=239.5)
    motion.write_text(json.dumps({"waypoints": [fast["start_joints"]], "hold_s": 7}))
    line, seconds = record_error(tmp_path, "--motion", str(motion), scene=vga)
    assert "recorded pixels" in line and "OCCLUGRASP_MAX_RECORD_PIXELS" in line, line
    assert seconds < 30, seconds


def test_a_motion_file_with_a_misspelt_field_is_refused_not_the_default(tmp_path: Path) -> None:
    q0 = SMALL_SCENE["start_joints"]
    motion = tmp_path / "typo.json"
    motion.write_text(json.dumps({"waypoints": [q0, q0], "sped": 0.01, "hold": 2}))
    line, _ = record_error(tmp_path, "--motion", str(motion))
    assert "unknown field(s) 'hold', 'sped'; valid: waypoints, speed, hold_s, views" in line, line


def test_a_written_motion_file_is_read_back(tmp_path: Path) -> None:
    from occlugrasp_cli.robot import builtin_robot
    from occlugrasp_cli.sim.motion import MotionPlan, load_motion, write_motion_file

    q0 = np.asarray(SMALL_SCENE["start_joints"], dtype=float)
    plan = MotionPlan(np.vstack([q0, q0]), np.array([0.0, 0.5]), 0.05, ())
    path = write_motion_file(plan, tmp_path / "m.json")
    traj = load_motion(str(path), builtin_robot("panda"), q0)
    assert traj.duration >= 0.5


def test_a_1000_hz_sweep_of_a_vga_camera_is_refused_before_it_renders(tmp_path: Path) -> None:
    import copy

    vga = copy.deepcopy(SMALL_SCENE)
    vga["camera"].update(width=640, height=480, fx=525, fy=525, cx=319.5, cy=239.5, rate_hz=1000)
    line, _ = record_error(tmp_path, scene=vga)  # the default sweep: 2 s, 2001 frames
    assert "2 s of motion at 1000 Hz of a 640×480 camera: 614,707,200 recorded pixels" in line, line
    assert "over the limit of 200,000,000" in line and "OCCLUGRASP_MAX_RECORD_PIXELS=N" in line, line
