"""Scene files: parsing, the one-line errors for bad scenes, built-in scenes, perturbation."""

from __future__ import annotations

import copy
import json
from pathlib import Path

import numpy as np
import open3d as o3d
import pytest
from click.testing import CliRunner

from occlugrasp_cli.cli import cli
from occlugrasp_cli.errors import SimError
from occlugrasp_cli.sim import BUILTIN_SCENES, SimWorld, load_scene

SMALL_SCENE = {
    "schema": "occlugrasp/scene/1",
    "name": "small",
    "robot": "panda",
    "start_joints": [0.0, -1.2, 0.0, -2.9, 0.0, 2.7, 0.785],
    "camera": {
        "width": 160,
        "height": 120,
        "fx": 131.25,
        "fy": 131.25,
        "cx": 79.5,
        "cy": 59.5,
        "min_range": 0.35,
        "max_range": 1.4,
        "noise": "none",
        "rate_hz": 10,
    },
    "mount": {
        "parent": "panda_link8",
        "xyz": [0.0227, -0.0479, 0.0572],
        "quat_xyzw": [-0.0073, -0.0029, 0.3852, 0.9228],
    },
    "objects": [
        {
            "name": "table",
            "role": "support",
            "shape": "box",
            "size": [1.2, 1.2, 0.04],
            "xyz": [0.5, 0, -0.02],
        },
        {"name": "wall", "role": "occluder", "shape": "box", "size": [0.1, 0.4, 0.3], "xyz": [0.7, 0, 0.15]},
        {
            "name": "can",
            "role": "graspable",
            "xyz": [0.85, 0.0, 0.0],
            "parts": [
                {"shape": "cylinder", "radius": 0.03, "height": 0.15, "xyz": [0, 0, 0.075], "handle": True}
            ],
        },
    ],
    "perturb": {"xyz": 0.01, "yaw": 0.2, "start_joints": 0.01},
}


def write_scene(tmp_path: Path, doc: dict, name: str = "scene.json") -> Path:
    path = tmp_path / name
    path.write_text(json.dumps(doc))
    return path


def error_of(tmp_path: Path, doc: dict | str) -> str:
    path = tmp_path / "bad.json"
    path.write_text(doc if isinstance(doc, str) else json.dumps(doc))
    result = CliRunner().invoke(cli, ["sim", "record", "--scene", str(path), "--out", str(tmp_path / "out")])
    assert result.exit_code == 2, result.output + result.stderr
    lines = result.stderr.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("Error: "), result.stderr
    assert not (tmp_path / "out").exists()
    return lines[0]


def mutate(fn) -> dict:
    doc = copy.deepcopy(SMALL_SCENE)
    fn(doc)
    return doc


def test_small_scene_parses(tmp_path: Path) -> None:
    scene = load_scene(write_scene(tmp_path, SMALL_SCENE))
    assert [o.name for o in scene.objects] == ["table", "wall", "can"]
    (handle,) = scene.handles()
    np.testing.assert_allclose(handle.centre, [0.85, 0, 0.075])
    np.testing.assert_allclose(handle.axis, [0, 0, 1])
    assert handle.radius == 0.03 and handle.length == 0.15


@pytest.mark.parametrize(
    ("doc", "needles"),
    [
        ("{not json", ["not valid JSON", "line 1"]),
        (
            mutate(lambda d: d["objects"][1].update(shape="sphere")),
            ["'wall'", "unknown shape", "box, cylinder, mesh"],
        ),
        (mutate(lambda d: d["objects"][1].update(role="decor")), ["'wall'", "unknown role", "graspable"]),
        (mutate(lambda d: d["objects"][1].pop("size")), ["'wall'", "missing field 'size'"]),
        (mutate(lambda d: d["objects"][1].pop("xyz")), ["'wall'", "missing field 'xyz'"]),
        (mutate(lambda d: d.pop("camera")), ["missing field 'camera'"]),
        (mutate(lambda d: d["objects"][1].update(size=[0.1, 0.0, 0.3])), ["'wall'", "'size'", "> 0"]),
        (
            mutate(lambda d: d["objects"][2]["parts"][0].update(radius=-0.01)),
            ["'can'", "'radius'", "> 0"],
        ),
        (mutate(lambda d: d["objects"][2]["parts"][0].update(handle=False)), ["'can'", "handle"]),
        (
            mutate(lambda d: d["objects"][2].update(xyz=[1.6, 0.0, 0.0])),
            ["'can'", "out of the panda's reach"],
        ),
        (
            mutate(lambda d: d["objects"][2].update(xyz=[0.7, 0.0, 0.05])),
            ["'wall'", "'can'", "inside each other"],
        ),
        (mutate(lambda d: d.update(robot="ur5")), ["unknown robot", "panda, pr2"]),
        (mutate(lambda d: d.update(start_joints=[0.0] * 6)), ["start_joints", "7 joints"]),
        (mutate(lambda d: d["camera"].update(noise="gauss")), ["camera.noise", "kinect, none"]),
        (mutate(lambda d: d["mount"].update(parent="nowhere")), ["mount.parent", "nowhere"]),
    ],
)
def test_bad_scenes_get_one_line_errors(tmp_path: Path, doc, needles: list[str]) -> None:
    line = error_of(tmp_path, doc)
    for needle in needles:
        assert needle in line, (needle, line)


def test_mesh_parts_load_beside_the_scene_file(tmp_path: Path) -> None:
    mesh = o3d.geometry.TriangleMesh.create_box(0.1, 0.1, 0.1)
    mesh.translate([-0.05, -0.05, -0.05])
    o3d.io.write_triangle_mesh(str(tmp_path / "cube.ply"), mesh)
    doc = mutate(
        lambda d: d["objects"].append(
            {
                "name": "cube",
                "role": "clutter",
                "shape": "mesh",
                "path": "cube.ply",
                "scale": 0.5,
                "xyz": [0.55, 0.3, 0.025],
            }
        )
    )
    scene = load_scene(write_scene(tmp_path, doc))
    assert scene.object("cube").parts[0].path == tmp_path / "cube.ply"
    # The mesh is scaled to a 5 cm cube; an object put inside it is refused.
    doc2 = copy.deepcopy(doc)
    doc2["objects"].append(
        {
            "name": "pin",
            "role": "clutter",
            "shape": "box",
            "size": [0.01, 0.01, 0.01],
            "xyz": [0.55, 0.3, 0.025],
        }
    )
    with pytest.raises(SimError, match=r"'cube' and 'pin'|'pin' and 'cube'"):
        load_scene(write_scene(tmp_path, doc2, "two.json"))
    missing = mutate(
        lambda d: d["objects"].append(
            {"name": "ghost", "role": "clutter", "shape": "mesh", "path": "ghost.stl", "xyz": [0.5, 0.3, 0]}
        )
    )
    with pytest.raises(SimError, match=r"'ghost'.*does not exist"):
        load_scene(write_scene(tmp_path, missing, "ghost.json"))


@pytest.mark.parametrize("name", BUILTIN_SCENES)
def test_no_handle_is_visible_from_the_start_pose(name: str) -> None:
    scene = load_scene(name)
    assert scene.handles(), name
    for seed in range(5):
        trial = scene.perturbed(np.random.default_rng(seed))
        world = SimWorld(trial)
        visible = world.visible_handle_pixels(trial.start_joints)
        assert visible and all(n == 0 for n in visible.values()), (name, seed, visible)
        # The occluders and supports themselves are in view (the camera sees something in range).
        counts = world.renderer.visible_counts(world.T_world_camera(trial.start_joints))
        assert counts.sum() > 0.2 * trial.camera.intrinsics.width * trial.camera.intrinsics.height


def test_perturbation_moves_graspables_only_and_is_seeded() -> None:
    scene = load_scene("kitchen")
    a = scene.perturbed(np.random.default_rng(1))
    b = scene.perturbed(np.random.default_rng(1))
    c = scene.perturbed(np.random.default_rng(2))
    for obj_a, obj_b, obj_0 in zip(a.objects, b.objects, scene.objects, strict=True):
        assert obj_a.xyz == obj_b.xyz
        moved = np.abs(np.subtract(obj_a.xyz, obj_0.xyz)).max()
        if obj_0.role in ("support", "occluder"):
            assert moved == 0
        else:
            assert 0 < moved <= scene.perturb.xyz
    assert a.start_joints.tolist() == b.start_joints.tolist() != c.start_joints.tolist()
    assert np.abs(a.start_joints - scene.start_joints).max() <= scene.perturb.start_joints + 1e-12


def test_sim_scenes_lists_the_builtins() -> None:
    result = CliRunner().invoke(cli, ["sim", "scenes", "--json"])
    assert result.exit_code == 0
    rows = json.loads(result.output)
    assert [r["name"] for r in rows] == list(BUILTIN_SCENES)
    kitchen = next(r for r in rows if r["name"] == "kitchen")
    assert set(kitchen["objects"]["graspable"]) == {"spray_can", "soap_dispenser", "spatula"}


@pytest.mark.parametrize(("key", "value"), [("xyz", 50.0), ("yaw", 7.0), ("start_joints", 3.0)])
def test_a_perturbation_beyond_the_table_is_refused(tmp_path: Path, key: str, value: float) -> None:
    # perturb.xyz = 50 m moved graspables 28-96 m off the table, with reach checked only unperturbed.
    line = error_of(tmp_path, mutate(lambda d: d["perturb"].update({key: value})))
    assert f"perturb.{key}" in line and "valid: 0 to" in line, line


def test_perturbed_objects_stay_over_the_table_and_in_reach(tmp_path: Path) -> None:
    # The table is 1.2 m wide around x = 0.5: a 0.25 m perturbation of a can at its edge would
    # often leave it; every accepted trial keeps it over the table.
    doc = mutate(lambda d: (d["perturb"].update(xyz=0.25), d["objects"][2].update(xyz=[0.45, 0.5, 0.0])))
    scene = load_scene(write_scene(tmp_path, doc))
    for seed in range(4):
        can = scene.perturbed(np.random.default_rng(seed)).object("can")
        assert abs(can.xyz[1]) <= 0.6 and -0.1 <= can.xyz[0] <= 1.1, can.xyz


def test_a_zero_mount_quaternion_is_a_scene_error(tmp_path: Path) -> None:
    line = error_of(tmp_path, mutate(lambda d: d["mount"].update(quat_xyzw=[0, 0, 0, 0])))
    assert "mount.quat_xyzw" in line and "zero" in line, line


def test_a_large_scene_is_checked_pair_by_pair_only_where_parts_can_touch(tmp_path: Path) -> None:
    # 990 small boxes in a row: every pair was tested (33 s); the sphere test skips the far ones,
    # and a pair that does overlap among them is still found.
    box = {"shape": "box", "size": [0.01, 0.01, 0.01], "xyz": [0, 0, 0]}
    row = [
        {
            "name": f"c{i}",
            "role": "occluder",
            "xyz": [5.0 + i, 0, 0],
            "parts": [dict(box, xyz=[0, 0, 0.02 * j]) for j in range(10)],
        }
        for i in range(99)
    ]
    doc = mutate(lambda d: d["objects"].extend(row))
    assert len(load_scene(write_scene(tmp_path, doc)).objects) == 102
    clash = mutate(lambda d: d["objects"].extend([*row[:-1], dict(row[5], name="twin")]))
    line = error_of(tmp_path, clash)
    assert "'c5'" in line and "'twin'" in line and "inside each other" in line, line


def test_the_scene_listing_sizes_its_name_column_to_the_longest_name(tmp_path: Path) -> None:
    from occlugrasp_cli.report.text import format_scenes
    from occlugrasp_cli.sim.catalog import scene_summaries

    long_name = write_scene(tmp_path, SMALL_SCENE, "a_scene_with_a_long_name.json")
    rows = scene_summaries([*BUILTIN_SCENES, str(long_name)])
    lines = format_scenes(rows).splitlines()
    assert [line.split(" ", 1)[0] for line in lines] == [r["name"] for r in rows]
    # Every robot column starts where the longest name ends, one blank after it.
    column = len(str(long_name)) + 1
    assert all(line[column:].startswith(r["robot"] + ":") for line, r in zip(lines, rows, strict=True))
    builtin = format_scenes(scene_summaries()).splitlines()
    assert builtin[0].startswith(f"{BUILTIN_SCENES[0]:<{max(map(len, BUILTIN_SCENES))}} ")
