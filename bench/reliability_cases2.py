"""bench_reliability's kinds 4–7 (user mistakes, special files, exit codes and messages, damaged
inputs): kind 4's option, metadata, scene and motion cases here, the rest in
:mod:`bench.reliability_k4` to ``_k7`` with the checks and builders of this module. Fresh values
throughout (none is an example of issue 15 or a tests/corpus case)."""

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
    from bench.reliability_k4 import wave2 as cases

    return cases()


def kind4() -> list[Case]:
    return _options() + _metadata() + _scenes() + _motions() + _wave2()


# -- kind 5: special files ----------------------------------------------------------------------


def kind5() -> list[Case]:
    from bench.reliability_k5 import kind5 as cases

    return cases()


# -- kind 6: exit codes and messages ------------------------------------------------------------


def kind6() -> list[Case]:
    from bench.reliability_k6 import kind6 as cases

    return cases()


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
    from bench.reliability_k7 import kind7 as cases

    return cases()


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
