"""Outer set operations on the ground plane (ARCHITECTURE.md section 6).

Every function here returns a set that contains the exact result: arcs are
circumscribed, boxes are swept exactly, and a small margin absorbs floating-point
rounding of the overlay. The estimator uses nothing else to change a set.
"""

from __future__ import annotations

import math

import numpy as np
import shapely
from shapely.geometry import MultiPolygon, Polygon
from shapely.geometry.base import BaseGeometry, BaseMultipartGeometry

# Rounding margin, in metres: far above the overlay's rounding (about 1e-10 m for
# coordinates of a few km) and far below anything a person would measure.
EPS_M = 1e-6
QUAD_SEGS = 8
EMPTY = MultiPolygon()


def polygonal(g: BaseGeometry) -> BaseGeometry:
    """Only the areal part of an overlay result (lines and points have no area)."""
    if g.is_empty:
        return EMPTY
    if isinstance(g, (Polygon, MultiPolygon)):
        return g
    parts = [p for p in shapely.get_parts(g) if isinstance(p, (Polygon, MultiPolygon)) and not p.is_empty]
    if not parts:
        return EMPTY
    return shapely.union_all(parts)


def dilate_disk(g: BaseGeometry, r: float) -> BaseGeometry:
    """An outer bound of the Minkowski sum of g with the disk of radius r.

    Shapely's buffer inscribes its arcs in the circle, so a plain ``buffer(r)`` cuts
    into the true sum. The guidance's ``r / cos(pi / (4 quad_segs))`` would circumscribe
    arcs of exactly one angle quantum ``q = pi / (2 quad_segs)``, but GEOS rounds the
    number of segments of a corner's fillet to the *nearest* integer
    (``nSegs = int(angle / q + 0.5)``): a corner turning by just under 1.5 q gets a
    single chord spanning 1.5 q, whose middle lies at ``r cos(0.75 q)`` from the
    vertex (6 cm short for r = 10 m). No chord spans 2 q or more, so buffering by
    ``r / cos(q)`` circumscribes every fillet.
    """
    if r <= 0 or g.is_empty:
        return g
    rr = r / math.cos(math.pi / (2 * QUAD_SEGS)) + EPS_M
    return polygonal(g.buffer(rr, quad_segs=QUAD_SEGS))


def _curves(g: BaseGeometry) -> list[np.ndarray]:
    """The coordinates of every ring, line and point of g, whatever its nesting."""
    out = []
    for part in shapely.get_parts(g):
        if isinstance(part, BaseMultipartGeometry):  # a collection inside a collection
            out.extend(_curves(part))
        elif isinstance(part, Polygon):
            out.extend(np.asarray(ring.coords)[:, :2] for ring in shapely.get_rings(part))
        elif not part.is_empty:
            out.append(np.asarray(part.coords)[:, :2])
    return out


def dilate_box(g: BaseGeometry, r: float) -> BaseGeometry:
    """The Minkowski sum of g with the square [-r, r]^2, exact (plus EPS_M).

    The sum of a polygon with a convex set is the polygon together with every edge
    swept by the set; a swept edge is the convex hull of the edge's ends moved to the
    square's corners. Every ring of every part counts: holes shrink, and each polygon
    of a MultiPolygon grows (``shapely.get_rings`` alone returns nothing for a
    MultiPolygon, which would leave it undilated).
    """
    if r <= 0 or g.is_empty:
        return g
    rr = r + EPS_M
    corners = np.array([[-rr, -rr], [rr, -rr], [rr, rr], [-rr, rr]])
    hulls = []
    for c in _curves(g):
        if len(c) == 1:
            c = np.vstack([c, c])  # a point: its square
        a, b = c[:-1], c[1:]
        pts = np.concatenate([a[:, None, :] + corners, b[:, None, :] + corners], axis=1)  # (n, 8, 2)
        hulls.extend(shapely.convex_hull(shapely.multipoints(pts)))
    return polygonal(shapely.union_all([g, *hulls]))


def measurement_box(y: tuple[float, float], w: tuple[float, float]) -> Polygon:
    """The pre-image y - [w] of eq 8, grown by the rounding margin."""
    return grown_box((y[0] - w[0], y[1] - w[1], y[0] + w[0], y[1] + w[1]))


def grown_box(b: tuple[float, float, float, float]) -> Polygon:
    """A box [xmin, ymin, xmax, ymax] (a received pre-image) grown by the rounding margin."""
    return shapely.box(b[0] - EPS_M, b[1] - EPS_M, b[2] + EPS_M, b[3] + EPS_M)


def erode(g: BaseGeometry, margin: float) -> BaseGeometry:
    """A subset of g: what may safely be subtracted as 'seen and empty'."""
    if g.is_empty:
        return EMPTY
    return polygonal(g.buffer(-margin, join_style="mitre"))


def intersect(a: BaseGeometry, b: BaseGeometry) -> BaseGeometry:
    return polygonal(a.intersection(b))


def subtract(a: BaseGeometry, b: BaseGeometry) -> BaseGeometry:
    if b.is_empty:
        return a
    return polygonal(a.difference(b))


def outer_simplify(g: BaseGeometry, tol: float) -> BaseGeometry:
    """Fewer vertices, still a superset: simplify within tol, then dilate by tol.

    Douglas-Peucker keeps every point of g within tol of the result (Hausdorff
    distance <= tol), so the dilation by tol covers g. The area added is at most
    perimeter x tol x 1.04 (mitre corners) on top of the simplification's error.
    """
    if g.is_empty or tol <= 0:
        return g
    s = polygonal(shapely.simplify(g, tol, preserve_topology=True))
    return polygonal(s.buffer(tol * (1 + 1e-6) + EPS_M, join_style="mitre", mitre_limit=2.0))


def vertex_count(g: BaseGeometry) -> int:
    return int(shapely.get_num_coordinates(g))
