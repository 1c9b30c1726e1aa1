"""The commands on generated sessions: info (text and JSON), status, and the installed entry point."""

from __future__ import annotations

import json
import re
import subprocess
import sys
from pathlib import Path

from click.testing import CliRunner

from occlugrasp_cli.cache import WorkFolder
from occlugrasp_cli.cli import cli


def test_info_json_on_a_generated_session(make_session) -> None:
    truth = make_session(frames=5)
    result = CliRunner().invoke(cli, ["info", str(truth.path), "--json"])
    assert result.exit_code == 0, result.stderr
    d = json.loads(result.output)
    assert d["depth"]["topic"] == "/camera/camera/depth/image_rect_raw"
    assert d["depth"]["frames"] == 5 and abs(d["depth"]["rate_hz"] - 10.0) < 1e-6
    assert (d["depth"]["width"], d["depth"]["height"], d["depth"]["encoding"]) == (80, 60, "16UC1")
    assert d["camera_info"]["topic"] == "/camera/camera/depth/camera_info"
    assert d["pose_source"] == "joints" and d["world_frame"] == "panda_link0"
    assert d["robot"]["name"] == "panda" and len(d["robot"]["joints"]) == 7
    assert d["joints"]["topic"] == "/joint_states" and abs(d["joints"]["rate_hz"] - 100.0) < 1e-6
    assert d["camera_mount"]["parent"] == "panda_link8"
    assert d["poses"]["posed"] == 5
    # The plane is 0.37–0.53 m from the camera in this motion.
    lo, hi = d["depth"]["range_m"]
    assert 0.3 < lo < hi < 0.6
    counts = {t["name"]: t["count"] for t in d["topics"]}
    assert counts["/camera/camera/depth/image_rect_raw"] == 5 and counts["/tf_static"] == 1


def test_info_text(make_session) -> None:
    truth = make_session(frames=3)
    result = CliRunner().invoke(cli, ["info", str(truth.path)])
    assert result.exit_code == 0
    assert "Topic information:" in result.output
    assert "3 of 3 frames posed" in result.output
    assert "panda_link8 → camera_depth_optical_frame" in result.output


def test_robot_option_overrides_the_description(make_session) -> None:
    truth = make_session(with_description=False)
    result = CliRunner().invoke(cli, ["info", str(truth.path), "--robot", "panda", "--json"])
    assert result.exit_code == 0, result.stderr
    assert json.loads(result.output)["robot"]["source"] == "--robot panda"


def test_status_lists_every_stage(make_session, tmp_path: Path) -> None:
    truth = make_session(frames=2)
    work = tmp_path / "work"
    result = CliRunner().invoke(cli, ["status", str(truth.path), "--workdir", str(work), "--json"])
    assert result.exit_code == 0, result.stderr
    states = {s["stage"]: s["state"] for s in json.loads(result.output)["stages"]}
    assert states == {
        "fuse": "missing",
        "frontiers": "missing",
        "plan": "missing",
        "grasp": "missing",
        "report": "missing",
    }
    # A stage written through the cache shows as up to date, then stale when its input changes.
    wf = WorkFolder(work)
    with wf.run("fuse", {"voxel_size": 0.01}, {"session": truth.path}) as run:
        run.path("a.txt").write_text("x")
    result = CliRunner().invoke(cli, ["status", str(truth.path), "--workdir", str(work)])
    assert re.search(r"fuse\s+up to date", result.output), result.output
    (truth.path / "metadata.yaml").write_text((truth.path / "metadata.yaml").read_text() + "\n")
    result = CliRunner().invoke(cli, ["status", str(truth.path), "--workdir", str(work)])
    assert "stale" in result.output and "session" in result.output


def test_installed_entry_point_exits_2_on_bad_input(tmp_path: Path) -> None:
    exe = Path(sys.executable).with_name("occlugrasp")
    proc = subprocess.run(
        [str(exe), "info", str(tmp_path / "missing")], capture_output=True, text=True, cwd=tmp_path
    )
    assert proc.returncode == 2
    assert proc.stderr.strip().startswith("Error:") and len(proc.stderr.strip().splitlines()) == 1
    assert list(tmp_path.iterdir()) == []


def test_choice_lists_are_the_library_constants() -> None:
    from occlugrasp_cli.frontiers import BOX_METHODS
    from occlugrasp_cli.planning import METHODS

    params = {
        (name, p.name): p.type
        for name, command in cli.commands.items()
        for p in getattr(command, "params", [])
    }
    assert tuple(params["plan", "method"].choices) == METHODS
    assert tuple(params["run", "method"].choices) == METHODS
    assert tuple(params["frontiers", "box_method"].choices) == BOX_METHODS
