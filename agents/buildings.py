"""The free space's buildings, for sets that hold some of them whole (moving targets).

A predicted set keeps filled the buildings it grew from whole
(:meth:`setfleet.agents.estimator.Motion.grow`), so a UAV's sets hold each building
whole or not at all; these are the pieces that keep it so: the free space's outer
boundary and its buildings (once per free space), the buildings a view takes out with
the ground it clears, and a measurement box without them. No target is ever inside a
building, so taking one out of a set never loses a target.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import shapely
from shapely.geometry import Polygon
from shapely.geometry.base import BaseGeometry

from setfleet.agents import geometry as G


@dataclass(frozen=True)
class Buildings:
    """The ground the holes of a free space take from it (its buildings inside the
    area): the polygons, their boxes, a point inside each."""

    polys: np.ndarray
    boxes: np.ndarray
    xs: np.ndarray
    ys: np.ndarray

    def meeting(self, g: BaseGeometry) -> np.ndarray:
        """The holes whose box meets g's."""
        x0, y0, x1, y1 = g.bounds
        b = self.boxes
        return np.flatnonzero((b[:, 0] < x1) & (b[:, 2] > x0) & (b[:, 1] < y1) & (b[:, 3] > y0))

    def union(self, idx: np.ndarray) -> BaseGeometry:
        """The buildings idx as one set, to take out of a set: where GEOS fails, none
        (taking out less is outer; ``geometry.union``'s fallback is larger)."""
        if len(idx) == 1:
            return self.polys[idx[0]]
        out = G._geos("buildings", shapely.union_all, list(self.polys[idx]))
        return G.EMPTY if out is None else out


_SHAPES: dict[int, tuple[BaseGeometry, BaseGeometry, Buildings | None]] = {}
SHAPES_KEPT = 256  # free spaces (in-process, each UAV's model has its own)


def shape_of(free: BaseGeometry) -> tuple[BaseGeometry, Buildings | None]:
    """(the free space without its holes, the ground those holes take from it), once per
    free space. A hole is taken as what it holds of no part of the free space: free
    ground inside a ring of buildings (a courtyard) is a part of its own, not a hole."""
    hit = _SHAPES.get(id(free))
    if hit is None or hit[0] is not free:
        parts = list(getattr(free, "geoms", [free]))
        holes = None
        outer = free
        if any(p.interiors for p in parts):
            outer = shapely.union_all([Polygon(p.exterior) for p in parts])
            polys = np.array([p for p in shapely.get_parts(outer.difference(free)) if p.area > 0], dtype=object)
            if len(polys):
                pts = np.array([p.representative_point().coords[0] for p in polys])
                holes = Buildings(polys, shapely.bounds(polys), pts[:, 0], pts[:, 1])
        if len(_SHAPES) >= SHAPES_KEPT:
            _SHAPES.clear()
        hit = _SHAPES[id(free)] = (free, outer, holes)
    return hit[1], hit[2]


def with_buildings(seen: BaseGeometry, free: BaseGeometry) -> BaseGeometry:
    """What a view proves empty of targets: the ground it saw, and the buildings its
    footprint's box meets, where no target can be. A predicted set may hold a building
    whole (:meth:`setfleet.agents.estimator.Motion.grow`); the ground a view clears takes
    only the part of a building inside its footprint's box
    (:func:`setfleet.world.sensor.cleared`), and a piece of roof left in a set would
    regrow round the building at every step."""
    holes = shape_of(free)[1]
    if holes is None or seen.is_empty:
        return seen
    near = holes.meeting(seen)
    if not len(near):
        return seen
    out = G._geos("seen and buildings", shapely.union_all, [seen, holes.union(near)])
    return seen if out is None else out  # where GEOS fails, the ground seen alone: outer


def off_buildings(b: BaseGeometry, free: BaseGeometry | None) -> BaseGeometry:
    """A measurement box less the buildings inside the area that it meets: a predicted
    set holds whole the buildings it has grown over, and a set cut to a box must not keep
    a piece of one. The target is in the box and in the free space, so in what is left:
    the cut stays outer."""
    holes = shape_of(free)[1] if free is not None else None
    if holes is None:
        return b
    near = holes.meeting(b)
    return G.subtract(b, holes.union(near)) if len(near) else b
