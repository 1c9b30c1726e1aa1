"""Figures a person can check at a glance, one per stage (matplotlib, no screen needed)."""

from __future__ import annotations

from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np

from .drawing import ellipse, png, pyplot, save, subsample
from .run_figures import iteration_thumbnail, run_figure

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


def fuse_figure(result: FuseResult, path: str | Path, max_points: int = 60_000) -> None:
    """Top view of the fused surface (coloured by height) with the camera path, and a vertical
    slice of the voxel classes (unknown / free / surface) through the middle of the map."""
    plt = pyplot()
    m = result.map
    n_points = len(pts := m.surface_points())
    pts = subsample(pts, max_points)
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
    save(fig, path)


def _frontiers_top_view(ax: Any, fs: Any, pts: np.ndarray) -> None:
    """Surface points, occluder boxes' tops (orange), frontier faces (red), the regions' 2σ ellipses
    (blue, numbered by rank) and the camera, seen from above."""
    cam = fs.camera_position
    ax.scatter(pts[:, 0], pts[:, 1], c=pts[:, 2], s=0.2, cmap="Greys", alpha=0.6)
    for box in fs.boxes:
        c = box.corners()
        top = c[np.argsort(c @ box.axes[:, 2])[-4:]]
        order = np.argsort(np.arctan2(*(top[:, :2] - top[:, :2].mean(0)).T[::-1]))
        loop = top[order][:, :2]
        ax.plot(*np.vstack([loop, loop[:1]]).T, color="orange", lw=1)
    for f in fs.frontiers:
        ax.plot(*np.vstack([f.corners, f.corners[:1]])[:, :2].T, color="red", lw=2)
    for i, r in enumerate(fs.regions):
        ellipse(ax, r.mean[:2], r.covariance[:2, :2], color="blue", lw=1.5)
        ax.text(r.mean[0], r.mean[1], str(i + 1), color="blue", fontsize=12, ha="center", va="center")
    ax.plot(cam[0], cam[1], "r^", ms=9, label="camera")
    ax.set(
        xlabel="x [m]",
        ylabel="y [m]",
        aspect="equal",
        title="top view: boxes (orange), frontiers (red), regions 2σ (blue)",
    )
    ax.legend(loc="upper right", fontsize=8)


def _frontiers_camera_view(
    ax: Any, fs: Any, pts: np.ndarray, intrinsics: dict[str, Any], T_world_camera: np.ndarray
) -> None:
    """The surface (coloured by depth), frontier faces and the regions' projected 2σ ellipses in the
    camera's image: a pinhole projection with the session's intrinsics."""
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
    ax.scatter(uv[ok, 0], uv[ok, 1], c=z[ok], s=0.2, cmap="viridis")
    for f in fs.frontiers:
        fuv, fz = project(np.vstack([f.corners, f.corners[:1]]))
        if np.all(fz > 0):
            ax.plot(fuv[:, 0], fuv[:, 1], color="red", lw=2)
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
        ellipse(ax, m2, J @ r.covariance @ J.T, color="blue", lw=1.5)
        ax.text(m2[0], m2[1], str(i + 1), color="blue", fontsize=12, ha="center", va="center")
    ax.set(
        xlim=(0, intrinsics["width"]),
        ylim=(intrinsics["height"], 0),
        aspect="equal",
        title="camera view (surface coloured by depth)",
        xlabel="u [px]",
        ylabel="v [px]",
    )


def frontiers_figure(
    fs: Any,
    surface: np.ndarray,
    intrinsics: dict[str, Any],
    T_world_camera: np.ndarray,
    path: str | Path,
    max_points: int = 40_000,
) -> None:
    """Top view and camera view: surface points, occluder boxes, frontier faces (red), the regions'
    2σ ellipses (blue, numbered by rank) and the camera."""
    plt = pyplot()
    pts = subsample(surface, max_points)
    fig, (ax0, ax1) = plt.subplots(1, 2, figsize=(14, 5.8))
    _frontiers_top_view(ax0, fs, pts)
    _frontiers_camera_view(ax1, fs, pts, intrinsics, T_world_camera)
    n = len(fs.regions)
    title = f"frontiers: {len(fs.frontiers)} occluders, {n} occluded region{'s' * (n != 1)}"
    if fs.reason:
        title += f" ({fs.reason})"
    fig.suptitle(title, fontsize=11)
    save(fig, path)


def plan_figure(result, fs, surface: np.ndarray, path: str | Path, max_points: int = 40_000) -> None:
    """The planned camera path over the scene (top and side views, with the regions' 2σ ellipses),
    and the predicted covariance trace per step."""
    plt = pyplot()
    pts = subsample(surface, max_points)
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
            ellipse(ax, r.mean[[i, j]], r.covariance[np.ix_([i, j], [i, j])], color="blue", lw=1.5)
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
    save(fig, path)


def _grasp_handles(ax: Any, i: int, j: int, detection: Any, plan: Any) -> None:
    """The shells' centres and each handle's axis (the planned one red), with its id, radius and score,
    on the (i, j) plane."""
    for s in detection.shells:
        ax.plot(s.centre[i], s.centre[j], ".", color="orange", ms=2)
    for h in detection.handles:
        chosen = h.id == plan.handle
        end = 0.5 * h.length * h.axis
        a, b = h.centre - end, h.centre + end
        ax.plot([a[i], b[i]], [a[j], b[j]], color="red" if chosen else "darkorange", lw=4 if chosen else 2.5)
        score = plan.scores.get(h.id)
        text = f"{h.id} r={h.radius * 100:.1f} cm" + (f" s={score.total:.2f}" if score else "")
        ax.annotate(text, (h.centre[i], h.centre[j]), xytext=(6, 6), textcoords="offset points", fontsize=8)


def _grasp_planned(ax: Any, i: int, j: int, plan: Any, arm: Any, tcp: np.ndarray, opening: float) -> None:
    """The arm at the start and at the grasp, the tool point's path, the open fingers at the grasp
    and the approach (an arrow from the pre-grasp), on the (i, j) plane."""
    for q, colour, label in (
        (plan.q_start, "0.3", "arm at start"),
        (plan.approach[-1], "green", "arm at grasp"),
    ):
        ax.plot(arm(q)[:, i], arm(q)[:, j], "o-", color=colour, lw=1.5, ms=3, label=label)
    ax.plot(tcp[:, i], tcp[:, j], "m-", lw=1.5, label="tool point path")
    T = plan.pose.T_world_tcp
    for side in (-1.0, 1.0):
        tip = T[:3, 3] + side * 0.5 * opening * T[:3, 1]
        back = tip - 0.05 * T[:3, 2]
        ax.plot([back[i], tip[i]], [back[j], tip[j]], color="green", lw=3)
    pre = plan.pose.T_world_pregrasp[:3, 3]
    ax.annotate(
        "", xy=(T[i, 3], T[j, 3]), xytext=(pre[i], pre[j]), arrowprops={"arrowstyle": "->", "color": "blue"}
    )


def grasp_figure(
    detection: Any, plan: Any, robot: Any, surface: np.ndarray, path: str | Path, max_points: int = 40_000
) -> None:
    """The handles on the surface (top and side views, with ids and scores), the chosen grasp (the open
    fingers at the grasp, the approach) and the tool point's path; the arm at the start and at the grasp."""
    plt = pyplot()
    from ..grasping import gripper_for

    pts = subsample(surface, max_points)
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
        _grasp_handles(ax, i, j, detection, plan)
        if plan.found:
            _grasp_planned(ax, i, j, plan, arm, tcp, gripper.max_opening)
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
    save(fig, path)


def trials_figure(table: TableI) -> bytes:
    """Table I as bars, one group per (scene, method): objects grasped and missed beside the paper's
    (hollow), time per object and plans per grasp with their std, and the time split stacked.
    Returns the PNG bytes (``table.png`` and the report page's plots)."""
    from .paper import paper_value

    plt = pyplot()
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
    return png(fig, 80)
