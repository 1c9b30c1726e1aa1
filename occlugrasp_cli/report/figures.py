"""Figures a person can check at a glance, one per stage (matplotlib, no screen needed)."""

from __future__ import annotations

from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np

if TYPE_CHECKING:
    from ..mapping import FuseResult

__all__ = ["fuse_figure"]


def _pyplot():
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    return plt


def fuse_figure(result: FuseResult, path: str | Path, max_points: int = 60_000) -> None:
    """Top view of the fused surface (coloured by height) with the camera path, and a vertical
    slice of the voxel classes (unknown / free / surface) through the middle of the map."""
    plt = _pyplot()
    m = result.map
    pts = m.surface_points()
    rng = np.random.default_rng(0)
    if len(pts) > max_points:
        pts = pts[rng.choice(len(pts), max_points, replace=False)]
    cams = result.T_world_camera[:, :3, 3]
    fig, (ax0, ax1) = plt.subplots(1, 2, figsize=(13, 5.5))
    lo, hi = np.asarray(m.bounds.lo), np.asarray(m.bounds.hi)
    if len(pts):
        sc = ax0.scatter(pts[:, 0], pts[:, 1], c=pts[:, 2], s=0.3, cmap="viridis")
        fig.colorbar(sc, ax=ax0, label="height z [m]")
    ax0.plot(cams[:, 0], cams[:, 1], "r.-", lw=1, ms=3, label="camera")
    ax0.set(
        xlim=(lo[0], hi[0]),
        ylim=(lo[1], hi[1]),
        xlabel="x [m]",
        ylabel="y [m]",
        aspect="equal",
        title=f"surface, top view ({len(m.surface_points())} points)",
    )
    ax0.legend(loc="upper right", fontsize=8)
    # A vertical x-z slice at the y of the cameras' mean position (clamped into the map).
    j = int(np.clip(m.world_to_index(cams.mean(axis=0, keepdims=True))[0, 1], 0, m.shape[1] - 1))
    classes = np.zeros((m.shape[2], m.shape[0]), dtype=np.uint8)
    free, surface = m.free[:, j, :].T, m.surface[:, j, :].T
    classes[free] = 1
    classes[surface] = 2
    from matplotlib.colors import ListedColormap

    ax1.imshow(
        classes,
        origin="lower",
        cmap=ListedColormap(["#9e9e9e", "#ffffff", "#1f1f1f"]),
        vmin=0,
        vmax=2,
        extent=(lo[0], hi[0], lo[2], hi[2]),
        interpolation="nearest",
    )
    ax1.plot(cams[:, 0], cams[:, 2], "r.", ms=3)
    y = m.index_to_world([[0, j, 0]])[0, 1]
    c = result.summary["voxels"]
    ax1.set(
        xlabel="x [m]",
        ylabel="z [m]",
        aspect="equal",
        title=f"voxel classes at y = {y:.2f} m: grey unknown, white free, black surface",
    )
    fig.suptitle(
        f"fuse: {result.summary['frames']['used']} frames, {m.voxel_size * 1000:.1f} mm voxels, "
        f"{c['free']:,} free / {c['surface']:,} surface / {c['unknown']:,} unknown voxels",
        fontsize=11,
    )
    fig.tight_layout()
    fig.savefig(path, dpi=90)
    plt.close(fig)
