"""bench_reliability's cases: kind5 of reliability_cases2 (split into parts of at most 80 lines)."""

from __future__ import annotations

from pathlib import Path
from typing import TYPE_CHECKING, Any

from bench import reliability_inputs as ri

if TYPE_CHECKING:
    from bench.bench_reliability import Case

from bench.reliability_cases2 import _case, _stated_any

# Where a special file can be given, and the command that meets it there.
POSITIONS: dict[str, tuple[Any, list[str]]] = {
    "session-arg-info": (lambda d, k: ri.special(k, d / "x.mcap"), ["info", "{s}"]),
    "session-arg-fuse": (
        lambda d, k: ri.special(k, d / "x.mcap"),
        ["fuse", "{s}", "--workdir", "{d}/w2"],
    ),
    "mcap-in-folder": (
        lambda d, k: (ri.special(k, ri.mcap_of(ri.synth(d))), d / "s")[1],
        ["fuse", "{s}", "--workdir", "{d}/w2"],
    ),
    "metadata": (
        lambda d, k: (ri.special(k, ri.synth(d) / "metadata.yaml"), d / "s")[1],
        ["info", "{s}"],
    ),
    "scene": (
        lambda d, k: ri.special(k, d / "scene.json"),
        ["sim", "record", "--scene", "{s}", "--out", "{d}/rec"],
    ),
    "motion": (
        lambda d, k: (ri.scene(d, lambda s: None), ri.special(k, d / "m.json"))[1],
        ["sim", "record", "--scene", "{d}/scene.json", "--motion", "{s}", "--out", "{d}/rec"],
    ),
    "robot-config": (
        lambda d, k: ri.special(k, d / "robot.json"),
        [
            "run",
            "--robot",
            "rosbridge://127.0.0.1:1",
            "--robot-config",
            "{s}",
            "--out",
            "{d}/run",
            "--dry-run",
        ],
    ),
    "manifest-fuse": (
        lambda d, k: (ri.kitchen(d), ri.special(k, d / "w/frontiers/manifest.json"))[0],
        ["frontiers", "{k}", "--workdir", "{w}"],
    ),
    "report-arg": (lambda d, k: ri.special(k, d / "rp"), ["report", "{s}"]),
    "trials-jsonl": (
        lambda d, k: (Path(d, "t").mkdir(), ri.special(k, d / "t/trials.jsonl"))[1].parent,
        ["report", "{s}"],
    ),
    "robot-urdf": (
        lambda d, k: (ri.special(k, d / "r.urdf"), ri.synth(d))[1],
        ["info", "{s}", "--robot", "{d}/r.urdf"],
    ),
}

KINDS = ("fifo", "socket", "zero", "urandom", "loop", "dangling", "folder", "empty", "proc")


def _part1() -> list[Case]:
    cs: list[Case] = []
    positions, kinds = POSITIONS, KINDS
    for pos, (make, args) in positions.items():
        for k in kinds:
            if k == "folder" and pos in ("session-arg-info", "session-arg-fuse", "report-arg"):
                continue  # an empty folder there is kind 6's
            expect = "either" if pos == "manifest-fuse" else "error"
            check = _stated_any("extracted|regions") if pos == "manifest-fuse" else None
            cs.append(
                _case(
                    f"k5-{pos}-{k}",
                    5,
                    args,
                    lambda d, m=make, k=k: m(d, k),
                    expect,
                    check=check,
                    stated=pos == "manifest-fuse",
                    absent=("rec", "run"),
                    quick=k == "fifo",
                )
            )
    for path in (
        "/dev/urandom",
        "/proc/self/environ",
        "/sys/kernel/mm/transparent_hugepage/enabled",
        "/dev/stdin",
        "/proc/self/fd/0",
    ):
        cs.append(_case(f"k5-info-{path}", 5, ["info", path], None, "error"))
        cs.append(
            _case(
                f"k5-scene-{path}",
                5,
                ["sim", "record", "--scene", path, "--out", "{d}/rec"],
                None,
                "error",
                absent=("rec",),
            )
        )
    return cs


def kind5() -> list[Case]:
    return _part1()
