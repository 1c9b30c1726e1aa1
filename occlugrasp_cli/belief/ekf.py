"""EKF covariance propagation of a static occluded region observed by a gated camera measurement.

The paper's update (Eq. 6) for one region m, observed as its position in the camera frame
z = R_camᵀ(xᵐ − t_cam) + r, r ~ N(0, R_obj), with the joint state fully observed (Σᴿ = 0, so
the joint block and the cross terms stay 0 and drop out):

    Σ⁻ = A Σ Aᵀ + Q Qᵀ                     A = I, Q = 0: the region is static
    H  = R_camᵀ                            ∂h/∂xᵐ; its joint-state block multiplies Σᴿ = 0
    K  = Σ⁻ Hᵀ Δ (Δ H Σ⁻ Hᵀ Δ + R_obj)⁻¹ Δ     Δ = δ·I₃
    Σ⁺ = (I − K H) Σ⁻

With Δ = δ·I this is a measurement with noise R_obj/δ², and by the Woodbury identity

    Σ⁺ = (Σ⁻⁻¹ + δ² Hᵀ R_obj⁻¹ H)⁻¹,

the information form used by the planner's cost (:func:`information_increment`), which stays
symmetric positive definite for any δ in [0, 1] and adds up over time steps.
:func:`ekf_update` is the covariance form, kept as the reference the tests compare against.
"""

from __future__ import annotations

import numpy as np
from numpy.typing import ArrayLike, NDArray

__all__ = ["ekf_update", "information_increment", "trace_of_inverse"]


def ekf_update(
    covariance: ArrayLike, R_world_camera: ArrayLike, noise_variances: ArrayLike, delta: ArrayLike
) -> NDArray[np.float64]:
    """One gated EKF update of region covariances (paper Eq. 6a–6c with A = I, Q = 0), batched.

    Args:
        covariance: (..., 3, 3) Σ [m²] in the world frame.
        R_world_camera: (..., 3, 3) camera orientation; H = R_world_cameraᵀ.
        noise_variances: (..., 3) diagonal of R_obj in the camera frame [m²].
        delta: (...) measurement availability δ in [0, 1].

    Returns:
        (..., 3, 3) Σ⁺ [m²], symmetrized.
    """
    S = np.asarray(covariance, dtype=float)
    H = np.swapaxes(np.asarray(R_world_camera, dtype=float), -1, -2)
    d = np.asarray(delta, dtype=float)[..., None, None] * np.eye(3)
    R_obj = np.asarray(noise_variances, dtype=float)[..., None] * np.eye(3)
    HS = H @ S
    innovation = d @ HS @ np.swapaxes(H, -1, -2) @ d + R_obj
    K = S @ np.swapaxes(H, -1, -2) @ d @ np.linalg.inv(innovation) @ d
    out = (np.eye(3) - K @ H) @ S
    return 0.5 * (out + np.swapaxes(out, -1, -2))


def information_increment(
    R_world_camera: ArrayLike, noise_variances: ArrayLike, delta: ArrayLike
) -> NDArray[np.float64]:
    """δ² Hᵀ R_obj⁻¹ H, the information (inverse covariance) one gated observation adds, batched.

    Args:
        R_world_camera: (..., 3, 3) camera orientations (columns: camera axes in the world).
        noise_variances: (..., 3) R_obj's diagonal [m²] along the camera axes.
        delta: (...) δ in [0, 1].

    Returns:
        (..., 3, 3) [1/m²], symmetric positive semidefinite.
    """
    R = np.asarray(R_world_camera, dtype=float)
    w = np.asarray(delta, dtype=float)[..., None] ** 2 / np.asarray(noise_variances, dtype=float)
    return np.einsum("...ai,...i,...bi->...ab", R, w, R)


def trace_of_inverse(information: ArrayLike) -> NDArray[np.float64]:
    """tr(Λ⁻¹) (...) of symmetric positive definite 3×3 matrices Λ (..., 3, 3), in closed form.

    tr(Λ⁻¹) = (sum of the principal 2×2 minors) / det(Λ); exact for SPD input and several times
    faster than a batched inverse for the planner's (N, T, M) stacks.
    """
    L = np.asarray(information, dtype=float)
    a, b, c = L[..., 0, 0], L[..., 1, 1], L[..., 2, 2]
    d, e, f = L[..., 0, 1], L[..., 1, 2], L[..., 0, 2]
    m_ab = a * b - d * d
    m_bc = b * c - e * e
    m_ac = a * c - f * f
    det = a * m_bc - d * (d * c - e * f) + f * (d * e - b * f)
    return (m_ab + m_bc + m_ac) / det
