"""The paper's Table I (Kahn et al., ICRA 2015): 10 trials per scene and exploration method on a PR2.

Values as printed; ``(mean, std)`` where the paper gives a spread. Methods are named as ``sim trials``
names them: ``sample:N`` for the cheapest of N sampled trajectories, ``optimize`` for trajectory
optimization.
"""

from __future__ import annotations

from collections.abc import Sequence

__all__ = ["PAPER_METHODS", "PAPER_ROWS", "PAPER_SCENES", "PAPER_TABLE_I", "paper_value"]

PAPER_SCENES: tuple[str, ...] = ("bathroom", "kitchen", "shelf")
PAPER_METHODS: tuple[str, ...] = ("sample:10", "sample:50", "sample:100", "sample:200", "optimize")

# The keys of the paper's rows (labels: :data:`~occlugrasp_cli.report.table.ROWS`), in its order.
PAPER_ROWS: tuple[str, ...] = (
    "objects",
    "grasped",
    "missed",
    "time_per_object_s",
    "time_to_plan_s",
    "plans_per_grasp",
    "distance_m",
    "frontiers_pct",
    "planning_pct",
    "exploring_pct",
    "grasping_pct",
)

_COLUMNS = [(scene, method) for scene in PAPER_SCENES for method in PAPER_METHODS]
# Rows with a spread are (means, stds), column by column.
_SPREAD: dict[str, tuple[list[float], list[float]]] = {
    "time_per_object_s": (
        [130, 133, 122, 141, 112, 159, 146, 139, 132, 115, 165, 129, 140, 131, 122],
        [72, 49, 30, 61, 25, 74, 56, 38, 37, 24, 83, 31, 42, 15, 33],
    ),
    "time_to_plan_s": (
        [0.09, 0.51, 1.05, 2.41, 0.96, 0.13, 0.70, 0.73, 1.80, 0.82, 0.14, 0.68, 0.93, 1.92, 0.86],
        [0.1, 0.4, 0.7, 3.2, 0.4, 0.2, 1.4, 0.8, 1.7, 0.3, 0.1, 0.6, 0.8, 1.2, 0.4],
    ),
    "plans_per_grasp": (
        [4.8, 4.5, 4.0, 4.6, 3.7, 6.2, 5.2, 4.9, 4.4, 4.0, 6.6, 4.8, 5.2, 4.6, 4.6],
        [3.0, 2.2, 1.5, 2.5, 0.8, 3.7, 2.8, 1.9, 1.6, 1.5, 3.7, 1.5, 2.0, 1.0, 1.4],
    ),
}
_PLAIN: dict[str, Sequence[float]] = {
    "objects": [20] * 5 + [30] * 5 + [10] * 5,
    "grasped": [14, 19, 18, 20, 20, 15, 21, 23, 28, 27, 6, 8, 7, 8, 9],
    "missed": [7, 6, 6, 4, 0, 14, 21, 12, 9, 7, 5, 6, 5, 8, 1],
    "distance_m": [3.38, 3.70, 3.48, 3.68, 3.16, 3.77, 3.70, 3.63, 3.40, 3.29, 3.71, 3.25, 3.23, 3.29, 3.15],
    "frontiers_pct": [
        39.3,
        36.3,
        33.5,
        34.8,
        32.7,
        43.8,
        37.8,
        37.0,
        34.2,
        32.6,
        50.9,
        45.0,
        45.4,
        39.2,
        43.7,
    ],
    "planning_pct": [0.3, 1.7, 3.5, 7.9, 3.2, 0.5, 2.5, 2.5, 5.9, 2.8, 0.5, 2.5, 3.5, 6.8, 3.3],
    "exploring_pct": [
        33.1,
        33.0,
        29.9,
        30.7,
        30.5,
        33.8,
        31.6,
        33.0,
        31.0,
        30.5,
        36.1,
        32.7,
        35.3,
        32.9,
        35.9,
    ],
    "grasping_pct": [
        27.3,
        29.0,
        33.0,
        26.6,
        33.6,
        21.9,
        28.1,
        27.5,
        28.8,
        34.1,
        12.5,
        19.8,
        15.9,
        21.1,
        17.2,
    ],
}


def _value(row: str, i: int) -> float | tuple[float, float]:
    if row in _SPREAD:
        means, stds = _SPREAD[row]
        return (float(means[i]), float(stds[i]))
    return float(_PLAIN[row][i])


PAPER_TABLE_I: dict[tuple[str, str], dict[str, float | tuple[float, float]]] = {
    column: {row: _value(row, i) for row in PAPER_ROWS} for i, column in enumerate(_COLUMNS)
}
"""``{(scene, method): {row key: value or (mean, std)}}``."""


def paper_value(scene: str, method: str, row: str) -> float | tuple[float, float] | None:
    """The paper's value of a row for a scene and method, or None where the paper has no such column."""
    return PAPER_TABLE_I.get((scene, method), {}).get(row)
