"""Binary PLY writing for point clouds and triangle meshes, without open3d's writer.

open3d's writer refuses an empty cloud (an empty map is a result, not a write failure), says
only "False" on a full disk, and lets its RPly library print one line per failed element
before that. Written here with numpy, any failure is an ``OSError`` with its reason, turned
into one :class:`~occlugrasp_cli.errors.CacheError` line naming the file. open3d reads the
files back (``o3d.io.read_point_cloud`` / ``read_triangle_mesh``).
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np

from .errors import CacheError

__all__ = ["read_cloud", "read_mesh", "write_cloud", "write_mesh"]


def _vertex_block(
    points: np.ndarray, normals: np.ndarray | None, colors: np.ndarray | None
) -> tuple[list[str], np.ndarray]:
    n = len(points)
    fields: list[tuple[str, str]] = [("x", "<f8"), ("y", "<f8"), ("z", "<f8")]
    if normals is not None:
        fields += [("nx", "<f8"), ("ny", "<f8"), ("nz", "<f8")]
    if colors is not None:
        fields += [("red", "u1"), ("green", "u1"), ("blue", "u1")]
    rows = np.empty(n, dtype=fields)
    for i, k in enumerate("xyz"):
        rows[k] = points[:, i]
    if normals is not None:
        for i, k in enumerate(("nx", "ny", "nz")):
            rows[k] = normals[:, i]
    if colors is not None:
        rgb = np.clip(np.rint(np.asarray(colors, dtype=float) * 255.0), 0, 255).astype(np.uint8)
        for i, k in enumerate(("red", "green", "blue")):
            rows[k] = rgb[:, i]
    ply_type = {"<f8": "double", "u1": "uchar"}
    header = [f"element vertex {n}", *(f"property {ply_type[t]} {k}" for k, t in fields)]
    return header, rows


def _write(path: Path, header: list[str], blocks: list[bytes]) -> None:
    text = "\n".join(["ply", "format binary_little_endian 1.0", "comment occlugrasp", *header, "end_header"])
    try:
        with open(path, "wb") as f:
            f.write(text.encode("ascii") + b"\n")
            for block in blocks:
                f.write(block)
    except OSError as err:
        raise CacheError(f"can't write {path}: {err.strerror or err}") from err


def _array(values: Any, cols: int) -> np.ndarray | None:
    a = np.asarray(values)
    return a.reshape(-1, cols) if a.size else None


def write_cloud(path: str | Path, cloud: Any) -> None:
    """Write an ``o3d.geometry.PointCloud`` (points, and normals and colours if it has them)."""
    points = np.asarray(cloud.points, dtype=float).reshape(-1, 3)
    normals = _array(cloud.normals, 3) if cloud.has_normals() else None
    colors = _array(cloud.colors, 3) if cloud.has_colors() else None
    header, rows = _vertex_block(points, normals, colors)
    _write(Path(path), header, [rows.tobytes()])


def write_mesh(path: str | Path, mesh: Any) -> None:
    """Write an ``o3d.geometry.TriangleMesh`` (vertices, triangles, vertex normals and colours if any)."""
    vertices = np.asarray(mesh.vertices, dtype=float).reshape(-1, 3)
    normals = _array(mesh.vertex_normals, 3) if mesh.has_vertex_normals() else None
    colors = _array(mesh.vertex_colors, 3) if mesh.has_vertex_colors() else None
    header, rows = _vertex_block(vertices, normals, colors)
    tri = np.asarray(mesh.triangles, dtype=np.int32).reshape(-1, 3)
    faces = np.empty(len(tri), dtype=[("n", "u1"), ("v", "<i4", (3,))])
    faces["n"] = 3
    faces["v"] = tri
    header += [f"element face {len(tri)}", "property list uchar int vertex_indices"]
    _write(Path(path), header, [rows.tobytes(), faces.tobytes()])


def _vertex_count(path: Path) -> int | None:
    """The vertex count in a PLY header, or None when the header can't be read as one."""
    try:
        with open(path, "rb") as f:
            head = f.read(4096)
    except OSError:
        return None
    for line in head.split(b"\n"):
        parts = line.split()
        if parts[:2] == [b"element", b"vertex"] and len(parts) == 3 and parts[2].isdigit():
            return int(parts[2])
        if line.strip() == b"end_header":
            break
    return None


def read_cloud(path: str | Path) -> Any:
    """``o3d.io.read_point_cloud``, with an empty file an empty cloud (open3d warns and fails on it)."""
    import open3d as o3d

    if _vertex_count(Path(path)) == 0:
        return o3d.geometry.PointCloud()
    # open3d's stubs ask for a PathLike; a str is what every open3d release takes.
    return o3d.io.read_point_cloud(str(path))  # type: ignore[arg-type]


def read_mesh(path: str | Path) -> Any:
    """``o3d.io.read_triangle_mesh``, with an empty file an empty mesh."""
    import open3d as o3d

    if _vertex_count(Path(path)) == 0:
        return o3d.geometry.TriangleMesh()
    return o3d.io.read_triangle_mesh(str(path))  # type: ignore[arg-type]  # as in read_cloud
