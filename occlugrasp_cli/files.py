"""Reading user-named files safely: regular files only, bounded size, JSON without deep recursion.

A FIFO, a device (``/dev/zero``) or a socket would block or never end when read, so anything that
is not a regular file (or, where a folder is allowed, a folder) is refused by its ``stat`` before
it is opened; so are the kernel's pseudo-files (``/proc/kmsg`` is "regular" and blocks). JSON
nested deeper than Python's recursion limit would raise ``RecursionError``; it is refused as
malformed instead.
"""

from __future__ import annotations

import json
import os
import stat
from pathlib import Path
from typing import Any

from .errors import OcclugraspError

__all__ = [
    "MAX_JSON_BYTES",
    "check_output_folder",
    "file_kind",
    "parse_json",
    "pseudo_filesystem",
    "read_json",
    "require_regular",
]

MAX_JSON_BYTES = 64 << 20  # a scene, motion, manifest or robot file is kilobytes; refuse a runaway one
# Kernel filesystems. /dev's own (devtmpfs) holds devices; /dev/shm, a tmpfs of its own, holds real files.
_PSEUDO_ROOTS = ("/proc", "/sys", "/dev")


def file_kind(mode: int) -> str:
    """A file type in words, for messages: "a FIFO", "a character device", ..."""
    for test, name in (
        (stat.S_ISFIFO, "a FIFO (named pipe)"),
        (stat.S_ISCHR, "a character device"),
        (stat.S_ISBLK, "a block device"),
        (stat.S_ISSOCK, "a socket"),
        (stat.S_ISDIR, "a folder"),
    ):
        if test(mode):
            return name
    return "not a regular file"


def require_regular(
    path: str | Path, what: str, error: type[OcclugraspError] = OcclugraspError, *, folder_ok: bool = False
) -> os.stat_result:
    """``stat`` of ``path`` if it is a regular file (or a folder, with ``folder_ok``), else ``error``.

    Follows symlinks: a link to a regular file is fine, a link to ``/dev/zero`` is not.
    """
    try:
        st = os.stat(path)
    except FileNotFoundError as err:
        raise error(f"{what} {path} does not exist") from err
    except OSError as err:
        raise error(f"{what} {path} can't be read: {err.strerror or err}") from err
    wanted = "a regular file or a folder" if folder_ok else "a regular file"
    if not (stat.S_ISREG(st.st_mode) or (folder_ok and stat.S_ISDIR(st.st_mode))):
        raise error(f"{what} {path} is {file_kind(st.st_mode)}; give {wanted}")
    root = pseudo_filesystem(path, st)
    if root is not None:
        raise error(
            f"{what} {path} is on the kernel's {root} filesystem, whose files are made as they are read "
            f"(a read may block or never end); give {wanted} on a disk"
        )
    return st


def pseudo_filesystem(path: str | Path, st: os.stat_result) -> str | None:
    """The kernel pseudo-filesystem (``/proc``, ``/sys``, ``/dev``) that ``path`` (of ``stat`` ``st``) is on, or None.

    Their "regular" files claim a size of 0 or 4096 whatever they hold, and some block when read
    (``/proc/kmsg``). On the same device as one of the roots (a bind mount elsewhere too), or
    under ``/proc`` or ``/sys`` (every filesystem mounted there is one of the kernel's).
    A symlink is followed: ``/proc/self/fd/3`` naming a file on a disk is that file.
    """
    real = os.path.realpath(path)
    for root in _PSEUDO_ROOTS:
        try:
            # Only a root mounted on its own: a plain /dev folder (a chroot) shares the disk's device.
            device = os.stat(root).st_dev
            same_device = device == st.st_dev and device != os.stat("/").st_dev
        except OSError:
            same_device = False
        under = root != "/dev" and (real == root or real.startswith(root + "/"))
        if same_device or under:
            return root
    return None


def read_json(path: str | Path, what: str, error: type[OcclugraspError] = OcclugraspError) -> Any:
    """The JSON document in the regular file ``path``; every way it can be bad is ``error``, one line."""
    st = require_regular(path, what, error)
    if st.st_size > MAX_JSON_BYTES:
        raise error(
            f"{what} {path} is {st.st_size / 2**20:.0f} MiB; a JSON file here is at most {MAX_JSON_BYTES >> 20} MiB"
        )
    try:
        text = Path(path).read_text(encoding="utf-8")
    except UnicodeDecodeError as err:
        raise error(f"{what} {path} is not UTF-8 text (byte {err.start})") from err
    except OSError as err:
        raise error(f"{what} {path} can't be read: {err.strerror or err}") from err
    return parse_json(text, f"{what} {path}", error)


def parse_json(text: str, where: str, error: type[OcclugraspError] = OcclugraspError) -> Any:
    """``json.loads`` with nesting bounded and every failure as ``error`` naming ``where``."""
    try:
        return json.loads(text)
    except json.JSONDecodeError as err:
        raise error(f"{where} is not valid JSON: {err.msg} at line {err.lineno}, column {err.colno}") from err
    except RecursionError as err:  # the C scanner stops at the interpreter's recursion limit
        raise error(f"{where} is not valid JSON here: nested too deeply") from err
    except ValueError as err:  # e.g. an integer of more than 4300 digits
        raise error(f"{where} is not valid JSON: {' '.join(str(err).split())}") from err


def check_output_folder(path: str | Path, what: str, error: type[OcclugraspError] = OcclugraspError) -> None:
    """Refuse an output folder that can't be made: under a file, or where nothing may be written.

    Checked on the nearest existing ancestor, before any work, so that a long run does not end
    in an internal error when it first writes.
    """
    p = Path(os.path.abspath(path))
    if p.exists() and not p.is_dir():
        raise error(f"{what} {path} exists and is not a folder")
    up = p
    while not up.exists() and up != up.parent:
        up = up.parent
    if not up.is_dir():
        raise error(f"{what} {path} can't be made: {up} is a file, not a folder")
    # A probe, not os.access: root "may" write in /proc, a read-only mount, a full quota.
    import tempfile

    try:
        os.rmdir(tempfile.mkdtemp(prefix=".occlugrasp-probe-", dir=up))
    except OSError as err:
        raise error(f"{what} {path} can't be made in {up}: {err.strerror or err}") from err
