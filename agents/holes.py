"""Sets between UAVs without the buildings' holes (issue 13; docs/architecture.md, section 8).

Zbar, and any set that has grown over the town, holds every building as a hole: the
free space is what targets can be in, and the estimator keeps every set inside it. On a
24-UAV town those holes were 370 of Zbar's 550-950 vertices, sent, decoded and overlaid
by every neighbour every step, though every UAV knows the free space from the scenario.
So an estimate carries its sets with those holes filled, and a UAV puts them back once,
after fusing.

Soundness (every set stays outer). Let F be the free space and H_1 .. H_n its holes.
``fill`` takes out of a set S only a hole h of S whose ring is, vertex for vertex up to
1e-6 m, the ring of some H_i; then fill(S) = S union h union ..., a superset of S, so
it holds every target S holds. And fill(S) intersected with F is S: what was added is
h, which lies in H_i grown by at most 1e-6 m, so outside F but for a sliver along the
wall of at most that width (which only enlarges the set). Fusion (eqs 12-13) intersects
sets that each hold the target, and so does it on filled sets: fill(A) meet fill(B)
holds A meet B, and meets F in (fill(A) meet F) meet (fill(B) meet F) = A meet B. So
``restore``, the fused set meet F, gives the fusion of the sets themselves. It puts back
the holes the fused set holds as the rings they were (see ``Holes.restore`` for why
that is the meet), and where that is not a valid polygon it takes the meet with F by an
overlay, an outer bound of it where GEOS fails (``geometry.intersect`` keeps the smaller
operand, which holds the result). Nothing else changes: the UAV predicts, corrects and
plans on sets inside F, as before.
"""

from __future__ import annotations

import numpy as np
import shapely
from shapely.geometry import MultiPolygon, Polygon
from shapely.geometry.base import BaseGeometry

from setfleet.agents import estimator as E
from setfleet.agents import geometry as G

KEY_DECIMALS = 6  # rings equal to 1e-6 m: GEOS copies a hole's vertices from the free space


def ring_key(coords: np.ndarray) -> bytes:
    """A ring's vertices (closing one dropped, rounded) from its smallest vertex on, in the
    direction whose next vertex is the smaller: the same key wherever a ring starts and
    whichever way it turns."""
    p = np.round(np.asarray(coords)[:-1, :2], KEY_DECIMALS) + 0.0  # + 0.0: -0.0 is 0.0
    if len(p) < 3:
        return b""
    i = int(np.lexsort((p[:, 1], p[:, 0]))[0])
    fwd = np.roll(p, -i, axis=0)
    back = np.roll(fwd[::-1], 1, axis=0)
    a, b = fwd[1], back[1]
    return (fwd if (a[0], a[1]) <= (b[0], b[1]) else back).tobytes()


class Holes:
    """The holes of the free space, to fill in a set and to put back."""

    def __init__(self, free: BaseGeometry):
        self.free = free
        rings = [r for p in getattr(free, "geoms", [free]) for r in p.interiors]
        self.rings = rings
        self.keys = {ring_key(shapely.get_coordinates(r)) for r in rings}
        self.boxes = np.array([r.bounds for r in rings]).reshape(-1, 4)  # xmin, ymin, xmax, ymax
        # A ring is worth its key only if its box is a hole's (to the nearest cm).
        self.box_keys = {tuple(np.round(b, 2)) for b in self.boxes}
        pts = np.array([Polygon(r).representative_point().coords[0] for r in rings]).reshape(-1, 2)
        self.xs, self.ys = pts[:, 0], pts[:, 1]  # a point inside each hole
        # id -> (set, its filled or restored counterpart), from this call and the one before.
        # A UAV's sets are mostly those of the step before, and fill and restore undo each
        # other: the fused set it restored comes back to be filled, and is then the set it
        # filled, the very object, which its neighbours' fusion and decoding know already.
        self._before: dict[int, tuple[BaseGeometry, BaseGeometry]] = {}
        self._now: dict[int, tuple[BaseGeometry, BaseGeometry]] = {}

    def __bool__(self) -> bool:
        return bool(self.keys)

    def turn(self) -> None:
        """A new call on an estimate: what the last one paired is remembered, the rest dropped."""
        self._before, self._now = self._now, {}

    def paired(self, g: BaseGeometry, f) -> BaseGeometry:
        """f(g), or the set that g came from by the inverse of f in this call or the last."""
        for memo in (self._now, self._before):
            hit = memo.get(id(g))
            if hit is not None and hit[0] is g:
                out = hit[1]
                break
        else:
            out = f(g)
        self._now[id(g)] = (g, out)
        self._now[id(out)] = (out, g)
        return out

    def fill(self, g: BaseGeometry) -> BaseGeometry:
        """g without the holes that are holes of the free space (g itself if none)."""
        if g.is_empty or not self.keys:
            return g
        parts, changed = [], False
        for p in getattr(g, "geoms", [g]):
            inner = p.interiors
            if not len(inner):
                parts.append(p)
                continue
            boxes = np.round(shapely.bounds(np.asarray(inner, dtype=object)), 2)
            kept = [r for r, b in zip(inner, boxes)
                    if tuple(b) not in self.box_keys or ring_key(shapely.get_coordinates(r)) not in self.keys]
            if len(kept) < len(inner):
                changed = True
                p = Polygon(p.exterior, kept)
            parts.append(p)
        if not changed:
            return g
        if len(parts) == 1:
            return parts[0]  # a polygon less some of its holes is valid
        out = MultiPolygon(parts)
        # Parts lie in the free space, so none lies in a filled hole; rounding aside.
        return out if out.is_valid else g

    def restore(self, g: BaseGeometry) -> BaseGeometry:
        """g within the free space: the holes back.

        A set fused from filled sets holds a hole of the free space whole, when every set
        fused had it filled, or none of its inside (a set inside the free space has none;
        a ring back in ``fill`` only where it was a hole). So the holes it holds are those
        with their inner point in it, and they go back in as the rings they were: no
        overlay. (A set simplified past the vertex cap may reach a little into a building:
        that sliver, outer, stays.) If that gives an invalid polygon, the overlay with the
        free space instead."""
        if g.is_empty or not self.keys:
            return g
        x0, y0, x1, y1 = g.bounds
        b = self.boxes
        near = np.flatnonzero((b[:, 0] < x1) & (b[:, 2] > x0) & (b[:, 1] < y1) & (b[:, 3] > y0))
        if not len(near):
            return g  # no hole within reach: g is in the free space already
        near = near[shapely.contains_xy(g, self.xs[near], self.ys[near])]
        if not len(near):
            return g
        parts = list(getattr(g, "geoms", [g]))
        holes: list[list] = [list(p.interiors) for p in parts]
        for i in near:
            k = 0 if len(parts) == 1 else int(np.flatnonzero(shapely.contains_xy(np.asarray(parts, dtype=object), self.xs[i], self.ys[i]))[0])
            holes[k].append(self.rings[i])
        polys = [Polygon(p.exterior, h) for p, h in zip(parts, holes)]
        out = polys[0] if len(polys) == 1 else MultiPolygon(polys)
        return out if out.is_valid else G.intersect(g, G.near(self.free, g))


def _each_set(est: E.SetEstimate, f) -> E.SetEstimate:
    """f on every set of est (targets, Zbar, layers), once per distinct object, so that
    sets that were one object stay one (the wire and the estimator rely on it)."""
    done: dict[int, BaseGeometry] = {}

    def once(g: BaseGeometry) -> BaseGeometry:
        if id(g) not in done:
            done[id(g)] = f(g)
        return done[id(g)]

    if est.plain:
        return E.SetEstimate({j: once(z) for j, z in est.targets.items()}, once(est.undetected))
    q = est.q
    return E._assemble({j: tuple(map(once, est.family(j, q))) for j in est.targets}, tuple(map(once, est.family(None, q))),
                       est, est.tentative, est.proven_false)


def fill(est: E.SetEstimate, holes: Holes) -> E.SetEstimate:
    """An estimate for the wire: every set without the free space's holes."""
    if not holes:
        return est
    holes.turn()
    return _each_set(est, lambda g: holes.paired(g, holes.fill))


def restore(est: E.SetEstimate, holes: Holes) -> E.SetEstimate:
    """A fused estimate back in the free space."""
    if not holes:
        return est
    holes.turn()
    return _each_set(est, lambda g: holes.paired(g, holes.restore))
