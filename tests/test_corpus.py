"""The corpus of bad inputs (tests/corpus/): each gives its one-line error (exit 2) or its warning (exit 0)."""

from __future__ import annotations

import json
import re
from pathlib import Path

import pytest
from click.testing import CliRunner

from occlugrasp_cli.cli import cli

from .corpus.make import BUILDERS

CORPUS = Path(__file__).parent / "corpus"
CASES = json.loads((CORPUS / "cases.json").read_text())


def test_the_corpus_covers_every_kind_and_its_ids_are_unique() -> None:
    assert len({c["id"] for c in CASES}) == len(CASES)
    assert {c["kind"] for c in CASES} >= {1, 2, 4, 5, 6, 7}  # 3 (cache) is in test_reliability.py


@pytest.mark.parametrize("case", CASES, ids=[c["id"] for c in CASES])
def test_corpus_case(case: dict, tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    src = case["input"]
    if src.startswith("gen:"):
        (tmp_path / "in").mkdir()
        path = BUILDERS[src[4:]](tmp_path / "in")
    else:
        path = CORPUS / src
    (tmp_path / "tmp").mkdir()
    subs = {"{input}": str(path), "{tmp}": str(tmp_path / "tmp"), "{corpus}": str(CORPUS)}
    args = [_sub(a, subs) for a in case["args"]]
    for name, value in case.get("env", {}).items():
        monkeypatch.setenv(name, value)
    monkeypatch.chdir(tmp_path / "tmp")
    result = CliRunner().invoke(cli, args)
    err = result.stderr.strip().splitlines()
    assert result.exit_code == case["exit"], (result.exit_code, result.output, result.stderr)
    assert "Traceback" not in result.output + result.stderr
    if case["exit"] == 2:
        assert len(err) == 1 and err[0].startswith("Error: "), result.stderr
        assert re.search(case["line"], err[0]), (case["line"], err[0])
        assert not (tmp_path / "tmp" / "out").exists()  # nothing half written
    else:
        assert any(re.search(case["line"], line) for line in result.output.splitlines()), (
            case["line"],
            result.output,
        )


def _sub(arg: str, subs: dict[str, str]) -> str:
    for k, v in subs.items():
        arg = arg.replace(k, v)
    return arg
