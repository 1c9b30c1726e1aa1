"""The checks and builders of bench_reliability's kinds 1–3 (exhausting inputs, silently wrong poses,
cache and swap), whose cases are in :mod:`bench.reliability_k1` to ``_k3``; :mod:`bench.reliability_cases2`
serves kinds 4–7. Each family is a loop over fresh values: none is an example of issue 15 or a case
of tests/corpus."""

from __future__ import annotations

import json
import os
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
    from bench.reliability_k1 import kind1 as cases

    return cases()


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
    from bench.reliability_k2 import kind2 as cases

    return cases()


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
    from bench.reliability_k3 import kind3 as cases

    return cases()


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
