"""Batched forward kinematics of one frame along a serial chain of revolute joints, in numpy.

A frame's pose in the world is a product of fixed placements and joint rotations::

    T_world_frame(q) = P_1 · Rot(a_1, q_i1) · P_2 · Rot(a_2, q_i2) · … · P_m · Rot(a_m, q_im) · P_frame

with P_k the placement of joint k in its parent joint's frame (locked joints already folded in)
and a_k its unit axis. Writing each rotation as ``Rot(a, θ) = Q · Rz(θ) · Qᵀ`` with a constant
rotation Q whose third column is a, the constants fold together::

    T_world_frame(q) = A_1 · Rz(q_i1) · A_2 · Rz(q_i2) · … · A_m · Rz(q_im) · A_end

Each joint then costs one matrix product of all N rotations with a constant 3×3 (a single BLAS
call on an (3, 3N) block) and a cos/sin mix of two rotation columns; nothing loops over the N
configurations. Rotations are held as (3, 3, N): ``X[j, :, n]`` is column j of the n-th
rotation, so both steps work on contiguous blocks with the batch as the fastest axis.
"""

from __future__ import annotations

import numpy as np
import pinocchio as pin
from numpy.typing import ArrayLike, NDArray

from occlugrasp_cli.geometry import rotation_with_z

__all__ = ["CONTINUOUS_TYPES", "REVOLUTE_TYPES", "FrameChain", "joint_axis"]

# pinocchio's joint types for URDF revolute (bounded) and continuous (unbounded, nq = 2) joints.
REVOLUTE_TYPES = frozenset({"JointModelRX", "JointModelRY", "JointModelRZ", "JointModelRevoluteUnaligned"})
CONTINUOUS_TYPES = frozenset(
    {"JointModelRUBX", "JointModelRUBY", "JointModelRUBZ", "JointModelRevoluteUnboundedUnaligned"}
)


def joint_axis(joint: pin.JointModel) -> NDArray[np.float64] | None:
    """Unit rotation axis (3,) of a revolute or continuous pinocchio joint, in the joint's frame.

    None for every other joint type (prismatic, floating, planar, ...). The axis is read from
    the joint's motion subspace S = (0, 0, 0, a), which every revolute type has.
    """
    if joint.shortname() not in REVOLUTE_TYPES | CONTINUOUS_TYPES:
        return None
    data = joint.createData()
    q = np.zeros(joint.nq)
    q[0] = 1.0 if joint.nq == 2 else 0.0  # continuous joints: (cos, sin) = (1, 0)
    joint.calc(data, q)
    axis = np.array(data.S, dtype=float).reshape(6)[3:]
    return axis / np.linalg.norm(axis)


class FrameChain:
    """Precomputed chain world → one frame for batched forward kinematics.

    Args:
        placements: (m, 4, 4) placement of each chain joint in its parent joint's frame, base→tip.
        axes: (m, 3) rotation axis of each chain joint, in its own frame (normalized here).
        q_index: (m,) which entry of the configuration vector drives each chain joint.
        T_joint_frame: (4, 4) placement of the frame in the last chain joint's frame (in the world
            frame when m = 0).
        n_q: length n of the configuration vectors :meth:`transforms` takes.
    """

    def __init__(
        self,
        placements: ArrayLike,
        axes: ArrayLike,
        q_index: ArrayLike,
        T_joint_frame: ArrayLike,
        n_q: int,
    ) -> None:
        P = np.asarray(placements, dtype=float).reshape(-1, 4, 4)
        A = np.asarray(axes, dtype=float).reshape(-1, 3)
        self.q_index = np.asarray(q_index, dtype=np.intp).reshape(-1)
        if not len(P) == len(A) == len(self.q_index):
            raise ValueError("placements, axes and q_index differ in length")
        self.n_q = int(n_q)
        # A_k = Q_{k-1}ᵀ · P_k · Q_k (Q_0 = I), and A_end = Q_mᵀ · P_frame; rotations and translations.
        rotations, translations = [], []
        Q_previous = np.eye(3)
        for P_k, a_k in zip(P, A, strict=True):
            Q_k = rotation_with_z(a_k)
            rotations.append(Q_previous.T @ P_k[:3, :3] @ Q_k)
            translations.append(Q_previous.T @ P_k[:3, 3])
            Q_previous = Q_k
        T_end = np.asarray(T_joint_frame, dtype=float)
        rotations.append(Q_previous.T @ T_end[:3, :3])
        translations.append(Q_previous.T @ T_end[:3, 3])
        # X_new = A_Rᵀ @ X (columns), so keep the transposes, C-contiguous for BLAS.
        self._At = [np.ascontiguousarray(R.T) for R in rotations]
        self._Ap = [np.ascontiguousarray(p) for p in translations]

    @classmethod
    def from_pinocchio(cls, model: pin.Model, frame_id: int) -> FrameChain:
        """The chain of ``model``'s frame ``frame_id``; every joint of ``model`` must be revolute.

        Joint j (j ≥ 1) of the model is driven by entry j − 1 of the configuration vector, so the
        vector holds plain angles [rad] in model joint order (continuous joints included).
        """
        frame = model.frames[frame_id]
        chain = []
        joint = int(frame.parentJoint)
        while joint > 0:
            chain.append(joint)
            joint = int(model.parents[joint])
        chain.reverse()
        placements = np.array([model.jointPlacements[j].homogeneous for j in chain]).reshape(-1, 4, 4)
        axes = []
        for j in chain:
            axis = joint_axis(model.joints[j])
            if axis is None:
                raise ValueError(f"joint {model.names[j]} is not revolute")
            axes.append(axis)
        return cls(
            placements,
            np.array(axes).reshape(-1, 3),
            np.array(chain, dtype=np.intp) - 1,
            frame.placement.homogeneous,
            model.njoints - 1,
        )

    @property
    def n_chain_joints(self) -> int:
        """Number m of joints the frame's pose depends on."""
        return len(self.q_index)

    def transforms(self, q: NDArray[np.float64]) -> NDArray[np.float64]:
        """Poses of the frame in the world.

        Args:
            q: (..., n) joint angles [rad], already validated as floats with last axis n.

        Returns:
            (..., 4, 4) T_world_frame, a new array.
        """
        batch = q.shape[:-1]
        flat = q.reshape(-1, q.shape[-1])
        N = len(flat)
        T = np.zeros((N, 4, 4))
        T[:, 3, 3] = 1.0
        if self.n_chain_joints == 0:
            T[:, :3, :3] = self._At[0].T
            T[:, :3, 3] = self._Ap[0]
            return T.reshape(*batch, 4, 4)
        angles = np.ascontiguousarray(flat[:, self.q_index].T)  # (m, N)
        cos = np.cos(angles)
        sin = np.sin(angles)
        # After A_1 the pose is constant: A_1's rotation columns repeated N times.
        X = np.repeat(self._At[0][:, :, None], N, axis=2)  # (3, 3, N)
        p = np.repeat(self._Ap[0][:, None], N, axis=1)  # (3, N)
        for k in range(self.n_chain_joints):
            # · Rz(θ): column 0 ← c·x0 + s·x1, column 1 ← c·x1 − s·x0, column 2 unchanged.
            x0 = X[0]
            x1 = X[1]
            c, s = cos[k], sin[k]
            mixed0 = c * x0 + s * x1
            X[1] = c * x1 - s * x0
            X[0] = mixed0
            # · A_{k+1}: p ← p + R·a_p, R ← R·A_R (one (3, 3) @ (3, 3N) product each).
            flat_X = X.reshape(3, 3 * N)
            p += (self._Ap[k + 1] @ flat_X).reshape(3, N)
            X = (self._At[k + 1] @ flat_X).reshape(3, 3, N)
        T[:, :3, :3] = X.transpose(2, 1, 0)
        T[:, :3, 3] = p.T
        return T.reshape(*batch, 4, 4)
