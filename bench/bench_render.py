"""Benchmark of the simulated depth renderer (``occlugrasp_cli.sim.render``) at 640×480.

Run: ``.venv/bin/python bench/bench_render.py [--rounds 5] [--frames 30]``

A tabletop scene of boxes and cylinders is rendered from camera poses along a short arc. Per-frame
wall time is measured for:

- ``open3d baseline``: ``RaycastingScene.create_rays_pinhole`` every frame + ``cast_rays`` +
  ``t_hit.numpy()`` (what one would write directly with open3d);
- ``cast()``: :meth:`DepthRenderer.cast` (depth, mesh index and incidence cosine);
- ``render() kinect``: :meth:`DepthRenderer.render` with the default Kinect noise model;
- ``render() none``: :meth:`DepthRenderer.render` with exact depth and range cutoff only.

The variants run interleaved: in each round every pose is rendered by every variant in turn (the
order reversed every other round), so a slow spell of the machine hits them alike. Prints median / p90 per-frame time, frames/s, and the
median relative to the baseline.
"""

from __future__ import annotations

import argparse
import os
import time
from collections.abc import Callable

import numpy as np

from occlugrasp_cli.robot import look_at
from occlugrasp_cli.session.depth import Intrinsics
from occlugrasp_cli.sim.render import DepthRenderer, NoiseModel
from occlugrasp_cli.transforms import invert

# isort: split
import open3d as o3d  # after occlugrasp_cli, which preloads libusb for open3d

INTRINSICS = Intrinsics(640, 480, 525.0, 525.0, 319.5, 239.5)


def tabletop(rng: np.random.Generator, n_objects: int = 14) -> list[o3d.geometry.TriangleMesh]:
    """A table (box) against a wall with ``n_objects`` boxes and cylinders on it, world z up [m]."""
    meshes = []
    table = o3d.geometry.TriangleMesh.create_box(1.2, 0.8, 0.05).translate([-0.6, -0.4, 0.70])
    wall = o3d.geometry.TriangleMesh.create_box(0.05, 2.0, 1.5).translate([0.75, -1.0, 0.0])
    meshes += [table, wall]
    for i in range(n_objects):
        x, y = rng.uniform([-0.5, -0.3], [0.5, 0.3])
        if i % 2 == 0:
            w, d, h = rng.uniform([0.04, 0.04, 0.05], [0.15, 0.12, 0.25])
            mesh = o3d.geometry.TriangleMesh.create_box(w, d, h).translate([x - w / 2, y - d / 2, 0.75])
            mesh.rotate(o3d.geometry.get_rotation_matrix_from_xyz([0.0, 0.0, rng.uniform(0, np.pi)]))
        else:
            r, h = rng.uniform([0.02, 0.06], [0.06, 0.25])
            mesh = o3d.geometry.TriangleMesh.create_cylinder(r, h, resolution=32, split=2)
            mesh.translate([x, y, 0.75 + h / 2])
        meshes.append(mesh)
    return meshes


def camera_path(n: int) -> list[np.ndarray]:
    """``n`` poses on an arc 0.8-1.0 m from the table centre, looking at it from above and in front."""
    poses = []
    for s in np.linspace(0.0, 1.0, n):
        a = np.radians(-40.0 + 80.0 * s)
        r = 0.8 + 0.2 * s
        eye = np.array([-r * np.cos(a), r * np.sin(a), 1.35 - 0.1 * s])
        poses.append(look_at(eye, np.array([0.0, 0.0, 0.8])))
    return poses


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--rounds", type=int, default=5, help="interleaved rounds")
    parser.add_argument(
        "--frames", type=int, default=30, help="poses per round (frames per variant per round)"
    )
    args = parser.parse_args()

    meshes = tabletop(np.random.default_rng(0))
    poses = camera_path(args.frames)
    intr = INTRINSICS
    n_triangles = sum(len(m.triangles) for m in meshes)

    scene = o3d.t.geometry.RaycastingScene()
    for m in meshes:
        scene.add_triangles(o3d.t.geometry.TriangleMesh.from_legacy(m))
    K = o3d.core.Tensor(intr.K)
    extrinsics = [o3d.core.Tensor(invert(T)) for T in poses]  # open3d wants T_camera_world

    kinect = DepthRenderer(meshes, intr, NoiseModel())
    exact = DepthRenderer(meshes, intr, NoiseModel(kind="none"))
    rng = np.random.default_rng(1)

    def baseline(i: int) -> None:
        rays = o3d.t.geometry.RaycastingScene.create_rays_pinhole(K, extrinsics[i], intr.width, intr.height)
        scene.cast_rays(rays)["t_hit"].numpy()

    variants: dict[str, Callable[[int], object]] = {
        "open3d baseline": baseline,
        "cast()": lambda i: kinect.cast(poses[i]),
        "render() kinect": lambda i: kinect.render(poses[i], rng),
        "render() none": lambda i: exact.render(poses[i]),
    }

    # Sanity: what the renderer sees, and that it agrees with open3d's own pinhole rays up to
    # the half-pixel convention (open3d shoots through u + 0.5).
    depth = exact.render(poses[0])
    K_shifted = intr.K.copy()
    K_shifted[:2, 2] += 0.5
    theirs = scene.cast_rays(
        o3d.t.geometry.RaycastingScene.create_rays_pinhole(
            o3d.core.Tensor(K_shifted), extrinsics[0], intr.width, intr.height
        )
    )["t_hit"].numpy()
    ours = exact.cast(poses[0]).depth
    hit = np.isfinite(theirs) & np.isfinite(ours)
    print(
        f"scene: {len(meshes)} meshes, {n_triangles} triangles; {intr.width}x{intr.height}; "
        f"{(depth > 0).mean():.0%} of pixels return in frame 0; {os.cpu_count()} CPUs; "
        f"cast() vs open3d pinhole rays: same hits {np.mean(hit == np.isfinite(theirs)):.4%}, "
        f"median |dz| {np.median(np.abs(ours[hit] - theirs[hit])):.1e} m"
    )

    for fn in variants.values():  # warm up
        for i in range(3):
            fn(i)
    times: dict[str, list[float]] = {name: [] for name in variants}
    for r in range(args.rounds):
        # Alternate the variant order between rounds so none always follows the same one.
        order = list(variants.items())
        if r % 2:
            order.reverse()
        for i in range(len(poses)):
            for name, fn in order:
                t0 = time.perf_counter()
                fn(i)
                times[name].append(time.perf_counter() - t0)

    base = float(np.median(times["open3d baseline"]))
    print(f"\n{args.rounds} rounds x {len(poses)} frames per variant")
    print(f"{'variant':<18} {'median ms':>10} {'p90 ms':>8} {'frames/s':>9} {'vs baseline':>12}")
    for name, ts in times.items():
        arr = np.asarray(ts) * 1e3
        med = float(np.median(arr))
        print(
            f"{name:<18} {med:>10.2f} {np.percentile(arr, 90):>8.2f} {1e3 / med:>9.1f} {med / (base * 1e3):>11.2f}x"
        )


if __name__ == "__main__":
    main()
