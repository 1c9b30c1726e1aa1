"""Property-based fuzzing: damaged sessions, metadata, scenes and motion files are read or refused.

Whatever the bytes, the reader and parsers either give a result or raise an
:class:`OcclugraspError` (one line for the user, exit code 2) — never another exception. Memory
is bounded by the readers' own limits (chunks, JSON sizes, limits.py); run this file under
``ulimit -v`` to check that too.
"""

from __future__ import annotations

import copy
import json
import os
import shutil
from pathlib import Path
from typing import Any

import numpy as np
import pytest
import yaml
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from occlugrasp_cli.errors import OcclugraspError
from occlugrasp_cli.robot import builtin_robot
from occlugrasp_cli.session import SessionWriter, open_session
from occlugrasp_cli.sim.motion import load_motion
from occlugrasp_cli.sim.scene import parse_scene

from .conftest import CAMERA_FRAME, MOUNT, Q_READY, SMALL, joint_path, plane_depth
from .sim.test_scene import SMALL_SCENE

# OCCLUGRASP_FUZZ_EXAMPLES=2000 for a long, randomized hunt; by default a short reproducible one.
_LONG = int(os.environ.get("OCCLUGRASP_FUZZ_EXAMPLES", "0"))
SETTINGS = settings(
    max_examples=_LONG or 60,
    deadline=None,  # no timing assertions: slow examples are fine, only errors fail
    suppress_health_check=[HealthCheck.function_scoped_fixture, HealthCheck.too_slow],
    derandomize=not _LONG,  # the same examples every run: a failure is reproducible
    database=None,
)


@pytest.fixture(scope="module")
def clean_session(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """A small Panda session with several zstd chunks: joints, mount, URDF, depth, camera info."""
    robot = builtin_robot("panda").with_camera("panda_link8", MOUNT, name=CAMERA_FRAME)
    out = tmp_path_factory.mktemp("fuzz") / "s"
    t0 = 1_700_000_000_000_000_000
    with SessionWriter(out, chunk_size=4096) as w:
        w.write_robot_description(robot.urdf, t0)
        w.write_tf_static([("panda_link8", CAMERA_FRAME, MOUNT)], t0)
        for ti in np.arange(0, 0.45, 0.02):
            w.write_joints(list(robot.joint_names), joint_path(np.array([ti]))[0], t0 + int(ti * 1e9))
        for k in range(4):
            stamp = t0 + int((0.02 + 0.1 * k) * 1e9)
            q = joint_path(np.array([0.02 + 0.1 * k]))
            w.write_camera_info(SMALL, CAMERA_FRAME, stamp)
            w.write_depth(plane_depth(robot.T_world_camera(q)[0], SMALL, -0.05), CAMERA_FRAME, stamp)
    return out


def _read_all(path: Path) -> None:
    """Everything occlugrasp reads of a session: what info shows and every posed frame."""
    try:
        session = open_session(path)
        session.describe()
        for frame in session.frames():
            assert frame.depth.dtype == np.float32
    except OcclugraspError as err:
        assert err.exit_code == 2
        assert "\n" not in " ".join(str(err).split())


def _copy(src: Path, dst: Path) -> Path:
    if dst.exists():
        shutil.rmtree(dst)
    shutil.copytree(src, dst)
    return dst


mutations = st.lists(
    st.tuples(
        st.floats(0.0, 1.0, allow_nan=False), st.integers(0, 255), st.sampled_from(["flip", "set", "cut"])
    ),
    min_size=1,
    max_size=6,
)


def _mutated_copy(session: Path, dest: Path, muts) -> Path:
    """A copy of ``session`` at ``dest`` whose MCAP has the (where, value, how) mutations applied."""
    s = _copy(session, dest)
    mcap = next(s.glob("*.mcap"))
    data = bytearray(mcap.read_bytes())
    for where, value, how in muts:
        if not data:
            break
        i = min(int(where * len(data)), len(data) - 1)
        if how == "flip":
            data[i] ^= value or 1
        elif how == "set":
            data[i] = value
        else:
            del data[i:]
    mcap.write_bytes(bytes(data))
    return s


@SETTINGS
@given(mutations)
def test_mutated_mcap_bytes_are_read_or_refused(clean_session: Path, tmp_path: Path, muts) -> None:
    _read_all(_mutated_copy(clean_session, tmp_path / "s", muts))


json_values = st.recursive(
    st.none() | st.booleans() | st.integers(-(2**70), 2**70) | st.floats() | st.text(max_size=20),
    lambda inner: st.lists(inner, max_size=4) | st.dictionaries(st.text(max_size=8), inner, max_size=4),
    max_leaves=12,
)

META_KEYS = [
    "relative_file_paths",
    "storage_identifier",
    "starting_time",
    "duration",
    "message_count",
    "files",
    "topics_with_message_count",
    "version",
]


@SETTINGS
@given(st.sampled_from(META_KEYS), json_values)
def test_metadata_yaml_with_any_value_is_read_or_refused(
    clean_session: Path, tmp_path: Path, key, value
) -> None:
    s = _copy(clean_session, tmp_path / "s")
    meta_path = s / "metadata.yaml"
    meta = yaml.safe_load(meta_path.read_text())
    meta["rosbag2_bagfile_information"][key] = value
    meta_path.write_text(yaml.safe_dump(meta))
    _read_all(s)


@SETTINGS
@given(st.binary(max_size=300) | st.text(max_size=300))
def test_metadata_yaml_of_any_text_is_read_or_refused(clean_session: Path, tmp_path: Path, text) -> None:
    s = _copy(clean_session, tmp_path / "s")
    path = s / "metadata.yaml"
    path.write_bytes(text if isinstance(text, bytes) else text.encode())
    _read_all(s)


def _paths(doc: Any, prefix: tuple = ()) -> list[tuple]:
    """Every key path into a JSON document."""
    out = [prefix] if prefix else []
    if isinstance(doc, dict):
        for k, v in doc.items():
            out += _paths(v, (*prefix, k))
    elif isinstance(doc, list):
        for i, v in enumerate(doc):
            out += _paths(v, (*prefix, i))
    return out


SCENE_PATHS = _paths(SMALL_SCENE)


def _set(doc: Any, path: tuple, value: Any) -> None:
    for k in path[:-1]:
        doc = doc[k]
    doc[path[-1]] = value


@settings(SETTINGS, max_examples=_LONG or 40)
@given(st.sampled_from(SCENE_PATHS), json_values)
def test_a_scene_with_any_field_replaced_is_parsed_or_refused(path, value) -> None:
    doc = copy.deepcopy(SMALL_SCENE)
    _set(doc, path, value)
    try:
        parse_scene(doc, source="fuzz.json")
    except OcclugraspError as err:
        assert err.exit_code == 2


@pytest.fixture(scope="module")
def panda():
    return builtin_robot("panda").with_camera("panda_link8", MOUNT, name=CAMERA_FRAME)


@SETTINGS
@given(
    st.fixed_dictionaries(
        {},
        optional={
            "waypoints": json_values
            | st.lists(st.lists(st.floats(-3.0, 3.0) | json_values, min_size=7, max_size=7), max_size=3),
            "speed": json_values | st.floats(),
            "hold_s": json_values | st.floats(),
        },
    )
    | json_values
)
def test_a_motion_file_of_any_content_is_loaded_or_refused(panda, tmp_path: Path, doc) -> None:
    path = tmp_path / "motion.json"
    path.write_text(json.dumps(doc))
    try:
        traj = load_motion(str(path), panda, Q_READY)
        assert np.all(np.isfinite(traj.q))
    except OcclugraspError as err:
        assert err.exit_code == 2


@settings(SETTINGS, max_examples=_LONG or 15)
@given(mutations)
def test_fuse_on_mutated_bytes_is_a_result_or_one_line(clean_session: Path, tmp_path: Path, muts) -> None:
    # The whole stage, through the CLI: decoding every frame, fusing, writing the artifacts.
    from click.testing import CliRunner

    from occlugrasp_cli.cli import cli

    s = _mutated_copy(clean_session, tmp_path / "s", muts)
    work = tmp_path / "w"
    if work.exists():
        shutil.rmtree(work)
    result = CliRunner().invoke(cli, ["fuse", str(s), "--workdir", str(work)])
    lines = result.stderr.strip().splitlines()
    assert result.exit_code in (0, 2), (result.exit_code, result.stderr)
    if result.exit_code == 2:
        assert len(lines) == 1 and lines[0].startswith("Error: "), result.stderr
        assert not (work / "fuse").exists()
