"""bench_reliability's cases: _wave2 of reliability_cases2 (split into parts of at most 80 lines)."""

from __future__ import annotations

from pathlib import Path
from typing import TYPE_CHECKING

from bench import reliability_inputs as ri

if TYPE_CHECKING:
    from bench.bench_reliability import Case

from bench.reliability_cases2 import RUN, _case, _stated_any


def _part1() -> list[Case]:
    cs: list[Case] = []
    uris = (
        "",
        "sim:",
        "sim:nope",
        "sim:kitchen?seed=-4",
        "sim:kitchen?seed=abc",
        "sim:kitchen?sed=1",
        "sim:kitchen?seed=1&seed=2",
        "rosbridge://",
        "rosbridge://127.0.0.1:99999",
        "rosbridge://127.0.0.1:1",
        "rosbridge://127.0.0.1:notaport",
        "http://127.0.0.1:9090",
        "sim:/dev/zero",
        "SIM:kitchen",
        "rosbridge://user@:9090",
        "sim:kitchen?seed=1e3",
    )
    for u in uris:
        cs.append(
            _case(
                f"k4-run-uri-{u[:28] or 'empty'}",
                4,
                ["run", "--robot", u, "--out", "{d}/run", "--dry-run"],
                None,
                "error",
                absent=("run",),
                quick=u == "sim:nope",
            )
        )
    for flag, val in (
        ("--drop-joints", "a,b"),
        ("--drop-joints", "1,2"),
        ("--drop-joints", "nan,0,0,0,0,0,0"),
        ("--budget", "-1"),
        ("--budget", "nan"),
        ("--budget", "0"),
        ("--max-plans", "0"),
        ("--max-plans", "-3"),
        ("--regions", "-1"),
        ("--horizon", "0"),  # (1 was judged valid: a one-step plan is sent whole)
        ("--bounds", "0,0,0,1,1"),
        ("--seed", "-5"),
    ):
        cs.append(_case(f"k4-run{flag}={val}", 4, [*RUN, flag, val], None, "error", absent=("run",)))
    cs.append(
        _case(
            "k4-run-robot-config-on-sim",
            4,
            [*RUN, "--robot-config", "{s}"],
            lambda d: ri.motion(d, {}, "r.json"),
            "error",
            absent=("run",),
        )
    )
    return cs


def _part2() -> list[Case]:
    cs: list[Case] = []
    configs: dict[str, str] = {
        "unknown-key": '{"joint_statez": "/js"}',
        "timeout-negative": '{"connect_timeout_s": -1}',
        "timeout-a-string": '{"connect_timeout_s": "ten"}',
        "mode-unknown": '{"trajectory_mode": "teleport"}',
        "gripper-unknown": '{"gripper": "magnet"}',
        "rate-zero": '{"camera_rate_hz": 0}',
        "a-list": "[1, 2]",
        "bad-json": "{",
        "topic-not-a-name": '{"depth": "no spaces allowed"}',
        "force-nan": '{"grasp_force": NaN}',
    }
    for name, text in configs.items():
        cs.append(
            _case(
                f"k4-robot-config-{name}",
                4,
                ["sim", "serve", "--scene", "kitchen", "--port", "0", "--robot-config", "{s}"],
                lambda d, t=text: ri.motion(d, t, "robot.json"),
                "error",
            )
        )
    cs.append(
        _case(
            "k4-robot-config-bad-toml",
            4,
            ["sim", "serve", "--scene", "kitchen", "--port", "0", "--robot-config", "{s}"],
            lambda d: ri.motion(d, "depth = [", "robot.toml"),
            "error",
        )
    )
    for flag, val in (
        ("--speed", "0"),
        ("--speed", "-2"),
        ("--speed", "nan"),
        ("--speed", "inf"),
        ("--rate-hz", "0"),
        ("--rate-hz", "-10"),
        ("--rate-hz", "nan"),
        ("--host", "not a host"),
        ("--host", "256.1.1.1"),
        ("--seed", "-1"),
        ("--scene", "nope"),
    ):
        args = ["sim", "serve", "--scene", "kitchen", "--port", "0", flag, val]
        cs.append(_case(f"k4-serve{flag}={val}", 4, args, None, "error"))
    return cs


def _part3() -> list[Case]:
    cs: list[Case] = []
    trials = ["sim", "trials", "--out", "{d}/t"]
    for flag, val in (
        ("--scenes", ""),
        ("--scenes", "nope"),
        ("--scenes", "kitchen,,shelf"),
        ("--scenes", "/dev/zero"),
        ("--methods", "sample:0"),
        ("--methods", "sample:-1"),
        ("--methods", "sample:x"),
        ("--methods", "teleport"),
        ("--methods", ""),
        ("--methods", "sample:10,sample:10"),
        ("--trials", "0"),
        ("--trials", "-1"),
        ("--jobs", "0"),
        ("--jobs", "-2"),
        ("--executor", "magic"),
        ("--executor", "dask://"),
        ("--executor", "dask://host:port"),
        ("--budget", "nan"),
        ("--budget", "-5"),
        ("--max-plans", "-1"),
    ):
        cs.append(
            _case(
                f"k4-trials{flag}={val[:20]}",
                4,
                [*trials, "--trials", "1", flag, val] if flag != "--trials" else [*trials, flag, val],
                None,
                "error",
                quick=val == "teleport",
            )
        )
    return cs


def _part4() -> list[Case]:
    cs: list[Case] = []
    trials = ["sim", "trials", "--out", "{d}/t"]
    rep = {
        "nonexistent": (None, ["report", "{d}/nope"]),
        "plain-file": (lambda d: Path(d, "f.txt").write_text("x"), ["report", "{d}/f.txt"]),
        "trials-jsonl-garbage": (
            lambda d: (Path(d, "t").mkdir(), Path(d, "t/trials.jsonl").write_text("{not json\n[1]\n")),
            ["report", "{d}/t"],
        ),
        "trials-jsonl-wrong-fields": (
            lambda d: (
                Path(d, "t").mkdir(),
                Path(d, "t/trials.jsonl").write_text('{"scene": 5, "method": [], "outcome": null}\n'),
            ),
            ["report", "{d}/t"],
        ),
        "run-json-garbage": (
            lambda d: (
                Path(d, "r").mkdir(),
                Path(d, "r/run.json").write_text('{"schema": "occlugrasp/run/1", "outcome": 3}'),
            ),
            ["report", "{d}/r"],
        ),
        "run-json-nested": (
            lambda d: (Path(d, "r").mkdir(), Path(d, "r/run.json").write_text("[" * 100_000 + "]" * 100_000)),
            ["report", "{d}/r"],
        ),
        "out-in-proc": (ri.kitchen, ["report", "{k}", "--workdir", "{w}", "--out", "/proc/rel.html"]),
        "out-a-folder": (
            lambda d: (Path(d, "o").mkdir(), ri.kitchen(d)),
            ["report", "{k}", "--workdir", "{w}", "--out", "{d}/o"],
        ),
        "out-under-file": (
            lambda d: (Path(d, "f").write_text("x"), ri.kitchen(d)),
            ["report", "{k}", "--workdir", "{w}", "--out", "{d}/f/r.html"],
        ),
        "empty-folder": (lambda d: Path(d, "e").mkdir(), ["report", "{d}/e"]),
    }
    cs.append(
        _case(
            "k4-trials-out-under-file",
            4,
            ["sim", "trials", "--trials", "1", "--out", "{d}/f/t"],
            lambda d: Path(d, "f").write_text("x"),
            "error",
        )
    )
    cs.append(
        _case(
            "k4-trials-settings-garbage",
            4,
            [*trials, "--trials", "1", "--scenes", "kitchen", "--methods", "sample:10"],
            lambda d: (Path(d, "t").mkdir(), Path(d, "t/settings.json").write_text("[[[")),
            "error",
        )
    )
    for name, (build, args) in rep.items():
        cs.append(_case(f"k4-report-{name}", 4, args, build, "either", check=_stated_any("report")))
    return cs


def wave2() -> list[Case]:
    return _part1() + _part2() + _part3() + _part4()
