"""Outer set operations on the ground plane (docs/architecture.md section 6).

Every function here returns a set that contains the exact result: arcs are
circumscribed, boxes are swept exactly, and a small margin absorbs floating-point
rounding of the overlay. The estimator uses nothing else to change a set.

GEOS returns, very rarely, an invalid polygon from an overlay or a buffer (a hole of
1e-15 m2 nested in another, from nearly coincident edges), and may raise on one: a
neighbour would refuse the set, or the UAV would stop. Every result is checked, and a
failed one is redone with an operand moved by the rounding margin in the outer
direction, else replaced by an operand that holds the exact result. Either way the set
stays outer; ``REPAIRS`` counts what was redone.
"""

from __future__ import annotations

import hashlib
import logging
import math
from collections import Counter

import numpy as np
import shapely
from shapely.geometry import MultiPolygon, Polygon
from shapely.geometry.base import BaseGeometry, BaseMultipartGeometry

from setfleet.agents import windows as W

# Rounding margin, in metres: far above the overlay's rounding (about 1e-10 m for
# coordinates of a few km) and far below anything a person would measure.
EPS_M = 1e-6
QUAD_SEGS = 8
EMPTY = MultiPolygon()
MEMO = None  # a FusionMemo while UAVs share this process (agents/memo.py): intersect_all and cut_all go through it

log = logging.getLogger(__name__)
REPAIRS: Counter[str] = Counter()  # operation -> GEOS results redone


def _geos(op: str, f, *args, **kwargs) -> BaseGeometry | None:
    """The areal part of f(*args), or None when GEOS failed: it raised, or returned an
    invalid polygon (counted and logged)."""
    try:
        out = polygonal(f(*args, **kwargs))
        if out.is_valid:
            return out
        why = shapely.is_valid_reason(out)
    except shapely.errors.GEOSException as exc:
        why = str(exc)
    REPAIRS[op] += 1
    # Not a fault of the run: the result stays outer, and the run's summary counts these.
    log.info("%s: GEOS failed (%s); redone outer", op, why)
    return None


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
    for op, d in (("dilate_disk", rr), ("dilate_disk again", rr + EPS_M)):
        out = _geos(op, shapely.buffer, g, d, quad_segs=QUAD_SEGS)
        if out is not None:
            return out
    # The buffer of a convex polygon is convex, so valid; it holds g's buffer.
    return polygonal(shapely.convex_hull(g).buffer(rr, quad_segs=QUAD_SEGS))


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
    out = _geos("dilate_box", shapely.union_all, [g, *hulls])
    if out is not None:
        return out
    return dilate_disk(g, r * math.sqrt(2))  # the square lies in the disk through its corners


def grown_box(b: tuple[float, float, float, float]) -> Polygon:
    """A box [xmin, ymin, xmax, ymax] (a received pre-image) grown by the rounding margin."""
    return shapely.box(b[0] - EPS_M, b[1] - EPS_M, b[2] + EPS_M, b[3] + EPS_M)


def erode(g: BaseGeometry, margin: float) -> BaseGeometry:
    """A subset of g: what may safely be subtracted as 'seen and empty'."""
    if g.is_empty:
        return EMPTY
    out = _geos("erode", shapely.buffer, g, -margin, join_style="mitre")
    return EMPTY if out is None else out  # nothing is always a subset


def _apart(a: BaseGeometry, b: BaseGeometry) -> bool:
    """The bounding boxes do not meet, so neither do the sets."""
    ax0, ay0, ax1, ay1 = a.bounds
    bx0, by0, bx1, by1 = b.bounds
    return ax1 < bx0 or bx1 < ax0 or ay1 < by0 or by1 < ay0


# The short cuts below return the exact result without an overlay: most sets of a fleet
# are the same set received from several UAVs, or far from a camera's footprint. They
# keep the set as it is (its vertices too), which also keeps it equal to the copies the
# other UAVs hold, so that the next fusion takes the short cut again.

def intersect(a: BaseGeometry, b: BaseGeometry) -> BaseGeometry:
    if a is b:
        return a
    if a.is_empty or b.is_empty or _apart(a, b):
        return EMPTY
    if shapely.equals_exact(a, b, tolerance=0.0):
        return a
    out = _geos("intersect", shapely.intersection, a, b)
    if out is None:
        out = _geos("intersect again", shapely.intersection, a, dilate_disk(b, EPS_M))
    if out is None:  # each operand holds a ∩ b: the smaller valid one
        out = min((a, b), key=lambda g: (not g.is_valid, g.area))
    return out


def near(b: BaseGeometry, a: BaseGeometry) -> BaseGeometry:
    """b within a's bounding box (grown by the window margin): all of b that a can meet.
    A set to fuse is often small next to a Zbar or the free space, whose every building an
    overlay would read. GEOS's rectangle clip is fast but may fail: b itself then."""
    if a.is_empty or shapely.get_num_coordinates(b) < 4 * W.WINDOW_MIN_VERTICES:
        return b
    x0, y0, x1, y1 = a.bounds
    bx0, by0, bx1, by1 = b.bounds
    if x0 <= bx0 and y0 <= by0 and x1 >= bx1 and y1 >= by1:
        return b
    m = W.WINDOW_MARGIN_M
    c = _geos("near", shapely.clip_by_rect, b, x0 - m, y0 - m, x1 + m, y1 + m)
    return b if c is None else c


def _order_key(p: np.ndarray) -> tuple[int, bytes]:
    """The order of the sets of a fusion: by their vertices (p), never by who holds them."""
    return len(p), hashlib.blake2b(p.tobytes(), digest_size=16).digest()


def _distinct(sets: tuple[BaseGeometry, ...]) -> list[tuple[BaseGeometry, np.ndarray]]:
    """Each set once (the first of those equal vertex for vertex, ``equals_exact`` with
    no tolerance), with its vertices. Two sets are compared only when their vertex
    counts and bounds agree, which every pair of equal sets does."""
    out: list[tuple[BaseGeometry, np.ndarray]] = []
    seen: dict[tuple, list[BaseGeometry]] = {}
    for g in sets:
        p = shapely.get_coordinates(g)
        like = seen.setdefault((len(p), g.bounds), [])
        if not any(g is h or shapely.equals_exact(g, h, tolerance=0.0) for h in like):
            like.append(g)
            out.append((g, p))
    return out


def intersect_all(a: BaseGeometry, others: list[BaseGeometry]) -> BaseGeometry:
    """The intersection of a with every set of ``others``: an outer bound, exact in practice.

    The sets are taken in an order fixed by their vertices, not by who holds them, so
    UAVs that fuse the same sets get the same result, vertex for vertex (and the next
    fusion finds them equal: no overlay). The sets of a fleet are mostly one set cut in
    a few places (each UAV subtracts what its camera saw), and an overlay of two nearly
    equal sets spends its time on their shared edges. So the first set, s, is cut only
    near where each b lacks part of it: c_b = W_b minus b, the box W_b with b taken out,
    and the result is s minus the union of the c_b. Each c_b lies outside b, so no point
    of the true intersection is removed, whatever the windows: the result holds it
    (outer). Where W_b covers all of s minus b (:func:`setfleet.agents.windows.window`),
    the result is the intersection itself: s minus (W_b minus b) is s within b, or
    outside W_b where s and b agree. A b whose window would be large is intersected in
    full. (The cut is the
    box minus b rather than s within the box minus b: the same points taken from s, for
    one overlay of b with four edges instead of two with s, whose edges b mostly shares.)
    """
    if any(g.is_empty for g in others) or a.is_empty:
        return EMPTY
    sets = _distinct((a, *others))
    if len(sets) == 1:
        return a
    sets.sort(key=lambda s: _order_key(s[1]))
    return _intersect_sorted(sets) if MEMO is None else MEMO.intersect(sets, _intersect_sorted)


def _intersect_sorted(sets: list[tuple[BaseGeometry, np.ndarray]]) -> BaseGeometry:
    """:func:`intersect_all` of two or more distinct sets (with their vertices), in order."""
    (base, pa), rest_p = sets[0], sets[1:]
    rest = [b for b, _ in rest_p]
    if any(_apart(base, b) for b in rest):
        return EMPTY
    ab = W.Base(base, pa)
    x0, y0, x1, y1 = base.bounds
    small = W.WINDOW_MAX_AREA * (x1 - x0) * (y1 - y0)
    full: list[BaseGeometry] = []
    cuts: list[BaseGeometry] = []
    for b, pb in rest_p:
        w = W.window(ab, b, pb)
        if w is None or (w and (w[2] - w[0]) * (w[3] - w[1]) > small):
            full.append(b)
        elif w:
            bx = shapely.box(*w)
            c = subtract(bx, near(b, bx))
            if not c.is_empty:
                cuts.append(c)
    out = base
    for b in _alike_near(full, base):
        out = intersect(out, near(b, out))
    if cuts and not out.is_empty:
        # The cuts share edges with the set they come from; on rare near-coincident
        # edges GEOS returns an invalid polygon (nested holes). The plain overlay then.
        cut = _geos("intersect_all", lambda: shapely.difference(out, shapely.disjoint_subset_union_all(cuts)))
        if cut is not None:
            return cut
        for b in rest:
            if not any(b is f for f in full):
                out = intersect(out, b)
    return out


def _alike_near(full: list[BaseGeometry], base: BaseGeometry) -> list[BaseGeometry]:
    """The sets of ``full`` within reach of ``base`` (:func:`near`), each once.

    A small base (a target's set) is mostly met by the Zbars of the UAVs that have not
    detected it: on a complete graph of 24, 23 sets that differ only where each camera
    cut them, and are the same set around the base. Clipped to the base's box and put in
    GEOS's normal form (the same point set, its rings in a canonical order and start),
    those are equal vertex for vertex, and one overlay takes them all. Only the order of
    vertices changes, never a point: the intersection is the same set."""
    if len(full) < 3:
        return full
    x0, y0, x1, y1 = base.bounds
    m = W.WINDOW_MARGIN_M
    out = []
    for b in full:
        c = _geos("near", shapely.clip_by_rect, b, x0 - m, y0 - m, x1 + m, y1 + m)
        out.append(shapely.normalize(b if c is None else c))
    return [g for g, _ in _distinct(tuple(out))]


class Based:
    """A set given as ``base`` minus ``region`` (shared bases, issue 13): a neighbour's set
    sent as what its camera cut from a base that both UAVs hold, bit for bit."""

    __slots__ = ("base", "region")

    def __init__(self, base: BaseGeometry, region: BaseGeometry):
        self.base, self.region = base, region


def cut_from(base: BaseGeometry, s: BaseGeometry) -> BaseGeometry | None:
    """A region c such that base minus c is s, for s that is base cut in a few places;
    None when too much of s differs from base for a small region (send s itself).

    c is the window of :func:`setfleet.agents.windows.window` (a box around every place
    where base has points that s lacks) minus s, the cut :func:`intersect_all` takes.
    Sound whatever the box: c lies outside s, so base minus c keeps every point of s
    that base holds, and a base that holds the targets (the prediction of a sound fused
    set) keeps them all.
    Exact where the box covers base minus s and s lies within base, which a correction
    (a prediction minus what a camera saw) always does: base minus c is then s.
    """
    if base.is_empty or s.is_empty or vertex_count(base) + vertex_count(s) < W.WINDOW_MIN_VERTICES:
        return None  # no window for so few vertices (and no cut much smaller than s)
    w = W.window(W.Base(base, shapely.get_coordinates(base)), s, shapely.get_coordinates(s))
    if w is None:
        return None
    if not w:
        return EMPTY
    inside = _geos("cut_from", shapely.clip_by_rect, base, *w)
    if inside is None:
        inside = shapely.box(*w)
    # Not subtract(): where GEOS fails it answers with a superset, outer for a set but
    # not for a cut, which must stay outside s. The set goes in full then.
    return _geos("cut_from", shapely.difference, inside, near(s, inside))


def cut_all(base: BaseGeometry, regions: list[BaseGeometry]) -> BaseGeometry:
    """base minus the union of ``regions``, each once, in an order fixed by its vertices
    (the same on every UAV that holds the same sets); base where GEOS fails (outer)."""
    if base.is_empty:
        return EMPTY
    rs = _distinct(tuple(r for r in regions if not r.is_empty))
    if not rs:
        return base
    rs.sort(key=lambda r: _order_key(r[1]))
    sets = [(base, None), *rs]
    return _cut_sorted(sets) if MEMO is None else MEMO.intersect(sets, _cut_sorted, "cut")


def _cut_sorted(sets: list[tuple[BaseGeometry, np.ndarray | None]]) -> BaseGeometry:
    (base, _), rs = sets[0], sets[1:]
    u = rs[0][0] if len(rs) == 1 else _geos("cut_all union", shapely.disjoint_subset_union_all, [g for g, _ in rs])
    out = None if u is None else _geos("cut_all", shapely.difference, base, u)
    return base if out is None else out


def meet(sets: list[BaseGeometry | Based]) -> BaseGeometry:
    """The intersection of ``sets``, where a :class:`Based` set is its base minus its
    region: the regions cut from one base are subtracted from it once, in one overlay,
    where each of those sets in full would take one overlay each (:func:`intersect_all`
    with the rest). The same point set as the intersection of the sets in full."""
    full = [g for g in sets if not isinstance(g, Based)]
    groups: dict[int, tuple[BaseGeometry, list[BaseGeometry]]] = {}
    for g in sets:
        if isinstance(g, Based):
            groups.setdefault(id(g.base), (g.base, []))[1].append(g.region)
    full += [cut_all(base, regions) for base, regions in groups.values()]
    return intersect_all(full[0], full[1:])


def union(sets: list[BaseGeometry]) -> BaseGeometry:
    """The union of ``sets`` (their areas); where GEOS fails, the union of slightly
    dilated copies, else the box around them all: either holds it."""
    out = _geos("union", shapely.union_all, sets)
    if out is None:
        out = _geos("union again", shapely.union_all, [dilate_box(g, EPS_M) for g in sets])
    if out is None:
        b = np.array([g.bounds for g in sets if not g.is_empty]).reshape(-1, 4)
        out = shapely.box(b[:, 0].min(), b[:, 1].min(), b[:, 2].max(), b[:, 3].max()) if len(b) else EMPTY
    return out


def subtract(a: BaseGeometry, b: BaseGeometry) -> BaseGeometry:
    if a.is_empty or b.is_empty or _apart(a, b):
        return a
    out = _geos("subtract", shapely.difference, a, b)
    if out is None:
        out = _geos("subtract again", shapely.difference, a, erode(b, EPS_M))
    return a if out is None else out


def vertex_count(g: BaseGeometry) -> int:
    return int(shapely.get_num_coordinates(g))
