"""Cache and swap recovery, special files, damaged recordings: the work folder survives, bad input is one line."""

from __future__ import annotations

import json
import os
import re
import shutil
from pathlib import Path

import pytest
import yaml
from click.testing import CliRunner
from mcap.reader import SeekingReader

from occlugrasp_cli.cache import MANIFEST, WorkFolder, default_workdir
from occlugrasp_cli.cli import cli
from occlugrasp_cli.session import open_session

from .test_cli_errors import assert_one_line_error, run

DEAD_PID = 2**22 + 12345  # above Linux's pid_max default: never a live process


def fuse(args: list[str], cwd: Path):
    result = run(["fuse", *args], cwd)
    assert result.exit_code == 0, result.output + result.stderr
    return result


# ------------------------------------------------------------------------------------------ cache


def test_a_work_folder_inside_the_session_is_a_cache_hit(make_session, tmp_path: Path) -> None:
    # cd session && occlugrasp fuse . put the work folder inside the session: the session's
    # hash then changed with every run ("input session changed" forever).
    truth = make_session()
    fuse(["."], truth.path)
    assert (truth.path / "occlugrasp-out").is_dir()
    assert "up to date (cached)" in fuse(["."], truth.path).output
    status = run(["status", "."], truth.path)
    assert re.search(r"fuse +up to date", status.output), status.output


def test_a_listed_file_outside_the_folder_is_part_of_the_session(make_session, tmp_path: Path) -> None:
    a, b = make_session(name="a"), make_session(name="b", frames=4)
    outside = tmp_path / "outside.mcap"
    shutil.move(next(a.path.glob("*.mcap")), outside)
    meta = yaml.safe_load((a.path / "metadata.yaml").read_text())
    meta["rosbag2_bagfile_information"]["relative_file_paths"] = ["../outside.mcap"]
    (a.path / "metadata.yaml").write_text(yaml.safe_dump(meta))
    fuse([str(a.path)], tmp_path)
    shutil.copy(next(b.path.glob("*.mcap")), outside)  # replace the outside file
    status = run(["status", str(a.path)], tmp_path)
    assert re.search(r"fuse +stale", status.output) and "changed" in status.output, status.output
    assert "fused at" in fuse([str(a.path)], tmp_path).output  # not "up to date"


def test_another_session_of_the_same_name_is_not_up_to_date(make_session, tmp_path: Path) -> None:
    # The work folder is named after the session's folder: b/kitchen finds a/kitchen's results.
    a, b = make_session(name="a/kitchen"), make_session(name="b/kitchen", frames=4)
    fuse([str(a.path)], tmp_path)
    work = WorkFolder(default_workdir(b.path, tmp_path))
    assert work.root == default_workdir(a.path, tmp_path)
    fused = {s.stage: s for s in work.status(b.path)}["fuse"]
    assert fused.state == "stale", fused
    assert fused.reason.startswith(f"made from another session with the same folder name, {a.path}: "), fused
    assert "--workdir" in fused.reason
    assert {s.stage: s for s in work.status(a.path)}["fuse"].up_to_date
    status = run(["status", str(b.path)], tmp_path)  # what the user sees
    assert re.search(r"fuse +stale", status.output) and "another session" in status.output, status.output
    copy = tmp_path / "c" / "kitchen"  # the same recording elsewhere is the same session
    shutil.copytree(a.path, copy)
    assert {s.stage: s for s in work.status(copy)}["fuse"].up_to_date


def _fused(tmp_path: Path, make_session) -> tuple[Path, WorkFolder]:
    truth = make_session()
    fuse([str(truth.path), "--workdir", str(tmp_path / "w")], tmp_path)
    return truth.path, WorkFolder(tmp_path / "w")


def test_a_kill_between_the_swap_renames_restores_the_previous_result(make_session, tmp_path: Path) -> None:
    session, work = _fused(tmp_path, make_session)
    before = (work.root / "fuse" / MANIFEST).read_text()
    # Killed after the old folder was moved away and before the new one was moved in; the new
    # one was still being written (no manifest yet).
    os.rename(work.root / "fuse", work.root / f".fuse.old-{DEAD_PID}-abc123")
    partial = work.root / f".fuse.tmp-{DEAD_PID}-def456"
    partial.mkdir()
    (partial / "tsdf.npz").write_bytes(b"half")
    status = run(["status", str(session), "--workdir", str(work.root)], tmp_path)
    assert re.search(r"fuse +up to date", status.output), status.output
    said = status.stderr.splitlines()  # the repair is said, not silent
    assert f"warning: fuse: restored the previous result (.fuse.old-{DEAD_PID}-abc123) " in said[0] + " ", (
        said
    )
    assert f"warning: fuse: removed stale .fuse.tmp-{DEAD_PID}-def456" in status.stderr, said
    assert (work.root / "fuse" / MANIFEST).read_text() == before
    assert sorted(p.name for p in work.root.iterdir() if p.name.startswith(".")) == []


def test_a_kill_after_the_new_result_was_complete_finishes_the_swap(make_session, tmp_path: Path) -> None:
    session, work = _fused(tmp_path, make_session)
    os.rename(work.root / "fuse", work.root / f".fuse.tmp-{DEAD_PID}-aaa111")  # complete: has a manifest
    (work.root / f".fuse.old-{DEAD_PID}-bbb222").mkdir()
    result = fuse([str(session), "--workdir", str(work.root)], tmp_path)
    assert "up to date (cached)" in result.output
    assert [p.name for p in work.root.iterdir() if p.name.startswith(".")] == []


def test_a_live_runs_temporary_folder_is_left_alone(make_session, tmp_path: Path) -> None:
    _session, work = _fused(tmp_path, make_session)
    mine = work.root / f".fuse.tmp-{os.getppid()}-ccc333"  # the parent process: alive
    mine.mkdir()
    work.recover("fuse")
    assert mine.is_dir()


# ------------------------------------------------------------------------------------------ special files


@pytest.mark.parametrize("command", ["info", "fuse", "status"])
def test_a_fifo_is_refused_before_it_is_read(tmp_path: Path, command: str) -> None:
    fifo = tmp_path / "s.mcap"
    os.mkfifo(fifo)
    assert_one_line_error(run([command, str(fifo)], tmp_path), "FIFO", "regular file")


def test_dev_zero_is_refused_before_it_is_hashed(tmp_path: Path) -> None:
    assert_one_line_error(run(["fuse", "/dev/zero"], tmp_path), "/dev/zero", "character device")


def test_a_session_file_linked_to_a_device_is_refused(make_session, tmp_path: Path) -> None:
    truth = make_session()
    mcap = next(truth.path.glob("*.mcap"))
    mcap.unlink()
    mcap.symlink_to("/dev/zero")
    assert_one_line_error(run(["info", str(truth.path)], tmp_path), "character device")


def test_a_manifest_that_is_a_fifo_or_names_dev_zero_does_not_hang(make_session, tmp_path: Path) -> None:
    session, work = _fused(tmp_path, make_session)
    manifest = work.root / "fuse" / MANIFEST
    doc = json.loads(manifest.read_text())
    doc["inputs"]["session"]["path"] = "/dev/zero"
    manifest.write_text(json.dumps(doc))
    status = run(["status", str(session), "--workdir", str(work.root)], tmp_path)
    assert status.exit_code == 0 and re.search(r"fuse +stale", status.output), status.output
    manifest.unlink()
    os.mkfifo(manifest)
    status = run(["status", str(session), "--workdir", str(work.root)], tmp_path)
    assert status.exit_code == 0 and "not a regular file" in status.output, status.output
    # and fuse replaces the broken stage
    assert "fused at" in fuse([str(session), "--workdir", str(work.root)], tmp_path).output


def test_a_deeply_nested_manifest_is_unreadable_not_fatal(make_session, tmp_path: Path) -> None:
    session, work = _fused(tmp_path, make_session)
    (work.root / "fuse" / MANIFEST).write_text("[" * 200_000 + "]" * 200_000)
    status = run(["status", str(session), "--workdir", str(work.root)], tmp_path)
    assert status.exit_code == 0 and "nested too deeply" in status.output, status.output
    assert "fused at" in fuse([str(session), "--workdir", str(work.root)], tmp_path).output


# ------------------------------------------------------------------------------------------ damaged recordings


def _chunks(mcap: Path) -> list:
    with mcap.open("rb") as f:
        summary = SeekingReader(f).get_summary()
    assert summary is not None
    return sorted(summary.chunk_indexes, key=lambda c: c.chunk_start_offset)


@pytest.mark.parametrize("where", [0.5, 0.9])
def test_a_flipped_byte_in_a_chunk_is_found_and_the_rest_read(
    make_session, tmp_path: Path, where: float
) -> None:
    # One flipped byte changed depth pixels by centimetres with exit 0: the chunk CRC catches it.
    truth = make_session(frames=8, chunk_size=8192)
    mcap = next(truth.path.glob("*.mcap"))
    chunks = _chunks(mcap)
    assert len(chunks) > 3
    c = chunks[len(chunks) // 2]
    data = bytearray(mcap.read_bytes())
    data[c.chunk_start_offset + int(c.chunk_length * where)] ^= 0x10
    mcap.write_bytes(bytes(data))
    session = open_session(truth.path)
    assert any("damaged" in w for w in session.warnings), session.warnings
    result = run(["info", str(truth.path)], tmp_path)
    assert result.exit_code == 0 and "damaged and skipped" in result.output, result.output + result.stderr
    assert 0 < len(list(session.frames())) <= 8


@pytest.mark.parametrize(
    ("change", "named"),
    [
        ({"version": "eight"}, "version"),
        ({"duration": "long", "starting_time": {"nanoseconds_since_epoch": "x"}}, "starting_time, duration"),
        ({"message_count": -3}, "message_count"),
        ({"files": "s_0.mcap"}, "files"),
        ({"topics_with_message_count": [{"topic_metadata": 5}, "x"]}, "entries of topics_with_message_count"),
        ({"files": [{"path": 3, "message_count": 7}]}, "entries of files"),
    ],
)
def test_malformed_metadata_fields_are_ignored_with_a_warning(
    make_session, tmp_path: Path, change: dict, named: str
) -> None:
    truth = make_session(frames=3)
    meta_path = truth.path / "metadata.yaml"
    meta = yaml.safe_load(meta_path.read_text())
    meta["rosbag2_bagfile_information"].update(change)
    meta_path.write_text(yaml.safe_dump(meta))
    session = open_session(truth.path)
    assert len(session.frame_stamps) == 3  # the recording is read as it is
    assert [w for w in session.warnings if w.startswith(f"metadata.yaml: malformed {named} ignored")]
    result = run(["info", str(truth.path)], tmp_path)
    assert result.exit_code == 0 and f"malformed {named} ignored" in result.output, result.output


def test_a_file_listed_twice_is_read_once(make_session, tmp_path: Path) -> None:
    truth = make_session(frames=5)
    meta_path = truth.path / "metadata.yaml"
    meta = yaml.safe_load(meta_path.read_text())
    files = meta["rosbag2_bagfile_information"]["relative_file_paths"]
    meta["rosbag2_bagfile_information"]["relative_file_paths"] = files + files
    meta_path.write_text(yaml.safe_dump(meta))
    session = open_session(truth.path)
    assert len(session.frame_stamps) == 5
    assert any("more than once" in w for w in session.warnings), session.warnings


@pytest.mark.parametrize(
    ("key", "value", "needle"),
    [
        ("relative_file_paths", 5, "relative_file_paths must be a list"),
        ("relative_file_paths", [None], "relative_file_paths must be a list"),
        ("storage_identifier", ["mcap"], "storage_identifier must be a string"),
    ],
)
def test_wrong_types_in_metadata_are_one_line(make_session, tmp_path: Path, key, value, needle) -> None:
    truth = make_session()
    meta_path = truth.path / "metadata.yaml"
    meta = yaml.safe_load(meta_path.read_text())
    meta["rosbag2_bagfile_information"][key] = value
    meta_path.write_text(yaml.safe_dump(meta))
    assert_one_line_error(run(["info", str(truth.path)], tmp_path), needle)


@pytest.mark.parametrize(
    "key", ["starting_time", "duration", "message_count", "files", "topics_with_message_count"]
)
def test_wrong_types_in_reported_metadata_fields_are_dropped(make_session, tmp_path: Path, key: str) -> None:
    truth = make_session()
    meta_path = truth.path / "metadata.yaml"
    meta = yaml.safe_load(meta_path.read_text())
    meta["rosbag2_bagfile_information"][key] = "garbage"
    meta_path.write_text(yaml.safe_dump(meta))
    result = CliRunner().invoke(cli, ["info", str(truth.path), "--json"])
    assert result.exit_code == 0, result.output + result.stderr
    assert json.loads(result.output)["poses"]["posed"] == json.loads(result.output)["depth"]["frames"]


def test_a_file_cut_to_a_tenth_says_it_is_truncated(make_session, tmp_path: Path) -> None:
    truth = make_session(frames=8, chunk_size=8192)
    mcap = next(truth.path.glob("*.mcap"))
    mcap.write_bytes(mcap.read_bytes()[: mcap.stat().st_size // 10])
    result = run(["info", str(truth.path)], tmp_path)
    assert_one_line_error(result)
    assert "truncated" in result.stderr, result.stderr


# ------------------------------------------------------------------------------------------ exit codes and messages


@pytest.mark.parametrize(
    ("args", "needles"),
    [
        (["plan", "x", "--method", "nope"], ["'--method'", "'optimize', 'sample'", "plan --help'"]),
        (["plan", "x", "--horizon", "five"], ["'--horizon'", "not a valid integer"]),
        (["nosuch"], ["No such command 'nosuch'", "valid: frontiers, fuse, grasp, info, plan, report, run"]),
        (["sim", "nosuch"], ["No such command 'nosuch'", "valid: record, scenes, serve, trials"]),
        (["fuse"], ["Missing argument 'SESSION'"]),
        (["fuse", "x", "--bogus"], ["No such option '--bogus'"]),
        (["frontiers", "x", "--box", "round"], ["'upright', 'minimal', 'pca'"]),
    ],
)
def test_click_usage_errors_are_one_line(tmp_path: Path, args, needles) -> None:
    result = run(args, tmp_path)
    assert_one_line_error(result, *needles)
    assert "Usage:" not in result.stderr


@pytest.mark.parametrize("voxel", ["100", "0.3"])
def test_a_map_too_coarse_for_a_surface_is_a_result_with_a_warning(
    make_session, tmp_path: Path, voxel
) -> None:
    # These ended in "could not write .../surface.ply" with exit 1.
    truth = make_session()
    result = fuse([str(truth.path), "--voxel-size", voxel], tmp_path)
    if voxel == "100":
        assert "warning: the map has no surface" in result.output and "--voxel-size" in result.output
    assert (tmp_path / "occlugrasp-out" / truth.path.name / "fuse" / "surface.ply").is_file()


def test_bounds_away_from_the_data_give_an_empty_map_that_says_why(make_session, tmp_path: Path) -> None:
    truth = make_session()
    result = fuse([str(truth.path), "--bounds", "10,10,10,11,11,11"], tmp_path)
    assert "warning: the map is empty" in result.output, result.output
    assert "RPly" not in result.output + result.stderr and "Open3D" not in result.output + result.stderr


def test_the_ply_files_read_back(tmp_path: Path) -> None:
    import numpy as np
    import open3d as o3d

    from occlugrasp_cli.plyio import read_cloud, read_mesh, write_cloud, write_mesh

    cloud = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(np.array([[0.1, 0.2, 0.3], [1.0, -2.0, 3.5]])))
    cloud.normals = o3d.utility.Vector3dVector(np.array([[0.0, 0, 1], [1.0, 0, 0]]))
    write_cloud(tmp_path / "c.ply", cloud)
    back = o3d.io.read_point_cloud(str(tmp_path / "c.ply"))
    np.testing.assert_array_equal(np.asarray(back.points), np.asarray(cloud.points))
    np.testing.assert_array_equal(np.asarray(back.normals), np.asarray(cloud.normals))
    mesh = o3d.geometry.TriangleMesh.create_box(1.0, 2.0, 3.0)
    write_mesh(tmp_path / "m.ply", mesh)
    m2 = o3d.io.read_triangle_mesh(str(tmp_path / "m.ply"))
    np.testing.assert_array_equal(np.asarray(m2.triangles), np.asarray(mesh.triangles))
    np.testing.assert_allclose(np.asarray(m2.vertices), np.asarray(mesh.vertices))
    write_cloud(tmp_path / "e.ply", o3d.geometry.PointCloud())
    write_mesh(tmp_path / "e2.ply", o3d.geometry.TriangleMesh())
    assert (
        len(read_cloud(tmp_path / "e.ply").points) == 0 and len(read_mesh(tmp_path / "e2.ply").vertices) == 0
    )


@pytest.mark.parametrize("out", ["plain/x", "/proc/occlugrasp-x"])
def test_sim_record_out_where_nothing_can_be_written_is_one_line(tmp_path: Path, out: str) -> None:
    (tmp_path / "plain").write_text("a file\n")
    result = run(["sim", "record", "--scene", "kitchen", "--out", out], tmp_path)
    assert_one_line_error(result, "can't write the session")


def test_a_closed_pipe_is_not_an_internal_error(make_session, tmp_path: Path) -> None:
    import subprocess
    import sys

    truth = make_session()
    env = dict(os.environ, PYTHONPATH=str(Path(__file__).resolve().parents[1]))
    # status prints several lines; head -c 1 closes the pipe after one byte.
    proc = subprocess.run(
        f"{sys.executable} -m occlugrasp_cli status {truth.path} | head -c 1 >/dev/null; echo ${{PIPESTATUS[0]}}",
        shell=True,
        executable="/bin/bash",
        capture_output=True,
        text=True,
        env=env,
        cwd=tmp_path,
        timeout=120,
    )
    assert "Internal error" not in proc.stderr and "Traceback" not in proc.stderr, proc.stderr
    assert proc.stdout.strip() in ("0", "141"), proc.stdout


def test_a_full_disk_is_one_line_and_keeps_nothing(make_session, tmp_path: Path) -> None:
    # A file-size limit makes writes fail as a full disk does (EFBIG instead of ENOSPC); before,
    # open3d printed a hundred "RPly" lines and occlugrasp an internal error.
    import subprocess
    import sys

    truth = make_session()
    script = (
        "import resource, signal, sys; signal.signal(signal.SIGXFSZ, signal.SIG_IGN); "
        "resource.setrlimit(resource.RLIMIT_FSIZE, (20000, 20000)); "
        "from occlugrasp_cli.cli import main; sys.argv = ['occlugrasp', *sys.argv[1:]]; main()"
    )
    env = dict(os.environ, PYTHONPATH=str(Path(__file__).resolve().parents[1]))
    proc = subprocess.run(
        [sys.executable, "-c", script, "fuse", str(truth.path), "--workdir", str(tmp_path / "w")],
        capture_output=True,
        text=True,
        env=env,
        timeout=300,
    )
    lines = proc.stderr.strip().splitlines()
    assert proc.returncode == 2 and len(lines) == 1, proc.stderr
    assert lines[0].startswith("Error: can't write stage fuse") and "File too large" in lines[0]
    assert not (tmp_path / "w" / "fuse").exists()
    assert [p.name for p in (tmp_path / "w").iterdir()] == []


def test_status_of_a_folder_that_is_not_a_recording_is_one_line(tmp_path: Path) -> None:
    (tmp_path / "notes").mkdir()
    result = run(["status", "notes"], tmp_path)
    assert_one_line_error(result, "holds no .mcap file")
    assert not (tmp_path / "occlugrasp-out").exists()


@pytest.mark.parametrize(
    ("damage", "said"),
    [
        (lambda w: (w / "fuse" / MANIFEST).write_text("{"), "fuse: manifest.json is unreadable"),
        (lambda w: (w / "fuse" / "tsdf.npz").write_bytes(b"x"), "fuse: artifact tsdf.npz was modified"),
        (lambda w: (w / "fuse" / "poses.npz").unlink(), "fuse: artifact poses.npz is missing"),
    ],
)
def test_a_damaged_stage_is_made_again_and_said(make_session, tmp_path: Path, damage, said: str) -> None:
    session, work = _fused(tmp_path, make_session)
    damage(work.root)
    again = fuse([str(session), "--workdir", str(work.root)], tmp_path)
    assert again.stderr.startswith(f"warning: {said}") and "running it again" in again.stderr, again.stderr
    assert {s.stage: s for s in work.status(session)}["fuse"].up_to_date
    changed = fuse([str(session), "--workdir", str(work.root), "--voxel-size", "0.01"], tmp_path)
    assert "warning" not in changed.stderr  # other parameters: a plain rerun
