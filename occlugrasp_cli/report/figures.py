"""Figures a person can check at a glance, one per stage (matplotlib, no screen needed)."""

from __future__ import annotations

from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np

if TYPE_CHECKING:
    from ..mapping import FuseResult
    from .table import TableI

__all__ = [
    "frontiers_figure",
    "fuse_figure",
    "grasp_figure",
    "iteration_thumbnail",
    "plan_figure",
    "run_figure",
    "trials_figure",
]


def _pyplot():
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    return plt


def _save(fig, path: str | Path) -> None:
    fig.tight_layout()
    fig.savefig(path, dpi=90)
    fig.clf()
    _pyplot().close(fig)


def _subsample(points: np.ndarray, max_points: int) -> np.ndarray:
    """At most ``max_points`` of the points, the same ones every time."""
    if len(points) <= max_points:
        return points
    return points[np.random.default_rng(0).choice(len(points), max_points, replace=False)]


def fuse_figure(result: FuseResult, path: str | Path, max_points: int = 60_000) -> None:
    """Top view of the fused surface (coloured by height) with the camera path, and a vertical
    slice of the voxel classes (unknown / free / surface) through the middle of the map."""
    plt = _pyplot()
    m = result.map
    n_points = len(pts := m.surface_points())
    pts = _subsample(pts, max_points)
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
        title=f"surface, top view ({n_points} points)",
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
    _save(fig, path)


def _ellipse(ax, mean2: np.ndarray, cov2: np.ndarray, k: float = 2.0, **kw) -> None:
    vals, vecs = np.linalg.eigh(cov2)
    t = np.linspace(0, 2 * np.pi, 64)
    circle = np.stack([np.cos(t), np.sin(t)], 1) * (k * np.sqrt(np.maximum(vals, 0)))
    pts = mean2 + circle @ vecs.T
    ax.plot(pts[:, 0], pts[:, 1], **kw)


def frontiers_figure(
    fs,
    surface: np.ndarray,
    intrinsics: dict,
    T_world_camera: np.ndarray,
    path: str | Path,
    max_points: int = 40_000,
) -> None:
    """Top view and camera view: surface points, occluder boxes, frontier faces (red), the regions'
    2σ ellipses (blue, numbered by rank) and the camera."""
    plt = _pyplot()
    pts = _subsample(surface, max_points)
    fig, (ax0, ax1) = plt.subplots(1, 2, figsize=(14, 5.8))
    cam = fs.camera_position
    ax0.scatter(pts[:, 0], pts[:, 1], c=pts[:, 2], s=0.2, cmap="Greys", alpha=0.6)
    for box in fs.boxes:
        c = box.corners()
        top = c[np.argsort(c @ box.axes[:, 2])[-4:]]
        order = np.argsort(np.arctan2(*(top[:, :2] - top[:, :2].mean(0)).T[::-1]))
        loop = top[order][:, :2]
        ax0.plot(*np.vstack([loop, loop[:1]]).T, color="orange", lw=1)
    for f in fs.frontiers:
        ax0.plot(*np.vstack([f.corners, f.corners[:1]])[:, :2].T, color="red", lw=2)
    for i, r in enumerate(fs.regions):
        _ellipse(ax0, r.mean[:2], r.covariance[:2, :2], color="blue", lw=1.5)
        ax0.text(r.mean[0], r.mean[1], str(i + 1), color="blue", fontsize=12, ha="center", va="center")
    ax0.plot(cam[0], cam[1], "r^", ms=9, label="camera")
    ax0.set(
        xlabel="x [m]",
        ylabel="y [m]",
        aspect="equal",
        title="top view: boxes (orange), frontiers (red), regions 2σ (blue)",
    )
    ax0.legend(loc="upper right", fontsize=8)

    # Camera view: pinhole projection with the session's intrinsics.
    K = np.array(
        [[intrinsics["fx"], 0, intrinsics["cx"]], [0, intrinsics["fy"], intrinsics["cy"]], [0, 0, 1.0]]
    )
    T_cw = np.linalg.inv(T_world_camera)

    def project(p: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        pc = p @ T_cw[:3, :3].T + T_cw[:3, 3]
        z = pc[:, 2]
        uv = (pc @ K.T)[:, :2] / np.where(z > 1e-6, z, np.nan)[:, None]
        return uv, z

    uv, z = project(pts)
    ok = z > 0
    ax1.scatter(uv[ok, 0], uv[ok, 1], c=z[ok], s=0.2, cmap="viridis")
    for f in fs.frontiers:
        fuv, fz = project(np.vstack([f.corners, f.corners[:1]]))
        if np.all(fz > 0):
            ax1.plot(fuv[:, 0], fuv[:, 1], color="red", lw=2)
    for i, r in enumerate(fs.regions):
        pc = T_cw[:3, :3] @ r.mean + T_cw[:3, 3]
        if pc[2] <= 0:
            continue
        J = (
            np.array(
                [
                    [K[0, 0] / pc[2], 0, -K[0, 0] * pc[0] / pc[2] ** 2],
                    [0, K[1, 1] / pc[2], -K[1, 1] * pc[1] / pc[2] ** 2],
                ]
            )
            @ T_cw[:3, :3]
        )
        m2 = (K @ pc)[:2] / pc[2]
        _ellipse(ax1, m2, J @ r.covariance @ J.T, color="blue", lw=1.5)
        ax1.text(m2[0], m2[1], str(i + 1), color="blue", fontsize=12, ha="center", va="center")
    ax1.set(
        xlim=(0, intrinsics["width"]),
        ylim=(intrinsics["height"], 0),
        aspect="equal",
        title="camera view (surface coloured by depth)",
        xlabel="u [px]",
        ylabel="v [px]",
    )
    n = len(fs.regions)
    title = f"frontiers: {len(fs.frontiers)} occluders, {n} occluded region{'s' * (n != 1)}"
    if fs.reason:
        title += f" ({fs.reason})"
    fig.suptitle(title, fontsize=11)
    _save(fig, path)


def plan_figure(result, fs, surface: np.ndarray, path: str | Path, max_points: int = 40_000) -> None:
    """The planned camera path over the scene (top and side views, with the regions' 2σ ellipses),
    and the predicted covariance trace per step."""
    plt = _pyplot()
    pts = _subsample(surface, max_points)
    fig, axes = plt.subplots(1, 3, figsize=(16, 5))
    cams = np.asarray(result.camera_poses)[:, :3, 3] if len(result.camera_poses) else np.zeros((0, 3))
    for ax, (i, j), label in zip(
        axes[:2], [(0, 1), (0, 2)], ["top view (x, y)", "side view (x, z)"], strict=True
    ):
        if len(pts):
            ax.scatter(pts[:, i], pts[:, j], s=0.2, c="0.6")
        for f in fs.frontiers:
            loop = np.vstack([f.corners, f.corners[:1]])
            ax.plot(loop[:, i], loop[:, j], color="red", lw=1.5)
        for k, r in enumerate(fs.regions):
            _ellipse(ax, r.mean[[i, j]], r.covariance[np.ix_([i, j], [i, j])], color="blue", lw=1.5)
            ax.text(r.mean[i], r.mean[j], str(k + 1), color="blue", ha="center", va="center")
        if len(cams):
            ax.plot(cams[:, i], cams[:, j], "m.-", lw=2, ms=6, label="planned camera")
            ax.plot(cams[0, i], cams[0, j], "k^", ms=8, label="start")
            # The viewing direction at each step.
            dirs = np.asarray(result.camera_poses)[:, :3, 2] * 0.08
            for c, d in zip(cams, dirs, strict=True):
                ax.plot([c[i], c[i] + d[i]], [c[j], c[j] + d[j]], color="m", lw=0.8)
        ax.set(aspect="equal", title=label, xlabel="xyz"[i] + " [m]", ylabel="xyz"[j] + " [m]")
        ax.legend(loc="upper right", fontsize=8)
    ax = axes[2]
    trace = np.asarray(result.trace)
    if trace.size:
        ax.plot(np.arange(len(trace)), trace, "o-", color="blue", label="Σ tr(Σᵐ) predicted")
    ax.set(xlabel="step t", ylabel="summed covariance trace [m²]", title="predicted uncertainty")
    ax.legend(fontsize=8)
    fig.suptitle(
        f"plan ({result.method}): cost {result.cost:.4g}, {result.status}, {result.plan_time * 1000:.0f} ms, "
        f"{result.iterations} iterations",
        fontsize=11,
    )
    _save(fig, path)


def grasp_figure(
    detection, plan, robot, surface: np.ndarray, path: str | Path, max_points: int = 40_000
) -> None:
    """The handles on the surface (top and side views, with ids and scores), the chosen grasp (the open
    fingers at the grasp, the approach) and the tool point's path; the arm at the start and at the grasp."""
    plt = _pyplot()
    from ..grasping import gripper_for

    pts = _subsample(surface, max_points)
    fig, axes = plt.subplots(1, 2, figsize=(14, 6))
    gripper = gripper_for(robot.name)
    traj = plan.trajectory
    tcp = robot.T_world_frame(traj, gripper.tcp_frame)[:, :3, 3] if len(traj) else np.zeros((0, 3))
    arm_links = [f for f in robot.link_names if robot.has_frame(f)]

    def arm(q: np.ndarray) -> np.ndarray:
        return np.array([robot.T_world_frame(q, f)[:3, 3] for f in arm_links])

    for ax, (i, j), label in zip(
        axes, [(0, 1), (0, 2)], ["top view (x, y)", "side view (x, z)"], strict=True
    ):
        if len(pts):
            ax.scatter(pts[:, i], pts[:, j], s=0.2, c="0.65")
        for s in detection.shells:
            ax.plot(s.centre[i], s.centre[j], ".", color="orange", ms=2)
        for h in detection.handles:
            chosen = h.id == plan.handle
            end = 0.5 * h.length * h.axis
            a, b = h.centre - end, h.centre + end
            ax.plot(
                [a[i], b[i]], [a[j], b[j]], color="red" if chosen else "darkorange", lw=4 if chosen else 2.5
            )
            score = plan.scores.get(h.id)
            text = f"{h.id} r={h.radius * 100:.1f} cm" + (f" s={score.total:.2f}" if score else "")
            ax.annotate(
                text, (h.centre[i], h.centre[j]), xytext=(6, 6), textcoords="offset points", fontsize=8
            )
        if plan.found:
            ax.plot(
                arm(plan.q_start)[:, i],
                arm(plan.q_start)[:, j],
                "o-",
                color="0.3",
                lw=1.5,
                ms=3,
                label="arm at start",
            )
            q_grasp = plan.approach[-1]
            ax.plot(
                arm(q_grasp)[:, i],
                arm(q_grasp)[:, j],
                "o-",
                color="green",
                lw=1.5,
                ms=3,
                label="arm at grasp",
            )
            ax.plot(tcp[:, i], tcp[:, j], "m-", lw=1.5, label="tool point path")
            T = plan.pose.T_world_tcp
            for side in (-1.0, 1.0):
                tip = T[:3, 3] + side * 0.5 * gripper.max_opening * T[:3, 1]
                back = tip - 0.05 * T[:3, 2]
                ax.plot([back[i], tip[i]], [back[j], tip[j]], color="green", lw=3)
            pre = plan.pose.T_world_pregrasp[:3, 3]
            ax.annotate(
                "",
                xy=(T[i, 3], T[j, 3]),
                xytext=(pre[i], pre[j]),
                arrowprops={"arrowstyle": "->", "color": "blue"},
            )
        ax.set(aspect="equal", title=label, xlabel="xyz"[i] + " [m]", ylabel="xyz"[j] + " [m]")
        if plan.found:
            ax.legend(loc="upper right", fontsize=8)
    n = len(detection.handles)
    title = f"grasp: {n} handle{'s' if n != 1 else ''}; " + (
        f"{plan.handle} planned, {plan.t_s[-1]:.1f} s at {gripper.speed * 100:.0f} cm/s"
        if plan.found
        else plan.status[:120]
    )
    fig.suptitle(title, fontsize=11)
    _save(fig, path)


def run_figure(doc: dict, surface: np.ndarray, cameras: np.ndarray, path: str | Path) -> None:
    """A run at a glance: the camera path over the final map's surface (top view) with each grasp
    attempt marked by its outcome, and where the time went (robot motion and computing)."""
    plt = _pyplot()
    fig, (ax0, ax1) = plt.subplots(1, 2, figsize=(13, 5.5), gridspec_kw={"width_ratios": [1.4, 1]})
    pts = _subsample(np.asarray(surface).reshape(-1, 3), 40_000)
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
    _save(fig, path)


def _png(fig, dpi: int) -> bytes:
    import io

    buf = io.BytesIO()
    fig.savefig(buf, format="png", dpi=dpi)
    fig.clf()
    _pyplot().close(fig)
    return buf.getvalue()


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
    plt = _pyplot()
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
            _ellipse(ax, np.asarray(r["mean"])[:2], np.asarray(r["covariance"])[:2, :2], color="blue", lw=1.2)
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
        ax.add_patch(_pyplot().Circle((c[0], c[1]), max(h["radius"], 0.015), color="darkorange", alpha=0.8))
    if grasp and grasp.get("found"):
        T = np.asarray(grasp["grasp"]["T_world_tcp"])
        ax.plot(T[0, 3], T[1, 3], "X", color="green", ms=6, mec="k", mew=0.5, alpha=0.8)
    if bounds is not None:
        ax.set_xlim(bounds[0], bounds[2])
        ax.set_ylim(bounds[1], bounds[3])
    ax.set_aspect("equal", adjustable="box")
    ax.set_xticks([])
    ax.set_yticks([])
    return _png(fig, dpi)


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


def trials_figure(table: TableI) -> bytes:
    """Table I as bars, one group per (scene, method): objects grasped and missed beside the paper's
    (hollow), time per object and plans per grasp with their std, and the time split stacked.
    Returns the PNG bytes (``table.png`` and the report page's plots)."""
    from .paper import paper_value

    plt = _pyplot()
    cols = [(c.scene, c.method) for c in table.columns]
    labels = [f"{s}\n{m}" for s, m in cols]
    x = np.arange(len(cols))
    fig, axes = plt.subplots(2, 2, figsize=(max(9, 1.1 * len(cols) + 4), 7.5))

    def values(key: str) -> tuple[np.ndarray, np.ndarray]:
        cells = table.row(key)
        v = np.array([np.nan if c.value is None else c.value for c in cells], dtype=float)
        e = np.array([np.nan if c.std is None else c.std for c in cells], dtype=float)
        return v, e

    def paper(key: str) -> np.ndarray:
        out = []
        for s, m in cols:
            p = paper_value(s, m, key)
            out.append(np.nan if p is None else (p[0] if isinstance(p, tuple) else p))
        return np.array(out, dtype=float)

    ax = axes[0, 0]
    g, _ = values("grasped")
    mi, _ = values("missed")
    ax.bar(x - 0.2, g, 0.4, color="tab:green", label="grasped")
    ax.bar(x + 0.2, mi, 0.4, color="tab:orange", label="missed")
    ax.bar(x - 0.2, paper("grasped"), 0.4, fill=False, edgecolor="k", ls="--", label="paper")
    ax.bar(x + 0.2, paper("missed"), 0.4, fill=False, edgecolor="k", ls="--")
    ax.set(title="objects grasped / missed (dashed: the paper)", ylabel="objects")
    ax.legend(fontsize=8)
    for ax, key, title, unit in (
        (axes[0, 1], "time_per_object_s", "time per object", "s"),
        (axes[1, 0], "plans_per_grasp", "plans per grasp attempt", "plans"),
    ):
        v, e = values(key)
        ax.bar(x, v, 0.6, yerr=np.nan_to_num(e), capsize=3, color="tab:blue", label="ours")
        ax.plot(x, paper(key), "k_", ms=18, mew=2, label="paper")
        ax.set(title=title, ylabel=unit)
        ax.legend(fontsize=8)
    ax = axes[1, 1]
    bottom = np.zeros(len(cols))
    for key, colour, name in (
        ("frontiers_pct", "tab:blue", "frontier detection"),
        ("planning_pct", "tab:purple", "planning"),
        ("exploring_pct", "tab:green", "exploration"),
        ("grasping_pct", "tab:red", "grasping"),
    ):
        v = np.nan_to_num(values(key)[0])
        ax.bar(x, v, 0.6, bottom=bottom, color=colour, label=name)
        bottom += v
    ax.set(
        title="time split (rest: fusing, detection, checks, idle)", ylabel="% of total time", ylim=(0, 100)
    )
    ax.legend(fontsize=7, loc="upper right")
    for ax in axes.flat:
        ax.set_xticks(x, labels, fontsize=7)
    fig.tight_layout()
    return _png(fig, 80)
