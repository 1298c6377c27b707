"""Message types and their codec (docs/architecture.md section 4), and the key space."""

from __future__ import annotations

import json

import numpy as np
import pytest
import shapely
from shapely.geometry import MultiPolygon, Polygon, box

from setfleet.protocol import keys
from setfleet.protocol.messages import (
    MAX_PAYLOAD_BYTES,
    TYPES,
    Detection,
    Detections,
    Estimate,
    Fused,
    Link,
    ProtocolError,
    State,
    Truth,
    decode_for_key,
    decode_set,
    encode_set,
)

HOLED = box(0, 0, 10, 10).difference(box(2, 2, 4, 4))
MULTI = MultiPolygon([box(0, 0, 1, 1), box(5, 5, 6, 7).difference(box(5.2, 5.2, 5.4, 5.4))])


def estimate(cls=Estimate, **kw):
    base = dict(step=3, uav=1, x=10.5, y=-2.25, heading=0.1, targets={2: HOLED, 0: MULTI}, undetected=MULTI,
                plan=((1.0, 2.0), (3.5, 4.0)))
    base.update(kw)
    return cls(**base)


SAMPLES = [
    State(0, 2, 1.5, 2.5, 100.0, -3.1),
    Detections(4, 0, ()),
    Detections(4, 0, (Detection(3, (0.0, 1.0, 20.0, 21.0)), Detection(0, (-5.0, -5.0, 5.0, 5.0)))),
    estimate(),
    estimate(targets={}, undetected=MultiPolygon()),
    estimate(Fused, phi=123.5, fov=box(0, 0, 3, 3), links=(Link(0, "delivered"), Link(2, "delayed", 2))),
    estimate(Fused, targets={}, undetected=MultiPolygon(), phi=0.0, fov=MultiPolygon(), plan=()),
    Truth(7, 7.0, ((0, 1.0, 2.0), (1, 3.0, 4.0)), ((0, 5.0, 6.0, 100.0, 0.5),)),
    Truth(0, 0.0, (), ()),
    estimate(Fused, phi=1.0, links=(Link(0, "dropped"),), flags=3),
]


def _same_sets(a: dict, b: dict) -> bool:
    return a.keys() == b.keys() and all(a[j].equals(b[j]) for j in a)


@pytest.mark.parametrize("msg", SAMPLES, ids=lambda m: type(m).__name__)
def test_round_trip(msg):
    back = type(msg).decode(msg.encode())
    assert type(back) is type(msg)
    if isinstance(msg, Estimate):
        for f in ("step", "uav", "x", "y", "heading", "plan", "flags"):
            assert getattr(back, f) == getattr(msg, f)
        assert _same_sets(back.targets, msg.targets)
        assert back.undetected.equals(msg.undetected) or (back.undetected.is_empty and msg.undetected.is_empty)
        assert back.detected == sorted(msg.targets)
        if isinstance(msg, Fused):
            assert back.phi == msg.phi and back.links == msg.links
            assert back.fov.equals(msg.fov) or (back.fov.is_empty and msg.fov.is_empty)
    else:
        assert back == msg
    assert back.encode() == msg.encode()  # byte-stable


def test_every_type_covered_and_schema_titles():
    assert {type(m) for m in SAMPLES} == set(TYPES)
    for t in TYPES:
        assert t.SCHEMA["title"] == f"setfleet.{t.TYPE}"
        assert t.SCHEMA["type"] == "object" and "step" in t.SCHEMA["required"]
        json.dumps(t.SCHEMA)


def test_payload_is_utf8_json_with_step():
    # The estimate is protobuf on the wire (issue 13, tests/protocol/test_wire.py); its
    # JSON form, still the contract's for readers that want one, is checked here too.
    for m in SAMPLES:
        d = m.to_json() if m.WIRE == "protobuf" else json.loads(m.encode().decode("utf-8"))
        assert d["step"] == m.step
        for f in d:
            assert f in type(m).SCHEMA["properties"]


def test_empty_set_is_a_multipolygon_with_no_coordinates():
    assert encode_set(Polygon()) == {"type": "MultiPolygon", "coordinates": []}
    assert decode_set({"type": "MultiPolygon", "coordinates": []}).is_empty


def test_sets_geojson():
    d = encode_set(HOLED)
    assert d["type"] == "Polygon" and len(d["coordinates"]) == 2
    assert decode_set(json.loads(json.dumps(d))).equals(HOLED)
    d = encode_set(MULTI)
    assert d["type"] == "MultiPolygon" and len(d["coordinates"]) == 2
    assert decode_set(json.loads(json.dumps(d))).equals(MULTI)
    with pytest.raises(ProtocolError):
        encode_set(box(0, 0, 1, 1).exterior)


# --- malformed payloads: each one a ProtocolError ---------------------------------------
# In JSON: the estimate's JSON form (a log written before issue 13) is decoded as
# strictly as ever; its binary form is tested in tests/protocol/test_wire.py.

def good(msg=None) -> dict:
    return json.loads(json.dumps((msg or estimate()).to_json()))


def enc(d) -> bytes:
    return json.dumps(d).encode()


def refused(cls, payload: bytes) -> str:
    with pytest.raises(ProtocolError) as exc:
        cls.decode(payload, "json")
    return str(exc.value)


def test_not_json():
    refused(State, b"{step: 1")
    refused(State, b"")
    refused(State, b"[1, 2]")  # JSON, but not an object


def test_not_utf8():
    refused(State, b'{"step": 0, "uav": 0, "x": "\xff\xfe"}')


@pytest.mark.parametrize("literal", [b"NaN", b"Infinity", b"-Infinity"])
def test_nan_and_infinity_literals(literal):
    p = b'{"step":0,"uav":0,"x":' + literal + b',"y":0,"z":0,"heading":0}'
    refused(State, p)


def test_overflowing_numbers():
    # 1e400 parses as inf; a 400-digit integer overflows float(); a 5000-digit one is
    # past Python's integer-parsing limit. None may escape as another exception.
    for x in (b"1e400", b"1" * 400, b"1" * 5000):
        refused(State, b'{"step":0,"uav":0,"x":' + x + b',"y":0,"z":0,"heading":0}')
    refused(State, b'{"step":' + b"9" * 30 + b',"uav":0,"x":0,"y":0,"z":0,"heading":0}')


def test_deep_nesting():
    refused(State, b"[" * 100_000 + b"]" * 100_000)


@pytest.mark.parametrize("field", ["step", "uav", "x", "y", "heading", "targets", "undetected", "detected"])
def test_missing_field(field):
    d = good()
    del d[field]
    assert f"'{field}'" in refused(Estimate, enc(d))


def test_missing_field_fused_and_others():
    for msg, field in ((estimate(Fused, phi=1.0, fov=box(0, 0, 1, 1)), "phi"), (estimate(Fused, phi=1.0, fov=box(0, 0, 1, 1)), "fov"),
                       (SAMPLES[0], "z"), (SAMPLES[2], "detections"), (SAMPLES[7], "time_s")):
        d = good(msg)
        del d[field]
        assert field in refused(type(msg), enc(d))


@pytest.mark.parametrize(
    "field, value",
    [("step", "3"), ("step", -1), ("step", 1.5), ("step", True), ("uav", None), ("x", "1"), ("x", True),
     ("heading", [0]), ("targets", {}), ("undetected", "everywhere"), ("detected", [0, "2"]), ("plan", [[1, 2, 3]])],
)
def test_wrong_type(field, value):
    d = good()
    d[field] = value
    refused(Estimate, enc(d))


def test_wrong_types_in_detections_and_truth():
    d = good(SAMPLES[2])
    d["detections"][0]["box"] = [0, 1, 2]
    refused(Detections, enc(d))
    d = good(SAMPLES[2])
    d["detections"][0]["box"] = [10, 1, 2, 21]  # min above max
    refused(Detections, enc(d))
    d = good(SAMPLES[7])
    d["targets"][0]["x"] = "1"
    refused(Truth, enc(d))
    d = good(SAMPLES[7])
    d["uavs"] = [1, 2]
    refused(Truth, enc(d))


def test_invalid_polygons():
    bowtie = {"type": "Polygon", "coordinates": [[[0, 0], [10, 10], [10, 0], [0, 10], [0, 0]]]}
    short = {"type": "Polygon", "coordinates": [[[0, 0], [1, 1], [0, 0]]]}
    overlapping = {"type": "MultiPolygon", "coordinates": [[[[0, 0], [2, 0], [2, 2], [0, 2], [0, 0]]],
                                                            [[[1, 1], [3, 1], [3, 3], [1, 3], [1, 1]]]]}
    for bad in (bowtie, short, overlapping, {"type": "Point", "coordinates": [0, 0]}, {"type": "Polygon"},
                {"type": "Polygon", "coordinates": [[[0, 0], [1, "a"], [1, 1], [0, 0]]]}):
        d = good()
        d["undetected"] = bad
        refused(Estimate, enc(d))
        d = good()
        d["targets"][0]["set"] = bad
        refused(Estimate, enc(d))


@pytest.mark.parametrize("position", [[1, "1"], ["1.5", 1], [True, 1], [1, False], [None, 1], [1], [1, 2, 3, 4], "11"])
def test_bad_positions_in_a_set_are_refused(position):
    # Sets decode through numpy; what numpy would quietly accept (a number as a
    # string, a boolean as 0 or 1, None as NaN) must still be refused.
    ring = [[0, 0], [10, 0], position, [0, 10], [0, 0]]
    d = good()
    d["targets"][0]["set"] = {"type": "Polygon", "coordinates": [ring]}
    refused(Estimate, enc(d))


def test_huge_integers_and_ragged_rings_in_a_set():
    ring = b"[[0,0],[10,0],[" + b"1" * 400 + b",5],[0,10],[0,0]]"
    d = good()
    d["undetected"] = {"type": "Polygon", "coordinates": [[[0, 0], [10, 0], [10, 10], [0, 0]], [[1, 1], [2, 1, 5, 6], [1, 2], [1, 1]]]}
    refused(Estimate, enc(d))
    p = enc(good()).replace(b'"undetected":', b'"undetected":{"type":"Polygon","coordinates":[' + ring + b']},"_":')
    refused(Estimate, p)


def test_sets_travel_exactly():
    # Shortest round-trip floats: what arrives is the double that was sent, bit for bit.
    rng = np.random.default_rng(3)
    pts = rng.uniform(-1e4, 1e4, size=(64, 2))
    g = shapely.convex_hull(shapely.multipoints(pts)).union(box(2e4 + 1e-9, 1 / 3, 2e4 + 7.123456789012345, 5e-7))
    e = estimate(undetected=g)
    back = Estimate.decode(e.encode()).undetected
    assert shapely.equals_exact(back, g, tolerance=0)
    assert (shapely.get_coordinates(back) == shapely.get_coordinates(g)).all()


def test_a_set_seen_before_is_the_same_set_and_a_bad_one_is_refused_every_time():
    # Sets that recur (a fleet's Z_j, many times a step) are built and checked once.
    e = estimate(undetected=HOLED, targets={0: HOLED, 2: MULTI})
    first, again = Estimate.decode(e.encode()), Estimate.decode(e.encode())
    assert again.undetected is first.undetected is first.targets[0]
    assert first.undetected.equals(HOLED) and first.targets[2].equals(MULTI)
    # The same coordinates split differently into rings, polygons or types are other sets.
    ring = [[0, 0], [10, 0], [10, 10], [0, 10], [0, 0]]
    as_polygon = decode_set({"type": "Polygon", "coordinates": [ring]}, strict=False)
    as_multi = decode_set({"type": "MultiPolygon", "coordinates": [[ring]]}, strict=False)
    assert as_polygon.geom_type == "Polygon" and as_multi.geom_type == "MultiPolygon"
    bowtie = {"type": "Polygon", "coordinates": [[[0, 0], [10, 10], [10, 0], [0, 10], [0, 0]]]}
    for _ in range(2):
        with pytest.raises(ProtocolError, match="invalid polygon"):
            decode_set(bowtie, strict=False)


def test_integer_coordinates_and_3d_positions_decode():
    d = good()
    d["undetected"] = {"type": "Polygon", "coordinates": [[[0, 0, 5], [10, 0, 5], [10, 10, 5], [0, 0, 5]]]}
    assert Estimate.decode(enc(d), "json").undetected.equals(Polygon([(0, 0), (10, 0), (10, 10)]))


def test_duplicate_target_ids():
    d = good()
    d["targets"].append(dict(d["targets"][0]))
    d["detected"].append(d["targets"][0]["id"])
    refused(Estimate, enc(d))
    d = good(SAMPLES[2])
    d["detections"].append(dict(d["detections"][0]))
    refused(Detections, enc(d))
    d = good(SAMPLES[7])
    d["targets"].append(dict(d["targets"][0]))
    refused(Truth, enc(d))
    d = good(SAMPLES[7])
    d["uavs"].append(dict(d["uavs"][0]))
    refused(Truth, enc(d))


def test_detected_must_match_targets():
    for detected in ([0], [0, 2, 5], [0, 0, 2], []):
        d = good()
        d["detected"] = detected
        refused(Estimate, enc(d))


def test_fused_links_checked():
    d = good(SAMPLES[5])
    d["links"][0]["status"] = "teleported"
    refused(Fused, enc(d))


def test_oversized_payload():
    p = b'{"step":0,"pad":"' + b"x" * MAX_PAYLOAD_BYTES + b'"}'
    assert "exceeds" in refused(State, p)


def test_payload_must_be_bytes():
    refused(State, '{"step": 0}')  # a str, not bytes
    assert State.decode(bytearray(SAMPLES[0].encode())) == SAMPLES[0]


# --- keys -----------------------------------------------------------------------------

def test_decode_for_key_checks_the_uav():
    m = SAMPLES[0]  # uav 2
    assert decode_for_key(keys.state(2), m.encode()) == m
    with pytest.raises(ProtocolError):
        decode_for_key(keys.state(1), m.encode())
    e = estimate(uav=4)
    assert decode_for_key(keys.estimate(4), e.encode()).uav == 4
    with pytest.raises(ProtocolError):
        decode_for_key(keys.fused(3), estimate(Fused, uav=4, phi=1.0).encode())
    assert isinstance(decode_for_key(keys.WORLD_TRUTH, SAMPLES[7].encode()), Truth)


def test_decode_for_key_decodes_by_the_key_type():
    with pytest.raises(ProtocolError):
        decode_for_key(keys.estimate(2), SAMPLES[0].encode())  # a State under an estimate key
    with pytest.raises(ProtocolError):
        decode_for_key("uav/2/velocity", SAMPLES[0].encode())
    with pytest.raises(ProtocolError):
        decode_for_key("uav/02/state", SAMPLES[0].encode())  # not the canonical spelling of UAV 2


def test_keys_parse_and_prefix():
    assert keys.parse("uav/12/fused") == ("fused", 12)
    assert keys.parse("uav/0/state") == ("state", 0)
    assert keys.parse(keys.WORLD_TRUTH) == ("truth", None)
    for bad in ("uav/x/state", "uav/1/state/extra", "world/other", "uav/007/estimate", "uav/-1/state"):
        with pytest.raises(ValueError):
            keys.parse(bad)
    assert keys.full("run-1", keys.state(3)) == "setfleet/run-1/uav/3/state"
    assert keys.relative("run-1", "setfleet/run-1/uav/3/state") == "uav/3/state"
    assert keys.relative("run-1", "setfleet/run-2/uav/3/state") is None
    for bad in ("", "a/b", "x" * 65, "a b", "*"):
        with pytest.raises(ValueError):
            keys.check_run_id(bad)


def test_keys_matching():
    assert keys.matches("uav/*/state", "uav/3/state")
    assert not keys.matches("uav/*/state", "uav/3/fused")
    assert keys.matches("**", "world/truth") and keys.matches("uav/**", "uav/1/estimate")
    assert not keys.matches("uav/*", "uav/1/state")
