"""Shared helpers of the benchmark scripts: number formatting, medians, plain-text tables."""

from __future__ import annotations

import math
import os
import statistics
import sys
from collections.abc import Sequence
from typing import Any

import numpy as np

__all__ = ["fmt", "med", "mem_available", "pct", "table"]


def fmt(x: Any, digits: int = 2) -> str:
    if x is None:
        return "-"
    if isinstance(x, str):
        return x
    if isinstance(x, (bool, np.bool_)):
        return "yes" if x else "no"
    if isinstance(x, (int, np.integer)):
        return f"{int(x):,}"
    x = float(x)
    if not math.isfinite(x):
        return "-"
    return f"{x:.{digits}f}"


def med(values: Sequence[float]) -> float:
    return float(statistics.median(values)) if len(values) else math.nan


def table(title: str, headers: Sequence[str], rows: Sequence[Sequence[Any]], note: str = "") -> None:
    """Print a plain-text table."""
    cells = [[str(h) for h in headers]] + [[c if isinstance(c, str) else fmt(c) for c in r] for r in rows]
    widths = [max(len(r[i]) for r in cells) for i in range(len(headers))]
    print(f"\n{title}  [load {os.getloadavg()[0]:.2f}]")
    print(
        "  "
        + "  ".join(
            h.ljust(w) if i == 0 else h.rjust(w)
            for i, (h, w) in enumerate(zip(cells[0], widths, strict=True))
        )
    )
    print("  " + "  ".join("-" * w for w in widths))
    for r in cells[1:]:
        print(
            "  "
            + "  ".join(
                c.ljust(w) if i == 0 else c.rjust(w) for i, (c, w) in enumerate(zip(r, widths, strict=True))
            )
        )
    if note:
        for line in note.strip().splitlines():
            print(f"  {line}")
    sys.stdout.flush()


def mem_available() -> int:
    """``MemAvailable`` of the machine [B] (0 if unknown)."""
    try:
        with open("/proc/meminfo") as f:
            for line in f:
                if line.startswith("MemAvailable:"):
                    return int(line.split()[1]) * 1024
    except OSError:
        pass
    return 0


def pct(values: Sequence[float], q: float) -> float:
    return float(np.percentile(values, q)) if len(values) else math.nan
