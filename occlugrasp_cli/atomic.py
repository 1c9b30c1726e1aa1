"""Atomic writes: a reader sees the old file or the new one, never half of one.

The data goes to a hidden temporary file in the same folder, is flushed to disk and renamed over
the target; any failure is one :class:`~occlugrasp_cli.errors.CacheError` line naming the path.
"""

from __future__ import annotations

import contextlib
import json
import os
import secrets
from pathlib import Path
from typing import Any

from .errors import CacheError

__all__ = ["fsync_dir", "write_atomic", "write_json_atomic"]


def fsync_dir(path: Path) -> None:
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
    fsync_dir(path.parent)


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
