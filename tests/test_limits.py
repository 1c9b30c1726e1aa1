"""Size-like inputs are estimated and refused before anything is allocated (occlugrasp_cli.limits)."""

from __future__ import annotations

import copy
import json
from pathlib import Path

import pytest
from click.testing import CliRunner

from occlugrasp_cli.cli import cli
from occlugrasp_cli.errors import OcclugraspError
from occlugrasp_cli.limits import HORIZON, LIMITS, Limit, LimitError
from occlugrasp_cli.planning.qp import TrustRegionQP

from .sim.test_scene import SMALL_SCENE


def one_error_line(result) -> str:
    assert result.exit_code == 2, result.output + result.stderr
    lines = result.stderr.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("Error: "), result.stderr
    return lines[0]


def test_every_limit_names_its_variable_and_a_positive_default() -> None:
    envs = [lim.env for lim in LIMITS]
    assert len(set(envs)) == len(envs)
    assert all(
        e.startswith("OCCLUGRASP_MAX_") and lim.default > 0 for e, lim in zip(envs, LIMITS, strict=True)
    )


def test_every_limit_is_listed_and_documented() -> None:
    from occlugrasp_cli import limits

    defined = {v.env for v in vars(limits).values() if isinstance(v, Limit)}
    assert defined == {lim.env for lim in LIMITS}
    doc = (Path(__file__).parents[1] / "docs" / "limits.md").read_text()
    assert all(f"`{env}`" in doc for env in defined), sorted(e for e in defined if f"`{e}`" not in doc)


def test_a_limit_is_raised_by_its_variable_and_a_bad_value_is_refused(monkeypatch) -> None:
    lim = Limit("widgets", "OCCLUGRASP_MAX_TEST_WIDGETS", 10)
    lim.check(10, "ten widgets")
    with pytest.raises(LimitError, match=r"over the limit of 10: .*OCCLUGRASP_MAX_TEST_WIDGETS=N"):
        lim.check(11, "eleven widgets")
    with pytest.raises(LimitError):
        lim.check(float("nan"), "NaN widgets")
    monkeypatch.setenv("OCCLUGRASP_MAX_TEST_WIDGETS", "20")
    lim.check(11, "eleven widgets")
    monkeypatch.setenv("OCCLUGRASP_MAX_TEST_WIDGETS", "lots")
    with pytest.raises(LimitError, match="OCCLUGRASP_MAX_TEST_WIDGETS='lots' must be a positive number"):
        lim.check(1, "one widget")


@pytest.mark.parametrize(
    ("args", "needles"),
    [
        (["--horizon", "1000"], ["--horizon 1000", "limit of 20", "OCCLUGRASP_MAX_HORIZON"]),
        (["--method", "sample", "--samples", "10000000"], ["--samples", "OCCLUGRASP_MAX_SAMPLES"]),
        (
            ["--method", "sample", "--samples", "100000", "--horizon", "20"],
            ["100000 samples of 20 steps", "2,000,000", "limit of 1,000,000", "OCCLUGRASP_MAX_SAMPLED_STEPS"],
        ),
        (["--seed", "-1"], ["--seed", ">= 0"]),
    ],
)
def test_plan_refuses_runaway_sizes_before_any_stage(tmp_path: Path, make_session, args, needles) -> None:
    session = make_session().path
    work = tmp_path / "work"
    result = CliRunner().invoke(cli, ["plan", str(session), "--workdir", str(work), *args])
    line = one_error_line(result)
    for needle in needles:
        assert needle in line, line
    assert not (work / "fuse").exists()  # nothing ran, nothing was written


def test_a_long_horizon_optimizer_is_refused_by_its_memory_estimate(monkeypatch) -> None:
    # T = 50 on 7 joints took > 8 GB in cvxpy's compilation; the estimate refuses it first.
    monkeypatch.setenv(HORIZON.env, "1000")
    with pytest.raises(LimitError, match="OCCLUGRASP_MAX_PLAN_GIB"):
        TrustRegionQP(50, 7, True)


def _scene(tmp_path: Path, edit) -> Path:
    doc = copy.deepcopy(SMALL_SCENE)
    edit(doc)
    path = tmp_path / "scene.json"
    path.write_text(json.dumps(doc))
    return path


def _motion(tmp_path: Path, speed: float) -> Path:
    q = SMALL_SCENE["start_joints"]
    far = [q[0] + 2.0, *q[1:]]
    path = tmp_path / "motion.json"
    path.write_text(json.dumps({"waypoints": [far, q], "speed": speed}))
    return path


@pytest.mark.parametrize(
    ("edit", "needles"),
    [
        (lambda d: d["camera"].update(width=100000, height=100000), ["100000×100000", "MAX_CAMERA_PIXELS"]),
        (lambda d: d["camera"].update(rate_hz=1e9), ["rate", "OCCLUGRASP_MAX_CAMERA_HZ"]),
        (lambda d: d["camera"].update(width=10**400), ["camera.width", "whole number of pixels"]),
        (lambda d: d["camera"].update(width=640.5), ["camera.width", "whole number of pixels"]),
        (
            lambda d: d["objects"].extend(
                dict(d["objects"][1], name=f"b{i}", xyz=[5.0 + i, 0, 0]) for i in range(2400)
            ),
            ["2,403 scene objects", "OCCLUGRASP_MAX_SCENE_OBJECTS"],
        ),
    ],
)
def test_sim_record_refuses_huge_scenes_before_rendering(tmp_path: Path, edit, needles) -> None:
    scene = _scene(tmp_path, edit)
    out = tmp_path / "out"
    line = one_error_line(
        CliRunner().invoke(cli, ["sim", "record", "--scene", str(scene), "--out", str(out)])
    )
    for needle in needles:
        assert needle in line, line
    assert not out.exists()


@pytest.mark.parametrize("speed", [1e-6, 1e-320])
def test_a_slow_motion_over_a_long_way_is_refused_by_its_duration(tmp_path: Path, speed: float) -> None:
    scene = _scene(tmp_path, lambda d: None)
    out = tmp_path / "out"
    args = [
        "sim",
        "record",
        "--scene",
        str(scene),
        "--motion",
        str(_motion(tmp_path, speed)),
        "--out",
        str(out),
    ]
    line = one_error_line(CliRunner().invoke(cli, args))
    assert "OCCLUGRASP_MAX_MOTION_S" in line and "speed" in line, line
    assert not out.exists()


def test_a_recording_with_too_many_frames_is_refused(tmp_path: Path, monkeypatch) -> None:
    # 1000 Hz is within the rate limit; 1000 Hz × the ~2 s sweep is over a frame limit of 100.
    monkeypatch.setenv("OCCLUGRASP_MAX_FRAMES", "100")
    scene = _scene(tmp_path, lambda d: d["camera"].update(rate_hz=1000))
    out = tmp_path / "out"
    line = one_error_line(
        CliRunner().invoke(cli, ["sim", "record", "--scene", str(scene), "--out", str(out)])
    )
    assert "frames in one recording" in line and "OCCLUGRASP_MAX_FRAMES" in line, line
    assert not out.exists()


def test_limit_error_is_a_user_error() -> None:
    assert issubclass(LimitError, OcclugraspError) and LimitError.exit_code == 2


def test_a_run_that_would_sample_too_many_steps_is_refused_up_front() -> None:
    from occlugrasp_cli.live import RunOptions

    RunOptions(method="sample", samples=50_000, horizon=20)  # at the limit
    with pytest.raises(LimitError, match=r"--samples 100000 of --horizon 20: 2,000,000 sampled steps"):
        RunOptions(method="sample", samples=100_000, horizon=20)


@pytest.mark.parametrize(
    ("args", "needle"),
    [
        (["--trials", "1000000000"], "--trials 1000000000 of 1 scene(s) × 1 method(s): 1,000,000,000 trials"),
        (["--trials", "40000", "--methods", "sample:10,optimize,sample:5"], "120,000 trials"),
    ],
)
def test_a_trial_set_too_large_is_refused_before_it_starts(
    args: list[str], needle: str, tmp_path: Path
) -> None:
    base = ["sim", "trials", "--scenes", "kitchen", "--methods", "sample:10", "--out", str(tmp_path / "t")]
    line = one_error_line(CliRunner().invoke(cli, [*base, *args]))
    assert needle in line and "OCCLUGRASP_MAX_TRIALS=N" in line
    assert not (tmp_path / "t").exists()


def test_a_trial_set_under_a_plain_file_is_refused_before_it_starts(tmp_path: Path) -> None:
    (tmp_path / "f").write_text("a file\n")
    args = ["sim", "trials", "--scenes", "kitchen", "--trials", "1", "--out", str(tmp_path / "f" / "t")]
    line = one_error_line(CliRunner().invoke(cli, args))
    assert (
        line == f"Error: --out {tmp_path / 'f' / 't'} can't be made: {tmp_path / 'f'} is a file, not a folder"
    )
