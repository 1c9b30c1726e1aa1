"""Whether a camera sees a point: signed distance to the frustum truncated by occluders, and δ.

The paper (Sec. IV-B, Fig. 4b) splits the view frustum into convex pieces against the frontier
faces and takes the signed distance to their union. The same set is the frustum minus the
*shadow* of every occluding face, where the shadow of a planar convex face seen from the camera
centre o is the convex pyramid bounded by the four planes through o and consecutive corners and
by the face's own plane (the far side of it). With sd_S the signed distance to a set S (negative
inside)::

    sd_visible(p) = max( sd_frustum(p), max_j −sd_shadow_j(p) )

is negative exactly where p is in the frustum and in no shadow, and positive elsewhere.

Every convex signed distance here is the **max-of-planes** value maxᵢ (nᵢ·p + bᵢ) with unit
outward normals. Inside a convex polyhedron this is the exact signed distance (minus the distance
to the nearest face); outside it is a lower bound that is exact wherever the nearest boundary
point lies on a face rather than an edge or a vertex (near an edge it is smaller, at most by a
factor 1/sin of the half-angle between the faces). It is continuous and piecewise linear in p and
in the camera pose; the error outside only changes how fast δ falls off far from the visible set,
not where it crosses ½.

Piecewise linear is not smooth: the best view of a point (deepest inside the frustum, clear of
every shadow) lies exactly where two planes tie, on a kink where a gradient-based optimizer stalls
(measured: the SQP stopped 3.5 % above SLSQP's optimum with its trust box collapsed). The planner
therefore replaces every max by the log-sum-exp :func:`smooth_max` of width w (1 cm by default,
``BeliefOptions.smoothing``), an upper bound of the max within w·log K; w = 0 is the exact
max-of-planes value.

The centring term ρ (the paper's ρ(xᵐ), the original's coefficients) is a quadratic in the pixel
offset from the principal point: ρ = w_u·(s·Δu)² + w_v·(s·Δv)² [m], with s = 0.01 and
(w_u, w_v) = (0.007, 0.01), ≈ 0.13 m at an image corner of a 640×480 image. The measurement
availability is δ = σ(−α·(sd + ρ)) with slope α [1/m].
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np
from numpy.typing import ArrayLike, NDArray
from scipy.special import expit

from occlugrasp_cli import checks
from occlugrasp_cli.belief.camera import CameraModel
from occlugrasp_cli.belief.errors import BeliefError
from occlugrasp_cli.frontiers import FrontierSet, OrientedBox

__all__ = [
    "OCCLUDER_MODES",
    "CentringTerm",
    "Occluders",
    "ShadowTerms",
    "box_arrays",
    "box_signed_distance",
    "centring_term",
    "frustum_signed_distance",
    "shadow_signed_distance",
    "shared_shadow_signed_distance",
    "smooth_max",
    "visibility",
    "visible_signed_distance",
]

OCCLUDER_MODES = ("boxes", "frontiers")
_EPS = 1e-12


def box_arrays(
    boxes: Sequence[OrientedBox],
) -> tuple[NDArray[np.float64], NDArray[np.float64], NDArray[np.float64]]:
    """Centres (K, 3) [m], axes (K, 3, 3) (as columns) and half extents (K, 3) [m] of K boxes."""
    return (
        np.array([b.centre for b in boxes], dtype=float).reshape(-1, 3),
        np.array([b.axes for b in boxes], dtype=float).reshape(-1, 3, 3),
        0.5 * np.array([b.extent for b in boxes], dtype=float).reshape(-1, 3),
    )


@dataclass(frozen=True, eq=False)
class Occluders:
    """Planar convex occluding faces (quadrilaterals) in the world frame, and the boxes they bound.

    Attributes:
        corners: (F, 4, 3) corners of each face in order around it [m].
        centres: (F, 3) mean of each face's corners [m].
        normals: (F, 3) unit normal of each face's plane (either side; the side facing the
            camera is chosen per pose).
        owner: (F,) index of the box a face belongs to, −1 for a face on its own.
        frontier: (F,) whether the face is its box's frontier face (the one facing the camera
            that extracted it).
        box_centres, box_axes, box_halves: (K, 3), (K, 3, 3) (axes as columns), (K, 3) half
            extents [m] of the K boxes.
    """

    corners: NDArray[np.float64]
    centres: NDArray[np.float64]
    normals: NDArray[np.float64]
    owner: NDArray[np.intp]
    frontier: NDArray[np.bool_]
    box_centres: NDArray[np.float64]
    box_axes: NDArray[np.float64]
    box_halves: NDArray[np.float64]

    @classmethod
    def from_corners(
        cls,
        corners: ArrayLike,
        owner: ArrayLike | None = None,
        frontier: ArrayLike | None = None,
        boxes: Sequence[OrientedBox] = (),
    ) -> Occluders:
        """Faces from their corners (F, 4, 3) [m]; degenerate faces (zero area) are dropped.

        Args:
            corners: the faces.
            owner: (F,) box of each face (−1: none); default none.
            frontier: (F,) frontier flags; default all True.
            boxes: the boxes ``owner`` indexes.
        """
        c = np.asarray(corners, dtype=float).reshape(-1, 4, 3)
        if not np.all(np.isfinite(c)):
            raise BeliefError("occluder corners must be finite")
        F = len(c)
        own = np.full(F, -1, dtype=np.intp) if owner is None else np.asarray(owner, dtype=np.intp).reshape(F)
        front = np.ones(F, dtype=bool) if frontier is None else np.asarray(frontier, dtype=bool).reshape(F)
        if np.any(own >= len(boxes)):
            raise BeliefError("occluder face owners must index the boxes given")
        normals = np.cross(c[:, 2] - c[:, 0], c[:, 3] - c[:, 1])  # diagonals: robust to ordering noise
        length = np.linalg.norm(normals, axis=1)
        keep = length > 1e-9
        out = cls(
            c[keep],
            c[keep].mean(axis=1),
            normals[keep] / length[keep, None],
            own[keep],
            front[keep],
            *box_arrays(boxes),
        )
        for a in out.__dict__.values():
            a.setflags(write=False)
        return out

    @classmethod
    def from_frontiers(cls, frontiers: FrontierSet, mode: str = "boxes") -> Occluders:
        """The occluders of a frontier set.

        Args:
            frontiers: what :func:`occlugrasp_cli.frontiers.extract_regions` found; its
                ``frontiers[i]`` is the face of ``boxes[i]`` toward the camera.
            mode: ``"frontiers"`` — each occluder's frontier face only (the paper's Π).
                ``"boxes"`` — all six faces of each occluder's box (the shadow of a convex box is
                the union of its faces' shadows), so that moving beside or below a frontier face
                does not see "through" the object; but for a point inside a box (a box fitted to a
                partial view can reach into the unknown space behind the object) that box counts
                with its frontier face only, see :meth:`active`.
        """
        checks.choice(mode, "occluder mode", OCCLUDER_MODES, BeliefError)
        if mode == "frontiers" or len(frontiers.boxes) != len(frontiers.frontiers):
            faces = [f.corners for f in frontiers.frontiers]
            return cls.from_corners(np.asarray(faces, dtype=float).reshape(-1, 4, 3))
        faces, owner, flags = [], [], []
        for i, (box, face) in enumerate(zip(frontiers.boxes, frontiers.frontiers, strict=True)):
            sides = box.faces()
            nearest = int(np.argmin([np.linalg.norm(centre - face.centre) for centre, _, _ in sides]))
            for j, (_, _, corners) in enumerate(sides):
                faces.append(corners)
                owner.append(i)
                flags.append(j == nearest)
        return cls.from_corners(
            np.asarray(faces, dtype=float).reshape(-1, 4, 3), owner, flags, frontiers.boxes
        )

    @property
    def n_faces(self) -> int:
        """Number F of faces."""
        return len(self.corners)

    def active(self, points: ArrayLike) -> NDArray[np.bool_]:
        """(P, F) whether face f occludes point p: all faces, except the non-frontier faces of a
        box that contains p (the box can't hide its own inside from every direction)."""
        pts = np.asarray(points, dtype=float).reshape(-1, 3)
        out = np.ones((len(pts), self.n_faces), dtype=bool)
        if len(self.box_centres) == 0:
            return out
        local = np.einsum("kxa,pkx->pka", self.box_axes, pts[:, None] - self.box_centres)
        inside = np.all(np.abs(local) <= self.box_halves, axis=-1)  # (P, K)
        owned = self.owner >= 0
        out[:, owned] &= ~(inside[:, self.owner[owned]] & ~self.frontier[owned])
        return out


def smooth_max(values: ArrayLike, width: float = 0.0, axis: int = -1) -> NDArray[np.float64]:
    """max along ``axis``, or its log-sum-exp smoothing w·log Σ exp(vᵢ/w) when ``width`` w > 0.

    The smoothed value lies in [max, max + w·log K] for K values (closer to max when one value
    leads by a few w); −inf entries are ignored (all −inf gives −inf).
    """
    v = np.asarray(values, dtype=float)
    top = np.max(v, axis=axis, keepdims=True)
    if width <= 0:
        return np.squeeze(top, axis=axis)
    finite = np.isfinite(top)
    safe = np.where(finite, top, 0.0)
    with np.errstate(invalid="ignore"):
        total = np.sum(np.exp((v - safe) / width), axis=axis, keepdims=True)
    out = np.where(finite, safe + width * np.log(np.where(finite, total, 1.0)), top)
    return np.squeeze(out, axis=axis)


def frustum_signed_distance(
    camera: CameraModel, points_camera: ArrayLike, width: float = 0.0
) -> NDArray[np.float64]:
    """Max-of-planes signed distance (...) [m] of camera-frame points (..., 3) to the view frustum
    (smoothed over ``width`` [m] by :func:`smooth_max` when > 0)."""
    normals, offsets = camera.frustum_planes
    p = np.asarray(points_camera, dtype=float)
    return smooth_max(p @ normals.T + offsets, width)


def shadow_signed_distance(
    points: ArrayLike,
    camera_positions: ArrayLike,
    occluders: Occluders,
    active: ArrayLike | None = None,
    width: float = 0.0,
) -> NDArray[np.float64]:
    """Max-of-planes signed distance of points to each face's shadow pyramid, seen from each camera.

    Args:
        points: (B, P, 3) or (P, 3) world points [m] (the same points for every camera).
        camera_positions: (B, 3) camera centres in the world [m].
        occluders: F faces.
        active: (P, F) faces that count for each point (:meth:`Occluders.active`); the others
            get +inf (never in their shadow). Default: all.
        width: smoothing of the max over the five planes [m] (:func:`smooth_max`); 0: exact.

    Returns:
        (B, P, F) [m], negative inside the shadow of face j seen from camera b.
    """
    o = np.asarray(camera_positions, dtype=float)
    B = len(o)
    p = np.broadcast_to(np.asarray(points, dtype=float), (B, *np.shape(points)[-2:]))
    F = occluders.n_faces
    if F == 0:
        return np.full((B, p.shape[1], 0), np.inf)
    edges = occluders.corners[None] - o[:, None, None]  # (B, F, 4, 3): camera → corner
    side = np.cross(edges, np.roll(edges, -1, axis=2))  # (B, F, 4, 3): planes through o and two corners
    side /= np.linalg.norm(side, axis=-1, keepdims=True) + _EPS
    to_centre = occluders.centres[None] - o[:, None]  # (B, F, 3)
    # Orient every side normal outward: the face centre is inside, so its distance is negative.
    sign = np.sign(np.einsum("bfkx,bfx->bfk", side, to_centre))
    side *= -np.where(sign == 0, 1.0, sign)[..., None]
    rel = p - o[:, None]  # (B, P, 3)
    side_distance = np.einsum("bfkx,bpx->bpfk", side, rel)  # (B, P, F, 4)
    # The face plane: inside (behind the face) is the side away from the camera.
    facing = np.sign(np.einsum("fx,bfx->bf", occluders.normals, -to_centre))  # +1: camera on +normal side
    facing = np.where(facing == 0, 1.0, facing)
    plane = np.einsum("fx,bpfx->bpf", occluders.normals, p[:, :, None] - occluders.centres[None, None])
    plane_distance = plane * facing[:, None, :]
    out = smooth_max(np.concatenate([side_distance, plane_distance[..., None]], axis=-1), width)
    if active is not None:
        out = np.where(np.asarray(active, dtype=bool), out, np.inf)
    return out


@dataclass(frozen=True, eq=False)
class ShadowTerms:
    """What :func:`shared_shadow_signed_distance` needs of F faces and P points, independent of
    the camera (:meth:`for_points`).

    The side plane of face f through the camera centre o and corners c_k, c_{k+1} has the normal
    n(o) = (c_k − o) × (c_{k+1} − o) = a + e × o (a = c_k × c_{k+1}, e = c_{k+1} − c_k): affine in
    o. Its sign toward the face centre m is n·(m − o) = a·m + o·(m × e − a), affine too, and the
    face plane's distance of a point does not depend on o at all; only n and its length are
    computed per camera.

    Attributes:
        points: (P, 3) [m].
        a: (3, F·4) a of every side plane, by component [m²].
        e: (3, F·4) e of every side plane, by component [m].
        orient_w, orient_b: (F·4, 3), (F·4,): n·(m − o) = o·orient_w + orient_b [m³].
        plane: (P, F) signed distance of each point to each face's plane, on its +normal side [m].
        facing_w, facing_b: (F, 3), (F,): the camera is on a face's +normal side when
            o·facing_w + facing_b > 0 [m].
        active: (P, F) the faces that count for each point (others: +inf).
    """

    points: NDArray[np.float64]
    a: NDArray[np.float64]
    e: NDArray[np.float64]
    orient_w: NDArray[np.float64]
    orient_b: NDArray[np.float64]
    plane: NDArray[np.float64]
    facing_w: NDArray[np.float64]
    facing_b: NDArray[np.float64]
    active: NDArray[np.bool_]

    @classmethod
    def for_points(
        cls, points: ArrayLike, occluders: Occluders, active: ArrayLike | None = None
    ) -> ShadowTerms:
        """The terms of world points (P, 3) [m] and the occluders' faces; ``active`` (P, F) as in
        :func:`shadow_signed_distance` (default all)."""
        p = np.asarray(points, dtype=float).reshape(-1, 3)
        c = occluders.corners  # (F, 4, 3)
        c1 = np.roll(c, -1, axis=1)
        a = np.cross(c, c1)
        e = c1 - c
        m = np.broadcast_to(occluders.centres[:, None], c.shape)
        orient_w = (np.cross(m, e) - a).reshape(-1, 3)
        orient_b = np.einsum("fkx,fkx->fk", a, m).reshape(-1)
        normals = occluders.normals
        plane = p @ normals.T - np.einsum("fx,fx->f", normals, occluders.centres)
        on = np.ones((len(p), len(c)), dtype=bool) if active is None else np.asarray(active, dtype=bool)
        return cls(
            p,
            np.ascontiguousarray(a.reshape(-1, 3).T),
            np.ascontiguousarray(e.reshape(-1, 3).T),
            orient_w,
            orient_b,
            plane,
            normals,
            -np.einsum("fx,fx->f", normals, occluders.centres),
            on.reshape(len(p), len(c)),
        )


def shared_shadow_signed_distance(
    terms: ShadowTerms, camera_positions: ArrayLike, width: float = 0.0
) -> NDArray[np.float64]:
    """:func:`shadow_signed_distance` of the same points seen from every camera, from the
    camera-independent :class:`ShadowTerms` (the same values to rounding, several times faster
    for the planner's few points and many cameras).

    Args:
        terms: the points and faces.
        camera_positions: (B, 3) camera centres [m].
        width: smoothing [m] (:func:`smooth_max`); 0: exact max-of-planes.

    Returns:
        (B, P, F) [m], negative inside the shadow of face f seen from camera b.
    """
    o = np.asarray(camera_positions, dtype=float).reshape(-1, 3)
    B, (P, F) = len(o), terms.plane.shape
    if F == 0:
        return np.full((B, P, 0), np.inf)
    # Elementwise products only: a BLAS matrix product with an inner dimension of 3 is slow and,
    # multithreaded on a loaded machine, slower still (measured 0.6 ms → 11 ms).
    ox, oy, oz = o[:, 0:1], o[:, 1:2], o[:, 2:3]
    a, e = terms.a, terms.e
    nx = a[0] + e[1] * oz - e[2] * oy  # n = a + e × o of every side plane (B, F·4)
    ny = a[1] + e[2] * ox - e[0] * oz
    nz = a[2] + e[0] * oy - e[1] * ox
    length = np.sqrt(nx * nx + ny * ny + nz * nz)
    length += _EPS
    w, b = terms.orient_w, terms.orient_b
    sign = np.sign(ox * w[:, 0] + oy * w[:, 1] + oz * w[:, 2] + b)
    # Outward: the face centre is inside (negative distance).
    scale = -np.where(sign == 0, 1.0, sign) / length  # (B, F·4)
    values = np.empty((B, P, F, 5))
    for i, (px, py, pz) in enumerate(terms.points):  # P is small (the regions)
        side = nx * (px - ox) + ny * (py - oy) + nz * (pz - oz)
        side *= scale
        values[:, i, :, :4] = side.reshape(B, F, 4)
    w, b = terms.facing_w, terms.facing_b
    facing = np.sign(ox * w[:, 0] + oy * w[:, 1] + oz * w[:, 2] + b)  # (B, F): +1 on the +normal side
    facing = np.where(facing == 0, 1.0, facing)
    values[..., 4] = terms.plane[None] * facing[:, None]  # (B, P, F)
    out = _smooth_max_finite(values, width)
    return np.where(terms.active, out, np.inf)


def _smooth_max_finite(values: NDArray[np.float64], width: float) -> NDArray[np.float64]:
    """:func:`smooth_max` along the last axis of finite values (fewer passes and temporaries)."""
    top = values.max(axis=-1)
    if width <= 0:
        return top
    v = values - top[..., None]
    v /= width
    np.exp(v, out=v)
    total = v.sum(axis=-1)
    np.log(total, out=total)
    total *= width
    total += top
    return total


def visible_signed_distance(
    camera: CameraModel,
    T_world_camera: ArrayLike,
    points: ArrayLike,
    occluders: Occluders,
    width: float = 0.0,
) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
    """Signed distance of world points to the frustum truncated by the occluders' shadows.

    Args:
        camera: the camera model (intrinsics, range).
        T_world_camera: (B, 4, 4) camera poses [m].
        points: (P, 3) world points [m].
        occluders: F faces.
        width: log-sum-exp smoothing of every max [m] (:func:`smooth_max`); 0: max-of-planes.

    Returns:
        (sd (B, P) [m], negative where visible; points in each camera frame (B, P, 3) [m]).
        Faces count per :meth:`Occluders.active`.
    """
    T = np.asarray(T_world_camera, dtype=float).reshape(-1, 4, 4)
    pts = np.asarray(points, dtype=float).reshape(-1, 3)
    R, o = T[:, :3, :3], T[:, :3, 3]
    points_camera = np.einsum("bji,bpj->bpi", R, pts[None] - o[:, None])
    sd = frustum_signed_distance(camera, points_camera, width)
    if occluders.n_faces:
        shadow = shadow_signed_distance(pts, o, occluders, occluders.active(pts), width)
        sd = smooth_max(np.concatenate([sd[..., None], -shadow], axis=-1), width)
    return sd, points_camera


@dataclass(frozen=True)
class CentringTerm:
    """ρ = w_u·(s·Δu)² + w_v·(s·Δv)² [m] from the pixel offset (Δu, Δv) to the principal point.

    Attributes:
        scale: s [1/px] (original: 0.01).
        weight_u: w_u [m] (original: 0.007).
        weight_v: w_v [m] (original: 0.01).
    """

    scale: float = 0.01
    weight_u: float = 0.007
    weight_v: float = 0.01

    def __post_init__(self) -> None:
        for name in ("scale", "weight_u", "weight_v"):
            checks.number(getattr(self, name), f"centring term {name}", BeliefError, ge=0)


def centring_term(
    camera: CameraModel, points_camera: ArrayLike, term: CentringTerm | None = None
) -> NDArray[np.float64]:
    """ρ (...) [m] of camera-frame points (..., 3) [m]; 0 on the principal axis, grows off it."""
    term = term or CentringTerm()
    i = camera.intrinsics
    pixels = camera.project(points_camera)
    du = term.scale * (pixels[..., 0] - i.cx)
    dv = term.scale * (pixels[..., 1] - i.cy)
    return term.weight_u * du * du + term.weight_v * dv * dv


def visibility(signed_distance: ArrayLike, rho: ArrayLike | float, slope: float) -> NDArray[np.float64]:
    """δ = σ(−α·(sd + ρ)) in (0, 1): ≈ 1 well inside the visible set, ≈ 0 outside.

    Args:
        signed_distance: (...) sd_visible [m].
        rho: (...) centring term [m] (0 to leave it out).
        slope: α [1/m]; ``inf`` gives the binary δ (1 where sd + ρ < 0, else 0).
    """
    x = np.asarray(signed_distance, dtype=float) + np.asarray(rho, dtype=float)
    if np.isinf(slope):
        return (x < 0).astype(float)
    return expit(-slope * x)


def box_signed_distance(
    points: NDArray[np.float64], boxes: tuple[NDArray[np.float64], ...]
) -> NDArray[np.float64]:
    """Exact signed distance (..., K) [m] of points (..., 3) to K oriented boxes (centres, axes, halves)."""
    centres, axes, halves = boxes
    local = np.einsum("kxa,...kx->...ka", axes, points[..., None, :] - centres)
    q = np.abs(local) - halves
    outside = np.linalg.norm(np.maximum(q, 0.0), axis=-1)
    inside = np.minimum(q.max(axis=-1), 0.0)
    return outside + inside
