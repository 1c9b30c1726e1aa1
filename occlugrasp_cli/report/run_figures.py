"""Figures of a run: the run at a glance (``run.png``) and a thumbnail of each iteration."""

from __future__ import annotations

from pathlib import Path

import numpy as np

from .drawing import ellipse, png, pyplot, save, subsample

__all__ = ["iteration_thumbnail", "run_figure"]


def run_figure(doc: dict, surface: np.ndarray, cameras: np.ndarray, path: str | Path) -> None:
    """A run at a glance: the camera path over the final map's surface (top view) with each grasp
    attempt marked by its outcome, and where the time went (robot motion and computing)."""
    plt = pyplot()
    fig, (ax0, ax1) = plt.subplots(1, 2, figsize=(13, 5.5), gridspec_kw={"width_ratios": [1.4, 1]})
    pts = subsample(np.asarray(surface).reshape(-1, 3), 40_000)
    if len(pts):
        sc = ax0.scatter(pts[:, 0], pts[:, 1], c=pts[:, 2], s=0.3, cmap="viridis")
        fig.colorbar(sc, ax=ax0, label="height z [m]")
    cams = np.asarray(cameras).reshape(-1, 3)
    if len(cams):
        ax0.plot(cams[:, 0], cams[:, 1], "r-", lw=1, label="camera path")
        ax0.plot(cams[:1, 0], cams[:1, 1], "ro", ms=6, label="start")
    colours = {"grasped": "tab:green", "missed": "tab:orange", "collision": "tab:red"}
    for k, a in enumerate(doc.get("attempts", [])):
        c = np.asarray(a["handle"]["centre"])
        ax0.plot(c[0], c[1], "X", ms=11, color=colours.get(a["outcome"], "k"), mec="k")
        ax0.annotate(f"{k}: {a['outcome']}", c[:2], textcoords="offset points", xytext=(6, 6), fontsize=8)
    outcome = doc["outcome"]
    ax0.set(
        xlabel="x [m]",
        ylabel="y [m]",
        aspect="equal",
        title=f"{doc['robot']} {doc['method']}: {outcome['outcome']}, grasped {doc['grasped']}, "
        f"missed {doc['missed']}",
    )
    ax0.legend(loc="upper right", fontsize=8)
    t = doc["time_s"]
    parts = ["frontiers", "planning", "exploring", "grasping", "fusing", "detecting", "checking"]
    values = [t.get(p) or 0.0 for p in parts]
    labels = [*parts[:-1], "safety map"]
    colors = ["tab:blue", "tab:purple", "tab:green", "tab:red", "tab:gray", "tab:olive", "tab:cyan"]
    ax1.barh(labels, values, color=colors)
    for i, v in enumerate(values):
        share = 100 * v / t["total"] if t["total"] else 0.0
        ax1.text(v, i, f" {v:.1f} s ({share:.0f} %)", va="center", fontsize=8)
    ax1.invert_yaxis()
    ax1.set(
        xlabel="seconds",
        title=f"time: {t['total']:.0f} s in all, {t['robot']:.0f} s robot, {t['computing']:.1f} s computing",
    )
    save(fig, path)


def iteration_thumbnail(
    regions: dict | None,
    plan: dict | None,
    handles: dict | None,
    grasp: dict | None,
    bounds: tuple[float, float, float, float] | None,
    size_px: int = 180,
) -> bytes:
    """A small top view (x, y) of one run iteration, as PNG bytes: the occluders' boxes (orange), the
    frontiers (red), the regions' 2σ ellipses (blue), the camera (black triangle) and the planned
    camera path (magenta), the handles (dark orange) and the planned grasp's tool point (green X).
    ``bounds`` (xmin, ymin, xmax, ymax) [m] keeps every thumbnail of a run on the same axes."""
    plt = pyplot()
    dpi = 60
    fig, ax = plt.subplots(figsize=(size_px / dpi, size_px / dpi))
    fig.subplots_adjust(0.02, 0.02, 0.98, 0.98)
    if regions:
        for box in regions.get("boxes", []):
            c = np.asarray(box["corners"])
            ax.fill(*_hull2(c[:, :2]).T, color="orange", alpha=0.35, lw=0.8)
        for f in regions.get("frontiers", []):
            c = np.asarray(f["corners"])
            ax.plot(*np.vstack([c, c[:1]])[:, :2].T, color="red", lw=1.5)
        for r in regions.get("regions", []):
            ellipse(ax, np.asarray(r["mean"])[:2], np.asarray(r["covariance"])[:2, :2], color="blue", lw=1.2)
        T = regions.get("T_world_camera")
        if T is not None:
            ax.plot(T[0][3], T[1][3], "k^", ms=6)
    if plan and plan.get("camera_poses"):
        cams = np.asarray(plan["camera_poses"])[:, :3, 3]
        ax.plot(cams[:, 0], cams[:, 1], "m.-", lw=1.2, ms=3)
    for h in (handles or {}).get("handles", []):
        c, a = np.asarray(h["centre"]), np.asarray(h["axis"])
        e = 0.5 * h["length"] * a
        ax.plot([c[0] - e[0], c[0] + e[0]], [c[1] - e[1], c[1] + e[1]], color="darkorange", lw=3)
        ax.add_patch(pyplot().Circle((c[0], c[1]), max(h["radius"], 0.015), color="darkorange", alpha=0.8))
    if grasp and grasp.get("found"):
        T = np.asarray(grasp["grasp"]["T_world_tcp"])
        ax.plot(T[0, 3], T[1, 3], "X", color="green", ms=6, mec="k", mew=0.5, alpha=0.8)
    if bounds is not None:
        ax.set_xlim(bounds[0], bounds[2])
        ax.set_ylim(bounds[1], bounds[3])
    ax.set_aspect("equal", adjustable="box")
    ax.set_xticks([])
    ax.set_yticks([])
    return png(fig, dpi)


def _hull2(points: np.ndarray) -> np.ndarray:
    """The convex hull (counter-clockwise) of 2-D points (monotone chain)."""
    pts = sorted(map(tuple, np.round(points, 9)))
    if len(pts) <= 2:
        return np.asarray(pts)

    def cross(o, a, b) -> float:
        return (a[0] - o[0]) * (b[1] - o[1]) - (a[1] - o[1]) * (b[0] - o[0])

    lower: list = []
    for p in pts:
        while len(lower) >= 2 and cross(lower[-2], lower[-1], p) <= 0:
            lower.pop()
        lower.append(p)
    upper: list = []
    for p in reversed(pts):
        while len(upper) >= 2 and cross(upper[-2], upper[-1], p) <= 0:
            upper.pop()
        upper.append(p)
    return np.asarray(lower[:-1] + upper[:-1])
