"""The workspace box a map covers, checked when made and parsed from the command line's text."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from .. import checks
from ..errors import FusionError

__all__ = ["MAX_BOUNDS_SPAN", "Bounds"]

MAX_BOUNDS_SPAN = 1000.0  # [m] a side; more is a typo (or 1e308), never a workspace


@dataclass(frozen=True)
class Bounds:
    """An axis-aligned box in the world: ``lo`` (3,) and ``hi`` (3,) corners [m]."""

    lo: tuple[float, float, float]
    hi: tuple[float, float, float]

    def __post_init__(self) -> None:
        corners = (self.lo, self.hi)
        if any(np.shape(c) != (3,) for c in corners) or not all(
            checks.is_number(v) for c in corners for v in c
        ):
            raise FusionError("bounds need 6 finite numbers: xmin,ymin,zmin,xmax,ymax,zmax [m]")
        lo, hi = np.asarray(self.lo, float), np.asarray(self.hi, float)
        with np.errstate(over="ignore"):
            span = hi - lo
        if not np.all(span <= MAX_BOUNDS_SPAN):  # inf (an overflow) too
            raise FusionError(
                f"bounds span {np.array2string(span, precision=3)} m; a map is at most {MAX_BOUNDS_SPAN:g} m a side "
                "(give xmin,ymin,zmin,xmax,ymax,zmax [m] around the workspace)"
            )
        bad = [a for a, lo_a, hi_a in zip("xyz", lo, hi, strict=True) if hi_a <= lo_a]
        if bad:
            raise FusionError(
                f"bounds are empty or inverted along {', '.join(bad)}: "
                f"min {tuple(lo.round(3).tolist())} must be below max {tuple(hi.round(3).tolist())}"
            )

    @classmethod
    def parse(cls, text: str) -> Bounds:
        """From ``"xmin,ymin,zmin,xmax,ymax,zmax"`` [m]."""
        try:
            values = [float(v) for v in text.split(",")]
        except ValueError as err:
            raise FusionError(
                f"bounds {text!r} must be 6 numbers: xmin,ymin,zmin,xmax,ymax,zmax [m]"
            ) from err
        if len(values) != 6:
            raise FusionError(f"bounds {text!r} must be 6 numbers: xmin,ymin,zmin,xmax,ymax,zmax [m]")
        return cls(tuple(values[:3]), tuple(values[3:]))  # type: ignore[arg-type]

    @property
    def extent(self) -> NDArray[np.float64]:
        return np.subtract(self.hi, self.lo)

    def to_list(self) -> list[float]:
        return [*map(float, self.lo), *map(float, self.hi)]
