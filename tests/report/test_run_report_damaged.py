"""A damaged run folder is a one-line error, never an internal error or a hang."""

from __future__ import annotations

import os
from pathlib import Path

import pytest
from click.testing import CliRunner

from occlugrasp_cli.cli import cli


def _report_error(folder: Path) -> str:
    result = CliRunner().invoke(cli, ["report", str(folder)])
    lines = result.stderr.strip().splitlines()
    assert result.exit_code == 2 and len(lines) == 1 and lines[0].startswith("Error: "), result.stderr
    return lines[0]


@pytest.mark.parametrize(
    ("text", "needle"),
    [
        (
            '{"schema": "occlugrasp/run/1", "outcome": 3}',
            "is damaged: missing or malformed robot, method, outcome",
        ),
        ('{"schema": "occlugrasp/run/1", "robot": "panda", "time_s": {"total": "x"}}', "time_s.total"),
        ("[" * 100_000 + "]" * 100_000, "nested"),
        ("{not json", "is not valid JSON"),
    ],
)
def test_a_damaged_run_json_is_a_one_line_error(tmp_path: Path, text: str, needle: str) -> None:
    (tmp_path / "r").mkdir()
    (tmp_path / "r" / "run.json").write_text(text)
    assert needle in _report_error(tmp_path / "r")


def test_a_run_json_that_is_a_fifo_is_refused_not_read(tmp_path: Path) -> None:
    (tmp_path / "r").mkdir()
    os.mkfifo(tmp_path / "r" / "run.json")
    assert "is neither a session, a run folder nor a trial set" in _report_error(tmp_path / "r")
