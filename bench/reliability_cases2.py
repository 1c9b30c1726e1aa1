"""bench_reliability's cases of kinds 4–7: user mistakes, special files, exit codes and messages,
damaged inputs. Fresh values throughout (none is an example of issue 15 or a tests/corpus case)."""

from __future__ import annotations

from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np

from bench import reliability_inputs as ri

if TYPE_CHECKING:
    from bench.bench_reliability import Case, Outcome


def _case(*a: Any, **k: Any) -> Case:
    from bench.bench_reliability import Case

    return Case(*a, **k)


REC = ["sim", "record", "--scene", "{s}", "--out", "{d}/rec"]
RUN = ["run", "--robot", "sim:kitchen", "--out", "{d}/run", "--dry-run"]


def _scene_edit(edit: Any) -> Any:
    return lambda d: ri.scene(d, edit)


# -- kind 4: user mistakes that must not be internal errors ------------------------------------


def _options() -> list[Case]:
    cs: list[Case] = []
    opts = {
        "fuse": [("--pose-tolerance", v) for v in ("-1", "nan", "1e308", "0")]
        + [("--voxel-size", v) for v in ("nan", "-0.01", "inf", "0")]
        + [("--truncation", v) for v in ("nan", "0", "-1", "inf")]
        + [
            ("--bounds", v)
            for v in (
                "1,2,3",
                "a,b,c,d,e,f",
                "1,1,1,0,0,0",
                "0,0,0,1,1,1,1",
                "nan,0,0,1,1,1",
                "0,0,0,inf,1,1",
                "",
                ",,,,,",
            )
        ]
        + [("--max-frames", v) for v in ("0", "-4")],
        "frontiers": [("--regions", v) for v in ("0", "-2", "1000000000000000000000")]
        + [("--camera-from", v) for v in ("-1", "999", "abc", "1.5", "")],
        "plan": [("--horizon", v) for v in ("0", "-5")]
        + [("--samples", v) for v in ("0", "-9")]
        + [("--seed", v) for v in ("-7", str(-(2**70)))]
        + [("--regions", v) for v in ("0",)],
        "grasp": [("--handle", v) for v in ("h999", "x", "", "h-1")]
        + [("--seed", v) for v in ("-2", "-1" + "0" * 30)],
    }
    for cmd, pairs in opts.items():
        for flag, val in pairs:
            cs.append(
                _case(
                    f"k4-{cmd}{flag}={val[:24]}",
                    4,
                    [cmd, "{k}", "--workdir", "{w}", flag, val],
                    ri.kitchen,
                    "either" if cmd == "grasp" or val.startswith("1000") else "error",
                    check=_stated_any("handle|grasp") if cmd == "grasp" else None,
                    quick=val == "nan",
                )
            )
    return cs


def _stated_any(pattern: str) -> Any:
    def check(o: Outcome) -> str | None:
        import re

        return None if re.search(pattern, o.out + o.err, re.I) else f"does not say /{pattern}/"

    return check


def _metadata() -> list[Case]:
    cs: list[Case] = []
    edits: dict[str, Any] = {
        "paths-list-of-int": lambda m: m.update(relative_file_paths=[5]),
        "paths-list-of-null": lambda m: m.update(relative_file_paths=[None]),
        "paths-a-mapping": lambda m: m.update(relative_file_paths={"a": 1}),
        "paths-absent": lambda m: m.pop("relative_file_paths"),
        "paths-nested": lambda m: m.update(relative_file_paths=[["s_0.mcap"]]),
        "topics-a-string": lambda m: m.update(topics_with_message_count="x"),
        "topics-entries-garbage": lambda m: m.update(
            topics_with_message_count=[1, None, {"topic_metadata": 5}]
        ),
        "version-a-string": lambda m: m.update(version="abc"),
        "message-count-negative": lambda m: m.update(message_count=-5),
        "files-garbage": lambda m: m.update(files=[{"path": 3, "starting_time": "x"}]),
        "duration-negative": lambda m: m.update(duration={"nanoseconds": -(10**30)}),
        "path-absolute-elsewhere": lambda m: m.update(relative_file_paths=["/etc/passwd"]),
        "path-dotdot": lambda m: m.update(relative_file_paths=["../../../../etc/hostname"]),
        "path-empty-string": lambda m: m.update(relative_file_paths=[""]),
    }
    for name, edit in edits.items():
        cs.append(
            _case(
                f"k4-metadata-{name}",
                4,
                ["info", "{s}"],
                lambda d, e=edit: ri.edit_metadata(ri.synth(d), e),
                "either",
            )
        )
    texts: dict[str, str | bytes] = {
        "a-list": "- 1\n- 2\n",
        "a-scalar": "42\n",
        "bad-syntax": "rosbag2_bagfile_information: [\n",
        "tabs": "rosbag2_bagfile_information:\n\tversion: 5\n",
        "binary": bytes(range(256)),
        "empty": "",
        "no-info-key": "other: 1\n",
        "info-null": "rosbag2_bagfile_information:\n",
        "python-tag": "rosbag2_bagfile_information: !!python/object/apply:os.system ['true']\n",
        "latin1": "rosbag2_bagfile_information: {version: 5, x: '\xe9'}\n".encode("latin-1"),
    }
    for name, text in texts.items():
        cs.append(
            _case(
                f"k4-metadata-text-{name}",
                4,
                ["info", "{s}"],
                lambda d, t=text: _set_metadata(ri.synth(d), t),
                "either",
            )
        )
    return cs


def _set_metadata(path: Path, text: str | bytes) -> Path:
    p = path / "metadata.yaml"
    if isinstance(text, bytes):
        p.write_bytes(text)
    else:
        p.write_text(text)
    return path


def _scenes() -> list[Case]:
    cs: list[Case] = []
    edits: dict[str, Any] = {
        "role-unknown": lambda s: s["objects"][1].update(role="villain"),
        "name-missing": lambda s: s["objects"][1].pop("name"),
        "names-duplicate": lambda s: s["objects"][2].update(name="wall"),
        "size-negative": lambda s: s["objects"][1].update(size=[-0.1, 0.4, 0.3]),
        "size-a-dict": lambda s: s["objects"][1].update(size={"x": 1}),
        "xyz-two-numbers": lambda s: s["objects"][1].update(xyz=[0.7, 0]),
        "xyz-null": lambda s: s["objects"][1].update(xyz=None),
        "objects-empty": lambda s: s.update(objects=[]),
        "object-not-a-dict": lambda s: s["objects"].append(5),
        "camera-missing": lambda s: s.pop("camera"),
        "camera-a-list": lambda s: s.update(camera=[1, 2]),
        "fx-zero": lambda s: s["camera"].update(fx=0),
        "fx-negative": lambda s: s["camera"].update(fx=-131.25),
        "min-over-max-range": lambda s: s["camera"].update(min_range=2.0, max_range=1.0),
        "noise-unknown": lambda s: s["camera"].update(noise="gaussian"),
        "dropout-2": lambda s: s["camera"].update(dropout=2.0),
        "robot-unknown": lambda s: s.update(robot="ur5"),
        "robot-a-number": lambda s: s.update(robot=7),
        "start-joints-six": lambda s: s.update(start_joints=ri.START[:6]),
        "start-joints-beyond-limits": lambda s: s.update(start_joints=[5.0] * 7),
        "start-joints-strings": lambda s: s.update(start_joints=["a"] * 7),
        "mount-parent-unknown": lambda s: s["mount"].update(parent="nope_link"),
        "mount-quat-three": lambda s: s["mount"].update(quat_xyzw=[0, 0, 1]),
        "schema-wrong": lambda s: s.update(schema="occlugrasp/scene/99"),
        "schema-missing": lambda s: s.pop("schema"),
        "perturb-negative": lambda s: s["perturb"].update(xyz=-0.1),
        "perturb-a-string": lambda s: s.update(perturb="lots"),
        "cylinder-radius-zero": lambda s: s["objects"][2]["parts"][0].update(radius=0),
        "part-shape-unknown": lambda s: s["objects"][2]["parts"][0].update(shape="torus"),
        "mesh-path-missing": lambda s: s["objects"].append(
            {"name": "m", "role": "clutter", "shape": "mesh", "path": "nope.ply", "xyz": [0.3, 0.3, 0]}
        ),
        "mesh-path-outside": lambda s: s["objects"].append(
            {"name": "m", "role": "clutter", "shape": "mesh", "path": "/etc/passwd", "xyz": [0.3, 0.3, 0]}
        ),
        "graspable-off-table": lambda s: s["objects"][2].update(xyz=[5.0, 5.0, 0.0]),
        "graspable-inside-wall": lambda s: s["objects"][2].update(xyz=[0.7, 0.0, 0.0]),
        "xyz-strings": lambda s: s["objects"][1].update(xyz=["a", "b", "c"]),
        "rate-zero": lambda s: s["camera"].update(rate_hz=0),
        "width-bool": lambda s: s["camera"].update(width=True),
    }
    for name, edit in edits.items():
        cs.append(
            _case(
                f"k4-scene-{name}",
                4,
                REC,
                _scene_edit(edit),
                "either",
                check=_recorded,
                absent=("rec",),
                quick=name == "size-a-dict",
            )
        )
    for name, text in {
        "infinity-literal": '{"camera": {"fx": Infinity}}',
        "nan-in-size": None,
        "trailing-garbage": "{} x",
        "bom": "\ufeff{}",
        "a-string": '"kitchen"',
    }.items():
        if text is None:
            build = lambda d: ri.scene_text(d, ri.SCENE_OK.read_text().replace("0.04", "NaN", 1))  # noqa: E731
        else:
            build = lambda d, t=text: ri.scene_text(d, t)  # noqa: E731
        cs.append(_case(f"k4-scene-text-{name}", 4, REC, build, "error", absent=("rec",)))
    cs.append(
        _case(
            "k4-scene-builtin-typo",
            4,
            ["sim", "record", "--scene", "kitchn", "--out", "{d}/rec"],
            None,
            "error",
            absent=("rec",),
        )
    )
    return cs


def _recorded(o: Outcome) -> str | None:
    return None if (o.d / "rec" / "metadata.yaml").is_file() else "no session written"


def _motions() -> list[Case]:
    cs: list[Case] = []
    rec = ["sim", "record", "--scene", "{d}/scene.json", "--motion", "{s}", "--out", "{d}/rec"]
    docs: dict[str, Any] = {
        "waypoints-empty": {"waypoints": []},
        "waypoints-a-dict": {"waypoints": {"a": ri.START}},
        "six-joints": {"waypoints": [ri.START[:6], ri.START[:6]]},
        "beyond-limits": {"waypoints": [ri.START, [9.0] * 7]},
        "speed-zero": {"waypoints": [ri.START, ri.START], "speed": 0},
        "speed-negative": {"waypoints": [ri.START, ri.START], "speed": -1},
        "speed-nan": '{"waypoints": [[0,-1.2,0,-2.9,0,2.7,0.785],[0,-1.2,0,-2.9,0,2.7,0.785]], "speed": NaN}',
        "hold-negative": {"waypoints": [ri.START, ri.START], "hold_s": [0, -1]},
        "hold-too-long-list": {"waypoints": [ri.START, ri.START], "hold_s": [0] * 9},
        "a-list": [ri.START],
        "unknown-key": {"waypoints": [ri.START, ri.START], "sped": 0.05},
        "not-json": "waypoints: [1]",
        "waypoint-null": {"waypoints": [ri.START, None]},
    }

    def build(doc: Any) -> Any:
        def b(d: Path) -> Path:
            ri.scene(d, lambda s: None)
            return ri.motion(d, doc)

        return b

    for name, doc in docs.items():
        cs.append(_case(f"k4-motion-{name}", 4, rec, build(doc), "either", check=_recorded, absent=("rec",)))
    cs.append(
        _case(
            "k4-motion-name-typo",
            4,
            ["sim", "record", "--scene", "{s}", "--motion", "sweeep", "--out", "{d}/rec"],
            lambda d: ri.scene(d, lambda s: None),
            "error",
            absent=("rec",),
        )
    )
    return cs


def _wave2() -> list[Case]:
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
    for name, (build, args) in rep.items():
        cs.append(_case(f"k4-report-{name}", 4, args, build, "either", check=_stated_any("report")))
    return cs


def kind4() -> list[Case]:
    return _options() + _metadata() + _scenes() + _motions() + _wave2()


# -- kind 5: special files ----------------------------------------------------------------------


def kind5() -> list[Case]:
    cs: list[Case] = []
    positions: dict[str, tuple[Any, list[str]]] = {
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
    kinds = ("fifo", "socket", "zero", "urandom", "loop", "dangling", "folder", "empty", "proc")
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


# -- kind 6: exit codes and messages ------------------------------------------------------------


def kind6() -> list[Case]:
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
    for name, args in usage.items():
        cs.append(_case(f"k6-usage-{name}", 6, args, ri.kitchen, "error", quick=name == "bad-choice"))
    fuse = ["fuse", "{k}", "--workdir", "{w}"]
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
    fs = ["fuse", "{s}", "--workdir", "{d}/w2"]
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


def _broken_pipe(case: Case, d: Path, args: list[str]) -> Outcome:
    """``occlugrasp info ... | head -c 10``: the reader goes away early."""
    import subprocess
    import sys
    import time

    from bench.bench_reliability import Outcome

    t = time.perf_counter()
    sh = f"{sys.executable} -m occlugrasp_cli info k | head -c 10 >/dev/null; exit ${{PIPESTATUS[0]}}"
    p = subprocess.run(
        ["bash", "-c", sh],
        cwd=d,
        capture_output=True,
        text=True,
        timeout=30,
        env={**__import__("os").environ, "PYTHONPATH": str(ri.ROOT)},
    )
    return Outcome(
        p.returncode,
        p.stdout,
        p.stderr + ("\nwarning: (pipe closed)" if p.returncode == 0 else ""),
        time.perf_counter() - t,
        d,
    )


# -- kind 7: damaged but accepted ---------------------------------------------------------------


def kind7() -> list[Case]:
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


def _frames(n: int) -> Any:
    def check(o: Outcome) -> str | None:
        doc = o.json()
        got = doc["depth"]["frames"] if isinstance(doc, dict) else None
        return None if got == n else f"{got} frames, not {n}"

    return check


def _intrinsics_change(d: Path) -> Path:
    return ri.synth(
        d,
        extra=lambda w: w.write_camera_info(
            ri.intrinsics(fx=200.0, fy=200.0), ri.CAMERA_FRAME, ri.T0 + 260_000_000
        ),
    )  # type: ignore[arg-type]


def _dims_change(d: Path) -> Path:
    return ri.synth(d, depth=lambda k, img: img if k % 2 == 0 else np.ones((120, 160), np.float32))


def _joints_backwards(d: Path) -> Path:
    def extra(w: Any) -> None:
        for t in (0.3, 0.1, 0.2):
            w.write_joints(ri.JOINTS, ri.START, ri.T0 + int(t * 1e9) + 1_000_000)

    return ri.synth(d, extra=extra)
