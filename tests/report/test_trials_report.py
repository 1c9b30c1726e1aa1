"""`occlugrasp report TRIALS`: Table I from a hand-made trials.jsonl, beside the paper's; bad input."""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

import pytest

from occlugrasp_cli.report import make_report
from occlugrasp_cli.report.paper import PAPER_TABLE_I
from occlugrasp_cli.report.table import read_trials, table_i

from ..test_cli_errors import assert_one_line_error, run


def _trial(
    scene: str, method: str, seed: int, grasped: int, missed: int, plans: int, **kw: Any
) -> dict[str, Any]:
    attempts = [{"outcome": "grasped"}] * grasped + [{"outcome": "missed"}] * missed
    return {
        "scene": scene,
        "method": method,
        "seed": seed,
        "schema": "occlugrasp/run/1",
        "outcome": {"outcome": "done", "reason": "nothing left"},
        "objects": 2,
        "grasped": grasped,
        "missed": missed,
        "collisions": 0,
        "attempts": attempts,
        "plans": plans,
        "distance_m": kw.get("distance", 2.0),
        "time_s": {
            "total": 100.0,
            "frontiers": 30.0,
            "planning": 2.0 * plans,
            "exploring": 40.0,
            "grasping": 20.0,
        },
    }


def _write(folder: Path, lines: list[Any]) -> Path:
    folder.mkdir()
    (folder / "trials.jsonl").write_text("".join(json.dumps(x) + "\n" for x in lines))
    return folder


@pytest.fixture
def trials(tmp_path: Path) -> Path:
    rows = [
        _trial("kitchen", "optimize", 0, 2, 0, 4, distance=3.0),
        _trial("kitchen", "optimize", 1, 1, 1, 2, distance=1.0),
        _trial("kitchen", "sample:10", 0, 0, 1, 5),
        # bench/bench_run.py's layout: the run summary under "doc"; and a trial that failed.
        {"scene": "bathroom", "method": "sample:10", "seed": 0, "doc": _trial("bathroom", "x", 0, 1, 0, 3)},
        {"scene": "bathroom", "method": "sample:10", "seed": 1, "error": "RuntimeError: boom", "doc": {}},
    ]
    return _write(tmp_path / "set", rows)


def test_table_i_sums_and_means_per_scene_and_method(trials: Path) -> None:
    t = table_i(read_trials(trials / "trials.jsonl"))
    assert t.columns == (("bathroom", "sample:10"), ("kitchen", "sample:10"), ("kitchen", "optimize"))
    opt = 2
    assert (
        t.rows["objects"][opt].value == 4
        and t.rows["grasped"][opt].value == 3
        and t.rows["missed"][opt].value == 1
    )
    # time per object: trial 0 100 s / 2, trial 1 100 s / 1 → 75 ± 35.36 (sample std)
    c = t.rows["time_per_object"][opt]
    assert c.value == pytest.approx(75.0) and c.std == pytest.approx(35.3553, rel=1e-4) and c.n == 2
    assert t.rows["time_to_plan"][opt].value == pytest.approx(2.0)
    assert t.rows["plans_per_grasp"][opt].value == pytest.approx((4 / 2 + 2 / 2) / 2)
    assert t.rows["distance"][opt].value == pytest.approx((3.0 / 2 + 1.0 / 2) / 2)
    assert t.rows["frontier_pct"][opt].value == pytest.approx(30.0)
    assert t.rows["time_per_object"][1].value is None  # nothing grasped: no time per object
    assert t.rows["trials"][0].value == 2 and len(t.errors) == 1


def test_the_page_puts_the_papers_numbers_beside_ours(trials: Path) -> None:
    result = make_report(trials)
    assert result.kind == "trials" and result.html == trials / "report" / "report.html"
    text = result.html.read_text()
    paper = PAPER_TABLE_I[("kitchen", "optimize")]
    assert f'3<span class="paper">paper {paper["grasped"]:.0f}</span>' in text
    mean, std = paper["time_per_object"]
    assert f'75 ± 35<span class="paper">paper {mean:.0f} ± {std:.0f}</span>' in text
    assert "1 of 5 trials ended in an error" in text and "RuntimeError: boom" in text
    assert text.count('<img class="fig" src="data:image/png;base64,') == 1  # the plots
    assert make_report(trials).cached


@pytest.mark.parametrize(
    ("content", "needle"),
    [
        ("{not json\n", "line 1 is not JSON"),
        ('{"scene": "k", "method": "optimize"}\n', "line 1 has no seed"),
        (
            '{"scene": "k", "method": "optimize", "seed": 0, "grasped": 1}\n',
            "lacks the run summary field(s) missed",
        ),
        ("\n", "holds no trial"),
    ],
)
def test_a_malformed_trial_set_is_one_line_and_writes_nothing(
    tmp_path: Path, content: str, needle: str
) -> None:
    folder = tmp_path / "set"
    folder.mkdir()
    (folder / "trials.jsonl").write_text(content)
    assert_one_line_error(run(["report", str(folder)], tmp_path), needle)
    assert sorted(p.name for p in folder.iterdir()) == ["trials.jsonl"]


def test_bad_paths_and_options_are_one_line_errors_naming_the_choices(trials: Path, tmp_path: Path) -> None:
    (tmp_path / "empty").mkdir()
    cases = [
        (
            ["report", str(tmp_path / "nope")],
            "does not exist; give a session (a rosbag2 folder or a .mcap file), a run folder",
        ),
        (["report", str(tmp_path / "empty")], "is neither a session, a run folder nor a trial set"),
        (["report", str(trials), "--out", str(tmp_path / "no" / "r.html")], "does not exist"),
        (["report", str(trials), "--foxglove"], "--foxglove is for a session or a run folder"),
        (["report", str(trials), "--workdir", str(tmp_path / "w")], "--workdir is for sessions"),
    ]
    for args, needle in cases:
        assert_one_line_error(run(args, tmp_path), needle)
    assert sorted(p.name for p in trials.iterdir()) == ["trials.jsonl"]  # no report/, no temporary folder
    assert not (tmp_path / "no").exists() and not (tmp_path / "w").exists()
