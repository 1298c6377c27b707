"""The bookkeeping of fusion's windows (setfleet.agents.windows, for geometry.intersect_all).

Fusion picks its base set, the sets it compares and the windows it cuts in from the
sets' vertices. These tests check that the fast forms of that bookkeeping (one sorted
search for membership both ways, equal sets looked for only among those of the same
vertex count and bounds) decide exactly what the plain definitions decide, on drawn
vertex sets full of repeats and on fleets of sets cut by cameras.
"""

from __future__ import annotations

import numpy as np
import shapely
from hypothesis import given, settings
from hypothesis import strategies as st
from shapely.geometry import MultiPolygon, box

from setfleet.agents import geometry as G
from setfleet.agents import windows as W


def _isin_masks(pa: np.ndarray, pb: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    ka, kb = W.vertex_keys(pa), W.vertex_keys(pb)
    return ~np.isin(ka, kb), ~np.isin(kb, ka)


# Coordinates from a small pool, -0.0 and 0.0 among them: repeats within and across the
# two sets, shared vertices, and two floats equal as numbers with different bits.
POOL = [0.0, -0.0, 1.0, 1.5, 2.0, 1e-12, 1500.0, 0.1 + 0.2, 0.3]
vertices = st.lists(st.tuples(st.sampled_from(POOL), st.sampled_from(POOL)), min_size=1, max_size=40)


@settings(max_examples=300, deadline=None, derandomize=True)
@given(vertices, vertices)
def test_changed_is_membership_of_the_vertex_keys_both_ways(a, b):
    pa, pb = np.array(a, dtype=float), np.array(b, dtype=float)
    ma, mb = W.Base(None, pa).changed(W.vertex_keys(pb))
    ra, rb = _isin_masks(pa, pb)
    assert (ma == ra).all() and (mb == rb).all()


def _pairwise_distinct(sets):
    kept = []
    for g in sets:
        if not any(g is h or shapely.equals_exact(g, h, tolerance=0.0) for h in kept):
            kept.append(g)
    return kept


def _pool():
    sq = box(0, 0, 10, 10)
    rolled = shapely.Polygon(np.roll(np.asarray(sq.exterior.coords)[:-1], 1, axis=0))  # same bounds and count
    flipped = shapely.Polygon(np.asarray(sq.exterior.coords)[::-1])  # the other orientation
    holed = box(0, 0, 10, 10).difference(box(4, 4, 6, 6))
    return [sq, shapely.from_wkb(shapely.to_wkb(sq)), rolled, flipped, MultiPolygon([sq]), holed,
            shapely.from_wkb(shapely.to_wkb(holed)), box(0, 0, 10, 10.5), shapely.Polygon([(0, 0), (10, 0), (10, 10), (0, 10)])]


POOL_SETS = _pool()


@settings(max_examples=200, deadline=None, derandomize=True)
@given(st.lists(st.integers(0, len(POOL_SETS) - 1), min_size=1, max_size=12))
def test_distinct_keeps_the_first_of_each_equal_set(picks):
    sets = tuple(POOL_SETS[i] for i in picks)
    got = [g for g, _ in G._distinct(sets)]
    want = _pairwise_distinct(sets)
    assert len(got) == len(want) and all(g is h for g, h in zip(got, want))
    for g, p in G._distinct(sets):
        assert np.array_equal(p, shapely.get_coordinates(g))


def _ring_walk_neighbours(g, idx):
    """Each vertex's neighbours found by walking g's rings one by one."""
    out, off = set(), 0
    for ring in shapely.get_rings(shapely.get_parts(g)):
        m = len(ring.coords)
        for i in idx:
            if off <= i < off + m:
                pos = i - off
                out |= {off + (pos - 1) % (m - 1), i, off + (pos + 1) % (m - 1)}
        off += m
    return sorted(out)


def _window_by_definition(a, b):
    """The window of windows.window's docstring, from the plain definitions: membership by
    np.isin, "outside b" by the distance to b, neighbours by walking the rings."""
    pa, pb = shapely.get_coordinates(a), shapely.get_coordinates(b)
    n = len(pa) + len(pb)
    if n < W.WINDOW_MIN_VERTICES:
        return None
    ma, mb = _isin_masks(pa, pb)
    if int(ma.sum() + mb.sum()) > W.WINDOW_MAX_CHANGED * n:
        return None
    if not ma.any() and not mb.any():
        return ()
    ia, ib = np.flatnonzero(ma), np.flatnonzero(mb)
    ia = ia[shapely.distance(b, shapely.points(pa[ia])) > W.WINDOW_ROUNDING_M] if len(ia) else ia
    ib = ib[shapely.intersects_xy(a, pb[ib, 0], pb[ib, 1])]
    if not len(ia) and not len(ib):
        return ()
    pts = np.concatenate([p[_ring_walk_neighbours(g, i)] for g, p, i in ((a, pa, ia), (b, pb, ib)) if len(i)])
    lo, hi = pts.min(axis=0) - W.WINDOW_MARGIN_M, pts.max(axis=0) + W.WINDOW_MARGIN_M
    return float(lo[0]), float(lo[1]), float(hi[0]), float(hi[1])


@st.composite
def fleets(draw):
    """A town's free space (buildings as holes), each UAV's copy cut by its own camera,
    some copies shared, one perhaps cut twice or not at all."""
    rng = np.random.default_rng(draw(st.integers(0, 2**32 - 1)))
    town = box(0, 0, 600, 600).difference(shapely.union_all(
        [box(x, y, x + 25, y + 25) for x in range(20, 580, 80) for y in range(20, 580, 80) if rng.uniform() < 0.7]))
    common = G.subtract(town, shapely.Point(rng.uniform(0, 600, 2)).buffer(rng.uniform(20, 120), quad_segs=8))
    held = []
    for _ in range(draw(st.integers(2, 7))):
        g = common
        for _ in range(int(rng.integers(0, 3))):
            x, y = rng.uniform(-20, 620, 2)
            g = G.subtract(g, box(x - 30, y - 20, x + 30, y + 20))
        held.append(g if rng.uniform() < 0.8 or not held else held[-1])
    return held


@settings(max_examples=60, deadline=None, derandomize=True)
@given(fleets())
def test_windows_are_those_of_the_definition(held):
    sets = G._distinct(tuple(held))
    sets.sort(key=lambda s: G._order_key(s[1]))
    (base, pa), rest = sets[0], sets[1:]
    ab = W.Base(base, pa)
    for b, pb in rest:
        assert W.window(ab, b, pb) == _window_by_definition(base, b)
    exact = G.polygonal(shapely.intersection_all(held))
    got = G.intersect_all(held[0], held[1:])
    assert exact.difference(got.buffer(1e-6)).area < 1e-9  # outer


@st.composite
def ringed_sets(draw):
    """A set of several parts with holes, and some of its vertex indices."""
    rng = np.random.default_rng(draw(st.integers(0, 2**32 - 1)))
    parts = []
    for k in range(draw(st.integers(1, 3))):
        cx = 300.0 * k
        shell = shapely.Point(cx, 0).buffer(100, quad_segs=int(rng.integers(1, 6)))
        holes = [shapely.Point(cx + dx, dy).buffer(10, quad_segs=1) for dx, dy in rng.uniform(-50, 50, (int(rng.integers(0, 4)), 2))]
        parts.append(shell.difference(shapely.union_all(holes)) if holes else shell)
    g = shapely.union_all(parts)
    n = len(shapely.get_coordinates(g))
    idx = np.array(sorted(set(draw(st.lists(st.integers(0, n - 1), min_size=1, max_size=12)))))
    return g, idx


@settings(max_examples=100, deadline=None, derandomize=True)
@given(ringed_sets())
def test_ring_neighbours_stay_on_their_ring(case):
    g, idx = case
    n = len(shapely.get_coordinates(g))
    # With the vertex count given, a polygon of one ring is read off that count alone.
    assert W.ring_sizes(g, n).tolist() == W.ring_sizes(g).tolist()
    assert sorted(set(W.ring_neighbours(W.ring_sizes(g, n), idx).tolist())) == _ring_walk_neighbours(g, idx)


def test_a_polygon_of_one_ring_takes_the_short_way_and_walks_the_same_ring():
    g = shapely.Point(0, 0).buffer(10, quad_segs=3)
    n = len(shapely.get_coordinates(g))
    idx = np.array([0, 1, n - 2, n - 1])
    assert W.ring_sizes(g, n).tolist() == [n]
    assert sorted(set(W.ring_neighbours(W.ring_sizes(g, n), idx).tolist())) == _ring_walk_neighbours(g, idx)


def _front(rng):
    """A set whose north edge is a sloping line through many collinear vertices: a
    camera cutting it leaves vertices computed on that line, off it by rounding."""
    slope = rng.uniform(0.01, 0.3)
    edge = [(x, 100 + x * slope) for x in np.linspace(1000, 0, 40)]
    return shapely.Polygon([(0, 0), (1000, 0), *edge])


def test_a_vertex_rounded_onto_a_shared_edge_does_not_stretch_the_window():
    # The cut of one camera leaves the base vertices on the front that another UAV's copy
    # lacks, outside it by 1e-14 m or so: counted as a difference, they stretched that
    # UAV's window across to the first camera (39 of these 50 before) and sent it to the
    # full overlay. The result is the intersection either way.
    rng = np.random.default_rng(0)
    for _ in range(50):
        common = _front(rng)
        xa, xb = rng.uniform(50, 400), rng.uniform(600, 900)
        a = G.subtract(common, box(xa, 50, xa + 60, 300))
        b = G.subtract(common, box(xb, 50, xb + 60, 300))
        w = W.window(W.Base(a, shapely.get_coordinates(a)), b, shapely.get_coordinates(b))
        step = 1000 / 39  # the front's vertices: a cut's window reaches the next one each side
        assert w and w[0] > xb - step - 2 and w[2] < xb + 60 + step + 2
        got, exact = G.intersect_all(a, [b]), a.intersection(b)
        assert exact.difference(got.buffer(1e-6)).area < 1e-9
        assert got.symmetric_difference(exact).area < 1e-6


OFFSETS = [1e-13, 1e-11, 1e-10, 9e-10, 1.1e-9, 1e-8, 1e-6, 1e-3, 0.5]


@st.composite
def hairline_fleets(draw):
    """Copies of one set that differ by hairs: a vertex of each copy moved in or out,
    or one added off the middle of an edge, by an offset on both sides of the rounding
    threshold (WINDOW_ROUNDING_M), and cameras that cut it."""
    rng = np.random.default_rng(draw(st.integers(0, 2**32 - 1)))
    common = shapely.Point(0, 0).buffer(200, quad_segs=16).difference(box(-30, -30, 30, 30))
    ring = np.asarray(common.exterior.coords)[:-1]
    hole = np.asarray(common.interiors[0].coords)
    held = []
    for _ in range(draw(st.integers(2, 5))):
        r = ring.copy()
        i = int(rng.integers(len(r)))
        d = draw(st.sampled_from(OFFSETS)) * draw(st.sampled_from([-1.0, 1.0]))
        if draw(st.booleans()):
            r[i] = r[i] * (1 + d / np.hypot(*r[i]))  # along the radius: in or out by |d|
        else:  # a vertex the others lack, off the middle of their edge by |d|
            mid = (r[i] + r[(i + 1) % len(r)]) / 2
            r = np.insert(r, i + 1, mid * (1 + d / np.hypot(*mid)), axis=0)
        g = shapely.Polygon(r, [hole])
        if not g.is_valid:
            g = common
        if rng.uniform() < 0.7:
            x, y = rng.uniform(-220, 220, 2)
            g = G.subtract(g, box(x - 30, y - 20, x + 30, y + 20))
        held.append(g)
    return held


@settings(max_examples=150, deadline=None, derandomize=True)
@given(hairline_fleets())
def test_intersect_all_is_outer_when_sets_differ_by_hairs(held):
    got = G.intersect_all(held[0], held[1:])
    exact = G.polygonal(shapely.intersection_all(held))
    assert exact.difference(got).area < 1e-9  # outer, to the overlay's rounding
    assert exact.difference(got.buffer(1e-6)).area == 0.0
    assert got.difference(exact).area < 1e-6  # and exact in practice: a hair left at most
