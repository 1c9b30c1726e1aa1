"""A rosbridge-protocol server (docs/notes/rosbridge.md §1, §7): what rosbridge_server does for
the ops a robot client uses, served from this process.

It runs in a thread of its own with its own asyncio loop; every method is safe to call from any
thread. Topics are published with :meth:`RosbridgeServer.publish` (encoded once per wire format,
sent to every subscriber; a latched topic's last message also goes to later subscribers). A
subscription asks for JSON text (``compression`` ``"none"``, ``bytes`` values as base64, as
rosbridge sends ``uint8[]``) or CBOR binary frames (``"cbor"``: ``bytes`` as byte strings, lists of
floats as RFC 8746 float64 typed arrays, as rosbridge_library's cbor_conversion does). A client's
``publish`` reaches the callback given to :meth:`on_publish`; a ``send_action_goal`` reaches the
handler given to :meth:`on_action` as an :class:`ActionGoal`, answered with feedback and one
result, and cancelled by ``cancel_action_goal``. Like rosbridge, a malformed or unknown message
is logged and dropped (no ``status`` op); unlike old rosbridge, a goal never blocks the
connection. Each connection has one writer: replies wait in order, and a topic published with
``latest_only`` keeps only its newest message for a slow client (depth frames), so control
traffic never waits behind images.
"""

from __future__ import annotations

import asyncio
import base64
import json
import logging
import threading
import time
from collections import deque
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any

import cbor2
import numpy as np
from websockets.asyncio.server import Server, ServerConnection, serve
from websockets.exceptions import ConnectionClosed

from ..errors import OcclugraspError

__all__ = ["GOAL_STATUS", "ActionGoal", "RosbridgeServer", "ServerError"]

log = logging.getLogger(__name__)

# action_msgs/msg/GoalStatus values an action_result carries.
GOAL_STATUS = {"succeeded": 4, "canceled": 5, "aborted": 6}
_MAX_MESSAGE = 16 << 20  # [B] a 640×480 32FC1 image is 1.6 MB of JSON


class ServerError(OcclugraspError):
    """The server could not start (address in use, bad host)."""


@dataclass(eq=False)
class ActionGoal:
    """One ``send_action_goal``: ``id``, ``action`` name, ``action_type`` and the goal ``args``.

    Answer with :meth:`feedback` (any number) and then exactly one of :meth:`finish` or
    :meth:`reject`; later answers are ignored. ``cancelled`` is set when the client cancels.
    """

    id: str
    action: str
    action_type: str
    args: dict[str, Any]
    _server: RosbridgeServer
    _connection: _Connection
    cancelled: threading.Event = field(default_factory=threading.Event)
    _done: bool = False

    def feedback(self, values: dict[str, Any]) -> None:
        if not self._done:
            self._server._send(
                self._connection,
                {"op": "action_feedback", "id": self.id, "action": self.action, "values": values},
            )

    def finish(self, status: str, values: dict[str, Any]) -> None:
        """The result: ``status`` one of :data:`GOAL_STATUS` (rosbridge sends ``result: true`` for each)."""
        if self._done:
            return
        self._done = True
        self._connection.goals.pop(self.id, None)
        reply = {"op": "action_result", "id": self.id, "action": self.action, "values": values}
        self._server._send(self._connection, {**reply, "status": GOAL_STATUS[status], "result": True})

    def reject(self, why: str) -> None:
        """A goal that is not accepted: ``result: false`` with the reason, as rosbridge reports failures."""
        if self._done:
            return
        self._done = True
        self._connection.goals.pop(self.id, None)
        reply = {"op": "action_result", "id": self.id, "action": self.action, "values": why}
        self._server._send(self._connection, {**reply, "status": 0, "result": False})


COMPRESSIONS = ("none", "cbor")
Frame = str | bytes  # a text frame (JSON) or a binary one (CBOR)


def _json_default(value: Any) -> Any:
    if isinstance(value, (bytes, bytearray, memoryview)):
        return base64.b64encode(value).decode("ascii")
    raise TypeError(f"{type(value).__name__} is not a ROS message field")


def _cbor_values(value: Any) -> Any:
    if isinstance(value, dict):
        return {k: _cbor_values(v) for k, v in value.items()}
    if isinstance(value, list):
        if value and all(type(v) is float for v in value):
            return cbor2.CBORTag(86, np.asarray(value, dtype="<f8").tobytes())
        return [_cbor_values(v) for v in value]
    return value


def encode(doc: dict[str, Any], compression: str) -> Frame:
    """A protocol message as a frame of ``compression`` (:data:`COMPRESSIONS`)."""
    if compression == "cbor":
        return cbor2.dumps(_cbor_values(doc))
    return json.dumps(doc, default=_json_default)


@dataclass(eq=False)
class _Subscription:
    throttle_ns: int = 0
    compression: str = "none"
    last_ns: int = -(1 << 62)


@dataclass(eq=False)
class _Connection:
    ws: ServerConnection
    subscriptions: dict[str, _Subscription] = field(default_factory=dict)
    control: deque[Frame] = field(default_factory=deque)  # replies and FIFO topics, in order
    latest: dict[str, Frame] = field(default_factory=dict)  # latest_only topics: the newest message
    ready: asyncio.Event = field(default_factory=asyncio.Event)
    goals: dict[str, ActionGoal] = field(default_factory=dict)


class RosbridgeServer:
    """A rosbridge-protocol WebSocket server on ``host``:``port`` (0: any free port)."""

    def __init__(self, host: str = "127.0.0.1", port: int = 0) -> None:
        self.host, self._want_port = host, port
        self.port = 0
        self._loop: asyncio.AbstractEventLoop | None = None
        self._thread: threading.Thread | None = None
        self._server: Server | None = None
        self._stopped: asyncio.Event | None = None
        self._connections: set[_Connection] = set()
        self._latched: dict[str, dict[str, Any]] = {}
        self._wants: dict[str, frozenset[str]] = {}  # topic → compressions its subscribers ask for
        self._publish_handlers: dict[str, Callable[[dict[str, Any]], None]] = {}
        self._action_handlers: dict[str, Callable[[ActionGoal], None]] = {}
        self.refuse_connections = False  # a fault for tests: new connections are closed at once
        self.delay_s = 0.0  # a fault for tests: [s] every message to a client leaves this much later
        # Whether a goal whose client's connection closed is cancelled (rosbridge versions differ:
        # off, the client alone must stop the arm).
        self.cancel_goals_of_lost_clients = True
        self.received: dict[str, int] = {}  # ops received, by op (for tests and logs)
        # (monotonic time [s], the message) of each publish, goal and cancel received, newest last.
        self.log: deque[tuple[float, dict[str, Any]]] = deque(maxlen=10_000)

    # -- life ----------------------------------------------------------------------------------

    def start(self) -> int:
        """Listen; the port. Raises :class:`ServerError` when the address can't be bound."""
        started = threading.Event()
        failure: list[BaseException] = []

        def main() -> None:
            loop = asyncio.new_event_loop()
            self._loop = loop
            try:
                loop.run_until_complete(self._serve(started))
            except OSError as err:
                failure.append(err)
                started.set()
            finally:
                loop.close()

        self._thread = threading.Thread(target=main, name="rosbridge-server", daemon=True)
        self._thread.start()
        started.wait()
        if failure:
            raise ServerError(f"can't listen on {self.host}:{self._want_port}: {failure[0]}") from failure[0]
        return self.port

    async def _serve(self, started: threading.Event) -> None:
        self._stopped = asyncio.Event()
        # No permessage-deflate: zlib on every 0.8 MB depth frame costs more than the bytes it saves.
        async with serve(
            self._handle, self.host, self._want_port, compression=None, max_size=_MAX_MESSAGE
        ) as server:
            self._server = server
            self.port = server.sockets[0].getsockname()[1]
            started.set()
            await self._stopped.wait()

    def stop(self) -> None:
        """Close every connection and stop listening."""
        if self._loop is not None and self._stopped is not None and self._thread is not None:
            self._loop.call_soon_threadsafe(self._stopped.set)
            self._thread.join(timeout=10)
        self._thread = None

    def __enter__(self) -> RosbridgeServer:
        self.start()
        return self

    def __exit__(self, *exc: object) -> None:
        self.stop()

    def drop_connections(self, subscribed_to: str | None = None) -> int:
        """Close every client's connection, or those subscribed to ``subscribed_to`` (as a network
        fault would); the server goes on listening. How many were closed."""
        if self._loop is None:
            return 0
        chosen = [
            c for c in list(self._connections) if subscribed_to is None or subscribed_to in c.subscriptions
        ]
        for c in chosen:
            asyncio.run_coroutine_threadsafe(c.ws.close(1011, "dropped"), self._loop)
        return len(chosen)

    @property
    def connections(self) -> int:
        return len(self._connections)

    # -- what the robot side offers --------------------------------------------------------

    def publish(
        self, topic: str, msg: dict[str, Any], *, latch: bool = False, latest_only: bool = False
    ) -> None:
        """Send ``msg`` on ``topic`` to its subscribers (``latch``: and to later ones); ``latest_only``:
        a slow subscriber gets the newest message, not a backlog. ``bytes`` values are ``uint8[]``.

        Encoded here, in the caller's thread, once for each wire format a subscriber asks for."""
        doc = {"op": "publish", "topic": topic, "msg": msg}
        frames = {c: encode(doc, c) for c in self._wants.get(topic, ())}
        if self._loop is not None:
            self._loop.call_soon_threadsafe(
                self._later, self._fan_out, topic, doc, frames, latch, latest_only
            )

    def on_publish(self, topic: str, callback: Callable[[dict[str, Any]], None]) -> None:
        """Call ``callback(msg)`` (on the server's thread: return quickly) for each client publish on ``topic``."""
        self._publish_handlers[topic] = callback

    def on_action(self, action: str, handler: Callable[[ActionGoal], None]) -> None:
        """Call ``handler(goal)`` (on the server's thread: return quickly) for each goal sent to ``action``."""
        self._action_handlers[action] = handler

    # -- the loop's side -----------------------------------------------------------------------

    def _update_wants(self, topic: str) -> None:
        wanted = {s.compression for c in self._connections if (s := c.subscriptions.get(topic)) is not None}
        self._wants[topic] = frozenset(wanted)

    def _later(self, call: Callable[..., None], *args: Any) -> None:
        """``call(*args)`` now, or :attr:`delay_s` later (the loop's thread)."""
        if self.delay_s > 0 and self._loop is not None:
            self._loop.call_later(self.delay_s, call, *args)
        else:
            call(*args)

    def _fan_out(
        self, topic: str, doc: dict[str, Any], frames: dict[str, Frame], latch: bool, latest_only: bool
    ) -> None:
        if latch:
            self._latched[topic] = doc
        now = self._loop.time() if self._loop is not None else 0.0
        now_ns = int(now * 1e9)
        for c in self._connections:
            sub = c.subscriptions.get(topic)
            if sub is None:
                continue
            if sub.throttle_ns and now_ns - sub.last_ns < sub.throttle_ns:
                continue  # rosbridge drops what arrives inside the throttle window
            sub.last_ns = now_ns
            frame = frames.get(sub.compression)
            if frame is None:  # subscribed since the publish was encoded
                frame = frames[sub.compression] = encode(doc, sub.compression)
            if latest_only:
                c.latest[topic] = frame
            else:
                c.control.append(frame)
            c.ready.set()

    def _send(self, c: _Connection, doc: dict[str, Any]) -> None:
        text = encode(doc, "none")
        if self._loop is not None:
            self._loop.call_soon_threadsafe(self._later, self._queue, c, text)

    def _queue(self, c: _Connection, text: str) -> None:
        c.control.append(text)
        c.ready.set()

    async def _handle(self, ws: ServerConnection) -> None:
        if self.refuse_connections:  # a fault: the robot's computer is unreachable for a while
            await ws.close(1013, "refused")
            return
        c = _Connection(ws)
        self._connections.add(c)
        writer = asyncio.create_task(self._write(c))
        try:
            async for frame in ws:
                if isinstance(frame, bytes):
                    log.warning("rosbridge server: a binary frame from %s, dropped", ws.remote_address)
                    continue
                self._dispatch(c, frame)
        except ConnectionClosed:
            pass
        finally:
            self._connections.discard(c)
            for topic in c.subscriptions:
                self._update_wants(topic)
            writer.cancel()
            if self.cancel_goals_of_lost_clients:
                for goal in c.goals.values():
                    goal.cancelled.set()  # its client is gone: the robot side stops it

    async def _write(self, c: _Connection) -> None:
        try:
            while True:
                await c.ready.wait()
                c.ready.clear()
                while c.control or c.latest:
                    frame = c.control.popleft() if c.control else c.latest.pop(next(iter(c.latest)))
                    await c.ws.send(frame)
        except ConnectionClosed:
            pass

    def _dispatch(self, c: _Connection, frame: str) -> None:
        try:
            msg = json.loads(frame)
        except ValueError:
            log.warning("rosbridge server: a frame that is not JSON, dropped: %.80s", frame)
            return
        op = msg.get("op") if isinstance(msg, dict) else None
        self.received[str(op)] = self.received.get(str(op), 0) + 1
        if op in ("publish", "send_action_goal", "cancel_action_goal"):
            self.log.append((time.monotonic(), msg))
        handler = {
            "subscribe": self._subscribe,
            "unsubscribe": self._unsubscribe,
            "advertise": lambda c, m: None,
            "unadvertise": lambda c, m: None,
            "publish": self._client_publish,
            "send_action_goal": self._goal,
            "cancel_action_goal": self._cancel,
        }.get(str(op))
        if handler is None:
            log.warning("rosbridge server: unknown op %r, dropped", op)
            return
        try:
            handler(c, msg)
        except (KeyError, TypeError, ValueError) as err:
            log.warning("rosbridge server: a malformed %s message (%s), dropped", op, err)

    def _subscribe(self, c: _Connection, msg: dict[str, Any]) -> None:
        topic = str(msg["topic"])
        throttle_ms = float(msg.get("throttle_rate", 0) or 0)
        compression = str(msg.get("compression") or "none")
        if compression not in COMPRESSIONS:  # rosbridge also knows png and cbor-raw; this server does not
            log.warning("rosbridge server: compression %r is not served, JSON instead", compression)
            compression = "none"
        c.subscriptions[topic] = _Subscription(int(throttle_ms * 1e6), compression)
        self._update_wants(topic)
        if topic in self._latched:
            c.control.append(encode(self._latched[topic], compression))
            c.ready.set()

    def _unsubscribe(self, c: _Connection, msg: dict[str, Any]) -> None:
        c.subscriptions.pop(str(msg["topic"]), None)
        c.latest.pop(str(msg["topic"]), None)
        self._update_wants(str(msg["topic"]))

    def _client_publish(self, c: _Connection, msg: dict[str, Any]) -> None:
        callback = self._publish_handlers.get(str(msg["topic"]))
        if callback is None:
            log.warning("rosbridge server: a publish on %s, which nothing here reads, dropped", msg["topic"])
            return
        callback(msg.get("msg") or {})

    def _goal(self, c: _Connection, msg: dict[str, Any]) -> None:
        args = msg.get("args") or {}
        goal = ActionGoal(str(msg["id"]), str(msg["action"]), str(msg["action_type"]), args, self, c)
        handler = self._action_handlers.get(goal.action)
        if handler is None:
            goal.reject("No action server available")
            return
        if not isinstance(args, dict):
            goal.reject("the goal's args must be an object")
            return
        c.goals[goal.id] = goal
        handler(goal)

    def _cancel(self, c: _Connection, msg: dict[str, Any]) -> None:
        goal = c.goals.get(str(msg["id"]))
        if goal is not None:
            goal.cancelled.set()
