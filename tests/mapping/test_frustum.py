"""The frustum's range-max table against brute force, on images that do and don't fill whole tiles."""

from __future__ import annotations

import numpy as np
import pytest

from occlugrasp_cli.mapping.frustum import TILE, RangeMax


@pytest.mark.parametrize("shape", [(48, 64), (37, 53), (8, 8), (1, 1), (9, 17), (100, 3)])
def test_range_max_is_the_max_over_the_tiles_a_rectangle_touches(shape: tuple[int, int]) -> None:
    rng = np.random.default_rng(sum(shape))
    depth = rng.random(shape).astype(np.float32)
    depth[rng.random(shape) < 0.3] = 0.0  # no return
    table = RangeMax(depth)
    h, w = shape
    assert table.top == depth.max()
    x0 = rng.integers(-5, w + 5, 300).astype(float)
    y0 = rng.integers(-5, h + 5, 300).astype(float)
    x1, y1 = x0 + rng.integers(0, w + 5, 300), y0 + rng.integers(0, h + 5, 300)
    got = table.query(x0, x1, y0, y1)
    ny, nx = -(-h // TILE), -(-w // TILE)
    for k in range(300):
        tx = np.clip([x0[k] // TILE, x1[k] // TILE], 0, nx - 1).astype(int)
        ty = np.clip([y0[k] // TILE, y1[k] // TILE], 0, ny - 1).astype(int)
        window = depth[ty[0] * TILE : (ty[1] + 1) * TILE, tx[0] * TILE : (tx[1] + 1) * TILE]
        assert got[k] == window.max()
