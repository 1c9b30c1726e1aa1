"""bench_reliability's cases: kind1 of reliability_cases (split into parts of at most 80 lines)."""

from __future__ import annotations

from pathlib import Path
from typing import TYPE_CHECKING, Any

from bench import reliability_inputs as ri

if TYPE_CHECKING:
    from bench.bench_reliability import Case

from bench.reliability_cases import (
    _alias_bomb,
    _big_metadata,
    _case,
    _chunk_size_bomb,
    _info_frames,
    _kitchen_scene,
    _mesh_scene_ply_bomb,
    _record_frames,
)


def _part1() -> list[Case]:
    cs: list[Case] = []
    plan = ["plan", "{k}", "--workdir", "{w}"]
    for h in (21, 37, 250, 99_999, 10**15):
        cs.append(_case(f"k1-plan-horizon-{h}", 1, [*plan, "--horizon", str(h)], ri.kitchen, "error"))
    for n in (100_001, 3 * 10**6, 2**45):
        cs.append(
            _case(
                f"k1-plan-samples-{n}",
                1,
                [*plan, "--method", "sample", "--samples", str(n)],
                ri.kitchen,
                "error",
            )
        )
    for n, h in ((99_000, 20), (60_000, 17), (50_001, 20)):
        args = [*plan, "--method", "sample", "--samples", str(n), "--horizon", str(h)]
        cs.append(_case(f"k1-plan-steps-{n}x{h}", 1, args, ri.kitchen, "error"))
    cs.append(
        _case(
            "k1-plan-horizon-raised-120",
            1,
            [*plan, "--horizon", "120"],
            ri.kitchen,
            "error",
            env={"OCCLUGRASP_MAX_HORIZON": "500"},
        )
    )
    cs.append(
        _case(
            "k1-plan-horizon-raised-sample",
            1,
            [*plan, "--method", "sample", "--samples", "50", "--horizon", "100000"],
            ri.kitchen,
            "error",
            env={"OCCLUGRASP_MAX_HORIZON": "1e9"},
        )
    )
    return cs


def _part2() -> list[Case]:
    cs: list[Case] = []
    plan = ["plan", "{k}", "--workdir", "{w}"]
    fuse = ["fuse", "{k}", "--workdir", "{w}"]
    for var, val in (
        ("OCCLUGRASP_MAX_SAMPLES", "nan"),
        ("OCCLUGRASP_MAX_SAMPLES", "-3"),
        ("OCCLUGRASP_MAX_HORIZON", "0"),
        ("OCCLUGRASP_MAX_HORIZON", "1e400"),
        ("OCCLUGRASP_MAX_MAP_GIB", "nan"),
        ("OCCLUGRASP_MAX_FRAMES", "twelve"),
    ):
        cmd = (
            [*plan, "--method", "sample", "--samples", "20"]
            if "MAP" not in var and "FRAMES" not in var
            else ["fuse", "{k}", "--workdir", "{w}"]
        )
        if "FRAMES" in var:
            cmd = ["sim", "record", "--scene", "{s}", "--out", "{d}/rec"]
            cs.append(
                _case(
                    f"k1-env-{var}-{val}",
                    1,
                    cmd,
                    lambda d: ri.scene(d, lambda s: None),
                    "error",
                    env={var: val},
                    absent=("rec",),
                )
            )
            continue
        cs.append(_case(f"k1-env-{var}-{val}", 1, cmd, ri.kitchen, "error", env={var: val}))
    for v in ("0.0002", "1e-7", "5e-324"):
        cs.append(
            _case(f"k1-fuse-voxel-{v}", 1, [*fuse, "--voxel-size", v], ri.kitchen, "error", quick=v == "1e-7")
        )
    return cs


def _part3() -> list[Case]:
    cs: list[Case] = []
    fuse = ["fuse", "{k}", "--workdir", "{w}"]
    run = ["run", "--robot", "sim:kitchen", "--out", "{d}/run", "--dry-run"]
    for b, v in (
        ("-300,-300,-300,300,300,300", "0.05"),
        ("-999,-999,-1,999,999,1", "0.5"),
        ("0,0,0,1e6,1,1", "1"),
    ):
        cs.append(
            _case(
                f"k1-fuse-bounds-{b[:8]}-{v}",
                1,
                [*fuse, "--bounds", b, "--voxel-size", v],
                ri.kitchen,
                "error",
            )
        )
    cs.append(
        _case(
            "k1-fuse-bounds-huge-default-voxel",
            1,
            [*fuse, "--bounds", "-400,-400,-400,400,400,400"],
            ri.kitchen,
            "either",
        )
    )
    for extra in (
        ["--horizon", "400"],
        ["--method", "sample", "--samples", "10000000000"],
        ["--voxel-size", "1e-5"],
        ["--bounds", "-50,-50,-50,50,50,50", "--voxel-size", "0.01"],
        ["--method", "sample", "--samples", "90000", "--horizon", "19"],
    ):
        cs.append(_case(f"k1-run-{'-'.join(extra)[:40]}", 1, [*run, *extra], None, "error", absent=("run",)))
    return cs


def _part4() -> list[Case]:
    cs: list[Case] = []
    rec = ["sim", "record", "--scene", "{s}", "--out", "{d}/rec"]
    for w, h in ((2049, 2048), (4096, 4096), (1, 10**7), (100_000, 100)):
        cs.append(
            _case(
                f"k1-scene-camera-{w}x{h}",
                1,
                rec,
                lambda d, w=w, h=h: ri.scene(
                    d, lambda s: s["camera"].update(width=w, height=h, cx=w / 2, cy=h / 2)
                ),
                "error",
                absent=("rec",),
            )
        )
    for hz in (1001, 50_000, 1e300):
        cs.append(
            _case(
                f"k1-scene-rate-{hz}",
                1,
                rec,
                lambda d, hz=hz: ri.scene(d, lambda s: s["camera"].update(rate_hz=hz)),
                "error",
                absent=("rec",),
            )
        )
    return cs


def _part5() -> list[Case]:
    cs: list[Case] = []
    rec = ["sim", "record", "--scene", "{s}", "--out", "{d}/rec"]
    part = {"shape": "box", "size": [0.01, 0.01, 0.01], "xyz": [0, 0, 0]}
    for n in (201, 700):
        cs.append(
            _case(
                f"k1-scene-{n}-clutter",
                1,
                rec,
                lambda d, n=n: ri.scene(
                    d,
                    lambda s: s["objects"].extend(
                        {
                            "name": f"c{i}",
                            "role": "clutter",
                            "shape": "box",
                            "size": [0.01] * 3,
                            "xyz": [3.0 + 0.1 * i, 2.0, 0.0],
                        }
                        for i in range(n)
                    ),
                ),
                "error",
                absent=("rec",),
            )
        )
    cs.append(
        _case(
            "k1-scene-1500-parts-one-object",
            1,
            rec,
            lambda d: ri.scene(
                d,
                lambda s: s["objects"].append(
                    {"name": "heap", "role": "clutter", "xyz": [0.3, 0.3, 0], "parts": [part] * 1500}
                ),
            ),
            "error",
            absent=("rec",),
        )
    )
    return cs


def _part6() -> list[Case]:
    cs: list[Case] = []
    rec = ["sim", "record", "--scene", "{s}", "--out", "{d}/rec"]
    rec_ok = ["sim", "record", "--scene", "{d}/scene.json", "--motion", "{s}", "--out", "{d}/rec"]

    def with_motion(doc: Any) -> Any:
        def build(d: Path) -> Path:
            ri.scene(d, lambda s: None)
            return ri.motion(d, doc)

        return build

    far = [ri.START, [2.5, *ri.START[1:]]]
    cases_m = {
        "waypoints-12000": {"waypoints": [ri.START] * 12000},
        "far-back-and-forth-800": {"waypoints": far * 400, "speed": 0.05},
        "speed-1e-5": {"waypoints": far, "speed": 1e-5},
        "hold-2e4-s": {"waypoints": [ri.START, ri.START], "hold_s": [0, 2e4]},
        "hold-many": {"waypoints": [ri.START] * 50, "hold_s": [60] * 50},
    }
    cs.append(
        _case("k1-scene-mesh-ply-1e12-vertices", 1, rec, _mesh_scene_ply_bomb, "error", absent=("rec",))
    )
    for name, doc in cases_m.items():
        cs.append(_case(f"k1-motion-{name}", 1, rec_ok, with_motion(doc), "error", absent=("rec",)))
    for hz in (1000, 600):
        cs.append(
            _case(
                f"k1-record-sweep-{hz}hz-640x480",
                1,
                ["sim", "record", "--scene", "{s}", "--out", "{d}/rec"],
                lambda d, hz=hz: _kitchen_scene(d, rate_hz=hz),
                "either",
                check=_record_frames,
                absent=("rec",),
                quick=hz == 1000,
            )
        )
    cs.append(
        _case(
            "k1-record-hold-999hz",
            1,
            ["sim", "record", "--scene", "{s}", "--motion", "hold", "--out", "{d}/rec"],
            lambda d: _kitchen_scene(d, rate_hz=999),
            "either",
            check=_record_frames,
            absent=("rec",),
        )
    )
    for val in ("1e9", "5000"):
        cs.append(
            _case(
                f"k1-serve-rate-{val}",
                1,
                ["sim", "serve", "--scene", "kitchen", "--port", "0", "--rate-hz", val],
                None,
                "error",
            )
        )
    return cs


def _part7() -> list[Case]:
    cs: list[Case] = []
    for extra in (
        ["--trials", "1000000000"],
        ["--methods", "sample:1000000000"],
        ["--jobs", "100000"],
        ["--trials", "60000", "--methods", "sample:10,optimize"],
    ):
        cs.append(
            _case(
                f"k1-trials-{'-'.join(extra)[:40]}",
                1,
                ["sim", "trials", "--scenes", "kitchen", "--methods", "sample:10", *extra, "--out", "{d}/t"],
                None,
                "error",
            )
        )
    cs.append(
        _case(
            "k1-session-camera-info-1e5-squared",
            1,
            ["info", "{s}"],
            lambda d: ri.synth(d, intrinsics=ri.intrinsics(width=100_000, height=100_000)),
            "either",
            quick=True,
        )
    )
    cs.append(
        _case(
            "k1-session-image-header-1e5-squared",
            1,
            ["fuse", "{s}", "--workdir", "{d}/w2"],
            lambda d: ri.synth(
                d,
                extra=lambda w: ri.write_raw_depth(
                    w, ri.T0 + 250_000_000, width=100_000, height=100_000, step=200_000
                ),
            ),
            "either",
        )
    )
    return cs


def _part8() -> list[Case]:
    cs: list[Case] = []
    cs.append(
        _case(
            "k1-metadata-alias-bomb",
            1,
            ["info", "{s}", "--json"],
            _alias_bomb,
            "either",
            check=_info_frames(6),
            stated=True,
        )
    )
    cs.append(
        _case(
            "k1-metadata-alias-bomb-in-topics",
            1,
            ["info", "{s}", "--json"],
            lambda d: _alias_bomb(d, "topics_with_message_count"),
            "either",
            check=_info_frames(6),
        )
    )
    cs.append(_case("k1-metadata-60-mib", 1, ["info", "{s}"], _big_metadata, "either"))
    cs.append(_case("k1-chunk-uncompressed-size-2e60", 1, ["info", "{s}"], _chunk_size_bomb, "either"))
    return cs


def kind1() -> list[Case]:
    return _part1() + _part2() + _part3() + _part4() + _part5() + _part6() + _part7() + _part8()
