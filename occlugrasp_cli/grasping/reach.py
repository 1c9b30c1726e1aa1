"""Whether the arm reaches a grasp pose: IK for the pre-grasp, then along the straight approach;
whether the open hand clears the map there (:func:`hand_clear`, before any IK).

:func:`approach_ik` solves the pre-grasp from a seed (with restarts from random joints), then each
point of the straight line to the grasp from the previous solution, so the hand moves straight in;
a joint jump between points means IK switched branches, and the pose counts as unreachable.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from ..robot import IKOptions, RobotModel, solve_ik
from .handles import Handle
from .obstacles import Obstacles
from .poses import GraspPose, Gripper

__all__ = ["PREGRASP_IK", "STEP_IK", "Reach", "approach_ik", "hand_clear", "handle_neighbourhood"]

# IK for the pre-grasp: 2 mm / 0.01 rad; restarts from random joints when the seed's basin has no solution.
PREGRASP_IK = IKOptions(position_tolerance=2e-3, rotation_tolerance=1e-2, restarts=4, max_iterations=150)
# A step of the approach starts next to its solution: no restarts, tighter, fewer iterations.
STEP_IK = IKOptions(position_tolerance=1e-3, rotation_tolerance=5e-3, restarts=0, max_iterations=60)
_HAND_CHECKED_AT = (0.0, 0.5, 1.0)  # where on the approach (grasp 0 → pre-grasp 1) the open hand is checked
_SPHERE_SPACING = 0.5  # spheres along the handle's neighbourhood this many radii apart: they overlap
_BRANCH_JUMP = 0.5  # [rad] a larger change of a joint between approach points means IK switched branches


@dataclass(frozen=True)
class Reach:
    """A grasp pose the arm reaches.

    Attributes:
        pose: the grasp pose.
        approach: (A, n) joints [rad] from the pre-grasp to the grasp.
        position_error: distance [m] of the tool point at the grasp from the pose's.
        rotation_error: angle [rad] between the tool frame at the grasp and the pose's.
    """

    pose: GraspPose
    approach: NDArray[np.float64]
    position_error: float
    rotation_error: float

    @classmethod
    def of(cls, robot: RobotModel, gripper: Gripper, pose: GraspPose, approach: NDArray[np.float64]) -> Reach:
        """The reach of ``pose`` by the joints ``approach`` (A, n) [rad] (:func:`approach_ik`'s)."""
        T = robot.T_world_frame(approach[-1], gripper.tcp_frame)
        position_error = float(np.linalg.norm(T[:3, 3] - pose.T_world_tcp[:3, 3]))
        cos = (np.trace(T[:3, :3].T @ pose.T_world_tcp[:3, :3]) - 1) / 2
        return cls(pose, approach, position_error, float(np.arccos(np.clip(cos, -1.0, 1.0))))


def approach_ik(
    robot: RobotModel,
    gripper: Gripper,
    pose: GraspPose,
    q_seed: NDArray[np.float64],
    steps: int,
    rng: np.random.Generator,
    *,
    pregrasp_ik: IKOptions = PREGRASP_IK,
    step_ik: IKOptions = STEP_IK,
) -> NDArray[np.float64] | None:
    """Joints (steps + 1, n) [rad] from the pre-grasp to the grasp of ``pose`` along the straight
    approach: IK for the pre-grasp from ``q_seed`` (``pregrasp_ik``, with restarts), then for each
    of ``steps`` points of the line from the previous one (``step_ik``). None if a point has no IK
    or IK jumps branches."""
    res = solve_ik(robot, gripper.tcp_frame, pose.T_world_pregrasp, q_seed, options=pregrasp_ik, rng=rng)
    if not res.found:
        return None
    qs = [res.q]
    T = pose.T_world_pregrasp.copy()
    for s in np.linspace(0.0, 1.0, steps + 1)[1:]:
        T[:3, 3] = (1 - s) * pose.T_world_pregrasp[:3, 3] + s * pose.T_world_tcp[:3, 3]
        step = solve_ik(robot, gripper.tcp_frame, T, qs[-1], options=step_ik, rng=rng)
        # A jump in joint space means IK switched branches: the hand would not move straight.
        if not step.found or np.max(np.abs(step.q - qs[-1])) > _BRANCH_JUMP:
            return None
        qs.append(step.q)
    return np.asarray(qs)


def hand_clear(obstacles: Obstacles, near: Obstacles, gripper: Gripper, pose: GraspPose) -> bool:
    """Whether the open hand's body stays out of the occupied cells at the grasp, the pre-grasp and
    halfway between: the fingers out of ``near`` (the handle's neighbourhood carved), the palm out
    of ``obstacles`` (the whole map). The carve is for the fingers: what is unseen beyond the
    handle's ends (a spray can's cap above the part detected) is where a palm coming down lands."""
    T = pose.T_world_tcp.copy()
    palm, fingers = [], []
    for s in _HAND_CHECKED_AT:
        T[:3, 3] = (1 - s) * pose.T_world_tcp[:3, 3] + s * pose.T_world_pregrasp[:3, 3]
        palm.append(gripper.body_points(T, parts=slice(0, 1)))
        fingers.append(gripper.body_points(T, parts=slice(1, None)))
    return not obstacles.occupied(np.vstack(palm)).any() and not near.occupied(np.vstack(fingers)).any()


def handle_neighbourhood(h: Handle, margin: float) -> list[tuple[NDArray[np.float64], float]]:
    """Spheres covering the handle and ``margin`` [m] around it, end caps included: where the
    fingers close, from the side or from above (the handle's hidden back and what lies behind it
    count as free there)."""
    radius = h.radius + margin
    half = 0.5 * h.length
    n = max(2, int(np.ceil(2 * half / (_SPHERE_SPACING * radius))) + 1)
    return [(h.centre + s * h.axis, radius) for s in np.linspace(-half, half, n)]
