"""Camera model, frustum and shadow signed distances, ρ and the sigmoid visibility δ."""

from __future__ import annotations

import numpy as np
import pytest

from occlugrasp_cli.belief import (
    BeliefError,
    CameraModel,
    CentringTerm,
    DepthNoise,
    Occluders,
    ShadowTerms,
    camera_poses,
    centring_term,
    frustum_signed_distance,
    shadow_signed_distance,
    shared_shadow_signed_distance,
    visibility,
    visible_signed_distance,
)
from occlugrasp_cli.robot import builtin_robot
from occlugrasp_cli.session import Intrinsics

from .fixtures import Q_START, camera_pose, camera_robot, occluded_scene

CAMERA = CameraModel()  # 640×480, f = 525, 0.35–1.4 m
SHARP = 81.0


def _visible_by_rays(
    camera: CameraModel, T: np.ndarray, points: np.ndarray, corners: np.ndarray
) -> np.ndarray:
    """Ground truth: in the frustum (pixel on the image, depth in range) and the segment camera → point
    crosses no occluder quad (each split into two triangles, Möller–Trumbore)."""
    R, o = T[:3, :3], T[:3, 3]
    pc = (points - o) @ R
    i = camera.intrinsics
    with np.errstate(divide="ignore", invalid="ignore"):
        u = i.fx * pc[:, 0] / pc[:, 2] + i.cx
        v = i.fy * pc[:, 1] / pc[:, 2] + i.cy
    inside = (pc[:, 2] >= camera.min_range) & (pc[:, 2] <= camera.max_range)
    inside &= (u >= -0.5) & (u <= i.width - 0.5) & (v >= -0.5) & (v <= i.height - 0.5)
    d = points - o  # segments o → point, parameter t in (0, 1)
    for quad in corners:
        for a, b, c in ((quad[0], quad[1], quad[2]), (quad[0], quad[2], quad[3])):
            e1, e2 = b - a, c - a
            pvec = np.cross(d, e2)
            det = pvec @ e1
            s = o - a
            qvec = np.cross(s, e1)
            with np.errstate(divide="ignore", invalid="ignore"):
                uu = (pvec @ s) / det
                vv = (d @ qvec) / det
                tt = (e2 @ qvec) / det
            hit = (np.abs(det) > 1e-12) & (uu >= 0) & (vv >= 0) & (uu + vv <= 1) & (tt > 0) & (tt < 1)
            inside &= ~hit
    return inside


def test_frustum_planes_bound_the_image_and_the_range() -> None:
    normals, _ = CAMERA.frustum_planes
    assert np.allclose(np.linalg.norm(normals, axis=1), 1.0)
    i = CAMERA.intrinsics
    for z in (0.5, 1.0):
        # Points on the image border (pixel edges at -0.5 and W - 0.5) lie on a side plane.
        for u, v in ((-0.5, i.cy), (i.width - 0.5, i.cy), (i.cx, -0.5), (i.cx, i.height - 0.5)):
            p = np.array([(u - i.cx) * z / i.fx, (v - i.cy) * z / i.fy, z])
            assert abs(frustum_signed_distance(CAMERA, p)) < 1e-12
    on_axis = np.array([[0.0, 0.0, 0.9], [0.0, 0.0, 0.2], [0.0, 0.0, 1.6], [0.0, 0.0, -0.5]])
    sd = frustum_signed_distance(CAMERA, on_axis)
    # Inside, max-of-planes is the exact distance to the nearest face: here the top/bottom planes.
    half_v = np.arctan((i.height / 2) / i.fy)
    assert sd[0] == pytest.approx(-min(0.9 * np.sin(half_v), 0.9 - 0.35, 1.4 - 0.9), rel=1e-9)
    assert sd[1] == pytest.approx(0.15)  # too near
    assert sd[2] == pytest.approx(0.2)  # too far
    assert sd[3] > 0.8  # behind the camera


def test_visibility_is_one_at_the_image_centre_and_zero_behind_a_face_or_outside() -> None:
    fs = occluded_scene()
    occ = Occluders.from_frontiers(fs, "frontiers")
    T = camera_pose()
    R, o = T[:3, :3], T[:3, 3]
    points = np.array(
        [
            o + 0.9 * R[:, 2] + 0.3 * R[:, 0],  # image centre row, beside the occluder, well inside the range
            o + 0.8 * R[:, 2],  # straight behind the occluder face
            o + 0.9 * R[:, 2] + 1.5 * R[:, 0],  # far off to the side: outside the frustum
            o - 0.5 * R[:, 2],  # behind the camera
            o + 2.5 * R[:, 2] + 0.6 * R[:, 0],  # beyond the far range
        ]
    )
    sd, pc = visible_signed_distance(CAMERA, T[None], points, occ)
    rho = centring_term(CAMERA, pc)
    delta = visibility(sd, rho, SHARP)[0]
    assert sd[0, 0] < -0.1 and delta[0] > 0.999
    assert sd[0, 1] > 0.05 and delta[1] < 0.02
    assert np.all(delta[2:] < 1e-6)
    # The point at the exact image centre (no occluder) is visible even at the gentlest slope used.
    centre = o + 0.9 * R[:, 2]
    sd0, pc0 = visible_signed_distance(
        CAMERA, T[None], centre[None], Occluders.from_corners(np.zeros((0, 4, 3)))
    )
    assert centring_term(CAMERA, pc0)[0, 0] == pytest.approx(0.0, abs=1e-12)
    assert visibility(sd0, 0.0, 27.0)[0, 0] > 0.9999
    assert visibility(sd0, 0.0, np.inf)[0, 0] == 1.0


def test_sign_of_the_truncated_frustum_distance_matches_ray_casting() -> None:
    rng = np.random.default_rng(3)
    fs = occluded_scene(face_size=0.3)
    occ = Occluders.from_frontiers(fs, "frontiers")
    T = camera_pose()
    R, o = T[:3, :3], T[:3, 3]
    local = rng.uniform([-0.6, -0.45, 0.1], [0.6, 0.45, 1.6], size=(4000, 3))
    points = o + local @ R.T
    sd, _ = visible_signed_distance(CAMERA, T[None], points, occ)
    truth = _visible_by_rays(CAMERA, T, points, occ.corners)
    clear = np.abs(sd[0]) > 1e-6  # the boundary itself is a measure-zero set
    assert 0.2 < truth.mean() < 0.8  # both kinds are well represented
    assert np.array_equal(sd[0][clear] < 0, truth[clear])


def test_shadow_distance_does_not_depend_on_corner_order_or_the_side_of_the_face() -> None:
    fs = occluded_scene(face_size=0.3)
    corners = fs.frontiers[0].corners
    T = camera_pose()
    o = T[:3, 3]
    rng = np.random.default_rng(0)
    points = o + rng.normal(0.0, 0.5, (200, 3))
    a = shadow_signed_distance(points, o[None], Occluders.from_corners(corners[None]))
    b = shadow_signed_distance(points, o[None], Occluders.from_corners(corners[None, ::-1]))
    assert np.allclose(a, b)
    # Mirror the whole scene through the face's plane: the distances are the same.
    centre = corners.mean(axis=0)
    n = Occluders.from_corners(corners[None]).normals[0]

    def mirror(p: np.ndarray) -> np.ndarray:
        return p - 2.0 * ((p - centre) @ n)[..., None] * n

    c = shadow_signed_distance(mirror(points), mirror(o)[None], Occluders.from_corners(corners[None]))
    assert np.allclose(a, c)


def test_shadow_max_of_planes_is_exact_inside() -> None:
    # A unit square at z = 1 seen from the origin: the shadow is the pyramid |x|, |y| ≤ z (z ≥ 1).
    square = np.array([[[-1.0, -1.0, 1.0], [1.0, -1.0, 1.0], [1.0, 1.0, 1.0], [-1.0, 1.0, 1.0]]])
    occ = Occluders.from_corners(square)
    p = np.array([[2.5, 0.0, 3.0], [0.5, 0.0, 1.2], [0.0, 0.0, 0.5], [5.0, 0.0, 3.0], [0.0, 0.0, 3.0]])
    sd = shadow_signed_distance(p, np.zeros((1, 3)), occ)[0, :, 0]
    assert sd[0] == pytest.approx(-0.5 / np.sqrt(2))  # nearest: the side plane x = z
    assert sd[1] == pytest.approx(-0.2)  # nearer to the face's plane
    assert sd[2] == pytest.approx(0.5)  # in front of the face: outside
    assert sd[3] == pytest.approx((5.0 - 3.0) / np.sqrt(2))  # outside beside: the plane distance
    assert sd[4] == pytest.approx(-2.0)  # on the axis: the face's plane is nearer than the sides


def test_a_box_does_not_hide_its_own_inside_except_by_its_frontier_face() -> None:
    fs = occluded_scene(face_size=0.3, depth=0.4)
    occ = Occluders.from_frontiers(fs, "boxes")
    assert occ.n_faces == 6 and occ.frontier.sum() == 1
    box = fs.boxes[0]
    inside, outside = box.centre, box.centre + 0.5 * box.axes[:, 2] * box.extent[2] + 0.1 * box.axes[:, 2]
    active = occ.active(np.array([inside, outside]))
    assert active[0].tolist() == occ.frontier.tolist()
    assert active[1].all()


def test_boxes_hide_what_a_frontier_face_alone_misses() -> None:
    # Seen from beside, a point behind a deep box is hidden by the box's side, not by its front face.
    fs = occluded_scene(face_size=0.16, depth=0.3, region_distance=0.95)
    T = camera_pose()
    R, o = T[:3, :3], T[:3, 3]
    T_side = T.copy()
    T_side[:3, 3] = o + 0.2 * R[:, 0]
    p = fs.regions[0].mean[None]
    sd_face, _ = visible_signed_distance(CAMERA, T_side[None], p, Occluders.from_frontiers(fs, "frontiers"))
    sd_box, _ = visible_signed_distance(CAMERA, T_side[None], p, Occluders.from_frontiers(fs, "boxes"))
    truth_box = _visible_by_rays(CAMERA, T_side, p, np.array([c for _, _, c in fs.boxes[0].faces()]))
    assert sd_face[0, 0] < 0 < sd_box[0, 0]
    assert not truth_box[0]


def test_centring_term_follows_the_original_coefficients() -> None:
    i = CAMERA.intrinsics
    z = 1.0
    corner = np.array([(0 - i.cx) * z / i.fx, (0 - i.cy) * z / i.fy, z])
    expected = 0.007 * (0.01 * i.cx) ** 2 + 0.01 * (0.01 * i.cy) ** 2
    assert centring_term(CAMERA, corner) == pytest.approx(expected)
    assert 0.12 < expected < 0.14
    assert centring_term(CAMERA, np.array([0.0, 0.0, 0.7])) == 0.0


def test_depth_noise_grows_with_depth() -> None:
    noise = DepthNoise()
    var = noise.variances(np.array([0.5, 1.0, 2.0]), 525.0, 525.0)
    assert var[1, 2] == pytest.approx(1.425e-3**2)
    assert var[1, 0] == pytest.approx((1.0 / 525.0) ** 2)
    assert var[2, 2] / var[1, 2] == pytest.approx(16.0)  # σ_z ∝ z²
    assert var[2, 0] / var[1, 0] == pytest.approx(4.0)  # σ_x ∝ z
    assert np.all(noise.variances(np.array([-1.0, 0.0]), 525.0, 525.0) > 0)


def test_camera_poses_are_the_robot_kinematics_batched() -> None:
    robot = camera_robot()
    q = Q_START + np.random.default_rng(0).normal(0.0, 0.05, (4, 3, 7))
    poses = camera_poses(robot, q)
    assert poses.shape == (4, 3, 4, 4)
    assert np.allclose(poses[2, 1], robot.T_world_camera(q[2, 1]))
    with pytest.raises(BeliefError, match="no camera frame"):
        camera_poses(builtin_robot("panda"), q)
    with pytest.raises(BeliefError, match="shape"):
        camera_poses(robot, np.zeros((3, 6)))


@pytest.mark.parametrize(
    ("kwargs", "match"),
    [
        ({"min_range": 1.5, "max_range": 1.4}, "below its max range"),
        ({"min_range": 0.0}, "min range"),
        ({"max_range": float("inf")}, "max range"),
        ({"intrinsics": (640, 480)}, "Intrinsics"),
    ],
)
def test_camera_model_refuses_bad_settings(kwargs: dict, match: str) -> None:
    with pytest.raises(BeliefError, match=match):
        CameraModel(**kwargs)


def test_camera_model_takes_a_session_s_intrinsics() -> None:
    cam = CameraModel(Intrinsics(80, 60, 70.0, 70.0, 39.5, 29.5))
    normals, _ = cam.frustum_planes
    assert normals.shape == (6, 3)
    with pytest.raises(BeliefError, match="occluder mode must be one of boxes, frontiers"):
        Occluders.from_frontiers(occluded_scene(), "walls")


@pytest.mark.parametrize(
    ("make", "match"),
    [
        (lambda: CentringTerm(scale=True), "centring term scale must be a finite number >= 0, got True"),
        (lambda: CentringTerm(weight_v=-0.1), "centring term weight_v"),
        (lambda: DepthNoise(axial=0.0), r"axial depth-noise coefficient must be a finite number > 0 \[1/m\]"),
        (lambda: DepthNoise(lateral_pixels=False), "lateral depth noise"),
    ],
)
def test_centring_and_noise_settings_are_checked(make, match: str) -> None:  # type: ignore[no-untyped-def]
    with pytest.raises(BeliefError, match=match):
        make()


@pytest.mark.parametrize("width", [0.0, 0.01])
def test_shared_shadow_distance_matches_the_general_one(width: float) -> None:
    # Boxes (six faces each, a point inside one of them) and random cameras around them: the
    # camera-independent terms give the same distances as the per-camera construction.
    rng = np.random.default_rng(3)
    fs = occluded_scene(face_size=0.3, depth=0.4)
    occ = Occluders.from_frontiers(fs, "boxes")
    extra = Occluders.from_corners(rng.normal(0.0, 0.3, (3, 4, 3)) + np.array([0.5, 0.0, 0.4]))
    T = camera_pose()
    points = np.vstack([fs.boxes[0].centre, T[:3, 3] + rng.normal(0.0, 0.5, (4, 3))])
    cameras = T[:3, 3] + rng.normal(0.0, 0.3, (50, 3))
    for o in (occ, extra):
        active = o.active(points)
        expected = shadow_signed_distance(points, cameras, o, active, width)
        got = shared_shadow_signed_distance(ShadowTerms.for_points(points, o, active), cameras, width)
        assert got.shape == expected.shape == (50, 5, o.n_faces)
        assert np.array_equal(np.isinf(got), np.isinf(expected))
        assert not np.all(active) or o is extra  # the point inside the box leaves some faces out
        finite = np.isfinite(expected)
        assert np.allclose(got[finite], expected[finite], rtol=0, atol=1e-11)
    empty = ShadowTerms.for_points(points, Occluders.from_corners(np.zeros((0, 4, 3))))
    assert shared_shadow_signed_distance(empty, cameras).shape == (50, 5, 0)
