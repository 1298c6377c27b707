"""The JSON schemas of the message types (docs/architecture.md section 4, a contract).

Each is a JSON Schema (draft 2020-12) of a message's JSON form; the recorder writes them
into ``log.mcap`` (:func:`setfleet.protocol.messages.schema_of` says which a log gets), so
that any reader can check a payload without setfleet. An ``estimate`` travels as protobuf
(:mod:`setfleet.protocol.wire`); its schema here is that of its JSON form.
"""

from __future__ import annotations

import copy

from setfleet.protocol.detector import DETECTOR_PROPS, TRUTH_DETECTOR_PROPS
from setfleet.protocol.fields import MAX_FLAGS

_NUM = {"type": "number"}
_INT = {"type": "integer", "minimum": 0}
_SET = {
    "type": "object",
    "description": "GeoJSON Polygon or MultiPolygon, ground-plane metres",
    "properties": {"type": {"enum": ["Polygon", "MultiPolygon"]}, "coordinates": {"type": "array"}},
    "required": ["type", "coordinates"],
}
_POINTS = {"type": "array", "items": {"type": "array", "items": _NUM, "minItems": 2, "maxItems": 2}}


def _schema(name: str, props: dict, required: list[str]) -> dict:
    return {
        "$schema": "https://json-schema.org/draft/2020-12/schema",
        "title": f"setfleet.{name}",
        "type": "object",
        "properties": props,
        "required": required,
    }

STATE = _schema(
    "State",
    {"step": _INT, "uav": _INT, "x": _NUM, "y": _NUM, "z": _NUM, "heading": _NUM},
    ["step", "uav", "x", "y", "z", "heading"],
)

DETECTIONS = _schema(
    "Detections",
    {
        "step": _INT,
        "uav": _INT,
        "detections": {
            "type": "array",
            "items": {
                "type": "object",
                "properties": {"target": _INT, "box": {"type": "array", "items": _NUM, "minItems": 4, "maxItems": 4}},
                "required": ["target", "box"],
            },
        },
        "served": {"type": "array", "items": _INT},
        "deadline": _NUM,
    },
    ["step", "uav", "detections"],
)

_ESTIMATE_PROPS = {
    "step": _INT,
    "uav": _INT,
    "x": _NUM,
    "y": _NUM,
    "heading": _NUM,
    "detected": {"type": "array", "items": _INT},
    "targets": {
        "type": "array",
        "items": {"type": "object", "properties": {"id": _INT, "set": _SET}, "required": ["id", "set"]},
    },
    "undetected": _SET,
    "plan": _POINTS,
    "flags": {"type": "integer", "minimum": 0, "maximum": MAX_FLAGS},
}
_ESTIMATE_REQUIRED = ["step", "uav", "x", "y", "heading", "detected", "targets", "undetected"]
# The optional fields of an imperfect detector (issue 12). A log whose scenario has one
# publishes schemas that describe them (``DETECTOR_SCHEMAS``); the others keep the
# schemas they always had, which accept them too (no schema forbids other fields).
ESTIMATE = _schema("Estimate", {
    **_ESTIMATE_PROPS,
    "targets": {
        "type": "array",
        "items": {"type": "object", "properties": {"id": _INT, "set": _SET, "cut": _SET}, "required": ["id"],
                  "oneOf": [{"required": ["set"]}, {"required": ["cut"]}]},
    },
    "undetected_cut": _SET,
    "base": {"type": "string", "pattern": "^[0-9a-f]{32}$"},
}, [f for f in _ESTIMATE_REQUIRED if f != "undetected"])
# Zbar in full or as a cut of the base (shared bases, protocol/wire.py), never both.
ESTIMATE["oneOf"] = [{"required": ["undetected"]}, {"required": ["undetected_cut"]}]

LINK_STATUSES = ("delivered", "dropped", "partitioned", "delayed", "out_of_range", "lost")

FUSED = _schema(
    "Fused",
    {
        **_ESTIMATE_PROPS,
        "phi": _NUM,
        "fov": _SET,
        "links": {
            "type": "array",
            "items": {
                "type": "object",
                "properties": {"from": _INT, "status": {"enum": list(LINK_STATUSES)}, "age": _INT},
            },
        },
    },
    _ESTIMATE_REQUIRED + ["phi", "fov", "plan"],
)

TRUTH = _schema(
    "Truth",
    {
        "step": _INT,
        "time_s": _NUM,
        "targets": {"type": "array", "items": {"type": "object", "properties": {"id": _INT, "x": _NUM, "y": _NUM}}},
        "uavs": {
            "type": "array",
            "items": {
                "type": "object",
                "properties": {"id": _INT, "x": _NUM, "y": _NUM, "z": _NUM, "heading": _NUM},
            },
        },
    },
    ["step", "time_s", "targets", "uavs"],
)

def _with(schema: dict, props: dict) -> dict:
    out = copy.deepcopy(schema)
    out["properties"].update(copy.deepcopy(props))
    return out


_TRUTH_DETECTOR = _with(TRUTH, TRUTH_DETECTOR_PROPS)
# misses: on every target, with an imperfect detector.
_TRUTH_DETECTOR["properties"]["targets"]["items"]["properties"]["misses"] = _INT
DETECTOR_SCHEMAS: dict[str, dict] = {
    "Estimate": _with(ESTIMATE, DETECTOR_PROPS),
    "Fused": _with(FUSED, DETECTOR_PROPS),
    "Truth": _TRUTH_DETECTOR,
}
