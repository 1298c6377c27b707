"""The soundness rules of docs/architecture.md section 6, one test (at least) per rule.

Every set operation must be outer: the exact result (Minkowski sum, simplified set,
eroded FoV, ...) must be covered by what setfleet.agents.geometry returns. Each rule also has a
test showing that the naive operation breaks it, so the rule is not vacuous.
"""

from __future__ import annotations

import json
import math
from pathlib import Path

import numpy as np
import pytest
import shapely
from shapely.geometry import MultiPolygon, Point, Polygon, box

from setfleet.agents import estimator as E
from setfleet.agents import geometry as G
from setfleet.agents import simplify as S

DIRS = np.linspace(0.0, 2 * math.pi, 1441)[:-1]  # a quarter degree apart


def random_polygon(rng: np.random.Generator, n: int | None = None, centre=(0.0, 0.0), scale=50.0) -> Polygon:
    """A star-shaped (generally non-convex) simple polygon."""
    n = int(rng.integers(3, 40)) if n is None else n
    ang = np.sort(rng.uniform(0, 2 * math.pi, n))
    rad = rng.uniform(0.2, 1.0, n) * scale
    p = Polygon(np.column_stack([centre[0] + rad * np.cos(ang), centre[1] + rad * np.sin(ang)]))
    return p if p.is_valid and p.area > 0 else box(centre[0] - 1, centre[1] - 1, centre[0] + 1, centre[1] + 1)


def random_set(rng: np.random.Generator):
    """A Polygon, a Polygon with a hole, or a MultiPolygon."""
    kind = rng.integers(3)
    if kind == 0:
        return random_polygon(rng)
    if kind == 1:
        outer = box(-60, -60, 60, 60)
        return outer.difference(random_polygon(rng, scale=40.0))
    return MultiPolygon([random_polygon(rng, centre=(0, 0), scale=20), random_polygon(rng, centre=(100, 30), scale=20)])


def disk_sum_samples(g, r: float) -> np.ndarray:
    """Points of the exact Minkowski sum g + disk(r): every vertex moved r in 1440
    directions (its arcs, which are where buffers cut in) and every edge midpoint moved
    r along both normals."""
    pts = []
    for ring in shapely.get_rings(shapely.get_parts(g)):
        c = np.asarray(ring.coords)
        pts.append((c[:, None, :] + r * np.column_stack([np.cos(DIRS), np.sin(DIRS)])[None]).reshape(-1, 2))
        a, b = c[:-1], c[1:]
        d = b - a
        nrm = np.column_stack([-d[:, 1], d[:, 0]]) / np.linalg.norm(d, axis=1)[:, None]
        mid = (a + b) / 2
        pts.extend([mid + r * nrm, mid - r * nrm])
    return np.vstack(pts)


def box_sum_samples(g, r: float) -> np.ndarray:
    """Points of the exact Minkowski sum g + [-r, r]^2: every vertex and edge point
    (10 per edge) moved to each corner of the square and along its sides."""
    sq = np.array([[sx * r, sy * r] for sx, sy in ((-1, -1), (1, -1), (1, 1), (-1, 1))])
    sides = np.vstack([sq, *[sq[i] + t * (sq[(i + 1) % 4] - sq[i]) for i in range(4) for t in (0.25, 0.5, 0.75)]])
    pts = []
    for ring in shapely.get_rings(shapely.get_parts(g)):
        c = np.asarray(ring.coords)
        ts = np.linspace(0, 1, 11)[:, None, None]
        on_edges = (c[:-1][None] + ts * (c[1:] - c[:-1])[None]).reshape(-1, 2)
        pts.append((on_edges[:, None, :] + sides[None]).reshape(-1, 2))
    return np.vstack(pts)


def covered(g, pts: np.ndarray) -> np.ndarray:
    return shapely.covers(g, shapely.points(pts))


# --- rule 1: a disk dilation circumscribes its arcs ----------------------------------

@pytest.mark.slow
def test_dilate_disk_covers_the_exact_minkowski_sum():
    rng = np.random.default_rng(1)
    for _ in range(60):
        g = random_set(rng)
        r = float(rng.uniform(0.5, 20.0))
        d = G.dilate_disk(g, r)
        assert covered(d, disk_sum_samples(g, r)).all()
        assert d.covers(g)


def test_plain_buffer_misses_part_of_the_disk_sum():
    g = box(0, 0, 10, 10)
    r = 10.0
    assert not covered(g.buffer(r, quad_segs=G.QUAD_SEGS), disk_sum_samples(g, r)).all()


def test_dilate_disk_corner_of_one_and_a_half_quanta():
    """GEOS rounds a fillet's segment count to the nearest integer: a corner turning by
    just under 1.5 angle quanta gets one chord of 1.5 quanta. The guidance's factor
    1 / cos(q / 2) leaves its middle outside; dilate_disk must not."""
    q = math.pi / (2 * G.QUAD_SEGS)
    r = 10.0
    for frac in (1.2, 1.45, 1.49, 2.4, 2.49, 3.45):
        turn = frac * q
        g = Polygon([(-50, 0), (0, 0), (50 * math.cos(-turn), 50 * math.sin(-turn)), (0, -150)])
        arc = np.linspace(math.pi / 2 - turn, math.pi / 2, 400)
        pts = np.column_stack([r * np.cos(arc), r * np.sin(arc)])
        assert covered(G.dilate_disk(g, r), pts).all(), frac
        guidance = g.buffer(r / math.cos(math.pi / (4 * G.QUAD_SEGS)), quad_segs=G.QUAD_SEGS)
        assert not covered(guidance, pts).all(), frac


def test_dilate_disk_of_a_point_and_nothing():
    d = G.dilate_disk(Point(3, 4), 5.0)
    pts = np.column_stack([3 + 5 * np.cos(DIRS), 4 + 5 * np.sin(DIRS)])
    assert covered(d, pts).all()
    assert G.dilate_disk(G.EMPTY, 5.0).is_empty
    g = box(0, 0, 1, 1)
    assert G.dilate_disk(g, 0.0) is g


# --- rule 2: a box perturbation is a Minkowski sum with a square ----------------------

def test_dilate_box_covers_the_exact_square_sum():
    rng = np.random.default_rng(2)
    for _ in range(60):
        g = random_set(rng)
        r = float(rng.uniform(0.5, 20.0))
        d = G.dilate_box(g, r)
        assert covered(d, box_sum_samples(g, r)).all()
        assert d.covers(g)


def test_dilate_box_is_tight():
    """Exact, not just outer: the sum of a box with a square is a box."""
    d = G.dilate_box(box(0, 0, 10, 4), 2.0)
    assert d.area == pytest.approx(14 * 8, abs=1e-3)
    assert box(-2, -2, 12, 6).buffer(1e-5).covers(d)


def test_mitre_buffer_by_r_is_not_an_outer_bound_for_an_oblique_edge():
    g = Polygon([(0, 0), (10, 10), (0, 20)])  # edges at 45 degrees
    r = 3.0
    exact = box_sum_samples(g, r)
    assert not covered(g.buffer(r, join_style="mitre"), exact).all()
    assert covered(g.buffer(r * math.sqrt(2) + 1e-9, join_style="mitre"), exact).all()  # the guidance's outer bound
    assert covered(G.dilate_box(g, r), exact).all()


def test_dilate_box_grows_every_part_of_a_multipolygon():
    """Regression: shapely.get_rings returns nothing for a MultiPolygon, which left
    multi-part sets (a Zbar split by a FoV, say) undilated."""
    g = MultiPolygon([box(0, 0, 10, 10), box(30, 30, 40, 40)])
    d = G.dilate_box(g, 2.0)
    assert d.area == pytest.approx(2 * 14 * 14, abs=1e-3)
    assert d.covers(Point(-2, -2)) and d.covers(Point(42, 42))


def test_dilate_box_shrinks_holes():
    g = box(0, 0, 100, 100).difference(box(40, 40, 60, 60))
    d = G.dilate_box(g, 3.0)
    assert d.area == pytest.approx(106 * 106 - 14 * 14, abs=1e-2)
    assert d.covers(Point(43, 43)) and not d.covers(Point(50, 50))


def test_dilate_box_of_points_and_lines():
    assert G.dilate_box(Point(0, 0), 1.0).area == pytest.approx(4.0, abs=1e-4)
    assert G.dilate_box(shapely.LineString([(0, 0), (3, 0)]), 1.0).area == pytest.approx(10.0, abs=1e-4)


# --- rule 3: simplification is outer by construction ---------------------------------

def test_outer_simplify_covers_and_reduces():
    rng = np.random.default_rng(3)
    for _ in range(60):
        g = random_set(rng)
        tol = float(rng.uniform(0.05, 2.0))
        s = S.outer_simplify(g, tol)
        assert s.covers(g)
    fine = Point(0, 0).buffer(100.0, quad_segs=500)  # 2000 vertices
    s = S.outer_simplify(fine, 0.25)
    assert s.covers(fine)
    assert G.vertex_count(s) < G.vertex_count(fine) / 5
    assert s.area - fine.area < 2 * math.pi * 100 * 0.25 * 1.1  # perimeter x tol, a little more


def test_plain_simplify_cuts_into_a_set():
    fine = Point(0, 0).buffer(100.0, quad_segs=500)
    assert not shapely.simplify(fine, 0.25).covers(fine)
    assert not shapely.set_precision(random_polygon(np.random.default_rng(4)), 1.0).covers(
        random_polygon(np.random.default_rng(4))
    )


def test_bound_complexity_is_outer():
    fine = Point(50, 50).buffer(30.0, quad_segs=400)
    est = E.SetEstimate({0: fine}, box(0, 0, 100, 100).difference(fine))
    out = E.bound_complexity(est, max_vertices=200, tol_m=0.25)
    assert out.targets[0].covers(fine) and out.undetected.covers(est.undetected)
    assert G.vertex_count(out.targets[0]) <= 200
    same = E.bound_complexity(est, max_vertices=10_000, tol_m=0.25)
    assert same.targets[0] is fine
    # a tighter cap for the targets' sets than for Zbar
    split = E.bound_complexity(est, max_vertices=10_000, tol_m=0.25, max_target_vertices=100)
    assert split.undetected is est.undetected and split.targets[0].covers(fine)
    assert G.vertex_count(split.targets[0]) <= 100


# --- rule 4: what is subtracted as seen is no larger than what the world saw -----------

def test_erode_is_a_subset():
    rng = np.random.default_rng(5)
    for _ in range(60):
        g = random_set(rng)
        m = float(rng.uniform(1e-4, 2.0))
        e = G.erode(g, m)
        assert g.covers(e)
        assert e.area < g.area
        # Every point of the erosion is at least m (less rounding) inside g.
        if not e.is_empty:
            boundary = g.boundary
            pts = shapely.get_coordinates(e)
            assert (shapely.distance(shapely.points(pts), boundary) >= m * (1 - 1e-6) - 1e-9).all()


def _fov_boundary_points(fov, n=400) -> list[Point]:
    ring = fov.exterior
    return [ring.interpolate(t, normalized=True) for t in np.linspace(0, 1, n, endpoint=False)]


def test_fov_subtraction_keeps_a_target_on_the_fov_edge():
    """A target exactly on the edge of the world's FoV (a rotated footprint: the edge
    points are rounded) must stay in Zbar, and in its Z_j, when not detected."""
    fov = shapely.affinity.rotate(box(100, 100, 182.84, 182.84), 23.0, origin=(141.42, 141.42))
    free = box(0, 0, 300, 300)
    on_edge = _fov_boundary_points(fov)
    est = E.SetEstimate({7: box(50, 50, 250, 250)}, free)
    out = E.correct(est, fov, [], free)
    for p in on_edge:
        assert out.undetected.covers(p)
        assert out.targets[7].covers(p)
    # Without the erosion some of those targets are lost: the rule matters.
    naive = free.difference(fov)
    assert not all(naive.covers(p) for p in on_edge)


def test_fov_subtraction_uses_the_eroded_fov_only():
    fov = box(0, 0, 50, 50)
    out = E.correct(E.SetEstimate({}, box(0, 0, 100, 100)), fov, [])
    assert out.undetected.covers(Point(50 - E.FOV_MARGIN_M / 2, 25))
    assert not out.undetected.covers(Point(50 - 2 * E.FOV_MARGIN_M, 25))


# --- rule 5: delayed sets are predicted forward before fusion --------------------------

@pytest.mark.parametrize("perturbation", ["disk", "box"])
def test_delayed_sets_predicted_forward_contain_the_truth(perturbation):
    free = box(-1000, -1000, 1000, 1000)
    reach = 5.0
    motion = E.Motion(reach, perturbation, free)
    z0 = box(-1, -1, 1, 1)  # holds the truth at step k - d
    rng = np.random.default_rng(6)
    for d in (1, 2, 3, 5):
        for _ in range(40):
            # A target at full speed: along one direction (disk) or one box corner (box).
            if perturbation == "disk":
                a = rng.uniform(0, 2 * math.pi)
                step = reach * np.array([math.cos(a), math.sin(a)])
            else:
                step = reach * rng.choice([-1.0, 1.0], size=2)
            x = rng.uniform(-1, 1, 2) + d * step  # anywhere in z0, then d steps
            late = E.SetEstimate({0: z0}, z0)
            fwd = E.predict(late, motion, steps=d)
            assert fwd.targets[0].covers(Point(x)) and fwd.undetected.covers(Point(x))
        # Not predicting forward loses the truth.
        far = d * (reach * np.array([1.0, 1.0]) if perturbation == "box" else np.array([reach, 0.0]))
        assert not z0.covers(Point(far))


def test_prediction_over_d_steps_covers_the_d_step_reach():
    """One dilation by d x reach, clipped by free space once, holds everything that d
    steps of at most reach each can get to (the clipping in between only removes)."""
    free = box(0, 0, 200, 200).difference(box(90, 90, 110, 110))
    z = box(80, 80, 89, 89)
    est = E.SetEstimate({1: z}, z)
    for perturbation, samples in (("disk", disk_sum_samples), ("box", box_sum_samples)):
        motion = E.Motion(4.0, perturbation, free)
        once = E.predict(est, motion, steps=3)
        pts = samples(z, 12.0)
        pts = pts[shapely.covers(free, shapely.points(pts))]
        assert covered(once.targets[1], pts).all() and covered(once.undetected, pts).all()
        if perturbation == "box":  # exact sums: three single steps give the same set
            stepwise = E.predict(E.predict(E.predict(est, motion), motion), motion)
            assert once.targets[1].buffer(1e-5).covers(stepwise.targets[1])


def test_received_box_holds_every_noise_draw():
    # The world sends y - [w] as bounds (eq 8's pre-image); the UAV takes it grown.
    rng = np.random.default_rng(7)
    w = (10.0, 7.5)
    for _ in range(500):
        x = rng.uniform(0, 500, 2)
        noise = rng.choice([-1.0, 1.0], 2) * w  # on the corners: the hardest case
        y = x + noise
        assert G.grown_box((y[0] - w[0], y[1] - w[1], y[0] + w[0], y[1] + w[1])).covers(Point(x))


def test_polygonal_keeps_only_areas():
    gc = shapely.GeometryCollection([box(0, 0, 1, 1), shapely.LineString([(5, 5), (6, 6)]), Point(9, 9)])
    p = G.polygonal(gc)
    assert isinstance(p, (Polygon, MultiPolygon)) and p.area == pytest.approx(1.0)
    assert G.polygonal(shapely.LineString([(0, 0), (1, 1)])).is_empty
    assert G.intersect(box(0, 0, 1, 1), box(1, 0, 2, 1)).is_empty  # a shared edge has no area


# --- fusion by intersection: short cuts and windows (setfleet.agents.geometry.intersect_all) ---------

def fleet_sets(rng: np.random.Generator, n: int):
    """What a fleet holds: one many-vertex set, each UAV's copy cut by its own camera."""
    common = shapely.Point(0, 0).buffer(300, quad_segs=64).difference(box(-40, -40, 40, 40))
    cams = [box(x - 30, y - 20, x + 30, y + 20) for x, y in rng.uniform(-280, 280, size=(n, 2))]
    return common, [G.subtract(common, c) for c in cams], cams


def holds(got, exact) -> bool:
    """got covers exact, up to the rounding margin (and an empty set holds an empty one)."""
    return exact.difference(got.buffer(1e-6)).area < 1e-9


def test_intersect_all_is_the_intersection_of_a_fleets_sets():
    rng = np.random.default_rng(7)
    for _ in range(10):
        common, held, cams = fleet_sets(rng, 6)
        exact = common.difference(shapely.union_all(cams))
        got = G.intersect_all(held[0], held[1:])
        assert holds(got, exact)  # outer
        assert got.symmetric_difference(exact).area < 1e-6  # and exact, for such sets


def test_intersect_all_is_the_same_whoever_fuses():
    # Fusing the same sets gives the same vertices, whichever UAV holds which: the next
    # fusion then finds them equal, and the mapper draws them once.
    rng = np.random.default_rng(11)
    _, held, _ = fleet_sets(rng, 5)
    results = []
    for i in range(5):
        order = list(rng.permutation(5))
        results.append(G.intersect_all(held[i], [held[j] for j in order if j != i]))
    assert all(shapely.equals_exact(r, results[0], tolerance=0.0) for r in results)


def test_a_small_set_meets_a_fleets_zbars_as_one_set_where_they_agree():
    # A target's set, fused with the Zbars of the UAVs that have not detected it: copies
    # of one set, each cut by its own camera. Around the target they agree, and one
    # overlay takes them all; a camera that cut near the target keeps its copy apart.
    rng = np.random.default_rng(3)
    common, held, cams = fleet_sets(rng, 8)
    target = Point(150, 150).buffer(25, quad_segs=8)
    far = [g for g, c in zip(held, cams) if c.distance(target) > 5]
    assert len(far) >= 3
    assert len(G._alike_near(far, target)) == 1
    near_cut = G.subtract(common, box(140, 140, 200, 200))
    assert len(G._alike_near([*far, near_cut], target)) == 2
    for others in (far, [*far, near_cut], [*held, near_cut]):
        exact = G.polygonal(shapely.intersection_all([target, *others]))
        got = G.intersect_all(target, list(others))
        assert holds(got, exact)
        assert got.symmetric_difference(exact).area < 1e-6
        again = G.intersect_all(others[-1], [target, *list(others)[:-1]])  # another UAV's order
        assert shapely.equals_exact(got, again, tolerance=0.0)


def test_intersect_all_is_outer_whatever_the_window():
    # Sets that share vertices but differ far from them: the window misses part of the
    # difference, and the result may be loose, never smaller than the intersection.
    rng = np.random.default_rng(5)
    for _ in range(30):
        a, b = random_set(rng), random_set(rng)
        for others in ([b], [b, a.buffer(-1.0)], [random_set(rng), b]):
            got = G.intersect_all(a, others)
            exact = G.polygonal(shapely.intersection_all([a, *others]))
            assert holds(got, exact)
    ring = np.array(shapely.Point(0, 0).buffer(100, quad_segs=32).exterior.coords)
    a = Polygon(ring)
    b = Polygon(ring[::2])  # every other vertex: all of b's vertices are a's, its edges cut across
    got = G.intersect_all(a, [b])
    assert holds(got, a.intersection(b))


def test_intersect_all_short_cuts():
    a = box(0, 0, 10, 10)
    assert G.intersect_all(a, [a, shapely.box(0, 0, 10, 10)]) is a  # the same set twice, and an equal one
    assert G.intersect_all(a, [box(20, 20, 30, 30)]).is_empty  # far apart
    assert G.intersect_all(a, [G.EMPTY]).is_empty
    assert G.intersect_all(a, []) is a
    assert G.subtract(a, box(20, 20, 30, 30)) is a  # nothing to take away: the set as it was


def test_fuse_equals_pairwise_intersection():
    rng = np.random.default_rng(3)
    common, held, _ = fleet_sets(rng, 4)
    ests = [E.SetEstimate({0: h.intersection(box(-300, -300, 0, 300))}, h) for h in held]
    f = E.fuse(ests[0], ests[1:])
    zbar = shapely.intersection_all(held)
    assert f.undetected.symmetric_difference(zbar).area < 1e-6
    assert holds(f.undetected, zbar)


def test_near_keeps_all_of_b_that_a_can_meet():
    town = box(0, 0, 1000, 1000).difference(shapely.union_all([box(x, y, x + 20, y + 20) for x in range(10, 990, 60)
                                                                  for y in range(10, 990, 60)]))
    rng = np.random.default_rng(2)
    for _ in range(20):
        a = random_polygon(rng, centre=tuple(rng.uniform(0, 1000, 2)), scale=60.0)
        c = G.near(town, a)
        assert G.vertex_count(c) < G.vertex_count(town)
        assert a.intersection(c).symmetric_difference(a.intersection(town)).area < 1e-6
    assert G.near(box(0, 0, 1, 1), town).equals(box(0, 0, 1, 1))  # small already: as it is


# --- GEOS's rare invalid results (setfleet.agents.geometry._valid) --------------------------------

DATA = Path(__file__).parents[1] / "data"


def test_an_invalid_overlay_is_redone_outer():
    """A Zbar minus a camera's footprint, from a random scenario: GEOS returns the plain
    difference with a hole nested in another hole, which every neighbour would refuse.
    subtract returns a valid set that still holds all of the exact difference."""
    d = json.loads((DATA / "nested_holes.json").read_text())
    zbar, fov = shapely.from_wkb(d["zbar_wkb"]), shapely.from_wkb(d["fov_wkb"])
    assert zbar.is_valid and fov.is_valid
    raw = zbar.difference(fov)
    before = G.REPAIRS["subtract"]
    out = G.subtract(zbar, fov)
    assert out.is_valid
    assert G.REPAIRS["subtract"] == before + (not raw.is_valid)
    # Outer: every point of zbar outside fov is in out, densely where the nested hole is
    # and all over; and out takes nothing outside zbar, nor (but for the margin) in fov.
    rng = np.random.default_rng(0)
    x0, y0, x1, y1 = zbar.bounds
    pts = np.vstack([rng.uniform((x0, y0), (x1, y1), size=(20000, 2)),
                     rng.uniform((29.0, 212.1), (29.8, 212.9), size=(20000, 2))])
    exact = shapely.covers(zbar, shapely.points(pts)) & ~shapely.intersects(fov, shapely.points(pts))
    assert covered(out, pts[exact]).all()
    assert out.difference(zbar).area < 1e-9
    assert out.intersection(fov).area < 1e-3


def test_an_overlay_that_raises_is_redone_and_never_raises():
    """GEOS raises on a bow tie (an invalid polygon, which no decoded set can be): the
    operation counts it and returns an operand that holds the exact result."""
    bow = Polygon([(0, 0), (10, 10), (10, 0), (0, 10)])
    with pytest.raises(shapely.errors.GEOSException):
        shapely.intersection(bow, box(2, 2, 8, 8))
    before = sum(G.REPAIRS.values())
    assert G.intersect(bow, box(2, 2, 8, 8)).equals(box(2, 2, 8, 8))  # the valid operand
    assert G.subtract(bow, box(2, 2, 8, 8)) is bow
    assert sum(G.REPAIRS.values()) == before + 4  # each tried twice
