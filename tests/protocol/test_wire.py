"""The binary estimate (issue 13): protobuf envelope, WKB sets, every check of the JSON codec.

Round trips are exact (the same doubles, rings and types); every malformed payload is a
:class:`ProtocolError`, never another exception.
"""

from __future__ import annotations

import dataclasses
import struct

import jsonschema
import orjson

import numpy as np
import pytest
import shapely
import shapely.affinity
from hypothesis import HealthCheck, given, settings, strategies as st
from shapely.geometry import LineString, MultiPolygon, Point, Polygon, box

from setfleet.protocol import keys, wire
from setfleet.protocol.detector import Layers
from setfleet.protocol.messages import Estimate, Fused, ProtocolError, decode_for_key
from setfleet.protocol.wkb import EMPTY_WKB, decode_sets, encode_sets

HOLED = box(0, 0, 10, 10).difference(box(2, 2, 4, 4))
MULTI = MultiPolygon([box(0, 0, 1, 1), box(5, 5, 6, 7).difference(box(5.2, 5.2, 5.4, 5.4))])
PB = wire.PB


def estimate(**kw) -> Estimate:
    base = dict(step=3, uav=1, x=10.5, y=-2.25, heading=0.1, targets={2: HOLED, 0: MULTI}, undetected=MULTI,
                plan=((1.0, 2.0), (3.5, 4.0)))
    base.update(kw)
    return Estimate(**base)


def detector_estimate() -> Estimate:
    return estimate(layers=Layers((box(0, 0, 3, 3), HOLED), {0: (box(0, 0, 1, 1), MULTI), 2: (HOLED, HOLED)}),
                    tentative={2: (1, 3)}, proven_false=(7, 9))


def same(a: Estimate, b: Estimate) -> bool:
    def eq(g, h):
        return g.geom_type == h.geom_type and shapely.equals_exact(g, h, 0) and \
            (shapely.get_coordinates(g) == shapely.get_coordinates(h)).all()
    ok = (a.step, a.uav, a.x, a.y, a.heading, a.plan, a.tentative, a.proven_false) == \
         (b.step, b.uav, b.x, b.y, b.heading, b.plan, b.tentative, b.proven_false)
    ok = ok and a.targets.keys() == b.targets.keys() and all(eq(a.targets[j], b.targets[j]) for j in a.targets)
    ok = ok and eq(a.undetected, b.undetected) and (a.layers is None) == (b.layers is None)
    if a.layers is not None:
        ok = ok and all(eq(g, h) for g, h in zip(a.layers.undetected, b.layers.undetected))
        ok = ok and a.layers.targets.keys() == b.layers.targets.keys()
        ok = ok and all(eq(g, h) for j in a.layers.targets for g, h in zip(a.layers.targets[j], b.layers.targets[j]))
    return ok


@pytest.mark.parametrize("msg", [estimate(), estimate(targets={}, undetected=MultiPolygon(), plan=()), detector_estimate(),
                                 estimate(tentative={}, proven_false=())],
                         ids=["plain", "empty", "detector", "no-hypotheses-yet"])
def test_round_trip_is_exact_and_byte_stable(msg):
    payload = msg.encode()
    back = Estimate.decode(payload)
    assert same(back, msg) and back.encode() == payload
    # The same message as JSON (its form for readers that want one) says the same.
    assert Estimate.decode(Estimate.from_json(msg.to_json()).encode()).to_json() == msg.to_json()


def test_the_fleet_flags_travel_in_both_forms_and_only_when_raised():
    for form in (lambda m: Estimate.decode(m.encode()), lambda m: Estimate.from_json(m.to_json())):
        assert form(estimate(flags=5)).flags == 5 and form(estimate(flags=2**32 - 1)).flags == 2**32 - 1
        assert form(estimate()).flags == 0
    # None raised: the message is byte for byte what it was before the field.
    assert not PB["Estimate"].FromString(estimate().encode()).HasField("flags")
    assert "flags" not in estimate().to_json()
    for bad in (-1, 2.5, "4", True, 2**32, None):
        d = estimate().to_json()
        d["flags"] = bad
        with pytest.raises(ProtocolError, match="flags"):
            Estimate.from_json(d)


def test_absent_and_empty_detector_fields_stay_apart():
    assert Estimate.decode(estimate().encode()).tentative is None
    back = Estimate.decode(estimate(tentative={}, proven_false=()).encode())
    assert back.tentative == {} and back.proven_false == ()


def test_it_is_protobuf_with_wkb_sets_and_smaller_than_json():
    e = estimate()
    m = PB["Estimate"].FromString(e.encode())
    assert shapely.from_wkb(m.undetected_wkb).equals(MULTI) and [t.id for t in m.targets] == [0, 2]
    # Sets as a fleet makes them (coordinates of 17 digits): under half their JSON.
    real = estimate(undetected=box(0, 0, 500, 500).difference(Point(250.3, 120.7).buffer(60.1)),
                    targets={0: Point(33.3, 44.4).buffer(12.7), 1: Point(99.1, 7.7).buffer(3.3)})
    assert len(real.encode()) < 0.5 * len(orjson.dumps(real.to_json()))


def test_sets_travel_bit_for_bit():
    rng = np.random.default_rng(3)
    g = shapely.convex_hull(shapely.multipoints(rng.uniform(-1e4, 1e4, (64, 2)))).union(
        box(2e4 + 1e-9, 1 / 3, 2e4 + 7.123456789012345, 5e-7))
    back = Estimate.decode(estimate(undetected=g).encode()).undetected
    assert (shapely.get_coordinates(back) == shapely.get_coordinates(g)).all() and back.geom_type == g.geom_type


def test_a_set_seen_before_is_the_same_object():
    first, again = Estimate.decode(estimate().encode()), Estimate.decode(estimate().encode())
    assert again.undetected is first.undetected is first.targets[0]


def test_which_sets_are_one_object_does_not_depend_on_the_wire():
    """The estimator skips work on sets that are one object, so the binary codec must
    share sets exactly as the JSON one did (one cache, one key, the same order), or
    fused sets would differ in the order of a ring's vertices (seen with layers)."""
    g = box(0, 0, 7, 7).difference(Point(3.1, 3.3).buffer(1.7))
    h = box(0, 0, 9, 9).difference(Point(2.1, 5.3).buffer(1.1))
    msg = estimate(undetected=g, targets={0: g, 1: h}, layers=Layers((h, g), {0: (g, g), 1: (h, h)}))
    b = Estimate.decode(msg.encode())
    assert b.undetected is b.targets[0] is b.layers.undetected[1] is b.layers.targets[0][0] is b.layers.targets[0][1]
    assert b.targets[1] is b.layers.undetected[0] is b.layers.targets[1][1] and b.targets[1] is not b.targets[0]
    j = Estimate.decode(orjson.dumps(msg.to_json()), "json")  # a set read as JSON is the one read as WKB
    assert j.undetected is b.undetected and j.targets[1] is b.targets[1]
    from setfleet.protocol.geojson import _ValidSets, _fast_arrays, encode_set
    from setfleet.protocol.wkb import _content_key, encode_sets

    sets = [g, MULTI, HOLED, box(1, 1, 2, 2)]
    for x, b in zip(sets, encode_sets(sets)):
        d = encode_set(x)
        k = _content_key(b, 6 if x.geom_type == "MultiPolygon" else 3, "set")
        assert _ValidSets.key(d["type"], *_fast_arrays(d["type"], d["coordinates"])) == k


# --- malformed binary payloads ----------------------------------------------------------

def refused(payload: bytes, match: str | None = None) -> str:
    with pytest.raises(ProtocolError) as exc:
        decode_for_key(keys.estimate(1), payload)
    if match is not None:
        assert match in str(exc.value), str(exc.value)
    return str(exc.value)


def proto(**over) -> PB["Estimate"]:
    p = PB["Estimate"].FromString(estimate().encode())
    for k, v in over.items():
        if isinstance(v, bytes) or not hasattr(getattr(p, k), "add"):
            setattr(p, k, v)
    return p


def wkb_polygon(coords, dims: int = 2, header: bytes = b"\x01\x03\x00\x00\x00") -> bytes:
    flat = [c for p in coords for c in p]
    return header + struct.pack("<I", 1) + struct.pack("<I", len(coords)) + struct.pack(f"<{len(flat)}d", *flat)


SQUARE = [(0, 0), (10, 0), (10, 10), (0, 10), (0, 0)]


def test_not_protobuf_or_cut_short():
    good = estimate().encode()
    for bad in (b"", b"\xff" * 32, b'{"step": 3, "uav": 1}', good[:-3], good[: len(good) // 2], b"\x08" * 9):
        refused(bad)


def test_json_on_the_estimate_key_is_refused_and_an_estimate_is_no_fused():
    refused(Estimate.from_json(estimate().to_json()).to_json().__repr__().encode())
    with pytest.raises(ProtocolError):
        decode_for_key(keys.fused(1), estimate().encode())


@pytest.mark.parametrize("field", ["step", "uav", "x", "y", "heading", "undetected_wkb"])
def test_a_missing_required_field(field):
    p = proto()
    p.ClearField(field)
    refused(p.SerializePartialToString())


def test_a_target_without_its_set_or_id():
    p = proto()
    p.targets[0].ClearField("set_wkb")
    refused(p.SerializePartialToString())
    p = proto()
    p.targets[1].ClearField("id")
    refused(p.SerializePartialToString())


def test_numbers_out_of_range_or_not_finite():
    for over in ({"step": 2**32 - 1}, {"uav": 10**7}, {"x": float("nan")}, {"y": float("inf")}, {"heading": -float("inf")}):
        refused(proto(**over).SerializeToString())
    p = proto()
    p.plan[0].x = float("nan")
    refused(p.SerializeToString())
    p = proto()
    p.targets[0].id = 2**31
    refused(p.SerializeToString())


def test_key_and_payload_name_the_same_uav():
    with pytest.raises(ProtocolError, match="key names UAV 2"):
        decode_for_key(keys.estimate(2), estimate(uav=1).encode())


def test_an_id_twice_and_mismatched_detector_fields():
    p = proto()
    p.targets.add(id=0, set_wkb=p.targets[0].set_wkb)
    refused(p.SerializeToString(), "twice")
    base = PB["Estimate"].FromString(detector_estimate().encode())
    for mutate in (lambda p: p.layers.targets[0].sets_wkb.pop(),  # a count other than undetected's
                   lambda p: p.layers.targets.pop(),  # an id of targets without layers
                   lambda p: p.layers.ClearField("undetected_wkb") or [t.ClearField("sets_wkb") for t in p.layers.targets],
                   lambda p: p.tentative.items.add(id=99, uav=0, step=0),  # not a target
                   lambda p: p.tentative.items.add(id=2, uav=0, step=0),  # twice
                   lambda p: p.refuted.ids.append(2),  # refuted, yet a target
                   lambda p: p.refuted.ids.append(7)):  # refuted twice
        p = PB["Estimate"]()
        p.CopyFrom(base)
        mutate(p)
        refused(p.SerializeToString())


BOWTIE = wkb_polygon([(0, 0), (10, 10), (10, 0), (0, 10), (0, 0)])


@pytest.mark.parametrize("blob, why", [
    (BOWTIE, "invalid polygon"),
    (wkb_polygon([(0, 0), (1, 1), (0, 0)]), "invalid polygon"),  # a ring of 3 positions
    (wkb_polygon([(0, 0), (10, 0), (10, 10), (0, 10)]), "not WKB"),  # open ring
    (wkb_polygon([(0, 0), (10, 0), (np.nan, 10), (0, 10), (0, 0)]), "not finite"),
    (wkb_polygon([(0, 0), (10, 0), (np.inf, 10), (0, 10), (0, 0)]), "not finite"),
    (wkb_polygon(SQUARE) + b"\x00\x00", "wrong length"),  # trailing bytes
    (wkb_polygon(SQUARE)[:-8], "not WKB"),  # cut short
    (wkb_polygon(SQUARE)[:9] + struct.pack("<I", 2**31) + wkb_polygon(SQUARE)[13:], "not WKB"),  # a count past the end
    (b"\x01\x03\x00\x00\x00\xff\xff\xff\xff", "not WKB"),  # 4 billion rings
    (wkb_polygon([(x, y, 5.0) for x, y in SQUARE], header=b"\x01\xeb\x03\x00\x00"), "little-endian ISO WKB"),  # Z
    (wkb_polygon(SQUARE, header=b"\x00\x00\x00\x00\x03"), "little-endian ISO WKB"),  # big-endian
    (shapely.to_wkb(Point(1, 2)), "little-endian ISO WKB"),
    (shapely.to_wkb(LineString([(0, 0), (1, 1)])), "little-endian ISO WKB"),
    (shapely.to_wkb(shapely.GeometryCollection([box(0, 0, 1, 1)])), "little-endian ISO WKB"),
    (shapely.to_wkb(Polygon()), None),  # the empty set is MULTIPOLYGON EMPTY
    (b"\x01\x06\x00\x00\x00\x01\x00\x00\x00" + shapely.to_wkb(Point(0, 0)), "not WKB"),  # a point in a MultiPolygon
    (shapely.to_wkb(MultiPolygon([box(0, 0, 2, 2), box(1, 1, 3, 3)])), "invalid polygon"),  # overlapping parts
    (shapely.to_wkb(MultiPolygon([box(0, 0, 1, 1)]))[:-1], "not WKB"),
    (b"", "little-endian ISO WKB"),
    (EMPTY_WKB + b"\x00", None),  # the empty set, with a byte more
    (b"\x01\x06\x00\x00\x00\x01\x00\x00\x00" + shapely.to_wkb(Polygon()), "empty polygon"),
    # parts GEOS reads but the contract does not allow: big-endian, a flag bit in the type
    (b"\x01\x06\x00\x00\x00\x01\x00\x00\x00" + shapely.to_wkb(box(0, 0, 1, 1), byte_order=0), "no 2D little-endian Polygon"),
    (b"\x01\x06\x00\x00\x00\x01\x00\x00\x00\x01\x03\x00\x00\x02" + shapely.to_wkb(box(0, 0, 1, 1), byte_order=1)[5:],
     "no 2D little-endian Polygon"),
])
def test_bad_sets_are_refused_in_every_place(blob, why):
    refused(proto(undetected_wkb=blob).SerializeToString(), why)
    p = proto()
    p.targets[1].set_wkb = blob
    refused(p.SerializeToString(), why)
    p = PB["Estimate"].FromString(detector_estimate().encode())
    p.layers.targets[0].sets_wkb[1] = blob
    refused(p.SerializeToString(), why)
    for _ in range(2):  # refused every time: only valid sets are remembered
        with pytest.raises(ProtocolError):
            decode_sets([blob])


def test_too_many_vertices(monkeypatch):
    import setfleet.protocol.wkb as W

    monkeypatch.setattr(W, "MAX_VERTICES", 8)
    refused(proto(undetected_wkb=shapely.to_wkb(box(0, 0, 1, 1).buffer(1.0))).SerializeToString(), "vertices")


def test_encoding_refuses_what_is_no_set_or_not_finite():
    with pytest.raises(ProtocolError):
        encode_sets([LineString([(0, 0), (1, 1)])])
    with pytest.raises(ProtocolError):
        estimate(undetected=Point(0, 0)).encode()
    with pytest.raises(ProtocolError):
        estimate(x=float("nan")).encode()


@settings(max_examples=300, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(st.data())
def test_any_damage_to_a_payload_is_a_protocol_error_or_a_valid_estimate(data):
    """Bytes flipped, cut, inserted anywhere in a valid estimate: decoding raises
    ProtocolError, or gives an estimate whose every set is valid (a flipped bit in a
    coordinate can leave a valid set)."""
    payload = bytearray(data.draw(st.sampled_from([estimate(), detector_estimate()])).encode())
    for _ in range(data.draw(st.integers(1, 4))):
        i = data.draw(st.integers(0, len(payload) - 1))
        op = data.draw(st.sampled_from(["flip", "cut", "insert", "truncate"]))
        if op == "flip":
            payload[i] ^= 1 << data.draw(st.integers(0, 7))
        elif op == "cut":
            del payload[i:i + data.draw(st.integers(1, 16))]
        elif op == "insert":
            payload[i:i] = data.draw(st.binary(min_size=1, max_size=16))
        else:
            del payload[i:]
        if not payload:
            payload = bytearray(b"\x00")
    try:
        msg = decode_for_key(keys.estimate(1), bytes(payload))
    except ProtocolError:
        return
    for g in [msg.undetected, *msg.targets.values()]:
        assert g.is_valid and g.geom_type in ("Polygon", "MultiPolygon")
        assert np.isfinite(shapely.get_coordinates(g)).all()


def test_a_set_that_recurs_is_parsed_once_and_one_that_left_the_cache_is_parsed_again(monkeypatch):
    import setfleet.protocol.wkb as W
    from setfleet.protocol.geojson import _VALID

    calls = []
    parse = W._parse
    monkeypatch.setattr(W, "_parse", lambda raw, where: calls.append(len(raw)) or parse(raw, where))
    g = Point(11.1, 12.2).buffer(3.3)
    msg = estimate(undetected=g, targets={0: g, 1: Point(1.5, 2.5).buffer(1.25)})
    first = Estimate.decode(msg.encode())
    again = Estimate.decode(msg.encode())
    assert calls == [3] and again.undetected is first.undetected is first.targets[0]  # one call, then known
    _VALID._sets.clear()  # gone from the cache (as an eviction would): parsed anew, the same set
    third = Estimate.decode(msg.encode())
    assert calls == [3, 3] and third.undetected is not first.undetected and third.undetected.equals(g)


# --- shared bases: sets sent as cuts of the sender's base (issue 13) ---------------------

BASE = bytes(range(16))


def cut_estimate(**kw) -> Estimate:
    return estimate(targets={2: HOLED, 0: wire.Cut(box(0, 0, 1, 1))}, undetected=wire.Cut(MultiPolygon()), base=BASE, **kw)


def test_cuts_and_the_base_travel_exactly_and_in_json():
    msg = cut_estimate()
    payload = msg.encode()
    back = Estimate.decode(payload)
    assert back.base == BASE and back.encode() == payload
    assert isinstance(back.undetected, wire.Cut) and back.undetected.region.is_empty
    assert isinstance(back.targets[0], wire.Cut) and shapely.equals_exact(back.targets[0].region, box(0, 0, 1, 1), 0)
    assert not isinstance(back.targets[2], wire.Cut) and back.detected == [0, 2]
    d = msg.to_json()
    assert d["base"] == BASE.hex() and "undetected" not in d and d["undetected_cut"]["type"] == "MultiPolygon"
    assert [sorted(t) for t in d["targets"]] == [["cut", "id"], ["id", "set"]]
    jsonschema.validate(d, Estimate.SCHEMA)
    assert Estimate.from_json(d).encode() == payload
    with pytest.raises(jsonschema.ValidationError):  # a Zbar both ways
        jsonschema.validate({**d, "undetected": d["undetected_cut"]}, Estimate.SCHEMA)
    # A sender of a perfect detector names its base even when it sends every set in full.
    full = estimate(base=BASE)
    assert Estimate.decode(full.encode()).base == BASE and Estimate.decode(estimate().encode()).base is None


def test_the_base_digest_names_the_content():
    a = wire.base_digest(MULTI, {2: HOLED, 0: MULTI})
    assert len(a) == wire.BASE_DIGEST_BYTES
    assert a == wire.base_digest(shapely.from_wkb(shapely.to_wkb(MULTI)), {0: MULTI, 2: HOLED})
    assert a != wire.base_digest(MULTI, {2: MULTI, 0: HOLED})  # the same sets under other ids
    assert a != wire.base_digest(MULTI, {0: MULTI})
    moved = shapely.affinity.translate(HOLED, 1e-12, 0.0)
    assert a != wire.base_digest(MULTI, {2: moved, 0: MULTI})


def test_malformed_cuts_are_refused():
    p = PB["Estimate"].FromString(cut_estimate().encode())
    q = PB["Estimate"]()
    q.CopyFrom(p)
    q.targets[1].cut_wkb = EMPTY_WKB  # target 2 with a set and a cut
    refused(q.SerializeToString(), "exactly one of set_wkb and cut_wkb")
    q.CopyFrom(p)
    q.targets[0].ClearField("cut_wkb")  # target 0 with neither
    refused(q.SerializePartialToString(), "exactly one")
    q.CopyFrom(p)
    q.undetected_wkb = EMPTY_WKB  # Zbar both ways
    refused(q.SerializeToString(), "exactly one of undetected_wkb and undetected_cut_wkb")
    q.CopyFrom(p)
    q.ClearField("base")
    refused(q.SerializeToString(), "cuts need a base")
    q.CopyFrom(p)
    q.base = b"\x00" * 15
    refused(q.SerializeToString(), "16 bytes")
    q.CopyFrom(p)
    q.targets[0].cut_wkb = wkb_polygon(SQUARE, header=b"\x01\x02\x00\x00\x00")  # a line as a cut
    refused(q.SerializeToString())
    with pytest.raises(ProtocolError, match="no layers"):
        dataclasses.replace(detector_estimate(), undetected=wire.Cut(MULTI), base=BASE).encode()
    with pytest.raises(ProtocolError, match="base"):
        estimate(undetected=wire.Cut(MULTI)).encode()


def test_json_cuts_are_checked_and_a_fused_has_none():
    d = cut_estimate().to_json()
    for bad in ({**d, "base": "zz" * 16}, {**d, "base": "00"}, {k: v for k, v in d.items() if k != "base"},
                {**d, "undetected": d["undetected_cut"]},
                {**d, "targets": [{"id": 0, "cut": d["undetected_cut"], "set": d["undetected_cut"]}], "detected": [0]}):
        with pytest.raises(ProtocolError):
            Estimate.from_json(bad)
    f = Fused(3, 1, 0.0, 0.0, 0.0, {}, MULTI, phi=MULTI.area, fov=box(0, 0, 1, 1)).to_json()
    f["targets"] = [{"id": 0, "cut": f["undetected"]}]
    f["detected"] = [0]
    with pytest.raises(ProtocolError):
        Fused.from_json(f)
