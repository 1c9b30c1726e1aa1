"""bench_reliability's cases: kind7 of reliability_cases2 (split into parts of at most 80 lines)."""

from __future__ import annotations

from typing import TYPE_CHECKING

from bench import reliability_inputs as ri

if TYPE_CHECKING:
    from bench.bench_reliability import Case

from bench.reliability_cases2 import (
    REC,
    _case,
    _dims_change,
    _frames,
    _intrinsics_change,
    _joints_backwards,
    _recorded,
    _scene_edit,
)


def _part1() -> list[Case]:
    cs: list[Case] = []
    for chunk in (0, 1, 2, 3, 5):
        for where, mask in ((0.1, 0x01), (0.5, 0x80), (0.9, 0x20)):
            cs.append(
                _case(
                    f"k7-flip-chunk{chunk}-{where}-{mask:#x}",
                    7,
                    ["info", "{s}", "--json"],
                    lambda d, c=chunk, w=where, m=mask: ri.flip_in_chunk(ri.synth(d, frames=10), c, w, m),
                    "either",
                    quick=chunk == 2 and mask == 0x80,
                )
            )
    for where in (0.3, 0.7):
        cs.append(
            _case(
                f"k7-flip-kitchen-{where}-fuse",
                7,
                ["fuse", "{s}", "--workdir", "{d}/w2"],
                lambda d, w=where: ri.flip_in_chunk(ri.kitchen(d), 0, w, 0x04),
                "either",
            )
        )
    cs.append(
        _case(
            "k7-listed-twice-dot-slash",
            7,
            ["info", "{s}", "--json"],
            lambda d: ri.edit_metadata(
                ri.synth(d),
                lambda m: m.update(
                    relative_file_paths=[m["relative_file_paths"][0], "./" + m["relative_file_paths"][0]]
                ),
            ),
            "either",
            check=_frames(6),
        )
    )
    return cs


def _part2() -> list[Case]:
    cs: list[Case] = []
    cs.append(
        _case(
            "k7-listed-thrice",
            7,
            ["info", "{s}", "--json"],
            lambda d: ri.edit_metadata(
                ri.synth(d), lambda m: m.update(relative_file_paths=m["relative_file_paths"] * 3)
            ),
            "either",
            check=_frames(6),
        )
    )
    cs.append(
        _case(
            "k7-depth-stamps-out-of-order",
            7,
            ["info", "{s}", "--json"],
            lambda d: ri.synth(d, depth_stamps=[0.02, 0.32, 0.12, 0.42, 0.22]),
            "either",
            quick=True,
        )
    )
    cs.append(
        _case(
            "k7-depth-stamps-reversed",
            7,
            ["info", "{s}", "--json"],
            lambda d: ri.synth(d, depth_stamps=[0.52, 0.42, 0.32, 0.22, 0.12, 0.02]),
            "either",
        )
    )
    return cs


def _part3() -> list[Case]:
    cs: list[Case] = []
    for w, h in ((640, 480), (80, 61), (40, 30), (60, 80)):
        cs.append(
            _case(
                f"k7-camera-info-{w}x{h}-images-80x60",
                7,
                ["info", "{s}", "--json"],
                lambda d, w=w, h=h: ri.synth(d, intrinsics=ri.intrinsics(width=w, height=h)),
                "either",
                quick=w == 640,
            )
        )
    cs.append(
        _case(
            "k7-camera-info-size-mismatch-fuse",
            7,
            ["fuse", "{s}", "--workdir", "{d}/w2"],
            lambda d: ri.synth(d, intrinsics=ri.intrinsics(width=160, height=120, cx=79.5, cy=59.5)),
            "either",
        )
    )
    for name in ("xyz-3", "yaw-50", "start-joints-4"):
        edit = {
            "xyz-3": lambda s: s["perturb"].update(xyz=3.0),
            "yaw-50": lambda s: s["perturb"].update(yaw=50.0),
            "start-joints-4": lambda s: s["perturb"].update(start_joints=4.0),
        }[name]
        cs.append(
            _case(
                f"k7-scene-perturb-{name}",
                7,
                [*REC, "--seed", "5"],
                _scene_edit(edit),
                "either",
                check=_recorded,
                absent=("rec",),
            )
        )
    cs.append(
        _case("k7-intrinsics-change-mid-session", 7, ["info", "{s}", "--json"], _intrinsics_change, "either")
    )
    return cs


def _part4() -> list[Case]:
    cs: list[Case] = []
    cs.append(
        _case("k7-image-dims-change", 7, ["fuse", "{s}", "--workdir", "{d}/w2"], _dims_change, "either")
    )
    for name, fields in {
        "bigendian": {"is_bigendian": 1},
        "step-wrong": {"step": 100},
        "data-short": {"data": bytes(100)},
        "encoding-mono8": {"encoding": "mono8", "step": 80, "data": bytes(4800)},
        "encoding-garbage": {"encoding": "☃"},
        "data-long": {"data": bytes(20000)},
        "zero-size": {"width": 0, "height": 0, "step": 0, "data": b""},
    }.items():
        cs.append(
            _case(
                f"k7-image-{name}",
                7,
                ["fuse", "{s}", "--workdir", "{d}/w2"],
                lambda d, f=fields: ri.synth(
                    d, extra=lambda w: ri.write_raw_depth(w, ri.T0 + 250_000_000, **f)
                ),
                "either",
            )
        )
    for scale in (1.5, 4.0):
        cs.append(
            _case(
                f"k7-joints-x{scale}",
                7,
                ["info", "{s}", "--json"],
                lambda d, s=scale: ri.synth(d, joint_scale=lambda q: q * s),
                "either",
            )
        )
    return cs


def _part5() -> list[Case]:
    cs: list[Case] = []
    cs.append(
        _case(
            "k7-duplicate-joint-names",
            7,
            ["info", "{s}", "--json"],
            lambda d: ri.synth(d, names=["panda_joint1"] * 7),
            "either",
        )
    )
    cs.append(_case("k7-joint-stamps-backwards", 7, ["info", "{s}", "--json"], _joints_backwards, "either"))
    cs.append(
        _case(
            "k7-two-frames-same-stamp",
            7,
            ["info", "{s}", "--json"],
            lambda d: ri.synth(d, depth_stamps=[0.02, 0.12, 0.12, 0.22]),
            "either",
        )
    )
    cs.append(
        _case(
            "k7-fx-inf",
            7,
            ["info", "{s}"],
            lambda d: ri.synth(d, intrinsics=ri.intrinsics(fx=float("inf"))),
            "either",
        )
    )
    cs.append(
        _case(
            "k7-distortion-unknown",
            7,
            ["info", "{s}", "--json"],
            lambda d: ri.synth(
                d, intrinsics=ri.intrinsics(distortion_model="fisheye9", d=(0.3, 0.1, 0, 0, 0))
            ),
            "either",
        )
    )
    return cs


def kind7() -> list[Case]:
    return _part1() + _part2() + _part3() + _part4() + _part5()
