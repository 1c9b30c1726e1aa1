"""Tests of the work folder: manifests, up-to-date checks, atomic stage swaps and writes."""

from __future__ import annotations

import hashlib
import json
import os
from pathlib import Path
from typing import Any

import numpy as np
import pytest

from occlugrasp_cli import __version__, cache
from occlugrasp_cli.cache import (
    MANIFEST,
    MANIFEST_SCHEMA,
    STAGES,
    StageRun,
    WorkFolder,
    default_workdir,
    file_sha256,
    path_sha256,
    write_atomic,
    write_json_atomic,
)
from occlugrasp_cli.errors import CacheError

PARAMS: dict[str, Any] = {"voxel_size": 0.004, "truncation": 0.02, "robot": "panda"}


@pytest.fixture
def session(tmp_path: Path) -> Path:
    """A stand-in input file."""
    path = tmp_path / "in" / "session_0.mcap"
    path.parent.mkdir()
    path.write_bytes(b"depth frames " * 100)
    return path


@pytest.fixture
def work(tmp_path: Path) -> WorkFolder:
    """A work folder that doesn't exist yet."""
    return WorkFolder(tmp_path / "out" / "session_0")


class Fuse:
    """A fake stage body that counts its executions and writes two artifacts."""

    def __init__(self) -> None:
        self.calls = 0

    def __call__(
        self,
        work: WorkFolder,
        params: dict[str, Any],
        inputs: dict[str, Path],
        *,
        force: bool = False,
        payload: bytes = b"tsdf-v1",
    ) -> StageRun:
        with work.run("fuse", params, inputs, force=force) as run:
            if not run.cached:
                self.calls += 1
                write_atomic(run.path("tsdf.npz"), payload)
                write_json_atomic(run.path("summary.json"), {"frames": 3})
                run.summary = {"frames": 3}
        return run


def sha(data: bytes) -> str:
    """sha256 of bytes, computed independently of the module under test."""
    return hashlib.sha256(data).hexdigest()


def hidden_entries(folder: Path) -> list[str]:
    """Names in ``folder`` starting with a dot (temporary and old stage folders)."""
    return sorted(p.name for p in folder.iterdir() if p.name.startswith("."))


# ------------------------------------------------------------------------------------------ first run


def test_first_run_writes_outputs_and_manifest(work: WorkFolder, session: Path) -> None:
    fuse = Fuse()
    assert not work.root.exists()
    run = fuse(work, PARAMS, {"session": session})

    assert fuse.calls == 1
    assert not run.cached
    stage_dir = work.root / "fuse"
    assert run.dir == stage_dir == work.stage_dir("fuse")
    assert (stage_dir / "tsdf.npz").read_bytes() == b"tsdf-v1"

    manifest = json.loads((stage_dir / MANIFEST).read_text())
    assert manifest == work.manifest("fuse")
    assert manifest["schema"] == MANIFEST_SCHEMA == "occlugrasp/manifest/1"
    assert manifest["stage"] == "fuse"
    assert manifest["occlugrasp_version"] == __version__
    assert manifest["params"] == PARAMS
    assert manifest["inputs"] == {
        "session": {"path": str(session.absolute()), "sha256": sha(session.read_bytes())}
    }
    assert manifest["outputs"] == {
        "summary.json": sha((stage_dir / "summary.json").read_bytes()),
        "tsdf.npz": sha(b"tsdf-v1"),
    }
    assert manifest["summary"] == {"frames": 3}
    assert isinstance(manifest["seconds"], float) and manifest["seconds"] >= 0
    assert "T" in manifest["started_at"]  # ISO 8601
    assert hidden_entries(work.root) == []

    status = work.check("fuse", PARAMS, {"session": session})
    assert status.state == "up to date" and status.up_to_date and status.reason == ""


def test_manifest_records_nested_outputs(work: WorkFolder, session: Path) -> None:
    with work.run("plan", {}, {"session": session}) as run:
        run.path("figs").mkdir()
        run.path("figs/a.png").write_bytes(b"png")
    manifest = work.manifest("plan")
    assert manifest is not None
    assert manifest["outputs"] == {"figs/a.png": sha(b"png")}
    assert work.check("plan").up_to_date


# ------------------------------------------------------------------------------------------ caching


def test_second_run_is_cached_and_body_skipped(work: WorkFolder, session: Path) -> None:
    fuse = Fuse()
    fuse(work, PARAMS, {"session": session})
    before = (work.root / "fuse" / MANIFEST).read_bytes()

    run = fuse(work, dict(PARAMS), {"session": session}, payload=b"would differ")
    assert run.cached
    assert fuse.calls == 1
    assert run.dir == work.root / "fuse"
    assert run.summary == {"frames": 3}
    assert (work.root / "fuse" / "tsdf.npz").read_bytes() == b"tsdf-v1"
    assert (work.root / "fuse" / MANIFEST).read_bytes() == before
    assert hidden_entries(work.root) == []


def test_tuples_normalize_so_round_trip_is_cached(work: WorkFolder, session: Path) -> None:
    fuse = Fuse()
    params = {"bounds": (0.0, 1.0), "grid": {"shape": (4, 4)}, "n": np.int64(5), "s": np.float64(0.5)}
    fuse(work, params, {"session": session})
    manifest = work.manifest("fuse")
    assert manifest is not None
    assert manifest["params"] == {"bounds": [0.0, 1.0], "grid": {"shape": [4, 4]}, "n": 5, "s": 0.5}
    fuse(work, params, {"session": session})
    assert fuse.calls == 1


def test_force_reruns(work: WorkFolder, session: Path) -> None:
    fuse = Fuse()
    fuse(work, PARAMS, {"session": session})
    run = fuse(work, PARAMS, {"session": session}, force=True, payload=b"tsdf-v2")
    assert not run.cached
    assert fuse.calls == 2
    assert (work.root / "fuse" / "tsdf.npz").read_bytes() == b"tsdf-v2"
    manifest = work.manifest("fuse")
    assert manifest is not None and manifest["outputs"]["tsdf.npz"] == sha(b"tsdf-v2")
    assert work.check("fuse", PARAMS, {"session": session}).up_to_date


# ------------------------------------------------------------------------------------------ staleness


def test_changed_param_is_stale_and_named(work: WorkFolder, session: Path) -> None:
    fuse = Fuse()
    fuse(work, PARAMS, {"session": session})
    changed = {**PARAMS, "voxel_size": 0.005}

    status = work.check("fuse", changed, {"session": session})
    assert status.state == "stale"
    assert status.reason == "parameter voxel_size changed (0.004 → 0.005)"
    assert status.manifest is not None and status.manifest["params"] == PARAMS

    run = fuse(work, changed, {"session": session})
    assert not run.cached and fuse.calls == 2
    manifest = work.manifest("fuse")
    assert manifest is not None and manifest["params"]["voxel_size"] == 0.005
    assert work.check("fuse", changed, {"session": session}).up_to_date


def test_added_and_removed_params_are_named(work: WorkFolder, session: Path) -> None:
    Fuse()(work, PARAMS, {"session": session})
    added = work.check("fuse", {**PARAMS, "seed": 3}, {"session": session})
    assert added.state == "stale" and added.reason == "parameter seed added (= 3)"

    fewer = {k: v for k, v in PARAMS.items() if k != "robot"}
    removed = work.check("fuse", fewer, {"session": session})
    assert removed.state == "stale" and removed.reason == 'parameter robot removed (was "panda")'


def test_nested_param_change_uses_dotted_name(work: WorkFolder, session: Path) -> None:
    Fuse()(work, {"sqp": {"iters": 10, "tol": 1e-3}}, {"session": session})
    status = work.check("fuse", {"sqp": {"iters": 20, "tol": 1e-3}})
    assert status.reason == "parameter sqp.iters changed (10 → 20)"


def test_bool_and_number_params_are_not_equal(work: WorkFolder, session: Path) -> None:
    Fuse()(work, {"flag": 1}, {"session": session})
    assert work.check("fuse", {"flag": 1.0}).up_to_date  # same number
    status = work.check("fuse", {"flag": True})
    assert status.state == "stale" and "flag" in status.reason


def test_changed_input_is_stale_and_named(work: WorkFolder, session: Path) -> None:
    fuse = Fuse()
    fuse(work, PARAMS, {"session": session})
    session.write_bytes(b"other frames")

    status = work.check("fuse", PARAMS, {"session": session})
    assert status.state == "stale"
    assert status.reason == f"input session ({session.absolute()}) changed"
    # status() re-hashes recorded inputs without being told them
    assert work.status()[0].reason == status.reason

    run = fuse(work, PARAMS, {"session": session})
    assert not run.cached and fuse.calls == 2
    manifest = work.manifest("fuse")
    assert manifest is not None
    assert manifest["inputs"]["session"]["sha256"] == sha(b"other frames")


def test_missing_recorded_input_is_stale(work: WorkFolder, session: Path) -> None:
    Fuse()(work, PARAMS, {"session": session})
    session.unlink()
    status = work.check("fuse")
    assert status.state == "stale" and "session" in status.reason and "missing" in status.reason


def test_changed_input_names_are_stale(work: WorkFolder, session: Path, tmp_path: Path) -> None:
    Fuse()(work, PARAMS, {"session": session})
    other = tmp_path / "robot.urdf"
    other.write_text("<robot/>")
    added = work.check("fuse", PARAMS, {"session": session, "urdf": other})
    assert added.state == "stale" and added.reason == "input urdf added"
    dropped = work.check("fuse", PARAMS, {})
    assert dropped.state == "stale" and dropped.reason == "input session no longer used"


def test_directory_input_is_hashed_as_a_tree(work: WorkFolder, tmp_path: Path) -> None:
    bag = tmp_path / "bag"
    bag.mkdir()
    (bag / "metadata.yaml").write_text("rosbag2_bagfile_information: {}\n")
    (bag / "bag_0.mcap").write_bytes(b"a" * 10)
    fuse = Fuse()
    fuse(work, PARAMS, {"session": bag})
    fuse(work, PARAMS, {"session": bag})
    assert fuse.calls == 1
    (bag / "bag_0.mcap").write_bytes(b"b" * 10)
    assert work.check("fuse", PARAMS, {"session": bag}).reason == f"input session ({bag}) changed"
    fuse(work, PARAMS, {"session": bag})
    assert fuse.calls == 2
    (bag / "bag_1.mcap").write_bytes(b"")
    assert work.check("fuse").state == "stale"


def test_tampered_artifact_is_named_and_recomputed(work: WorkFolder, session: Path) -> None:
    fuse = Fuse()
    fuse(work, PARAMS, {"session": session})
    artifact = work.root / "fuse" / "tsdf.npz"
    data = bytearray(artifact.read_bytes())
    data[0] ^= 0x01
    artifact.write_bytes(bytes(data))

    status = work.check("fuse", PARAMS, {"session": session})
    assert status.state == "stale" and status.reason == "artifact tsdf.npz was modified"

    run = fuse(work, PARAMS, {"session": session})
    assert not run.cached and fuse.calls == 2
    assert artifact.read_bytes() == b"tsdf-v1"
    assert work.check("fuse", PARAMS, {"session": session}).up_to_date


def test_deleted_artifact_is_named(work: WorkFolder, session: Path) -> None:
    Fuse()(work, PARAMS, {"session": session})
    (work.root / "fuse" / "summary.json").unlink()
    status = work.check("fuse")
    assert status.state == "stale" and status.reason == "artifact summary.json is missing"


def test_version_mismatch_is_stale(work: WorkFolder, session: Path) -> None:
    fuse = Fuse()
    fuse(work, PARAMS, {"session": session})
    path = work.root / "fuse" / MANIFEST
    manifest = json.loads(path.read_text())
    manifest["occlugrasp_version"] = "0.0.9"
    path.write_text(json.dumps(manifest))

    status = work.check("fuse", PARAMS, {"session": session})
    assert status.state == "stale" and status.reason == "made by occlugrasp 0.0.9"
    fuse(work, PARAMS, {"session": session})
    assert fuse.calls == 2


def test_running_version_differs_from_manifest(
    work: WorkFolder, session: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    Fuse()(work, PARAMS, {"session": session})
    monkeypatch.setattr(cache, "__version__", "9.9.9")
    status = work.check("fuse")
    assert status.state == "stale" and status.reason == f"made by occlugrasp {__version__}"


def test_unreadable_manifest_counts_as_missing(work: WorkFolder, session: Path) -> None:
    Fuse()(work, PARAMS, {"session": session})
    (work.root / "fuse" / MANIFEST).write_text("{not json")
    assert work.manifest("fuse") is None
    status = work.check("fuse")
    assert status.state == "missing" and "unreadable" in status.reason and status.manifest is None


def test_malformed_manifest_is_stale(work: WorkFolder, session: Path) -> None:
    Fuse()(work, PARAMS, {"session": session})
    path = work.root / "fuse" / MANIFEST
    manifest = json.loads(path.read_text())
    manifest["outputs"] = {"../escape": "0" * 64}
    path.write_text(json.dumps(manifest))
    status = work.check("fuse")
    assert status.state == "stale" and "malformed" in status.reason


# ------------------------------------------------------------------------------------------ failures


@pytest.mark.parametrize("exc", [RuntimeError("boom"), KeyboardInterrupt()])
def test_exception_in_body_keeps_previous_stage(work: WorkFolder, session: Path, exc: BaseException) -> None:
    Fuse()(work, PARAMS, {"session": session})
    stage_dir = work.root / "fuse"
    before = {p.name: p.read_bytes() for p in stage_dir.iterdir()}

    with pytest.raises(type(exc)), work.run("fuse", PARAMS, {"session": session}, force=True) as run:
        assert not run.cached and run.dir != stage_dir
        assert run.dir.parent == work.root and run.dir.name.startswith(".fuse.tmp-")
        run.path("tsdf.npz").write_bytes(b"half")
        raise exc

    assert {p.name: p.read_bytes() for p in stage_dir.iterdir()} == before
    assert hidden_entries(work.root) == []
    assert work.check("fuse", PARAMS, {"session": session}).up_to_date


def test_exception_on_first_run_leaves_nothing(work: WorkFolder, session: Path) -> None:
    with pytest.raises(KeyboardInterrupt), work.run("fuse", PARAMS, {"session": session}) as run:
        run.path("tsdf.npz").write_bytes(b"half")
        raise KeyboardInterrupt
    assert not (work.root / "fuse").exists()
    assert hidden_entries(work.root) == []
    assert work.check("fuse").state == "missing"


def test_old_stage_stays_valid_until_the_body_finishes(work: WorkFolder, session: Path) -> None:
    Fuse()(work, PARAMS, {"session": session})
    with work.run("fuse", PARAMS, {"session": session}, force=True) as run:
        run.path("tsdf.npz").write_bytes(b"new")
        assert (work.root / "fuse" / "tsdf.npz").read_bytes() == b"tsdf-v1"
        assert work.check("fuse", PARAMS, {"session": session}).up_to_date
    assert (work.root / "fuse" / "tsdf.npz").read_bytes() == b"new"
    assert not (work.root / "fuse" / "summary.json").exists()  # nothing left of the old folder


def test_failed_swap_restores_old_stage(
    work: WorkFolder, session: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    Fuse()(work, PARAMS, {"session": session})
    real_rename = os.rename

    def rename(src: Any, dst: Any) -> None:
        if Path(src).name.startswith(".fuse.tmp-"):
            raise OSError(28, "No space left on device")
        real_rename(src, dst)

    monkeypatch.setattr(cache.os, "rename", rename)
    with pytest.raises(CacheError, match="fuse"), work.run("fuse", PARAMS, {}, force=True) as run:
        run.path("x").write_bytes(b"x")
    monkeypatch.undo()
    assert (work.root / "fuse" / "tsdf.npz").read_bytes() == b"tsdf-v1"
    assert hidden_entries(work.root) == []
    assert work.check("fuse", PARAMS, {"session": session}).up_to_date


def test_unserializable_param_raises_naming_it(work: WorkFolder, session: Path) -> None:
    with (
        pytest.raises(CacheError, match="parameter robot"),
        work.run("fuse", {"robot": object()}, {"session": session}),
    ):
        pytest.fail("body must not run")
    with pytest.raises(CacheError, match=r"parameter grid\.origin\[1\]"):
        work.check("fuse", {"grid": {"origin": [0.0, Path("x")]}})
    with pytest.raises(CacheError, match="parameter tol"):
        work.check("fuse", {"tol": float("nan")})
    assert not work.root.exists()


def test_unserializable_summary_raises_and_cleans_up(work: WorkFolder, session: Path) -> None:
    with pytest.raises(CacheError, match="summary"), work.run("fuse", {}, {"session": session}) as run:
        run.summary = {"when": object()}
    assert not (work.root / "fuse").exists()
    assert hidden_entries(work.root) == []


def test_body_may_not_write_manifest(work: WorkFolder, session: Path) -> None:
    with pytest.raises(CacheError, match=MANIFEST), work.run("fuse", {}, {"session": session}) as run:
        run.path(MANIFEST).write_text("{}")
    assert not (work.root / "fuse").exists()
    assert hidden_entries(work.root) == []


def test_missing_input_raises(work: WorkFolder, tmp_path: Path) -> None:
    with (
        pytest.raises(CacheError, match="input session"),
        work.run("fuse", {}, {"session": tmp_path / "nope.mcap"}),
    ):
        pytest.fail("body must not run")


def test_root_that_is_a_file_raises_naming_it(tmp_path: Path, session: Path) -> None:
    root = tmp_path / "occupied"
    root.write_text("a file")
    work = WorkFolder(root)
    assert work.check("fuse").state == "missing"
    with pytest.raises(CacheError, match=str(root)), work.run("fuse", {}, {"session": session}):
        pytest.fail("body must not run")


def test_invalid_stage_name_raises(work: WorkFolder) -> None:
    with pytest.raises(CacheError, match="stage"):
        work.stage_dir("../fuse")


# ------------------------------------------------------------------------------------------ status


def test_status_lists_every_stage_in_order(work: WorkFolder, session: Path) -> None:
    assert STAGES == ("fuse", "frontiers", "plan", "grasp", "report")
    empty = work.status()
    assert [s.stage for s in empty] == list(STAGES)
    assert all(s.state == "missing" and s.reason == "never run" and s.manifest is None for s in empty)
    assert not work.root.exists()

    Fuse()(work, PARAMS, {"session": session})
    tsdf = work.stage_dir("fuse") / "tsdf.npz"
    with work.run("frontiers", {"m": 2}, {"tsdf": tsdf}) as run:
        run.path("regions.json").write_text("{}")

    states = [(s.stage, s.state) for s in work.status()]
    assert states == [
        ("fuse", "up to date"),
        ("frontiers", "up to date"),
        ("plan", "missing"),
        ("grasp", "missing"),
        ("report", "missing"),
    ]

    # a rerun upstream makes the downstream stage stale through its recorded input
    Fuse()(work, PARAMS, {"session": session}, force=True, payload=b"tsdf-v2")
    after = work.status()
    assert after[0].up_to_date
    assert after[1].state == "stale" and after[1].reason == f"input tsdf ({tsdf}) changed"


# ------------------------------------------------------------------------------------------ helpers


def test_default_workdir(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    folder = tmp_path / "bathroom_1"
    folder.mkdir()
    assert default_workdir(folder, cwd=tmp_path / "c") == tmp_path / "c" / "occlugrasp-out" / "bathroom_1"
    assert default_workdir(Path("x/session_0.mcap"), cwd=tmp_path) == (
        tmp_path / "occlugrasp-out" / "session_0"
    )
    monkeypatch.chdir(folder)
    assert default_workdir(Path(".")) == folder / "occlugrasp-out" / "bathroom_1"


def test_file_sha256_streams_large_files(tmp_path: Path) -> None:
    data = os.urandom(3 * (1 << 20) + 17)
    path = tmp_path / "big.bin"
    path.write_bytes(data)
    assert file_sha256(path) == sha(data)
    assert path_sha256(path) == sha(data)
    empty = tmp_path / "empty"
    empty.write_bytes(b"")
    assert file_sha256(empty) == sha(b"")


def test_path_sha256_tree_sees_renames(tmp_path: Path) -> None:
    tree = tmp_path / "t"
    (tree / "sub").mkdir(parents=True)
    (tree / "sub" / "a").write_bytes(b"1")
    first = path_sha256(tree)
    assert first == path_sha256(tree)
    (tree / "sub" / "a").rename(tree / "sub" / "b")
    assert path_sha256(tree) != first


def test_write_atomic_replaces_and_leaves_no_temp(tmp_path: Path) -> None:
    path = tmp_path / "a.txt"
    write_atomic(path, "héllo")
    assert path.read_bytes() == "héllo".encode()
    write_atomic(path, b"\x00\x01")
    assert path.read_bytes() == b"\x00\x01"
    assert sorted(p.name for p in tmp_path.iterdir()) == ["a.txt"]


def test_write_atomic_failure_keeps_old_file(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    path = tmp_path / "a.txt"
    path.write_text("old")

    def fail(src: Any, dst: Any) -> None:
        raise OSError(5, "Input/output error")

    monkeypatch.setattr(cache.os, "replace", fail)
    with pytest.raises(CacheError, match=str(path)):
        write_atomic(path, "new")
    assert path.read_text() == "old"
    assert sorted(p.name for p in tmp_path.iterdir()) == ["a.txt"]


def test_write_atomic_into_missing_folder_raises(tmp_path: Path) -> None:
    with pytest.raises(CacheError, match="nowhere"):
        write_atomic(tmp_path / "nowhere" / "a", b"x")


def test_write_json_atomic_format(tmp_path: Path) -> None:
    path = tmp_path / "r.json"
    write_json_atomic(path, {"z": 1, "a": np.array([1.5, 2.0]), "n": np.int32(4), "s": "é"})
    text = path.read_text(encoding="utf-8")
    assert text.endswith("}\n")
    assert text.splitlines()[1] == '  "z": 1,'  # indent 2, insertion order
    assert json.loads(text) == {"z": 1, "a": [1.5, 2.0], "n": 4, "s": "é"}
    with pytest.raises(CacheError, match=str(path)):
        write_json_atomic(path, {"bad": float("inf")})
    assert json.loads(path.read_text())["z"] == 1
    assert sorted(p.name for p in tmp_path.iterdir()) == ["r.json"]
