"""`occlugrasp sim trials`: resumable trial sets, Dask and the local pool agreeing, Table I's rows.

The real trials are tiny (the pantry scene with a 160×120 camera at 5 Hz, given as a file; sample:10,
5 s of robot time, one plan, seeds 0–1) and few: one sweep on the local pool (shared by the module),
one on a Dask LocalCluster, one resumed trial.
"""

from __future__ import annotations

import json
import shutil
import sys
from pathlib import Path
from typing import Any

import pytest
from click.testing import CliRunner

from occlugrasp_cli.cli import cli
from occlugrasp_cli.report import make_report
from occlugrasp_cli.report.table import ROWS, trial_set_table
from occlugrasp_cli.sim import trials as trials_mod
from occlugrasp_cli.sim.trials import (
    SETTINGS_SCHEMA,
    TRIAL_SCHEMA,
    Executor,
    Method,
    SweepProgress,
    TrialOptions,
    TrialsError,
    load_trials,
    parse_executor,
    parse_methods,
    parse_scenes,
    prepare_out,
    run_trials,
)

from ..report.test_trials_report import known_trials, markdown_rows, page_rows, trial

TINY = {"budget": 5.0, "max_plans": 1, "trials": 2, "jobs": 2}
PANTRY = Path(trials_mod.__file__).parent / "scenes" / "pantry.json"
# Rows that depend on nothing but the seeds (the timing rows depend on the machine's speed).
SEEDED = [r.key for r in ROWS if not r.timing]


@pytest.fixture(scope="module")
def scene_file(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """The pantry with a small, slow camera: a trial renders and fuses a sixteenth of the pixels."""
    doc = json.loads(PANTRY.read_text())
    doc["name"] = "tiny-pantry"
    doc["camera"].update(width=160, height=120, fx=131.25, fy=131.25, cx=79.5, cy=59.5, rate_hz=5)
    path = tmp_path_factory.mktemp("scene") / "tiny-pantry.json"
    path.write_text(json.dumps(doc))
    return path


def tiny(scene: Path, **kw: Any) -> TrialOptions:
    return TrialOptions(scenes=parse_scenes(str(scene)), methods=parse_methods("sample:10"), **{**TINY, **kw})


def tiny_args(scene: Path) -> list[str]:
    return [
        "--scenes",
        str(scene),
        "--methods",
        "sample:10",
        "--trials",
        "2",
        "--budget",
        "5",
        "--max-plans",
        "1",
    ]


def seeded_cells(table: dict[str, Any]) -> list[tuple[str, str, dict[str, Any]]]:
    return [(c["scene"], c["method"], {k: c["cells"][k] for k in SEEDED}) for c in table["columns"]]


def timeless(rec: dict[str, Any]) -> dict[str, Any]:
    """A trial line without what depends on compute time."""
    drop = {"time_s", "per_object_s", "plan_s", "wall_s", "worker"}
    return {k: v for k, v in rec.items() if k not in drop}


@pytest.fixture(scope="module")
def local_sweep(
    tmp_path_factory: pytest.TempPathFactory, scene_file: Path
) -> tuple[Path, Any, list[SweepProgress]]:
    out = tmp_path_factory.mktemp("trials") / "local"
    seen: list[SweepProgress] = []
    result = run_trials(tiny(scene_file), out, progress=seen.append)
    return out, result, seen


def test_local_sweep_writes_every_file_and_one_line_per_trial(local_sweep) -> None:
    out, result, seen = local_sweep
    assert (result.total, result.ran, result.skipped, result.errors, result.interrupted) == (
        2,
        2,
        0,
        0,
        False,
    )
    for name in ("settings.json", "trials.jsonl", "table.md", "table.csv", "table.json", "table.png"):
        assert (out / name).stat().st_size > 0, name
    assert not (out / "runs").exists()  # without --keep-runs the run folders are gone
    lines = [t.doc for t in load_trials(out / "trials.jsonl")]
    assert sorted(r["seed"] for r in lines) == [0, 1]
    for r in lines:
        assert r["schema"] == TRIAL_SCHEMA and r["error"] is None, r.get("error")
        assert (r["scene"], r["method"], r["objects"]) == ("tiny-pantry", "sample:10", 1)
        assert r["plans"] == 1 and len(r["plan_s"]) == 1  # max_plans 1
        assert r["outcome"] in ("budget", "done") and r["distance_m"] > 0
    settings = json.loads((out / "settings.json").read_text())
    assert settings["schema"] == SETTINGS_SCHEMA and settings["methods"] == ["sample:10"]
    assert settings["scenes"][0]["label"] == "tiny-pantry" and len(settings["scenes"][0]["sha256"]) == 64
    # Progress: a start, then one report per trial with the running grasp rate.
    assert [p.record is None for p in seen] == [True, False, False]
    assert [p.ran for p in seen] == [0, 1, 2] and seen[-1].rates == {"sample:10": (0, 2)}
    assert (out / "table.png").read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    assert result.table["columns"][0]["cells"]["trials"]["value"] == 2


def test_dask_local_cluster_gives_the_local_pools_table(
    local_sweep, scene_file: Path, tmp_path: Path
) -> None:
    pytest.importorskip("distributed")
    out, local, _ = local_sweep
    result = run_trials(tiny(scene_file, executor=Executor("dask")), tmp_path / "dask")
    assert (result.ran, result.errors) == (2, 0)
    assert seeded_cells(result.table) == seeded_cells(local.table)
    mine = {t.seed: timeless(t.doc) for t in load_trials(tmp_path / "dask" / "trials.jsonl")}
    theirs = {t.seed: timeless(t.doc) for t in load_trials(out / "trials.jsonl")}
    assert mine == theirs


def test_rerun_skips_done_trials_and_runs_the_missing_one(
    local_sweep, scene_file: Path, tmp_path: Path
) -> None:
    src, _, _ = local_sweep
    out = tmp_path / "resume"
    shutil.copytree(src, out)
    log = out / "trials.jsonl"
    before = log.read_bytes()
    seen: list[SweepProgress] = []
    again = run_trials(tiny(scene_file), out, progress=seen.append)
    assert (again.ran, again.skipped, again.done) == (0, 2, 2)
    assert log.read_bytes() == before and seen[0].to_run == 0
    # Seed 1's line lost and a half-written line left behind (a crash mid-write): only seed 1 runs.
    first, second = before.splitlines(keepends=True)
    kept, lost = (first, second) if json.loads(first)["seed"] == 0 else (second, first)
    log.write_bytes(kept + lost[:40])
    resumed = run_trials(tiny(scene_file, jobs=1, keep_runs=True), out)
    assert (resumed.ran, resumed.skipped, resumed.done) == (1, 1, 2)
    lines = log.read_bytes().splitlines(keepends=True)
    assert len(lines) == 2 and lines[0] == kept  # the done trial untouched, the partial line gone
    new, old = json.loads(lines[1]), json.loads(lost)
    assert (new.pop("run"), old.pop("run")) == ("runs/tiny-pantry-sample10-1", None)  # --keep-runs
    assert timeless(new) == timeless(old)
    assert seeded_cells(resumed.table) == seeded_cells(again.table)
    # The kept run recorded only the frames its loop fused (the simulated camera renders no others).
    run_doc = json.loads((out / "runs" / "tiny-pantry-sample10-1" / "run.json").read_text())
    assert 0 < run_doc["frames"] == run_doc["fused_frames"]
    # The report of the set: table.json's numbers and table.md's cells, and a link to the kept run.
    assert trial_set_table(out).to_dict() == json.loads((out / "table.json").read_text())
    html = make_report(out).html.read_text()
    assert page_rows(html) == markdown_rows((out / "table.md").read_text())
    assert 'href="../runs/tiny-pantry-sample10-1"' in html


def test_changed_settings_are_refused_and_force_starts_over(
    local_sweep, scene_file: Path, tmp_path: Path
) -> None:
    src, _, _ = local_sweep
    out = tmp_path / "changed"
    shutil.copytree(src, out)
    before = {p.name: p.read_bytes() for p in out.iterdir()}
    with pytest.raises(TrialsError, match=r"trials 2 → 3.*--force"):
        run_trials(tiny(scene_file, trials=3), out)
    with pytest.raises(TrialsError, match=r"budget 5.0 → 6.0"):
        run_trials(tiny(scene_file, budget=6.0), out)
    res = CliRunner().invoke(
        cli, ["sim", "trials", *tiny_args(scene_file)[:2], "--methods", "optimize", "--out", str(out)]
    )
    assert res.exit_code == 2
    assert res.stderr.strip().count("\n") == 0
    assert res.stderr.startswith("Error: ") and "methods sample:10 → optimize" in res.stderr
    assert {p.name: p.read_bytes() for p in out.iterdir()} == before  # nothing touched
    # The same settings through the command line: nothing left to run.
    res = CliRunner().invoke(cli, ["sim", "trials", *tiny_args(scene_file), "--out", str(out)])
    assert res.exit_code == 0, res.output
    assert "2 of 2 trials done (0 run now, 2 before)" in res.stdout
    assert "2 trials: 2 done before, 0 to run" in res.stderr
    # --force: the old trials and tables go, the new settings are written.
    prepare_out(out, tiny(scene_file, trials=3, force=True))
    assert sorted(p.name for p in out.iterdir()) == ["settings.json"]
    assert json.loads((out / "settings.json").read_text())["trials"] == 3


def test_a_changed_scene_file_is_refused(tmp_path: Path) -> None:
    scene = tmp_path / "scene.json"
    doc = json.loads(PANTRY.read_text())
    doc["name"] = "mine"
    scene.write_text(json.dumps(doc))
    options = TrialOptions(scenes=parse_scenes(str(scene)), methods=parse_methods("optimize"), trials=1)
    assert options.scenes[0].label == "mine" and options.scenes[0].builtin is None
    prepare_out(tmp_path / "out", options)
    doc["perturb"]["xyz"] = 0.01
    scene.write_text(json.dumps(doc))
    edited = TrialOptions(scenes=parse_scenes(str(scene)), methods=parse_methods("optimize"), trials=1)
    with pytest.raises(TrialsError, match="scene mine's content changed"):
        prepare_out(tmp_path / "out", edited)
    # The scene travels as content: it opens where the file does not exist.
    scene.unlink()
    with edited.scenes[0].open() as opened:
        assert opened.name == "mine" and opened.perturb.xyz == 0.01


def test_a_scene_files_meshes_travel_with_it(tmp_path: Path) -> None:
    import numpy as np
    import open3d as o3d

    from occlugrasp_cli.sim import SimWorld

    (tmp_path / "meshes").mkdir()
    box = o3d.geometry.TriangleMesh.create_box(0.07, 0.22, 0.32).translate((-0.035, -0.11, -0.16))
    o3d.io.write_triangle_mesh(str(tmp_path / "meshes" / "box.ply"), box)
    doc = json.loads(PANTRY.read_text())
    occluder = doc["objects"][1]
    doc["name"] = "meshy"
    doc["objects"][1] = {
        **{k: occluder[k] for k in ("name", "role", "xyz", "rpy")},
        **{"shape": "mesh", "path": "meshes/box.ply"},
    }
    (tmp_path / "scene.json").write_text(json.dumps(doc))
    (source,) = parse_scenes(str(tmp_path / "scene.json"))
    assert [name for name, _ in source.assets] == ["mesh0.ply"]
    assert json.loads(source.text)["objects"][1]["path"] == "mesh0.ply"
    shutil.rmtree(tmp_path / "meshes")  # a worker elsewhere has neither the scene file nor its meshes
    (tmp_path / "scene.json").unlink()
    with source.open() as scene:
        part = scene.object("cereal_box").parts[0]
        assert part.shape == "mesh" and part.path is not None and part.path.name == "mesh0.ply"
        SimWorld(scene.perturbed(np.random.default_rng(0)))  # loads the mesh


def test_table_md_json_and_the_report_page_agree_on_a_hand_made_set(tmp_path: Path) -> None:
    """`sim trials` writes its tables from the trial lines it resumes from; `report` reads the same
    file on its own: the same numbers, cell for cell."""
    options = TrialOptions(
        scenes=parse_scenes("kitchen"), methods=parse_methods("optimize,sample:50"), trials=3
    )
    out = tmp_path / "set"
    prepare_out(out, options)
    more = [
        trial(1, "sample:50", grasped=0, missed=2, plan_s=[0.7, 0.2], distance=1.0, total=70, split=(7, 1, 20, 9)),
        trial(2, "sample:50", grasped=2, missed=0, plan_s=[], distance=2.5, total=50, split=(5, 0, 5, 20)),
        {"scene": "kitchen", "method": "optimize", "seed": 0, "error": "a retry that raised"},
    ]  # fmt: skip
    text = "".join(json.dumps(x) + "\n" for x in [*known_trials(), *more])
    (out / "trials.jsonl").write_text(text + json.dumps(more[0])[:30])  # and a line cut short
    result = run_trials(options, out)
    assert (result.ran, result.skipped, result.errors) == (0, 6, 0)  # every trial was there
    doc = json.loads((out / "table.json").read_text())
    assert doc == result.table and doc["columns"][0]["cells"]["time_to_plan_s"]["value"] == 2.0
    assert trial_set_table(out).to_dict() == doc
    page = page_rows(make_report(out).html.read_text())
    md = markdown_rows((out / "table.md").read_text())
    assert page == md and md["Avg. time to plan (s)"] == ["2.00 ± 1.79", "0.47 ± 0.25"]
    assert len(md) == len(ROWS)


def test_methods_and_executors_parse() -> None:
    assert [m.label for m in parse_methods("sample:10, optimize")] == ["sample:10", "optimize"]
    assert parse_methods("sample:200")[0] == Method("sample", 200)
    assert parse_executor("dask://10.0.0.5:8786") == Executor("remote", "tcp://10.0.0.5:8786")
    assert parse_executor("local") == Executor("local")


@pytest.mark.parametrize(
    ("args", "needles"),
    [
        (["--methods", "sample:0"], ["'sample:0'", "optimize, sample:N"]),
        (["--methods", "optimise"], ["'optimise'", "optimize, sample:N"]),
        (["--methods", "sample:10,"], ["--methods", "optimize, sample:N"]),
        (["--methods", "optimize,optimize"], ["optimize twice"]),
        (["--methods", "sample:100000000"], ["--methods sample:100000000", "OCCLUGRASP_MAX_SAMPLES"]),
        (["--scenes", "attic"], ["'attic'", "bathroom", "kitchen", "pantry", "shelf"]),
        (["--scenes", "pantry,pantry"], ["pantry twice"]),
        (["--executor", "spark"], ["'spark'", "local, dask, dask://HOST:PORT"]),
        (["--executor", "dask://nohost"], ["'dask://nohost'", "local, dask, dask://HOST:PORT"]),
        (["--trials", "0"], ["--trials must be an integer >= 1"]),
        (["--jobs", "0"], ["--jobs must be an integer >= 1"]),
        (["--jobs", "1000000"], ["--jobs 1000000", "over the limit of 64", "OCCLUGRASP_MAX_JOBS"]),
        (["--budget", "-1"], ["--budget must be a finite number > 0"]),
    ],
)
def test_bad_values_are_one_line_errors(tmp_path: Path, args: list[str], needles: list[str]) -> None:
    res = CliRunner().invoke(
        cli, ["sim", "trials", "--scenes", "pantry", *args, "--out", str(tmp_path / "o")]
    )
    assert res.exit_code == 2, res.output
    lines = res.stderr.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("Error: "), res.stderr
    for needle in needles:
        assert needle in lines[0], (needle, lines[0])
    assert not (tmp_path / "o").exists()


def test_a_bad_scene_file_is_a_one_line_error(tmp_path: Path) -> None:
    bad = tmp_path / "bad.json"
    bad.write_text("{")
    res = CliRunner().invoke(
        cli, ["sim", "trials", "--scenes", f"pantry,{bad}", "--out", str(tmp_path / "o")]
    )
    assert res.exit_code == 2 and "not valid JSON" in res.stderr and res.stderr.count("\n") == 1
    assert not (tmp_path / "o").exists()


def test_missing_dask_names_the_extra(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setitem(sys.modules, "distributed", None)  # `import distributed` raises ImportError
    res = CliRunner().invoke(
        cli, ["sim", "trials", *tiny_args(PANTRY), "--executor", "dask", "--out", str(tmp_path / "o")]
    )
    assert res.exit_code == 2 and res.stderr.count("\n") == 1
    assert "pip install 'occlugrasp[dask]'" in res.stderr
    assert not (tmp_path / "o").exists()


def test_no_scheduler_at_the_address_is_a_one_line_error(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    pytest.importorskip("distributed")
    monkeypatch.setattr(trials_mod, "CONNECT_TIMEOUT_S", 1.0)
    res = CliRunner().invoke(
        cli,
        [
            "sim",
            "trials",
            *tiny_args(PANTRY),
            "--executor",
            "dask://127.0.0.1:1",
            "--out",
            str(tmp_path / "o"),
        ],
    )
    assert res.exit_code == 2 and res.stderr.count("\n") == 1, res.stderr
    assert "no Dask scheduler answers at dask://127.0.0.1:1" in res.stderr


@pytest.mark.parametrize("jobs", [1, 2, 64])
def test_each_worker_gets_its_share_of_the_cores_for_open3d(jobs: int) -> None:
    import subprocess

    code = (
        "import occlugrasp_cli.sim.trials as t, open3d as o3d; "
        f"t._share_cores({jobs}); print(o3d.utility.get_max_threads(), t.default_jobs())"
    )
    got, cores = map(
        int,
        subprocess.run(
            [sys.executable, "-c", code], check=True, capture_output=True, text=True
        ).stdout.split(),
    )
    assert got == max(1, cores // jobs)  # one worker alone keeps open3d's own default: every core
