"""A stopwatch that records how long each step of a stage took, for the results' ``seconds``::

watch = Stopwatch()
...                        # step one
watch.lap("sample")        # seconds since the start
...                        # step two
watch.lap("quadric")       # seconds since the last lap
return Result(..., seconds=watch.total())
"""

from __future__ import annotations

import time

__all__ = ["Stopwatch"]


class Stopwatch:
    """Wall-clock seconds per named step (:attr:`seconds`), started when made.

    Args:
        digits: round the recorded seconds to this many decimals (None: keep them as measured).
    """

    def __init__(self, digits: int | None = None) -> None:
        self.seconds: dict[str, float] = {}
        self._digits = digits
        self._start = self._last = time.perf_counter()

    def _record(self, name: str, since: float) -> float:
        now = time.perf_counter()
        elapsed = now - since
        self.seconds[name] = elapsed if self._digits is None else round(elapsed, self._digits)
        return now

    def restart(self) -> None:
        """Start the next lap now (time since the last lap is left out)."""
        self._last = time.perf_counter()

    def lap(self, name: str) -> None:
        """Record the seconds since the last lap (or the start) as ``name``."""
        self._last = self._record(name, self._last)

    def total(self, name: str = "total") -> dict[str, float]:
        """Record the seconds since the start as ``name``; the recorded seconds, a copy."""
        self._record(name, self._start)
        return dict(self.seconds)
