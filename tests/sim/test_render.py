"""Depth rendering by ray casting: exact depth against analytic geometry, mesh ids, and the Kinect noise model."""

from __future__ import annotations

import math

import numpy as np
import pytest

from occlugrasp_cli.errors import OcclugraspError
from occlugrasp_cli.session.depth import Intrinsics
from occlugrasp_cli.sim.render import DepthRenderer, NoiseModel, RayHits
from occlugrasp_cli.transforms import make_transform, rpy_to_matrix

# isort: split
import open3d as o3d  # after occlugrasp_cli, which preloads libusb for open3d

# Wide-ish camera with unequal focal lengths and an off-centre principal point, so x/y mix-ups show.
WIDE = Intrinsics(64, 48, 60.0, 55.0, 30.2, 22.7)
# Kinect-like focal length (the noise model's quantization depends on fx) on a small image.
KINECT = Intrinsics(80, 60, 525.0, 525.0, 39.5, 29.5)
EXACT = NoiseModel(kind="none")
# A camera pose away from identity: depth must not depend on where the camera is.
POSE = make_transform([0.3, -0.2, 0.9], rpy_to_matrix([2.6, 0.4, -0.7]))


def pixel_rays(intr: Intrinsics) -> np.ndarray:
    """(H, W, 3) camera-frame ray directions [x, y, 1] through pixel centres (u, v)."""
    u, v = np.meshgrid(np.arange(intr.width, dtype=float), np.arange(intr.height, dtype=float))
    return np.stack([(u - intr.cx) / intr.fx, (v - intr.cy) / intr.fy, np.ones_like(u)], -1)


def to_world(T: np.ndarray, points: np.ndarray) -> np.ndarray:
    return np.asarray(points, dtype=float) @ T[:3, :3].T + T[:3, 3]


def quad(corners: np.ndarray) -> o3d.geometry.TriangleMesh:
    """Two-triangle mesh of the 4 corners (in order around the quad), world frame [m]."""
    mesh = o3d.geometry.TriangleMesh()
    mesh.vertices = o3d.utility.Vector3dVector(np.asarray(corners, dtype=float))
    mesh.triangles = o3d.utility.Vector3iVector(np.array([[0, 1, 2], [0, 2, 3]]))
    return mesh


def camera_plane(T_world_camera: np.ndarray, point: np.ndarray, normal: np.ndarray, size: float = 20.0):
    """Square quad of side ``size`` [m] through ``point`` with ``normal``, both in the camera frame."""
    n = np.asarray(normal, dtype=float) / np.linalg.norm(normal)
    a = np.cross(n, [0.0, 1.0, 0.0] if abs(n[1]) < 0.9 else [1.0, 0.0, 0.0])
    a /= np.linalg.norm(a)
    b = np.cross(n, a)
    h = size / 2
    corners = [point + h * (sa * a + sb * b) for sa, sb in ((-1, -1), (1, -1), (1, 1), (-1, 1))]
    return quad(to_world(T_world_camera, np.array(corners)))


def fronto_plane(T_world_camera: np.ndarray, z: float, size: float = 20.0) -> o3d.geometry.TriangleMesh:
    return camera_plane(T_world_camera, np.array([0.0, 0.0, z]), np.array([0.0, 0.0, -1.0]), size)


def analytic_plane_depth(intr: Intrinsics, point: np.ndarray, normal: np.ndarray) -> np.ndarray:
    """(H, W) z-depth [m] of the camera-frame plane n . (X - p) = 0 along each pixel ray; inf if behind."""
    d = pixel_rays(intr)
    t = np.dot(point, normal) / (d @ normal)
    return np.where(t > 0, t, np.inf)


def tilted_normal(deg: float) -> np.ndarray:
    """Camera-frame unit normal facing the camera, tilted by ``deg`` about the camera y axis."""
    a = math.radians(deg)
    return np.array([math.sin(a), 0.0, -math.cos(a)])


# A box in front of a plane, for the identity camera. The box straddles the optical axis in x and y,
# so only its front face (z = BOX_Z) is visible.
BOX_MIN = np.array([-0.12, -0.07, 0.6])
BOX_SIZE = np.array([0.3, 0.16, 0.2])
BOX_Z = BOX_MIN[2]
PLANE_Z = 1.2


def box_mesh() -> o3d.geometry.TriangleMesh:
    box = o3d.geometry.TriangleMesh.create_box(*BOX_SIZE)
    box.translate(BOX_MIN)
    return box


def box_regions(intr: Intrinsics, margin: float = 0.5) -> tuple[np.ndarray, np.ndarray]:
    """(inside, outside) (H, W) masks of pixels clearly inside / outside the box front face's image."""
    x0, y0 = BOX_MIN[:2]
    x1, y1 = (BOX_MIN + BOX_SIZE)[:2]
    u0, u1 = intr.fx * x0 / BOX_Z + intr.cx, intr.fx * x1 / BOX_Z + intr.cx
    v0, v1 = intr.fy * y0 / BOX_Z + intr.cy, intr.fy * y1 / BOX_Z + intr.cy
    u, v = np.meshgrid(np.arange(intr.width), np.arange(intr.height))
    inside = (u > u0 + margin) & (u < u1 - margin) & (v > v0 + margin) & (v < v1 - margin)
    outside = (u < u0 - margin) | (u > u1 + margin) | (v < v0 - margin) | (v > v1 + margin)
    return inside, outside


# -- exact depth (noise "none") --------------------------------------------------------------------


@pytest.mark.parametrize("T", [np.eye(4), POSE], ids=["identity", "posed"])
@pytest.mark.parametrize("d", [0.5, 1.0, 1.37])
def test_fronto_parallel_plane_gives_its_distance(T: np.ndarray, d: float) -> None:
    renderer = DepthRenderer([fronto_plane(T, d)], WIDE, EXACT)
    depth = renderer.render(T)
    assert depth.shape == (WIDE.height, WIDE.width)
    assert depth.dtype == np.float32
    np.testing.assert_allclose(depth, d, atol=1e-5, rtol=0)


@pytest.mark.parametrize("T", [np.eye(4), POSE], ids=["identity", "posed"])
def test_tilted_plane_gives_analytic_z_depth(T: np.ndarray) -> None:
    point = np.array([0.05, -0.03, 0.9])
    normal = np.array([0.5, -0.3, -1.0])
    normal /= np.linalg.norm(normal)
    renderer = DepthRenderer([camera_plane(T, point, normal)], WIDE, NoiseModel(kind="none", max_range=5.0))
    expected = analytic_plane_depth(WIDE, point, normal)
    assert np.ptp(expected) > 0.3  # really tilted
    hits = renderer.cast(T)
    np.testing.assert_allclose(hits.depth, expected, rtol=1e-5, atol=1e-5)
    np.testing.assert_allclose(renderer.render(T), expected, rtol=1e-5, atol=1e-5)
    rays = pixel_rays(WIDE)
    cos = np.abs(rays @ normal) / np.linalg.norm(rays, axis=-1)
    np.testing.assert_allclose(hits.cos_incidence, cos, atol=1e-5)


def test_box_in_front_of_plane() -> None:
    T = np.eye(4)
    renderer = DepthRenderer([fronto_plane(T, PLANE_Z), box_mesh()], WIDE, EXACT)
    depth = renderer.render(T)
    inside, outside = box_regions(WIDE)
    assert inside.sum() > 100 and outside.sum() > 100
    np.testing.assert_allclose(depth[inside], BOX_Z, atol=1e-5, rtol=0)
    np.testing.assert_allclose(depth[outside], PLANE_Z, atol=1e-5, rtol=0)


def test_range_cutoff_without_noise() -> None:
    T = POSE
    near = DepthRenderer([fronto_plane(T, 0.3)], WIDE, EXACT)
    far = DepthRenderer([fronto_plane(T, 1.5)], WIDE, EXACT)
    assert not near.render(T).any()
    assert not far.render(T).any()
    assert np.isfinite(near.cast(T).depth).all()  # hits, just out of range
    # The limits are inclusive-ish: just inside them gives returns.
    assert (DepthRenderer([fronto_plane(T, 0.36)], WIDE, EXACT).render(T) > 0).all()
    narrow = NoiseModel(kind="none", min_range=0.2, max_range=0.4)
    assert (DepthRenderer([fronto_plane(T, 0.3)], WIDE, narrow).render(T) > 0).all()


def test_misses_and_no_meshes() -> None:
    # A 0.2 m plane at 1 m covers the middle of the image only.
    renderer = DepthRenderer([fronto_plane(np.eye(4), 1.0, size=0.2)], WIDE, EXACT)
    hits = renderer.cast(np.eye(4))
    missed = ~np.isfinite(hits.depth)
    assert 0 < missed.sum() < missed.size
    assert (hits.geometry[missed] == -1).all() and (hits.geometry[~missed] == 0).all()
    assert (hits.cos_incidence[missed] == 0).all() and (hits.cos_incidence[~missed] > 0.9).all()
    assert (renderer.render(np.eye(4))[missed] == 0).all()

    # Tensor meshes work like legacy ones.
    tensor_mesh = o3d.t.geometry.TriangleMesh.from_legacy(fronto_plane(np.eye(4), 1.0, size=0.2))
    same = DepthRenderer([o3d.t.geometry.TriangleMesh(), tensor_mesh], WIDE, EXACT).cast(np.eye(4))
    np.testing.assert_array_equal(same.depth, hits.depth)
    np.testing.assert_array_equal(same.geometry, np.where(missed, -1, 1))

    empty = DepthRenderer([], WIDE, EXACT)
    assert empty.n_meshes == 0
    assert not empty.render(np.eye(4)).any()
    assert empty.visible_counts(np.eye(4)).shape == (0,)


# -- geometry ids and visible counts ----------------------------------------------------------------


def test_cast_identifies_meshes_and_visible_counts_match() -> None:
    T = np.eye(4)
    unused = o3d.geometry.TriangleMesh()  # no triangles: keeps its index, never hit
    off_screen = o3d.geometry.TriangleMesh.create_box(0.1, 0.1, 0.1).translate([0.0, 0.0, -2.0])
    meshes = [fronto_plane(T, PLANE_Z), unused, off_screen, box_mesh()]
    renderer = DepthRenderer(meshes, WIDE, EXACT)
    assert renderer.n_meshes == 4
    hits = renderer.cast(T)
    assert isinstance(hits, RayHits)
    assert hits.geometry.dtype == np.int32 and hits.geometry.shape == (WIDE.height, WIDE.width)
    inside, outside = box_regions(WIDE)
    assert (hits.geometry[inside] == 3).all()
    assert (hits.geometry[outside] == 0).all()
    assert set(np.unique(hits.geometry)) == {0, 3}
    counts = renderer.visible_counts(T)
    assert counts.tolist() == [int((hits.geometry == 0).sum()), 0, 0, int((hits.geometry == 3).sum())]
    assert counts[3] >= inside.sum() and counts.sum() == WIDE.width * WIDE.height

    # Out of range meshes are not counted as visible: the plane at 1.2 m is beyond max_range 1.0.
    short = DepthRenderer(meshes, WIDE, NoiseModel(kind="none", max_range=1.0))
    assert short.visible_counts(T).tolist() == [0, 0, 0, counts[3]]
    # Hidden behind the plane, the box is not visible either.
    behind = DepthRenderer([fronto_plane(T, 0.5), box_mesh()], WIDE, EXACT)
    assert behind.visible_counts(T).tolist() == [WIDE.width * WIDE.height, 0]


# -- Kinect noise -------------------------------------------------------------------------------------


@pytest.mark.parametrize("z", [1.0, 1.3])
def test_kinect_noise_statistics(z: float) -> None:
    noise = NoiseModel()
    renderer = DepthRenderer([fronto_plane(POSE, z)], KINECT, noise)
    depth = renderer.render(POSE, np.random.default_rng(7)).astype(np.float64)
    assert (depth > 0).all()
    sigma = noise.axial_coeff * z * z
    q = z * z * noise.disparity_step / (KINECT.fx * noise.baseline)
    np.testing.assert_allclose(noise.depth_quantum(z, KINECT.fx), q)
    expected_std = math.sqrt(sigma**2 + q**2 / 12)
    err = depth - z
    assert abs(err.std() - expected_std) < 0.1 * expected_std
    assert abs(err.mean()) < 0.002
    # Every depth lies on the disparity lattice fx * b / (k * step).
    k = KINECT.fx * noise.baseline / (depth * noise.disparity_step)
    np.testing.assert_allclose(k, np.rint(k), atol=1e-3)


def test_kinect_noise_is_deterministic_per_seed() -> None:
    renderer = DepthRenderer([fronto_plane(POSE, 1.0)], KINECT, NoiseModel(dropout=0.1))
    a = renderer.render(POSE, np.random.default_rng(3))
    b = renderer.render(POSE, np.random.default_rng(3))
    c = renderer.render(POSE, np.random.default_rng(4))
    np.testing.assert_array_equal(a, b)
    assert not np.array_equal(a, c)


def test_noisy_render_needs_a_generator() -> None:
    renderer = DepthRenderer([fronto_plane(POSE, 1.0)], KINECT, NoiseModel())
    with pytest.raises(OcclugraspError, match="random generator"):
        renderer.render(POSE)
    # Without randomness in the model, no generator is needed: quantization only.
    quant_only = NoiseModel(axial_coeff=0.0)
    depth = DepthRenderer([fronto_plane(POSE, 1.1)], KINECT, quant_only).render(POSE)
    c = KINECT.fx * quant_only.baseline / quant_only.disparity_step
    np.testing.assert_allclose(depth, c / np.rint(c / 1.1), rtol=1e-6)
    assert abs(depth[0, 0] - 1.1) > 1e-3  # 1.1 m is not on the lattice at fx = 525


@pytest.mark.parametrize("tilt, returns", [(85.0, False), (70.0, True)])
def test_grazing_cutoff_whole_plane(tilt: float, returns: bool) -> None:
    # The image spans about ±4.4° horizontally, so every ray meets the plane at tilt ± 4.4°.
    point = np.array([0.0, 0.0, 1.0])
    normal = tilted_normal(tilt)
    noise = NoiseModel(max_range=10.0)
    renderer = DepthRenderer([camera_plane(POSE, point, normal, size=50.0)], KINECT, noise)
    hits = renderer.cast(POSE)
    assert np.isfinite(hits.depth).all()
    depth = renderer.render(POSE, np.random.default_rng(0))
    if returns:
        assert (depth > 0).all()
    else:
        assert not depth.any()
        # The same plane is seen without the noise model.
        exact = DepthRenderer([camera_plane(POSE, point, normal, size=50.0)], KINECT, NoiseModel(kind="none"))
        assert (exact.render(POSE) > 0).mean() > 0.5


def test_grazing_cutoff_per_pixel() -> None:
    # A plane at 80° from the optical axis: the cutoff angle crosses the image.
    point = np.array([0.0, 0.0, 1.0])
    normal = tilted_normal(80.0)
    noise = NoiseModel(max_range=10.0, min_range=0.05)
    renderer = DepthRenderer([camera_plane(POSE, point, normal, size=50.0)], KINECT, noise)
    hits = renderer.cast(POSE)
    rays = pixel_rays(KINECT)
    np.testing.assert_allclose(
        hits.cos_incidence, np.abs(rays @ normal) / np.linalg.norm(rays, axis=-1), atol=1e-5
    )
    depth = renderer.render(POSE, np.random.default_rng(1))
    cos_limit = math.cos(math.radians(noise.grazing_deg))
    steep = hits.cos_incidence < cos_limit - 1e-4
    shallow = hits.cos_incidence > cos_limit + 1e-4
    assert steep.sum() > 100 and shallow.sum() > 100
    assert not depth[steep].any()
    assert (depth[shallow] > 0).all()


def test_range_cutoff_applies_to_noisy_depth() -> None:
    # At exactly max_range about half the noisy depths fall beyond it. (1.2 m lies halfway between
    # two disparity levels at fx = 525, so quantization rounds up and down equally often.)
    noise = NoiseModel(max_range=1.2)
    renderer = DepthRenderer([fronto_plane(POSE, noise.max_range)], KINECT, noise)
    depth = renderer.render(POSE, np.random.default_rng(5))
    returned = (depth > 0).mean()
    assert 0.2 < returned < 0.8
    assert depth.max() <= noise.max_range


def test_dropout_fraction() -> None:
    renderer = DepthRenderer([fronto_plane(POSE, 1.0)], KINECT, NoiseModel(dropout=0.3))
    depth = renderer.render(POSE, np.random.default_rng(11))
    assert abs((depth == 0).mean() - 0.3) < 0.03
    assert (
        DepthRenderer([fronto_plane(POSE, 1.0)], KINECT).render(POSE, np.random.default_rng(11)) > 0
    ).all()


# -- validation ---------------------------------------------------------------------------------------


@pytest.mark.parametrize(
    "kwargs, field",
    [
        ({"kind": "gaussian"}, "kind"),
        ({"min_range": 0.0}, "min_range"),
        ({"min_range": 1.5, "max_range": 1.0}, "max_range"),
        ({"min_range": float("nan")}, "min_range"),
        ({"axial_coeff": -1e-3}, "axial_coeff"),
        ({"baseline": -0.1}, "baseline"),
        ({"disparity_step": float("inf")}, "disparity_step"),
        ({"dropout": 1.0}, "dropout"),
        ({"dropout": -0.1}, "dropout"),
        ({"grazing_deg": 0.0}, "grazing_deg"),
        ({"grazing_deg": 95.0}, "grazing_deg"),
        ({"dropout": "0.1"}, "dropout"),
    ],
)
def test_noise_model_validation(kwargs: dict, field: str) -> None:
    with pytest.raises(OcclugraspError, match=field) as info:
        NoiseModel(**kwargs)
    assert "\n" not in str(info.value)


def test_noise_model_accepts_edges() -> None:
    NoiseModel(kind="none")
    NoiseModel(grazing_deg=90.0, dropout=0.0, axial_coeff=0.0, baseline=0.0)


def test_bad_pose_and_inputs() -> None:
    renderer = DepthRenderer([fronto_plane(np.eye(4), 1.0)], WIDE, EXACT)
    with pytest.raises(OcclugraspError, match="T_world_camera"):
        renderer.render(np.eye(3))
    with pytest.raises(OcclugraspError, match="T_world_camera"):
        renderer.cast(np.full((4, 4), np.nan))
    with pytest.raises(OcclugraspError, match="mesh 0"):
        DepthRenderer(["not a mesh"], WIDE, EXACT)  # type: ignore[list-item]
    assert renderer.intrinsics is WIDE and renderer.noise is EXACT and renderer.shape == (48, 64)
