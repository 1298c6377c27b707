"""Sets between UAVs without the buildings' holes (issue 13; docs/architecture.md, section 8).

Zbar, and any set that has grown over the town, holds every building as a hole: the
free space is what targets can be in, and the estimator keeps every set inside it. On a
24-UAV town those holes were 370 of Zbar's 550-950 vertices, sent, decoded and overlaid
by every neighbour every step, though every UAV knows the free space from the scenario.
So an estimate carries its sets with those holes filled, and a UAV puts them back once,
after fusing.

Soundness (every set stays outer). Let F be the free space and H_1 .. H_n its holes.
``fill`` only takes holes out of a set S, so fill(S) = S union h union ... is a
superset of S: it holds every target S holds, whichever holes it fills. It fills a
hole h of S whose box, vertex count and enclosed area are, to 1e-6, those of some H_i:
then h is H_i (GEOS copies the free space's vertices into the holes it leaves), and
fill(S) meet F is S. (A hole that matched without being a building would make fill(S)
meet F larger than S: still outer, only less tight.) Fusion (eqs 12-13) intersects
sets that each hold the target, and so does it on filled sets: fill(A) meet fill(B)
holds A meet B, and meets F in (fill(A) meet F) meet (fill(B) meet F) = A meet B. So
``restore``, the fused set meet F, gives the fusion of the sets themselves. It puts back
the holes the fused set holds as the rings they were (see ``Holes.restore`` for why
that is the meet), and where that is not a valid polygon it takes the meet with F by an
overlay, an outer bound of it where GEOS fails (``geometry.intersect`` keeps the smaller
operand, which holds the result).

Prediction (moving targets) grows a fused set filled. Met with F, that is the growth
of the set itself: a filled hole h was a hole of S, so its border lies in S's closure,
and a point of F within reach of h is within reach of that border (the segment to h
leaves F through it), so within reach of S. It costs a third: 11 ms instead of 43 for a
Zbar of a 48-UAV town, 1,471 vertices filled against 2,887. The growth keeps the holes
it grew from filled and takes out the other buildings only (``estimator.Motion.grow``),
so the UAV corrects filled sets, and a view takes out whole the buildings it meets
(``estimator.correct``): every set holds each building whole or not at all, which is
what ``restore`` needs. Static sets are not grown, and stay inside F.
"""

from __future__ import annotations

import numpy as np
import shapely
from shapely.geometry import MultiPolygon, Polygon
from shapely.geometry.base import BaseGeometry

from setfleet.agents import estimator as E
from setfleet.agents import geometry as G

KEY_DECIMALS = 6  # rings equal to 1e-6 m: GEOS copies a hole's vertices from the free space


def ring_keys(rings: np.ndarray) -> list[tuple]:
    """Each ring's box, vertex count and enclosed area, rounded: what a hole of a set must
    share with a hole of the free space to be taken for it. (A ring that shared them
    without being it would be filled all the same: a larger set, still outer; for a
    building's rectangle they make it that rectangle.) All in GEOS, a ring at a time in C."""
    if not len(rings):
        return []
    b = np.round(shapely.bounds(rings), KEY_DECIMALS) + 0.0  # + 0.0: -0.0 is 0.0
    n = shapely.get_num_coordinates(rings)
    a = np.round(shapely.area(shapely.polygons(rings)), KEY_DECIMALS - 2) + 0.0
    return list(zip(*b.T.tolist(), n.tolist(), a.tolist()))


class Holes:
    """The holes of the free space, to fill in a set and to put back."""

    def __init__(self, free: BaseGeometry):
        self.free = free
        rings = [r for p in getattr(free, "geoms", [free]) for r in p.interiors]
        self.rings = rings
        self.keys = set(ring_keys(np.asarray(rings, dtype=object)))
        self.boxes = np.array([r.bounds for r in rings]).reshape(-1, 4)  # xmin, ymin, xmax, ymax
        pts = np.array([Polygon(r).representative_point().coords[0] for r in rings]).reshape(-1, 2)
        self.xs, self.ys = pts[:, 0], pts[:, 1]  # a point inside each hole
        # (id, operation) -> (set, what the operation gives of it), from this call and the
        # one before. A UAV's sets are mostly those of the step before, and fill and
        # restore undo each other: the fused set it restored comes back to be filled, and
        # is then the set it filled, the very object, which its neighbours' fusion and
        # decoding know already. That inverse holds for restore always (a fused set holds
        # each building whole or not at all), and for fill only where the set filled lay
        # in the free space: a prediction that holds buildings whole is no restored set,
        # and taking it for one published it with its buildings in it.
        self._before: dict[tuple[int, str], tuple[BaseGeometry, BaseGeometry]] = {}
        self._now: dict[tuple[int, str], tuple[BaseGeometry, BaseGeometry]] = {}

    def __bool__(self) -> bool:
        return bool(self.keys)

    def turn(self) -> None:
        """A new call on an estimate: what the last one paired is remembered, the rest dropped."""
        self._before, self._now = self._now, {}

    def paired(self, g: BaseGeometry, f) -> BaseGeometry:
        """f(g) (``fill`` or ``restore``), or the set that g came from by the inverse of f
        in this call or the last."""
        op = f.__name__
        for memo in (self._now, self._before):
            hit = memo.get((id(g), op))
            if hit is not None and hit[0] is g:
                out = hit[1]
                break
        else:
            out = f(g)
        self._now[(id(g), op)] = (g, out)
        if out is not g and (op == "restore" or not self._holds_one(g)):
            self._now[(id(out), "fill" if op == "restore" else "restore")] = (out, g)
        return out

    def _near(self, g: BaseGeometry) -> np.ndarray:
        """The holes whose box meets g's."""
        x0, y0, x1, y1 = g.bounds
        b = self.boxes
        return np.flatnonzero((b[:, 0] < x1) & (b[:, 2] > x0) & (b[:, 1] < y1) & (b[:, 3] > y0))

    def _holds_one(self, g: BaseGeometry) -> bool:
        """Whether g holds some building (its inner point), as a set grown filled does."""
        near = self._near(g)
        return bool(len(near)) and bool(shapely.contains_xy(g, self.xs[near], self.ys[near]).any())

    def fill(self, g: BaseGeometry) -> BaseGeometry:
        """g without the holes that are holes of the free space (g itself if none)."""
        if g.is_empty or not self.keys:
            return g
        polys = shapely.get_parts(g)
        inner = shapely.get_num_interior_rings(polys)
        if not inner.any():
            return g
        rings = shapely.get_rings(polys)  # each part's shell, then its holes
        keys = ring_keys(rings)
        parts, changed, at = [], False, 0
        for p, n in zip(polys, inner.tolist()):
            holes = range(at + 1, at + 1 + n)
            kept = [rings[i] for i in holes if keys[i] not in self.keys]
            at += 1 + n
            if len(kept) < n:
                changed = True
                p = Polygon(rings[at - 1 - n], kept)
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
        near = self._near(g)
        if not len(near):
            return g  # no hole within reach: g is in the free space already
        parts = list(getattr(g, "geoms", [g]))
        holes: list[list] = [list(p.interiors) for p in parts]
        found = False
        for p, h in zip(parts, holes):
            inside = near[shapely.contains_xy(p, self.xs[near], self.ys[near])]
            h.extend(self.rings[i] for i in inside)
            found = found or len(inside) > 0
        if not found:
            return g
        polys = [Polygon(p.exterior, h) for p, h in zip(parts, holes)]
        out = polys[0] if len(polys) == 1 else MultiPolygon(polys)
        return out if out.is_valid else G.intersect(g, G.near(self.free, g))


def _each_set(est: E.SetEstimate, f, layers: bool = True) -> E.SetEstimate:
    """f on every set of est (targets, Zbar, and the layers unless ``layers`` is False),
    once per distinct object, so that sets that were one object stay one (the wire and
    the estimator rely on it): a layer left out that is its published set's very object
    takes f of it too."""
    done: dict[int, BaseGeometry] = {}

    def once(g: BaseGeometry) -> BaseGeometry:
        if id(g) not in done:
            done[id(g)] = f(g)
        return done[id(g)]

    if est.plain:
        return E.SetEstimate({j: once(z) for j, z in est.targets.items()}, once(est.undetected))
    q = est.q

    def family(fam: tuple[BaseGeometry, ...]) -> tuple[BaseGeometry, ...]:
        if layers:
            return tuple(map(once, fam))
        top = once(fam[-1])
        return (*(top if g is fam[-1] else g for g in fam[:-1]), top)

    return E._assemble({j: family(est.family(j, q)) for j in est.targets}, family(est.family(None, q)),
                       est, est.tentative, est.proven_false)


def fill(est: E.SetEstimate, holes: Holes) -> E.SetEstimate:
    """An estimate for the wire: every set without the free space's holes."""
    if not holes:
        return est
    holes.turn()
    return _each_set(est, lambda g: holes.paired(g, holes.fill))


def restore(est: E.SetEstimate, holes: Holes, layers: bool = True) -> E.SetEstimate:
    """A fused estimate back in the free space; with ``layers`` False its published sets
    only, the layers C_0 .. C_{q-1} left filled.

    A UAV that grows its sets filled (moving targets) needs no layer restored: nothing
    but the prediction reads them (the planner, Phi and the fused message take the
    published sets), and it fills them first, which would only give back, paired, the
    very set restored. So the layers it predicts are the same objects either way, and
    so is every later set."""
    if not holes:
        return est
    holes.turn()
    return _each_set(est, lambda g: holes.paired(g, holes.restore), layers)
