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

The value types, the command line's parsing and the settings file are in
:mod:`occlugrasp_cli.sim.trial_set` (re-exported here).
"""

from __future__ import annotations

import contextlib
import json
import logging
import multiprocessing
import os
import shutil
import signal
import socket
import tempfile
import time
from collections.abc import Callable, Generator, Iterator
from concurrent.futures import FIRST_COMPLETED, Future, ProcessPoolExecutor, wait
from concurrent.futures.process import BrokenProcessPool
from dataclasses import replace
from pathlib import Path
from typing import Any

from .. import __version__
from ..report.errors import ReportError
from ..report.table import TableI, Trial, build_table, finished, parse_trial, write_tables

# `X as X`: the trial set's names, defined here before trial_set.py, are importable from here still.
from .trial_set import DASK_HINT as DASK_HINT
from .trial_set import EXECUTORS as EXECUTORS
from .trial_set import METHOD_CHOICES as METHOD_CHOICES
from .trial_set import (
    RUNS_DIR,
    TRIALS_FILE,
)
from .trial_set import SETTINGS_SCHEMA as SETTINGS_SCHEMA
from .trial_set import TRIAL_SCHEMA as TRIAL_SCHEMA
from .trial_set import Executor as Executor
from .trial_set import Method as Method
from .trial_set import SceneSource as SceneSource
from .trial_set import SweepProgress as SweepProgress
from .trial_set import SweepResult as SweepResult
from .trial_set import TrialOptions as TrialOptions
from .trial_set import TrialsError as TrialsError
from .trial_set import TrialTask as TrialTask
from .trial_set import default_jobs as default_jobs
from .trial_set import parse_executor as parse_executor
from .trial_set import parse_methods as parse_methods
from .trial_set import parse_scenes as parse_scenes
from .trial_set import prepare_out as prepare_out
from .trial_set import settings_doc as settings_doc

__all__ = ["CONNECT_TIMEOUT_S", "load_trials", "run_trial", "run_trials"]

CONNECT_TIMEOUT_S = 10.0  # [s] for a Dask scheduler to answer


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
                doc = run(link, options, folder, keep=task.run_dir is not None).doc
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


def _share_cores(jobs: int) -> None:
    """Let this worker's open3d (rendering, fusing) use its share of the cores. Each worker's own
    thread pool over all of them, ``jobs`` times over, made a 2-core sweep ~1.3-1.9x slower."""
    import open3d as o3d

    share = default_jobs() // max(1, jobs)
    o3d.utility.set_max_threads(max(1, share) if share < default_jobs() else 0)


def _local_worker(jobs: int) -> None:
    _ignore_sigint()
    _share_cores(jobs)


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


def _run_local(tasks: list[TrialTask], jobs: int) -> Generator[dict[str, Any], None, None]:
    """Trials in a pool of ``jobs`` processes (spawned: open3d and forked threads don't mix), at most
    ``jobs`` handed out at a time so that a dying worker costs only the trials it held."""
    ctx = multiprocessing.get_context("spawn")
    before = {p.pid for p in multiprocessing.active_children()}
    queue = list(reversed(tasks))
    pool: ProcessPoolExecutor | None = None
    complete = False
    try:
        while queue:
            pool = ProcessPoolExecutor(
                min(jobs, len(queue)), mp_context=ctx, initializer=_local_worker, initargs=(jobs,)
            )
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
                client.run(_share_cores, jobs)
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


def _run_dask(tasks: list[TrialTask], client: Any) -> Generator[dict[str, Any], None, None]:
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


def _tasks(
    options: TrialOptions, out: Path, todo_keys: list[tuple[str, str, int]], tmp_root: str
) -> list[TrialTask]:
    """The trials to run, as sent to the workers (kept run folders under ``OUT/runs/``)."""
    scenes = {s.label: s for s in options.scenes}
    by_label = {m.label: m for m in options.methods}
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
    return tasks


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
    skipped = len(keys) - len(todo_keys)
    methods = [m.label for m in options.methods]
    ran = 0
    interrupted = False
    with tempfile.TemporaryDirectory(prefix="occlugrasp-trials-") as tmp_root:
        tasks = _tasks(options, out, todo_keys, tmp_root)

        def report(n_done: int, record: dict[str, Any] | None) -> None:
            if progress is not None:
                progress(
                    SweepProgress(
                        total=len(keys),
                        done=n_done,
                        to_run=len(tasks),
                        ran=ran,
                        executor=options.executor.label,
                        jobs=options.jobs,
                        record=record,
                        rates=_rates(finished(lines), methods),
                    )
                )

        report(skipped, None)
        if tasks:
            results = _run_local(tasks, options.jobs) if client is None else _run_dask(tasks, client)
            try:
                with contextlib.closing(results):
                    for rec in results:
                        number += 1
                        lines.append(_append(log, rec, number))
                        ran += 1
                        write_tables(out, _table(lines, options), figure=False)
                        report(sum(1 for t in finished(lines).values() if not t.error), rec)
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
