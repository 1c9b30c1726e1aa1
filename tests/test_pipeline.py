"""The fuse stage through the cache and the CLI: artifacts, cache hits, misses, bad input, Ctrl-C."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest
from click.testing import CliRunner

from occlugrasp_cli.cli import cli
from occlugrasp_cli.mapping import FuseOptions, TsdfMap
from occlugrasp_cli.pipeline import run_fuse


def test_fuse_writes_artifacts_and_caches(make_session, tmp_path: Path) -> None:
    truth = make_session(frames=4)
    work = tmp_path / "work"
    first = run_fuse(truth.path, options=FuseOptions(voxel_size=0.01), workdir=work)
    assert not first.cached
    for name in (
        "tsdf.npz",
        "surface.ply",
        "mesh.ply",
        "poses.npz",
        "summary.json",
        "fuse.png",
        "manifest.json",
    ):
        assert (work / "fuse" / name).stat().st_size > 0, name
    summary = json.loads((work / "fuse" / "summary.json").read_text())
    assert summary["schema"] == "occlugrasp/fuse/1" and summary["frames"]["used"] == 4
    m = TsdfMap.load(work / "fuse" / "tsdf.npz")
    assert m.voxel_size == 0.01 and m.frames == 4
    with np.load(work / "fuse" / "poses.npz") as z:
        np.testing.assert_allclose(z["T_world_camera"], truth.T_world_camera, atol=1e-9)
        assert z["stamps_ns"].tolist() == truth.stamps_ns.tolist()
    again = run_fuse(truth.path, options=FuseOptions(voxel_size=0.01), workdir=work)
    assert again.cached and again.summary == first.summary
    changed = run_fuse(truth.path, options=FuseOptions(voxel_size=0.02), workdir=work)
    assert not changed.cached and changed.summary["voxel_size"]["value"] == 0.02


def test_cli_fuse_says_cache_hit(make_session, tmp_path: Path) -> None:
    truth = make_session(frames=3)
    args = ["fuse", str(truth.path), "--workdir", str(tmp_path / "w"), "--voxel-size", "0.01"]
    first = CliRunner().invoke(cli, args)
    assert first.exit_code == 0, first.stderr
    assert "fused at" in first.output
    second = CliRunner().invoke(cli, args)
    assert "up to date (cached)" in second.output
    data = json.loads(CliRunner().invoke(cli, [*args, "--json"]).output)
    assert data["cached"] is True and data["frames"]["used"] == 3


@pytest.mark.parametrize(
    ("extra", "needle"),
    [
        (["--bounds", "0,0,0,1,-1,1"], "inverted along y"),
        (["--bounds", "1,2,3"], "6 numbers"),
        (["--voxel-size", "0"], "voxel size"),
        (["--voxel-size", "-0.1"], "voxel size"),
        (["--bounds", "-2,-2,-2,2,2,2", "--voxel-size", "0.002"], "would need"),
        (["--max-frames", "0"], "max frames"),
    ],
)
def test_bad_fuse_options_write_nothing(make_session, tmp_path: Path, extra: list[str], needle: str) -> None:
    truth = make_session(frames=2)
    work = tmp_path / "w"
    result = CliRunner().invoke(cli, ["fuse", str(truth.path), "--workdir", str(work), *extra])
    assert result.exit_code == 2, result.output + result.stderr
    lines = result.stderr.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("Error:") and needle in lines[0]
    assert not work.exists()


def test_interrupt_leaves_no_complete_looking_artifact(make_session, tmp_path: Path) -> None:
    truth = make_session(frames=4)
    work = tmp_path / "w"

    def interrupt(done: int, total: int) -> None:
        if done == 2:
            raise KeyboardInterrupt

    with pytest.raises(KeyboardInterrupt):
        run_fuse(truth.path, options=FuseOptions(voxel_size=0.01), workdir=work, progress=interrupt)
    assert not (work / "fuse").exists()
    leftovers = list(work.iterdir()) if work.exists() else []
    assert leftovers == []  # no temporary stage folder either
    status = CliRunner().invoke(cli, ["status", str(truth.path), "--workdir", str(work), "--json"])
    assert json.loads(status.output)["stages"][0]["state"] == "missing"
