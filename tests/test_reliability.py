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

from occlugrasp_cli.cache import MANIFEST, WorkFolder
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
