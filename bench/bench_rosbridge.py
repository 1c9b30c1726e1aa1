"""Benchmarks of the rosbridge path on loopback (issue "robot", Must reach).

1. Overhead: depth 640×480 (16UC1) at 30 Hz and joint states at 100 Hz from occlugrasp's rosbridge
   server, in a process of its own as rosbridge_server is on the robot's computer, to a client
   here, one connection for the camera and one for the joints (as ``RosbridgeLink`` has them).
   Clients, measured in the same run:
   - baseline: roslibpy 2.1 with JSON (base64 images), the client the link used before;
   - occlugrasp's client (``rosbridge.client``, websockets) with JSON;
   - occlugrasp's client with CBOR for the camera (``compression: "cbor"``, the link's default).
   Per stream: messages received of those sent, latency (the image decoded to metres, or the joint
   state parsed, minus its stamp; one clock) median and p90, the depth decode time. Targets:
   median latency < 10 ms, no frame lost.
2. Stop: a connection dropped mid-trajectory (``sim serve``'s arm, real time): from the moment the
   link notices it to the stop sent, to the stop received by the server, to the served arm stopped.
   Target: stopped < 100 ms after the drop is noticed.

    .venv/bin/python bench/bench_rosbridge.py [--seconds 10] [--stops 8]
"""

from __future__ import annotations

import argparse
import multiprocessing as mp
import sys
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).parent))
sys.path.insert(0, str(Path(__file__).parents[1]))
from tables import med, table

NAMES = tuple(f"panda_joint{i}" for i in range(1, 8))
CLIENTS = ("roslibpy, JSON (baseline)", "occlugrasp, JSON", "occlugrasp, CBOR camera")


def serve(seconds: float, ports: mp.Queue, go: mp.Event, sent: mp.Queue) -> None:
    """The robot's side: publish depth at 30 Hz and joint states at 100 Hz once ``go`` is set."""
    import occlugrasp_cli  # noqa: F401  (open3d's preload, as everywhere)
    from occlugrasp_cli.rosbridge import depth_image, joint_state
    from occlugrasp_cli.rosbridge.server import RosbridgeServer

    depth = np.random.default_rng(0).uniform(0.3, 2.0, (480, 640)).astype(np.float32)
    with RosbridgeServer() as server:
        ports.put(server.port)
        go.wait()
        t0 = time.monotonic()
        k_js = k_img = 0
        while time.monotonic() - t0 < seconds:
            now = time.monotonic() - t0
            while k_js * 0.01 <= now:
                server.publish("/joint_states", joint_state(time.time_ns(), NAMES, np.zeros(7)))
                k_js += 1
            if k_img / 30.0 <= now:
                image = depth_image(time.time_ns(), depth, "cam", binary=True)
                server.publish("/depth", image, latest_only=True)
                k_img += 1
            time.sleep(0.001)
        time.sleep(0.5)
        sent.put({"joint_states": k_js, "depth": k_img})


def measure(client: str, seconds: float) -> tuple[dict[str, list[float]], dict[str, int]]:
    from occlugrasp_cli.rosbridge import depth_of, joints_of, stamp_of

    ctx = mp.get_context("spawn")
    ports, sent, go = ctx.Queue(), ctx.Queue(), ctx.Event()
    proc = ctx.Process(target=serve, args=(seconds, ports, go, sent), daemon=True)
    proc.start()
    port = ports.get(timeout=60)
    got: dict[str, list[float]] = {"joint_states": [], "depth": [], "decode": []}

    def on_js(msg: dict) -> None:
        joints_of(msg, NAMES)
        got["joint_states"].append((time.time_ns() - stamp_of(msg)) / 1e6)

    def on_depth(msg: dict) -> None:
        t = time.perf_counter()
        depth_of(msg)
        got["decode"].append((time.perf_counter() - t) * 1e3)
        got["depth"].append((time.time_ns() - stamp_of(msg)) / 1e6)

    closers = []
    if client.startswith("roslibpy"):
        import roslibpy

        control, camera = roslibpy.Ros("127.0.0.1", port), roslibpy.Ros("127.0.0.1", port)
        control.run(10), camera.run(10)
        roslibpy.Topic(control, "/joint_states", "sensor_msgs/msg/JointState").subscribe(on_js)
        roslibpy.Topic(camera, "/depth", "sensor_msgs/msg/Image", queue_length=1).subscribe(on_depth)
        closers = [control.close, camera.close]
    else:
        from occlugrasp_cli.rosbridge.client import RosbridgeClient

        compression = "cbor" if "CBOR" in client else "none"
        control = RosbridgeClient(f"ws://127.0.0.1:{port}", name="control")
        camera = RosbridgeClient(f"ws://127.0.0.1:{port}", name="camera")
        control.subscribe("/joint_states", "sensor_msgs/msg/JointState", on_js)
        camera.subscribe("/depth", "sensor_msgs/msg/Image", on_depth, queue_length=1, compression=compression)
        closers = [control.close, camera.close]
    time.sleep(1.0)  # subscribed before the first message
    go.set()
    counts = sent.get(timeout=seconds + 60)
    for close in closers:
        close()
    proc.join(timeout=10)
    return got, counts


def p90(xs: list[float]) -> float:
    return float(np.percentile(xs, 90)) if xs else float("nan")


def overhead(seconds: float) -> bool:
    rows, results, counts = [], {}, {}
    for client in CLIENTS:
        got, sent = measure(client, seconds)
        results[client], counts[client] = got, sent
        for stream in ("depth", "joint_states"):
            lat = got[stream]
            decode = f"{med(got['decode']):.2f}" if stream == "depth" else "–"
            rows.append(
                [client, stream, f"{len(lat)}/{sent[stream]}", f"{med(lat):.1f}", f"{p90(lat):.1f}", decode]
            )
    table(
        f"rosbridge on loopback, {seconds:g} s: 640×480 16UC1 depth at 30 Hz, joint states at 100 Hz "
        "(server in its own process)",
        ["client", "stream", "received", "latency ms (median)", "p90", "decode ms"],
        rows,
    )
    base = results[CLIENTS[0]]
    for client in CLIENTS[1:]:
        ratios = ", ".join(
            f"{s} {med(results[client][s]) / med(base[s]):.2f}" for s in ("depth", "joint_states")
        )
        print(f"  {client} / baseline median latency: {ratios}")
    link, sent = results[CLIENTS[-1]], counts[CLIENTS[-1]]
    fast = med(link["depth"]) < 10 and med(link["joint_states"]) < 10
    complete = all(len(link[s]) == sent[s] for s in ("depth", "joint_states"))
    print(
        f"  target median latency < 10 ms with the link's client (CBOR camera): {'PASS' if fast else 'FAIL'}"
    )
    print(f"  target no message lost with the link's client: {'PASS' if complete else 'FAIL'}")
    return fast and complete


def stops(trials: int) -> bool:
    import occlugrasp_cli  # noqa: F401
    from occlugrasp_cli.live import Trajectory
    from occlugrasp_cli.live.roslink import RobotConfig, RosbridgeLink
    from occlugrasp_cli.live.simserve import SimServer
    from tests.live.test_run import tiny_pantry

    config = RobotConfig(camera_rate_hz=25.0, state_timeout_s=0.5)
    rows, worst = [], 0.0
    for which, topic in (("control", config.joint_states), ("camera", config.depth)):
        sent, received, stopped = [], [], []
        for _ in range(trials):
            with SimServer(tiny_pantry(), 0, speed=1.0) as sim:
                sim.server.cancel_goals_of_lost_clients = False  # the client alone must stop it
                link = RosbridgeLink(f"rosbridge://127.0.0.1:{sim.server.port}", config)
                try:
                    q0 = sim.link.position
                    link.execute(Trajectory(np.array([0.0, 30.0]), np.stack([q0, q0 + 0.3]), "explore"))
                    link.wait(0.5)
                    t_drop = time.monotonic()
                    sim.server.drop_connections(subscribed_to=topic)
                    end = time.monotonic() + 5
                    while not (sim.stops and sim.stops[-1][0] > t_drop) and time.monotonic() < end:
                        time.sleep(0.001)
                    lost = next(t for t, what in link.events if what == f"lost {which}")
                    hold = next(t for t, what in link.events if what == "hold sent")
                    got = next(t for t, m in list(sim.server.log) if t > t_drop)
                    sent.append((hold - lost) * 1e3)
                    received.append((got - lost) * 1e3)
                    stopped.append((sim.stops[-1][0] - lost) * 1e3)
                finally:
                    link.close()
        worst = max(worst, max(stopped))
        rows.append(
            [
                f"{which} dropped",
                trials,
                f"{med(sent):.1f}",
                f"{med(received):.1f}",
                f"{med(stopped):.1f}",
                f"{max(stopped):.1f}",
            ]
        )
    table(
        "stop after a dropped connection (sim serve, real time): ms after the link noticed the drop",
        [
            "fault",
            "trials",
            "stop sent (median)",
            "received by the server",
            "arm stopped",
            "arm stopped (max)",
        ],
        rows,
    )
    ok = worst < 100
    print(
        f"  target arm stopped < 100 ms after the drop is noticed (every trial): {'PASS' if ok else 'FAIL'}"
    )
    return ok


def main() -> int:
    ap = argparse.ArgumentParser()
    ap.add_argument("--seconds", type=float, default=10.0)
    ap.add_argument("--stops", type=int, default=8)
    args = ap.parse_args()
    ok = overhead(args.seconds)
    ok = stops(args.stops) and ok
    return 0 if ok else 1


if __name__ == "__main__":
    sys.exit(main())
