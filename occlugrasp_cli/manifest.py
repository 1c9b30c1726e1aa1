"""A stage's ``manifest.json``: its values (plain JSON), how recorded and current parameters differ, and its status.

The work folder (:mod:`occlugrasp_cli.cache`) writes a manifest when a stage finishes and checks it
before a stage reruns; this module holds what that reads and compares.
"""

from __future__ import annotations

import json
import math
import numbers
import os
import stat
from collections.abc import Callable, Mapping
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from .errors import CacheError

__all__ = [
    "MANIFEST",
    "MANIFEST_SCHEMA",
    "MISSING",
    "STALE",
    "UP_TO_DATE",
    "StageStatus",
    "manifest_problem",
    "normalize",
    "normalize_params",
    "param_changes",
    "read_manifest",
]

MANIFEST = "manifest.json"
"""File name of a stage's manifest inside its stage folder."""

MANIFEST_SCHEMA = "occlugrasp/manifest/1"
"""Value of the manifest's ``"schema"`` field."""

UP_TO_DATE = "up to date"
STALE = "stale"
MISSING = "missing"

_MAX_VALUE_TEXT = 60  # [characters] of a value shown in a reason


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


def read_manifest(path: Path) -> tuple[dict[str, Any] | None, str]:
    """(the manifest at ``path``, "") or (None, why there is none)."""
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


def normalize(value: Any, where: str) -> Any:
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
        return _normalize_items(
            value, lambda key: f"{where} has key {key!r}; keys must be strings", lambda key: f"{where}.{key}"
        )
    if isinstance(value, (list, tuple)):
        return [normalize(item, f"{where}[{i}]") for i, item in enumerate(value)]
    raise CacheError(
        f"{where} is a {type(value).__name__}, which can't be recorded in a manifest; "
        "use numbers, strings, booleans, None, lists or dicts"
    )


def normalize_params(params: Mapping[str, Any]) -> dict[str, Any]:
    """Parameters as plain JSON data; :class:`CacheError` names the first one that isn't."""
    if not isinstance(params, Mapping):
        raise CacheError(f"stage parameters must be a dict, not {type(params).__name__}")
    return _normalize_items(
        params, lambda key: f"parameter name {key!r} must be a string", lambda key: f"parameter {key}"
    )


def _normalize_items(
    value: Mapping[Any, Any], bad_key: Callable[[Any], str], where: Callable[[str], str]
) -> dict[str, Any]:
    """A mapping's items normalized; ``bad_key`` says what is wrong with a key that is no string."""
    out: dict[str, Any] = {}
    for key, item in value.items():
        if not isinstance(key, str):
            raise CacheError(bad_key(key))
        out[key] = normalize(item, where(key))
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


def param_changes(old: Mapping[str, Any], new: Mapping[str, Any], prefix: str = "") -> list[str]:
    """Human-readable differences between recorded and current parameters (nested dicts by dotted name)."""
    changes: list[str] = []
    for key in new:
        name = prefix + key
        if key not in old:
            changes.append(f"parameter {name} added (= {_show(new[key])})")
        elif isinstance(old[key], dict) and isinstance(new[key], dict):
            changes.extend(param_changes(old[key], new[key], name + "."))
        elif not _json_equal(old[key], new[key]):
            changes.append(f"parameter {name} changed ({_show(old[key])} → {_show(new[key])})")
    for key in old:
        if key not in new:
            changes.append(f"parameter {prefix + key} removed (was {_show(old[key])})")
    return changes


def manifest_problem(manifest: Mapping[str, Any], stage: str) -> str:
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
