"""Trial sets: the paper's Table I experiment in simulation (``occlugrasp sim trials``).

Every (scene, exploration method, trial seed 0..N-1) is one run of the closed loop
(:func:`occlugrasp_cli.live.run`) on the simulated arm (:class:`~occlugrasp_cli.live.SimLink`,
the trial of ``sim:SCENE?seed=S``). A trial is one task, run in a local process pool or on a Dask
cluster; each finished trial is appended to ``OUT/trials.jsonl`` (flushed and synced to disk) the
moment it comes back, so an interrupted sweep loses no finished trial and a rerun with the same
settings (``OUT/settings.json``) runs only the trials still missing. The tables (Table I, as the
report page of the trial set shows it: :mod:`occlugrasp_cli.report.table`) are rewritten after every
trial, and also when the sweep is interrupted.

Scenes given as files travel to the workers as content (the JSON text and the mesh files it
names), never as paths, so a worker on another machine needs only the same occlugrasp version.
"""

from __future__ import annotations

import contextlib
import hashlib
import json
import logging
import math
import multiprocessing
import os
import shutil
import signal
import socket
import tempfile
import time
from collections.abc import Callable, Iterator
from concurrent.futures import FIRST_COMPLETED, Future, ProcessPoolExecutor, wait
from concurrent.futures.process import BrokenProcessPool
from dataclasses import dataclass, field, replace
from importlib import resources
from pathlib import Path
from typing import Any

from .. import __version__
from ..cache import write_json_atomic
from ..errors import OcclugraspError
from ..report.errors import ReportError
from ..report.table import TABLE_FILES, TableI, Trial, build_table, finished, parse_trial, write_tables
from .scene import BUILTIN_SCENES, Scene, load_scene, parse_scene

__all__ = [
    "DASK_HINT",
    "EXECUTORS",
    "METHOD_CHOICES",
    "SETTINGS_SCHEMA",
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
    "load_trials",
    "parse_executor",
    "parse_methods",
    "parse_scenes",
    "prepare_out",
    "run_trial",
    "run_trials",
    "settings_doc",
]

TRIAL_SCHEMA = "occlugrasp/trial/1"
SETTINGS_SCHEMA = "occlugrasp/trials-settings/1"
EXECUTORS = ("local", "dask", "dask://HOST:PORT")
METHOD_CHOICES = ("optimize", "sample:N")
DASK_HINT = "pip install 'occlugrasp[dask]'"
PAPER_METHODS = ("sample:10", "sample:50", "sample:100", "sample:200", "optimize")
TRIALS_FILE, SETTINGS_FILE, RUNS_DIR = "trials.jsonl", "settings.json", "runs"
CONNECT_TIMEOUT_S = 10.0  # [s] for a Dask scheduler to answer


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
            n = self.samples
            if isinstance(n, bool) or not isinstance(n, int) or n < 1:
                raise TrialsError(f"method sample needs a sample count >= 1, got {n!r}")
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
            text = resources.files("occlugrasp_cli.sim").joinpath("scenes", f"{spec}.json").read_text()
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
        if self.kind not in ("local", "dask", "remote"):
            raise TrialsError(f"unknown executor kind {self.kind!r}; valid: {', '.join(EXECUTORS)}")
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
            v = getattr(self, name)
            if isinstance(v, bool) or not isinstance(v, int) or v < 1:
                raise TrialsError(f"--{name.replace('_', '-')} must be an integer >= 1, got {v!r}")
        if not (isinstance(self.budget, (int, float)) and math.isfinite(self.budget) and self.budget > 0):
            raise TrialsError(f"--budget must be a positive number of seconds, got {self.budget!r}")
        if self.voxel_size is not None and not (math.isfinite(self.voxel_size) and self.voxel_size > 0):
            raise TrialsError(f"--voxel-size must be a positive length [m], got {self.voxel_size!r}")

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


# -- trials.jsonl ----------------------------------------------------------------------------------


def load_trials(path: Path, *, repair: bool = False) -> list[Trial]:
    """Every trial line of a ``trials.jsonl`` (in file order) to resume from; a line that is unreadable
    or malformed (as ``report`` would name it) is skipped, and its trial runs again.

    With ``repair``, a last line cut short (a write interrupted by a crash) is cut off the file, so
    that the next line appended starts on a line of its own.
    """
    if not path.exists():
        return []
    data = path.read_bytes()
    if repair and data and not data.endswith(b"\n"):
        keep = data[: data.rfind(b"\n") + 1]
        with open(path, "r+b") as f:
            f.truncate(len(keep))
            f.flush()
            os.fsync(f.fileno())
        data = keep
    out = []
    for number, line in enumerate(data.decode("utf-8", errors="replace").splitlines(), 1):
        with contextlib.suppress(ValueError, ReportError):
            out.append(parse_trial(json.loads(line), f"{path} line {number}", number))
    return out


def _table(lines: list[Trial], options: TrialOptions) -> TableI:
    """Table I of the trial set: the settings' columns and seeds."""
    columns = [(s.label, m.label) for s in options.scenes for m in options.methods]
    return build_table(lines, columns, options.trials, settings_doc(options))


def _append(path: Path, record: dict[str, Any], number: int) -> Trial:
    """Append a trial's line (line ``number`` of the file); the trial as read back from that line."""
    line = json.dumps(record, ensure_ascii=False, allow_nan=False, default=_plain)
    with open(path, "a", encoding="utf-8") as f:
        f.write(line + "\n")
        f.flush()
        os.fsync(f.fileno())
    return parse_trial(json.loads(line), f"{path} line {number}", number)


def _plain(obj: Any) -> Any:
    tolist = getattr(obj, "tolist", None)
    if callable(tolist):
        return tolist()
    return str(obj)


# -- one trial (runs in a worker) --------------------------------------------------------------------


def run_trial(task: TrialTask) -> dict[str, Any]:
    """Run one trial; its ``trials.jsonl`` line. An exception becomes the line's ``error``."""
    t0 = time.perf_counter()
    rec: dict[str, Any] = {
        "schema": TRIAL_SCHEMA,
        "scene": task.scene.label,
        "method": task.method.label,
        "seed": task.seed,
        "error": None,
    }
    folder: Path | None = None
    tmp: str | None = None
    try:
        if task.version != __version__:
            raise TrialsError(
                f"this worker has occlugrasp {__version__}, the sweep {task.version}: install the same version"
            )
        from ..live import RunOptions, SimLink, run

        if task.run_dir is not None:
            folder = Path(task.run_dir)
            shutil.rmtree(folder, ignore_errors=True)  # a trial cut short before: never in trials.jsonl
        else:
            if task.tmp_root is not None:
                Path(task.tmp_root).mkdir(parents=True, exist_ok=True)
            tmp = tempfile.mkdtemp(prefix=f"{task.name}-", dir=task.tmp_root)
            folder = Path(tmp) / "run"
        with task.scene.open() as scene:
            # Key frames only: the loop fuses and decides the same, for a fifth of the rendering; only
            # a kept run folder's recording shows the difference (docs/artifacts.md).
            link = SimLink(scene, task.seed, uri=f"sim:{task.scene.label}?seed={task.seed}", keyframes=True)
            options = RunOptions(
                method=task.method.name,
                samples=task.method.samples or 10,
                budget=float(task.budget),
                max_plans=task.max_plans,
                voxel_size=task.voxel_size,
                seed=task.seed,
            )
            try:
                doc = run(link, options, folder).doc
            finally:
                link.close()
        rec.update(_summary(doc, folder))
        if doc["outcome"]["outcome"] == "interrupted":
            rec["error"] = "the trial was interrupted (SIGINT in its worker); a rerun runs it again"
        rec["run"] = f"{RUNS_DIR}/{task.name}" if task.run_dir is not None else None
    except Exception as err:  # recorded, never raised: a sweep must not die of one trial
        rec["error"] = f"{type(err).__name__}: {' '.join(str(err).split())}"
    finally:
        if tmp is not None:
            shutil.rmtree(tmp, ignore_errors=True)
    rec["wall_s"] = time.perf_counter() - t0
    rec["worker"] = socket.gethostname()
    rec["occlugrasp_version"] = __version__
    return rec


def _summary(doc: dict[str, Any], folder: Path) -> dict[str, Any]:
    """The run.json fields a trial line keeps, and each exploration plan's planning time [s]."""
    plan_s = []
    for p in sorted((folder / "iterations").glob("*/plan.json")):
        with contextlib.suppress(OSError, ValueError, KeyError):
            plan_s.append(float(json.loads(p.read_text())["plan_time"]))
    return {
        "outcome": doc["outcome"]["outcome"],
        "reason": doc["outcome"]["reason"],
        "objects": doc["objects"],
        "grasped": doc["grasped"],
        "missed": doc["missed"],
        "collisions": doc["collisions"],
        "attempts": [{k: a.get(k) for k in ("outcome", "object", "t_s", "why")} for a in doc["attempts"]],
        "plans": doc["plans"],
        "plan_s": plan_s,
        "iterations": doc["iterations"],
        "distance_m": doc["distance_m"],
        "time_s": doc["time_s"],
        "per_object_s": doc["time_s"]["per_object_s"],
        "refused": len(doc["refused"]),
    }


# -- executors ------------------------------------------------------------------------------------


def _ignore_sigint() -> None:
    """Pool workers leave Ctrl-C to the main process, which stops them."""
    signal.signal(signal.SIGINT, signal.SIG_IGN)


def _error_record(task: TrialTask, error: str) -> dict[str, Any]:
    return {
        "schema": TRIAL_SCHEMA,
        "scene": task.scene.label,
        "method": task.method.label,
        "seed": task.seed,
        "error": error,
        "wall_s": None,
        "worker": None,
        "occlugrasp_version": __version__,
    }


def _run_local(tasks: list[TrialTask], jobs: int) -> Iterator[dict[str, Any]]:
    """Trials in a pool of ``jobs`` processes (spawned: open3d and forked threads don't mix), at most
    ``jobs`` handed out at a time so that a dying worker costs only the trials it held."""
    ctx = multiprocessing.get_context("spawn")
    before = {p.pid for p in multiprocessing.active_children()}
    queue = list(reversed(tasks))
    pool: ProcessPoolExecutor | None = None
    complete = False
    try:
        while queue:
            pool = ProcessPoolExecutor(min(jobs, len(queue)), mp_context=ctx, initializer=_ignore_sigint)
            running: dict[Future[dict[str, Any]], TrialTask] = {}
            broken = False
            while queue or running:
                while queue and len(running) < jobs and not broken:
                    task = queue.pop()
                    try:
                        running[pool.submit(run_trial, task)] = task
                    except BrokenProcessPool:
                        queue.append(task)
                        broken = True
                if not running:
                    break
                finished_, _ = wait(running, return_when=FIRST_COMPLETED)
                for fut in finished_:
                    task = running.pop(fut)
                    try:
                        yield fut.result()
                    except BrokenProcessPool as err:
                        broken = True
                        yield _error_record(task, f"the worker process died ({err or 'killed'})")
            pool.shutdown(wait=True)
            pool = None
        complete = True
    finally:
        if pool is not None:
            if not complete:
                for p in multiprocessing.active_children():
                    if p.pid not in before:
                        p.terminate()
            pool.shutdown(wait=complete, cancel_futures=True)


def _dask() -> Any:
    try:
        import distributed
    except ImportError as err:
        raise TrialsError(f"the dask executor needs Dask distributed: {DASK_HINT}") from err
    return distributed


@contextlib.contextmanager
def _dask_client(executor: Executor, jobs: int) -> Iterator[Any]:
    """A Dask client: of a new LocalCluster (``dask``: 127.0.0.1, no dashboard, ``jobs`` worker
    processes of one thread) or of the scheduler at ``executor.address`` (``remote``)."""
    distributed = _dask()
    if executor.kind == "dask":
        cluster = distributed.LocalCluster(
            n_workers=jobs,
            threads_per_worker=1,
            processes=True,
            host="127.0.0.1",
            dashboard_address=None,
            worker_dashboard_address=None,
            silence_logs=logging.ERROR,  # not the workers' warnings as a sweep is stopped
        )
        try:
            with distributed.Client(cluster) as client:
                yield client
        finally:
            with contextlib.suppress(Exception):
                cluster.close()
        return
    try:
        client = distributed.Client(executor.address, timeout=CONNECT_TIMEOUT_S)
    except (OSError, TimeoutError) as err:
        raise TrialsError(
            f"no Dask scheduler answers at {executor.label} ({' '.join(str(err).split())})"
        ) from err
    try:
        yield client
    finally:
        with contextlib.suppress(Exception):
            client.close()


def _run_dask(tasks: list[TrialTask], client: Any) -> Iterator[dict[str, Any]]:
    """Trials as Dask tasks, one each; results as they finish. Closing it cancels the unfinished."""
    distributed = _dask()
    futures: list[Any] = []
    try:
        by_key = {}
        for task in tasks:
            key = f"occlugrasp-trial-{task.name}-{os.getpid()}-{time.time_ns()}"
            fut = client.submit(run_trial, task, key=key, pure=False)
            by_key[fut.key] = task
            futures.append(fut)
        for fut in distributed.as_completed(futures):
            task = by_key[fut.key]
            try:
                yield fut.result()
            except Exception as err:  # a worker killed too often (KilledWorker), a lost scheduler
                yield _error_record(task, f"{type(err).__name__}: {' '.join(str(err).split())}")
    finally:
        with contextlib.suppress(Exception):
            client.cancel(futures)


# -- the sweep ------------------------------------------------------------------------------------


def _rates(done: dict[tuple[str, str, int], Trial], methods: list[str]) -> dict[str, tuple[int, int]]:
    rates = {m: (0, 0) for m in methods}
    for (_, method, _), t in done.items():
        if t.error or method not in rates:
            continue
        g, n = rates[method]
        rates[method] = (g + int(t.doc.get("grasped") or 0), n + int(t.doc.get("objects") or 0))
    return rates


def run_trials(
    options: TrialOptions,
    out: str | Path,
    *,
    progress: Callable[[SweepProgress], None] | None = None,
) -> SweepResult:
    """Run every trial of ``options`` not yet in ``OUT/trials.jsonl``, then write the tables.

    Ctrl-C stops the workers; the finished trials stay in ``trials.jsonl`` and the tables are
    written from them (``interrupted`` is set in the result).

    Raises:
        TrialsError: the out folder holds trials of other settings (without ``force``), is a file,
            or is a non-empty folder of something else; Dask is missing for a Dask executor, or
            its scheduler does not answer.
    """
    t0 = time.perf_counter()
    out = Path(out)
    if options.executor.kind != "local":
        _dask()  # a missing extra before anything is written
    # Check first, write only when the executor is there: a bad input leaves nothing behind.
    kept = prepare_out(out, options, write=False)
    log = out / TRIALS_FILE
    keys = options.keys()
    wanted = set(keys)
    lines = [t for t in load_trials(log) if t.key in wanted] if kept else []
    done = finished(lines)
    todo_keys = [k for k in keys if k not in done or done[k].error]
    with contextlib.ExitStack() as stack:
        client = None
        if todo_keys and options.executor.kind != "local":
            client = stack.enter_context(_dask_client(options.executor, options.jobs))
        prepare_out(out, options)
        if kept:
            load_trials(log, repair=True)
        return _sweep(options, out, lines, todo_keys, client, progress, t0)


def _sweep(
    options: TrialOptions,
    out: Path,
    lines: list[Trial],
    todo_keys: list[tuple[str, str, int]],
    client: Any,
    progress: Callable[[SweepProgress], None] | None,
    t0: float,
) -> SweepResult:
    log = out / TRIALS_FILE
    number = log.read_bytes().count(b"\n") if log.exists() else 0  # lines so far (repaired: all whole)
    keys = options.keys()
    done = finished(lines)
    skipped = len(keys) - len(todo_keys)
    methods = [m.label for m in options.methods]
    scenes = {s.label: s for s in options.scenes}
    by_label = {m.label: m for m in options.methods}
    ran = 0
    interrupted = False
    with tempfile.TemporaryDirectory(prefix="occlugrasp-trials-") as tmp_root:
        tasks = [
            TrialTask(
                scene=scenes[s],
                method=by_label[m],
                seed=k,
                budget=float(options.budget),
                max_plans=options.max_plans,
                voxel_size=options.voxel_size,
                version=__version__,
                run_dir=None,
                tmp_root=tmp_root if options.executor.kind != "remote" else None,
            )
            for s, m, k in todo_keys
        ]
        if options.keep_runs:
            tasks = [replace(t, run_dir=str((out / RUNS_DIR / t.name).resolve())) for t in tasks]
            (out / RUNS_DIR).mkdir(exist_ok=True)
        state = {
            "total": len(keys),
            "executor": options.executor.label,
            "jobs": options.jobs,
            "to_run": len(tasks),
        }
        if progress is not None:
            progress(SweepProgress(done=skipped, ran=0, record=None, rates=_rates(done, methods), **state))
        if tasks:
            results = _run_local(tasks, options.jobs) if client is None else _run_dask(tasks, client)
            try:
                with contextlib.closing(results):
                    for rec in results:
                        number += 1
                        lines.append(_append(log, rec, number))
                        ran += 1
                        done = finished(lines)
                        write_tables(out, _table(lines, options), figure=False)
                        if progress is not None:
                            n_done = sum(1 for t in done.values() if not t.error)
                            progress(
                                SweepProgress(
                                    done=n_done, ran=ran, record=rec, rates=_rates(done, methods), **state
                                )
                            )
            except KeyboardInterrupt:
                interrupted = True
    final = finished(lines)
    table = write_tables(out, _table(lines, options))
    return SweepResult(
        out=out,
        total=len(keys),
        done=sum(1 for t in final.values() if not t.error),
        ran=ran,
        skipped=skipped,
        errors=sum(1 for t in final.values() if t.error),
        interrupted=interrupted,
        seconds=time.perf_counter() - t0,
        table=table,
    )
