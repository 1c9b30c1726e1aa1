"""The plan stage through the cache and the CLI: both methods, nothing to explore, bad input."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest
from click.testing import CliRunner

from occlugrasp_cli.cli import cli
from occlugrasp_cli.sim import load_scene, record_session

from .sim.test_scene import SMALL_SCENE, write_scene


@pytest.fixture(scope="module")
def small_session(tmp_path_factory) -> Path:
    tmp = tmp_path_factory.mktemp("plan")
    return record_session(load_scene(write_scene(tmp, SMALL_SCENE)), tmp / "s", seed=0).path


@pytest.mark.parametrize("method", ["optimize", "sample"])
def test_plan_writes_both_methods_and_caches(small_session: Path, tmp_path: Path, method: str) -> None:
    work = tmp_path / "w"
    args = [
        "plan",
        str(small_session),
        "--workdir",
        str(work),
        "--voxel-size",
        "0.01",
        "--method",
        method,
        "--samples",
        "50",
        "--json",
    ]
    first = CliRunner().invoke(cli, args)
    assert first.exit_code == 0, first.stderr
    doc = json.loads(first.output)
    assert doc["schema"] == "occlugrasp/plan/1" and doc["method"] == method and not doc["cached"]
    assert doc["found"] and len(doc["controls"]) == 5 and len(doc["joints"]) == 6
    assert np.asarray(doc["camera_poses"]).shape == (6, 4, 4)
    assert doc["cost"] <= doc["initial_cost"] + 1e-9
    # The plan starts at the joints of the fused frame the frontiers were cast from.
    with np.load(work / "fuse" / "poses.npz") as z:
        np.testing.assert_allclose(doc["start_joints"], z["joints"][-1], atol=1e-12)
    assert (work / "plan" / method / f"{method}.png").stat().st_size > 0
    assert json.loads(CliRunner().invoke(cli, args).output)["cached"]
    status = json.loads(
        CliRunner().invoke(cli, ["status", str(small_session), "--workdir", str(work), "--json"]).output
    )
    states = {s["stage"]: s["state"] for s in status["stages"]}
    assert states[f"plan/{method}"] == "up to date" and states["fuse"] == "up to date"


def test_nothing_to_explore_is_not_an_error(make_session, tmp_path: Path) -> None:
    truth = make_session(frames=3)  # a table plane and nothing on it
    result = CliRunner().invoke(
        cli, ["plan", str(truth.path), "--workdir", str(tmp_path / "w"), "--voxel-size", "0.01"]
    )
    assert result.exit_code == 0, result.stderr
    assert "nothing to explore" in result.output


@pytest.mark.parametrize(
    ("extra", "needle"),
    [
        (["--samples", "0", "--method", "sample"], "samples"),
        (["--horizon", "0"], "horizon"),
        (["--regions", "0"], "regions"),
    ],
)
def test_bad_plan_options(small_session: Path, tmp_path: Path, extra: list[str], needle: str) -> None:
    work = tmp_path / "w"
    result = CliRunner().invoke(cli, ["plan", str(small_session), "--workdir", str(work), *extra])
    assert result.exit_code == 2, result.output + result.stderr
    assert len(result.stderr.strip().splitlines()) == 1 and needle in result.stderr
    assert not work.exists()
