"""Where two nearly equal sets differ: the windows of fusion (:func:`setfleet.agents.
geometry.intersect_all`) and of the cuts of a shared base (``geometry.cut_from``).

The sets of a fleet are mostly one set cut in a few places (each UAV subtracts what its
camera saw), so fusion cuts its first set only inside a box around where another set
lacks part of it: the *window*, found from the vertices the two do not share. This
module finds it, from vertex coordinates alone (numpy) and a few point queries (GEOS);
it never changes a set. Whatever the window, the result of a fusion stays outer (see
``intersect_all``): a window too small can only leave a set larger.
"""

from __future__ import annotations

import numpy as np
import shapely
from shapely.geometry.base import BaseGeometry

# A window is worth it when the sets share most of their vertices.
WINDOW_MIN_VERTICES = 64
WINDOW_MAX_CHANGED = 0.5  # at most this share of the vertices differ
WINDOW_MARGIN_M = 1.0
WINDOW_MAX_AREA = 0.25  # of the first set's bounding box: a larger window is no short cut
WINDOW_ROUNDING_M = 1e-9  # a vertex this close to a set is on its boundary (see window)
POLYGON = 3  # shapely's type id of a Polygon


def vertex_keys(p: np.ndarray) -> np.ndarray:
    """One integer per vertex, from the bits of its coordinates (a collision can only
    make a window too small: less tight, never less outer)."""
    bits = np.ascontiguousarray(p).view(np.int64)
    return bits[:, 0] * np.int64(0x9E3779B97F4A7C15 - (1 << 64)) ^ bits[:, 1]


class Base:
    """The first set of a fusion, with what every window against it needs: its
    vertices, their keys, and the keys sorted once (``uniq``, with ``inv`` mapping each
    vertex to its key there)."""

    __slots__ = ("g", "p", "uniq", "inv", "rings")

    def __init__(self, g: BaseGeometry, p: np.ndarray):
        self.g, self.p = g, p
        self.uniq, self.inv = np.unique(vertex_keys(p), return_inverse=True)
        self.rings = None  # its ring sizes, when a window first needs them

    def changed(self, kb: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """(base's vertices whose key b lacks, b's vertices whose key the base lacks), as
        masks: ``x not in y`` both ways, with one search of b's keys in the base's."""
        u = self.uniq
        i = np.minimum(np.searchsorted(u, kb), len(u) - 1)
        hit = u[i] == kb
        present = np.zeros(len(u), dtype=bool)
        present[i[hit]] = True
        return ~present[self.inv], ~hit


def ring_sizes(g: BaseGeometry, n: int | None = None) -> np.ndarray:
    """The vertex count of each ring of g, in the order of ``shapely.get_coordinates``
    (each part's shell, then its holes); ``n``, g's vertex count when known. Most sets
    are one polygon without holes, whose one ring is all of its vertices: read without
    making a geometry of each ring."""
    if n is not None and shapely.get_type_id(g) == POLYGON and shapely.get_num_interior_rings(g) == 0:
        return np.array([n])
    return shapely.get_num_coordinates(shapely.get_rings(shapely.get_parts(g)))


def ring_neighbours(sizes: np.ndarray, idx: np.ndarray) -> np.ndarray:
    """idx (indices into a set's vertices) with the vertices before and after each along
    its own ring. A ring's last vertex repeats its first, so the ring has m - 1 distinct
    places and the neighbours wrap within them, never into the next ring."""
    if len(sizes) == 1:
        m = max(int(sizes[0]) - 1, 1)
        return np.concatenate([(idx - 1) % m, idx, (idx + 1) % m])
    ends = np.cumsum(sizes)
    r = np.searchsorted(ends, idx, side="right")
    start, m = ends[r] - sizes[r], np.maximum(sizes[r] - 1, 1)
    pos = idx - start
    return np.concatenate([start + (pos - 1) % m, idx, start + (pos + 1) % m])


def around(b: BaseGeometry, q: np.ndarray) -> BaseGeometry:
    """b within the bounding box of the points q grown by the window margin: for each
    point of q, the same answer as b to "inside, or within WINDOW_ROUNDING_M", read off
    fewer vertices (b as it is if GEOS fails)."""
    lo, hi = q.min(axis=0) - WINDOW_MARGIN_M, q.max(axis=0) + WINDOW_MARGIN_M
    try:
        return shapely.clip_by_rect(b, lo[0], lo[1], hi[0], hi[1])
    except shapely.errors.GEOSException:
        return b


def window(a: Base, b: BaseGeometry, pb: np.ndarray) -> tuple[float, float, float, float] | None:
    """A box around where a (the base, see :class:`Base`) has points that b (vertices
    pb) lacks, judged by the vertices the two do not share: a's outside b, b's inside a,
    with their neighbours along their ring (an edge between two shared vertices may cut
    across). A's own cuts (its vertices inside b, b's outside a) take nothing from b and
    are left out. None when too much differs for a box to help; () when nothing does.

    A vertex of a outside b by at most WINDOW_ROUNDING_M is the overlay's rounding of a
    point on b's boundary (a camera's edge meeting a shared edge: 1e-13 m measured,
    against 1e-6 m and more for any vertex a real cut leaves), and marks nothing that b
    lacks; counted, it stretched a window from one camera's cut to another's, and sent
    most of a fleet's sets to the full overlay. A's vertices inside b (its own cuts,
    about half of those b lacks) are found first by the cheaper point-in-set query;
    only the rest are measured against b.
    """
    pa = a.p
    n = len(pa) + len(pb)
    if n < WINDOW_MIN_VERTICES:
        return None
    ma, mb = a.changed(vertex_keys(pb))
    changed = int(np.count_nonzero(ma) + np.count_nonzero(mb))
    if changed > WINDOW_MAX_CHANGED * n:
        return None
    if changed == 0:
        return ()
    ia, ib = np.flatnonzero(ma), np.flatnonzero(mb)
    if len(ia):
        near = around(b, pa[ia])
        ia = ia[~shapely.intersects_xy(near, pa[ia, 0], pa[ia, 1])]
        if len(ia):
            ia = ia[~shapely.dwithin(near, shapely.points(pa[ia]), WINDOW_ROUNDING_M)]
    if len(ib):
        ib = ib[shapely.intersects_xy(a.g, pb[ib, 0], pb[ib, 1])]
    if not len(ia) and not len(ib):
        return ()
    pts = []
    if len(ia):
        if a.rings is None:
            a.rings = ring_sizes(a.g, len(pa))
        pts.append(pa[ring_neighbours(a.rings, ia)])
    if len(ib):
        pts.append(pb[ring_neighbours(ring_sizes(b, len(pb)), ib)])
    pts = np.concatenate(pts) if len(pts) > 1 else pts[0]
    lo, hi = pts.min(axis=0) - WINDOW_MARGIN_M, pts.max(axis=0) + WINDOW_MARGIN_M
    return float(lo[0]), float(lo[1]), float(hi[0]), float(hi[1])
