"""`occlugrasp report RUN`: outcome, attempts, time split and every iteration; the page in a real
browser; and the viz MCAP per iteration, read back with the mcap reader."""

from __future__ import annotations

import io
import json
import re
from pathlib import Path

import numpy as np
from PIL import Image

from occlugrasp_cli.report import make_report
from occlugrasp_cli.report.viz import TOPICS
from occlugrasp_cli.session import open_session

from . import browser
from .viz_reading import read_viz, sphere_covariance


def test_the_run_page_has_outcome_attempts_time_and_each_iteration(run_folder: Path) -> None:
    doc = json.loads((run_folder / "run.json").read_text())
    result = make_report(run_folder)
    assert result.kind == "run" and result.html == run_folder / "report" / "report.html"
    text = result.html.read_text()
    n_it = len(list((run_folder / "iterations").iterdir()))
    assert n_it >= 2
    imgs = re.findall(r'<img class="(fig|thumb)" src="data:image/png;base64,', text)
    assert imgs.count("thumb") == n_it and imgs.count("fig") == 1  # one thumbnail per iteration + run.png
    assert f"{doc['outcome']['outcome']}: {doc['outcome']['reason']}" in text
    assert "thermos" in text and ">grasped<" in text  # the attempt's object and outcome
    share = 100 * doc["time_s"]["frontiers"] / doc["time_s"]["total"]
    assert f"<td>frontier detection</td><td>{share:.1f} %</td>" in text
    assert 'href="../iterations/000/plan.json"' in text and 'href="../session"' in text


def test_the_run_page_renders_in_chromium(run_folder: Path, chromium: None) -> None:
    r = browser.render(make_report(run_folder).html)
    assert r.errors == []
    assert r.images and all(i["complete"] and i["natural_width"] > 0 for i in r.images), r.images
    assert r.scroll_width <= r.viewport_width
    pixels = np.asarray(Image.open(io.BytesIO(r.screenshot)).convert("L"), dtype=float)
    assert pixels.std() > 10


def test_the_run_viz_shows_each_iteration_on_the_recordings_clock(run_folder: Path) -> None:
    result = make_report(run_folder, foxglove=True)
    assert result.viz == run_folder / "report" / "pantry-0.viz.mcap"
    channels, messages = read_viz(result.viz)
    assert channels and all(
        schema.startswith("foxglove.") and enc == "protobuf" for schema, enc in channels.values()
    )
    info = open_session(run_folder / "session").describe()
    start, end = info["starting_time_ns"], info["ending_time_ns"]
    assert all(start <= t <= end for _, t, _ in messages)
    n_it = len(list((run_folder / "iterations").iterdir()))
    clouds = [(t, m) for topic, t, m in messages if topic == TOPICS["surface"]]
    assert len(clouds) == n_it  # the map, once per iteration ...
    sizes = [len(m.data) // m.point_stride for _, m in clouds]
    assert sizes[0] > 100 and sizes[-1] > sizes[0]  # ... growing as the camera explores
    assert [t for t, _ in clouds] == sorted(t for t, _ in clouds) and clouds[0][0] < clouds[-1][0]
    regions = json.loads((run_folder / "iterations" / "000" / "regions.json").read_text())
    updates = [m for topic, _, m in messages if topic == TOPICS["regions"]]
    spheres = {e.id: e.spheres[0] for e in updates[0].entities if e.spheres}
    assert len(spheres) == len(regions["regions"]) >= 1
    for i, r in enumerate(regions["regions"]):
        cov, mean = sphere_covariance(spheres[f"region/{i}"])
        np.testing.assert_allclose(cov, r["covariance"], atol=1e-9)
        np.testing.assert_allclose(mean, r["mean"], atol=1e-9)
    # The grasp the loop planned, at the tool pose it planned; the executed path ends where the arm is.
    grasp = json.loads((run_folder / "iterations" / "001" / "grasp.json").read_text())
    poses = [m for topic, _, m in messages if topic == TOPICS["grasp_pose"]]
    assert len(poses) == 1
    p = poses[0].pose.position
    np.testing.assert_allclose([p.x, p.y, p.z], np.asarray(grasp["grasp"]["T_world_tcp"])[:3, 3], atol=1e-9)
    handles = [m for topic, _, m in messages if topic == TOPICS["handles"]]
    assert any(e.cylinders for u in handles for e in u.entities)
    arm = [(t, m) for topic, t, m in messages if topic == TOPICS["arm"]]
    assert arm[-1][0] == max(t for _, t, _ in messages) and len(arm[-1][1].entities[0].lines[0].points) > 10
