"""What every figure shares: a screenless pyplot, saving (to a file or PNG bytes), a fixed
subsample of a cloud, a covariance's ellipse."""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np

__all__ = ["ellipse", "png", "pyplot", "save", "subsample"]


def pyplot() -> Any:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    return plt


def save(fig: Any, path: str | Path) -> None:
    fig.tight_layout()
    fig.savefig(path, dpi=90)
    fig.clf()
    pyplot().close(fig)


def subsample(points: np.ndarray, max_points: int) -> np.ndarray:
    """At most ``max_points`` of the points, the same ones every time."""
    if len(points) <= max_points:
        return points
    return points[np.random.default_rng(0).choice(len(points), max_points, replace=False)]


def ellipse(ax: Any, mean2: np.ndarray, cov2: np.ndarray, k: float = 2.0, **kw: Any) -> None:
    vals, vecs = np.linalg.eigh(cov2)
    t = np.linspace(0, 2 * np.pi, 64)
    circle = np.stack([np.cos(t), np.sin(t)], 1) * (k * np.sqrt(np.maximum(vals, 0)))
    pts = mean2 + circle @ vecs.T
    ax.plot(pts[:, 0], pts[:, 1], **kw)


def png(fig: Any, dpi: int) -> bytes:
    import io

    buf = io.BytesIO()
    fig.savefig(buf, format="png", dpi=dpi)
    fig.clf()
    pyplot().close(fig)
    return buf.getvalue()
