"""The run loop end to end on a tiny pantry: explore, see the thermos, grasp it; Ctrl-C; dry run."""

from __future__ import annotations

import itertools
import json
from dataclasses import replace
from pathlib import Path
from types import SimpleNamespace
from typing import Any

import numpy as np
import pytest
from rosbags.highlevel import AnyReader
from rosbags.typesys import Stores, get_typestore

from occlugrasp_cli.errors import FusionError, OcclugraspError
from occlugrasp_cli.grasping.handles import Handle, HandleDetection
from occlugrasp_cli.grasping.poses import between_fingers
from occlugrasp_cli.live import OUTCOMES, RUN_SCHEMA, RunError, RunOptions, SimLink, Trajectory, run
from occlugrasp_cli.live.detection import isolated as _isolated
from occlugrasp_cli.live.recording import EVENTS_TOPIC, TRAJECTORY_TOPIC
from occlugrasp_cli.mapping import Bounds
from occlugrasp_cli.session import open_session
from occlugrasp_cli.sim.recorder import EPOCH_NS
from occlugrasp_cli.sim.scene import Scene, parse_scene

# The built-in pantry at 160×120, unperturbed: the thermos is hidden behind the cereal box from the
# start pose and one exploration step shows it; without the box it is in plain view.
PANTRY = {
    "schema": "occlugrasp/scene/1",
    "name": "tiny_pantry",
    "robot": "panda",
    "start_joints": [-0.22, -0.87, 1.0, -2.21, -0.18, 1.74, 0.74],
    "camera": {
        "width": 160,
        "height": 120,
        "fx": 131.25,
        "fy": 131.25,
        "cx": 79.5,
        "cy": 59.5,
        "min_range": 0.35,
        "max_range": 1.4,
        "noise": "kinect",
        "rate_hz": 5,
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
            "size": [1.4, 1.4, 0.04],
            "xyz": [0.55, 0.0, -0.02],
        },
        {
            "name": "cereal_box",
            "role": "occluder",
            "shape": "box",
            "size": [0.07, 0.22, 0.32],
            "xyz": [0.492, 0.11, 0.16],
            "rpy": [0, 0, -0.896],
        },
        {
            "name": "thermos",
            "role": "graspable",
            "xyz": [0.62, -0.05, 0.0],
            "parts": [
                {"shape": "cylinder", "radius": 0.025, "height": 0.13, "xyz": [0, 0, 0.065], "handle": True}
            ],
        },
    ],
}
# The table top in front of the robot and the camera's start (0.30, 0.35, 0.50): 0.5 M voxels of 1 cm.
BOUNDS = Bounds((0.15, -0.3, -0.03), (0.9, 0.6, 0.8))
JOINT_NAMES = [f"panda_joint{i}" for i in range(1, 8)]


def tiny_pantry(occluded: bool = True) -> Scene:
    doc = json.loads(json.dumps(PANTRY))
    if not occluded:
        doc["objects"] = [o for o in doc["objects"] if o["name"] != "cereal_box"]
    return parse_scene(doc, source="tiny pantry")


def options(**kw: Any) -> RunOptions:
    return RunOptions(**{"budget": 30.0, "max_plans": 2, "voxel_size": 0.01, "bounds": BOUNDS, **kw})


class Spy:
    """A link that passes everything to a SimLink, notes what the loop sent, and can raise
    KeyboardInterrupt (Ctrl-C) from its ``interrupt_at``-th wait."""

    def __init__(self, inner: SimLink, interrupt_at: int | None = None) -> None:
        self.inner = inner
        self.interrupt_at = interrupt_at
        self.sent: list[Trajectory] = []
        self.grips: list[bool] = []
        self.waits = 0
        self.stops = 0

    def describe(self):
        return self.inner.describe()

    def now_ns(self) -> int:
        return self.inner.now_ns()

    def joint_states(self):
        return self.inner.joint_states()

    def frames(self):
        return self.inner.frames()

    def execute(self, trajectory: Trajectory) -> None:
        self.sent.append(trajectory)
        self.inner.execute(trajectory)

    def wait(self, timeout_s: float):
        self.waits += 1
        status = self.inner.wait(timeout_s)
        if self.waits == self.interrupt_at:
            raise KeyboardInterrupt
        return status

    def gripper(self, close: bool):
        self.grips.append(close)
        return self.inner.gripper(close)

    def stop(self) -> None:
        self.stops += 1
        self.inner.stop()

    def close(self) -> None:
        self.inner.close()


def messages(session: Path, topic: str) -> list[tuple[int, Any]]:
    """(stamp [ns], message) of a topic, read with rosbags; [] when the topic is absent."""
    with AnyReader([session], default_typestore=get_typestore(Stores.ROS2_HUMBLE)) as reader:
        conns = [c for c in reader.connections if c.topic == topic]
        if not conns:  # (no connections would read every topic)
            return []
        return [(t, reader.deserialize(raw, c.msgtype)) for c, t, raw in reader.messages(connections=conns)]


def recorded_joints(session: Path) -> np.ndarray:
    return np.array([m.position[:7] for _, m in messages(session, "/joint_states")])


@pytest.fixture(scope="module")
def grasp_run(tmp_path_factory: pytest.TempPathFactory) -> tuple[Spy, Any, list[str]]:
    link = Spy(SimLink(tiny_pantry(), 0))
    lines: list[str] = []
    result = run(link, options(), tmp_path_factory.mktemp("run") / "out", progress=lines.append)
    return link, result, lines


def test_run_json_has_every_documented_field(grasp_run) -> None:
    link, result, _ = grasp_run
    out = result.out
    doc = json.loads((out / "run.json").read_text())
    assert doc == json.loads(json.dumps(result.doc))
    assert doc["schema"] == RUN_SCHEMA == "occlugrasp/run/1"
    assert doc["robot"] == "sim:tiny_pantry?seed=0"
    assert doc["method"] == "optimize" and doc["samples"] is None and doc["seed"] == 0
    assert doc["outcome"]["outcome"] in OUTCOMES and doc["outcome"]["reason"]
    assert doc["outcome"]["outcome"] != "fault", doc["outcome"]
    assert doc["objects"] == 1
    assert doc["joint_names"] == JOINT_NAMES
    for key in ("grasped", "missed", "collisions", "plans"):
        assert isinstance(doc[key], int) and doc[key] >= 0, key
    assert doc["collisions"] == 0 and link.inner.collisions == []
    assert 1 <= doc["plans"] <= 2
    assert doc["distance_m"] > 0.1
    assert doc["attempts"], doc["outcome"]
    for a in doc["attempts"]:
        assert {"handle", "object", "outcome", "t_s", "joints_at_close"} <= set(a)
        assert len(a["handle"]["centre"]) == 3 and a["t_s"] > 0
    t = doc["time_s"]
    for key in ("total", "motion", "frontiers", "planning", "exploring", "grasping", "fusing", "detecting"):
        assert isinstance(t[key], float) and t[key] >= 0, key
    assert "per_object_s" in t
    assert t["total"] == pytest.approx(t["robot"] + t["computing"])
    assert t["exploring"] > 0 and t["grasping"] > 0 and t["motion"] <= t["robot"] + 1e-9
    assert t["robot"] == pytest.approx((link.now_ns() - EPOCH_NS) / 1e9)  # the run began at the epoch
    assert (out / "run.png").stat().st_size > 0
    assert (out / "session" / "truth.json").exists() and (out / "session" / "truth_mesh.ply").exists()
    assert (out / "iterations" / "000" / "plan.json").exists()  # the first iteration explored


def test_the_thermos_is_seen_and_grasped(grasp_run) -> None:
    link, result, lines = grasp_run
    doc = result.doc
    first = doc["attempts"][0]
    assert first["outcome"] == "grasped" and first["object"] == "thermos", first
    assert doc["grasped"] >= 1 and doc["time_s"]["per_object_s"] == pytest.approx(
        doc["time_s"]["total"] / doc["grasped"]
    )
    # The true handle was between the fingers where the gripper closed.
    (h,) = link.inner.trial.handles()
    robot, gripper = link.inner.robot, link.inner.gripper_model
    T = robot.T_world_frame(np.array(first["joints_at_close"]), gripper.tcp_frame)
    assert between_fingers(T, h.centre, h.axis, h.radius, h.length, gripper)
    assert np.linalg.norm(np.array(first["handle"]["centre"]) - h.centre) < 0.03
    assert link.grips[:2] == [True, False]  # closed on it, opened at the drop pose
    assert any("grasped" in line for line in lines)
    # Explored first: the first trajectory was an exploration, then the grasp's.
    kinds = [t.kind for t in link.sent]
    assert kinds[0] == "explore" and kinds[1:5] == ["transit", "approach", "retreat", "carry"]


def test_the_session_holds_what_was_seen_and_sent(grasp_run) -> None:
    link, result, _ = grasp_run
    session_dir = result.out / "session"
    session = open_session(session_dir)
    assert session.pose_source == "joints"
    frames = list(session.frames())
    assert len(frames) == result.doc["frames"] > 100
    assert session.poses.valid.all()
    for f in frames[:: max(1, len(frames) // 5)]:
        np.testing.assert_allclose(f.T_world_camera, link.inner.robot.T_world_camera(f.joints), atol=1e-6)
    # One trajectory message per trajectory sent, each as it was sent and from where the arm was.
    sent = messages(session_dir, TRAJECTORY_TOPIC)
    assert len(sent) == len(link.sent) >= 5
    joints = messages(session_dir, "/joint_states")
    stamps = np.array([t for t, _ in joints])
    for (stamp, msg), traj in zip(sent, link.sent, strict=True):
        assert list(msg.joint_names) == JOINT_NAMES
        np.testing.assert_allclose([p.positions for p in msg.points], traj.q, atol=1e-12)
        before = joints[np.searchsorted(stamps, stamp, side="right") - 1][1]
        np.testing.assert_allclose(traj.q[0], before.position[:7], atol=1e-6)
    events = [json.loads(m.data) for _, m in messages(session_dir, EVENTS_TOPIC)]
    assert sum(e["event"] == "executed" for e in events) == len(link.sent)
    assert {"event": "attempt", "outcome": "grasped", "object": "thermos"}.items() <= next(
        e for e in events if e["event"] == "attempt"
    ).items()
    assert events[-1]["event"] == "end" and events[-1]["outcome"] == result.outcome
    # Carried to the drop pose (the scene's start pose) at the end of the grasp.
    q = np.array([m.position[:7] for _, m in joints])
    carry = link.sent.index(next(t for t in link.sent if t.kind == "carry"))
    np.testing.assert_allclose(link.sent[carry].q[-1], link.inner.trial.start_joints, atol=1e-9)
    if carry == len(link.sent) - 1:
        np.testing.assert_allclose(q[-1], link.inner.trial.start_joints, atol=1e-9)


def test_fused_frames_are_apart_and_none_while_an_object_is_held(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    from occlugrasp_cli.live import link as link_module
    from occlugrasp_cli.mapping import TsdfMap

    fused: list[Any] = []
    integrate = TsdfMap.integrate

    def noting(self: TsdfMap, frame: Any) -> None:
        if self.truncation < 0.5:  # the map, not the shadow map beside it
            fused.append(frame)
        integrate(self, frame)

    monkeypatch.setattr(TsdfMap, "integrate", noting)

    class Holding(Spy):
        """Notes the robot clock [ns] of every gripper result that holds an object and of every release."""

        def __init__(self, inner: SimLink) -> None:
            super().__init__(inner)
            self.held: list[tuple[int, bool]] = []

        def gripper(self, close: bool):
            result = super().gripper(close)
            self.held.append((self.now_ns(), bool(result.holding)))
            return result

    link = Holding(SimLink(tiny_pantry(), 0))
    result = run(link, options(), tmp_path / "out")
    assert result.doc["grasped"] == 1 and len(fused) >= 3
    (t_close, held), (t_open, released) = link.held
    assert held and not released
    assert not [f for f in fused if t_close < f.stamp_ns <= t_open]
    for a, b in itertools.pairwise(fused):
        moved = np.linalg.norm(b.T_world_camera[:3, 3] - a.T_world_camera[:3, 3])
        cos = (np.trace(a.T_world_camera[:3, :3].T @ b.T_world_camera[:3, :3]) - 1) / 2
        turned = np.arccos(np.clip(cos, -1, 1))
        assert moved >= link_module.KEY_MOVE - 1e-9 or turned >= link_module.KEY_TURN - 1e-9


def test_where_the_hand_was_while_it_could_touch_the_object_is_not_known_free(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    # The arm's recorded configurations are carved free of the map; those of an approach may have
    # the hand in contact with (in simulation: inside) the object, and a missed object stays.
    from occlugrasp_cli.grasping import grasp as grasp_module
    from occlugrasp_cli.live import exploring

    carved: list[np.ndarray] = []
    build = exploring.map_obstacles

    def noting(*args: Any, **kw: Any) -> Any:
        if kw.get("free_configurations") is not None:
            carved.append(np.asarray(kw["free_configurations"]))
        return build(*args, **kw)

    monkeypatch.setattr(exploring, "map_obstacles", noting)
    monkeypatch.setattr(grasp_module, "map_obstacles", noting)
    link = Spy(SimLink(tiny_pantry(), 0))
    result = run(link, options(), tmp_path / "out")
    assert result.doc["grasped"] == 1
    robot, gripper = link.inner.robot, link.inner.gripper_model
    (approach,) = [t for t in link.sent if t.kind == "approach"]
    grasp_point = robot.T_world_frame(approach.q[-1], gripper.tcp_frame)[:3, 3]
    # The approach fused frames on its way in (so the rule matters here) …
    along = np.array([robot.T_world_frame(q, gripper.tcp_frame)[:3, 3] for q in approach.q])
    assert np.linalg.norm(along[0] - grasp_point) > 0.05
    # … yet no configuration carved free, before or after, has the tool near the grasp point.
    tools = np.array([robot.T_world_frame(q, gripper.tcp_frame)[:3, 3] for c in carved for q in c])
    assert len(tools) and np.min(np.linalg.norm(tools - grasp_point, axis=1)) > 0.05


def test_rendering_only_the_frames_the_loop_fuses_and_recording_nothing_changes_nothing_it_decides(
    grasp_run, tmp_path: Path
) -> None:
    eager_link, eager, _ = grasp_run
    link = Spy(SimLink(tiny_pantry(), 0, keyframes=True))
    lazy = run(link, options(), tmp_path / "out", keep=False)  # as a trial whose folder is deleted
    assert link.inner.rendered < eager_link.inner.rendered / 2
    assert sorted(p.name for p in (tmp_path / "out").iterdir()) == ["iterations", "run.json"]
    assert lazy.doc["session"] is None and eager.doc["session"] == "session"
    assert lazy.doc["frames"] == link.inner.rendered  # counted though not recorded
    same = ("outcome", "grasped", "missed", "collisions", "plans", "distance_m")
    assert {k: lazy.doc[k] for k in same} == {k: eager.doc[k] for k in same}
    assert [a["joints_at_close"] for a in lazy.doc["attempts"]] == [
        a["joints_at_close"] for a in eager.doc["attempts"]
    ]
    assert [t.q.tolist() for t in link.sent] == [t.q.tolist() for t in eager_link.sent]


@pytest.mark.parametrize("hidden", [1.0, 0.0])
def test_a_region_that_stops_being_found_is_explored_while_it_is_still_unknown(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch, hidden: float
) -> None:
    from occlugrasp_cli.live import exploring, loop

    found: list[Any] = []
    extract = exploring.extract_regions

    def once(*args: Any, **kw: Any) -> Any:
        fs = extract(*args, **kw)
        found.append(fs)
        return fs if len(found) == 1 else replace(fs, regions=(), reason="no clusters above the table")

    monkeypatch.setattr(exploring, "extract_regions", once)
    monkeypatch.setattr(loop._Run, "_hidden_share", lambda self, region: hidden)

    class Unknowing(Spy):
        """As a real robot: how many objects there are is not known, the search goes on after one."""

        def describe(self):
            return replace(super().describe(), objects=None)

    link = Unknowing(SimLink(tiny_pantry(), 0, keyframes=True))
    result = run(link, options(max_plans=3, budget=120.0), tmp_path / "out")
    assert found[0].regions  # the first extraction found the space behind the cereal box
    later = sorted((tmp_path / "out" / "iterations").glob("*/regions.json"))[1:]
    remembered = [json.loads(p.read_text())["remembered"] for p in later]
    if hidden:  # still unknown: planned toward again, until the plan limit
        assert remembered and all(n == len(found[0].regions) for n in remembered)
        assert result.doc["plans"] == 3 and result.doc["outcome"]["outcome"] == "budget"
    else:  # looked into: done at the first extraction that finds nothing
        assert remembered == [0] and result.doc["outcome"]["outcome"] == "done"
        assert result.doc["plans"] == 1


def test_ctrl_c_stops_the_arm_and_keeps_a_readable_record(tmp_path: Path) -> None:
    # Wait 1 is the start's look; 2 and 3 follow the first exploration; Ctrl-C comes during wait 4.
    link = Spy(SimLink(tiny_pantry(), 0), interrupt_at=4)
    result = run(link, options(), tmp_path / "out")
    assert result.outcome == "interrupted" and "Ctrl-C" in result.doc["outcome"]["reason"]
    doc = json.loads((tmp_path / "out" / "run.json").read_text())
    assert doc["outcome"]["outcome"] == "interrupted"
    # The arm was stopped part way along the one trajectory sent, and stays there.
    assert link.stops >= 1 and len(link.sent) == 1
    status = link.inner.wait(0.5)
    assert status.state == "stopped"
    traj = link.sent[0]
    assert 0 < status.t_s < traj.duration
    assert np.max(np.abs(status.q - traj.q[-1])) > 1e-3
    session_dir = tmp_path / "out" / "session"
    assert open_session(session_dir).poses.valid.all()
    assert len(list(open_session(session_dir).frames())) == doc["frames"] > 0
    assert len(messages(session_dir, TRAJECTORY_TOPIC)) == 1
    np.testing.assert_allclose(recorded_joints(session_dir)[-1], status.q, atol=1e-12)
    events = [json.loads(m.data) for _, m in messages(session_dir, EVENTS_TOPIC)]
    assert events[-1] == {"event": "end", "outcome": "interrupted", "reason": doc["outcome"]["reason"]}


def test_a_dry_run_sends_nothing(tmp_path: Path) -> None:
    link = Spy(SimLink(tiny_pantry(), 0))
    lines: list[str] = []
    result = run(link, options(dry_run=True), tmp_path / "out", progress=lines.append)
    assert result.outcome == "done" and "dry run" in result.doc["outcome"]["reason"]
    assert any("dry run: would send exploration" in line for line in lines), lines
    assert link.sent == [] and link.grips == [] and result.doc["distance_m"] == 0.0
    assert result.doc["plans"] == 1
    session_dir = tmp_path / "out" / "session"
    assert messages(session_dir, TRAJECTORY_TOPIC) == []
    q = recorded_joints(session_dir)
    np.testing.assert_array_equal(q[0], q[-1])
    np.testing.assert_array_equal(q[-1], link.inner.trial.start_joints)


class RunawayError(Exception):
    """The loop went on iterating where it should have stopped."""


def test_a_dry_run_with_a_handle_in_view_ends(tmp_path: Path) -> None:
    link = Spy(SimLink(tiny_pantry(occluded=False), 0))
    iterations = 0

    def progress(line: str) -> None:
        nonlocal iterations
        iterations += line.startswith("it ")
        if iterations > 2:
            raise RunawayError(line)

    result = run(link, options(dry_run=True), tmp_path / "out", progress=progress)
    assert result.outcome == "done" and link.sent == []


@pytest.mark.parametrize("existing", [False, True])
def test_a_map_over_the_memory_limit_leaves_nothing_half_written(tmp_path: Path, existing: bool) -> None:
    # The map's size is known only after the first look (its bounds come from it): the session
    # recorded until then, and the folders made for it, go again with the error.
    out = tmp_path / "runs" / "out"
    if existing:
        out.mkdir(parents=True)
    with pytest.raises(FusionError, match="the map would need"):
        run(Spy(SimLink(tiny_pantry(), 0)), options(bounds=None, voxel_size=1e-5), out)
    assert sorted(p.name for p in tmp_path.rglob("*")) == (["out", "runs"] if existing else [])


def test_run_refuses_a_folder_in_use(tmp_path: Path) -> None:
    out = tmp_path / "out"
    out.mkdir()
    (out / "keep.txt").write_text("mine\n")
    with pytest.raises(RunError, match="not empty"):
        run(Spy(SimLink(tiny_pantry(), 0)), options(), out)
    assert sorted(p.name for p in out.iterdir()) == ["keep.txt"]


@pytest.mark.parametrize(
    ("kw", "needle"),
    [
        ({"method": "random"}, "--method must be one of optimize, sample"),
        ({"horizon": 0}, "--horizon"),
        ({"samples": 0}, "--samples"),
        ({"budget": -1.0}, "--budget"),
        ({"budget": 0.0}, "--budget"),
        ({"voxel_size": 0.0}, "--voxel-size"),
        ({"seed": -2}, "--seed"),
        ({"drop_joints": (0.0, float("nan"))}, "--drop-joints"),
        ({"horizon": 1000}, "--horizon 1000: 1,000 planning steps, over the limit"),
        ({"method": "sample", "samples": 10**8}, "--samples 100000000"),
    ],
)
def test_bad_run_options(kw: dict[str, Any], needle: str) -> None:
    with pytest.raises(OcclugraspError, match=needle):  # RunError, or LimitError for sizes
        RunOptions(**kw)


def _handle(centre: np.ndarray, radius: float) -> Handle:
    return Handle("h0", centre, np.array([0.0, 0.0, 1.0]), radius, 0.1, ())


def test_an_edge_is_not_a_handle_but_a_free_standing_cylinder_is() -> None:
    rng = np.random.default_rng(0)
    z = rng.uniform(-0.05, 0.05, 4000)
    # A box's vertical edge at the origin, its faces along +x and +y, rounded to a 1.5 cm "handle".
    s = rng.uniform(0.0, 0.1, 4000)
    faces = np.where(rng.random(4000) < 0.5, 0, 1)
    edge = np.zeros((4000, 3))
    edge[np.arange(4000), faces] = s
    edge[:, 2] = z
    cylinder = np.stack([0.02 * np.cos(s * 60), 0.02 * np.sin(s * 60), z], axis=1)
    for points, handle, kept in (
        (edge, _handle(np.array([0.015, 0.015, 0.0]), 0.015), False),
        (cylinder, _handle(np.zeros(3), 0.02), True),
    ):
        detection = HandleDetection(True, (handle,), (), "")
        out = _isolated(detection, points)
        assert out.found is kept and len(out.handles) == int(kept)
        if not kept:
            assert "edge" in out.reason


def test_a_cylinder_that_goes_on_past_both_ends_is_not_a_handle() -> None:
    rng = np.random.default_rng(1)
    z = rng.uniform(-0.3, 0.3, 12000)  # a 60 cm pole (or a board's rounded edge), detected in its middle
    a = rng.uniform(0, 2 * np.pi, 12000)
    pole = np.stack([0.02 * np.cos(a), 0.02 * np.sin(a), z], axis=1)
    out = _isolated(HandleDetection(True, (_handle(np.zeros(3), 0.02),), (), ""), pole)
    assert not out.found and "past both ends" in out.reason
    ends_on_one_side = pole[pole[:, 2] < 0.06]  # the same pole ending just above the "handle"
    assert _isolated(HandleDetection(True, (_handle(np.zeros(3), 0.02),), (), ""), ends_on_one_side).found


def test_a_board_edge_half_seen_is_not_a_handle_but_a_dispenser_on_a_board_is() -> None:
    # The front edge of a 2 cm shelf board, rounded to a 1.2 cm "cylinder" (axis z here): its front
    # half seen, the board's faces (y = ±1 cm) sparsely seen beside it (a quarter of the shell's
    # points in the side ring) and the edge going on past both ends at 40 % of its density. Each
    # sign alone is too weak; together they are an edge. A dispenser standing on a board with its
    # nozzle above has surface beyond both ends too, but no side ring.
    rng = np.random.default_rng(3)

    def half_cylinder(n: int, z0: float, z1: float) -> np.ndarray:
        a, z = rng.uniform(np.pi / 2, 3 * np.pi / 2, n), rng.uniform(z0, z1, n)
        return np.stack([0.012 * np.cos(a), 0.012 * np.sin(a), z], axis=1)

    shell = half_cylinder(2000, -0.05, 0.05)
    beyond = np.vstack([half_cylinder(800, 0.05, 0.15), half_cylinder(800, -0.15, -0.05)])
    faces = np.stack(
        [
            rng.uniform(0.023, 0.05, 500),
            np.where(rng.random(500) < 0.5, -0.01, 0.01),
            rng.uniform(-0.05, 0.05, 500),
        ],
        axis=1,
    )
    handle = Handle("h0", np.zeros(3), np.array([0.0, 0.0, 1.0]), 0.012, 0.1, ())
    board = _isolated(HandleDetection(True, (handle,), (), ""), np.vstack([shell, beyond, faces]))
    assert not board.found and "edge" in board.reason
    dispenser = np.vstack([shell, half_cylinder(800, 0.05, 0.15), half_cylinder(600, -0.15, -0.05)])
    assert _isolated(HandleDetection(True, (handle,), (), ""), dispenser).found
    for only in (np.vstack([shell, beyond]), np.vstack([shell, faces])):  # one sign alone: kept
        assert _isolated(HandleDetection(True, (handle,), (), ""), only).found


def test_the_rim_of_a_thin_wall_is_not_a_handle() -> None:
    # The top of a 1 cm wall along z (faces x = ±0.005, top at y = 0.03), fitted as a 3 cm
    # "cylinder" whose axis lies inside the wall 3 cm below its top: the wall’s faces lie within
    # the radius, not on it, and go on along the rim past both ends.
    rng = np.random.default_rng(2)
    n = 20000
    z = rng.uniform(-0.16, 0.16, n)
    y = rng.uniform(-0.03, 0.03, n)  # the wall seen near its top only: no side ring
    x = np.where(rng.random(n) < 0.5, -0.005, 0.005)
    top = rng.random(n) < 0.1
    y[top], x[top] = 0.03, rng.uniform(-0.005, 0.005, int(top.sum()))
    wall = np.stack([x, y, z], axis=1)
    out = _isolated(HandleDetection(True, (_handle(np.zeros(3), 0.03),), (), ""), wall)
    assert not out.found and "past both ends" in out.reason


def _mapped_run(tmp_path: Path) -> Any:
    """A run of the tiny pantry after its first look: map made and fused."""
    from occlugrasp_cli.live.loop import _Run

    r = _Run(SimLink(tiny_pantry(), 0), options(), tmp_path / "out", None)
    r.hold(0.5)
    r.make_map()
    r.sync()
    assert r.map is not None
    return r


def _look_from_the_other_side(r: Any, centre: np.ndarray) -> None:
    """Fuse what a camera on the far side of ``centre`` sees (the simulator renders it)."""
    from occlugrasp_cli.robot import look_at

    T = look_at(np.array([0.95, 0.25, 0.45]), centre)
    depth = r.link._world.renderer.render(T, np.random.default_rng(0))
    r.map.integrate_depth(depth, r.info.intrinsics, T)


def test_a_handle_that_could_not_be_grasped_is_planned_again_only_when_more_is_seen(tmp_path: Path) -> None:
    from occlugrasp_cli.live.loop import _key

    r = _mapped_run(tmp_path)
    handle = _handle(np.array([0.62, -0.05, 0.06]), 0.025)
    assert not r._failed_before(handle)
    r.unplannable[_key(handle.centre)] = r._observed_near(handle.centre)
    assert r._failed_before(handle)
    moved = _handle(handle.centre + 0.01, 0.025)  # searched anew by the tracker: a new handle
    assert not r._failed_before(moved)
    # A view from the other side shows the space around it: worth planning again.
    _look_from_the_other_side(r, handle.centre)
    assert not r._failed_before(handle)
    r.recorder.close()


def test_a_grasp_the_safety_checks_refuse_is_not_a_miss_and_is_planned_again_when_more_is_seen(
    tmp_path: Path,
) -> None:
    from types import SimpleNamespace

    r = _mapped_run(tmp_path)
    handle = _handle(np.array([0.62, -0.05, 0.06]), 0.025)
    q = np.stack([r.q_now, r.q_now + 0.01])
    plan = SimpleNamespace(path=q, approach=q[::-1], t_s=np.array([0.0, 1.0, 2.0]))
    r.send = lambda traj, what: None  # the guard refused it: nothing was sent
    assert r._attempt(plan, handle) == "refused"
    assert r.attempts == [] and r.tried == []  # neither an attempt nor a miss
    assert r._failed_before(handle)  # not planned again at once ...
    _look_from_the_other_side(r, handle.centre)
    assert not r._failed_before(handle)  # ... but once more is seen around it
    r.recorder.close()


def test_with_no_plan_to_execute_the_camera_backs_off_along_its_view_or_up(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    from occlugrasp_cli.live import exploring

    r = _mapped_run(tmp_path)
    backed = r.back_off()
    assert backed is not None
    traj, where = backed
    assert where in ("8 cm along its view", "8 cm up")
    before, after = r.robot.T_world_camera(traj.q[0]), r.robot.T_world_camera(traj.q[-1])
    moved = after[:3, 3] - before[:3, 3]
    direction = -before[:3, 2] if "view" in where else np.array([0.0, 0.0, 1.0])
    np.testing.assert_allclose(moved, 0.08 * direction, atol=2e-3)
    assert before[:3, 2] @ after[:3, 2] > np.cos(np.radians(1.0))  # still looking the same way
    assert r.guard.check(traj, r.q_now).ok
    # Where the camera can't back off (no IK), the arm goes part of the way back to its start
    # (at most 0.3 rad a joint); at the start there is no way back.
    monkeypatch.setattr(exploring, "solve_ik", lambda *a, **k: SimpleNamespace(found=False))
    r.q_start = r.q_now.copy()
    assert r.back_off() is None
    r.q_start = r.q_now - np.sign(r.q_now) * 0.05  # a little way toward the middle of the range
    backed = r.back_off()
    assert backed is not None
    traj, where = backed
    assert where == "100% of the way to the start"
    np.testing.assert_allclose(traj.q[-1], r.q_start, atol=1e-9)
    r.recorder.close()
