"""bench_reliability's cases: kind2 of reliability_cases (split into parts of at most 80 lines)."""

from __future__ import annotations

from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np

from bench import reliability_inputs as ri

if TYPE_CHECKING:
    from bench.bench_reliability import Case

from bench.reliability_cases import (
    _case,
    _depth_other_frame,
    _moving,
    _short_positions,
    _skipped_said,
    _tf_one_pose,
)


def _part1() -> list[Case]:
    cs: list[Case] = []
    info = ["info", "{s}"]
    fuse = ["fuse", "{s}", "--workdir", "{d}/w2"]
    names = {
        "joint-names-renamed": [f"joint{i}" for i in range(1, 8)],
        "joint-names-fr3": [f"fr3_joint{i}" for i in range(1, 8)],
        "joint-names-upper": [f"PANDA_JOINT{i}" for i in range(1, 8)],
        "joint-names-six": [f"panda_joint{i}" for i in range(1, 7)] + ["gripper"],
    }
    for name, ns in names.items():
        for cmd, tag in ((info, "info"), (fuse, "fuse")):
            cs.append(
                _case(
                    f"k2-{name}-{tag}",
                    2,
                    cmd,
                    lambda d, ns=ns: ri.synth(d, names=ns),
                    "either",
                    check=_moving if tag == "fuse" else None,
                    quick=name == "joint-names-fr3",
                )
            )
    for off in (3.0, 0.4, -60.0):
        cs.append(
            _case(
                f"k2-joints-offset-{off}s",
                2,
                fuse,
                lambda d, off=off: ri.synth(d, joint_offset_s=off),
                "either",
                check=_skipped_said,
                stated=True,
            )
        )
    for parent in ("nonexistent_link", "world", "panda_link0"):
        cs.append(
            _case(
                f"k2-mount-parent-{parent}",
                2,
                fuse,
                lambda d, p=parent: ri.synth(d, mount_parent=p),
                "either",
                check=_moving,
            )
        )
    cs.append(_case("k2-no-mount-with-joints", 2, info, lambda d: ri.synth(d, mount=False), "either"))
    return cs


def _part2() -> list[Case]:
    cs: list[Case] = []
    info = ["info", "{s}"]
    fuse = ["fuse", "{s}", "--workdir", "{d}/w2"]
    for robot in ("pr2",):
        cs.append(
            _case(
                f"k2-robot-{robot}-on-synth-fuse",
                2,
                [*fuse, "--robot", robot],
                lambda d: ri.synth(d),
                "either",
                check=_moving,
            )
        )
        cs.append(
            _case(
                f"k2-robot-{robot}-on-kitchen",
                2,
                ["fuse", "{k}", "--workdir", "{d}/w2", "--robot", robot],
                ri.kitchen,
                "either",
                check=_moving,
            )
        )
    cs.append(
        _case(
            "k2-robot-urdf-garbage",
            2,
            [*info, "--robot", "{d}/r.urdf"],
            lambda d: (Path(d, "r.urdf").write_text("<robot name='x'><link name='a'/>"), ri.synth(d))[1],
            "error",
        )
    )
    return cs


def _part3() -> list[Case]:
    cs: list[Case] = []
    info = ["info", "{s}"]
    fuse = ["fuse", "{s}", "--workdir", "{d}/w2"]
    cs.append(
        _case(
            "k2-description-garbage",
            2,
            info,
            lambda d: ri.synth(
                d, description=False, extra=lambda w: w.write_robot_description("<not-a-robot>", ri.T0)
            ),
            "either",
        )
    )
    cs.append(
        _case(
            "k2-no-description-no-robot",
            2,
            fuse,
            lambda d: ri.synth(d, description=False),
            "either",
            check=_moving,
        )
    )
    cs.append(
        _case(
            "k2-world-frame-is-camera",
            2,
            [*fuse, "--world-frame", ri.CAMERA_FRAME],
            lambda d: ri.synth(d),
            "either",
            check=_moving,
        )
    )
    cs.append(
        _case(
            "k2-world-frame-nonexistent", 2, [*info, "--world-frame", "nope"], lambda d: ri.synth(d), "either"
        )
    )
    return cs


def _part4() -> list[Case]:
    cs: list[Case] = []
    info = ["info", "{s}"]
    fuse = ["fuse", "{s}", "--workdir", "{d}/w2"]
    cs.append(
        _case(
            "k2-joints-in-degrees",
            2,
            fuse,
            lambda d: ri.synth(d, joint_scale=np.degrees),
            "either",
            check=_moving,
        )
    )
    cs.append(
        _case(
            "k2-one-joint-nan",
            2,
            fuse,
            lambda d: ri.synth(d, joint_scale=lambda q: np.where(np.arange(7) == 3, np.nan, q)),
            "either",
            check=_moving,
        )
    )
    cs.append(
        _case(
            "k2-joints-topic-is-tf",
            2,
            [*info, "--joints-topic", "/tf_static"],
            lambda d: ri.synth(d),
            "error",
        )
    )
    cs.append(
        _case(
            "k2-depth-topic-is-joints",
            2,
            [*info, "--depth-topic", "/joint_states"],
            lambda d: ri.synth(d),
            "error",
        )
    )
    return cs


def _part5() -> list[Case]:
    cs: list[Case] = []
    info = ["info", "{s}"]
    fuse = ["fuse", "{s}", "--workdir", "{d}/w2"]
    cs.append(
        _case(
            "k2-camera-info-topic-missing",
            2,
            [*info, "--camera-info-topic", "/nope"],
            lambda d: ri.synth(d),
            "error",
        )
    )
    cs.append(_case("k2-depth-frame-id-other", 2, fuse, _depth_other_frame, "either", check=_moving))
    cs.append(
        _case(
            "k2-two-mounts-disagree",
            2,
            fuse,
            lambda d: ri.synth(
                d, extra=lambda w: w.write_tf_static([("panda_link7", ri.CAMERA_FRAME, ri.MOUNT)], ri.T0 + 5)
            ),
            "either",
            check=_moving,
        )
    )
    cs.append(
        _case(
            "k2-mount-1000-m",
            2,
            fuse,
            lambda d: ri.synth(
                d, mount=False, extra=lambda w: ri.write_raw_mount(w, [1000.0, 0, 0], [0, 0, 0, 1])
            ),
            "either",
        )
    )
    return cs


def _part6() -> list[Case]:
    cs: list[Case] = []
    info = ["info", "{s}"]
    fuse = ["fuse", "{s}", "--workdir", "{d}/w2"]
    cs.append(
        _case(
            "k2-mount-quat-nan",
            2,
            info,
            lambda d: ri.synth(
                d, mount=False, extra=lambda w: ri.write_raw_mount(w, [0, 0, 0.05], [float("nan"), 0, 0, 1])
            ),
            "either",
        )
    )
    cs.append(
        _case(
            "k2-mount-quat-1e200",
            2,
            info,
            lambda d: ri.synth(
                d, mount=False, extra=lambda w: ri.write_raw_mount(w, [0, 0, 0.05], [1e200, 0, 0, 1e200])
            ),
            "either",
        )
    )
    cs.append(
        _case(
            "k2-mount-translation-inf",
            2,
            info,
            lambda d: ri.synth(
                d, mount=False, extra=lambda w: ri.write_raw_mount(w, [float("inf"), 0, 0], [0, 0, 0, 1])
            ),
            "either",
        )
    )
    cs.append(_case("k2-joint-positions-short", 2, fuse, _short_positions, "either", check=_moving))
    cs.append(_case("k2-tf-only-one-pose", 2, fuse, _tf_one_pose, "either", check=_skipped_said, stated=True))
    return cs


def kind2() -> list[Case]:
    return _part1() + _part2() + _part3() + _part4() + _part5() + _part6()
