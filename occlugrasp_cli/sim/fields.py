"""Fields of a JSON document (a scene, a motion file): read with errors that say where the bad value is.

Every error is one :class:`~occlugrasp_cli.errors.SimError` line that starts with the file and,
while an object is being read, the object: ``scene.json: object 'can': field 'radius' must be a
finite number > 0, got -0.01``. Bad values are shown as JSON, cut short (a bad field may be huge).
"""

from __future__ import annotations

import json
from typing import Any

from .. import checks
from ..errors import SimError

__all__ = ["Where", "entry", "is_finite", "number", "numbers", "pixels", "show"]


class Where:
    """Error context: the file and the object being read (``obj``, None between objects)."""

    def __init__(self, source: str) -> None:
        self.source = source
        self.obj: str | None = None

    def fail(self, msg: str) -> SimError:
        return SimError(f"{self.prefix()}{msg}")

    def prefix(self) -> str:
        where = f"object '{self.obj}': " if self.obj else ""
        return f"{self.source}: {where}" if self.source else where

    def name(self, field_name: str) -> str:
        """How checks name field ``field_name`` here: ``"<file>: object 'x': field 'y'"``."""
        return f"{self.prefix()}field '{field_name}'"


def entry(d: dict[str, Any], key: str, w: Where, what: str = "") -> Any:
    """``d[key]``; SimError if ``d`` is not an object or lacks ``key`` (``what`` names ``d``)."""
    if not isinstance(d, dict):
        raise w.fail(f"{what or 'entry'} must be a JSON object")
    if key not in d:
        raise w.fail(f"missing field '{key}'" + (f" in {what}" if what else ""))
    return d[key]


def show(value: Any, width: int = 60) -> str:
    """``value`` as JSON for a message, cut to ``width`` characters (a bad field may be huge)."""
    try:
        text = json.dumps(value)
    except (ValueError, RecursionError):
        text = repr(value)
    return text if len(text) <= width else text[: width - 1] + "…"


def is_finite(value: Any) -> bool:
    """A JSON number that is a finite float (not a bool; an integer too large for a float is not)."""
    try:
        return checks.is_number(value)
    except OverflowError:  # an integer of more than ~308 digits
        return False


def number(
    value: Any, field_name: str, w: Where, *, gt: float | None = None, ge: float | None = None
) -> float:
    """A finite number, above ``gt`` / at least ``ge`` when given."""
    if not is_finite(value):  # before checks: a huge integer overflows float(), a huge value fills the line
        raise w.fail(f"field '{field_name}' must be a finite number, got {show(value)}")
    return checks.number(value, w.name(field_name), SimError, gt=gt, ge=ge)


def numbers(value: Any, n: int, field_name: str, w: Where, *, gt: float | None = None) -> tuple[float, ...]:
    """``n`` finite numbers, each above ``gt`` when given."""
    if not (isinstance(value, list) and len(value) == n and all(is_finite(v) for v in value)):
        raise w.fail(f"field '{field_name}' must be {n} numbers, got {show(value)}")
    return tuple(checks.number(v, f"{w.name(field_name)} (each)", SimError, gt=gt) for v in value)


def pixels(value: Any, field_name: str, w: Where) -> int:
    """An image size: a whole number of pixels >= 1 (``640`` or ``640.0``, not ``640.5``)."""
    if not is_finite(value) or value < 1 or value != int(value):
        raise w.fail(f"field '{field_name}' must be a whole number of pixels >= 1, got {show(value)}")
    return int(value)
