"""The grasp stage through the CLI: no handle on a session that sees none, a planned grasp on one that
does, the cache, and an unknown --handle."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest
from click.testing import CliRunner

from occlugrasp_cli.cli import cli
from occlugrasp_cli.grasping import GRIPPERS, between_fingers
from occlugrasp_cli.robot import builtin_robot

SAMPLES = Path(__file__).resolve().parents[1] / "sample_sessions"


def run(*args: str):
    return CliRunner().invoke(cli, list(args), catch_exceptions=False)


def test_a_session_without_visible_handles_says_no_handle(tmp_path: Path) -> None:
    work = tmp_path / "work"
    r = run("grasp", str(SAMPLES / "kitchen"), "--workdir", str(work))
    assert r.exit_code == 0, r.output
    assert "no handle:" in r.output
    handles = json.loads((work / "grasp" / "handles.json").read_text())
    grasp = json.loads((work / "grasp" / "grasp.json").read_text())
    assert handles["schema"] == "occlugrasp/handles/1" and not handles["found"] and handles["reason"]
    assert grasp["schema"] == "occlugrasp/grasp/1" and not grasp["found"]
    assert grasp["status"].startswith("no handle")
    assert (work / "grasp" / "grasp.png").stat().st_size > 10_000
    again = run("grasp", str(SAMPLES / "kitchen"), "--workdir", str(work))
    assert "up to date (cached)" in again.output

    # An unknown id is bad input: one line naming the valid ids, exit 2, the cached result kept.
    before = (work / "grasp" / "manifest.json").read_text()
    bad = CliRunner().invoke(
        cli, ["grasp", str(SAMPLES / "kitchen"), "--workdir", str(work), "--handle", "h9"]
    )
    assert bad.exit_code == 2
    assert bad.output.strip().splitlines() == [
        "Error: --handle 'h9' is not a detected handle; valid ids: none: no handle was found"
    ]
    assert (work / "grasp" / "manifest.json").read_text() == before


@pytest.mark.skipif(not (SAMPLES / "pantry-reveal").exists(), reason="sample session pantry-reveal missing")
def test_grasps_a_handle_the_session_sees(tmp_path: Path) -> None:
    work = tmp_path / "work"
    r = run("grasp", str(SAMPLES / "pantry-reveal"), "--workdir", str(work), "--json")
    assert r.exit_code == 0, r.output
    doc = json.loads(r.output)
    assert doc["found"], doc["status"]
    truth = json.loads((SAMPLES / "pantry-reveal" / "truth.json").read_text())
    handles = {h["id"]: h for h in doc["handles_doc"]["handles"]}
    assert len(handles) == len(truth["handles"])
    # The planned grasp holds a true handle between the fingers.
    robot = builtin_robot("panda")
    T = robot.T_world_frame(np.array(doc["q_grasp"]), doc["tcp_frame"])
    assert any(
        between_fingers(T, h["centre"], h["axis"], h["radius"], h["length"], GRIPPERS["panda"])
        for h in truth["handles"]
    )
    traj = doc["trajectory"]
    assert np.allclose(traj["q"][0], doc["q_start"]) and np.allclose(traj["q"][-1], doc["q_grasp"])
    assert all(
        doc["checks"][k] for k in ("map_collision_free", "within_joint_limits", "handle_between_fingers")
    )

    # Naming the handle replans the grasp stage only; the fused map comes from the cache.
    fuse_manifest = (work / "fuse" / "manifest.json").read_text()
    r2 = run("grasp", str(SAMPLES / "pantry-reveal"), "--workdir", str(work), "--handle", doc["handle"])
    assert r2.exit_code == 0 and "up to date" not in r2.output, r2.output
    assert f"grasp {doc['handle']}:" in r2.output
    assert (work / "fuse" / "manifest.json").read_text() == fuse_manifest
    assert json.loads((work / "grasp" / "grasp.json").read_text())["options"]["handle"] == doc["handle"]
