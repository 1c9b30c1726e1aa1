"""Swapping a stage folder into place, and repairing what a killed swap left behind.

A fresh run writes into ``.<stage>.tmp-<pid>-<hex>`` beside the stage folder; the swap moves the
old folder to ``.<stage>.old-<pid>-<hex>``, the new one in, and deletes the old one. A run killed
between the two renames is finished or undone by :func:`recover`.
"""

from __future__ import annotations

import contextlib
import os
import re
import secrets
import shutil
from pathlib import Path

from .atomic import fsync_dir
from .errors import CacheError
from .manifest import MANIFEST

__all__ = ["TEMP_NAME", "make_temp_dir", "recover", "swap_in"]

# A stage's temporary folders: .<stage>.tmp-<pid>-<hex> (new result) and .<stage>.old-<pid>-<hex>
# (the previous one, during the swap); folders of older versions lack the pid.
TEMP_NAME = re.compile(
    r"\.(?P<stage>[A-Za-z0-9_][A-Za-z0-9_.-]*?)\.(?P<kind>tmp|old)-(?:(?P<pid>\d+)-)?[0-9a-f]+"
)


def make_temp_dir(root: Path, stage: str) -> Path:
    """A new empty folder ``root/.<stage>.tmp-<random>`` with the usual permissions (0777 minus umask)."""
    while True:
        tmp = root / f".{stage}.tmp-{os.getpid()}-{secrets.token_hex(6)}"
        try:
            os.mkdir(tmp, 0o777)
            return tmp
        except FileExistsError:
            continue
        except OSError as e:
            raise CacheError(f"can't create a folder in work folder {root}: {e.strerror or e}") from e


def swap_in(root: Path, stage: str, tmp: Path) -> None:
    """Replace the stage folder ``root/stage`` with ``tmp``: move the old one away, ``tmp`` in, delete the old one."""
    target = root / stage
    moved = root / f".{stage}.old-{os.getpid()}-{secrets.token_hex(6)}"
    old: Path | None = moved
    try:
        os.rename(target, moved)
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
    fsync_dir(root)
    if old is not None:
        if old.is_dir() and not old.is_symlink():
            shutil.rmtree(old, ignore_errors=True)
        else:
            with contextlib.suppress(OSError):
                old.unlink()


def _dead_temp_folders(root: Path, stage: str) -> dict[str, list[Path]]:
    """``stage``'s temporary folders in ``root`` whose run is over, by kind (``tmp``, ``old``)."""
    dead: dict[str, list[Path]] = {"tmp": [], "old": []}
    try:
        entries = list(os.scandir(root))
    except OSError:
        return dead
    for entry in entries:
        m = TEMP_NAME.fullmatch(entry.name)
        if m is None or m.group("stage") != stage:
            continue
        pid = m.group("pid")
        if pid is not None and _alive(int(pid)):
            continue
        dead[m.group("kind")].append(Path(entry.path))
    return dead


def recover(root: Path, stage: str) -> list[str]:
    """Repair what a killed run of ``stage`` left in ``root``; returns what was done, one line each.

    A run killed between the two renames of the swap leaves no stage folder, its previous
    result in ``.<stage>.old-*`` and possibly the new, complete one (its manifest is written
    before the swap) in ``.<stage>.tmp-*``. Then the swap is finished with the newest complete
    new folder, else undone with the newest old one. Temporary folders whose run is over
    (their owner's pid, in the name, is not alive) are removed; those of a live run are left.
    """
    dead = _dead_temp_folders(root, stage)
    done: list[str] = []
    target = root / stage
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
        fsync_dir(root)
    return done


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
