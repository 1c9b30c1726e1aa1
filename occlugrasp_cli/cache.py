"""The work folder: one sub-folder per stage, each with a ``manifest.json``, atomic writes, up-to-date checks.

A session's work folder (``occlugrasp-out/<session name>/`` by default) holds one folder per stage
(:data:`STAGES`). A stage folder holds the stage's artifacts and a ``manifest.json`` recording the
occlugrasp version, the parameters, the sha256 of every input and output, when the stage started and
how long it took. A stage is up to date when its manifest still matches (:meth:`WorkFolder.check`).

:meth:`WorkFolder.run` is the one way a stage writes its folder::

    with work.run("fuse", params, {"session": session_path}, force=force) as run:
        if not run.cached:
            write_atomic(run.path("tsdf.npz"), data)
            run.summary = {"frames": 120}
    tsdf = run.path("tsdf.npz")  # the fresh or the cached artifact

A context manager can't skip its body, so the body checks ``run.cached`` itself and must not write
into ``run.dir`` when it is set. A fresh run writes into a hidden temporary folder beside the stage
folder; only when the body finishes is the manifest written and the folder swapped into place, so an
interrupted run never leaves a half-written stage folder that looks valid.

The parts live beside it and are re-exported here: :mod:`~occlugrasp_cli.manifest` (manifest
values and comparisons), :mod:`~occlugrasp_cli.hashes` (sha256 of inputs and outputs),
:mod:`~occlugrasp_cli.atomic` (atomic writes) and :mod:`~occlugrasp_cli.swap` (the folder swap).
"""

from __future__ import annotations

import contextlib
import dataclasses
import datetime as _dt
import errno
import logging
import os
import re
import shutil
import time
from collections.abc import Iterator, Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from occlugrasp_cli import __version__
from occlugrasp_cli.atomic import fsync_dir, write_atomic, write_json_atomic
from occlugrasp_cli.errors import CacheError
from occlugrasp_cli.hashes import file_sha256, path_sha256, tree_files
from occlugrasp_cli.manifest import (
    MANIFEST,
    MANIFEST_SCHEMA,
    MISSING,
    STALE,
    UP_TO_DATE,
    StageStatus,
    manifest_problem,
    normalize,
    normalize_params,
    param_changes,
    read_manifest,
)
from occlugrasp_cli.swap import TEMP_NAME, make_temp_dir, recover, swap_in

# What a run repaired in the work folder; the CLI prints each record as a warning line.
log = logging.getLogger(__name__)
# Reasons of a stale or missing stage that mean its folder was damaged (not that its inputs changed).
_DAMAGE = re.compile(r"is unreadable|is malformed|artifact .* (is missing|was modified)")

__all__ = [
    "MANIFEST",
    "MANIFEST_SCHEMA",
    "MISSING",
    "STAGES",
    "STALE",
    "UP_TO_DATE",
    "StageRun",
    "StageStatus",
    "WorkFolder",
    "default_workdir",
    "file_sha256",
    "path_sha256",
    "write_atomic",
    "write_json_atomic",
]

STAGES: tuple[str, ...] = ("fuse", "frontiers", "plan", "grasp", "report")
"""The offline stages in pipeline order."""

OUT_DIR_NAME = "occlugrasp-out"
_NO_ROOM = {errno.ENOSPC, errno.EDQUOT, errno.EFBIG, errno.EROFS}
_STAGE_NAME = re.compile(r"[A-Za-z0-9_][A-Za-z0-9_.-]*")


# --------------------------------------------------------------------------------------------- paths


def default_workdir(session_path: Path, cwd: Path | None = None) -> Path:
    """The default work folder of a session: ``<cwd>/occlugrasp-out/<session name>``.

    The session name is the folder's name for a rosbag2 folder and the file's stem for a bare
    ``.mcap`` file. ``cwd`` defaults to the current directory. The path need not exist.
    """
    path = Path(os.path.abspath(session_path))
    name = path.stem if path.suffix.lower() == ".mcap" and not path.is_dir() else path.name
    if not name:
        raise CacheError(f"can't name a work folder after session path {session_path}; pass --workdir")
    base = Path.cwd() if cwd is None else Path(cwd)
    return base / OUT_DIR_NAME / name


# --------------------------------------------------------------------------------------------- values


@dataclass
class StageRun:
    """The handle :meth:`WorkFolder.run` yields.

    ``dir`` is the folder to write artifacts into (a temporary folder for a fresh run) or, when
    ``cached`` is True, the existing stage folder, which must then be only read. ``summary`` is
    extra information the body may set for the manifest's ``"summary"``; for a cached run it holds
    the recorded summary.
    """

    stage: str
    dir: Path
    cached: bool
    summary: dict[str, Any] = field(default_factory=dict)

    def path(self, name: str) -> Path:
        """Path of artifact ``name`` (relative, may contain sub-folders) in :attr:`dir`."""
        return self.dir / name


# --------------------------------------------------------------------------------------------- work folder

_Hashes = dict[str, tuple[str, str | None]]  # input name -> (absolute path, sha256 or None if unreadable)


class WorkFolder:
    """A session's work folder. Nothing is created on disk until a stage is written."""

    def __init__(self, root: Path) -> None:
        """Use ``root`` (made absolute) as the work folder."""
        self.root: Path = Path(os.path.abspath(root))

    def __repr__(self) -> str:
        """``WorkFolder('/path')``."""
        return f"WorkFolder({str(self.root)!r})"

    # ----------------------------------------------------------------------------------- reading

    def stage_dir(self, stage: str) -> Path:
        """The folder of ``stage``: ``root / stage``."""
        return self.root / _check_stage_name(stage)

    def manifest(self, stage: str) -> dict[str, Any] | None:
        """The parsed manifest of ``stage``; ``None`` when missing, unreadable or not a JSON object."""
        manifest, _problem = self._read_manifest(stage)
        return manifest

    def _read_manifest(self, stage: str) -> tuple[dict[str, Any] | None, str]:
        """(manifest, "") or (None, why there is none)."""
        return read_manifest(self.stage_dir(stage) / MANIFEST)

    def check(
        self,
        stage: str,
        params: Mapping[str, Any] | None = None,
        inputs: Mapping[str, Path] | None = None,
    ) -> StageStatus:
        """Whether ``stage``'s folder is up to date.

        Up to date when the manifest exists and parses, was made by this occlugrasp version, its
        parameters equal ``params`` (when given), it records exactly the input names of ``inputs``
        and each of those files or folders still hashes the same (when given; else every recorded
        input is re-hashed at its recorded path), and every recorded output exists with its recorded
        sha256. The reason names the first mismatch found (every changed parameter at once).
        Raises :class:`CacheError` for parameters that can't be recorded.
        """
        norm = None if params is None else normalize_params(params)
        hashes = None if inputs is None else _hash_inputs(inputs, strict=False)
        return self._check(stage, norm, hashes)

    def _check(self, stage: str, params: dict[str, Any] | None, hashes: _Hashes | None) -> StageStatus:
        """:meth:`check` with normalized parameters and already-hashed inputs."""
        manifest, problem = self._read_manifest(stage)
        if manifest is None:
            return StageStatus(stage, MISSING, problem, None)

        def stale(reason: str) -> StageStatus:
            return StageStatus(stage, STALE, reason, manifest)

        made_by = manifest.get("occlugrasp_version")
        if made_by != __version__:
            return stale(
                f"made by occlugrasp {made_by}" if made_by else "made by an unknown occlugrasp version"
            )
        malformed = manifest_problem(manifest, stage)
        if malformed:
            return stale(f"{MANIFEST} is malformed ({malformed})")

        if params is not None:
            changes = param_changes(manifest["params"], params)
            if changes:
                return stale("; ".join(changes))

        recorded: dict[str, dict[str, str]] = manifest["inputs"]
        if hashes is not None:
            for name in hashes:
                if name not in recorded:
                    return stale(f"input {name} added")
            for name in recorded:
                if name not in hashes:
                    return stale(f"input {name} no longer used")
            current = hashes
        else:
            current = {name: (entry["path"], None) for name, entry in recorded.items()}
        for name, entry in recorded.items():
            path, sha = current[name]
            if sha is None:
                sha = _try_hash(Path(path))
            if sha is None:
                return stale(f"input {name} ({path}) is missing or unreadable")
            if sha != entry["sha256"]:
                return stale(f"input {name} ({path}) changed")

        stage_dir = self.stage_dir(stage)
        for rel, sha in manifest["outputs"].items():
            full = stage_dir / rel
            if not full.is_file():
                return stale(f"artifact {rel} is missing")
            if _try_hash(full) != sha:
                return stale(f"artifact {rel} was modified")
        return StageStatus(stage, UP_TO_DATE, "", manifest)

    def recover(self, stage: str) -> list[str]:
        """Repair what a killed run of ``stage`` left behind (see :func:`occlugrasp_cli.swap.recover`);
        returns what was done, one line each, and logs each line as a warning on :data:`log` (the
        CLI prints them)."""
        done = recover(self.root, _check_stage_name(stage))
        for line in done:
            log.warning("%s (left by an interrupted run in %s)", line, self.root)
        return done

    def status(self, session: Path | None = None) -> list[StageStatus]:
        """:meth:`check` of every stage in :data:`STAGES`, in pipeline order, against what each recorded.

        A stage kept per variant (``plan/<method>/``, a work folder of its own) lists each variant
        as ``<stage>/<variant>``. With ``session``, the session asked about: the work folder is
        named after the session's folder, so another session of the same name finds the first
        one's folder; a stage made from a different recording is then stale and says so.
        """
        out: list[StageStatus] = []
        for stage in STAGES:
            self.recover(stage)
            folder = self.root / stage
            variants = []
            if folder.is_dir() and not (folder / MANIFEST).exists():
                sub = WorkFolder(folder)
                for name in {
                    m.group("stage") for p in folder.iterdir() if (m := TEMP_NAME.fullmatch(p.name))
                }:
                    sub.recover(name)
                variants = sorted(p.name for p in folder.iterdir() if (p / MANIFEST).is_file())
            if variants:
                sub = WorkFolder(folder)
                out.extend(dataclasses.replace(sub.check(v), stage=f"{stage}/{v}") for v in variants)
            else:
                out.append(self.check(stage))
        other = None if session is None else _other_session(out, Path(session))
        if other is None:
            return out
        return [s if s.manifest is None else dataclasses.replace(s, state=STALE, reason=other) for s in out]

    # ----------------------------------------------------------------------------------- writing

    def _ensure_root(self) -> None:
        """Create the work folder, or raise :class:`CacheError` naming it."""
        try:
            self.root.mkdir(parents=True, exist_ok=True)
        except FileExistsError as e:
            raise CacheError(f"work folder {self.root} exists and is not a folder") from e
        except OSError as e:
            raise CacheError(f"can't create work folder {self.root}: {e.strerror or e}") from e
        if not os.access(self.root, os.W_OK | os.X_OK):
            raise CacheError(f"work folder {self.root} is not writable")

    @contextlib.contextmanager
    def run(
        self,
        stage: str,
        params: Mapping[str, Any],
        inputs: Mapping[str, Path],
        *,
        force: bool = False,
    ) -> Iterator[StageRun]:
        """Run ``stage`` unless it is up to date; see the module docstring for the pattern.

        When not ``force`` and :meth:`check` says up to date, yields a cached :class:`StageRun` on the
        existing folder and writes nothing. Otherwise yields a run on a temporary folder
        ``root/.<stage>.tmp-<random>``; when the body finishes normally, every file in it is hashed,
        the manifest is written, the folder replaces the stage folder and ``run.dir`` is updated to
        point at it (so ``run.path`` works after the ``with`` block either way). If the body raises
        (``KeyboardInterrupt`` included) the temporary folder is removed, the old stage folder is
        left as it was and the exception propagates.

        Inputs are hashed before the body runs, so an input edited while the stage runs makes it
        stale. Raises :class:`CacheError` for parameters or a summary that can't be recorded, a
        missing input, or a work folder that can't be written.
        """
        _check_stage_name(stage)
        norm = normalize_params(params)
        hashes = _hash_inputs(inputs, strict=True)
        self.recover(stage)
        if not force:
            status = self._check(stage, norm, hashes)
            if status.up_to_date and status.manifest is not None:
                summary = status.manifest.get("summary")
                yield StageRun(stage, self.stage_dir(stage), True, dict(summary) if summary else {})
                return
            if _DAMAGE.search(status.reason):  # not a change of inputs or parameters: say it
                log.warning("%s: %s; running it again", stage, status.reason)

        self._ensure_root()
        tmp = self._make_temp_dir(stage)
        try:
            started_at = _dt.datetime.now(_dt.timezone.utc).isoformat(timespec="seconds")
            t0 = time.monotonic()
            run = StageRun(stage, tmp, False)
            yield run
            seconds = time.monotonic() - t0
            if not isinstance(run.summary, Mapping):
                raise CacheError(f"stage summary must be a dict, not {type(run.summary).__name__}")
            summary = normalize(run.summary, "stage summary")
            outputs = _hash_outputs(tmp)
            manifest = {
                "schema": MANIFEST_SCHEMA,
                "stage": stage,
                "occlugrasp_version": __version__,
                "started_at": started_at,
                "seconds": round(seconds, 6),
                "params": norm,
                "inputs": {name: {"path": path, "sha256": sha} for name, (path, sha) in hashes.items()},
                "outputs": outputs,
                "summary": summary,
            }
            write_json_atomic(tmp / MANIFEST, manifest)
            fsync_dir(tmp)
            self._swap_in(stage, tmp)
            run.dir = self.stage_dir(stage)
        except OSError as e:
            shutil.rmtree(tmp, ignore_errors=True)
            if e.errno in _NO_ROOM:
                # A full disk (or quota, or a file-size limit) while the stage wrote its artifacts:
                # the environment's fault, said in one line; the previous result is untouched.
                raise CacheError(
                    f"can't write stage {stage} in {self.root}: {e.strerror or e}; nothing was kept "
                    "(the previous result, if any, is unchanged)"
                ) from e
            raise
        except BaseException:
            shutil.rmtree(tmp, ignore_errors=True)
            raise

    def _make_temp_dir(self, stage: str) -> Path:
        return make_temp_dir(self.root, stage)

    def _swap_in(self, stage: str, tmp: Path) -> None:
        swap_in(self.root, _check_stage_name(stage), tmp)


# --------------------------------------------------------------------------------------------- helpers


def _check_stage_name(stage: str) -> str:
    """``stage`` if it is a usable folder name, else :class:`CacheError`."""
    if not isinstance(stage, str) or not _STAGE_NAME.fullmatch(stage):
        raise CacheError(f"invalid stage name {stage!r}; stages are {', '.join(STAGES)}")
    return stage


def _try_hash(path: Path) -> str | None:
    """:func:`path_sha256`, or None when the path is missing or unreadable."""
    try:
        return path_sha256(path)
    except OSError:
        return None


def _hash_inputs(inputs: Mapping[str, Path], *, strict: bool) -> _Hashes:
    """Absolute path and sha256 of every input; a missing one raises (``strict``) or gets ``None``."""
    if not isinstance(inputs, Mapping):
        raise CacheError(f"stage inputs must be a dict of name -> path, not {type(inputs).__name__}")
    out: _Hashes = {}
    for name, path in inputs.items():
        if not isinstance(name, str) or not name:
            raise CacheError(f"input name {name!r} must be a non-empty string")
        full = os.path.abspath(path)
        sha = _try_hash(Path(full))
        if sha is None and strict:
            raise CacheError(f"input {name} ({full}) does not exist or can't be read")
        out[name] = (full, sha)
    return out


def _other_session(statuses: list[StageStatus], session: Path) -> str | None:
    """Why the stages were made from another recording than ``session``, or None when they were not.

    The session is the one the first stage that records one (fuse does) was made from. Another
    path holding the same recording (a copy, a moved folder) is the same session.
    """
    full = os.path.abspath(session)
    for status in statuses:
        inputs = (status.manifest or {}).get("inputs")
        entry = inputs.get("session") if isinstance(inputs, dict) else None
        if not (isinstance(entry, dict) and isinstance(entry.get("path"), str)):
            continue
        if entry["path"] == full or _try_hash(Path(full)) == entry.get("sha256"):
            return None
        return (
            f"made from another session with the same folder name, {entry['path']}: run the stages "
            "again to replace its results, or give this session a work folder of its own (--workdir)"
        )
    return None


def _hash_outputs(folder: Path) -> dict[str, str]:
    """sha256 of every file the stage body wrote, by relative POSIX name; each is flushed to disk."""
    outputs: dict[str, str] = {}
    for rel, full in tree_files(folder):
        if rel == MANIFEST:
            raise CacheError(f"a stage may not write its own {MANIFEST} (in {folder})")
        try:
            with open(full, "rb") as f:
                os.fsync(f.fileno())
            outputs[rel] = file_sha256(full)
        except OSError as e:
            raise CacheError(f"can't read artifact {full}: {e.strerror or e}") from e
    return outputs
