"""The bookkeeping of fusion's windows (setfleet.agents.geometry.intersect_all).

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


def _isin_masks(pa: np.ndarray, pb: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    ka, kb = G._vertex_keys(pa), G._vertex_keys(pb)
    return ~np.isin(ka, kb), ~np.isin(kb, ka)


# Coordinates from a small pool, -0.0 and 0.0 among them: repeats within and across the
# two sets, shared vertices, and two floats equal as numbers with different bits.
POOL = [0.0, -0.0, 1.0, 1.5, 2.0, 1e-12, 1500.0, 0.1 + 0.2, 0.3]
vertices = st.lists(st.tuples(st.sampled_from(POOL), st.sampled_from(POOL)), min_size=1, max_size=40)


@settings(max_examples=300, deadline=None, derandomize=True)
@given(vertices, vertices)
def test_changed_is_membership_of_the_vertex_keys_both_ways(a, b):
    pa, pb = np.array(a, dtype=float), np.array(b, dtype=float)
    ma, mb = G._Base(None, pa).changed(G._vertex_keys(pb))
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


def _window_by_definition(a, b):
    """The window of docs/architecture.md section 6 as first written: membership by np.isin."""
    pa, pb = shapely.get_coordinates(a), shapely.get_coordinates(b)
    n = len(pa) + len(pb)
    if n < G.WINDOW_MIN_VERTICES:
        return None
    ma, mb = _isin_masks(pa, pb)
    if int(ma.sum() + mb.sum()) > G.WINDOW_MAX_CHANGED * n:
        return None
    if not ma.any() and not mb.any():
        return ()
    ia, ib = np.flatnonzero(ma), np.flatnonzero(mb)
    ia = ia[~shapely.intersects_xy(b, pa[ia, 0], pa[ia, 1])]
    ib = ib[shapely.intersects_xy(a, pb[ib, 0], pb[ib, 1])]
    if not len(ia) and not len(ib):
        return ()
    pts = np.concatenate([p[np.concatenate([i - 1, i, i + 1]) % len(p)] for p, i in ((pa, ia), (pb, ib)) if len(i)])
    lo, hi = pts.min(axis=0) - G.WINDOW_MARGIN_M, pts.max(axis=0) + G.WINDOW_MARGIN_M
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
    ab = G._Base(base, pa)
    for b, pb in rest:
        assert G._window(ab, b, pb) == _window_by_definition(base, b)
    exact = G.polygonal(shapely.intersection_all(held))
    got = G.intersect_all(held[0], held[1:])
    assert exact.difference(got.buffer(1e-6)).area < 1e-9  # outer
