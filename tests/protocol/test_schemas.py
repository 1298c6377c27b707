"""Every payload of a run against the schemas the log publishes (docs/architecture.md section 4).

The schemas are read back from the MCAP file, as any reader without setfleet would, and
every message is validated against its channel's schema: with ``jsonschema``, and the
estimates (protobuf since issue 13) with the protobuf decoder of ``mcap-protobuf-support``
built from the log's ``FileDescriptorSet``, their WKB sets read by Shapely alone.
"""

from __future__ import annotations

import json

import jsonschema
import pytest
import shapely
from mcap.reader import make_reader
from mcap_protobuf.decoder import DecoderFactory

from setfleet.protocol.messages import TYPES, Estimate, decode_for_key
from setfleet.protocol import wire
from setfleet.tools.runlog.mcaplog import rest_of
from setfleet.protocol.scenario import load_scenario, with_overrides
from setfleet.tools.runtime.inprocess import run_inprocess


@pytest.fixture(scope="module")
def log(tmp_path_factory):
    sc = with_overrides(load_scenario("paper-moving"), **{
        "planner.kind": "lawnmower", "steps": 12, "faults.drop_probability": 0.3, "faults.delay_steps": 1,
        "faults.kills": [{"uav": 2, "at_step": 8}]})
    return run_inprocess(sc, tmp_path_factory.mktemp("schemas")).log_path


def _protobuf(schema, channel, data: bytes) -> dict:
    """An estimate as a reader that knows protobuf, WKB and nothing of setfleet reads it:
    the message from the log's FileDescriptorSet, each set a valid polygon from its WKB."""
    assert schema.encoding == "protobuf" and channel.message_encoding == "protobuf"
    m = DecoderFactory().decoder_for("protobuf", schema)(data)
    sets = [m.undetected_wkb] + [t.set_wkb for t in m.targets]
    for g in shapely.from_wkb(sets):
        assert g.geom_type in ("Polygon", "MultiPolygon") and g.is_valid
    return {"step": m.step, "uav": m.uav, "x": m.x, "y": m.y, "heading": m.heading,
            "targets": {t.id: shapely.from_wkb(t.set_wkb) for t in m.targets},
            "undetected": shapely.from_wkb(m.undetected_wkb), "plan": [(p.x, p.y) for p in m.plan]}


def test_every_payload_matches_its_published_schema(log):
    seen: dict[str, int] = {}
    with open(log, "rb") as f:
        for schema, channel, message in make_reader(f).iter_messages():
            seen[schema.name] = seen.get(schema.name, 0) + 1
            if schema.name == "setfleet.Estimate":
                d = _protobuf(schema, channel, message.data)
                ours = decode_for_key(rest_of(channel.topic), message.data, channel.message_encoding)
                assert isinstance(ours, Estimate) and channel.topic.endswith(f"uav/{d['uav']}/estimate")
                assert (d["step"], d["uav"], d["x"], d["y"], d["heading"]) == (ours.step, ours.uav, ours.x, ours.y, ours.heading)
                assert d["plan"] == list(ours.plan) and sorted(d["targets"]) == ours.detected
                assert all(shapely.equals_exact(d["targets"][j], z, 0) for j, z in ours.targets.items())
                assert shapely.equals_exact(d["undetected"], ours.undetected, 0)
                continue
            assert schema.encoding == "jsonschema" and channel.message_encoding == "json"
            spec = json.loads(schema.data)
            jsonschema.Draft202012Validator.check_schema(spec)
            jsonschema.validate(json.loads(message.data), spec, cls=jsonschema.Draft202012Validator)
    assert set(seen) == {f"setfleet.{t.TYPE}" for t in TYPES}  # every type, each with messages
    assert all(n > 0 for n in seen.values())


def test_the_published_schemas_are_the_code_s_and_they_refuse_a_broken_payload(log):
    with open(log, "rb") as f:
        summary = make_reader(f).get_summary()
    published = {s.name: json.loads(s.data) for s in summary.schemas.values() if s.encoding == "jsonschema"}
    assert published == {f"setfleet.{t.TYPE}": t.SCHEMA for t in TYPES if t.WIRE == "json"}
    pb = [s for s in summary.schemas.values() if s.encoding == "protobuf"]
    assert [s.name for s in pb] == ["setfleet.Estimate"] and pb[0].data == wire.schema_data()
    state = published["setfleet.State"]
    jsonschema.validate({"step": 0, "uav": 1, "x": 1.0, "y": 2.0, "z": 100.0, "heading": 0.5}, state)
    with pytest.raises(jsonschema.ValidationError):
        jsonschema.validate({"step": 0, "uav": 1, "x": 1.0, "y": 2.0, "z": 100.0}, state)  # no heading
    with pytest.raises(jsonschema.ValidationError):
        jsonschema.validate({"step": -1, "uav": 1, "x": 1.0, "y": 2.0, "z": 100.0, "heading": 0.5}, state)


def test_a_detector_log_publishes_the_schemas_of_its_optional_fields_and_its_payloads_match(tmp_path):
    """Issue 12: with an imperfect detector the log's schemas describe layers,
    tentative, proven_false, misses and false_alarms, and every payload (which carries
    them: the layers in the estimates only) matches them and the schemas of a perfect
    run as well."""
    from setfleet.protocol.messages import DETECTOR_SCHEMAS, schema_of

    sc = with_overrides(load_scenario("paper-static"), **{
        "steps": 12, "sensor.detection_probability": 0.6, "sensor.max_misses": 2, "sensor.false_alarm_rate": 0.5})
    path = run_inprocess(sc, tmp_path).log_path
    fields = set()
    with open(path, "rb") as f:
        reader = make_reader(f)
        schemas = reader.get_summary().schemas.values()
        published = {s.name: json.loads(s.data) for s in schemas if s.encoding == "jsonschema"}
        assert published == {f"setfleet.{t.TYPE}": schema_of(t, True) for t in TYPES if t.WIRE == "json"}
        assert set(DETECTOR_SCHEMAS) == {"Estimate", "Fused", "Truth"}
        for schema, channel, message in reader.iter_messages():
            if schema.encoding == "protobuf":  # the estimates: their optional fields, decoded as any reader would
                m = DecoderFactory().decoder_for("protobuf", schema)(message.data)
                fields |= {f.name for f, _ in m.ListFields()}
                for t in m.layers.targets:
                    assert len(t.sets_wkb) == len(m.layers.undetected_wkb) == 2 and all(shapely.from_wkb(b).is_valid for b in t.sets_wkb)
                continue
            d = json.loads(message.data)
            fields |= set(d)
            if channel.topic.endswith("/fused"):
                assert "layers" not in d and "tentative" in d  # C_q only: the layers travel in estimates
            jsonschema.validate(d, json.loads(schema.data), cls=jsonschema.Draft202012Validator)
            plain = next(t.SCHEMA for t in TYPES if f"setfleet.{t.TYPE}" == schema.name)
            jsonschema.validate(d, plain, cls=jsonschema.Draft202012Validator)
    assert {"layers", "tentative", "refuted", "false_alarms"} <= fields
    bad = {"step": 0, "time_s": 0.0, "targets": [{"id": 0, "x": 1.0, "y": 1.0, "misses": -1}], "uavs": []}
    with pytest.raises(jsonschema.ValidationError):
        jsonschema.validate(bad, published["setfleet.Truth"])
