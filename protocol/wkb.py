"""Sets in well-known binary (WKB): the compact codec of the ``estimate`` wire (issue 13).

A set is an ISO WKB ``Polygon`` or ``MultiPolygon``, 2D, little-endian, in ground-plane
metres; the empty set is ``MULTIPOLYGON EMPTY`` (9 bytes). Every double is sent as it
is, so a set decodes to exactly the geometry that was encoded (the same coordinates, in
the same order), as the GeoJSON codec does. Both ways run in GEOS, many sets per call.

:func:`decode_sets` is as strict as :func:`setfleet.protocol.geojson.decode_set`: it
refuses, with a :class:`ProtocolError`, bytes that GEOS cannot parse, a geometry that
is not polygonal, Z or M coordinates, trailing bytes (the length must be exactly what
the geometry's rings and vertices take), an empty polygon (but for the empty set), a
coordinate that is not finite, more than ``MAX_VERTICES`` vertices, and an invalid
polygon.
"""

from __future__ import annotations

import hashlib

import numpy as np
import shapely
from shapely.geometry.base import BaseGeometry

from setfleet.protocol.errors import ProtocolError
from setfleet.protocol.geojson import _VALID, EMPTY, MAX_VERTICES, _ValidSets

EMPTY_WKB = shapely.to_wkb(EMPTY, output_dimension=2, byte_order=1, flavor="iso")
_POLYGON, _MULTIPOLYGON = 3, 6
_HEADERS = {b"\x01\x03\x00\x00\x00": _POLYGON, b"\x01\x06\x00\x00\x00": _MULTIPOLYGON}


def encode_sets(sets: list[BaseGeometry]) -> list[bytes]:
    """Each set as WKB, in one call of GEOS. A set that is not polygonal is refused."""
    if not sets:
        return []
    arr = np.asarray(sets, dtype=object)
    types = shapely.get_type_id(arr)
    empty = shapely.is_empty(arr)
    if not np.isin(types[~empty], (_POLYGON, _MULTIPOLYGON)).all():
        bad = next(g for g, t, e in zip(sets, types, empty) if not e and t not in (_POLYGON, _MULTIPOLYGON))
        raise ProtocolError(f"a set must be polygonal, got {bad.geom_type}")
    out = shapely.to_wkb(arr, output_dimension=2, byte_order=1, flavor="iso")
    return [EMPTY_WKB if e else bytes(b) for b, e in zip(out, empty)]


def _content_keys(geoms: np.ndarray, kind: np.ndarray) -> list[bytes]:
    """Each set's key in the cache of valid sets the GeoJSON codec keeps
    (:class:`setfleet.protocol.geojson._ValidSets`: a digest of type, ring and polygon
    offsets and coordinates). The two codecs share that cache, so a set reads as the
    same object whichever way it came, as it did when every set was GeoJSON: the
    estimator skips work on sets that are one object, so which sets are one object
    must not depend on the wire, or fused sets would differ in the order of a ring's
    vertices."""
    parts, pidx = shapely.get_parts(geoms, return_index=True)
    rings, ridx = shapely.get_rings(parts, return_index=True)  # exterior, then interiors, part by part
    ring_n = shapely.get_num_coordinates(rings).astype(np.int64)
    coords = np.ascontiguousarray(shapely.get_coordinates(geoms), dtype=np.float64)
    rings_per_part = np.bincount(ridx, minlength=len(parts)).astype(np.int64)
    parts_per_geom = np.bincount(pidx, minlength=len(geoms))
    rings_per_geom = np.bincount(pidx[ridx], minlength=len(geoms)) if len(ridx) else np.zeros(len(geoms), np.int64)
    keys, r0, p0, c0 = [], 0, 0, 0
    for i in range(len(geoms)):
        nr, npart = int(rings_per_geom[i]), int(parts_per_geom[i])
        ro = np.zeros(nr + 1, np.int64)
        np.cumsum(ring_n[r0:r0 + nr], out=ro[1:])
        po = np.zeros(npart + 1, np.int64)
        np.cumsum(rings_per_part[p0:p0 + npart], out=po[1:])
        nc = int(ro[-1])
        name = "Polygon" if kind[i] == _POLYGON else "MultiPolygon"
        keys.append(_ValidSets.key(name, coords[c0:c0 + nc], ro, po))
        r0, p0, c0 = r0 + nr, p0 + npart, c0 + nc
    return keys


def _expected_length(g: np.ndarray, kind: np.ndarray) -> np.ndarray:
    """The bytes each 2D geometry takes in WKB: a header of 9 (byte order, type, count),
    9 more for each polygon of a MultiPolygon, 4 for each ring's count, 16 a vertex."""
    parts, idx = shapely.get_parts(g, return_index=True)
    rings = np.bincount(idx, weights=shapely.get_num_interior_rings(parts) + 1, minlength=len(g)).astype(np.int64)
    nparts = np.bincount(idx, minlength=len(g)).astype(np.int64)
    coords = shapely.get_num_coordinates(g).astype(np.int64)
    return 9 + np.where(kind == _MULTIPOLYGON, 9 * nparts, 0) + 4 * rings + 16 * coords, parts


# Digests (BLAKE2b, 16 bytes) of the WKB of sets found valid -> their cache key: a set
# that recurs (a Z_j no camera touched, in every UAV's estimate) is then neither parsed
# nor hashed again. A pure function of the bytes, so it bears on nothing but time.
_KEYS: dict[bytes, bytes] = {}
_KEYS_MAX = 8192


def _remember(digest: bytes, key: bytes) -> None:
    if digest not in _KEYS:
        _KEYS[digest] = key
        if len(_KEYS) > _KEYS_MAX:
            del _KEYS[next(iter(_KEYS))]


def _parse(raw: list[bytes], where: str) -> list[tuple[BaseGeometry, bytes]]:
    """Sets parsed by GEOS in one call, with their cache keys; what is not a 2D non-empty
    Polygon or MultiPolygon of exactly its bytes is refused (not yet finite or valid)."""
    kind = np.array([_HEADERS[b[:5]] for b in raw])
    with np.errstate(invalid="ignore"):  # GEOS reads NaN; it is refused later
        try:
            geoms = shapely.from_wkb(np.array(raw, dtype=object), on_invalid="raise")
        except (shapely.errors.ShapelyError, ValueError, TypeError) as exc:
            raise ProtocolError(f"{where}: not WKB ({exc})") from None
    if (shapely.get_type_id(geoms) != kind).any() or shapely.has_z(geoms).any():
        raise ProtocolError(f"{where}: expected a 2D Polygon or MultiPolygon")
    length, parts = _expected_length(geoms, kind)
    if shapely.is_empty(parts).any() or shapely.is_empty(geoms).any():
        raise ProtocolError(f"{where}: an empty polygon (the empty set is MULTIPOLYGON EMPTY)")
    if (length != np.array([len(b) for b in raw])).any():
        raise ProtocolError(f"{where}: WKB of the wrong length (trailing bytes, or Z or M coordinates)")
    return list(zip(geoms, _content_keys(geoms, kind)))


def decode_sets(blobs: list[bytes], where: str = "set") -> list[BaseGeometry]:
    """The sets of a message from their WKB, each checked (module docstring), looked up
    in and added to the cache of valid sets one by one in the order given (that of the
    JSON codec: see :func:`_content_keys`), as the JSON codec does."""
    out: list[BaseGeometry | None] = [None] * len(blobs)
    todo: list[tuple[int, bytes, bytes, bytes | None]] = []  # (index, WKB, digest, key if known)
    for n, b in enumerate(blobs):
        if b == EMPTY_WKB:
            out[n] = EMPTY  # as GeoJSON's empty set
            continue
        if not isinstance(b, bytes) or _HEADERS.get(b[:5]) is None:
            raise ProtocolError(f"{where}: expected a little-endian ISO WKB Polygon or MultiPolygon, 2D")
        d = hashlib.blake2b(b, digest_size=16).digest()
        todo.append((n, b, d, _KEYS.get(d)))
    # What the cache may not hold is parsed in one call; a set that leaves the cache
    # while this message is read (a put evicts it) is parsed when its turn comes.
    first = [i for i, t in enumerate(todo) if t[3] is None or t[3] not in _VALID]
    parsed = dict(zip(first, _parse([todo[i][1] for i in first], where))) if first else {}
    for i, (n, b, d, key) in enumerate(todo):
        if key is None:
            key = parsed[i][1]
        g = _VALID.get(key)
        if g is None:
            if i not in parsed:
                parsed[i] = _parse([b], where)[0]
            g = parsed[i][0]
            if shapely.get_num_coordinates(g) > MAX_VERTICES:
                raise ProtocolError(f"{where}: more than {MAX_VERTICES} vertices")
            if not np.isfinite(shapely.get_coordinates(g)).all():
                raise ProtocolError(f"{where}: a coordinate that is not finite")
            if not g.is_valid:
                raise ProtocolError(f"{where}: invalid polygon ({shapely.is_valid_reason(g)})")
            _VALID.put(key, g)
        _remember(d, key)
        out[n] = g
    return out  # type: ignore[return-value]
