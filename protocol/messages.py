"""Message types of the key space (docs/architecture.md section 4, a contract).

Each type is a frozen dataclass with its JSON encoding and decoding side by side and a
JSON schema (the recorder writes it into the MCAP file). Payloads are UTF-8 JSON
objects; a set is a GeoJSON ``Polygon`` or ``MultiPolygon`` in ground-plane metres (the
empty set: a ``MultiPolygon`` with no coordinates). But one: on the wire an
``Estimate`` is the protobuf message of :mod:`setfleet.protocol.wire`, its sets WKB
(issue 13; ``WIRE``); its JSON form stays, for readers that want one. Every decoding
error, whatever its cause, is a :class:`ProtocolError`: a receiver counts it, logs it
and drops the message.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any, ClassVar

import orjson
import shapely
from shapely.geometry import MultiPolygon
from shapely.geometry.base import BaseGeometry

from setfleet.protocol import keys, schemas, wire
from setfleet.protocol.errors import ProtocolError
from setfleet.protocol.detector import FalseAlarm, Layers, detector_from, detector_json, false_alarms_from
from setfleet.protocol.fields import MAX_FLAGS, MAX_TARGET_ID, _get, _int, _list, _points  # noqa: F401 - re-exported
from setfleet.protocol.geojson import MAX_VERTICES, decode_set, encode_set, finite as _num  # noqa: F401 - re-exported
from setfleet.protocol.schemas import DETECTOR_SCHEMAS, LINK_STATUSES  # noqa: F401 - re-exported
from setfleet.protocol.wire import Cut

MAX_PAYLOAD_BYTES = 16 * 1024 * 1024


class Message:
    """Base of every message type: ``to_json``/``from_json`` and the byte codec."""

    TYPE: ClassVar[str]
    SCHEMA: ClassVar[dict]
    WIRE: ClassVar[str] = "json"  # the message encoding on the wire and in log.mcap: json | protobuf
    step: int

    def to_json(self) -> dict:  # pragma: no cover - every subclass overrides
        raise NotImplementedError

    @classmethod
    def from_json(cls, d: dict, strict: bool = True) -> Message:  # pragma: no cover
        raise NotImplementedError

    def encode(self) -> bytes:
        if self.WIRE == wire.MESSAGE_ENCODING:
            return wire.pack(self)
        out = orjson.dumps(self.to_json(), option=orjson.OPT_SERIALIZE_NUMPY)  # numpy scalars too
        if b"null" in out:  # orjson writes NaN and infinities as null; no field is ever null
            raise ProtocolError(f"a {self.TYPE} with a number that is not finite")
        return out

    @classmethod
    def decode(cls, payload: bytes, encoding: str | None = None) -> Message:
        """The message a payload holds, in ``encoding`` (default ``WIRE``; a log's channel
        names its own, so a log whose estimates are JSON reads too)."""
        if isinstance(payload, (bytearray, memoryview)):
            payload = bytes(payload)
        if not isinstance(payload, bytes):
            raise ProtocolError(f"a payload is bytes, got {type(payload).__name__}")
        if len(payload) > MAX_PAYLOAD_BYTES:
            raise ProtocolError(f"payload of {len(payload)} bytes exceeds {MAX_PAYLOAD_BYTES}")
        encoding = encoding or cls.WIRE
        if encoding not in ("json", cls.WIRE):
            raise ProtocolError(f"a {cls.TYPE} is {cls.WIRE} or json, not {encoding}")
        if encoding == wire.MESSAGE_ENCODING:
            try:
                return cls(**wire.unpack(payload))
            except ProtocolError:
                raise
            except (TypeError, ValueError, KeyError, AttributeError, shapely.errors.ShapelyError) as exc:
                raise ProtocolError(f"bad {cls.TYPE}: {exc}") from None
        try:
            # orjson refuses what JSON does not allow (NaN, Infinity, bad UTF-8), numbers
            # that overflow a double, and nesting over 1024 levels.
            d = orjson.loads(payload)
        except orjson.JSONDecodeError as exc:
            raise ProtocolError(f"not UTF-8 JSON: {exc}") from None
        if not isinstance(d, dict):
            raise ProtocolError("a payload is a JSON object")
        # No field is a boolean, but numpy would read one in a set as 0 or 1: a payload
        # with a boolean anywhere is checked position by position.
        strict = b"true" in payload or b"false" in payload
        try:
            return cls.from_json(d, strict)
        except ProtocolError:
            raise
        except (TypeError, ValueError, KeyError, AttributeError, shapely.errors.ShapelyError) as exc:
            raise ProtocolError(f"bad {cls.TYPE}: {exc}") from None


@dataclass(frozen=True)
class State(Message):
    TYPE: ClassVar[str] = "State"
    step: int
    uav: int
    x: float
    y: float
    z: float
    heading: float

    def to_json(self) -> dict:
        return {"step": self.step, "uav": self.uav, "x": self.x, "y": self.y, "z": self.z, "heading": self.heading}

    @classmethod
    def from_json(cls, d: dict, strict: bool = True) -> State:
        return cls(
            _int(_get(d, "step", ""), "step"),
            _int(_get(d, "uav", ""), "uav"),
            *(_num(_get(d, k, ""), k) for k in ("x", "y", "z", "heading")),
        )


@dataclass(frozen=True)
class Detection:
    target: int
    box: tuple[float, float, float, float]  # xmin, ymin, xmax, ymax: y - [w], eq 8


@dataclass(frozen=True)
class Detections(Message):
    TYPE: ClassVar[str] = "Detections"
    step: int
    uav: int
    detections: tuple[Detection, ...]
    # The UAVs the world serves at this step: those a UAV waits for estimates from. A
    # UAV back from a freeze is served again only once it has caught up.
    served: tuple[int, ...] = ()
    # Realtime mode: wall-clock time (s since the epoch) by which to fuse this step.
    deadline: float | None = None

    def to_json(self) -> dict:
        d = {
            "step": self.step,
            "uav": self.uav,
            "detections": [{"target": d.target, "box": list(d.box)} for d in self.detections],
            "served": list(self.served),
        }
        if self.deadline is not None:
            d["deadline"] = self.deadline
        return d

    @classmethod
    def from_json(cls, d: dict, strict: bool = True) -> Detections:
        dets = []
        seen = set()
        for n, item in enumerate(_list(_get(d, "detections", ""), "detections")):
            if not isinstance(item, dict):
                raise ProtocolError(f"detections[{n}]: expected an object")
            t = _int(_get(item, "target", ""), f"detections[{n}].target")
            b = _list(_get(item, "box", ""), f"detections[{n}].box")
            if len(b) != 4:
                raise ProtocolError(f"detections[{n}].box: expected [xmin, ymin, xmax, ymax]")
            bx = tuple(_num(v, f"detections[{n}].box") for v in b)
            if not (bx[0] <= bx[2] and bx[1] <= bx[3]):
                raise ProtocolError(f"detections[{n}].box: min above max")
            if t in seen:
                raise ProtocolError(f"detections[{n}]: target {t} twice")
            seen.add(t)
            dets.append(Detection(t, bx))
        served = tuple(sorted({_int(u, "served") for u in _list(d.get("served", []), "served")}))
        deadline = _num(d["deadline"], "deadline") if d.get("deadline") is not None else None
        return cls(_int(_get(d, "step", ""), "step"), _int(_get(d, "uav", ""), "uav"), tuple(dets), served, deadline)


def _targets_json(targets: dict) -> list:
    return [{"id": j, "cut": encode_set(z.region)} if isinstance(z, Cut) else {"id": j, "set": encode_set(z)}
            for j, z in sorted(targets.items())]


def _targets_from(v: Any, strict: bool, cuts: bool) -> dict[int, BaseGeometry | Cut]:
    out: dict[int, BaseGeometry | Cut] = {}
    for n, item in enumerate(_list(v, "targets")):
        if not isinstance(item, dict):
            raise ProtocolError(f"targets[{n}]: expected an object")
        j = _int(_get(item, "id", ""), f"targets[{n}].id")
        if j in out:
            raise ProtocolError(f"targets[{n}]: id {j} twice")
        if cuts and "cut" in item:
            if "set" in item:
                raise ProtocolError(f"targets[{n}]: both set and cut")
            out[j] = Cut(decode_set(item["cut"], f"targets[{n}].cut", strict))
        else:
            out[j] = decode_set(_get(item, "set", ""), f"targets[{n}].set", strict)
    return out


@dataclass(frozen=True)
class Estimate(Message):
    """A UAV's local sets k|k, for its neighbours: protobuf with WKB sets on the wire."""

    TYPE: ClassVar[str] = "Estimate"
    WIRE: ClassVar[str] = wire.MESSAGE_ENCODING
    step: int
    uav: int
    x: float
    y: float
    heading: float
    # j -> Z_j; D is its keys. A set may be a Cut (the sender's base set minus its
    # region; shared bases, issue 13, protocol/wire.py), never in a Fused.
    targets: dict[int, BaseGeometry | Cut] = field(hash=False)
    undetected: BaseGeometry | Cut = field(hash=False)
    plan: tuple[tuple[float, float], ...] = ()  # the sender's planned positions k+1..k+h
    # With sensor.max_misses = q > 0 (issue 12): the sets C_0 .. C_{q-1} of Zbar and of
    # each Z_j, C_m holding every place where a target missed at most m times can be (the
    # set itself is C_q). None (absent on the wire) when q = 0.
    layers: Layers | None = field(default=None, hash=False)
    # With sensor.false_alarm_rate > 0: the ids of D not yet confirmed, each with the one
    # view (uav, step) known to have detected it, and the ids proven false alarms (on the
    # wire ``refuted``: a payload holding the word "false" is decoded the slow, strict way).
    # None (absent on the wire) when no false alarm is expected.
    tentative: dict[int, tuple[int, int]] | None = field(default=None, hash=False)
    proven_false: tuple[int, ...] | None = None
    # The digest of the base the sender's cuts are taken from (wire.base_digest); sent by
    # every UAV of a perfect detector, so that a neighbour knows whether it holds it.
    base: bytes | None = None
    # Bits that planners raise for the whole fleet: each UAV sends the OR of its own
    # planner's and of every one it has heard, so that what one UAV saw reaches every UAV
    # within a few steps and the fleet can act on it together (the sweep's lowest bit: links
    # that lose many estimates, agents/planners/racetrack.py). Absent on the wire when 0.
    flags: int = 0

    @property
    def detected(self) -> list[int]:
        return sorted(self.targets)

    @property
    def has_cuts(self) -> bool:
        return isinstance(self.undetected, Cut) or any(isinstance(z, Cut) for z in self.targets.values())

    def _base_json(self) -> dict:
        return {
            "step": self.step,
            "uav": self.uav,
            "x": self.x,
            "y": self.y,
            "heading": self.heading,
            "detected": self.detected,
            "targets": _targets_json(self.targets),
            **({"undetected_cut": encode_set(self.undetected.region)} if isinstance(self.undetected, Cut)
               else {"undetected": encode_set(self.undetected)}),
            "plan": [list(p) for p in self.plan],
            **({"flags": self.flags} if self.flags else {}),
        }

    def to_json(self) -> dict:
        d = detector_json(self, self._base_json())
        if self.base is not None:
            d["base"] = self.base.hex()
        return d

    @staticmethod
    def _base_from(d: dict, strict: bool, cuts: bool = False) -> dict:
        targets = _targets_from(_get(d, "targets", ""), strict, cuts)
        detected = [_int(j, "detected") for j in _list(_get(d, "detected", ""), "detected")]
        if sorted(detected) != sorted(targets) or len(set(detected)) != len(detected):
            raise ProtocolError("detected must list exactly the ids in targets")
        extra = detector_from(d, targets, strict)
        return dict(
            **extra,
            step=_int(_get(d, "step", ""), "step"),
            uav=_int(_get(d, "uav", ""), "uav"),
            x=_num(_get(d, "x", ""), "x"),
            y=_num(_get(d, "y", ""), "y"),
            heading=_num(_get(d, "heading", ""), "heading"),
            targets=targets,
            undetected=(Cut(decode_set(d["undetected_cut"], "undetected_cut", strict)) if cuts and "undetected_cut" in d
                        else decode_set(_get(d, "undetected", ""), "undetected", strict)),
            plan=_points(d.get("plan", []), "plan"),
            flags=_int(d.get("flags", 0), "flags", MAX_FLAGS),
        )

    @classmethod
    def from_json(cls, d: dict, strict: bool = True) -> Estimate:
        out = cls._base_from(d, strict, cuts=True)
        if "undetected_cut" in d and "undetected" in d:
            raise ProtocolError("both undetected and undetected_cut")
        base = d.get("base")
        if base is not None:
            if not isinstance(base, str) or len(base) != 2 * wire.BASE_DIGEST_BYTES:
                raise ProtocolError(f"base: {2 * wire.BASE_DIGEST_BYTES} hex digits")
            try:
                out["base"] = bytes.fromhex(base)
            except ValueError:
                raise ProtocolError("base: not hex") from None
        msg = cls(**out)
        if msg.has_cuts and (base is None or msg.layers is not None):
            raise ProtocolError("cuts need a base, and come without layers")
        return msg


@dataclass(frozen=True)
class Link:
    """What became of one neighbour's estimate at the receiver this step."""

    sender: int
    status: str  # one of LINK_STATUSES
    age: int = 0  # steps between the estimate's step and the step it was fused at


@dataclass(frozen=True)
class Fused(Estimate):
    """A UAV's sets after fusion at step k, with Phi, its visible FoV and its plan."""

    TYPE: ClassVar[str] = "Fused"
    WIRE: ClassVar[str] = "json"  # for the recorder: the log keeps it JSON, GeoJSON sets
    phi: float = 0.0
    fov: BaseGeometry = field(default_factory=MultiPolygon, hash=False)
    links: tuple[Link, ...] = ()

    def to_json(self) -> dict:
        d = self._base_json()
        d["phi"] = self.phi
        d["fov"] = encode_set(self.fov)
        d["links"] = [{"from": l.sender, "status": l.status, "age": l.age} for l in self.links]
        return detector_json(self, d)

    @classmethod
    def from_json(cls, d: dict, strict: bool = True) -> Fused:
        links = []
        for n, item in enumerate(_list(d.get("links", []), "links")):
            if not isinstance(item, dict) or item.get("status") not in LINK_STATUSES:
                raise ProtocolError(f"links[{n}]: expected {{from, status, age}} with a known status")
            links.append(Link(_int(item.get("from"), "links.from"), item["status"], _int(item.get("age", 0), "links.age")))
        return cls(
            **cls._base_from(d, strict),
            phi=_num(_get(d, "phi", ""), "phi"),
            fov=decode_set(_get(d, "fov", ""), "fov", strict),
            links=tuple(links),
        )


@dataclass(frozen=True)
class Truth(Message):
    """The ground truth at step k: for the recorder only, no agent subscribes."""

    TYPE: ClassVar[str] = "Truth"
    step: int
    time_s: float
    targets: tuple[tuple[int, float, float], ...]  # id, x, y
    uavs: tuple[tuple[int, float, float, float, float], ...]  # id, x, y, z, heading
    # With an imperfect detector (issue 12; None, absent on the wire, otherwise): each
    # target's misses so far, in the order of ``targets``, and this step's false alarms.
    misses: tuple[int, ...] | None = None
    false_alarms: tuple[FalseAlarm, ...] | None = None

    def to_json(self) -> dict:
        if self.misses is None:
            targets = [{"id": j, "x": x, "y": y} for j, x, y in self.targets]
        else:
            targets = [{"id": j, "x": x, "y": y, "misses": n} for (j, x, y), n in zip(self.targets, self.misses)]
        d = {
            "step": self.step,
            "time_s": self.time_s,
            "targets": targets,
            "uavs": [{"id": i, "x": x, "y": y, "z": z, "heading": h} for i, x, y, z, h in self.uavs],
        }
        if self.false_alarms is not None:
            d["false_alarms"] = [{"uav": f.uav, "id": f.id, "box": list(f.box)} for f in self.false_alarms]
        return d

    @classmethod
    def from_json(cls, d: dict, strict: bool = True) -> Truth:
        targets, uavs, misses = [], [], []
        for n, t in enumerate(_list(_get(d, "targets", ""), "targets")):
            if not isinstance(t, dict):
                raise ProtocolError(f"targets[{n}]: expected an object")
            targets.append((_int(t.get("id"), "targets.id"), _num(t.get("x"), "targets.x"), _num(t.get("y"), "targets.y")))
            if "misses" in t:
                misses.append(_int(t["misses"], "targets.misses"))
            if targets[-1][0] in {j for j, _, _ in targets[:-1]}:
                raise ProtocolError(f"targets[{n}]: id {targets[-1][0]} twice")
        for n, u in enumerate(_list(_get(d, "uavs", ""), "uavs")):
            if not isinstance(u, dict):
                raise ProtocolError(f"uavs[{n}]: expected an object")
            uavs.append(
                (_int(u.get("id"), "uavs.id"), *(_num(u.get(k), f"uavs.{k}") for k in ("x", "y", "z", "heading")))
            )
            if uavs[-1][0] in {i for i, *_ in uavs[:-1]}:
                raise ProtocolError(f"uavs[{n}]: id {uavs[-1][0]} twice")
        if misses and len(misses) != len(targets):
            raise ProtocolError("targets: misses on some targets but not all")
        phantoms = false_alarms_from(d["false_alarms"]) if "false_alarms" in d else None
        return cls(_int(_get(d, "step", ""), "step"), _num(_get(d, "time_s", ""), "time_s"), tuple(targets), tuple(uavs),
                   tuple(misses) if misses else None, phantoms)


State.SCHEMA, Detections.SCHEMA, Estimate.SCHEMA = schemas.STATE, schemas.DETECTIONS, schemas.ESTIMATE
Fused.SCHEMA, Truth.SCHEMA = schemas.FUSED, schemas.TRUTH


def schema_of(t: type[Message], detector: bool = False) -> dict:
    """The JSON schema a log publishes for type t: with ``detector`` (a scenario with an
    imperfect detector), the one that also describes issue 12's optional fields."""
    return DETECTOR_SCHEMAS.get(t.TYPE, t.SCHEMA) if detector else t.SCHEMA


BY_KIND: dict[str, type[Message]] = {
    "state": State,
    "detections": Detections,
    "estimate": Estimate,
    "fused": Fused,
    "truth": Truth,
}
TYPES: tuple[type[Message], ...] = (State, Detections, Estimate, Fused, Truth)


def decode_for_key(rest: str, payload: bytes, encoding: str | None = None) -> Message:
    """Decode a payload by its relative key, checking the key and payload agree
    (``encoding``: a log channel's message encoding; default, the type's wire)."""
    try:
        kind, uav = keys.parse(rest)
    except ValueError as exc:
        raise ProtocolError(str(exc)) from None
    msg = BY_KIND[kind].decode(payload, encoding)
    if uav is not None and getattr(msg, "uav", None) != uav:
        raise ProtocolError(f"key names UAV {uav}, payload names UAV {getattr(msg, 'uav', None)}")
    return msg
