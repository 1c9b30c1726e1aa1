"""A rosbridge client on ``websockets`` (docs/robot.md, "Why not roslibpy"): one connection, one
reader thread, nothing queued while disconnected.

What a robot client needs of rosbridge_suite's protocol: ``subscribe`` (with ``throttle_rate``,
``queue_length`` and ``compression`` ``"none"`` or ``"cbor"``), ``advertise`` / ``publish``,
``send_action_goal`` / ``cancel_action_goal`` with their ``action_feedback`` and ``action_result``.

- A CBOR subscription arrives as binary frames (rosbridge_library's cbor_conversion): ``uint8[]``
  as byte strings (a depth image's 614 kB without base64), numeric arrays as RFC 8746 typed arrays
  (tags 64–86, little-endian), decoded here to lists (``bytes`` for uint8).
- Every callback runs on this connection's reader thread: a slow one delays only its own
  connection (a depth decode never delays the joint states on another connection).
- A send on a closed connection raises :class:`NotConnectedError`; nothing is kept to be sent later, so
  nothing stale can be replayed (roslibpy queues what is sent while disconnected and replays it).
- A malformed or unexpected frame (not JSON or CBOR, an unknown op, an error ``status``, a
  callback that raises) is logged, counted in :attr:`RosbridgeClient.unexpected`, and skipped.
"""

from __future__ import annotations

import contextlib
import itertools
import json
import logging
import threading
import time
from collections.abc import Callable
from typing import Any

import cbor2
import numpy as np
from websockets.exceptions import ConnectionClosed, InvalidHandshake, InvalidURI
from websockets.sync.client import ClientConnection, connect

from ..errors import OcclugraspError

__all__ = ["COMPRESSIONS", "ClientError", "NotConnectedError", "RosbridgeClient"]

log = logging.getLogger(__name__)

COMPRESSIONS = ("none", "cbor")
_MAX_MESSAGE = 16 << 20  # [B] a 640×480 32FC1 image is 1.6 MB of JSON
# RFC 8746 typed arrays as rosbridge's cbor_conversion tags them (always little-endian).
_TYPED = {64: "u1", 69: "<u2", 70: "<u4", 71: "<u8", 72: "i1", 77: "<i2", 78: "<i4", 79: "<i8"}
_TYPED |= {85: "<f4", 86: "<f8"}


class ClientError(OcclugraspError):
    """No rosbridge server answers, or it spoke something that is not the protocol."""


class NotConnectedError(ClientError):
    """A send on a connection that is closed (nothing was sent, nothing is kept for later)."""


def _typed_array(a: Any, b: Any) -> Any:
    """cbor2's tag hook: (decoder, tag) in cbor2 5, (tag, immutable) in cbor2 6."""
    tag = a if isinstance(a, cbor2.CBORTag) else b
    kind = _TYPED.get(tag.tag)
    if kind is None or not isinstance(tag.value, bytes):
        return tag
    if kind == "u1":
        return tag.value
    return np.frombuffer(tag.value, dtype=kind).tolist()


Callback = Callable[[dict[str, Any]], None]


class RosbridgeClient:
    """One WebSocket connection to a rosbridge server at ``url`` (``ws://HOST:PORT``).

    ``on_close(reason)`` is called once, on the reader thread, when the connection ends for any
    reason other than :meth:`close`. Raises :class:`ClientError` when no server answers within
    ``timeout_s`` [s].
    """

    def __init__(
        self,
        url: str,
        *,
        name: str = "rosbridge",
        timeout_s: float = 10.0,
        on_close: Callable[[str], None] | None = None,
    ) -> None:
        self.url, self.name = url, name
        self._on_close = on_close
        self._exit = contextlib.ExitStack()
        try:
            self._ws: ClientConnection = self._exit.enter_context(
                connect(
                    url,
                    open_timeout=timeout_s,
                    compression=None,  # rosbridge's default; zlib on every depth frame costs more than it saves
                    max_size=_MAX_MESSAGE,
                    ping_interval=5.0,
                    ping_timeout=5.0,
                )
            )
        except (OSError, TimeoutError, InvalidHandshake, InvalidURI) as err:
            raise ClientError(f"no rosbridge server answers at {url} ({name} connection: {err})") from err
        self._send_lock = threading.Lock()
        self._ids = itertools.count(1)
        self._topics: dict[str, dict[str, Callback]] = {}  # topic → subscription id → callback
        self._goals: dict[str, tuple[Callback, Callback | None]] = {}  # goal id → (result, feedback)
        self._advertised: set[str] = set()
        self._closing = False
        self.connected = True
        self.closed_at: float | None = None  # [monotonic s] when the end was noticed
        self.close_reason = ""
        self.unexpected = 0  # malformed or unexpected frames, skipped
        self._kinds: dict[str, int] = {}
        self._reader = threading.Thread(target=self._read, name=f"rosbridge-{name}", daemon=True)
        self._reader.start()

    # -- sending -------------------------------------------------------------------------------

    def _send(self, doc: dict[str, Any]) -> None:
        if not self.connected:
            raise NotConnectedError(f"the {self.name} connection to {self.url} is closed: nothing sent")
        text = json.dumps(doc)
        try:
            with self._send_lock:
                self._ws.send(text)
        except ConnectionClosed as err:
            raise NotConnectedError(f"the {self.name} connection to {self.url} closed: nothing sent") from err

    def subscribe(
        self,
        topic: str,
        msg_type: str,
        callback: Callback,
        *,
        throttle_ms: int = 0,
        queue_length: int = 0,
        compression: str = "none",
    ) -> str:
        """Call ``callback(msg)`` for each message on ``topic``; the subscription's id."""
        if compression not in COMPRESSIONS:
            raise ClientError(f"unknown compression {compression!r}; valid: {', '.join(COMPRESSIONS)}")
        sub_id = f"subscribe:{topic}:{next(self._ids)}"
        self._topics.setdefault(topic, {})[sub_id] = callback
        doc: dict[str, Any] = {"op": "subscribe", "id": sub_id, "topic": topic, "type": msg_type}
        doc |= {
            "throttle_rate": int(throttle_ms),
            "queue_length": int(queue_length),
            "compression": compression,
        }
        try:
            self._send(doc)
        except NotConnectedError:
            self._topics[topic].pop(sub_id, None)
            raise
        return sub_id

    def unsubscribe(self, sub_id: str) -> None:
        topic = sub_id.split(":", 1)[1].rsplit(":", 1)[0]
        self._topics.get(topic, {}).pop(sub_id, None)
        self._send({"op": "unsubscribe", "id": sub_id, "topic": topic})

    def publish(self, topic: str, msg_type: str, msg: dict[str, Any]) -> None:
        """Publish ``msg`` on ``topic`` (advertised as ``msg_type`` first, once)."""
        if topic not in self._advertised:
            self._send({"op": "advertise", "id": f"advertise:{topic}", "topic": topic, "type": msg_type})
            self._advertised.add(topic)
        self._send({"op": "publish", "id": f"publish:{topic}:{next(self._ids)}", "topic": topic, "msg": msg})

    def send_goal(
        self,
        action: str,
        action_type: str,
        args: dict[str, Any],
        on_result: Callback,
        on_feedback: Callback | None = None,
    ) -> str:
        """Send an action goal; the goal's id. ``on_result`` gets the ``action_result`` frame (its
        ``status``, ``values`` and ``result``), once."""
        goal_id = f"send_action_goal:{action}:{next(self._ids)}"
        self._goals[goal_id] = (on_result, on_feedback)
        doc = {"op": "send_action_goal", "id": goal_id, "action": action, "action_type": action_type}
        try:
            self._send({**doc, "args": args, "feedback": on_feedback is not None})
        except NotConnectedError:
            self._goals.pop(goal_id, None)
            raise
        return goal_id

    def cancel_goal(self, action: str, goal_id: str) -> None:
        self._send({"op": "cancel_action_goal", "id": goal_id, "action": action})

    def close(self) -> None:
        """Close the connection (no ``on_close`` call for this one)."""
        self._closing = True
        self.connected = False
        self._exit.close()
        if threading.current_thread() is not self._reader:
            self._reader.join(timeout=5)

    # -- receiving (the reader thread) -----------------------------------------------------------

    def _read(self) -> None:
        reason = "closed by the server"
        try:
            for frame in self._ws:
                self._dispatch(frame)
        except ConnectionClosed as err:
            reason = f"closed ({err})"
        except OSError as err:  # the socket failed under the connection
            reason = f"failed ({err})"
        self.connected = False
        self.closed_at = time.monotonic()
        self.close_reason = reason
        if not self._closing and self._on_close is not None:
            self._on_close(reason)
        goals, self._goals = list(self._goals.values()), {}
        for callback, _ in goals:  # goals of a lost connection end with it (after on_close has said why)
            lost = f"the {self.name} connection {reason} before the result came"
            self._call(callback, {"op": "action_result", "status": 0, "result": False, "values": lost})

    def _skip(self, kind: str, why: str, frame: str | bytes) -> None:
        self._count(kind, f"{why}: {frame[:80]!r}")

    def _count(self, kind: str, what: str) -> None:
        """Count a skipped message; log the first few of each ``kind`` and then every 1000th (a peer
        may send many)."""
        self.unexpected += 1
        n = self._kinds[kind] = self._kinds.get(kind, 0) + 1
        if n <= 3 or n % 1000 == 0:
            log.warning("rosbridge %s connection: %s, skipped (%d of this kind)", self.name, what, n)

    def _dispatch(self, frame: str | bytes) -> None:
        try:
            msg = cbor2.loads(frame, tag_hook=_typed_array) if isinstance(frame, bytes) else json.loads(frame)
        except (ValueError, cbor2.CBORDecodeError):
            self._skip("frame", "a frame that is neither JSON nor CBOR", frame)
            return
        op = msg.get("op") if isinstance(msg, dict) else None
        if op == "publish" and isinstance(msg.get("msg"), dict):
            for callback in list(self._topics.get(str(msg.get("topic")), {}).values()):
                self._call(callback, msg["msg"])
        elif op == "action_feedback" and msg.get("id") in self._goals:
            feedback = self._goals[msg["id"]][1]
            if feedback is not None and isinstance(msg.get("values"), dict):
                self._call(feedback, msg["values"])
        elif op == "action_result" and msg.get("id") in self._goals:
            callback, _ = self._goals.pop(msg["id"])
            self._call(callback, msg)
        elif op == "status":  # rosbridge ROS 1 reports errors so (ROS 2's sends none)
            self._skip("status", f"the server says {msg.get('level')}: {msg.get('msg')}", frame)
        else:
            self._skip("op", f"an unexpected message (op {op!r})", frame)

    def _call(self, callback: Callback, msg: dict[str, Any]) -> None:
        try:
            callback(msg)
        except Exception as err:  # a peer's message must not end the reader thread
            self._count("handler", f"a message its handler refused ({type(err).__name__}: {err})")
