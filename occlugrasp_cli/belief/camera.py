"""The depth camera as the planner sees it: pinhole intrinsics, a depth range, a noise model.

Camera frames are ROS optical frames (+z forward, +x right, +y down). The view frustum is the
convex polyhedron of points whose pixel lies on the image (``u`` in [−0.5, W − 0.5], ``v`` in
[−0.5, H − 0.5], pixel centres at integers) and whose depth ``z`` lies in [min_range, max_range].
It is held as six planes ``nᵢ·p + bᵢ`` (unit outward normals, camera frame), so the signed
distance of a point to each face is one matrix product.

Depth noise (:class:`DepthNoise`) follows the Kinect/Carmine model of Khoshelham & Elberink:
the axial standard deviation grows with the square of the depth, σ_z = 1.425e-3·z² [m], and the
lateral one is the footprint of ``lateral_pixels`` pixels at that depth, σ_x = k·z/fx,
σ_y = k·z/fy [m]. These are the standard deviations of the observation of a point (an occluded
region's mean) in the camera frame, R_obj = diag(σ_x², σ_y², σ_z²).
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
from numpy.typing import ArrayLike, NDArray

from occlugrasp_cli import checks
from occlugrasp_cli.belief.errors import BeliefError
from occlugrasp_cli.robot import RobotModel
from occlugrasp_cli.session.depth import Intrinsics

__all__ = ["CARMINE", "CameraModel", "DepthNoise", "camera_poses"]

# The PR2's head Carmine in the original planner (REFERENCE.md): 640×480, f = 525 px.
CARMINE = Intrinsics(640, 480, 525.0, 525.0, 319.5, 239.5)


@dataclass(frozen=True)
class DepthNoise:
    """Standard deviations of a depth camera's measurement of a point, by its depth.

    Attributes:
        axial: coefficient a of the axial σ_z = a·z² [1/m] (Kinect: 1.425e-3).
        lateral_pixels: lateral σ in pixels k; σ_x = k·z/fx, σ_y = k·z/fy [m].
        min_depth: depths below this are taken as this when computing σ [m], so σ stays positive
            for points at or behind the camera (they are not visible anyway).
    """

    axial: float = 1.425e-3
    lateral_pixels: float = 1.0
    min_depth: float = 0.05

    def __post_init__(self) -> None:
        checks.number(self.axial, "axial depth-noise coefficient", BeliefError, gt=0, unit="1/m")
        checks.number(self.lateral_pixels, "lateral depth noise", BeliefError, gt=0, unit="px")
        checks.number(self.min_depth, "depth-noise minimum depth", BeliefError, gt=0, unit="m")

    def variances(self, z: ArrayLike, fx: float, fy: float) -> NDArray[np.float64]:
        """Noise variances (..., 3) [m²] along the camera's x, y, z axes for depths ``z`` (...) [m]."""
        depth = np.maximum(np.asarray(z, dtype=float), self.min_depth)
        out = np.empty((*depth.shape, 3))
        out[..., 0] = (self.lateral_pixels * depth / fx) ** 2
        out[..., 1] = (self.lateral_pixels * depth / fy) ** 2
        out[..., 2] = (self.axial * depth * depth) ** 2
        return out


@dataclass(frozen=True)
class CameraModel:
    """Pinhole intrinsics, the usable depth range and the depth noise of the planner's camera.

    Attributes:
        intrinsics: image size [px], focal lengths and principal point [px]; default the
            original's Carmine (640×480, f = 525).
        min_range: nearest usable depth [m] (Carmine: 0.35).
        max_range: farthest usable depth [m] (Carmine: 1.4).
        noise: the depth-noise model.
    """

    intrinsics: Intrinsics = CARMINE
    min_range: float = 0.35
    max_range: float = 1.4
    noise: DepthNoise = field(default_factory=DepthNoise)

    def __post_init__(self) -> None:
        if not isinstance(self.intrinsics, Intrinsics):
            raise BeliefError(
                f"camera intrinsics must be an Intrinsics, got {type(self.intrinsics).__name__}"
            )
        low = checks.number(self.min_range, "camera min range", BeliefError, gt=0, unit="m")
        high = checks.number(self.max_range, "camera max range", BeliefError, gt=0, unit="m")
        if not low < high:
            raise BeliefError(f"camera min range {low} m must be below its max range {high} m")
        if not isinstance(self.noise, DepthNoise):
            raise BeliefError(f"camera noise must be a DepthNoise, got {type(self.noise).__name__}")

    @property
    def frustum_planes(self) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
        """The six faces of the view frustum in the camera frame.

        Returns:
            (normals (6, 3) unit, outward; offsets (6,) [m]): the signed distance of a camera-frame
            point p to face i is ``normals[i] @ p + offsets[i]``, negative inside. Order: left,
            right, top (−y), bottom (+y), near, far.
        """
        i = self.intrinsics
        u_low, u_high = (-0.5 - i.cx) / i.fx, (i.width - 0.5 - i.cx) / i.fx  # x/z at the image edges
        v_low, v_high = (-0.5 - i.cy) / i.fy, (i.height - 0.5 - i.cy) / i.fy
        normals = np.array(
            [
                [-1.0, 0.0, u_low],  # outside when x < u_low·z
                [1.0, 0.0, -u_high],  # outside when x > u_high·z
                [0.0, -1.0, v_low],
                [0.0, 1.0, -v_high],
                [0.0, 0.0, -1.0],
                [0.0, 0.0, 1.0],
            ]
        )
        normals /= np.linalg.norm(normals, axis=1, keepdims=True)
        offsets = np.array([0.0, 0.0, 0.0, 0.0, self.min_range, -self.max_range])
        return normals, offsets

    def project(self, points: ArrayLike, min_depth: float = 1e-3) -> NDArray[np.float64]:
        """Pixel coordinates (..., 2) [px] of camera-frame points (..., 3) [m].

        Depths below ``min_depth`` [m] are taken as ``min_depth`` (points behind the camera land far
        off the image instead of flipping over).
        """
        p = np.asarray(points, dtype=float)
        z = np.maximum(p[..., 2], min_depth)
        i = self.intrinsics
        return np.stack([i.fx * p[..., 0] / z + i.cx, i.fy * p[..., 1] / z + i.cy], axis=-1)


def camera_poses(robot: RobotModel, joints: ArrayLike) -> NDArray[np.float64]:
    """Camera poses along joint trajectories, batched.

    Args:
        robot: an arm with a camera frame (``RobotModel.with_camera``).
        joints: (..., n) joint angles [rad], e.g. (N, T + 1, n) trajectories.

    Returns:
        (..., 4, 4) T_world_camera [m].

    Raises:
        BeliefError: the robot has no camera frame, or ``joints`` has the wrong last axis.
    """
    if robot.camera_frame is None:
        raise BeliefError(f"robot {robot.name} has no camera frame; mount one with with_camera()")
    q = np.asarray(joints, dtype=float)
    if q.ndim == 0 or q.shape[-1] != robot.n_joints:
        raise BeliefError(f"joints must have shape (..., {robot.n_joints}), got {q.shape}")
    flat = robot.T_world_camera(q.reshape(-1, robot.n_joints))
    return flat.reshape(*q.shape[:-1], 4, 4)
