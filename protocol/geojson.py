"""Sets on the wire: GeoJSON ``Polygon`` and ``MultiPolygon`` in ground-plane metres.

The codec of docs/architecture.md section 4: :func:`encode_set` writes a set exactly (orjson
writes each float in its shortest form that reads back to the same double),
:func:`decode_set` reads one back and refuses, with a :class:`ProtocolError`, anything
that is not a valid polygonal set (the empty set is a ``MultiPolygon`` with no
coordinates).
"""

from __future__ import annotations

import hashlib
import math
from typing import Any

import numpy as np
import shapely
from shapely.geometry import MultiPolygon, Polygon
from shapely.geometry.base import BaseGeometry

from setfleet.protocol.errors import ProtocolError

# The empty set, decoded as one object (sets are immutable): building a new one costs
# a WKT parse, 4 us, and an estimate of a large fleet holds many (24 UAVs: 6 a message).
EMPTY = MultiPolygon()

MAX_VERTICES = 200_000


def _rings_of(p: Polygon) -> list[list]:
    return [shapely.get_coordinates(r).tolist() for r in (p.exterior, *p.interiors)]


def encode_set(g: BaseGeometry) -> dict:
    """A set as a GeoJSON object of plain lists (orjson then writes each float in its
    shortest form that reads back to the same double: the set is sent exactly)."""
    if g.is_empty:
        return {"type": "MultiPolygon", "coordinates": []}
    if isinstance(g, Polygon):
        return {"type": "Polygon", "coordinates": _rings_of(g)}
    if isinstance(g, MultiPolygon):
        return {"type": "MultiPolygon", "coordinates": [_rings_of(p) for p in g.geoms]}
    raise ProtocolError(f"a set must be polygonal, got {g.geom_type}")


def _fast_arrays(kind: str, coords: list) -> tuple[np.ndarray, np.ndarray, np.ndarray] | None:
    """The set's coordinates and ring and polygon offsets, read in one pass of C, or None
    when anything is off: the caller then goes ring by ring, position by position, which
    names what is wrong (and closes an open ring, as Shapely does)."""
    flat: list = []
    ring_ends: list[int] = []
    poly_ends: list[int] = []
    for rings in (coords,) if kind == "Polygon" else coords:
        if not isinstance(rings, list) or not rings:
            return None
        for r in rings:
            if not isinstance(r, list) or len(r) < 4:
                return None
            flat.extend(r)
            ring_ends.append(len(flat))
        poly_ends.append(len(ring_ends))
    try:
        a = np.asarray(flat)
    except (ValueError, TypeError, OverflowError):  # ragged, or not numbers
        return None
    if a.ndim != 2 or a.shape[1] not in (2, 3) or a.dtype.kind not in "fiu":
        return None
    a = np.ascontiguousarray(a[:, :2], dtype=np.float64)
    ro = np.array([0, *ring_ends], dtype=np.int64)
    if not np.isfinite(a).all() or not (a[ro[:-1]] == a[ro[1:] - 1]).all():
        return None
    return a, ro, np.array([0, *poly_ends], dtype=np.int64)


def _from_arrays(kind: str, a: np.ndarray, ro: np.ndarray, po: np.ndarray) -> BaseGeometry:
    if kind == "MultiPolygon":
        return shapely.from_ragged_array(shapely.GeometryType.MULTIPOLYGON, a, (ro, po, np.array([0, len(po) - 1])))[0]
    return shapely.from_ragged_array(shapely.GeometryType.POLYGON, a, (ro, po))[0]


class _ValidSets:
    """Sets already decoded and found valid, by their content (kind, coordinates, ring
    and polygon offsets). On a complete graph most sets arrive many times a step: a
    Z_j that no camera touched is the same in every UAV's estimate and fused message
    (about 40 distinct among 360 sets a step with 24 UAVs), so building and checking it
    once saves the rest. The key is a 16-byte BLAKE2b digest of all of it; the sets of
    one step are what recur, so a few hundred entries suffice."""

    def __init__(self, size: int = 512):
        self.size = size
        self._sets: dict[bytes, BaseGeometry] = {}

    @staticmethod
    def key(kind: str, a: np.ndarray, ro: np.ndarray, po: np.ndarray) -> bytes:
        h = hashlib.blake2b(kind.encode(), digest_size=16)
        for x in (ro, po, a):
            h.update(x.tobytes())
        return h.digest()

    def __contains__(self, key: bytes) -> bool:  # without making it the most recently used
        return key in self._sets

    def get(self, key: bytes) -> BaseGeometry | None:
        g = self._sets.pop(key, None)
        if g is not None:
            self._sets[key] = g  # most recently used last
        return g

    def put(self, key: bytes, g: BaseGeometry) -> None:
        self._sets[key] = g
        if len(self._sets) > self.size:
            del self._sets[next(iter(self._sets))]


_VALID = _ValidSets()


def _ring(coords: Any, where: str) -> list[tuple[float, float]]:
    if not isinstance(coords, list) or len(coords) < 4:
        raise ProtocolError(f"{where}: a ring needs at least 4 positions")
    out = []
    for p in coords:
        if not (isinstance(p, list) and len(p) in (2, 3)):
            raise ProtocolError(f"{where}: a position is [x, y]")
        out.append((finite(p[0], where), finite(p[1], where)))
    return out


def _polygon(rings: Any, where: str) -> Polygon:
    if not isinstance(rings, list) or not rings:
        raise ProtocolError(f"{where}: a polygon is a non-empty list of rings")
    rs = [_ring(r, where) for r in rings]
    return Polygon(rs[0], rs[1:])


def decode_set(obj: Any, where: str = "set", strict: bool = True) -> BaseGeometry:
    """A set from GeoJSON. ``strict``: the payload holds a boolean somewhere, which numpy
    would read as 0 or 1, so the fast way is not taken."""
    if not isinstance(obj, dict) or obj.get("type") not in ("Polygon", "MultiPolygon"):
        raise ProtocolError(f"{where}: expected a GeoJSON Polygon or MultiPolygon")
    coords = obj.get("coordinates")
    if not isinstance(coords, list):
        raise ProtocolError(f"{where}: coordinates must be a list")
    arrays = None if strict or not coords else _fast_arrays(obj["type"], coords)
    key = None
    if arrays is not None:
        key = _VALID.key(obj["type"], *arrays)
        seen = _VALID.get(key)
        if seen is not None:
            return seen
        g = _from_arrays(obj["type"], *arrays)
    elif obj["type"] == "Polygon":
        g = _polygon(coords, where)
    elif not coords:
        return EMPTY
    else:
        g = MultiPolygon([_polygon(p, where) for p in coords])
    if shapely.get_num_coordinates(g) > MAX_VERTICES:
        raise ProtocolError(f"{where}: more than {MAX_VERTICES} vertices")
    if not g.is_valid:
        raise ProtocolError(f"{where}: invalid polygon ({shapely.is_valid_reason(g)})")
    if key is not None:
        _VALID.put(key, g)
    return g


def finite(v: Any, where: str) -> float:
    if isinstance(v, bool) or not isinstance(v, (int, float)):
        raise ProtocolError(f"{where}: expected a finite number, got {type(v).__name__}")
    try:
        f = float(v)  # an integer literal of 400 digits overflows here
    except OverflowError:
        raise ProtocolError(f"{where}: expected a finite number, got an integer too large for a float") from None
    if not math.isfinite(f):
        raise ProtocolError(f"{where}: expected a finite number, got {v!r}")
    return f

