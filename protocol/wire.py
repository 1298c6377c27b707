"""The binary envelope of ``uav/<i>/estimate`` (issue 13; docs/architecture.md section 4).

An estimate between UAVs is a Protocol Buffers message (proto2) ``setfleet.Estimate``
whose sets are WKB (:mod:`setfleet.protocol.wkb`). Its schema is built here as a
``FileDescriptorProto`` and published in ``log.mcap`` as a ``FileDescriptorSet``
(schema encoding ``protobuf``), so any MCAP reader with a protobuf library decodes
the envelope, and any GIS library (GEOS, GDAL, PostGIS) the sets. As a .proto file::

    syntax = "proto2";
    package setfleet;
    message Point { required double x = 1; required double y = 2; }
    message Target { required uint32 id = 1; optional bytes set_wkb = 2;         // Z_j, or
                     optional bytes cut_wkb = 3; }                               // base Z_j minus this
    message TargetLayers { required uint32 id = 1; repeated bytes sets_wkb = 2; } // C_0..C_{q-1} of Z_j
    message Layers { repeated bytes undetected_wkb = 1; repeated TargetLayers targets = 2; }
    message Tentative { required uint32 id = 1; required uint32 uav = 2; required uint32 step = 3; }
    message TentativeList { repeated Tentative items = 1; }
    message IdList { repeated uint32 ids = 1 [packed = true]; }
    message Estimate {
      required uint32 step = 1;
      required uint32 uav = 2;
      required double x = 3;
      required double y = 4;
      required double heading = 5;
      repeated Target targets = 6;           // D is their ids
      optional bytes undetected_wkb = 7;     // Zbar, or
      optional bytes undetected_cut_wkb = 12; // base Zbar minus this
      repeated Point plan = 8;               // the sender's planned positions k+1..k+h
      optional Layers layers = 9;            // with sensor.max_misses > 0
      optional TentativeList tentative = 10; // with sensor.false_alarm_rate > 0
      optional IdList refuted = 11;          // with sensor.false_alarm_rate > 0
      optional bytes base = 13;              // digest of the sender's base (shared bases)
      optional uint32 flags = 14;            // bits planners raise for the fleet (OR)
    }

The fields are those of the JSON estimate (``detected`` is the ids of ``targets``),
and every check of the JSON decoder is made here: required fields, integers in range,
finite numbers, an id once, layers and tentative ids that match the targets, valid
polygons (:func:`setfleet.protocol.wkb.decode_sets`).

**Shared bases** (issue 13; docs/architecture.md sections 4 and 8). Zbar, and each Z_j,
is sent either in full (``undetected_wkb``, ``set_wkb``: exactly one of the two forms
per set) or as a cut (``undetected_cut_wkb``, ``cut_wkb``): the set is then the same set
of the sender's *base* minus the cut. The base is the sender's predicted sets k|k-1
without the free space's holes, the sets it corrected into this estimate; ``base`` is
their digest (:func:`base_digest`). A receiver whose own base has that digest holds it
bit for bit and takes the set as base minus cut; one that does not cannot rebuild the
set, and takes in its place sets of its own that hold every target the sender's set
claims (for a Zbar, its own base Zbar is not enough: it lacks the targets that only the
receiver has detected; see ``agents/shared.py``). So a cut is never wrong to send, only
useless to such a receiver. What a cut claims can be checked
without the base: no target lies inside it. Estimates with layers never carry cuts.
"""

from __future__ import annotations

import hashlib
import math
import struct
from dataclasses import dataclass

from google.protobuf import descriptor_pb2, descriptor_pool, message_factory
from google.protobuf.message import DecodeError, EncodeError

from setfleet.protocol.detector import Layers
from setfleet.protocol.errors import ProtocolError
from setfleet.protocol.fields import _int
from setfleet.protocol.geojson import finite as _num
from setfleet.protocol.wkb import decode_sets, encode_sets
from shapely.geometry.base import BaseGeometry

BASE_DIGEST_BYTES = 16


@dataclass(frozen=True, eq=False)
class Cut:
    """A set of an estimate sent as a cut: the sender's base set minus ``region``."""

    region: BaseGeometry


def base_digest(undetected: BaseGeometry, targets: dict[int, BaseGeometry]) -> bytes:
    """The digest that names a base: BLAKE2b (16 bytes) of its sets' WKB, Zbar first and
    then each Z_j by id, each preceded by its id (Zbar: 2^32 - 1) and its length, as
    little-endian uint32 and uint64. Equal digests, equal bases, bit for bit."""
    ids = sorted(targets)
    wkb = encode_sets([undetected] + [targets[j] for j in ids])
    h = hashlib.blake2b(digest_size=BASE_DIGEST_BYTES)
    for j, w in zip([0xFFFFFFFF] + ids, wkb):
        h.update(struct.pack("<IQ", j, len(w)))
        h.update(w)
    return h.digest()

PACKAGE = "setfleet"
FILE_NAME = "setfleet/estimate.proto"
MESSAGE_ENCODING = "protobuf"  # MCAP's well-known encodings
SCHEMA_ENCODING = "protobuf"

_F = descriptor_pb2.FieldDescriptorProto
_REQ, _OPT, _REP = _F.LABEL_REQUIRED, _F.LABEL_OPTIONAL, _F.LABEL_REPEATED
_U32, _DBL, _BYTES, _MSG = _F.TYPE_UINT32, _F.TYPE_DOUBLE, _F.TYPE_BYTES, _F.TYPE_MESSAGE

# (message, [(field, number, label, type, message type or None)]), in the order of the docstring.
_MESSAGES = [
    ("Point", [("x", 1, _REQ, _DBL, None), ("y", 2, _REQ, _DBL, None)]),
    ("Target", [("id", 1, _REQ, _U32, None), ("set_wkb", 2, _OPT, _BYTES, None), ("cut_wkb", 3, _OPT, _BYTES, None)]),
    ("TargetLayers", [("id", 1, _REQ, _U32, None), ("sets_wkb", 2, _REP, _BYTES, None)]),
    ("Layers", [("undetected_wkb", 1, _REP, _BYTES, None), ("targets", 2, _REP, _MSG, "TargetLayers")]),
    ("Tentative", [("id", 1, _REQ, _U32, None), ("uav", 2, _REQ, _U32, None), ("step", 3, _REQ, _U32, None)]),
    ("TentativeList", [("items", 1, _REP, _MSG, "Tentative")]),
    ("IdList", [("ids", 1, _REP, _U32, None)]),
    ("Estimate", [
        ("step", 1, _REQ, _U32, None), ("uav", 2, _REQ, _U32, None),
        ("x", 3, _REQ, _DBL, None), ("y", 4, _REQ, _DBL, None), ("heading", 5, _REQ, _DBL, None),
        ("targets", 6, _REP, _MSG, "Target"), ("undetected_wkb", 7, _OPT, _BYTES, None),
        ("plan", 8, _REP, _MSG, "Point"), ("layers", 9, _OPT, _MSG, "Layers"),
        ("tentative", 10, _OPT, _MSG, "TentativeList"), ("refuted", 11, _OPT, _MSG, "IdList"),
        ("undetected_cut_wkb", 12, _OPT, _BYTES, None), ("base", 13, _OPT, _BYTES, None),
        ("flags", 14, _OPT, _U32, None),
    ]),
]


def file_descriptor() -> descriptor_pb2.FileDescriptorProto:
    fd = descriptor_pb2.FileDescriptorProto(name=FILE_NAME, package=PACKAGE, syntax="proto2")
    for name, fields in _MESSAGES:
        m = fd.message_type.add(name=name)
        for fname, number, label, typ, ref in fields:
            f = m.field.add(name=fname, number=number, label=label, type=typ)
            if ref is not None:
                f.type_name = f".{PACKAGE}.{ref}"
            if label == _REP and typ in (_U32, _DBL):
                f.options.packed = True
    return fd


def schema_data() -> bytes:
    """The ``FileDescriptorSet`` that ``log.mcap`` publishes for ``setfleet.Estimate``."""
    return descriptor_pb2.FileDescriptorSet(file=[file_descriptor()]).SerializeToString()


_POOL = descriptor_pool.DescriptorPool()
_POOL.Add(file_descriptor())
PB = {name: message_factory.GetMessageClass(_POOL.FindMessageTypeByName(f"{PACKAGE}.{name}")) for name, _ in _MESSAGES}


def pack(msg) -> bytes:
    """An :class:`~setfleet.protocol.messages.Estimate` (or anything with its fields) as bytes."""
    if not all(math.isfinite(v) for v in (msg.x, msg.y, msg.heading, *(c for p in msg.plan for c in p))):
        raise ProtocolError("an Estimate with a number that is not finite")
    targets = sorted(msg.targets.items())
    sets = [_region(msg.undetected)] + [_region(z) for _, z in targets]
    base = getattr(msg, "base", None)
    if msg.has_cuts and (base is None or msg.layers is not None):
        raise ProtocolError("an estimate with cuts needs a base, and no layers")
    if msg.layers is not None:
        lt = sorted(msg.layers.targets.items())
        sets += list(msg.layers.undetected) + [g for _, ls in lt for g in ls]
    wkb = encode_sets(sets)
    p = PB["Estimate"](step=msg.step, uav=msg.uav, x=msg.x, y=msg.y, heading=msg.heading)
    if isinstance(msg.undetected, Cut):
        p.undetected_cut_wkb = wkb[0]
    else:
        p.undetected_wkb = wkb[0]
    if base is not None:
        p.base = base
    if msg.flags:
        p.flags = msg.flags
    for (j, z), b in zip(targets, wkb[1:]):
        if isinstance(z, Cut):
            p.targets.add(id=j, cut_wkb=b)
        else:
            p.targets.add(id=j, set_wkb=b)
    for x, y in msg.plan:
        p.plan.add(x=x, y=y)
    n = 1 + len(targets)
    if msg.layers is not None:
        q = len(msg.layers.undetected)
        p.layers.undetected_wkb.extend(wkb[n:n + q])
        n += q
        for j, ls in lt:
            p.layers.targets.add(id=j, sets_wkb=wkb[n:n + len(ls)])
            n += len(ls)
    if msg.tentative is not None:
        p.tentative.SetInParent()
        for j, (u, k) in sorted(msg.tentative.items()):
            p.tentative.items.add(id=j, uav=u, step=k)
    if msg.proven_false is not None:
        p.refuted.SetInParent()
        p.refuted.ids.extend(sorted(msg.proven_false))
    try:
        return p.SerializeToString()
    except (EncodeError, ValueError, TypeError) as exc:  # pragma: no cover - every field is set above
        raise ProtocolError(f"an estimate that cannot be encoded: {exc}") from None


def _region(g):
    return g.region if isinstance(g, Cut) else g


def unpack(payload: bytes) -> dict:
    """The fields of an estimate (the keyword arguments of ``Estimate``), every one checked."""
    try:
        p = PB["Estimate"].FromString(payload)
    except (DecodeError, ValueError, TypeError) as exc:
        raise ProtocolError(f"not a setfleet.Estimate: {exc}") from None
    if not p.IsInitialized():  # FromString takes a message missing a required field
        raise ProtocolError("a setfleet.Estimate missing a required field")
    ids = [_int(t.id, f"targets[{n}].id") for n, t in enumerate(p.targets)]
    if len(set(ids)) != len(ids):
        raise ProtocolError("targets: an id twice")
    for n, t in enumerate(p.targets):
        if t.HasField("set_wkb") == t.HasField("cut_wkb"):
            raise ProtocolError(f"targets[{n}]: exactly one of set_wkb and cut_wkb")
    if p.HasField("undetected_wkb") == p.HasField("undetected_cut_wkb"):
        raise ProtocolError("exactly one of undetected_wkb and undetected_cut_wkb")
    cut = {t.id for t in p.targets if t.HasField("cut_wkb")}
    zbar_cut = p.HasField("undetected_cut_wkb")
    if p.HasField("base") and len(p.base) != BASE_DIGEST_BYTES:
        raise ProtocolError(f"base: a digest of {BASE_DIGEST_BYTES} bytes, got {len(p.base)}")
    if (cut or zbar_cut) and (not p.HasField("base") or p.HasField("layers")):
        raise ProtocolError("cuts need a base, and come without layers")
    # In the order the JSON decoder reads them (targets, layers, undetected): sets are
    # looked up in and added to the cache of valid sets in that order (wkb._content_key).
    blobs = [t.cut_wkb if t.id in cut else t.set_wkb for t in p.targets]
    layers = None
    if p.HasField("layers"):
        lu = list(p.layers.undetected_wkb)
        if not lu:
            raise ProtocolError("layers.undetected: at least one set")
        lids = [_int(t.id, "layers.targets.id") for t in p.layers.targets]
        if sorted(lids) != sorted(ids) or len(set(lids)) != len(lids):
            raise ProtocolError("layers.targets must list exactly the ids in targets")
        for t in p.layers.targets:
            if len(t.sets_wkb) != len(lu):
                raise ProtocolError(f"layers.targets: {len(t.sets_wkb)} sets for id {t.id}, but {len(lu)} for undetected")
        blobs += lu + [b for t in p.layers.targets for b in t.sets_wkb]
    sets = decode_sets(blobs + [p.undetected_cut_wkb if zbar_cut else p.undetected_wkb], "estimate")
    targets = {j: Cut(z) if j in cut else z for j, z in zip(ids, sets[:len(ids)])}
    if p.HasField("layers"):
        n, q = len(ids), len(p.layers.undetected_wkb)
        und = tuple(sets[n:n + q])
        n += q
        lt = {}
        for t in p.layers.targets:
            lt[t.id] = tuple(sets[n:n + q])
            n += q
        layers = Layers(und, lt)
    tentative = None
    if p.HasField("tentative"):
        tentative = {}
        for n, t in enumerate(p.tentative.items):
            j = _int(t.id, f"tentative[{n}].id")
            if j not in targets or j in tentative:
                raise ProtocolError(f"tentative[{n}]: id {j} is not in targets, or twice")
            tentative[j] = (_int(t.uav, f"tentative[{n}].uav"), _int(t.step, f"tentative[{n}].step"))
    proven = None
    if p.HasField("refuted"):
        proven = tuple(_int(j, "refuted") for j in p.refuted.ids)
        if set(proven) & set(targets) or len(set(proven)) != len(proven):
            raise ProtocolError("refuted: an id twice, or also in targets")
    return dict(
        step=_int(p.step, "step"),
        uav=_int(p.uav, "uav"),
        x=_num(p.x, "x"),
        y=_num(p.y, "y"),
        heading=_num(p.heading, "heading"),
        targets=targets,
        undetected=Cut(sets[-1]) if zbar_cut else sets[-1],
        plan=tuple((_num(pt.x, "plan"), _num(pt.y, "plan")) for pt in p.plan),
        layers=layers,
        tentative=tentative,
        proven_false=proven,
        base=p.base if p.HasField("base") else None,
        flags=p.flags,
    )
