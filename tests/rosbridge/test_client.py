"""RosbridgeClient (websockets) against occlugrasp's rosbridge server and a raw misbehaving server."""

from __future__ import annotations

import json
import threading
from collections.abc import Iterator

import numpy as np
import pytest
from websockets.sync.server import ServerConnection, serve

from occlugrasp_cli.rosbridge import depth_image, depth_of
from occlugrasp_cli.rosbridge.client import ClientError, NotConnectedError, RosbridgeClient
from occlugrasp_cli.rosbridge.server import ActionGoal, RosbridgeServer

from ..waiting import until


@pytest.fixture()
def server() -> Iterator[RosbridgeServer]:
    with RosbridgeServer() as s:
        yield s


def test_cbor_and_json_subscribers_get_the_same_image(server) -> None:
    client = RosbridgeClient(f"ws://127.0.0.1:{server.port}")
    try:
        as_json: list[dict] = []
        as_cbor: list[dict] = []
        client.subscribe("/depth", "sensor_msgs/msg/Image", as_json.append)
        other = RosbridgeClient(f"ws://127.0.0.1:{server.port}")
        other.subscribe("/depth", "sensor_msgs/msg/Image", as_cbor.append, compression="cbor")
        assert until(lambda: server.received.get("subscribe") == 2)
        depth = np.random.default_rng(1).uniform(0.3, 2.0, (48, 64)).astype(np.float32)
        msg = depth_image(5, depth, "cam", binary=True)
        server.publish("/depth", {**msg, "k": [0.5, 1.5, 2.0]}, latest_only=True)
        assert until(lambda: as_json and as_cbor)
        j, c = as_json[0], as_cbor[0]
        assert isinstance(j["data"], str) and isinstance(c["data"], bytes)  # base64 / raw bytes
        assert len(c["data"]) == 48 * 64 * 2
        np.testing.assert_array_equal(depth_of(j), depth_of(c))
        np.testing.assert_allclose(depth_of(c), np.round(depth * 1000) / 1000, atol=1e-6)
        assert j["k"] == c["k"] == [0.5, 1.5, 2.0]  # a float64 typed array in CBOR, a list again
        other.close()
    finally:
        client.close()


def test_a_goal_gets_feedback_and_its_result_and_a_cancel_reaches_the_server(server) -> None:
    goals: list[ActionGoal] = []

    def run(goal: ActionGoal) -> None:
        goals.append(goal)
        goal.feedback({"index": 1})
        goal.cancelled.wait(5)
        goal.finish("canceled", {"error_code": -1, "error_string": "cancelled"})

    server.on_action("/arm", lambda g: threading.Thread(target=run, args=(g,), daemon=True).start())
    client = RosbridgeClient(f"ws://127.0.0.1:{server.port}")
    try:
        results: list[dict] = []
        feedback: list[dict] = []
        goal_id = client.send_goal(
            "/arm", "control_msgs/action/FollowJointTrajectory", {"a": 1}, results.append, feedback.append
        )
        assert until(lambda: feedback == [{"index": 1}])
        client.cancel_goal("/arm", goal_id)
        assert until(lambda: results)
        assert results[0]["status"] == 5 and results[0]["result"] is True
        assert goals[0].args == {"a": 1} and goals[0].id == goal_id
    finally:
        client.close()


class _Misbehaving:
    """A raw WebSocket server that sends what a broken or foreign server might, then a good message."""

    FRAMES = (
        "not json",
        b"\xff\xfe\x00 not cbor",
        "[1, 2]",
        '{"op": "status", "level": "error", "msg": "Unknown operation"}',
        '{"op": "frobnicate"}',
        '{"op": "publish", "topic": "/t", "msg": 5}',
        '{"op": "publish", "topic": "/t", "msg": {"boom": true}}',  # its callback raises
        '{"op": "action_result", "id": "nobody", "values": {}}',
        '{"op": "publish", "topic": "/t", "msg": {"data": "good"}}',
    )

    def __init__(self) -> None:
        self.subscribed = threading.Event()
        self.drop = threading.Event()
        self._server = serve(self._handle, "127.0.0.1", 0)
        self.port = self._server.socket.getsockname()[1]
        threading.Thread(target=self._server.serve_forever, daemon=True).start()

    def _handle(self, ws: ServerConnection) -> None:
        json.loads(ws.recv())  # the subscribe
        self.subscribed.set()
        for frame in self.FRAMES:
            ws.send(frame)
        self.drop.wait(10)
        ws.close(1011, "dropped")

    def close(self) -> None:
        self._server.shutdown()


def test_malformed_and_unexpected_messages_are_logged_and_survived(caplog) -> None:
    bad = _Misbehaving()
    closed: list[str] = []
    client = RosbridgeClient(f"ws://127.0.0.1:{bad.port}", name="control", on_close=closed.append)
    try:
        got: list[dict] = []

        def on_t(msg: dict) -> None:
            if msg.get("boom"):
                raise KeyError("boom")
            got.append(msg)

        client.subscribe("/t", "std_msgs/msg/String", on_t)
        assert until(lambda: got)
        assert got == [{"data": "good"}]  # what came after the garbage still came
        assert client.unexpected == len(_Misbehaving.FRAMES) - 1 and client.connected
        assert "rosbridge control connection" in caplog.text and "Unknown operation" in caplog.text
        # A pending goal ends when its connection does, and nothing is sent on a closed one.
        results: list[dict] = []
        client.send_goal("/a", "x/action/Y", {}, results.append)
        bad.drop.set()
        assert until(lambda: closed and results)
        assert len(closed) == 1 and results[0]["result"] is False and "closed" in results[0]["values"]
        with pytest.raises(NotConnectedError, match="nothing sent"):
            client.publish("/t", "std_msgs/msg/String", {"data": "late"})
    finally:
        client.close()
        bad.close()


def test_no_server_is_a_client_error() -> None:
    with pytest.raises(ClientError, match=r"no rosbridge server answers at ws://127\.0\.0\.1:1"):
        RosbridgeClient("ws://127.0.0.1:1", timeout_s=1.0)
