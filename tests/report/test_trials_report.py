"""`occlugrasp report TRIALS`: Table I's rows on hand-made trial sets with known answers, beside the
paper's; bad input. (That the page shows sim trials' table.md and table.json: tests/sim/test_trials.)"""

from __future__ import annotations

import csv
import io
import json
import math
import os
import stat
from html.parser import HTMLParser
from pathlib import Path
from typing import Any

import pytest

from occlugrasp_cli.report import make_report
from occlugrasp_cli.report.paper import PAPER_TABLE_I
from occlugrasp_cli.report.table import format_markdown, table_csv, trial_set_table

from ..test_cli_errors import assert_one_line_error, run


def trial(
    seed: int,
    method: str = "optimize",
    *,
    objects: int = 2,
    grasped: int,
    missed: int,
    plan_s: list[float],
    distance: float,
    total: float,
    split: tuple[float, float, float, float],
    coll: int = 0,
) -> dict[str, Any]:
    """A `sim trials` line of the kitchen; the attempts are the grasped and the missed ones."""
    frontiers, planning, exploring, grasping = split
    return {
        "schema": "occlugrasp/trial/1",
        "scene": "kitchen",
        "method": method,
        "seed": seed,
        "error": None,
        "outcome": "done",
        "objects": objects,
        "grasped": grasped,
        "missed": missed,
        "collisions": coll,
        "attempts": [{"outcome": "grasped"}] * grasped + [{"outcome": "missed"}] * missed,
        "plans": len(plan_s),
        "plan_s": plan_s,
        "distance_m": distance,
        "time_s": {
            "total": total,
            "frontiers": frontiers,
            "planning": planning,
            "exploring": exploring,
            "grasping": grasping,
        },
    }


def known_trials() -> list[dict[str, Any]]:
    """Kitchen trials of optimize (seeds 0–2; their answers in the test below) and of sample:50."""
    return [
        trial(0, grasped=2, missed=1, plan_s=[1, 1, 1, 2, 2, 5], distance=3.0, total=100, split=(20, 12, 30, 25)),
        trial(1, grasped=1, missed=0, plan_s=[1, 1, 1, 1], distance=2.0, total=60, split=(10, 4, 10, 5), coll=1),
        trial(2, grasped=0, missed=0, plan_s=[6], distance=2.0, total=80, split=(8, 6, 40, 0)),
        trial(0, "sample:50", grasped=1, missed=1, plan_s=[0.5], distance=4.0, total=90, split=(9, 1, 9, 9)),
    ]  # fmt: skip


def settings(methods: list[str], trials: int) -> dict[str, Any]:
    """A settings.json as `sim trials` writes it (only what the table reads is checked)."""
    return {
        "schema": "occlugrasp/trials-settings/1",
        "scenes": [{"label": "kitchen", "builtin": "kitchen", "file": None, "sha256": "0" * 64}],
        "methods": methods,
        "trials": trials,
    }


def _write(folder: Path, lines: list[Any], with_settings: dict[str, Any] | None = None) -> Path:
    folder.mkdir()
    (folder / "trials.jsonl").write_text("".join(json.dumps(x) + "\n" for x in lines))
    if with_settings is not None:
        (folder / "settings.json").write_text(json.dumps(with_settings))
    return folder


class _TableI(HTMLParser):
    """The text of each cell of the page's Table I, without the paper's value under it."""

    def __init__(self) -> None:
        super().__init__()
        self.rows: list[list[str]] = []
        self.inside = self.paper = False

    def handle_starttag(self, tag: str, attrs: list[tuple[str, str | None]]) -> None:
        if tag == "table":
            self.inside = ("class", "table-i") in attrs
        elif self.inside and tag == "tr":
            self.rows.append([])
        elif self.inside and tag == "td":
            self.rows[-1].append("")
        elif tag == "span" and ("class", "paper") in attrs:
            self.paper = True

    def handle_endtag(self, tag: str) -> None:
        if tag == "table":
            self.inside = False
        elif tag == "span":
            self.paper = False

    def handle_data(self, data: str) -> None:
        if self.inside and not self.paper and self.rows and self.rows[-1]:
            self.rows[-1][-1] += data


def page_rows(html: str) -> dict[str, list[str]]:
    """Table I of a report page: row label → its cells."""
    parser = _TableI()
    parser.feed(html)
    return {r[0]: r[1:] for r in parser.rows if r}


def markdown_rows(md: str) -> dict[str, list[str]]:
    """Table I of table.md: row label → its cells."""
    rows = [[c.strip() for c in line.strip().strip("|").split("|")] for line in md.splitlines()]
    return {r[0]: r[1:] for r in rows[1:] if len(r) > 1 and r[0] and not r[0].startswith("---")}


def test_rows_of_a_hand_made_trial_set(tmp_path: Path) -> None:
    lines = [
        *known_trials(),
        {"scene": "kitchen", "method": "optimize", "seed": 3, "error": "RuntimeError: boom"},
        {"scene": "kitchen", "method": "optimize", "seed": 0, "error": "a retry that raised"},  # not counted
        trial(5, grasped=9, missed=9, plan_s=[9], distance=9, total=9, split=(1, 1, 1, 1)),  # seed >= 4
        trial(0, "sample:10", grasped=9, missed=9, plan_s=[9], distance=9, total=9, split=(1, 1, 1, 1)),
    ]
    folder = _write(tmp_path / "set", lines, settings(["optimize", "sample:50"], 4))
    t = trial_set_table(folder)
    assert [(c.scene, c.method, c.asked) for c in t.columns] == [
        ("kitchen", "optimize", 4),
        ("kitchen", "sample:50", 4),
    ]
    c = t.columns[0].cells
    sums = {k: c[k].value for k in ("trials", "objects", "grasped", "missed", "collisions", "errors")}
    assert sums == {"trials": 3, "objects": 6, "grasped": 3, "missed": 1, "collisions": 1, "errors": 1}
    # Time per object: 100 s / 2 and 60 s / 1 (seed 2 grasped nothing); sample std.
    assert (c["time_per_object_s"].value, c["time_per_object_s"].n) == (55.0, 2)
    assert c["time_per_object_s"].std == pytest.approx(math.sqrt(50))
    # Time to plan: per plan, 11 plans of 22 s (per trial it would be (2 + 1 + 6) / 3 = 3).
    assert (c["time_to_plan_s"].value, c["time_to_plan_s"].n) == (2.0, 11)
    assert c["time_to_plan_s"].std == pytest.approx(math.sqrt(32 / 10))
    # Plans per grasp attempt: 6/3 and 4/1 (seed 2 made no attempt; pooled it would be 10/4).
    assert (c["plans_per_grasp"].value, c["plans_per_grasp"].n) == (3.0, 2)
    assert c["plans_per_grasp"].std == pytest.approx(math.sqrt(2))
    # Distance per attempt: 3/3 and 2/1.
    assert c["distance_m"].value == 1.5 and c["distance_m"].std == pytest.approx(math.sqrt(0.5))
    # The time split over the summed total time, 240 s.
    split = {k: c[k].value for k in ("frontiers_pct", "planning_pct", "exploring_pct", "grasping_pct")}
    assert split == pytest.approx(
        {"frontiers_pct": 3800 / 240, "planning_pct": 2200 / 240, "exploring_pct": 8000 / 240, "grasping_pct": 12.5}
    )  # fmt: skip
    assert c["other_pct"].value == pytest.approx(7000 / 240)
    one = t.columns[1].cells  # one trial: a mean without a std
    assert (one["time_per_object_s"].value, one["time_per_object_s"].std) == (90.0, None)
    assert t.partial and [tr.seed for tr in t.errors] == [3]

    md = markdown_rows(format_markdown(t))
    assert md["Trials"] == ["3 of 4", "1 of 4"]
    assert md["Avg. time per object (s)"] == ["55 ± 7", "90"]
    assert md["Avg. time to plan (s)"] == ["2.00 ± 1.79", "0.50"]
    assert md["Plans per grasp"] == ["3.0 ± 1.4", "0.5"]
    assert md["Avg. distance travelled (m)"] == ["1.50", "2.00"]  # no ±: the paper gives none
    assert md["Frontier detection (%)"][0] == "15.8" and md["Other (%)"][0] == "29.2"
    assert md["Trials that raised"] == ["1", "0"]
    got = list(csv.DictReader(io.StringIO(table_csv(t))))
    assert float(got[0]["time_to_plan_s"]) == 2.0 and got[0]["time_to_plan_s_n"] == "11"
    assert float(got[0]["distance_m_std"]) == pytest.approx(math.sqrt(0.5))
    assert got[1]["time_per_object_s_std"] == "" and got[0]["grasped"] == "3"

    # The page shows the same cells, the paper's kitchen column under them.
    html = make_report(folder).html.read_text()
    assert page_rows(html) == md
    mean, std = PAPER_TABLE_I[("kitchen", "optimize")]["time_per_object_s"]
    assert f'55 ± 7<span class="paper">paper {mean:.0f} ± {std:.0f}</span>' in html
    assert "1 of 5 trials ended in an error" in html and "RuntimeError: boom" in html
    assert html.count('<img class="fig" src="data:image/png;base64,') == 1  # the plots


@pytest.fixture
def trials(tmp_path: Path) -> Path:
    """Without settings.json (a set from bench/bench_run.py): the summary under "doc", and a failure."""
    bathroom = trial(0, grasped=1, missed=0, plan_s=[1.0], distance=2.0, total=50, split=(5, 1, 5, 5))
    rows = [
        *known_trials(),
        {"scene": "bathroom", "method": "sample:10", "seed": 0, "doc": {**bathroom, "scene": "x"}},
        {"scene": "bathroom", "method": "sample:10", "seed": 1, "error": "RuntimeError: boom", "doc": {}},
    ]
    return _write(tmp_path / "set", rows)


def test_without_settings_the_columns_are_those_present_in_the_papers_order(trials: Path) -> None:
    t = trial_set_table(trials)
    assert [(c.scene, c.method, c.asked) for c in t.columns] == [
        ("bathroom", "sample:10", None),
        ("kitchen", "sample:50", None),
        ("kitchen", "optimize", None),
    ]
    assert t.columns[0].cells["time_per_object_s"].value == 50.0
    assert t.columns[0].cells["errors"].value == 1 and t.partial
    assert t.columns[2].cells["time_to_plan_s"].value == 2.0
    result = make_report(trials)
    assert result.kind == "trials" and result.html == trials / "report" / "report.html"
    assert page_rows(result.html.read_text())["Trials"] == ["1", "1", "3"]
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
        (
            '{"scene": "k", "method": "optimize", "seed": 0, "grasped": 1, "missed": 0, "plans": 1, '
            '"distance_m": 1, "time_s": {"total": 1, "frontiers": 0, "planning": 0, "exploring": 0, '
            '"grasping": 0}, "plan_s": ["slow"]}\n',
            "plan_s must be a list of planning times",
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


def test_a_malformed_settings_file_is_one_line(tmp_path: Path) -> None:
    folder = _write(tmp_path / "set", known_trials(), {"scenes": "kitchen", "methods": [], "trials": 4})
    assert_one_line_error(
        run(["report", str(folder)], tmp_path), "settings.json is not a trial set's settings"
    )


def test_bad_paths_and_options_are_one_line_errors_naming_the_choices(trials: Path, tmp_path: Path) -> None:
    (tmp_path / "empty").mkdir()
    os.mkfifo(tmp_path / "fifo.html")
    cases = [
        (["report", str(trials), "--out", str(tmp_path / "fifo.html")], "is not a regular file"),
        (["report", str(trials), "--out", "/dev/null"], "is not a regular file"),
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
    assert stat.S_ISFIFO((tmp_path / "fifo.html").stat().st_mode)  # not replaced by a page
