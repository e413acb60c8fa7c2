"""spec.geometry against brute force: dense boundary sampling, exact rotations, property tests."""
from __future__ import annotations

import dataclasses
import json
import pickle

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from scipy.spatial import ConvexHull

from spec.errors import GeometryError, MtlplanError
from spec.geometry import Polytope


def random_convex_vertices(seed: int) -> np.ndarray:
    """Counter-clockwise vertices of the convex hull of 12 random points (a random convex polygon)."""
    rng = np.random.default_rng(seed)
    points = rng.uniform(-3, 3, size=(12, 2)) * rng.uniform(0.3, 2, size=2) + rng.uniform(-5, 5, size=2)
    return points[ConvexHull(points).vertices]


def sample_edges(vertices: np.ndarray, per_edge: int) -> np.ndarray:
    """Dense points on the boundary of the polygon with these vertices."""
    t = np.linspace(0, 1, per_edge, endpoint=False)[:, None]
    ends = np.roll(vertices, -1, axis=0)
    return np.vstack([v + t * (w - v) for v, w in zip(vertices, ends)])


def inside_ccw_polygon(vertices: np.ndarray, points: np.ndarray) -> np.ndarray:
    """Point-in-convex-polygon from the vertices alone: left of (or on) every edge."""
    edges = np.roll(vertices, -1, axis=0) - vertices
    rel = points[:, None, :] - vertices[None]
    cross = edges[None, :, 0] * rel[..., 1] - edges[None, :, 1] * rel[..., 0]
    return (cross >= 0).all(axis=1)


def brute_signed_distance(boundary: np.ndarray, inside: np.ndarray, points: np.ndarray) -> np.ndarray:
    """+-(distance to the nearest boundary sample): depth inside, minus distance outside."""
    dist = np.sqrt(((points[:, None, :] - boundary[None]) ** 2).sum(-1)).min(axis=1)
    return np.where(inside, dist, -dist)


def assert_on_boundary_and_nearest(poly: Polytope, points: np.ndarray) -> None:
    """The closest boundary point lies on the boundary and is exactly |Dist| away."""
    closest = poly.closest_boundary_point(points)
    np.testing.assert_allclose(poly.signed_distance(closest), 0.0, atol=1e-9)
    np.testing.assert_allclose(
        np.linalg.norm(points - closest, axis=1), np.abs(poly.signed_distance(points)), atol=1e-9
    )


# ----------------------------------------------------------------------------- brute force


def test_box_2d_matches_boundary_sampling() -> None:
    box = Polytope.box([-3, -2], [1, 3])
    corners = np.array([[-3, -2], [1, -2], [1, 3], [-3, 3]], float)
    boundary = sample_edges(corners, 1500)
    gx, gy = np.meshgrid(np.linspace(-6, 4, 23), np.linspace(-5, 6, 21))
    points = np.column_stack([gx.ravel(), gy.ravel()])
    expected = brute_signed_distance(boundary, inside_ccw_polygon(corners, points), points)
    np.testing.assert_allclose(box.signed_distance(points), expected, atol=5 / 1500)
    assert_on_boundary_and_nearest(box, points)


@pytest.mark.parametrize("seed", range(6))
def test_random_polygon_matches_boundary_sampling(seed: int) -> None:
    vertices = random_convex_vertices(seed)
    poly = Polytope.polygon(vertices)
    per_edge = 3000
    boundary = sample_edges(vertices, per_edge)
    longest = np.linalg.norm(np.roll(vertices, -1, axis=0) - vertices, axis=1).max()
    rng = np.random.default_rng(100 + seed)
    lo, hi = vertices.min(axis=0) - 3, vertices.max(axis=0) + 3
    points = rng.uniform(lo, hi, size=(300, 2))
    expected = brute_signed_distance(boundary, inside_ccw_polygon(vertices, points), points)
    np.testing.assert_allclose(poly.signed_distance(points), expected, atol=longest / per_edge)
    assert_on_boundary_and_nearest(poly, points)


def test_box_3d_matches_face_sampling() -> None:
    lo, hi = np.array([-1.0, 0.0, 2.0]), np.array([2.0, 1.5, 3.0])
    box = Polytope.box(lo, hi)
    grid = np.linspace(0, 1, 121)
    u, v = [g.ravel() for g in np.meshgrid(grid, grid)]
    faces = []
    for axis in range(3):
        others = [k for k in range(3) if k != axis]
        for value in (lo[axis], hi[axis]):
            face = np.empty((u.size, 3))
            face[:, axis] = value
            face[:, others[0]] = lo[others[0]] + u * (hi - lo)[others[0]]
            face[:, others[1]] = lo[others[1]] + v * (hi - lo)[others[1]]
            faces.append(face)
    boundary = np.vstack(faces)
    points = np.random.default_rng(7).uniform(lo - 2, hi + 2, size=(80, 3))
    inside = ((points >= lo) & (points <= hi)).all(axis=1)
    step = (hi - lo).max() / 120
    np.testing.assert_allclose(
        box.signed_distance(points), brute_signed_distance(boundary, inside, points), atol=step
    )
    assert_on_boundary_and_nearest(box, points)


def test_product_prism_matches_sampling() -> None:
    """Polygon x interval: boundary = lateral faces (edges x [lo, hi]) and the two caps."""
    vertices = random_convex_vertices(3)
    prism = Polytope.product([Polytope.polygon(vertices), Polytope.box([0.0], [2.0])])
    assert prism.dim == 3 and len(prism.blocks) == 2
    rim = sample_edges(vertices, 200)
    heights = np.linspace(0, 2, 61)
    lateral = np.column_stack([np.repeat(rim, heights.size, axis=0), np.tile(heights, len(rim))])
    lo, hi = vertices.min(axis=0), vertices.max(axis=0)
    gx, gy = np.meshgrid(np.linspace(lo[0], hi[0], 100), np.linspace(lo[1], hi[1], 100))
    grid = np.column_stack([gx.ravel(), gy.ravel()])
    cap = grid[inside_ccw_polygon(vertices, grid)]
    caps = np.vstack([np.column_stack([cap, np.full(len(cap), z)]) for z in (0.0, 2.0)])
    boundary = np.vstack([lateral, caps])
    rng = np.random.default_rng(11)
    points = np.column_stack([rng.uniform(lo - 2, hi + 2, size=(60, 2)), rng.uniform(-1.5, 3.5, 60)])
    inside = inside_ccw_polygon(vertices, points[:, :2]) & (points[:, 2] >= 0) & (points[:, 2] <= 2)
    spacing = max((hi - lo).max() / 99, np.linalg.norm(np.roll(vertices, -1, 0) - vertices, axis=1).max() / 200, 2 / 60)
    np.testing.assert_allclose(
        prism.signed_distance(points), brute_signed_distance(boundary, inside, points), atol=spacing
    )
    assert_on_boundary_and_nearest(prism, points)


def test_product_blocks_agree_with_general_projection() -> None:
    """Block-wise distances of a 4-D product equal the general least-distance projection of its (A, b)."""
    joint = Polytope.product([Polytope.polygon(random_convex_vertices(1)), Polytope.polygon(random_convex_vertices(2))])
    plain = Polytope.from_dict(joint.to_dict())
    assert len(plain.blocks) == 1
    points = np.random.default_rng(5).uniform(-9, 9, size=(60, 4))
    np.testing.assert_allclose(joint.signed_distance(points), plain.signed_distance(points), atol=1e-9)
    np.testing.assert_allclose(joint.closest_boundary_point(points), plain.closest_boundary_point(points), atol=1e-8)
    part_a, part_b = joint.blocks
    outside = (part_a.signed_distance(points[:, :2]) < 0) & (part_b.signed_distance(points[:, 2:]) < 0)
    expected = -np.hypot(part_a.signed_distance(points[outside, :2]), part_b.signed_distance(points[outside, 2:]))
    np.testing.assert_allclose(joint.signed_distance(points[outside]), expected, atol=1e-12)


def test_product_of_products_is_flat_and_keeps_operations_blockwise() -> None:
    a, b, c = Polytope.box([0, 0], [1, 1]), Polytope.polygon([(0, 0), (2, 0), (0, 2)]), Polytope.box([5], [6])
    joint = Polytope.product([Polytope.product([a, b]), c])
    assert [p.dim for p in joint.blocks] == [2, 2, 1]
    moved = joint.translate([1, 1, 2, 2, 3]).shrink(0.1).bloat(0.05)
    assert [p.dim for p in moved.blocks] == [2, 2, 1]
    points = np.random.default_rng(2).uniform(-2, 8, size=(40, 5))
    reference = Polytope(moved.A, moved.b)
    np.testing.assert_allclose(moved.signed_distance(points), reference.signed_distance(points), atol=1e-9)
    np.testing.assert_allclose(moved.center, joint.center + [1, 1, 2, 2, 3])
    assert moved.inradius == pytest.approx(joint.inradius - 0.05)
    assert Polytope.product([a]) is a


@pytest.mark.parametrize("seed", range(3))
def test_rotated_cube_general_projection_is_exact(seed: int) -> None:
    """A rotated 3-D box goes through the general (least-distance) path; compare in the box frame."""
    rng = np.random.default_rng(seed)
    rotation, _ = np.linalg.qr(rng.normal(size=(3, 3)))
    box = Polytope.box([-1, -0.5, 0], [1, 0.5, 3])
    rotated = Polytope(box.A @ rotation.T, box.b)
    assert rotated._box is None and rotated.dim == 3
    points = rng.uniform(-4, 5, size=(50, 3))
    in_box_frame = points @ rotation
    np.testing.assert_allclose(rotated.signed_distance(points), box.signed_distance(in_box_frame), atol=1e-9)
    np.testing.assert_allclose(
        rotated.closest_boundary_point(points), box.closest_boundary_point(in_box_frame) @ rotation.T, atol=1e-9
    )


def test_general_3d_hull_matches_facet_sampling() -> None:
    hull = ConvexHull(np.random.default_rng(4).normal(size=(10, 3)))
    poly = Polytope(hull.equations[:, :3], -hull.equations[:, 3])
    grid = np.linspace(0, 1, 90)
    u, v = [g.ravel() for g in np.meshgrid(grid, grid)]
    keep = u + v <= 1
    weights = np.column_stack([1 - u[keep] - v[keep], u[keep], v[keep]])
    boundary = np.vstack([weights @ hull.points[simplex] for simplex in hull.simplices])
    points = np.random.default_rng(8).uniform(-3, 3, size=(40, 3))
    inside = (points @ hull.equations[:, :3].T + hull.equations[:, 3] <= 0).all(axis=1)
    longest = max(np.linalg.norm(hull.points[s] - np.roll(hull.points[s], 1, 0), axis=1).max() for s in hull.simplices)
    np.testing.assert_allclose(
        poly.signed_distance(points), brute_signed_distance(boundary, inside, points), atol=longest / 89
    )
    assert_on_boundary_and_nearest(poly, points)


def test_halfspaces_with_redundant_rows_equal_their_polygon() -> None:
    vertices = random_convex_vertices(9)
    poly = Polytope.polygon(vertices)
    redundant = np.array([[1.0, 1.0], [-2.0, 0.5], [1.0, 1.0]])
    extra_b = np.abs(redundant @ vertices.T).max(axis=1) * np.array([1.0, 1.0, 1.5]) + 1.0
    noisy = Polytope(np.vstack([poly.A, redundant, poly.A[:1] * 3]), np.r_[poly.b, extra_b, poly.b[:1] * 3])
    np.testing.assert_allclose(noisy.vertices(), poly.vertices(), atol=1e-9)
    points = np.random.default_rng(1).uniform(-10, 10, size=(100, 2))
    np.testing.assert_allclose(noisy.signed_distance(points), poly.signed_distance(points), atol=1e-12)


def test_rows_are_normalised_and_box_values() -> None:
    poly = Polytope([[2.0, 0.0], [0.0, 3.0], [-4.0, 0.0], [0.0, -0.5]], [2.0, 3.0, 0.0, 0.0])
    np.testing.assert_allclose(np.linalg.norm(poly.A, axis=1), 1.0)
    np.testing.assert_allclose(poly.b, [1, 1, 0, 0])
    np.testing.assert_allclose(poly.center, [0.5, 0.5])
    assert poly.inradius == pytest.approx(0.5)
    assert poly.signed_distance([0.5, 0.25]) == pytest.approx(0.25)
    assert poly.signed_distance([4.0, 5.0]) == pytest.approx(-5.0)
    assert isinstance(poly.signed_distance([4.0, 5.0]), float)
    assert poly.signed_distance(np.zeros((0, 2))).shape == (0,)
    assert poly.closest_boundary_point(np.zeros((0, 2))).shape == (0, 2)
    assert poly.contains([1.0, 1.0]) is True and poly.contains([1.01, 0.5]) is False
    assert poly.contains([1.01, 0.5], tol=0.02) is True
    np.testing.assert_allclose(poly.closest_boundary_point([0.5, 0.25]), [0.5, 0.0])
    np.testing.assert_allclose(poly.vertices(), [[0, 0], [1, 0], [1, 1], [0, 1]])


def test_polygon_either_orientation_collinear_and_duplicate_points() -> None:
    ccw = [(0, 0), (2, 0), (2, 1), (0, 1)]
    messy = [(0, 1), (1, 1), (2, 1), (2, 1), (2, 0.5), (2, 0), (0, 0), (0, 0)]  # clockwise
    a, b = Polytope.polygon(ccw), Polytope.polygon(messy)
    np.testing.assert_allclose(a.vertices(), b.vertices())
    np.testing.assert_allclose(b.vertices(), ccw)
    hexagon = [(np.cos(t), np.sin(t)) for t in np.linspace(0, 2 * np.pi, 7)[:-1]]
    np.testing.assert_allclose(Polytope.polygon(hexagon[::-1]).vertices(), np.roll(hexagon, -4, axis=0), atol=1e-12)


def test_dict_roundtrip_through_json() -> None:
    poly = Polytope.polygon(random_convex_vertices(0)).translate([1, -2])
    data = json.loads(json.dumps(poly.to_dict()))
    again = Polytope.from_dict(data)
    np.testing.assert_array_equal(again.A, poly.A)
    np.testing.assert_array_equal(again.b, poly.b)


def test_immutable() -> None:
    poly = Polytope.box([0, 0], [1, 1])
    with pytest.raises(ValueError):
        poly.A[0, 0] = 5.0
    with pytest.raises(ValueError):
        poly.b[0] = 5.0
    with pytest.raises(dataclasses.FrozenInstanceError):
        poly.b = np.zeros(4)  # type: ignore[misc]
    assert not pickle.loads(pickle.dumps(poly)).A.flags.writeable
    source = np.eye(2)
    other = Polytope(np.vstack([source, -source]), np.ones(4))
    source[0, 0] = 9.0
    assert other.A[0, 0] == 1.0


def test_shrink_bloat_translate() -> None:
    box = Polytope.box([0, 0], [4, 2])
    np.testing.assert_allclose(box.shrink(0.5).vertices(), [[0.5, 0.5], [3.5, 0.5], [3.5, 1.5], [0.5, 1.5]])
    np.testing.assert_allclose(box.bloat(1).vertices(), [[-1, -1], [5, -1], [5, 3], [-1, 3]])
    np.testing.assert_allclose(box.translate([1, 2]).vertices(), box.vertices() + [1, 2])
    assert box.shrink(0.5).inradius == pytest.approx(0.5)
    tri = Polytope.polygon([(0, 0), (4, 0), (0, 3)])
    assert tri.inradius == pytest.approx(1.0)
    np.testing.assert_allclose(tri.center, [1, 1], atol=1e-9)


# ----------------------------------------------------------------------------- properties

seeds = st.integers(0, 2**31 - 1)
coords = st.floats(-12, 12, allow_nan=False)
point_lists = st.lists(st.tuples(coords, coords), min_size=1, max_size=30)


@settings(max_examples=60, deadline=None)
@given(seed=seeds, points=point_lists)
def test_contains_iff_nonnegative_distance(seed: int, points: list[tuple[float, float]]) -> None:
    poly = Polytope.polygon(random_convex_vertices(seed))
    y = np.array(points)
    np.testing.assert_array_equal(poly.contains(y), poly.signed_distance(y) >= 0)
    box = Polytope.box(*np.sort(np.random.default_rng(seed).uniform(-5, 5, size=(2, 2)), axis=0))
    np.testing.assert_array_equal(box.contains(y), box.signed_distance(y) >= 0)


@settings(max_examples=60, deadline=None)
@given(seed=seeds, points=point_lists, fraction=st.floats(0.0, 0.95))
def test_shrink_lowers_depth_by_exactly_the_margin(seed: int, points: list, fraction: float) -> None:
    poly = Polytope.polygon(random_convex_vertices(seed))
    margin = fraction * poly.inradius
    shrunk = poly.shrink(margin)
    y = np.array(points)
    deep = poly.signed_distance(y) >= margin
    np.testing.assert_allclose(shrunk.signed_distance(y[deep]), poly.signed_distance(y[deep]) - margin, atol=1e-9)
    clear = np.abs(poly.signed_distance(y) - margin) > 1e-9
    np.testing.assert_array_equal(shrunk.contains(y[clear]), deep[clear])
    np.testing.assert_allclose(poly.bloat(margin).b - margin, poly.b)


@settings(max_examples=60, deadline=None)
@given(seed=seeds, points=point_lists)
def test_closest_point_lies_on_the_boundary(seed: int, points: list) -> None:
    poly = Polytope.polygon(random_convex_vertices(seed))
    assert_on_boundary_and_nearest(poly, np.array(points))


@settings(max_examples=40, deadline=None)
@given(seed=seeds, points=point_lists, offset=st.tuples(coords, coords))
def test_translation_moves_the_distance_field(seed: int, points: list, offset: tuple[float, float]) -> None:
    poly = Polytope.polygon(random_convex_vertices(seed))
    y = np.array(points)
    moved = poly.translate(offset)
    np.testing.assert_allclose(moved.signed_distance(y + offset), poly.signed_distance(y), atol=1e-9)


@settings(max_examples=40, deadline=None)
@given(seed_a=seeds, seed_b=seeds, points=st.lists(st.tuples(coords, coords, coords, coords), min_size=1, max_size=20))
def test_product_distance_combines_blocks(seed_a: int, seed_b: int, points: list) -> None:
    a, b = Polytope.polygon(random_convex_vertices(seed_a)), Polytope.polygon(random_convex_vertices(seed_b))
    y = np.array(points)
    da, db = a.signed_distance(y[:, :2]), b.signed_distance(y[:, 2:])
    inside = (da >= 0) & (db >= 0)
    expected = np.where(inside, np.minimum(da, db), -np.hypot(np.minimum(da, 0), np.minimum(db, 0)))
    joint = Polytope.product([a, b])
    np.testing.assert_allclose(joint.signed_distance(y), expected, atol=1e-12)
    np.testing.assert_array_equal(joint.contains(y), inside)
    assert_on_boundary_and_nearest(joint, y)


# ----------------------------------------------------------------------------- errors


@pytest.mark.parametrize(
    ("build", "message"),
    [
        (lambda: Polytope([[1.0], [-1.0]], [0.0, -1.0]), "empty"),
        (lambda: Polytope([[1, 1], [-1, 0], [0, -1], [-1, -1]], [1, 0, 0, -3]), "empty"),
        (lambda: Polytope.box([0, 3], [1, 2]), "empty: coordinate 1"),
        (lambda: Polytope.box([0, 2], [1, 2]), "no interior"),
        (lambda: Polytope([[1, 0], [0, 1], [-1, 0], [-1, 1]], [1, 1, 1, 1.0]), "unbounded"),
        (lambda: Polytope([[1, 0], [-1, 0]], [1, 1]), "nothing bounds coordinate 1"),
        (lambda: Polytope([[1, 1], [-1, -1]], [1, 1]), "unbounded: it extends without end"),
        (lambda: Polytope([[1, 2], [1, -2], [1, 0]], [0, 0, 1]), "unbounded"),
        (lambda: Polytope.box([0, -np.inf], [1, 1]), "not finite"),
        (lambda: Polytope([[1, 0], [0, 0], [-1, 0]], [1, 1, 1]), "row 1 of A is zero"),
        (lambda: Polytope([[1, 0], [0, 1]], [1, 1, 1]), "one entry per row of A"),
        (lambda: Polytope([1, 0], [1]), "non-empty matrix"),
        (lambda: Polytope.box([0, 0], [1, 1, 1]), "same length"),
        (lambda: Polytope.polygon([(0, 0), (2, 0), (1, 0.5), (2, 2), (0, 2)]), r"not convex: at vertex 2 \(1, 0.5\)"),
        (lambda: Polytope.polygon([(0, 0), (0, 2), (1, 1.5), (2, 2), (2, 0)]), r"not convex: at vertex 2 \(1, 1.5\)"),
        (lambda: Polytope.polygon([(0, 0), (2, 0), (1, 0), (1, 1)]), "doubles back at vertex 1"),
        (lambda: Polytope.polygon([(np.cos(t), np.sin(t)) for t in np.arange(5) * 4 * np.pi / 5]), "winds around 2"),
        (lambda: Polytope.polygon([(0, 0), (1, 1), (2, 2)]), "no area"),
        (lambda: Polytope.polygon([(0, 0), (1, 1)]), "at least 3 vertices"),
        (lambda: Polytope.box([0, 0], [1, 1]).shrink(0.6), "shrinking by 0.6 makes the polytope empty"),
        (lambda: Polytope.box([0, 0], [1, 1]).shrink(-1), "margin must be"),
        (lambda: Polytope.box([0, 0], [1, 1]).signed_distance(np.zeros((5, 3))), r"shape \(N, 2\)"),
        (lambda: Polytope.box([0, 0], [1, 1]).contains([1, 2, 3]), "2-D polytope"),
        (lambda: Polytope.box([0, 0], [1, 1]).translate([1, 2, 3]), "length 2"),
        (lambda: Polytope.box([0, 0, 0], [1, 1, 1]).vertices(), "needs a 2-D polytope"),
        (lambda: Polytope.from_dict({"A": [[1, 0]]}), "keys 'A' and 'b'"),
        (lambda: Polytope.product([]), "non-empty sequence"),
    ],
)
def test_bad_geometry_is_reported(build, message: str) -> None:
    with pytest.raises(GeometryError, match=message) as caught:
        build()
    assert isinstance(caught.value, MtlplanError)


@settings(max_examples=60, deadline=None)
@given(st.integers(0, 2**32 - 1))
def test_planar_chebyshev_ball_matches_the_lp(seed: int) -> None:
    """The closed-form 2-D Chebyshev ball (no LP in the agents) has the LP's radius and a centre that attains it."""
    from scipy.optimize import linprog

    from spec.geometry import _normalised, _planar_chebyshev_ball

    rng = np.random.default_rng(seed)
    m = int(rng.integers(3, 12))
    A, b = _normalised(rng.normal(size=(m, 2)), rng.normal(size=m) + rng.uniform(0, 2))
    center, radius, _ = _planar_chebyshev_ball(A, b)
    lp = linprog(np.r_[0.0, 0.0, -1.0], A_ub=np.column_stack([A, np.ones(m)]), b_ub=b,
                 bounds=[(None, None)] * 3, method="highs")
    if lp.status == 3:
        assert radius == np.inf
        return
    assert radius == pytest.approx(-lp.fun, abs=1e-9)
    assert (b - A @ center).min() == pytest.approx(radius, abs=1e-9)
