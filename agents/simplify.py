"""The vertex cap's simplification: fewer vertices, still a superset of the set
(docs/architecture.md, section 6). :func:`outer_simplify` is the one entry; the rest is
how it measures the dilation that makes it outer."""

from __future__ import annotations

import numpy as np
import shapely
from shapely.geometry import MultiPolygon, Polygon
from shapely.geometry.base import BaseGeometry

from setfleet.agents import geometry as G
from setfleet.agents import windows as W


def outer_simplify(g: BaseGeometry, tol: float) -> BaseGeometry:
    """Fewer vertices, still a superset: simplify within about tol, then dilate by d,
    the farthest any dropped vertex lies from the chord that replaced it (tol or less
    in theory; GEOS 3.12+ may drop a ring's first vertex and go past tol: 0.35 m at a
    tol of 0.25 m, in 34 of 2,229 sets of a 24-UAV run, which a dilation by tol left
    uncovered by up to 0.28 m2). d is measured, never assumed.

    Why the dilation by d covers g. Douglas-Peucker keeps some vertices of a ring, in
    their cyclic order, and replaces each run of the others by the chord between two
    kept ones. Map each dropped vertex to its foot on its chord and every edge
    linearly between: each point of the ring moves by at most d (the distance between
    corresponding points is convex along an edge), and sliding each point along its
    move deforms the ring into the simplified one. A point x of g outside the
    simplified set s is crossed by that deformation of some ring (where no ring crosses
    x, x is inside as many rings as before, and g and s are valid, so x is inside
    exactly when it was), so x lies on a move of at most d and is within d of s. That
    needs every ring kept as a ring: a hole that collapses may go (s only grows; a part
    inside it would then overlap s, which is not valid, and is refused), a shell may not.
    The area added is at most perimeter x d x 1.04 (mitre corners) on top of the
    simplification's error.

    GEOS's Douglas-Peucker on a polygon mends what it makes invalid with a zero buffer,
    which may drop a lobe, so it runs here on each ring alone; where a shell collapses
    or the rings cross, GEOS's topology-preserving simplifier (which keeps every ring,
    none crossing: the same argument) does it instead, at four times the cost (24 UAVs
    on a ring: 96 % of the sets come out the same either way). A set whose vertices
    cannot be matched to the simplified ones (a ring that passes a point twice) is kept
    as it is.
    """
    if g.is_empty or tol <= 0:
        return g
    s = _simplify_rings(g, tol)
    if s is None:
        s = G._geos("simplify", shapely.simplify, g, tol, preserve_topology=True)
    d = None if s is None else deviation(g, s)
    if d is None:
        return g
    out = G._geos("outer_simplify", shapely.buffer, s, max(tol, d) * (1 + 1e-6) + G.EPS_M, join_style="mitre", mitre_limit=2.0)
    return g if out is None else out


def _simplify_rings(g: BaseGeometry, tol: float) -> BaseGeometry | None:
    """Douglas-Peucker within tol on each ring of g alone, the rings put back as they
    were; None where a shell collapses or the result is not valid (or GEOS fails)."""
    try:
        parts = shapely.get_parts(g)
        holes = shapely.get_num_interior_rings(parts)
        rings = shapely.simplify(shapely.get_rings(parts), tol, preserve_topology=False)
        n = shapely.get_num_coordinates(rings)
        polys, i = [], 0
        for k in holes.tolist():
            if n[i] < 4:
                return None
            polys.append(Polygon(rings[i], [h for h, m in zip(rings[i + 1:i + 1 + k], n[i + 1:i + 1 + k]) if m >= 4]))
            i += 1 + k
        out = polys[0] if len(polys) == 1 and shapely.get_type_id(g) == W.POLYGON else MultiPolygon(polys)
        return out if out.is_valid else None
    except (shapely.errors.GEOSException, ValueError):
        return None


def deviation(g: BaseGeometry, s: BaseGeometry) -> float | None:
    """The largest distance from a vertex of g to the chord of s that replaced it, over
    every ring of g that s keeps (s: g simplified ring by ring, its parts and rings in
    g's order, a collapsed hole left out); None where a ring of s is not one of g's
    simplified."""
    gp, sp = shapely.get_parts(g), shapely.get_parts(s)
    if len(gp) != len(sp):
        return None
    worst = 0.0
    for a, b in zip(gp, sp):
        if shapely.get_num_interior_rings(a) == 0:  # most sets: one ring, read whole
            d = ring_deviation(shapely.get_coordinates(a), shapely.get_coordinates(b))
            if d is None or shapely.get_num_interior_rings(b):
                return None
            worst = max(worst, d)
            continue
        ga = [shapely.get_coordinates(r) for r in shapely.get_rings(a)]
        sb = [shapely.get_coordinates(r) for r in shapely.get_rings(b)]
        d = ring_deviation(ga[0], sb[0])  # shell to shell
        if d is None:
            return None
        worst, j = max(worst, d), 1
        for q in sb[1:]:  # each hole of s is the next hole of g that it fits
            while j < len(ga):
                d = ring_deviation(ga[j], q)
                j += 1
                if d is not None:
                    worst = max(worst, d)
                    break
            else:
                return None
    return worst


def ring_deviation(p: np.ndarray, q: np.ndarray) -> float | None:
    """For a closed ring p and q, a closed ring of some of p's vertices in p's cyclic
    order: the farthest a vertex of p lies from the chord of q that replaced it; None
    if q is not such a ring of p's. A vertex repeated in a row counts once."""
    p, q = _no_repeats(p), _no_repeats(q)
    m, k = len(p) - 1, len(q) - 1
    if k < 3 or m < k:
        return None
    pc = p[:m, 0] + 1j * p[:m, 1]  # exact; complex numbers sort by x, then y
    order = np.argsort(pc)
    sp = pc[order]
    qc = q[:k, 0] + 1j * q[:k, 1]
    pos = np.searchsorted(sp, qc)
    if pos.max() >= m or not np.array_equal(sp[pos], qc) or np.any(sp[1:] == sp[:-1]):
        return None  # q holds a vertex that p lacks, or p passes a point twice (which one q kept is not known)
    idx = order[pos]
    if np.count_nonzero(idx[1:] < idx[:-1]) + (idx[0] < idx[-1]) != 1:
        return None  # not in p's cyclic order
    kept = np.sort(idx)
    c = np.searchsorted(kept, np.arange(m), side="right") - 1  # each vertex's chord: kept[c] to kept[c + 1]
    a, b = p[kept[c]], p[kept[(c + 1) % k]]
    ab, ax = b - a, p[:m] - a
    t = np.clip((ax * ab).sum(axis=1) / np.maximum((ab * ab).sum(axis=1), 1e-300), 0.0, 1.0)
    e = ax - t[:, None] * ab
    return float(np.sqrt((e * e).sum(axis=1).max()))


def _no_repeats(p: np.ndarray) -> np.ndarray:
    keep = np.ones(len(p), dtype=bool)
    keep[1:] = (p[1:] != p[:-1]).any(axis=1)
    return p if keep.all() else p[keep]
