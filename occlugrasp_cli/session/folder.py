"""The files a rosbag2 recording is made of, found and checked before any of them is read.

A recording is a folder with ``metadata.yaml`` and the ``*.mcap`` files it lists (or, without
it, the folder's ``*.mcap``), or a bare ``.mcap`` file.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import yaml

from .. import checks
from ..errors import SessionError

__all__ = ["MAX_METADATA_BYTES", "expected_counts", "session_files"]

MAX_METADATA_BYTES = 16 << 20  # metadata.yaml is kilobytes


def expected_counts(metadata: dict[str, Any] | None) -> dict[str, int]:
    out: dict[str, int] = {}
    for entry in (metadata or {}).get("files", []) or []:
        if (
            isinstance(entry, dict)
            and isinstance(entry.get("path"), str)
            and _is_count(entry.get("message_count"))
        ):
            out[Path(entry["path"]).name] = int(entry["message_count"])
    if not out and metadata:
        files = metadata.get("relative_file_paths") or []
        if len(files) == 1 and _is_count(metadata.get("message_count")):
            out[Path(files[0]).name] = int(metadata["message_count"])
    return out


def _is_count(value: Any) -> bool:
    return checks.is_integer(value) and value >= 0


def _check_metadata(info: dict[str, Any], meta_path: Path) -> tuple[dict[str, Any], list[str]]:
    """The fields of ``rosbag2_bagfile_information`` occlugrasp uses, checked for type, and the
    names of those dropped.

    A field of the wrong type is an error naming it when occlugrasp needs it (the file list,
    the storage) and dropped when it is only reported (times, counts, QoS), so that a hand-edited
    file can't turn into an internal error later.
    """
    storage = info.get("storage_identifier", "mcap")
    if not isinstance(storage, str):
        raise SessionError(
            f"{meta_path}: storage_identifier must be a string such as 'mcap', got {storage!r}"
        )
    files = info.get("relative_file_paths")
    if files is not None and (
        not isinstance(files, list) or not all(isinstance(p, str) and p for p in files)
    ):
        raise SessionError(
            f"{meta_path}: relative_file_paths must be a list of file names (e.g. [session_0.mcap]), "
            f"got {str(files)[:60]!r}"
        )
    out = dict(info)
    dropped: list[str] = []
    for key, sub in (("starting_time", "nanoseconds_since_epoch"), ("duration", "nanoseconds")):
        v = info.get(key)
        if not (isinstance(v, dict) and _is_count(v.get(sub))):
            out.pop(key, None)
            dropped += [key] if key in info else []
    for key in ("message_count", "version"):
        if key in info and not _is_count(info[key]):
            out.pop(key)
            dropped.append(key)
    for key, needs, kind in (("files", "path", str), ("topics_with_message_count", "topic_metadata", dict)):
        v = info.get(key)
        kept = [e for e in v if isinstance(e, dict)] if isinstance(v, list) else []
        out[key] = [e for e in kept if isinstance(e.get(needs), kind)]
        if key in info and out[key] != v:
            dropped.append(f"entries of {key}" if isinstance(v, list) else key)
    return out, dropped


def session_files(path: str | Path) -> tuple[list[Path], dict[str, Any] | None, list[str]]:
    """What a recording is made of: (its MCAP files, its checked metadata or None, warnings).

    The files are what is read, and what the work folder's cache hashes: a ``metadata.yaml``
    may name files outside the folder, and a work folder inside the session folder is not part
    of the session. Anything that is not a regular file or folder (a FIFO, ``/dev/zero``, a
    kernel pseudo-file) is refused before it is read, and so are files larger together than
    :data:`~occlugrasp_cli.limits.SESSION_GIB` (a file padded to 20 GiB would take minutes to hash).
    """
    from ..files import require_regular
    from ..limits import SESSION_GIB

    path = Path(path)
    if not path.exists():
        raise SessionError(f"{path} does not exist; give a rosbag2 folder or a .mcap file")
    st = require_regular(path, "session", SessionError, folder_ok=True)
    metadata: dict[str, Any] | None = None
    warnings: list[str] = []
    if not path.is_dir():
        files, sizes = [path], [st.st_size]
    else:
        meta_path = path / "metadata.yaml"
        if meta_path.exists() or meta_path.is_symlink():
            metadata = _read_metadata(meta_path, path, warnings)
            files = _listed_files(path, metadata, warnings)
        else:
            files = sorted(p for p in path.glob("*.mcap") if p.is_file())
        if not files:
            raise SessionError(f"{path} holds no .mcap file; give a rosbag2 folder in MCAP storage")
        sizes = [require_regular(p, "session file", SessionError).st_size for p in files]
    SESSION_GIB.check(sum(sizes) / 2**30, f"session {path}", hint="give a shorter recording")
    return files, metadata, warnings


def _read_metadata(meta_path: Path, path: Path, warnings: list[str]) -> dict[str, Any]:
    """The checked ``rosbag2_bagfile_information`` of a session folder's ``metadata.yaml``; what
    was dropped as malformed is added to ``warnings``."""
    from ..files import require_regular

    st = require_regular(meta_path, "session file", SessionError)
    if st.st_size > MAX_METADATA_BYTES:
        raise SessionError(f"{meta_path} is {st.st_size >> 20} MiB; a rosbag2 metadata.yaml is kilobytes")
    try:
        doc = yaml.safe_load(meta_path.read_text(encoding="utf-8"))
    except yaml.YAMLError as err:
        raise SessionError(f"{meta_path} is not valid YAML: {str(err).splitlines()[0]}") from err
    except (UnicodeDecodeError, RecursionError, ValueError) as err:
        raise SessionError(f"{meta_path} is not valid YAML ({type(err).__name__})") from err
    info = doc.get("rosbag2_bagfile_information") if isinstance(doc, dict) else None
    if not isinstance(info, dict):
        raise SessionError(f"{meta_path} lacks rosbag2_bagfile_information")
    metadata, dropped = _check_metadata(info, meta_path)
    if dropped:
        warnings.append(
            f"metadata.yaml: malformed {', '.join(dropped)} ignored (the recording itself is read, not these)"
        )
    storage = metadata.get("storage_identifier", "mcap")
    if storage != "mcap":
        raise SessionError(
            f"{path} uses storage '{storage}'; occlugrasp reads MCAP storage "
            "(record with 'ros2 bag record -s mcap' or convert with 'ros2 bag convert')"
        )
    return metadata


def _listed_files(path: Path, metadata: dict[str, Any], warnings: list[str]) -> list[Path]:
    """The files ``metadata.yaml`` lists, each once; what is listed twice is added to ``warnings``."""
    listed: list[str] = metadata.get("relative_file_paths") or []
    unique = list(dict.fromkeys(listed))
    if len(unique) < len(listed):
        twice = sorted({p for p in listed if listed.count(p) > 1})
        warnings.append(f"metadata.yaml lists {', '.join(twice)} more than once; each file is read once")
    files = [path / p for p in unique]
    missing = [p.name for p in files if not p.exists()]
    if missing:
        raise SessionError(f"{path}: files listed in metadata.yaml are missing: {', '.join(missing)}")
    # The same file by two names (./x.mcap and x.mcap) is still one file.
    by_real: dict[Path, Path] = {}
    for p in files:
        by_real.setdefault(p.resolve(), p)
    if len(by_real) < len(files):
        warnings.append("metadata.yaml names one file by two paths; it is read once")
        files = list(by_real.values())
    return files
