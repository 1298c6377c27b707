"""Field checks shared by the message codecs (:mod:`.messages`, :mod:`.detector`)."""

from __future__ import annotations

from typing import Any

from setfleet.protocol.errors import ProtocolError
from setfleet.protocol.geojson import finite as _num

MAX_TARGET_ID = 1_000_000
MAX_FLAGS = 2**32 - 1  # Estimate.flags: 32 bits (a uint32 on the wire)


def _int(v: Any, where: str, hi: int = MAX_TARGET_ID) -> int:
    if isinstance(v, bool) or not isinstance(v, int) or not 0 <= v <= hi:
        raise ProtocolError(f"{where}: expected an integer in [0, {hi}], got {v!r}")
    return v


def _get(d: dict, name: str, typ: str) -> Any:
    if name not in d:
        raise ProtocolError(f"missing field '{name}'")
    return d[name]


def _list(v: Any, where: str) -> list:
    if not isinstance(v, list):
        raise ProtocolError(f"{where}: expected a list")
    return v


def _points(v: Any, where: str) -> tuple[tuple[float, float], ...]:
    out = []
    for p in _list(v, where):
        if not (isinstance(p, list) and len(p) == 2):
            raise ProtocolError(f"{where}: a point is [x, y]")
        out.append((_num(p[0], where), _num(p[1], where)))
    return tuple(out)


NUM = {"type": "number"}
INT = {"type": "integer", "minimum": 0}
