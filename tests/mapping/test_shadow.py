"""ShadowMap: hidden space behind measured surfaces, against the cameras' own ray casts."""

from __future__ import annotations

import numpy as np
import open3d as o3d

from occlugrasp_cli.grasping import CameraViews
from occlugrasp_cli.mapping import Bounds, ShadowMap, TsdfMap
from occlugrasp_cli.session import Intrinsics
from occlugrasp_cli.transforms import make_transform

INTR = Intrinsics(64, 48, 50.0, 50.0, 31.5, 23.5)
BOUNDS = Bounds((-0.4, -0.4, 0.0), (0.4, 0.4, 1.2))


def _box_depth(T: np.ndarray) -> np.ndarray:
    """Depth of a box face z = 0.5 over [-0.1, 0.1]² only (elsewhere no return), camera along +z."""
    u, v = np.meshgrid(np.arange(INTR.width), np.arange(INTR.height))
    d = np.stack([(u - INTR.cx) / INTR.fx, (v - INTR.cy) / INTR.fy, np.ones(u.shape)], -1) @ T[:3, :3].T
    t = (0.5 - T[2, 3]) / d[..., 2]
    hit = np.all(np.abs(T[:2, 3] + t[..., None] * d[..., :2]) <= 0.1, axis=-1)
    return np.where(hit, t * d[..., 2], 0.0).astype(np.float32)  # z-depth


def _shadows(*xs: float) -> tuple[ShadowMap, list[np.ndarray]]:
    shadows = ShadowMap(BOUNDS, 0.02)
    cams = [make_transform([x, 0.0, 0.0]) for x in xs]
    for T in cams:
        shadows.integrate_depth(_box_depth(T), INTR, T)
    return shadows, cams


def test_behind_the_face_is_hidden_beside_and_in_front_are_not() -> None:
    shadows, _ = _shadows(0.0)
    points = [(0.0, 0.0, 0.8), (0.0, 0.0, 1.15), (0.0, 0.0, 0.3), (0.3, 0.0, 0.8), (0.0, 0.0, 2.0)]
    # Behind; far behind (the truncation spans the map); in front; beside (no return); outside.
    assert shadows.hidden(points).tolist() == [True, True, False, False, False]
    assert not shadows.hidden([(0.0, 0.0, 0.53)], margin=0.1)[0]  # within the margin behind it


def test_it_agrees_with_casting_rays_from_each_camera() -> None:
    shadows, cams = _shadows(-0.1, 0.1)
    box = o3d.geometry.TriangleMesh.create_box(0.2, 0.2, 0.01)
    box.translate([-0.1, -0.1, 0.5])
    views = CameraViews(np.asarray(cams), INTR, box)
    g = np.arange(-0.39, 0.4, 0.04)
    X, Y, Z = np.meshgrid(g, g, np.arange(0.61, 1.2, 0.04), indexing="ij")
    points = np.stack([X.ravel(), Y.ravel(), Z.ravel()], axis=1)
    a, b = shadows.hidden(points, margin=0.03), views.hidden(points, margin=0.03)
    assert a.sum() > 50 and b.sum() > 50
    assert np.mean(a == b) > 0.95  # the shadow's edges fall on cells differently


def test_forgotten_space_is_not_hidden() -> None:
    shadows, _ = _shadows(0.0)
    assert shadows.hidden([(0.0, 0.0, 0.8)])[0]
    assert shadows.forget((-0.1, -0.1, 0.7), (0.1, 0.1, 0.9)) > 0
    assert not shadows.hidden([(0.0, 0.0, 0.8)])[0] and shadows.hidden([(0.0, 0.0, 1.0)])[0]


def test_a_tsdf_map_with_the_same_frames_leaves_the_shadow_unknown() -> None:
    # What the shadow map is for: those cells are unknown in the map itself.
    m = TsdfMap(BOUNDS, 0.02)
    T = make_transform([0.0, 0.0, 0.0])
    m.integrate_depth(_box_depth(T), INTR, T)
    i, j, k = m.world_to_index([(0.0, 0.0, 0.8)])[0]
    assert m.unknown[i, j, k]
