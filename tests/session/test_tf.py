from __future__ import annotations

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
