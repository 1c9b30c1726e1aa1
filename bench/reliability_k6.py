"""bench_reliability's cases: kind6 of reliability_cases2 (split into parts of at most 80 lines)."""

from __future__ import annotations

from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np

from bench import reliability_inputs as ri

if TYPE_CHECKING:
    from bench.bench_reliability import Case

from bench.reliability_cases2 import _broken_pipe, _case, _stated_any


def _part1() -> list[Case]:
    cs: list[Case] = []
    usage = {
        "unknown-option": ["fuse", "{k}", "--voxel", "0.01"],
        "bad-choice": ["frontiers", "{k}", "--box", "round"],
        "int-not-int": ["frontiers", "{k}", "--regions", "two"],
        "float-not-float": ["fuse", "{k}", "--voxel-size", "1cm"],
        "extra-argument": ["info", "{k}", "{k}"],
        "unknown-command": ["fuze", "{k}"],
        "unknown-sim-command": ["sim", "recrod"],
        "missing-option-value": ["plan", "{k}", "--horizon"],
        "missing-required": ["sim", "record", "--scene", "kitchen"],
        "port-out-of-range": ["sim", "serve", "--scene", "kitchen", "--port", "70000"],
        "empty-session": ["info", ""],
        "run-missing-robot": ["run", "--out", "{d}/r"],
        "trials-missing-out": ["sim", "trials"],
        "report-no-path": ["report"],
        "status-nonexistent": ["status", "{d}/none"],
        "double-dash-garbage": ["info", "--", "-x"],
    }
    fuse = ["fuse", "{k}", "--workdir", "{w}"]
    fs = ["fuse", "{s}", "--workdir", "{d}/w2"]
    for name, args in usage.items():
        cs.append(_case(f"k6-usage-{name}", 6, args, ri.kitchen, "error", quick=name == "bad-choice"))
    for extra in (
        ["--voxel-size", "0.6"],
        ["--voxel-size", "3"],
        ["--bounds", "0,0,-5,1,1,-4"],
        ["--bounds", "0.5,0,0.3,0.501,0.001,0.301"],
        ["--bounds", "-50,-50,5,-49,-49,6", "--voxel-size", "0.1"],
    ):
        cs.append(
            _case(
                f"k6-empty-map-{'-'.join(extra)[:40]}",
                6,
                [*fuse, *extra],
                ri.kitchen,
                "either",
                check=_stated_any("no surface|nothing|empty|0 surface"),
            )
        )
    for name, f in (
        ("all-zero", lambda k, img: np.zeros_like(img)),
        ("all-far", lambda k, img: np.full_like(img, 60.0)),
        ("all-nan-32f", lambda k, img: np.full_like(img, np.nan)),
        ("negative-32f", lambda k, img: -img),
    ):
        enc = "32FC1" if "32f" in name else "16UC1"
        cs.append(
            _case(
                f"k6-depth-{name}",
                6,
                fs,
                lambda d, f=f, enc=enc: ri.synth(d, depth=f, encoding=enc),
                "either",
                check=_stated_any("no surface|nothing|no valid|empty|no depth"),
            )
        )
    return cs


def _part2() -> list[Case]:
    cs: list[Case] = []
    for frac in (0.03, 0.2, 0.45, 0.7, 0.93, 0.995):
        cs.append(
            _case(
                f"k6-truncated-{frac}",
                6,
                ["info", "{s}"],
                lambda d, f=frac: ri.truncate(ri.synth(d, frames=12), f),
                "either",
                check=_stated_any("truncat"),
                quick=frac == 0.45,
            )
        )
    for name, data in (
        ("zero-bytes", b""),
        ("magic-only", b"\x89MCAP0\r\n"),
        ("text", b"hello world\n" * 10),
        ("zip", b"PK\x03\x04" + bytes(200)),
    ):
        cs.append(
            _case(
                f"k6-mcap-{name}",
                6,
                ["info", "{s}"],
                lambda d, b=data: (Path(d, "x.mcap").write_bytes(b), Path(d, "x.mcap"))[1],
                "error",
            )
        )
    cs.append(_case("k6-folder-no-mcap", 6, ["info", "{d}/e"], lambda d: Path(d, "e").mkdir(), "error"))
    cs.append(
        _case(
            "k6-folder-two-sessions",
            6,
            ["info", "{d}"],
            lambda d: (ri.synth(d / "a"), ri.synth(d / "b")),
            "error",
        )
    )
    return cs


def _part3() -> list[Case]:
    cs: list[Case] = []
    cs.append(
        _case(
            "k6-status-json-broken-pipe",
            6,
            ["status", "{k}", "--json"],
            ri.kitchen,
            "either",
            action=_broken_pipe,
            check=lambda o: None,
        )
    )
    return cs


def kind6() -> list[Case]:
    return _part1() + _part2() + _part3()
