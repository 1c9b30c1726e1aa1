from __future__ import annotations

from types import SimpleNamespace

import numpy as np
import pytest

from occlugrasp_cli.session.tf import TransformBuffer, TransformLookupError
from occlugrasp_cli.transforms import invert, make_transform, rpy_to_matrix


def T(xyz, rpy) -> np.ndarray:
    return make_transform(xyz, rpy_to_matrix(rpy))


def test_chain_through_a_common_ancestor() -> None:
    tf = TransformBuffer()
    A, B, C = T([1, 0, 0], [0, 0, 0.3]), T([0, 2, 0], [0.1, 0, 0]), T([0, 0, 3], [0, 0.2, 0])
    tf.add("world", "a", 0, A, static=True)
    tf.add("a", "b", 0, B, static=True)
    tf.add("world", "c", 0, C, static=True)
    np.testing.assert_allclose(tf.lookup("world", "b"), A @ B)
    np.testing.assert_allclose(tf.lookup("c", "b"), invert(C) @ A @ B)
    np.testing.assert_allclose(tf.lookup("b", "b"), np.eye(4))
    assert tf.root("b") == "world" and tf.ancestors("b") == ["b", "a", "world"]
    with pytest.raises(TransformLookupError, match="not connected"):
        tf.lookup("world", "elsewhere")


def test_dynamic_edges_interpolate_and_respect_the_tolerance() -> None:
    tf = TransformBuffer()
    tf.add("/world", "/cam", 100, T([0, 0, 0], [0, 0, 0]), static=False)
    tf.add("world", "cam", 200, T([1, 0, 0], [0, 0, np.pi / 2]), static=False)
    mid = tf.lookup("world", "cam", 150, tolerance_ns=60)
    np.testing.assert_allclose(mid, T([0.5, 0, 0], [0, 0, np.pi / 4]), atol=1e-12)
    with pytest.raises(TransformLookupError, match="within"):
        tf.lookup("world", "cam", 150, tolerance_ns=10)
    # Within tolerance past the last sample: the last sample, not an extrapolation.
    np.testing.assert_allclose(
        tf.lookup("world", "cam", 205, tolerance_ns=10), T([1, 0, 0], [0, 0, np.pi / 2])
    )
    with pytest.raises(TransformLookupError, match="a time is needed"):
        tf.lookup("world", "cam")


def test_out_of_order_samples_and_conflicting_parents() -> None:
    tf = TransformBuffer()
    tf.add("world", "cam", 200, T([2, 0, 0], [0, 0, 0]), static=False)
    tf.add("world", "cam", 100, T([0, 0, 0], [0, 0, 0]), static=False)
    np.testing.assert_allclose(tf.lookup("world", "cam", 150, 100)[:3, 3], [1, 0, 0])
    tf.add("other", "cam", 100, np.eye(4), static=False)
    assert tf.conflicts == ["cam has parents world and other"]
    assert tf.parent("cam") == "world"


def _tf_message(parent: str, child: str, quat_xyzw: list[float], sec: int = 0):
    q = SimpleNamespace(x=quat_xyzw[0], y=quat_xyzw[1], z=quat_xyzw[2], w=quat_xyzw[3])
    ts = SimpleNamespace(
        header=SimpleNamespace(frame_id=parent, stamp=SimpleNamespace(sec=sec, nanosec=0)),
        child_frame_id=child,
        transform=SimpleNamespace(translation=SimpleNamespace(x=0.1, y=0.0, z=0.0), rotation=q),
    )
    return SimpleNamespace(transforms=[ts])


def test_a_quaternion_not_of_unit_norm_is_used_normalized_and_said_once() -> None:
    buf = TransformBuffer()
    for k, scale in enumerate((2.0, 2.5)):
        buf.add_message(_tf_message("base", "cam", [0.0, 0.0, 0.0, scale], sec=k), static=False)
    buf.add_message(_tf_message("base", "arm", [0.0, 0.0, 0.0, 1.0000001]), static=True)  # rounding: fine
    assert buf.conflicts == ["base → cam: a quaternion of norm 2 (not a unit quaternion), used normalized"]
    np.testing.assert_allclose(buf.lookup("base", "cam", 0)[:3, :3], np.eye(3), atol=1e-12)
