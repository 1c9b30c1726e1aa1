"""Handle detection on synthetic partial views: cylinders on a table, and shapes that are not handles."""

from __future__ import annotations

import math

import numpy as np
import pytest

from occlugrasp_cli.errors import OcclugraspError
from occlugrasp_cli.grasping.handles import Handle, HandleError, HandleOptions, Shell, detect_handles

CAMERA = np.array([0.2, -0.1, 0.55])  # above and in front of the objects
SPACING = 0.002  # [m] between surface samples
NOISE = 0.001  # [m]


def _table(rng: np.random.Generator, centre: np.ndarray, half: float = 0.12) -> tuple[np.ndarray, np.ndarray]:
    g = np.arange(-half, half, SPACING)
    X, Y = np.meshgrid(g, g)
    pts = np.stack([X.ravel() + centre[0], Y.ravel() + centre[1], np.zeros(X.size)], axis=1)
    return pts, np.tile([0.0, 0.0, 1.0], (len(pts), 1))


def _visible(pts: np.ndarray, nrm: np.ndarray) -> np.ndarray:
    """Points whose outward normal faces the camera (a partial view)."""
    return np.einsum("ij,ij->i", nrm, CAMERA - pts) > 0


def _noisy(
    rng: np.random.Generator, parts: list[tuple[np.ndarray, np.ndarray]]
) -> tuple[np.ndarray, np.ndarray]:
    P = np.concatenate([p for p, _ in parts])
    N = np.concatenate([n for _, n in parts])
    return P + rng.normal(0.0, NOISE, P.shape), N


def standing_cylinder(
    rng: np.random.Generator, radius: float, length: float = 0.12, foot=(0.6, 0.0)
) -> tuple[np.ndarray, np.ndarray]:
    """The camera-facing half of a vertical cylinder standing on a table, with 1 mm noise."""
    n_ang = int(2 * math.pi * radius / SPACING)
    th, z = np.meshgrid(np.linspace(0, 2 * math.pi, n_ang, endpoint=False), np.arange(0.0, length, SPACING))
    th, z = th.ravel(), z.ravel()
    nrm = np.stack([np.cos(th), np.sin(th), np.zeros_like(th)], axis=1)
    pts = np.stack([foot[0] + radius * np.cos(th), foot[1] + radius * np.sin(th), z], axis=1)
    vis = _visible(pts, nrm)
    table, tn = _table(rng, np.array([foot[0], foot[1], 0.0]))
    outside = np.hypot(table[:, 0] - foot[0], table[:, 1] - foot[1]) > radius
    return _noisy(rng, [(pts[vis], nrm[vis]), (table[outside], tn[outside])])


def plane(rng: np.random.Generator) -> tuple[np.ndarray, np.ndarray]:
    return _noisy(rng, [_table(rng, np.array([0.6, 0.0, 0.0]), half=0.15)])


def sphere_on_table(rng: np.random.Generator, radius: float = 0.05) -> tuple[np.ndarray, np.ndarray]:
    n = int(4 * math.pi * radius**2 / SPACING**2)
    d = rng.normal(size=(n, 3))
    d /= np.linalg.norm(d, axis=1, keepdims=True)
    centre = np.array([0.6, 0.0, radius])
    pts = centre + radius * d
    vis = _visible(pts, d)
    table, tn = _table(rng, centre)
    return _noisy(rng, [(pts[vis], d[vis]), (table, tn)])


def box_on_table(rng: np.random.Generator, size=(0.08, 0.12, 0.15)) -> tuple[np.ndarray, np.ndarray]:
    """The visible faces (and so the edges between them) of a box standing on a table."""
    lo = np.array([0.6 - size[0] / 2, -size[1] / 2, 0.0])
    hi = lo + np.array(size)
    parts = []
    for axis in range(3):
        for side, value in ((-1.0, lo[axis]), (1.0, hi[axis])):
            if axis == 2 and side < 0:
                continue  # the bottom stands on the table
            a, b = [k for k in range(3) if k != axis]
            ga = np.arange(lo[a], hi[a], SPACING)
            gb = np.arange(lo[b], hi[b], SPACING)
            A, B = np.meshgrid(ga, gb)
            pts = np.zeros((A.size, 3))
            pts[:, a], pts[:, b], pts[:, axis] = A.ravel(), B.ravel(), value
            nrm = np.zeros_like(pts)
            nrm[:, axis] = side
            vis = _visible(pts, nrm)
            parts.append((pts[vis], nrm[vis]))
    table, tn = _table(rng, np.array([0.6, 0.0, 0.0]), half=0.15)
    inside = np.all((table[:, :2] > lo[:2]) & (table[:, :2] < hi[:2]), axis=1)
    parts.append((table[~inside], tn[~inside]))
    return _noisy(rng, parts)


def rounded_edge_strip(rng: np.random.Generator, radius: float = 0.02, span: float = math.radians(75)):
    """What a TSDF makes of a box's vertical edge seen only along its silhouette: a strip of a
    cylinder of ``radius`` spanning ``span`` [rad] around its axis, 12 cm tall, faces unseen."""
    th, z = np.meshgrid(np.arange(0.0, span, SPACING / radius) - span / 2, np.arange(0.05, 0.17, SPACING))
    th, z = th.ravel(), z.ravel()
    nrm = np.stack([np.cos(th), np.sin(th), np.zeros_like(th)], axis=1)
    pts = np.stack([0.6 + radius * nrm[:, 0], radius * nrm[:, 1], z], axis=1)
    return pts + rng.normal(0.0, NOISE, pts.shape), nrm


def test_a_strip_seen_less_than_a_third_of_the_way_round_is_not_a_handle() -> None:
    # The arc test alone rejects it: without it the same strip is a 2 cm "handle".
    P, N = rounded_edge_strip(np.random.default_rng(0))
    det = detect_handles(P, N, rng=np.random.default_rng(0))
    assert not det.found and "no handle" in det.reason
    loose = detect_handles(P, N, HandleOptions(min_arc=0.0), rng=np.random.default_rng(0))
    assert loose.found
    assert abs(loose.handles[0].radius - 0.02) < 0.004


def outside_box_behind(X: np.ndarray) -> np.ndarray:
    """Observed free space around ``rounded_edge_strip``'s box: everything but its body, which
    fills x < 0.61 (behind the rounded edge at x ≈ 0.62) for |y| < 10 cm, 0 < z < 20 cm."""
    inside = (X[:, 0] < 0.61) & (np.abs(X[:, 1]) < 0.1) & (X[:, 2] > 0.0) & (X[:, 2] < 0.2)
    return ~inside


def outside_cylinder(radius: float):
    """Observed free space around a vertical cylinder of ``radius`` on the axis x = 0.6, y = 0."""

    def is_free(X: np.ndarray) -> np.ndarray:
        return np.hypot(X[:, 0] - 0.6, X[:, 1]) > radius

    return is_free


def test_a_rounded_box_edge_is_no_handle_when_the_map_shows_the_box_behind_it() -> None:
    # With a free-space lookup the arc test is off (mapped_min_arc = 0): the strip passes every
    # shell test, and only the unobserved box body behind it rejects it.
    P, N = rounded_edge_strip(np.random.default_rng(0))
    calls: list[tuple[int, ...]] = []

    def is_free(X: np.ndarray) -> np.ndarray:
        calls.append(X.shape)
        return outside_box_behind(X)

    det = detect_handles(P, N, rng=np.random.default_rng(0), is_free=is_free)
    assert not det.found and "no handle" in det.reason
    assert calls and all(len(c) == 2 and c[1] == 3 for c in calls)
    assert det.shells  # the shells passed: the veto is the handle's, not the shells'
    no_test = HandleOptions(min_free_behind=0.0)
    assert detect_handles(P, N, no_test, rng=np.random.default_rng(0), is_free=is_free).found


def test_a_cylinder_seen_a_quarter_round_is_a_handle_with_free_space_behind_it() -> None:
    # What steep views past an occluder show of a 3 cm can: 80° of its side. The arc test alone (no map) refuses
    # it; the map's free space behind it accepts it.
    P, N = rounded_edge_strip(np.random.default_rng(1), radius=0.03, span=math.radians(80))
    assert not detect_handles(P, N, rng=np.random.default_rng(0)).found
    det = detect_handles(P, N, rng=np.random.default_rng(0), is_free=outside_cylinder(0.03))
    assert det.found, det.reason
    assert abs(det.handles[0].radius - 0.03) < 0.004
    assert abs(det.handles[0].axis[2]) > math.cos(math.radians(10))
    # Nothing observed free behind it (one view, its shadow unknown): not a handle.
    blind = detect_handles(P, N, rng=np.random.default_rng(0), is_free=lambda X: np.zeros(len(X), dtype=bool))
    assert not blind.found


def test_a_vetoed_hypothesis_does_not_use_up_a_run() -> None:
    # runs = 1: the box edge (more points, so tried first or not) must not take the only run.
    rng = np.random.default_rng(2)
    P1, N1 = rounded_edge_strip(rng)
    P2, N2 = standing_cylinder(rng, 0.02, foot=(0.6, 0.3))
    inside_cyl = outside_cylinder(0.02)

    def is_free(X: np.ndarray) -> np.ndarray:
        return outside_box_behind(X) & inside_cyl(X - np.array([0.0, 0.3, 0.0]))

    det = detect_handles(
        np.vstack([P1, P2]),
        np.vstack([N1, N2]),
        HandleOptions(runs=1),
        np.random.default_rng(0),
        is_free=is_free,
    )
    assert len(det.handles) == 1
    assert abs(det.handles[0].centre[1] - 0.3) < 0.02


@pytest.mark.parametrize("radius", [0.015, 0.02, 0.03])
@pytest.mark.parametrize("with_normals", [True, False])
def test_standing_cylinder_gives_one_handle(radius: float, with_normals: bool) -> None:
    P, N = standing_cylinder(np.random.default_rng(3), radius)
    det = detect_handles(P, N if with_normals else None, rng=np.random.default_rng(0))
    assert det.found, det.reason
    assert det.reason == ""
    assert len(det.handles) == 1
    h = det.handles[0]
    assert isinstance(h, Handle)
    assert h.id == "h0"
    assert math.degrees(math.acos(min(1.0, abs(h.axis[2])))) < 10.0
    assert h.axis[2] > 0  # pointing up
    assert np.linalg.norm(h.axis) == pytest.approx(1.0)
    assert abs(h.radius - radius) < 0.005
    assert np.linalg.norm(h.centre - [0.6, 0.0, 0.06]) < 0.02
    assert 0.06 < h.length < 0.16
    assert h.inliers >= 4 and len(h.shells) == h.inliers
    assert all(isinstance(s, Shell) for s in h.shells)
    # Shell normals point outward, toward the visible side.
    for s in h.shells[:10]:
        out = s.centre - np.array([0.6, 0.0, s.centre[2]])
        assert abs(s.radius - radius) < 0.006
        assert np.linalg.norm(s.normal) == pytest.approx(1.0)
        assert np.hypot(*out[:2]) < 0.01  # shell centres on the true axis
    d = h.to_dict()
    assert d["id"] == "h0" and d["inliers"] == h.inliers and len(d["shells"]) == h.inliers
    assert set(det.counts) >= {"samples", "quadric-passed", "circle-passed", "shells", "handles"}
    assert det.counts["handles"] == 1
    assert det.counts["samples"] >= det.counts["quadric-passed"] >= det.counts["circle-passed"]
    assert det.counts["circle-passed"] >= det.counts["shells"] >= h.inliers
    assert {"sample", "quadric", "circle", "clearance", "handles", "total"} <= set(det.seconds)


def test_two_cylinders_give_two_handles_sorted_by_inliers() -> None:
    rng = np.random.default_rng(5)
    P1, N1 = standing_cylinder(rng, 0.03, foot=(0.6, 0.0))
    P2, N2 = standing_cylinder(rng, 0.015, foot=(0.6, 0.2))
    det = detect_handles(np.vstack([P1, P2]), np.vstack([N1, N2]), rng=np.random.default_rng(1))
    assert [h.id for h in det.handles] == ["h0", "h1"]
    assert det.handles[0].inliers >= det.handles[1].inliers
    feet = sorted((round(float(h.centre[1]), 1), round(h.radius, 2)) for h in det.handles)
    assert feet == [(0.0, 0.03), (0.2, 0.01)] or feet == [(0.0, 0.03), (0.2, 0.02)]


def test_a_cylinder_longer_than_any_objects_handle_is_no_handle() -> None:
    # A shelf board's front edge between its walls looks like a 46 cm "handle" in a loop's map.
    P, N = standing_cylinder(np.random.default_rng(3), 0.02, length=0.46)
    long = detect_handles(P, N, rng=np.random.default_rng(0))
    assert not long.found and long.handles == ()
    assert detect_handles(P, N, HandleOptions(max_length=0.6), rng=np.random.default_rng(0)).found


@pytest.mark.parametrize(
    "make",
    [plane, sphere_on_table, box_on_table, lambda rng: standing_cylinder(rng, 0.06)],
    ids=["plane", "sphere r=5cm", "box edges", "cylinder r=6cm (too wide)"],
)
def test_not_a_handle(make) -> None:
    P, N = make(np.random.default_rng(4))
    det = detect_handles(P, N, rng=np.random.default_rng(0))
    assert not det.found
    assert det.handles == ()
    assert "no handle" in det.reason
    assert det.counts["handles"] == 0


def test_too_wide_cylinder_is_found_when_the_hand_is_wider() -> None:
    # The same 6 cm cylinder passes once the gripper could hold it (and the neighbourhood spans
    # enough of its arc): the refusal above is the max_radius limit, not blindness to the cylinder.
    P, N = standing_cylinder(np.random.default_rng(4), 0.06)
    opts = HandleOptions(
        target_radius=0.06, radius_error=0.02, max_radius=0.08, neighbourhood_radius=0.05, max_neighbours=256
    )
    det = detect_handles(P, N, opts, rng=np.random.default_rng(0))
    assert det.found, det.reason
    assert abs(det.handles[0].radius - 0.06) < 0.005


def test_same_seed_same_handles_other_seed_other_samples() -> None:
    P, N = standing_cylinder(np.random.default_rng(7), 0.02)
    a = detect_handles(P, N, rng=np.random.default_rng(11))
    b = detect_handles(P, N, rng=np.random.default_rng(11))
    c = detect_handles(P, N)  # rng=None is a fixed seed too
    d = detect_handles(P, N)
    assert [h.to_dict() for h in a.handles] == [h.to_dict() for h in b.handles]
    assert [h.to_dict() for h in c.handles] == [h.to_dict() for h in d.handles]
    assert a.counts == b.counts
    e = detect_handles(P, N, rng=np.random.default_rng(12))
    assert e.found
    assert [s.centre.tolist() for s in e.shells] != [s.centre.tolist() for s in a.shells]


@pytest.mark.parametrize(
    ("points", "phrase"),
    [
        (np.zeros((0, 3)), "no surface points"),
        (np.zeros(0), "no surface points"),
        (np.full((20, 3), np.nan), "no surface points"),
        (np.random.default_rng(0).normal(size=(5, 3)), "only 5 surface points"),
        (np.random.default_rng(0).uniform(-5, 5, size=(200, 3)), "too sparse"),
    ],
)
def test_empty_or_tiny_cloud_is_not_an_error(points: np.ndarray, phrase: str) -> None:
    det = detect_handles(points)
    assert not det.found
    assert phrase in det.reason
    assert det.handles == () and det.shells == ()


def test_malformed_arrays_raise() -> None:
    with pytest.raises(HandleError, match=r"\(N, 3\)"):
        detect_handles(np.zeros((10, 2)))
    with pytest.raises(HandleError, match="normals have shape"):
        detect_handles(np.zeros((10, 3)), np.zeros((9, 3)))


@pytest.mark.parametrize(
    ("changes", "field"),
    [
        ({"target_radius": 0.0}, "target_radius"),
        ({"radius_error": -0.01}, "radius_error"),
        ({"handle_gap": float("nan")}, "handle_gap"),
        ({"neighbourhood_radius": 0.0}, "neighbourhood_radius"),
        ({"alignment_dist": -1.0}, "alignment_dist"),
        ({"radius_error": 0.035}, "r* - e"),  # r* − e = 0
        ({"radius_error": 0.05}, "r* - e"),
        ({"max_radius": 0.01}, "max_radius"),  # not above r* − e = 0.01
        ({"max_radius": 0.005}, "max_radius"),
        ({"alignment_orient": 1.5}, "alignment_orient"),
        ({"runs": 0}, "runs"),
        ({"min_inliers": 0}, "min_inliers"),
        ({"samples": 0}, "samples"),
        ({"samples": 2.5}, "samples"),
        ({"min_neighbours": 2}, "min_neighbours"),
        ({"max_fit_points": 5}, "max_fit_points"),
        ({"thin_voxel": -0.001}, "thin_voxel"),
        ({"flat_normals": -0.001}, "flat_normals"),
        ({"flat_normals": 1.0}, "flat_normals"),
        ({"convex_only": 1}, "convex_only"),
        ({"min_shell_radius": 0.04}, "min_shell_radius"),  # not below max_radius
        ({"min_shell_radius": 0.0}, "min_shell_radius"),
        ({"min_arc": -0.1}, "min_arc"),
        ({"min_arc": 7.0}, "min_arc"),
        ({"mapped_min_arc": -1.0}, "mapped_min_arc"),
        ({"min_free_behind": 1.5}, "min_free_behind"),
        ({"min_free_behind": -0.1}, "min_free_behind"),
        ({"behind_depth": 0.0}, "behind_depth"),
        ({"max_length": 0.05}, "max_length"),  # not above min_length
        ({"max_length": -1.0}, "max_length"),
    ],
)
def test_options_refuse_impossible_values(changes: dict, field: str) -> None:
    with pytest.raises(HandleError, match=field.replace("*", r"\*")) as err:
        HandleOptions(**changes)
    assert isinstance(err.value, OcclugraspError)
    assert err.value.exit_code == 2
    assert "must be" in str(err.value)  # the one error style: "<option> must be <valid>, got <value>"


def test_default_options_are_the_papers_where_not_justified() -> None:
    o = HandleOptions()
    assert (o.target_radius, o.radius_error, o.runs, o.min_inliers) == (0.035, 0.025, 5, 4)
    assert (o.alignment_dist, o.alignment_orient, o.alignment_radius) == (0.005, 0.3, 0.003)
    assert (o.samples, o.neighbourhood_radius, o.min_neighbours, o.max_radius) == (5000, 0.025, 10, 0.04)
    assert HandleOptions(thin_voxel=0.0).thin_voxel == 0.0  # 0 = keep every point
    assert HandleOptions(min_arc=0.0).min_arc == 0.0  # 0 = no arc test
    assert HandleOptions(min_free_behind=0.0).min_free_behind == 0.0  # 0 = no free-space test


def test_focus_searches_only_near_its_points_at_the_usual_density() -> None:
    rng = np.random.default_rng(4)
    P1, N1 = standing_cylinder(rng, 0.02, foot=(0.6, 0.0))
    P2, N2 = standing_cylinder(rng, 0.02, foot=(0.6, 0.4))
    P, N = np.vstack([P1, P2]), np.vstack([N1, N2])
    both = detect_handles(P, N, rng=np.random.default_rng(0))
    assert sorted(round(h.centre[1], 1) for h in both.handles) == [0.0, 0.4]
    one = detect_handles(P, N, rng=np.random.default_rng(0), focus=(np.array([[0.6, 0.4, 0.06]]), 0.15))
    assert [round(h.centre[1], 1) for h in one.handles] == [0.4]
    # Samples in proportion to the focused share of the (thinned) cloud, not all of them there.
    assert 0.2 * both.counts["samples"] < one.counts["samples"] < 0.8 * both.counts["samples"]
    none = detect_handles(P, N, rng=np.random.default_rng(0), focus=(np.zeros((0, 3)), 0.1))
    assert not none.found and "focus" in none.reason


def test_flat_neighbourhoods_are_skipped_with_the_same_handles() -> None:
    # The table's normals all agree: its samples get no quadric; the cylinder's are fitted as before.
    P, N = standing_cylinder(np.random.default_rng(3), 0.02)
    skip = detect_handles(P, N, rng=np.random.default_rng(0))
    fit_all = detect_handles(P, N, HandleOptions(flat_normals=0.0), rng=np.random.default_rng(0))
    assert skip.found and fit_all.found
    assert 0 < skip.counts["flat"] < skip.counts["neighbourhoods"]
    assert fit_all.counts["flat"] == 0
    assert [h.to_dict() for h in skip.handles] == [h.to_dict() for h in fit_all.handles]
    assert [x.to_dict() for x in skip.shells] == [x.to_dict() for x in fit_all.shells]
    # Without normals nothing is known to be flat: every neighbourhood is fitted.
    assert detect_handles(P, None, rng=np.random.default_rng(0)).counts["flat"] == 0


def test_a_cloud_of_flat_neighbourhoods_only_says_so() -> None:
    P, N = plane(np.random.default_rng(4))
    det = detect_handles(P, N, rng=np.random.default_rng(0))
    assert not det.found and det.handles == ()
    assert det.counts["flat"] == det.counts["neighbourhoods"] > 0
    assert "flat, not fitted" in det.reason and "no handle" in det.reason
