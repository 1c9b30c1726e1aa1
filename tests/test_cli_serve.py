"""`occlugrasp sim serve`: bad options are one line and exit 2; it serves until Ctrl-C, then exits 0."""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest
import roslibpy

from .live.test_run import PANTRY
from .test_cli_errors import assert_one_line_error, run


@pytest.mark.parametrize(
    ("args", "needle"),
    [
        (["--scene", "nowhere"], "neither a built-in scene"),
        (["--scene", "pantry", "--speed", "0"], "--speed 0.0 is invalid"),
        (["--scene", "pantry", "--speed", "nan"], "--speed nan is invalid"),
        (["--scene", "pantry", "--rate-hz", "0"], "--rate-hz 0.0 is invalid"),
        (["--scene", "pantry", "--rate-hz", "1e9"], "(0, 100]"),
        (["--scene", "pantry", "--robot-config", "nowhere.toml"], "can't read the robot file nowhere.toml"),
        (
            ["--scene", "pantry", "--robot-config", "bad.toml"],
            "trajectory_mode = 'ros1' is unknown; valid: action, topic",
        ),
    ],
)
def test_bad_serve_options(tmp_path: Path, args: list[str], needle: str) -> None:
    (tmp_path / "bad.toml").write_text("trajectory_mode = 'ros1'\n")
    assert_one_line_error(run(["sim", "serve", *args], tmp_path), needle)


def test_it_serves_until_ctrl_c(tmp_path: Path) -> None:
    scene = tmp_path / "tiny.json"
    scene.write_text(json.dumps(PANTRY))
    proc = subprocess.Popen(
        [sys.executable, "-m", "occlugrasp_cli", "sim", "serve", "--scene", str(scene), "--port", "0"],
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
        env={**os.environ, "PYTHONUNBUFFERED": "1"},
    )
    try:
        first = proc.stdout.readline() if proc.stdout else ""
        assert first.startswith("serving sim:tiny_pantry?seed=0 at ws://127.0.0.1:"), first
        port = int(first.split("ws://127.0.0.1:")[1].split()[0])
        ros = roslibpy.Ros(host="127.0.0.1", port=port)
        ros.run(timeout=10)
        got: list = []
        roslibpy.Topic(ros, "/joint_states", "sensor_msgs/msg/JointState").subscribe(got.append)
        deadline = time.monotonic() + 10
        while not got and time.monotonic() < deadline:
            time.sleep(0.05)
        ros.close()
        assert got and got[0]["name"][0] == "panda_joint1"
        proc.send_signal(signal.SIGINT)
        out, err = proc.communicate(timeout=20)
    finally:
        proc.kill()
    assert proc.returncode == 0, err
    assert "stopped: 0 grasp(s) judged" in out and "Traceback" not in err
