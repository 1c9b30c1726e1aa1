"""The command line where its reader or its input is odd: a closed pipe, an empty path, asking for
more regions than there are."""

from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

import pytest
from click.testing import CliRunner

from occlugrasp_cli.cli import cli
from occlugrasp_cli.sim import load_scene, record_session

from .sim.test_scene import SMALL_SCENE, write_scene

ROOT = Path(__file__).resolve().parents[1]


def _into_a_closed_pipe(args: list[str], cwd: Path) -> subprocess.CompletedProcess[str]:
    """Run ``occlugrasp ARGS`` with stdout a pipe whose reader is already gone: every write fails."""
    read, write = os.pipe()
    os.close(read)
    try:
        return subprocess.run(
            [sys.executable, "-m", "occlugrasp_cli", *args],
            stdout=write,
            stderr=subprocess.PIPE,
            text=True,
            env=dict(os.environ, PYTHONPATH=str(ROOT)),
            cwd=cwd,
            timeout=120,
        )
    finally:
        os.close(write)


@pytest.mark.parametrize(
    "args", [["--help"], ["--version"], ["info", "--help"], ["sim", "record", "--help"], ["sim", "scenes"]]
)
def test_output_into_a_closed_pipe_exits_0_without_a_word(args: list[str], tmp_path: Path) -> None:
    proc = _into_a_closed_pipe(args, tmp_path)
    assert proc.returncode == 0 and proc.stderr == "", (proc.returncode, proc.stderr)


@pytest.mark.parametrize(
    "args",
    [
        ["run", "--robot", "sim:kitchen", "--dry-run", "--out", ""],
        ["sim", "record", "--scene", "kitchen", "--out", ""],
        ["report", "", "--json"],
        ["status", "x", "--workdir", ""],
    ],
)
def test_an_empty_path_is_a_usage_error(args: list[str], tmp_path: Path, monkeypatch) -> None:
    monkeypatch.chdir(tmp_path)
    result = CliRunner().invoke(cli, args)
    lines = result.stderr.strip().splitlines()
    assert result.exit_code == 2 and len(lines) == 1, result.stderr
    assert lines[0].startswith("Error: Invalid value for") and "an empty path is not a path" in lines[0]
    assert list(tmp_path.iterdir()) == []  # nothing written into the current folder


def test_more_regions_than_found_is_a_warning(tmp_path: Path) -> None:
    session = record_session(load_scene(write_scene(tmp_path, SMALL_SCENE)), tmp_path / "s", seed=0).path
    args = ["plan", str(session), "--workdir", str(tmp_path / "w"), "--voxel-size", "0.01"]
    args += ["--method", "sample", "--samples", "10", "--regions", "3", "--json"]
    result = CliRunner().invoke(cli, args)
    assert result.exit_code == 0, result.stderr
    assert result.stderr.strip().splitlines() == [
        "warning: --regions 3: only 1 occluded region(s) found; planning for 1"
    ]


def test_frontiers_says_when_fewer_regions_than_asked_for_are_found(tmp_path: Path) -> None:
    session = record_session(load_scene(write_scene(tmp_path, SMALL_SCENE)), tmp_path / "s", seed=0).path
    base = ["frontiers", str(session), "--workdir", str(tmp_path / "w"), "--voxel-size", "0.01"]
    result = CliRunner().invoke(cli, [*base, "--regions", "1" + "0" * 21])
    assert result.exit_code == 0, result.stderr
    assert result.stderr.strip().splitlines() == [
        "warning: --regions 1000000000000000000000: only 1 occluded region(s) found"
    ]
    quiet = CliRunner().invoke(cli, base)  # the default asks for no number: nothing to say
    assert quiet.exit_code == 0 and quiet.stderr == "", quiet.stderr


@pytest.mark.parametrize("samples", ["0", "-9"])
def test_a_bad_samples_count_is_refused_whatever_the_method(samples: str, tmp_path: Path) -> None:
    result = CliRunner().invoke(cli, ["plan", str(tmp_path / "nowhere"), "--samples", samples])
    lines = result.stderr.strip().splitlines()
    assert result.exit_code == 2 and lines == [f"Error: --samples must be an integer >= 1, got {samples}"]
