"""Small data for the report tests, made once: a sample session's work folder with some stages, a
tiny closed-loop run, and a hand-made trial set."""

from __future__ import annotations

import os
from pathlib import Path

import pytest

from occlugrasp_cli.live import SimLink, run
from occlugrasp_cli.mapping import FuseOptions
from occlugrasp_cli.pipeline import PlanStageOptions, run_frontiers, run_plan

from ..live.test_run import options, tiny_pantry
from . import browser

SAMPLE = Path(__file__).resolve().parents[2] / "sample_sessions" / "kitchen"


@pytest.fixture(scope="session")
def session_work(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """The kitchen sample session's work folder with fuse (1 cm voxels), frontiers and a sampled plan;
    no grasp stage."""
    work = tmp_path_factory.mktemp("session") / "work"
    fuse = FuseOptions(voxel_size=0.01)
    run_frontiers(SAMPLE, fuse_options=fuse, workdir=work)
    run_plan(SAMPLE, PlanStageOptions(method="sample", samples=20), fuse_options=fuse, workdir=work)
    return work


@pytest.fixture(scope="session")
def run_folder(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """A tiny pantry run that explores once, sees the thermos and grasps it (as tests/live/test_run)."""
    out = tmp_path_factory.mktemp("run") / "pantry-0"
    run(SimLink(tiny_pantry(), 0), options(), out)
    return out


@pytest.fixture
def chromium() -> None:
    """Skip when there is no Chromium, except in CI (where `make test` installs it): there it fails."""
    if not browser.available():
        if os.environ.get("CI"):
            pytest.fail(f"{browser.CHROMIUM} is missing; `make test` installs it (apt-get install chromium)")
        pytest.skip(f"{browser.CHROMIUM} is missing (apt-get install chromium)")
