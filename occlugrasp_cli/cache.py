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
"""

from __future__ import annotations

import contextlib
import dataclasses
import datetime as _dt
import errno
import hashlib
import json
import math
import numbers
import os
import re
import secrets
import shutil
import stat
import time
from collections.abc import Iterator, Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from occlugrasp_cli import __version__
from occlugrasp_cli.errors import CacheError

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

MANIFEST = "manifest.json"
"""File name of a stage's manifest inside its stage folder."""

MANIFEST_SCHEMA = "occlugrasp/manifest/1"
"""Value of the manifest's ``"schema"`` field."""

UP_TO_DATE = "up to date"
STALE = "stale"
MISSING = "missing"

OUT_DIR_NAME = "occlugrasp-out"
_BLOCK = 1 << 20  # 1 MiB
_NO_ROOM = {errno.ENOSPC, errno.EDQUOT, errno.EFBIG, errno.EROFS}
_STAGE_NAME = re.compile(r"[A-Za-z0-9_][A-Za-z0-9_.-]*")
_MAX_VALUE_TEXT = 60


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


# --------------------------------------------------------------------------------------------- hashing


def file_sha256(path: Path) -> str:
    """Hex sha256 of a file's contents, read in 1 MiB blocks. Raises ``OSError`` if it can't be read.

    Only a regular file is read: a FIFO would block and ``/dev/zero`` never end.
    """
    if not stat.S_ISREG(os.stat(path).st_mode):
        raise OSError(f"{path} is not a regular file")
    digest = hashlib.sha256()
    with open(path, "rb") as f:
        while block := f.read(_BLOCK):
            digest.update(block)
    return digest.hexdigest()


def path_sha256(path: Path) -> str:
    """Hex sha256 of a file (:func:`file_sha256`) or of a directory tree.

    A directory (e.g. a rosbag2 session folder) hashes the sorted list of its files' relative POSIX
    paths together with each file's sha256, so renaming, adding, removing or editing any file inside
    changes it. Raises ``OSError`` if the path doesn't exist or can't be read.
    """
    path = Path(path)
    if not path.is_dir():
        return file_sha256(path)
    session = _session_tree(path)
    if session is not None:
        return session
    digest = hashlib.sha256(b"occlugrasp-tree-1\n")
    for rel, full in _tree_files(path):
        digest.update(f"{rel}\0{file_sha256(full)}\n".encode())
    return digest.hexdigest()


def _session_tree(path: Path) -> str | None:
    """The hash of a rosbag2 session folder by what is read of it, or None if it is not one.

    ``metadata.yaml`` and the MCAP files it lists (wherever they are: a listed file outside the
    folder is part of the session), or the folder's ``*.mcap`` without one. Anything else in the
    folder (a work folder made inside it, notes) is not the session and does not change it.
    """
    if not ((path / "metadata.yaml").is_file() or any(path.glob("*.mcap"))):
        return None
    from .errors import OcclugraspError
    from .session.bag import session_files

    try:
        files, _metadata, _warnings = session_files(path)
    except OcclugraspError:
        return None  # not a readable session: hashed as a plain tree (reading it will say why)
    digest = hashlib.sha256(b"occlugrasp-session-1\n")
    meta = path / "metadata.yaml"
    if meta.is_file():
        digest.update(f"metadata.yaml\0{file_sha256(meta)}\n".encode())
    for full in files:
        name = os.path.relpath(os.path.abspath(full), os.path.abspath(path))
        digest.update(f"{Path(name).as_posix()}\0{file_sha256(full)}\n".encode())
    return digest.hexdigest()


def _tree_files(root: Path) -> list[tuple[str, Path]]:
    """Every regular file under ``root`` as (relative POSIX path, full path), sorted by relative path."""
    files: list[tuple[str, Path]] = []
    for dirpath, _dirnames, filenames in os.walk(root):
        for name in filenames:
            full = Path(dirpath, name)
            if full.is_file():
                files.append((full.relative_to(root).as_posix(), full))
    files.sort(key=lambda item: item[0])
    return files


# --------------------------------------------------------------------------------------------- atomic writes


def _fsync_dir(path: Path) -> None:
    """Flush a directory's entries to disk where the platform allows it."""
    try:
        fd = os.open(path, os.O_RDONLY)
    except OSError:
        return
    try:
        os.fsync(fd)
    except OSError:
        pass
    finally:
        os.close(fd)


def write_atomic(path: Path, data: bytes | str) -> None:
    """Write ``data`` (a ``str`` as UTF-8) to ``path`` so that readers see the old file or the new one.

    The data goes to a hidden temporary file in the same folder, is flushed to disk, and the file is
    renamed over ``path``. On any failure the temporary file is removed. The folder must exist.
    The new file gets the usual permissions (0666 minus the umask). Raises :class:`CacheError`
    naming the path when it can't be written.
    """
    path = Path(path)
    payload = data.encode("utf-8") if isinstance(data, str) else bytes(data)
    flags = os.O_WRONLY | os.O_CREAT | os.O_EXCL | getattr(os, "O_BINARY", 0)
    while True:
        tmp = path.with_name(f".{path.name}.{secrets.token_hex(6)}.tmp")
        try:
            fd = os.open(tmp, flags, 0o666)
            break
        except FileExistsError:
            continue
        except OSError as e:
            raise CacheError(f"can't write {path}: {e.strerror or e}") from e
    try:
        try:
            with os.fdopen(fd, "wb") as f:
                f.write(payload)
                f.flush()
                os.fsync(f.fileno())
            os.replace(tmp, path)
        except BaseException:
            with contextlib.suppress(OSError):
                os.unlink(tmp)
            raise
    except OSError as e:
        raise CacheError(f"can't write {path}: {e.strerror or e}") from e
    _fsync_dir(path.parent)


def _json_default(obj: Any) -> Any:
    """Serialize NumPy arrays and scalars (anything with ``tolist``) as plain JSON values."""
    tolist = getattr(obj, "tolist", None)
    if callable(tolist):
        return tolist()
    raise TypeError(f"{type(obj).__name__} is not JSON serializable")


def write_json_atomic(path: Path, obj: Any) -> None:
    """Write ``obj`` as JSON (indent 2, keys in insertion order, trailing newline) via :func:`write_atomic`.

    NumPy arrays and scalars are written as lists and numbers. The output is strict JSON: NaN and
    infinities are refused. Raises :class:`CacheError` naming the path for a value that can't be
    written.
    """
    try:
        text = json.dumps(obj, indent=2, ensure_ascii=False, allow_nan=False, default=_json_default)
    except (TypeError, ValueError) as e:
        raise CacheError(f"can't write {path} as JSON: {e}") from e
    write_atomic(path, text + "\n")


# --------------------------------------------------------------------------------------------- JSON values


def _normalize(value: Any, where: str) -> Any:
    """``value`` as plain JSON data (tuples become lists, NumPy numbers become int/float).

    Raises :class:`CacheError` naming ``where`` (e.g. ``parameter options.steps[2]``) for anything
    else: non-string keys, non-finite numbers, paths, arrays, arbitrary objects.
    """
    if value is None or isinstance(value, (bool, str)):
        return value
    if isinstance(value, numbers.Integral):
        return int(value)
    if isinstance(value, numbers.Real):
        f = float(value)
        if not math.isfinite(f):
            raise CacheError(f"{where} is {f}; only finite numbers can be recorded")
        return f
    if isinstance(value, Mapping):
        out: dict[str, Any] = {}
        for key, item in value.items():
            if not isinstance(key, str):
                raise CacheError(f"{where} has key {key!r}; keys must be strings")
            out[key] = _normalize(item, f"{where}.{key}")
        return out
    if isinstance(value, (list, tuple)):
        return [_normalize(item, f"{where}[{i}]") for i, item in enumerate(value)]
    raise CacheError(
        f"{where} is a {type(value).__name__}, which can't be recorded in a manifest; "
        "use numbers, strings, booleans, None, lists or dicts"
    )


def _normalize_params(params: Mapping[str, Any]) -> dict[str, Any]:
    """Parameters as plain JSON data; :class:`CacheError` names the first one that isn't."""
    if not isinstance(params, Mapping):
        raise CacheError(f"stage parameters must be a dict, not {type(params).__name__}")
    out: dict[str, Any] = {}
    for key, value in params.items():
        if not isinstance(key, str):
            raise CacheError(f"parameter name {key!r} must be a string")
        out[key] = _normalize(value, f"parameter {key}")
    return out


def _json_equal(a: Any, b: Any) -> bool:
    """Equality of JSON values that, unlike ``==``, tells booleans from numbers (``True != 1``)."""
    if isinstance(a, bool) or isinstance(b, bool):
        return isinstance(a, bool) and isinstance(b, bool) and a == b
    if isinstance(a, dict) and isinstance(b, dict):
        return a.keys() == b.keys() and all(_json_equal(a[k], b[k]) for k in a)
    if isinstance(a, list) and isinstance(b, list):
        return len(a) == len(b) and all(_json_equal(x, y) for x, y in zip(a, b, strict=True))
    if isinstance(a, (dict, list)) or isinstance(b, (dict, list)):
        return False
    if isinstance(a, (int, float)) and isinstance(b, (int, float)):
        return a == b
    return type(a) is type(b) and a == b


def _show(value: Any) -> str:
    """A short one-line rendering of a JSON value for a reason string."""
    text = json.dumps(value, ensure_ascii=False)
    return text if len(text) <= _MAX_VALUE_TEXT else text[: _MAX_VALUE_TEXT - 1] + "…"


def _param_changes(old: Mapping[str, Any], new: Mapping[str, Any], prefix: str = "") -> list[str]:
    """Human-readable differences between recorded and current parameters (nested dicts by dotted name)."""
    changes: list[str] = []
    for key in new:
        name = prefix + key
        if key not in old:
            changes.append(f"parameter {name} added (= {_show(new[key])})")
        elif isinstance(old[key], dict) and isinstance(new[key], dict):
            changes.extend(_param_changes(old[key], new[key], name + "."))
        elif not _json_equal(old[key], new[key]):
            changes.append(f"parameter {name} changed ({_show(old[key])} → {_show(new[key])})")
    for key in old:
        if key not in new:
            changes.append(f"parameter {prefix + key} removed (was {_show(old[key])})")
    return changes


# --------------------------------------------------------------------------------------------- values


@dataclass(frozen=True)
class StageStatus:
    """Whether a stage's folder is usable as it is.

    ``state`` is :data:`UP_TO_DATE`, :data:`STALE` (a manifest exists but no longer matches) or
    :data:`MISSING` (no readable manifest). ``reason`` says why in one line, e.g. ``"parameter
    voxel_size changed (0.004 → 0.005)"``; it is ``""`` when up to date. ``manifest`` is the parsed
    manifest, or ``None`` when there is none.
    """

    stage: str
    state: str
    reason: str
    manifest: dict[str, Any] | None

    @property
    def up_to_date(self) -> bool:
        """True when the stage can be used without rerunning it."""
        return self.state == UP_TO_DATE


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
        path = self.stage_dir(stage) / MANIFEST
        try:
            mode = os.stat(path).st_mode
        except (FileNotFoundError, NotADirectoryError):
            return None, "never run"
        except OSError as e:
            return None, f"{MANIFEST} is unreadable ({e.strerror or e})"
        if not stat.S_ISREG(mode):  # a FIFO would block the read
            return None, f"{MANIFEST} is unreadable (not a regular file)"
        try:
            text = path.read_text(encoding="utf-8")
        except FileNotFoundError:
            return None, "never run"
        except NotADirectoryError:
            return None, "never run"
        except (OSError, UnicodeDecodeError) as e:
            return None, f"{MANIFEST} is unreadable ({e})"
        try:
            data = json.loads(text)
        except ValueError as e:
            return None, f"{MANIFEST} is unreadable ({e})"
        except RecursionError:
            return None, f"{MANIFEST} is unreadable (nested too deeply)"
        if not isinstance(data, dict):
            return None, f"{MANIFEST} is unreadable (not a JSON object)"
        return data, ""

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
        norm = None if params is None else _normalize_params(params)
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
        malformed = _manifest_problem(manifest, stage)
        if malformed:
            return stale(f"{MANIFEST} is malformed ({malformed})")

        if params is not None:
            changes = _param_changes(manifest["params"], params)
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
        """Repair what a killed run of ``stage`` left behind; returns what was done, one line each.

        A run killed between the two renames of the swap leaves no stage folder, its previous
        result in ``.<stage>.old-*`` and possibly the new, complete one (its manifest is written
        before the swap) in ``.<stage>.tmp-*``. Then the swap is finished with the newest complete
        new folder, else undone with the newest old one. Temporary folders whose run is over
        (their owner's pid, in the name, is not alive) are removed; those of a live run are left.
        """
        _check_stage_name(stage)
        try:
            entries = list(os.scandir(self.root))
        except OSError:
            return []
        dead: dict[str, list[Path]] = {"tmp": [], "old": []}
        for entry in entries:
            m = _TEMP_NAME.fullmatch(entry.name)
            if m is None or m.group("stage") != stage:
                continue
            pid = m.group("pid")
            if pid is not None and _alive(int(pid)):
                continue
            dead[m.group("kind")].append(Path(entry.path))
        done: list[str] = []
        target = self.stage_dir(stage)
        if not os.path.lexists(target):
            complete = [p for p in dead["tmp"] if (p / MANIFEST).is_file()]
            for kind, pool in (
                ("finished the interrupted swap", complete),
                ("restored the previous result", dead["old"]),
            ):
                if not pool:
                    continue
                newest = max(pool, key=_mtime)
                try:
                    os.rename(newest, target)
                except OSError:
                    continue  # another process recovered it first
                pool.remove(newest)
                for lst in dead.values():
                    if newest in lst:
                        lst.remove(newest)
                done.append(f"{stage}: {kind} ({newest.name})")
                break
        for p in dead["tmp"] + dead["old"]:
            shutil.rmtree(p, ignore_errors=True)
            if not os.path.lexists(p):
                done.append(f"{stage}: removed stale {p.name}")
        if done:
            _fsync_dir(self.root)
        return done

    def status(self) -> list[StageStatus]:
        """:meth:`check` of every stage in :data:`STAGES`, in pipeline order, against what each recorded.

        A stage kept per variant (``plan/<method>/``, a work folder of its own) lists each variant
        as ``<stage>/<variant>``.
        """
        out: list[StageStatus] = []
        for stage in STAGES:
            self.recover(stage)
            folder = self.root / stage
            variants = []
            if folder.is_dir() and not (folder / MANIFEST).exists():
                sub = WorkFolder(folder)
                for name in {
                    m.group("stage") for p in folder.iterdir() if (m := _TEMP_NAME.fullmatch(p.name))
                }:
                    sub.recover(name)
                variants = sorted(p.name for p in folder.iterdir() if (p / MANIFEST).is_file())
            if variants:
                sub = WorkFolder(folder)
                out.extend(dataclasses.replace(sub.check(v), stage=f"{stage}/{v}") for v in variants)
            else:
                out.append(self.check(stage))
        return out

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
        norm = _normalize_params(params)
        hashes = _hash_inputs(inputs, strict=True)
        self.recover(stage)
        if not force:
            status = self._check(stage, norm, hashes)
            if status.up_to_date and status.manifest is not None:
                summary = status.manifest.get("summary")
                yield StageRun(stage, self.stage_dir(stage), True, dict(summary) if summary else {})
                return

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
            summary = _normalize(run.summary, "stage summary")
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
            _fsync_dir(tmp)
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
        """A new empty folder ``root/.<stage>.tmp-<random>`` with the usual permissions (0777 minus umask)."""
        while True:
            tmp = self.root / f".{stage}.tmp-{os.getpid()}-{secrets.token_hex(6)}"
            try:
                os.mkdir(tmp, 0o777)
                return tmp
            except FileExistsError:
                continue
            except OSError as e:
                raise CacheError(
                    f"can't create a folder in work folder {self.root}: {e.strerror or e}"
                ) from e

    def _swap_in(self, stage: str, tmp: Path) -> None:
        """Replace the stage folder with ``tmp``: move the old one away, ``tmp`` in, delete the old one."""
        target = self.stage_dir(stage)
        old: Path | None = self.root / f".{stage}.old-{os.getpid()}-{secrets.token_hex(6)}"
        try:
            os.rename(target, old)
        except FileNotFoundError:
            old = None
        except OSError as e:
            raise CacheError(f"can't replace stage folder {target}: {e.strerror or e}") from e
        try:
            os.rename(tmp, target)
        except BaseException as e:
            if old is not None:
                with contextlib.suppress(OSError):
                    os.rename(old, target)
            if isinstance(e, OSError):
                raise CacheError(f"can't move the new stage folder into {target}: {e.strerror or e}") from e
            raise
        _fsync_dir(self.root)
        if old is not None:
            if old.is_dir() and not old.is_symlink():
                shutil.rmtree(old, ignore_errors=True)
            else:
                with contextlib.suppress(OSError):
                    old.unlink()


# --------------------------------------------------------------------------------------------- helpers


# A stage's temporary folders: .<stage>.tmp-<pid>-<hex> (new result) and .<stage>.old-<pid>-<hex>
# (the previous one, during the swap); folders of older versions lack the pid.
_TEMP_NAME = re.compile(
    r"\.(?P<stage>[A-Za-z0-9_][A-Za-z0-9_.-]*?)\.(?P<kind>tmp|old)-(?:(?P<pid>\d+)-)?[0-9a-f]+"
)


def _alive(pid: int) -> bool:
    """Whether process ``pid`` exists (ours included); unknown counts as alive, the safe side."""
    if pid == os.getpid():
        return True
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except OSError:
        return True
    return True


def _mtime(path: Path) -> float:
    try:
        return path.stat().st_mtime
    except OSError:
        return 0.0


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


def _hash_outputs(folder: Path) -> dict[str, str]:
    """sha256 of every file the stage body wrote, by relative POSIX name; each is flushed to disk."""
    outputs: dict[str, str] = {}
    for rel, full in _tree_files(folder):
        if rel == MANIFEST:
            raise CacheError(f"a stage may not write its own {MANIFEST} (in {folder})")
        try:
            with open(full, "rb") as f:
                os.fsync(f.fileno())
            outputs[rel] = file_sha256(full)
        except OSError as e:
            raise CacheError(f"can't read artifact {full}: {e.strerror or e}") from e
    return outputs


def _manifest_problem(manifest: Mapping[str, Any], stage: str) -> str:
    """What is structurally wrong with a parsed manifest, or ``""``."""
    if manifest.get("schema") != MANIFEST_SCHEMA:
        return f"schema {manifest.get('schema')!r}, expected {MANIFEST_SCHEMA!r}"
    if manifest.get("stage") != stage:
        return f"it is for stage {manifest.get('stage')!r}"
    if not isinstance(manifest.get("params"), dict):
        return "no params"
    inputs = manifest.get("inputs")
    if not isinstance(inputs, dict) or not all(
        isinstance(e, dict) and isinstance(e.get("path"), str) and isinstance(e.get("sha256"), str)
        for e in inputs.values()
    ):
        return "bad inputs"
    outputs = manifest.get("outputs")
    if not isinstance(outputs, dict) or not all(
        isinstance(rel, str) and isinstance(sha, str) and _safe_relative(rel) for rel, sha in outputs.items()
    ):
        return "bad outputs"
    return ""


def _safe_relative(rel: str) -> bool:
    """True for a relative POSIX path that stays inside its folder."""
    parts = rel.split("/")
    return bool(rel) and not rel.startswith("/") and all(p not in ("", ".", "..") for p in parts)
