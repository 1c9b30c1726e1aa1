"""bench_reliability's cases of kinds 1–3 (exhausting inputs, silently wrong poses, cache and swap);
:mod:`bench.reliability_cases2` holds kinds 4–7. Each family is a loop over fresh values: none is
an example of issue 15 or a case of tests/corpus."""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np

from bench import reliability_inputs as ri

if TYPE_CHECKING:
    from bench.bench_reliability import Case, Outcome


def _case(*a: Any, **k: Any) -> Case:
    from bench.bench_reliability import Case

    if a[1] == 3:
        k.setdefault("stated", True)
    return Case(*a, **k)


def _kitchen_scene(d: Path, **camera: Any) -> Path:
    """The built-in kitchen scene as a file, its camera changed."""
    doc = json.loads((ri.ROOT / "occlugrasp_cli" / "sim" / "scenes" / "kitchen.json").read_text())
    doc["camera"].update(camera)
    path = d / "kitchen-x.json"
    path.write_text(json.dumps(doc))
    return path


# -- kind 1: inputs that exhaust memory or time -------------------------------------------------


def kind1() -> list[Case]:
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
    fuse = ["fuse", "{k}", "--workdir", "{w}"]
    for v in ("0.0002", "1e-7", "5e-324"):
        cs.append(
            _case(f"k1-fuse-voxel-{v}", 1, [*fuse, "--voxel-size", v], ri.kitchen, "error", quick=v == "1e-7")
        )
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
    run = ["run", "--robot", "sim:kitchen", "--out", "{d}/run", "--dry-run"]
    for extra in (
        ["--horizon", "400"],
        ["--method", "sample", "--samples", "10000000000"],
        ["--voxel-size", "1e-5"],
        ["--bounds", "-50,-50,-50,50,50,50", "--voxel-size", "0.01"],
        ["--method", "sample", "--samples", "90000", "--horizon", "19"],
    ):
        cs.append(_case(f"k1-run-{'-'.join(extra)[:40]}", 1, [*run, *extra], None, "error", absent=("run",)))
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
    part = {"shape": "box", "size": [0.01, 0.01, 0.01], "xyz": [0, 0, 0]}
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
    cs.append(
        _case("k1-scene-mesh-ply-1e12-vertices", 1, rec, _mesh_scene_ply_bomb, "error", absent=("rec",))
    )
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
    for name, doc in cases_m.items():
        cs.append(_case(f"k1-motion-{name}", 1, rec_ok, with_motion(doc), "error", absent=("rec",)))
    # a very high rate sweep at the full camera size: frames × pixels, and the render time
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


def _record_frames(o: Outcome) -> str | None:
    return None if (o.d / "rec" / "metadata.yaml").is_file() else "no session written"


def _mesh_scene_ply_bomb(d: Path) -> Path:
    (d / "bomb.ply").write_text(
        "ply\nformat binary_little_endian 1.0\nelement vertex 1000000000000\nproperty float x\n"
        "property float y\nproperty float z\nelement face 1000000000000\n"
        "property list uchar int vertex_indices\nend_header\n" + "x" * 64
    )
    mesh = {"name": "bomb", "role": "clutter", "shape": "mesh", "path": "bomb.ply", "xyz": [0.3, 0.3, 0.0]}
    return ri.scene(d, lambda s: s["objects"].append(mesh))


def _info_frames(n: int) -> Any:
    def check(o: Outcome) -> str | None:
        doc = o.json()
        got = doc["depth"]["frames"] if isinstance(doc, dict) else None
        return None if got == n else f"{got} frames, not {n}"

    return check


def _alias_bomb(d: Path, key: str = "custom_data") -> Path:
    import yaml

    path = ri.synth(d)
    doc = yaml.safe_load((path / "metadata.yaml").read_text())
    doc["rosbag2_bagfile_information"][key] = "BOMB-HERE"
    text = yaml.safe_dump(doc).replace("BOMB-HERE", "*a11")
    bomb = "lol0: &a0 [x, x, x, x, x, x, x, x, x, x]\n" + "".join(
        f"lol{i}: &a{i} [*a{i - 1}, *a{i - 1}, *a{i - 1}, *a{i - 1}, *a{i - 1}, *a{i - 1}, *a{i - 1}, *a{i - 1}, *a{i - 1}]\n"
        for i in range(1, 12)
    )
    (path / "metadata.yaml").write_text(bomb + text)
    return path


def _big_metadata(d: Path) -> Path:
    path = ri.synth(d)
    with (path / "metadata.yaml").open("a") as f:
        f.write("# " + "x" * (60 << 20) + "\n")
    return path


def _chunk_size_bomb(d: Path) -> Path:
    path = ri.synth(d)
    mcap = ri.mcap_of(path)
    c = ri.chunks(mcap)[1]
    data = bytearray(mcap.read_bytes())
    at = c.chunk_start_offset + 9 + 16  # the chunk's uncompressed_size
    data[at : at + 8] = (2**60).to_bytes(8, "little")
    mcap.write_bytes(bytes(data))
    return path


# -- kind 2: silently wrong camera poses ---------------------------------------------------------


def _moving(o: Outcome, workdir: str = "w2") -> str | None:
    """A fused result whose camera moved, as the session's did, or whose output says it did not (or
    that frames were skipped for want of a pose)."""
    import re

    said = o.err + o.out
    if re.search(r"warning: .*(still|does not move|not move|static|same pose)", said, re.I):
        return None
    poses = o.d / workdir / "fuse" / "poses.npz"
    if not poses.is_file():
        return "no poses.npz"
    T = np.load(poses)["T_world_camera"]
    if len(T) < 2 and re.search(r"\d+ skipped", said):
        return None
    if len(T) < 2 or np.allclose(T, T[0], atol=1e-6):
        return f"all {len(T)} poses equal: the camera stood still, and nothing says so"
    return None


def _skipped_said(o: Outcome) -> str | None:
    """Frames skipped for want of a pose, counted in the output (DESIGN: skipped and counted)."""
    import re

    if not re.search(r"\d+ skipped: no ", o.err + o.out):
        return "the skipped frames are not counted in the output"
    return _moving(o)


def kind2() -> list[Case]:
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


def _depth_other_frame(d: Path) -> Path:
    return ri.synth(d, depth_frame="other_optical_frame")


def _short_positions(d: Path) -> Path:
    def extra(w: Any) -> None:
        for t in range(0, 700_000_000, 10_000_000):
            w.write_joints(ri.JOINTS, [0.1] * 5, ri.T0 + t + 3_000_000)

    return ri.synth(d, extra=extra)


def _tf_one_pose(d: Path) -> Path:
    def extra(w: Any) -> None:
        w.write_tf([("world", ri.CAMERA_FRAME, ri.MOUNT)], ri.T0 + 20_000_000)

    return ri.synth(d, joints=False, mount=False, description=False, extra=extra)


# -- kind 3: cache and atomic swap --------------------------------------------------------------


def _stated(pattern: str) -> Any:
    def check(o: Outcome) -> str | None:
        import re

        return None if re.search(pattern, o.out + o.err, re.I) else f"does not say /{pattern}/"

    return check


def _after(mutate: Any) -> Any:
    return lambda d: mutate(d)


def _write(rel: str, data: bytes | str) -> Any:
    def mutate(d: Path) -> None:
        p = d / rel
        if p.is_dir() and not p.is_symlink():
            import shutil

            shutil.rmtree(p)
        elif p.exists() or p.is_symlink():
            p.unlink()
        p.write_bytes(data if isinstance(data, bytes) else data.encode())

    return mutate


def _kill_during(sig: int, after_s: float) -> Any:
    """Start ``fuse --force``, send ``sig`` after ``after_s``, then run the given command."""

    def action(case: Case, d: Path, args: list[str]) -> Outcome:
        from bench.bench_reliability import _limits, cli

        env = {**os.environ, "PYTHONPATH": str(ri.ROOT)}
        p = subprocess.Popen(
            [
                sys.executable,
                "-m",
                "occlugrasp_cli",
                "fuse",
                "k",
                "--workdir",
                "w",
                "--force",
                "--voxel-size",
                "0.006",
            ],
            cwd=d,
            env=env,
            stdout=subprocess.DEVNULL,
            stderr=subprocess.DEVNULL,
            preexec_fn=_limits,
        )
        time.sleep(after_s)
        if p.poll() is None:
            os.killpg(p.pid, sig)
        p.wait()
        return cli(args, d)

    return action


def kind3() -> list[Case]:
    cs: list[Case] = []
    status = ["status", "{k}", "--workdir", "{w}"]
    fuse = ["fuse", "{k}", "--workdir", "{w}"]
    mcap = "k/kitchen_0.mcap"

    def append(d: Path) -> None:
        with (d / mcap).open("ab") as f:
            f.write(b"\0" * 16)

    def replace_other(d: Path) -> None:
        other = ri.synth(d / "o")
        (d / mcap).write_bytes(ri.mcap_of(other).read_bytes())

    for name, mutate in (("appended", append), ("replaced", replace_other)):
        cs.append(
            _case(
                f"k3-session-{name}-status",
                3,
                status,
                None,
                "either",
                check=_stated("stale"),
                work=True,
                cache="valid",
                before=mutate,
            )
        )
        cs.append(
            _case(
                f"k3-session-{name}-fuse",
                3,
                fuse,
                None,
                "either",
                work=True,
                cache="valid",
                before=mutate,
                check=_stated("fused|frames"),
            )
        )
    manifests: dict[str, bytes | str] = {
        "empty": "",
        "brace": "{",
        "list": "[]",
        "null": "null",
        "schema-int": '{"schema": 5}',
        "nested-90000": "[" * 90_000 + "]" * 90_000,
        "binary": bytes(range(256)) * 4,
        "outputs-a-string": json.dumps(
            {"schema": "occlugrasp/manifest/1", "stage": "fuse", "outputs": "x", "inputs": [], "params": 3}
        ),
        "utf16": '{"a": 1}'.encode("utf-16"),
        "huge-number": '{"seconds": 1' + "0" * 5000 + "}",
    }
    for name, text in manifests.items():
        cs.append(
            _case(
                f"k3-manifest-{name}-status",
                3,
                status,
                None,
                "either",
                check=_stated("stale|missing"),
                work=True,
                cache="valid",
                before=_write("w/fuse/manifest.json", text),
            )
        )
        cs.append(
            _case(
                f"k3-manifest-{name}-fuse",
                3,
                fuse,
                None,
                "either",
                check=_stated("fused"),
                work=True,
                cache="valid",
                before=_write("w/fuse/manifest.json", text),
                quick=name == "nested-90000",
            )
        )
    for art in ("tsdf.npz", "poses.npz", "summary.json", "surface.ply"):
        cs.append(
            _case(
                f"k3-artifact-{art}-truncated-frontiers",
                3,
                ["frontiers", "{k}", "--workdir", "{w}"],
                None,
                "either",
                check=_stated("extracted|regions"),
                work=True,
                cache="valid",
                before=_truncate_artifact(art),
            )
        )
    for kind in ("fifo", "zero", "folder", "dangling"):
        cs.append(
            _case(
                f"k3-artifact-tsdf-{kind}-frontiers",
                3,
                ["frontiers", "{k}", "--workdir", "{w}"],
                None,
                "either",
                check=_stated("extracted|regions"),
                work=True,
                cache="valid",
                before=lambda d, kind=kind: ri.special(kind, d / "w/fuse/tsdf.npz"),
            )
        )
        cs.append(
            _case(
                f"k3-manifest-{kind}-status",
                3,
                status,
                None,
                "either",
                check=_stated("stale|missing"),
                work=True,
                cache="valid",
                before=lambda d, kind=kind: ri.special(kind, d / "w/fuse/manifest.json"),
            )
        )
    cs.append(
        _case(
            "k3-fuse-dir-a-file",
            3,
            status,
            None,
            "either",
            check=_stated("stale|missing"),
            work=True,
            cache="valid",
            before=_write("w/fuse", "x"),
        )
    )
    for sig, t in (
        (signal.SIGKILL, 0.8),
        (signal.SIGKILL, 1.6),
        (signal.SIGKILL, 2.4),
        (signal.SIGKILL, 3.2),
        (signal.SIGKILL, 4.0),
        (signal.SIGINT, 1.5),
        (signal.SIGTERM, 2.5),
        (signal.SIGINT, 3.5),
    ):
        cs.append(
            _case(
                f"k3-kill-{sig.name}-{t}s-then-fuse",
                3,
                [*fuse, "--voxel-size", "0.006"],
                None,
                "either",
                check=_stated("fused|cached"),
                work=True,
                cache="valid",
                action=_kill_during(sig, t),
                quick=t == 2.4,
            )
        )
    cs.append(
        _case(
            "k3-old-folder-and-no-fuse",
            3,
            status,
            None,
            "either",
            check=_stated("up to date"),
            work=True,
            cache="intact",
            before=_half_swapped(keep_new=False),
        )
    )
    cs.append(
        _case(
            "k3-old-folder-and-fuse",
            3,
            status,
            None,
            "either",
            check=_stated("up to date"),
            work=True,
            cache="intact",
            before=_half_swapped(keep_new=True),
        )
    )
    cs.append(
        _case(
            "k3-dead-temp-folders-fuse",
            3,
            fuse,
            None,
            "either",
            check=_stated("cached|up to date|fused"),
            work=True,
            cache="intact",
            before=_dead_temps,
        )
    )
    cs.append(
        _case(
            "k3-workdir-in-session-twice",
            3,
            ["fuse", "."],
            None,
            "either",
            check=_stated("cached|up to date"),
            action=_twice_in(Path("k")),
        )
    )
    cs.append(
        _case(
            "k3-workdir-under-session-twice",
            3,
            ["fuse", "k", "--workdir", "k/out"],
            None,
            "either",
            check=_stated("cached|up to date"),
            action=_twice_in(Path(".")),
        )
    )
    cs.append(
        _case(
            "k3-outside-mcap-replaced",
            3,
            ["status", "{s}", "--workdir", "{d}/w2"],
            None,
            "either",
            check=_stated("stale"),
            action=_outside_mcap_replaced,
        )
    )
    for name, wd in (
        ("a-file", "{d}/f"),
        ("under-a-file", "{d}/f/w"),
        ("in-proc", "/proc/rel-bench"),
        ("dev-null", "/dev/null"),
    ):
        cs.append(
            _case(
                f"k3-workdir-{name}",
                3,
                ["fuse", "{k}", "--workdir", wd],
                lambda d: (Path(d, "f").write_text("x"), ri.kitchen(d))[1],
                "error",
            )
        )
    cs.append(
        _case(
            "k3-other-session-in-workdir",
            3,
            ["fuse", "{s}", "--workdir", "{w}"],
            lambda d: ri.synth(d),
            "either",
            check=_stated("fused"),
            work=True,
            cache="valid",
        )
    )
    cs.append(
        _case(
            "k3-manifest-hash-edited",
            3,
            status,
            None,
            "either",
            check=_stated("stale"),
            work=True,
            cache="valid",
            before=_edit_manifest(lambda m: m["outputs"].update({"tsdf.npz": "0" * 64})),
        )
    )
    cs.append(
        _case(
            "k3-manifest-params-garbage",
            3,
            fuse,
            None,
            "either",
            check=_stated("fused|cached"),
            work=True,
            cache="valid",
            before=_edit_manifest(lambda m: m.update(params={"voxel_size": "abc", "bounds": [[[]]]})),
        )
    )
    return cs


def _truncate_artifact(name: str) -> Any:
    def mutate(d: Path) -> None:
        p = d / "w" / "fuse" / name
        p.write_bytes(p.read_bytes()[: p.stat().st_size // 3])

    return mutate


def _edit_manifest(edit: Any) -> Any:
    def mutate(d: Path) -> None:
        p = d / "w" / "fuse" / "manifest.json"
        m = json.loads(p.read_text())
        edit(m)
        p.write_text(json.dumps(m))

    return mutate


def _half_swapped(keep_new: bool) -> Any:
    """A kill between the swap's renames: the previous result moved aside, the new one not in."""

    def mutate(d: Path) -> None:
        w = d / "w"
        (w / "fuse").rename(w / ".fuse.old-4000001-abc")
        if keep_new:
            import shutil

            shutil.copytree(w / ".fuse.old-4000001-abc", w / "fuse")

    return mutate


def _dead_temps(d: Path) -> None:
    for i in range(3):
        t = d / "w" / f".fuse.tmp-{4_000_000 + i}-x{i}"
        t.mkdir()
        (t / "tsdf.npz").write_bytes(b"half")


def _twice_in(where: Path) -> Any:
    def action(case: Case, d: Path, args: list[str]) -> Outcome:
        from bench.bench_reliability import cli

        ri.kitchen(d)
        first = cli(args, d / where)
        if first.code != 0:
            return first
        return cli(args, d / where)

    return action


def _outside_mcap_replaced(case: Case, d: Path, args: list[str]) -> Outcome:
    from bench.bench_reliability import cli

    path = ri.synth(d)
    mcap = ri.mcap_of(path)
    outside = d / "outside.mcap"
    mcap.rename(outside)
    ri.edit_metadata(path, lambda m: m.update(relative_file_paths=["../outside.mcap"]))
    first = cli(["fuse", str(path), "--workdir", str(d / "w2")], d)
    if first.code != 0:
        return first
    other = ri.synth(d / "o", frames=4)
    outside.write_bytes(ri.mcap_of(other).read_bytes())
    return cli(args, d)


def all_cases() -> list[Case]:
    from bench import reliability_cases2 as c2

    return kind1() + kind2() + kind3() + c2.kind4() + c2.kind5() + c2.kind6() + c2.kind7()
