"""The stopwatch of the stages' ``seconds``."""

from __future__ import annotations

import time

from occlugrasp_cli.timing import Stopwatch


def test_laps_follow_each_other_and_the_total_spans_them() -> None:
    watch = Stopwatch()
    time.sleep(0.01)
    watch.lap("one")
    time.sleep(0.02)
    watch.lap("two")
    seconds = watch.total()
    assert list(seconds) == ["one", "two", "total"]
    assert 0.005 < seconds["one"] < seconds["two"] < seconds["total"]
    assert seconds["total"] >= seconds["one"] + seconds["two"]
    seconds["one"] = -1.0  # a copy: the watch keeps its own
    assert watch.seconds["one"] > 0


def test_digits_round_the_recorded_seconds() -> None:
    watch = Stopwatch(digits=2)
    time.sleep(0.001)
    watch.lap("step")
    assert watch.total("all") == {"step": round(watch.seconds["step"], 2), "all": watch.seconds["all"]}
    assert watch.seconds["step"] == round(watch.seconds["step"], 2)
