"""bench_reliability's cases: kind3 of reliability_cases (split into parts of at most 80 lines)."""

from __future__ import annotations

import json
import signal
from pathlib import Path
from typing import TYPE_CHECKING

from bench import reliability_inputs as ri

if TYPE_CHECKING:
    from bench.bench_reliability import Case

from bench.reliability_cases import (
    _case,
    _dead_temps,
    _edit_manifest,
    _half_swapped,
    _kill_during,
    _outside_mcap_replaced,
    _stated,
    _truncate_artifact,
    _twice_in,
    _write,
)


def _part1() -> list[Case]:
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
    return cs


def _part2() -> list[Case]:
    cs: list[Case] = []
    status = ["status", "{k}", "--workdir", "{w}"]
    fuse = ["fuse", "{k}", "--workdir", "{w}"]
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
    return cs


def _part3() -> list[Case]:
    cs: list[Case] = []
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
    return cs


def _part4() -> list[Case]:
    cs: list[Case] = []
    status = ["status", "{k}", "--workdir", "{w}"]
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
    return cs


def _part5() -> list[Case]:
    cs: list[Case] = []
    status = ["status", "{k}", "--workdir", "{w}"]
    fuse = ["fuse", "{k}", "--workdir", "{w}"]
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
    return cs


def _part6() -> list[Case]:
    cs: list[Case] = []
    status = ["status", "{k}", "--workdir", "{w}"]
    fuse = ["fuse", "{k}", "--workdir", "{w}"]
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
    return cs


def _part7() -> list[Case]:
    cs: list[Case] = []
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
    return cs


def _part8() -> list[Case]:
    cs: list[Case] = []
    status = ["status", "{k}", "--workdir", "{w}"]
    fuse = ["fuse", "{k}", "--workdir", "{w}"]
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


def kind3() -> list[Case]:
    return _part1() + _part2() + _part3() + _part4() + _part5() + _part6() + _part7() + _part8()
