"""Sets in well-known binary (WKB): the compact codec of the ``estimate`` wire (issue 13).

A set is an ISO WKB ``Polygon`` or ``MultiPolygon``, 2D, little-endian, in ground-plane
metres; the empty set is ``MULTIPOLYGON EMPTY`` (9 bytes). Every double is sent as it
is, so a set decodes to exactly the geometry that was encoded (the same coordinates, in
the same order), as the GeoJSON codec does. Both ways run in GEOS, many sets per call.

:func:`decode_sets` is as strict as :func:`setfleet.protocol.geojson.decode_set`: it
refuses, with a :class:`ProtocolError`, bytes that GEOS cannot parse, a geometry that
is not polygonal, Z or M coordinates, a part of a MultiPolygon whose header is not
exactly a 2D little-endian Polygon's (GEOS would read a big-endian part, or flag bits
in its type), trailing bytes (the length must be exactly what the geometry's rings and
vertices take), an empty polygon (but for the empty set), a coordinate that is not
finite, more than ``MAX_VERTICES`` vertices, and an invalid polygon.
"""

from __future__ import annotations

import hashlib
import sys
from array import array
from itertools import accumulate

import numpy as np
import shapely
from shapely.geometry.base import BaseGeometry

from setfleet.protocol.errors import ProtocolError
from setfleet.protocol.geojson import _VALID, EMPTY, MAX_VERTICES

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


_POLYGON_HEADER = b"\x01\x03\x00\x00\x00"
_LITTLE = sys.byteorder == "little"


def _content_key(b: bytes, kind: int, where: str) -> bytes:
    """A set's key in the cache of valid sets the GeoJSON codec keeps
    (:class:`setfleet.protocol.geojson._ValidSets`: a digest of type, ring and polygon
    offsets and coordinates), read from its WKB, which is checked on the way: counts
    that fit the bytes, parts that are 2D little-endian polygons, no empty polygon, no
    byte left over. The two codecs share that cache, so a set reads as the same object
    whichever way it came, as it did when every set was GeoJSON: the estimator skips
    work on sets that are one object, so which sets are one object must not depend on
    the wire, or fused sets would differ in the order of a ring's vertices.

    Read here in Python rather than asked of GEOS after the parse: an estimate of a
    large fleet holds one or two small sets, and a dozen vectorised calls on them cost
    more than the reading (a 24-UAV estimate decodes in 0.14 ms, against 0.28)."""
    n = len(b)

    def count(at: int) -> int:
        if at + 4 > n:
            raise ProtocolError(f"{where}: not WKB (cut short)")
        return int.from_bytes(b[at:at + 4], "little")

    multi = kind == _MULTIPOLYGON
    parts, at = (count(5), 9) if multi else (1, 5)
    if parts * 9 > n - at:  # each polygon takes at least its header and its ring count
        raise ProtocolError(f"{where}: not WKB (more polygons than bytes)")
    ring_sizes: list[int] = []
    rings_per_part: list[int] = []
    spans: list[tuple[int, int]] = []
    for _ in range(parts):
        if multi:
            if b[at:at + 5] != _POLYGON_HEADER:
                raise ProtocolError(f"{where}: not WKB (a part that is no 2D little-endian Polygon)")
            at += 5
        nr = count(at)
        at += 4
        if nr == 0:
            raise ProtocolError(f"{where}: an empty polygon (the empty set is MULTIPOLYGON EMPTY)")
        if nr * 4 > n - at:
            raise ProtocolError(f"{where}: not WKB (more rings than bytes)")
        rings_per_part.append(nr)
        for r in range(nr):
            k = count(at)
            at += 4
            if k * 16 > n - at:
                raise ProtocolError(f"{where}: not WKB (more positions than bytes)")
            if r == 0 and k == 0:
                raise ProtocolError(f"{where}: an empty polygon (the empty set is MULTIPOLYGON EMPTY)")
            ring_sizes.append(k)
            spans.append((at, at + 16 * k))
            at += 16 * k
    if at != n:
        raise ProtocolError(f"{where}: WKB of the wrong length (trailing bytes, or Z or M coordinates)")
    h = hashlib.blake2b(b"MultiPolygon" if multi else b"Polygon", digest_size=16)
    h.update(array("q", [0, *accumulate(ring_sizes)]).tobytes())
    h.update(array("q", [0, *accumulate(rings_per_part)]).tobytes())
    view = memoryview(b)
    for s, e in spans:  # the doubles as the GeoJSON codec's float64 array holds them
        h.update(view[s:e] if _LITTLE else np.frombuffer(b, "<f8", (e - s) // 8, s).astype(np.float64).tobytes())
    return h.digest()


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
    """Sets checked and keyed (:func:`_content_key`), then parsed by GEOS in one call;
    not yet checked finite or valid."""
    keys = [_content_key(b, _HEADERS[b[:5]], where) for b in raw]
    with np.errstate(invalid="ignore"):  # GEOS reads NaN; it is refused later
        try:
            geoms = shapely.from_wkb(np.array(raw, dtype=object), on_invalid="raise")
        except (shapely.errors.ShapelyError, ValueError, TypeError) as exc:
            raise ProtocolError(f"{where}: not WKB ({exc})") from None
    return list(zip(geoms, keys))


def decode_sets(blobs: list[bytes], where: str = "set") -> list[BaseGeometry]:
    """The sets of a message from their WKB, each checked (module docstring), looked up
    in and added to the cache of valid sets one by one in the order given (that of the
    JSON codec: see :func:`_content_key`), as the JSON codec does."""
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
