"""Checks of single values, for options classes and file parsers: one guard line each, one error style.

Each check returns the value (as its Python type) or raises ``error`` with one line
``"<name> must be <what is valid>, got <value>"``. ``name`` says where the value came from, e.g.
``"IK option damping"``; bools are never numbers, NaN never passes, infinity only where allowed::

    def __post_init__(self) -> None:
        checks.number(self.damping, "IK option damping", RobotError, gt=0)
        checks.integer(self.restarts, "IK option restarts", RobotError, ge=0)
        checks.choice(self.hessian, "SQP option hessian", HESSIANS, PlanningError)
"""

from __future__ import annotations

import math
import numbers
from collections.abc import Iterable

from occlugrasp_cli.errors import OcclugraspError

__all__ = ["choice", "flag", "integer", "is_integer", "is_number", "name", "number"]


def is_number(value: object, finite: bool = True) -> bool:
    """Whether ``value`` is a real number, not a bool and not NaN (and finite unless ``finite=False``)."""
    if isinstance(value, bool) or not isinstance(value, numbers.Real):
        return False
    try:
        v = float(value)
    except OverflowError:  # an integer beyond the float range: a number, but not a finite float
        return not finite
    return math.isfinite(v) if finite else not math.isnan(v)


def is_integer(value: object) -> bool:
    """Whether ``value`` is an integer (Python or numpy), not a bool."""
    return isinstance(value, numbers.Integral) and not isinstance(value, bool)


def _show(bound: float) -> str:
    """A bound as written: integers exactly (2**53 - 1 is not 9.0072e+15), other numbers short."""
    return str(bound) if isinstance(bound, int) else f"{bound:g}"


def _bounds(gt: float | None, ge: float | None, le: float | None, lt: float | None) -> str:
    low = f"> {_show(gt)}" if gt is not None else f">= {_show(ge)}" if ge is not None else ""
    high = f"< {_show(lt)}" if lt is not None else f"<= {_show(le)}" if le is not None else ""
    if low and high:
        lo, hi = (gt if gt is not None else ge), (lt if lt is not None else le)
        left = "(" if gt is not None else "["
        right = ")" if lt is not None else "]"
        return f"in {left}{_show(lo)}, {_show(hi)}{right}"  # type: ignore[arg-type]
    return low or high


def _within(v: float, gt: float | None, ge: float | None, le: float | None, lt: float | None) -> bool:
    return (
        (gt is None or v > gt)
        and (ge is None or v >= ge)
        and (le is None or v <= le)
        and (lt is None or v < lt)
    )


def _as_float(value: object) -> float:
    try:
        return float(value)  # type: ignore[arg-type]
    except OverflowError:  # a huge integer: as large as a float gets
        return math.inf if value > 0 else -math.inf  # type: ignore[operator]


def _short(value: object) -> str:
    """``repr(value)``, or its length when it would fill the line (a 10,000-digit integer)."""
    text = repr(value)
    return text if len(text) <= 40 else f"{text[:20]}… ({len(text)} characters)"


def number(
    value: object,
    name: str,
    error: type[OcclugraspError],
    *,
    gt: float | None = None,
    ge: float | None = None,
    le: float | None = None,
    lt: float | None = None,
    unit: str = "",
    finite: bool = True,
) -> float:
    """``value`` as a float if it is a number within the bounds, else ``error``.

    Args:
        gt, ge, le, lt: bounds (>, >=, <=, <); None = no bound on that side.
        unit: shown in brackets after the valid range, e.g. ``"m"``.
        finite: refuse ±infinity (the default); with False, infinity passes where the bounds allow.
    """
    bounds = _bounds(gt, ge, le, lt)
    what = "a finite number" if finite else "a number (inf allowed)"
    if bounds:
        what = f"{what} {bounds}"
    if unit:
        what = f"{what} [{unit}]"
    if not is_number(value, finite):
        raise error(f"{name} must be {what}, got {_short(value)}")
    v = _as_float(value)
    if not _within(v, gt, ge, le, lt):
        raise error(f"{name} must be {what}, got {_short(value)}")
    return v


def integer(
    value: object,
    name: str,
    error: type[OcclugraspError],
    *,
    ge: int | None = None,
    le: int | None = None,
) -> int:
    """``value`` as an int if it is an integer (not a bool) within ``[ge, le]``, else ``error``."""
    if not is_integer(value) or not _within(int(value), None, ge, le, None):  # type: ignore[call-overload]
        what = "an integer"
        bounds = _bounds(None, ge, le, None)
        raise error(f"{name} must be {what}{' ' + bounds if bounds else ''}, got {_short(value)}")
    return int(value)  # type: ignore[call-overload]


def flag(value: object, name: str, error: type[OcclugraspError]) -> bool:
    """``value`` if it is a bool (true or false), else ``error``."""
    if not isinstance(value, bool):
        raise error(f"{name} must be true or false, got {_short(value)}")
    return value


def choice(value: object, name: str, choices: Iterable[str], error: type[OcclugraspError]) -> str:
    """``value`` if it is one of ``choices``, else ``error`` listing them."""
    valid = tuple(choices)
    if not isinstance(value, str) or value not in valid:
        raise error(f"{name} must be one of {', '.join(valid)}, got {_short(value)}")
    return value


def name(value: object, what: str, error: type[OcclugraspError]) -> str:
    """``value`` if it is a non-empty string without surrounding blanks, else ``error``."""
    if not isinstance(value, str) or not value or value.strip() != value:
        raise error(f"{what} must be a non-empty name, got {_short(value)}")
    return value
