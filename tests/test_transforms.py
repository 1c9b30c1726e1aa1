"""transforms: the scipy-backed conversions give what the former loops gave, and everything batches."""

from __future__ import annotations

import numpy as np
import pytest
from numpy.typing import NDArray
from scipy.spatial.transform import Rotation

from occlugrasp_cli.transforms import (
    interpolate_transforms,
    make_transform,
    matrix_to_quat_xyzw,
    quat_xyzw_to_matrix,
)


def _old_matrix_to_quat_xyzw(R: NDArray[np.float64]) -> NDArray[np.float64]:
    """The implementation before scipy (Shepperd's method, one matrix at a time), as the reference."""
    batch = R.shape[:-2]
    R = R.reshape(-1, 3, 3)
    out = np.empty((len(R), 4))
    for i, m in enumerate(R):
        t = np.trace(m)
        if t > 0:
            s = 2.0 * np.sqrt(1.0 + t)
            out[i] = [(m[2, 1] - m[1, 2]) / s, (m[0, 2] - m[2, 0]) / s, (m[1, 0] - m[0, 1]) / s, s / 4]
        else:
            k = int(np.argmax(np.diag(m)))
            j, m_ = (k + 1) % 3, (k + 2) % 3
            s = 2.0 * np.sqrt(1.0 + m[k, k] - m[j, j] - m[m_, m_])
            v = np.empty(3)
            v[k] = s / 4
            v[j] = (m[j, k] + m[k, j]) / s
            v[m_] = (m[m_, k] + m[k, m_]) / s
            out[i] = [*v, (m[m_, j] - m[j, m_]) / s]
    out *= np.where(out[:, 3:4] < 0, -1.0, 1.0)
    return out.reshape(*batch, 4)


def _old_interpolate(T0: NDArray[np.float64], T1: NDArray[np.float64], s: float) -> NDArray[np.float64]:
    """The single-pair implementation before batching, as the reference."""
    q0 = _old_matrix_to_quat_xyzw(T0[:3, :3])
    q1 = _old_matrix_to_quat_xyzw(T1[:3, :3])
    dot = float(q0 @ q1)
    if dot < 0:
        q1, dot = -q1, -dot
    if dot > 0.9995:
        q = q0 + s * (q1 - q0)
    else:
        theta = np.arccos(dot)
        q = (np.sin((1 - s) * theta) * q0 + np.sin(s * theta) * q1) / np.sin(theta)
    return make_transform((1 - s) * T0[:3, 3] + s * T1[:3, 3], q)


def _rotations(n: int, seed: int) -> NDArray[np.float64]:
    """Random rotations plus the awkward ones: identity, half turns about each axis, near-half turns."""
    special = [np.eye(3), np.diag([1.0, -1, -1]), np.diag([-1.0, 1, -1]), np.diag([-1.0, -1, 1])]
    near = Rotation.from_rotvec(np.array([[np.pi - 1e-9, 0, 0], [0, 0, -(np.pi - 1e-7)]])).as_matrix()
    return np.concatenate([special, near, Rotation.random(n, random_state=seed).as_matrix()])


def test_matrix_to_quat_matches_the_former_loop() -> None:
    R = _rotations(2000, seed=3)
    q = matrix_to_quat_xyzw(R)
    assert q.shape == (len(R), 4)
    assert np.abs(q - _old_matrix_to_quat_xyzw(R)).max() < 5e-15
    assert (q[:, 3] >= 0).all()
    assert np.allclose(quat_xyzw_to_matrix(q), R, atol=1e-14)


def test_matrix_to_quat_keeps_shapes() -> None:
    R = _rotations(12, seed=4)[:12].reshape(3, 4, 3, 3)
    assert matrix_to_quat_xyzw(R).shape == (3, 4, 4)
    assert matrix_to_quat_xyzw(np.eye(3)).tolist() == [0.0, 0.0, 0.0, 1.0]


def test_a_matrix_that_is_not_finite_gives_nan_as_before() -> None:
    R = np.stack([np.eye(3), np.full((3, 3), np.nan), np.where(np.eye(3) > 0, np.inf, 0.0)])
    q = matrix_to_quat_xyzw(R)
    assert q[0].tolist() == [0.0, 0.0, 0.0, 1.0]
    assert np.isnan(q[1]).all() and np.isnan(_old_matrix_to_quat_xyzw(R[1:2])).all()
    assert np.isnan(q[2]).all()


def test_zero_quaternion_is_refused() -> None:
    with pytest.raises(ValueError, match="zero quaternion"):
        quat_xyzw_to_matrix([[0.0, 0.0, 1.0, 0.0], [0.0, 0.0, 0.0, 0.0]])


def test_interpolation_matches_the_former_single_pair_version() -> None:
    rng = np.random.default_rng(5)
    R = _rotations(300, seed=6)
    n = len(R) // 2
    T0 = make_transform(rng.normal(size=(n, 3)), R[:n])
    # half of the second rotations close to the first: the linear branch
    turn = Rotation.from_rotvec(rng.normal(scale=0.01, size=(n, 3))).as_matrix()
    R1 = np.where(np.arange(n)[:, None, None] % 2 == 0, R[n : 2 * n], R[:n] @ turn)
    T1 = make_transform(rng.normal(size=(n, 3)), R1)
    s = rng.uniform(size=n)
    batched = interpolate_transforms(T0, T1, s)
    assert batched.shape == (n, 4, 4)
    for i in range(n):
        single = interpolate_transforms(T0[i], T1[i], float(s[i]))
        assert single.shape == (4, 4)
        assert np.abs(single - batched[i]).max() == 0.0
        assert np.abs(single - _old_interpolate(T0[i], T1[i], float(s[i]))).max() < 1e-14


def test_interpolation_ends_and_broadcast() -> None:
    T0 = make_transform([0.0, 0.0, 0.0])
    T1 = make_transform([1.0, 2.0, 3.0], Rotation.from_rotvec([0.0, 0.0, 2.0]).as_matrix())
    out = interpolate_transforms(T0, T1, np.array([0.0, 0.5, 1.0]))
    assert out.shape == (3, 4, 4)
    assert np.allclose(out[0], T0, atol=1e-15)
    assert np.allclose(out[2], T1, atol=1e-15)
    assert np.allclose(Rotation.from_matrix(out[1, :3, :3]).as_rotvec(), [0.0, 0.0, 1.0])
