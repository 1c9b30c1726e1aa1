"""The surface's zero crossings against a plain pass over every pair of neighbours of a grid."""

from __future__ import annotations

import numpy as np

from occlugrasp_cli.mapping.surface import in_band, zero_crossings


def gradient(tsdf: np.ndarray, ijk: np.ndarray) -> np.ndarray:
    """t[next] - t[previous] along each axis at a voxel (the voxel itself at the grid's faces)."""
    g = np.empty(3)
    for a in range(3):
        lo, hi = ijk.copy(), ijk.copy()
        lo[a] = max(ijk[a] - 1, 0)
        hi[a] = min(ijk[a] + 1, tsdf.shape[a] - 1)
        g[a] = np.float64(tsdf[tuple(hi)]) - np.float64(tsdf[tuple(lo)])
    return g


def reference(tsdf: np.ndarray, band: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Every neighbour pair along x, then y, then z, in C order of the first voxel: the crossing's
    sub-voxel point and its interpolated gradient, normalized."""
    points, normals = [], []
    for a in range(3):
        for ijk in np.argwhere(band):
            if ijk[a] == tsdf.shape[a] - 1:
                continue
            nb = ijk.copy()
            nb[a] += 1
            f0, f1 = tsdf[tuple(ijk)], tsdf[tuple(nb)]
            if not band[tuple(nb)] or not f0 * f1 < 0:
                continue
            r0, r1 = abs(float(f0)), abs(float(f1))
            s = r0 / (r0 + r1)
            p = ijk.astype(np.float64)
            p[a] += s
            points.append(p)
            normals.append((1 - s) * gradient(tsdf, ijk) + s * gradient(tsdf, nb))
    p, n = np.array(points), np.array(normals)
    return p, n / np.linalg.norm(n, axis=1, keepdims=True)


def test_zero_crossings_are_every_neighbour_pair_across_zero_in_the_band() -> None:
    rng = np.random.default_rng(3)
    for shape in ((7, 6, 5), (4, 9, 3)):
        # A smooth field (a tilted plane and a sphere) plus noise, some voxels unobserved.
        x, y, z = np.meshgrid(*(np.arange(s, dtype=float) for s in shape), indexing="ij")
        field = np.minimum(0.4 * (z - 0.5 * shape[2]) + 0.1 * x, 0.5 * (np.hypot(x - 2, y - 2) - 1.5))
        tsdf = np.clip(field + rng.normal(0, 0.05, shape), -1, 1).astype(np.float32)
        weight = (rng.random(shape) < 0.8).astype(np.float32)
        band = in_band(tsdf, weight)
        # The last layer along z in the band: its wrap-around "neighbour" is the next row's first.
        band[:, :, -1] = True
        tsdf[:, :, -1] = -np.sign(tsdf[:, :, 0]) * 0.5
        p, n = zero_crossings(tsdf, band)
        ref_p, ref_n = reference(tsdf, band)
        assert len(ref_p) > 20
        np.testing.assert_array_equal(p, ref_p)
        np.testing.assert_allclose(n, ref_n, rtol=0, atol=1e-12)
        p2, none = zero_crossings(tsdf, band, normals=False)
        assert none is None
        np.testing.assert_array_equal(p2, p)
