"""Trial sets: what one is (scenes, methods, trial seeds, where they run), read from the command
line, and the out folder's ``settings.json`` that a rerun must match (:mod:`occlugrasp_cli.sim.trials`
runs them).
"""

from __future__ import annotations

import contextlib
import hashlib
import json
import os
import shutil
import tempfile
from collections.abc import Iterator
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from .. import __version__, checks
from ..cache import write_json_atomic
from ..errors import OcclugraspError
from ..files import check_output_folder
from ..limits import JOBS, TRIALS
from ..report.table import TABLE_FILES
from .scene import BUILTIN_SCENES, Scene, builtin_text, load_scene, parse_scene

__all__ = [
    "DASK_HINT",
    "EXECUTORS",
    "METHOD_CHOICES",
    "PAPER_METHODS",
    "RUNS_DIR",
    "SETTINGS_FILE",
    "SETTINGS_SCHEMA",
    "TRIALS_FILE",
    "TRIAL_SCHEMA",
    "Executor",
    "Method",
    "SceneSource",
    "SweepProgress",
    "SweepResult",
    "TrialOptions",
    "TrialTask",
    "TrialsError",
    "default_jobs",
    "parse_executor",
    "parse_methods",
    "parse_scenes",
    "prepare_out",
    "settings_doc",
]

TRIAL_SCHEMA = "occlugrasp/trial/1"
SETTINGS_SCHEMA = "occlugrasp/trials-settings/1"
EXECUTORS = ("local", "dask", "dask://HOST:PORT")
METHOD_CHOICES = ("optimize", "sample:N")
DASK_HINT = "pip install 'occlugrasp[dask]'"
PAPER_METHODS = ("sample:10", "sample:50", "sample:100", "sample:200", "optimize")
TRIALS_FILE, SETTINGS_FILE, RUNS_DIR = "trials.jsonl", "settings.json", "runs"
_EXECUTOR_KINDS = ("local", "dask", "remote")  # EXECUTORS as Executor.kind names them


class TrialsError(OcclugraspError):
    """A trial set can't be run as asked: a bad scene, method, executor or option, or an out folder
    holding trials of other settings."""


def default_jobs() -> int:
    """The cores this process may use."""
    try:
        return max(1, len(os.sched_getaffinity(0)))
    except AttributeError:  # pragma: no cover - not Linux
        return max(1, os.cpu_count() or 1)


# -- value types ------------------------------------------------------------------------------


@dataclass(frozen=True)
class Method:
    """An exploration method: ``optimize`` (SQP) or ``sample`` with ``samples`` sequences."""

    name: str
    samples: int | None = None

    def __post_init__(self) -> None:
        if self.name == "optimize":
            if self.samples is not None:
                raise TrialsError("method optimize takes no sample count")
        elif self.name == "sample":
            n = checks.integer(self.samples, "method sample's sample count", TrialsError, ge=1)
            from ..limits import SAMPLES

            SAMPLES.check(n, f"--methods sample:{n}", hint="sample fewer")  # once, not in every trial
        else:
            raise TrialsError(f"unknown method {self.name!r}; valid: {', '.join(METHOD_CHOICES)}")

    @property
    def label(self) -> str:
        """``optimize`` or ``sample:N`` (as given on the command line)."""
        return self.name if self.name == "optimize" else f"sample:{self.samples}"

    @classmethod
    def parse(cls, text: str) -> Method:
        t = text.strip()
        if t == "optimize":
            return cls("optimize")
        name, sep, n = t.partition(":")
        if name == "sample" and sep and n.isdigit() and int(n) >= 1:
            return cls("sample", int(n))
        raise TrialsError(
            f"unknown method {t!r} in --methods; valid: optimize, sample:N (N >= 1 sampled "
            f"trajectories), e.g. {','.join(PAPER_METHODS)}"
        )


@dataclass(frozen=True)
class SceneSource:
    """A scene as sent to a worker: a built-in scene's name, or a scene file's content.

    Attributes:
        label: the scene's column in the tables: the built-in name or the file's ``name`` field.
        builtin: the built-in scene's name, or None for a file.
        filename: the file as given (for messages and the settings), or None.
        text: the scene's JSON text (a file's with its mesh paths renamed to the keys of ``assets``):
            workers parse this, not their own copy.
        assets: (name, bytes) of every mesh file the scene names.
        sha256: the hex sha256 of the scene's content (the file and its meshes, or the built-in JSON).
    """

    label: str
    builtin: str | None
    filename: str | None
    text: str
    assets: tuple[tuple[str, bytes], ...]
    sha256: str

    @classmethod
    def parse(cls, spec: str) -> SceneSource:
        """A built-in scene name or a path to a scene JSON file, validated as ``sim record`` does."""
        spec = spec.strip()
        if spec in BUILTIN_SCENES:
            text = builtin_text(spec)
            load_scene(spec)
            return cls(spec, spec, None, text, (), hashlib.sha256(text.encode()).hexdigest())
        path = Path(spec)
        if not path.is_file():
            raise TrialsError(
                f"unknown scene {spec!r} in --scenes; valid: {', '.join(BUILTIN_SCENES)} or a scene JSON file"
            )
        scene = load_scene(path)  # every check of `sim record` (SimError names the field at fault)
        raw = path.read_bytes()
        doc = json.loads(raw)
        digest = hashlib.sha256(raw)
        assets: list[tuple[str, bytes]] = []
        for part in _mesh_parts(doc):
            data = (path.parent / part["path"]).read_bytes()
            digest.update(b"\0" + part["path"].encode() + b"\0" + hashlib.sha256(data).digest())
            name = f"mesh{len(assets)}{Path(part['path']).suffix.lower()}"
            part["path"] = name
            assets.append((name, data))
        return cls(scene.name, None, str(path), json.dumps(doc), tuple(assets), digest.hexdigest())

    @contextlib.contextmanager
    def open(self) -> Iterator[Scene]:
        """The scene, its meshes written to a temporary folder for as long as it is used."""
        if self.builtin is not None:
            yield parse_scene(json.loads(self.text), source=f"built-in scene {self.builtin}", base=None)
            return
        with tempfile.TemporaryDirectory(prefix="occlugrasp-scene-") as tmp:
            for name, data in self.assets:
                Path(tmp, name).write_bytes(data)
            yield parse_scene(json.loads(self.text), source=self.filename or self.label, base=Path(tmp))

    def settings(self) -> dict[str, Any]:
        return {
            "label": self.label,
            "builtin": self.builtin,
            "file": None if self.filename is None else str(Path(self.filename).resolve()),
            "sha256": self.sha256,
        }


def _mesh_parts(doc: Any) -> list[dict[str, Any]]:
    """The mesh parts of a (valid) scene document, in order: objects' own shapes and their parts."""
    out = []
    for obj in doc.get("objects", []):
        for part in obj.get("parts", [obj]):
            if part.get("shape") == "mesh":
                out.append(part)
    return out


@dataclass(frozen=True)
class Executor:
    """Where trials run: ``local`` (a process pool), ``dask`` (a LocalCluster on 127.0.0.1), or
    ``remote`` (an existing Dask scheduler at ``address``, ``tcp://HOST:PORT``)."""

    kind: str = "local"
    address: str | None = None

    def __post_init__(self) -> None:
        checks.choice(self.kind, "executor kind", _EXECUTOR_KINDS, TrialsError)
        if (self.kind == "remote") != (self.address is not None):
            raise TrialsError("an address goes with the remote executor only")

    @property
    def label(self) -> str:
        return self.kind if self.address is None else f"dask://{self.address.removeprefix('tcp://')}"


@dataclass(frozen=True)
class TrialTask:
    """One trial, as sent to a worker: picklable, no paths of this machine but ``run_dir``."""

    scene: SceneSource
    method: Method
    seed: int
    budget: float
    max_plans: int
    voxel_size: float | None
    version: str
    run_dir: str | None  # keep the run folder here (it must not exist); None: a temporary folder
    tmp_root: str | None  # where temporary run folders go (None: the system's temporary folder)

    @property
    def key(self) -> tuple[str, str, int]:
        return (self.scene.label, self.method.label, self.seed)

    @property
    def name(self) -> str:
        """The run folder's name: ``SCENE-METHOD-SEED`` (``sample:10`` as ``sample10``)."""
        return f"{self.scene.label}-{self.method.label.replace(':', '')}-{self.seed}"


@dataclass(frozen=True)
class TrialOptions:
    """Settings of :func:`run_trials`.

    Attributes:
        scenes: the scenes (columns of the table, in this order); labels must be unique.
        methods: the exploration methods (in this order within each scene).
        trials: trial seeds 0..trials-1 per scene and method.
        budget: robot time per trial [s] (simulated time); max_plans: exploration plans per trial.
        voxel_size: the map's voxel [m]; None: as ``run`` chooses.
        jobs: trials at a time (the local pool's processes; the LocalCluster's workers).
        executor: where trials run.
        keep_runs: keep each trial's run folder under ``OUT/runs/``.
        force: discard an out folder's trials of other settings and start over.
    """

    scenes: tuple[SceneSource, ...]
    methods: tuple[Method, ...] = field(default_factory=lambda: tuple(Method.parse(m) for m in PAPER_METHODS))
    trials: int = 10
    budget: float = 300.0
    max_plans: int = 40
    voxel_size: float | None = None
    jobs: int = field(default_factory=default_jobs)
    executor: Executor = field(default_factory=Executor)
    keep_runs: bool = False
    force: bool = False

    def __post_init__(self) -> None:
        if not self.methods or not all(isinstance(m, Method) for m in self.methods):
            raise TrialsError(f"--methods must name at least one method; valid: {', '.join(METHOD_CHOICES)}")
        if not all(isinstance(s, SceneSource) for s in self.scenes):
            raise TrialsError("scenes must be SceneSource values (see parse_scenes)")
        if not isinstance(self.executor, Executor):
            raise TrialsError(
                f"executor must be an Executor (see parse_executor); valid: {', '.join(EXECUTORS)}"
            )
        if not self.scenes:
            raise TrialsError(
                f"--scenes must name at least one scene; valid: {', '.join(BUILTIN_SCENES)} or a file"
            )
        labels = [s.label for s in self.scenes]
        dup = sorted({x for x in labels if labels.count(x) > 1})
        if dup:
            raise TrialsError(
                f"--scenes names the scene {', '.join(dup)} twice (a file's scene is named by its 'name' field)"
            )
        methods = [m.label for m in self.methods]
        dup = sorted({x for x in methods if methods.count(x) > 1})
        if dup:
            raise TrialsError(f"--methods names {', '.join(dup)} twice")
        for name in ("trials", "max_plans", "jobs"):
            checks.integer(getattr(self, name), f"--{name.replace('_', '-')}", TrialsError, ge=1)
        JOBS.check(self.jobs, f"--jobs {self.jobs}", option="--jobs")
        TRIALS.check(
            len(self.scenes) * len(self.methods) * self.trials,
            f"--trials {self.trials} of {len(self.scenes)} scene(s) × {len(self.methods)} method(s)",
            hint="lower --trials or name fewer --scenes or --methods",
        )
        checks.number(self.budget, "--budget", TrialsError, gt=0, unit="s")
        if self.voxel_size is not None:
            checks.number(self.voxel_size, "--voxel-size", TrialsError, gt=0, unit="m")

    def keys(self) -> list[tuple[str, str, int]]:
        """Every trial's (scene, method, seed), in table order."""
        return [(s.label, m.label, k) for s in self.scenes for m in self.methods for k in range(self.trials)]


@dataclass(frozen=True)
class SweepProgress:
    """Where a sweep is: ``record`` is the trial that just finished (None at the start).

    ``rates`` maps each method to (objects grasped, objects) over its finished trials so far.
    """

    total: int
    done: int
    to_run: int
    ran: int
    executor: str
    jobs: int
    record: dict[str, Any] | None
    rates: dict[str, tuple[int, int]]


@dataclass(frozen=True)
class SweepResult:
    """What :func:`run_trials` did. ``table`` is ``table.json``'s document."""

    out: Path
    total: int
    done: int
    ran: int
    skipped: int
    errors: int
    interrupted: bool
    seconds: float
    table: dict[str, Any]


# -- parsing the command line ---------------------------------------------------------------------


def _items(text: str, option: str, valid: str) -> list[str]:
    items = [t.strip() for t in text.split(",")]
    if not text.strip() or any(not t for t in items):
        raise TrialsError(f"{option} must be a comma-separated list of {valid}; got {text!r}")
    return items


def parse_methods(text: str) -> tuple[Method, ...]:
    """``sample:10,optimize`` → methods (one-line errors name the valid choices)."""
    return tuple(Method.parse(t) for t in _items(text, "--methods", ", ".join(METHOD_CHOICES)))


def parse_scenes(text: str) -> tuple[SceneSource, ...]:
    """``bathroom,kitchen,my_scene.json`` → scene sources (files are read and validated now)."""
    return tuple(
        SceneSource.parse(t)
        for t in _items(text, "--scenes", f"{', '.join(BUILTIN_SCENES)} or scene JSON files")
    )


def parse_executor(text: str) -> Executor:
    """``local``, ``dask`` or ``dask://HOST:PORT``."""
    t = text.strip()
    if t in ("local", "dask"):
        return Executor(t)
    if t.startswith("dask://"):
        host, sep, port = t[len("dask://") :].rpartition(":")
        if sep and host and port.isdigit() and 0 < int(port) < 65536:
            return Executor("remote", f"tcp://{host}:{int(port)}")
    raise TrialsError(f"unknown executor {t!r}; valid: {', '.join(EXECUTORS)}")


# -- settings -----------------------------------------------------------------------------------


def settings_doc(options: TrialOptions) -> dict[str, Any]:
    """What makes a trial set: what a rerun must repeat to go on in the same out folder."""
    return {
        "schema": SETTINGS_SCHEMA,
        "occlugrasp_version": __version__,
        "scenes": [s.settings() for s in options.scenes],
        "methods": [m.label for m in options.methods],
        "trials": options.trials,
        "budget": float(options.budget),
        "max_plans": options.max_plans,
        "voxel_size": options.voxel_size,
    }


def _changes(old: dict[str, Any], new: dict[str, Any]) -> list[str]:
    out = []
    for key in new:
        a, b = old.get(key), new[key]
        if key == "scenes" and isinstance(a, list):
            la, lb = [s.get("label") for s in a], [s["label"] for s in b]
            if la != lb:
                out.append(f"scenes {','.join(map(str, la))} → {','.join(lb)}")
            else:
                out += [
                    f"scene {s['label']}'s content changed"
                    for s, t in zip(b, a, strict=True)
                    if s["sha256"] != t.get("sha256")
                ]
        elif key == "methods" and a != b:
            out.append(f"methods {','.join(map(str, a or []))} → {','.join(b)}")
        elif a != b:
            out.append(f"{key} {a} → {b}")
    return out


def prepare_out(out: Path, options: TrialOptions, *, write: bool = True) -> bool:
    """Check (or start) the out folder's ``settings.json``; with ``force``, discard its trials and tables.

    With ``write`` False only check. True when the folder's trials count (same settings), False when
    the trial set starts afresh.

    Raises:
        TrialsError: ``out`` holds trials of other settings (without ``force``; the message names
            what changed), is a file, or is a non-empty folder without a trial set.
    """
    if out.exists() and not out.is_dir():
        raise TrialsError(f"--out {out} is a file; give a folder")
    check_output_folder(out, "--out", TrialsError)  # under a file, in /proc: said before any trial
    new = settings_doc(options)
    settings = out / SETTINGS_FILE
    if settings.exists():
        try:
            old = json.loads(settings.read_text())
            if not isinstance(old, dict):
                raise ValueError("not an object")
        except (OSError, ValueError) as err:
            raise TrialsError(f"{settings} can't be read ({err}); give --force to start over") from err
        changes = _changes(old, new)
        if not changes:
            return True
        if not options.force:
            raise TrialsError(
                f"{out} holds trials of other settings ({'; '.join(changes)}); rerun with the same "
                "settings to go on, give --force to discard them, or choose a new --out"
            )
    elif out.exists() and any(out.iterdir()) and not options.force:
        raise TrialsError(
            f"{out} exists, is not empty and holds no trial set ({SETTINGS_FILE}); choose a new --out"
        )
    if not write:
        return False
    if options.force:
        for name in (TRIALS_FILE, *TABLE_FILES):
            with contextlib.suppress(FileNotFoundError):
                (out / name).unlink()
        shutil.rmtree(out / RUNS_DIR, ignore_errors=True)
    out.mkdir(parents=True, exist_ok=True)
    write_json_atomic(settings, new)
    return False
