"""The vertex cap's simplification (setfleet.agents.simplify.outer_simplify) is outer
however the simplifier places its chords: the dilation is by the farthest a dropped
vertex lies from its chord, measured, never by the tolerance asked for."""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pytest
import shapely
from hypothesis import given, settings
from hypothesis import strategies as st
from shapely.geometry import MultiPolygon, Polygon, box

from setfleet.agents import geometry as G
from setfleet.agents import simplify as S

DATA = Path(__file__).resolve().parents[1] / "data"


def test_a_set_whose_simplification_goes_past_the_tolerance_is_still_covered():
    # A Zbar of a 24-UAV run (1.5 km town, ring): GEOS 3.14's topology-preserving
    # simplifier drops the ring's first vertex and leaves a vertex 0.35 m from its chord
    # at a tolerance of 0.25 m; dilated by 0.25 m, 0.28 m2 of the set was left out.
    g = shapely.from_wkb((DATA / "simplify_past_tol.wkb").read_bytes())
    s = S.outer_simplify(g, 0.25)
    assert s.covers(g)
    assert G.vertex_count(s) < G.vertex_count(g) / 3
    assert s.area - g.area < g.length * 0.4 * 1.04


def test_the_deviation_is_the_farthest_dropped_vertex_from_its_chord():
    # a square with a bump of 0.3 on its bottom edge, and the square that drops it
    p = np.array([[0, 0], [5, -0.3], [10, 0], [10, 10], [0, 10], [0, 0]], dtype=float)
    q = np.array([[0, 0], [10, 0], [10, 10], [0, 10], [0, 0]], dtype=float)
    assert S.ring_deviation(p, q) == pytest.approx(0.3, abs=1e-12)
    # the same with the ring starting at the dropped vertex (the case GEOS's endpoint removal makes)
    p2 = np.array([[5, -0.3], [10, 0], [10, 10], [0, 10], [0, 0], [5, -0.3]], dtype=float)
    assert S.ring_deviation(p2, q) == pytest.approx(0.3, abs=1e-12)
    assert S.ring_deviation(p, q[::-1].copy()) is None  # not in p's order
    assert S.ring_deviation(p, np.array([[0, 0], [10, 0], [10, 11], [0, 10], [0, 0]], dtype=float)) is None  # a vertex p lacks


@st.composite
def fleet_like_sets(draw):
    """Sets made the way the fleet makes them: a star polygon dilated with GEOS's arcs,
    cut by square footprints, dilated again, its ring starting at a drawn vertex (where
    GEOS 3.12+ may drop the first one and go past the tolerance); sometimes with a hole
    or a second part."""
    n = draw(st.integers(5, 30))
    ang = np.sort(np.asarray(draw(st.lists(st.floats(0, 2 * math.pi), min_size=n, max_size=n))))
    rad = np.asarray(draw(st.lists(st.floats(10, 50), min_size=n, max_size=n)))
    g = Polygon(np.column_stack([rad * np.cos(ang), rad * np.sin(ang)])).buffer(0)
    g = g.buffer(draw(st.floats(2, 15)), quad_segs=8)
    for _ in range(draw(st.integers(0, 3))):
        x, y, w = draw(st.floats(-40, 40)), draw(st.floats(-40, 40)), draw(st.floats(5, 40))
        g = g.difference(box(x - w, y - w, x + w, y + w))
    g = g.buffer(draw(st.floats(1, 5)), quad_segs=8)
    if g.is_empty or g.geom_type != "Polygon":
        return box(0, 0, 10, 10)
    ring = shapely.get_coordinates(g.exterior)[:-1]
    shell = np.roll(ring, -draw(st.integers(0, len(ring) - 1)), axis=0)
    kind = draw(st.integers(0, 3))
    holes = [h.coords for h in g.interiors]
    if kind == 1:
        hole = shapely.Point(0, 0).buffer(draw(st.floats(0.2, 4)), quad_segs=8)
        if Polygon(shell).contains(hole.buffer(1)):
            holes.append(hole.exterior.coords)
    out = Polygon(shell, holes)
    if kind == 2:
        out = MultiPolygon([out, shapely.Point(300, 0).buffer(draw(st.floats(0.05, 20)), quad_segs=8)])
    return out if out.is_valid else out.buffer(0)


@settings(max_examples=400, deadline=None, derandomize=True)
@given(fleet_like_sets(), st.floats(0.05, 1.0))
def test_outer_simplify_covers_every_drawn_set(g, tol):
    # Dilated by the tolerance alone (the code before 25 Dec), 4 of these 400 sets were not covered.
    s = S.outer_simplify(g, tol)
    assert s.is_valid and s.covers(g)
    assert G.vertex_count(s) <= G.vertex_count(g) + 8 * len(shapely.get_parts(g))  # mitre corners add few, if any


def test_a_part_smaller_than_the_tolerance_is_kept():
    # Douglas-Peucker alone collapses a part narrower than the tolerance; the set keeps it
    tiny = box(100, 100, 100.3, 100.2)
    g = MultiPolygon([shapely.Point(0, 0).buffer(30, quad_segs=64), tiny])
    s = S.outer_simplify(g, 1.0)
    assert s.covers(g) and s.covers(tiny)
