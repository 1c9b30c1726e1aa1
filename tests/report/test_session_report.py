"""`occlugrasp report SESSION`: the page of a session's cached stages, the statements for missing and
stale stages, the cache, and the page in a real browser."""

from __future__ import annotations

import io
import json
import re
import shutil
from pathlib import Path

import numpy as np
import yaml
from PIL import Image

from occlugrasp_cli.cache import WorkFolder
from occlugrasp_cli.report import make_report
from occlugrasp_cli.report.viz import TOPICS

from ..test_cli_errors import run
from . import browser
from .conftest import SAMPLE
from .viz_reading import read_viz, sphere_covariance


def _copy(work: Path, tmp_path: Path) -> Path:
    dest = tmp_path / "work"
    shutil.copytree(work, dest)
    return dest


def test_the_page_holds_every_stage_inlined_and_says_what_is_missing(
    session_work: Path, tmp_path: Path
) -> None:
    work = _copy(session_work, tmp_path)
    result = make_report(SAMPLE, workdir=work)
    assert result.kind == "session" and not result.cached and result.viz is None
    assert result.html == work / "report" / "report.html"
    text = result.html.read_text()
    # Self-contained: every image is a data URI; nothing is fetched (no src/href to a network address).
    srcs = re.findall(r'<img[^>]* src="([^"]+)"', text)
    assert len(srcs) == 3 and all(
        s.startswith("data:image/png;base64,") for s in srcs
    )  # fuse, frontiers, plan
    assert not re.search(r'(src|href)="(https?:)?//', text)
    assert '<meta name="viewport"' in text
    # info: what the session holds.
    assert "/camera/camera/depth/image_rect_raw" in text and "21 of 21 frames posed" in text
    # Each stage's numbers with units, its timing and its artifacts (links relative to the page).
    assert "voxel size</dt><dd>10.00 mm" in text  # the fused voxel size, in its unit
    assert re.search(r"tr\(Σ\)", text) and "cm²" in text
    assert 'href="../fuse/tsdf.npz"' in text and 'href="../plan/sample/sample.json"' in text
    manifest = json.loads((work / "fuse" / "manifest.json").read_text())
    assert manifest["started_at"] in text
    # The grasp stage was never run: a statement with the command, not an empty section.
    assert re.search(
        r'class="notice missing">The grasp stage is missing \(never run\)\. Make it with: occlugrasp grasp ',
        text,
    )
    assert "The fuse stage is" not in text  # up to date: no statement
    # The report stage is now listed as up to date, and a second call is a cache hit.
    assert {s.stage: s.state for s in WorkFolder(work).status()}["report"] == "up to date"
    again = make_report(SAMPLE, workdir=work)
    assert again.cached and again.html.read_text() == text


def test_a_stale_stage_is_stated_and_makes_the_report_stale(session_work: Path, tmp_path: Path) -> None:
    work = _copy(session_work, tmp_path)
    make_report(SAMPLE, workdir=work)
    regions = work / "frontiers" / "regions.json"
    regions.write_text(json.dumps(json.loads(regions.read_text()), indent=1))  # same content, other bytes
    result = make_report(SAMPLE, workdir=work)
    assert not result.cached
    text = result.html.read_text()
    assert "The frontiers stage is stale: artifact regions.json was modified" in text
    assert "remake them with: occlugrasp frontiers" in text


def test_out_writes_a_copy_whose_links_work_from_where_it_is(session_work: Path, tmp_path: Path) -> None:
    work = _copy(session_work, tmp_path)
    (tmp_path / "pages").mkdir()
    out = tmp_path / "pages" / "kitchen.html"
    result = run(["report", str(SAMPLE), "--workdir", str(work), "--out", str(out), "--json"], tmp_path)
    assert result.exit_code == 0, result.output + result.stderr
    doc = json.loads(result.stdout)
    assert (
        doc["kind"] == "session"
        and doc["out"] == str(out)
        and doc["html"] == str(work / "report" / "report.html")
    )
    assert 'href="../work/fuse/tsdf.npz"' in out.read_text()
    assert (work / "report" / "report.html").is_file()


def test_the_page_renders_in_chromium_on_a_phone(session_work: Path, tmp_path: Path, chromium: None) -> None:
    work = _copy(session_work, tmp_path)
    page = make_report(SAMPLE, workdir=work).html
    r = browser.render(page)
    assert r.errors == []
    assert len(r.images) == 3 and all(i["complete"] and i["natural_width"] > 0 for i in r.images), r.images
    assert r.scroll_width <= r.viewport_width  # nothing wider than the phone: wide tables scroll inside
    assert r.text_length > 1000
    pixels = np.asarray(Image.open(io.BytesIO(r.screenshot)).convert("L"), dtype=float)
    assert pixels.shape == (844, 390) and pixels.std() > 10  # not a blank page


def test_the_session_viz_is_on_the_sessions_clock_with_2_sigma_ellipsoids(
    session_work: Path, tmp_path: Path
) -> None:
    work = _copy(session_work, tmp_path)
    result = make_report(SAMPLE, workdir=work, foxglove=True)
    assert result.viz == work / "report" / "kitchen.viz.mcap"
    channels, messages = read_viz(result.viz)
    assert set(channels) >= {TOPICS[k] for k in ("surface", "regions", "plan", "arm")}
    assert all(schema.startswith("foxglove.") and enc == "protobuf" for schema, enc in channels.values())
    meta = yaml.safe_load((SAMPLE / "metadata.yaml").read_text())["rosbag2_bagfile_information"]
    start = meta["starting_time"]["nanoseconds_since_epoch"]
    end = start + meta["duration"]["nanoseconds"]
    assert all(start <= t <= end for _, t, _ in messages)
    with np.load(work / "fuse" / "poses.npz") as z:
        stamps = z["stamps_ns"]
    regions = json.loads((work / "frontiers" / "regions.json").read_text())
    (upd,) = [(t, m) for topic, t, m in messages if topic == TOPICS["regions"]]
    assert upd[0] == stamps[regions["camera_frame_index"]]  # cast from that frame's camera, at its stamp
    assert all(e.frame_id == "panda_link0" for e in upd[1].entities)
    spheres = [e for e in upd[1].entities if e.spheres]
    assert len(spheres) == len(regions["regions"]) >= 1
    for e, r in zip(spheres, regions["regions"], strict=True):
        cov, mean = sphere_covariance(e.spheres[0])
        np.testing.assert_allclose(cov, r["covariance"], atol=1e-9)
        np.testing.assert_allclose(mean, r["mean"], atol=1e-9)
        semi = np.array([e.spheres[0].size.x, e.spheres[0].size.y, e.spheres[0].size.z]) / 2
        np.testing.assert_allclose(np.sort(semi), np.sort(2 * np.sqrt(np.linalg.eigvalsh(r["covariance"]))))
    assert sum(len(e.cubes) for e in upd[1].entities) == len(regions["boxes"])
    (plan,) = [m for topic, _, m in messages if topic == TOPICS["plan"]]
    doc = json.loads((work / "plan" / "sample" / "sample.json").read_text())
    path = plan.entities[0].lines[0].points
    np.testing.assert_allclose([[p.x, p.y, p.z] for p in path], np.asarray(doc["camera_poses"])[:, :3, 3])
    assert len(plan.entities[0].lines) == 1 + len(doc["camera_poses"])  # the path and a frustum per pose
    # A cached report without the viz does not lose it.
    again = make_report(SAMPLE, workdir=work)
    assert again.cached and again.viz == result.viz


def test_the_browser_check_sees_a_broken_image_and_a_console_error(tmp_path: Path, chromium: None) -> None:
    page = tmp_path / "bad.html"
    page.write_text('<html><body><img src="nowhere.png"><script>console.error("boom")</script></body></html>')
    r = browser.render(page)
    assert r.images[0]["natural_width"] == 0
    assert any("boom" in e for e in r.errors) and any("load failed" in e for e in r.errors)
