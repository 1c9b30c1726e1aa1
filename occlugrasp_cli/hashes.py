"""sha256 of the files and folders a stage reads and writes: what the work folder's manifests record.

A session folder is hashed by what is read of it (``metadata.yaml`` and its MCAP files), any
other folder by every file in it; only regular files are read.
"""

from __future__ import annotations

import hashlib
import os
import stat
from pathlib import Path

__all__ = ["file_sha256", "path_sha256", "tree_files"]

_BLOCK = 1 << 20  # [bytes] read a file 1 MiB at a time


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
    changes it. Raises ``OSError`` if the path doesn't exist or can't be read, and
    :class:`~occlugrasp_cli.limits.LimitError` for a session folder too large to read.
    """
    path = Path(path)
    if not path.is_dir():
        return file_sha256(path)
    session = _session_tree(path)
    if session is not None:
        return session
    digest = hashlib.sha256(b"occlugrasp-tree-1\n")
    for rel, full in tree_files(path):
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
    from .limits import LimitError
    from .session.bag import session_files

    try:
        files, _metadata, _warnings = session_files(path)
    except LimitError:
        raise  # too large to read, so too large to hash as a plain tree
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


def tree_files(root: Path) -> list[tuple[str, Path]]:
    """Every regular file under ``root`` as (relative POSIX path, full path), sorted by relative path."""
    files: list[tuple[str, Path]] = []
    for dirpath, _dirnames, filenames in os.walk(root):
        for name in filenames:
            full = Path(dirpath, name)
            if full.is_file():
                files.append((full.relative_to(root).as_posix(), full))
    files.sort(key=lambda item: item[0])
    return files
