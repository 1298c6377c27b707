"""``setfleet check`` (tools/runlog/audit.py): a real run audits OK, a wrong log does not."""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import pytest
from shapely.geometry import MultiPolygon, box

from setfleet.agents import estimator as E
from setfleet.protocol import keys
from setfleet.protocol.messages import Estimate, Fused, Truth
from setfleet.protocol.wire import Cut
from setfleet.tools.runlog.audit import audit
from setfleet.tools.runtime.inprocess import run_inprocess
from setfleet.tools.runlog.mcaplog import LogWriter
from setfleet.protocol.scenario import from_dict

SETFLEET = str(Path(sys.executable).with_name("setfleet"))

DOC = {
    "name": "audit-small", "steps": 8, "seed": 2,
    "area": {"bounds": [0.0, 0.0, 200.0, 200.0]},
    "obstacles": [{"footprint": [[80.0, 80.0], [120.0, 80.0], [120.0, 120.0], [80.0, 120.0]], "height": 40.0}],
    "uavs": {"count": 2, "altitude_m": 60.0, "speed_mps": 12.0, "start": [[20.0, 20.0, 0.8], [180.0, 20.0, 2.3]]},
    "targets": {"count": 3, "max_speed_mps": 2.0, "positions": [[30.0, 40.0], [150.0, 60.0], [100.0, 170.0]]},
    "planner": {"kind": "straight"},
}


@pytest.fixture(scope="module")
def small():
    return from_dict(DOC)


def test_real_inprocess_run_audits_ok(small, tmp_path):
    res = run_inprocess(small, tmp_path)
    rep = audit(res.log_path)
    assert rep.ok, rep.text()
    assert rep.violations == [] and rep.breaches == []
    # Every set of every UAV checked against every target at every step.
    assert rep.checks == small.steps * small.uavs.count * 2 * small.targets.count
    assert rep.messages["truth"] == small.steps and rep.messages["fused"] == small.steps * small.uavs.count
    assert all(p is not None and p > 0 for p in rep.phi)


def write_log(path: Path, scenario, fused_sets, truth_xy, phi=None):
    """One step of a log by hand: truth, and a Fused of UAV 0 with the given sets."""
    targets, zbar = fused_sets
    est = E.SetEstimate(targets, zbar)
    with open(path, "wb") as f:
        w = LogWriter(f, "handmade", scenario.to_toml())
        w.set_period(scenario.period_s)
        truth = Truth(0, 0.0, tuple((j, x, y) for j, (x, y) in enumerate(truth_xy)), ((0, 20.0, 20.0, 60.0, 0.8),))
        w.write(keys.WORLD_TRUTH, 0, truth.encode())
        e = Estimate(0, 0, 20.0, 20.0, 0.8, targets, zbar)
        w.write(keys.estimate(0), 0, e.encode())
        value = E.phi(est, scenario.planner.alpha) if phi is None else phi
        fu = Fused(0, 0, 20.0, 20.0, 0.8, targets, zbar, phi=value, fov=box(0, 0, 10, 10))
        w.write(keys.fused(0), 0, fu.encode())
        w.finish()


def one_uav(small):
    d = dict(DOC, steps=1)
    d["uavs"] = dict(DOC["uavs"], count=1, start=[[20.0, 20.0, 0.8]])
    return from_dict(d)


def test_a_correct_handmade_log_is_ok(small, tmp_path):
    sc = one_uav(small)
    path = tmp_path / "ok.mcap"
    write_log(path, sc, ({0: box(25, 35, 35, 45)}, box(0, 0, 200, 200).difference(box(0, 0, 50, 50))),
              sc.targets.positions)
    rep = audit(path)
    assert rep.ok, rep.text()
    assert rep.checks == 2 * 3
    p = subprocess.run([SETFLEET, "check", str(path)], capture_output=True, text=True, timeout=60)
    assert p.returncode == 0 and "result     OK" in p.stdout


def test_a_fused_zbar_that_excludes_a_true_target_is_a_violation(small, tmp_path):
    sc = one_uav(small)
    path = tmp_path / "bad.mcap"
    # Target 1 at (150, 60) is undetected, but Zbar leaves out x > 140.
    zbar = box(0, 0, 140, 200)
    write_log(path, sc, ({0: box(25, 35, 35, 45)}, zbar), sc.targets.positions)
    rep = audit(path)
    assert not rep.ok
    fused = [v for v in rep.violations if v.kind == "fused"]
    assert [(v.step, v.uav, v.target) for v in fused] == [(0, 0, 1)]
    assert fused[0].distance_m == pytest.approx(10.0)
    p = subprocess.run([SETFLEET, "check", str(path)], capture_output=True, text=True, timeout=60)
    assert p.returncode == 1
    assert "VIOLATION step 0 uav 0 fused: target 1" in p.stdout


def test_an_empty_set_for_a_detected_target_is_a_violation(small, tmp_path):
    sc = one_uav(small)
    path = tmp_path / "empty.mcap"
    write_log(path, sc, ({0: MultiPolygon()}, box(0, 0, 200, 200)), sc.targets.positions)
    rep = audit(path)
    assert {(v.kind, v.target) for v in rep.violations} == {("estimate", 0), ("fused", 0)}


def test_a_phi_mismatch_is_a_breach(small, tmp_path):
    sc = one_uav(small)
    path = tmp_path / "phi.mcap"
    sets = ({0: box(25, 35, 35, 45)}, box(0, 0, 200, 200))
    write_log(path, sc, sets, sc.targets.positions, phi=E.phi(E.SetEstimate(*sets), 1.0) * 1.01)
    rep = audit(path)
    assert rep.violations == [] and not rep.ok
    assert len(rep.breaches) == 1 and "phi" in rep.breaches[0]
    p = subprocess.run([SETFLEET, "check", str(path)], capture_output=True, text=True, timeout=60)
    assert p.returncode == 1 and "BREACH" in p.stdout


def test_not_an_mcap_file_is_a_breach(tmp_path):
    path = tmp_path / "junk.mcap"
    path.write_bytes(b"not an mcap file at all")
    rep = audit(path)
    assert not rep.ok and rep.breaches


def _detector_log(path: Path, sc, misses, phantom_in_d: bool, folded: bool = False):
    """One step by hand with an imperfect detector: target 0 is outside every set."""
    from setfleet.protocol.detector import FalseAlarm

    zbar = box(0, 0, 200, 200).difference(box(0, 0, 50, 50))  # target 0 at (30, 40) is not in it
    targets = {1: box(140, 50, 160, 70), 2: box(90, 160, 110, 180)}
    if phantom_in_d:
        targets[9] = box(60, 60, 70, 70)
    tentative = {9: (0, 0)} if phantom_in_d else {}
    with open(path, "wb") as f:
        w = LogWriter(f, "handmade", sc.to_toml(), detector=True)
        w.set_period(sc.period_s)
        truth = Truth(0, 0.0, tuple((j, x, y) for j, (x, y) in enumerate(sc.targets.positions)),
                      ((0, 20.0, 20.0, 60.0, 0.8),), tuple(misses), (FalseAlarm(0, 9, (60.0, 60.0, 70.0, 70.0)),))
        w.write(keys.WORLD_TRUTH, 0, truth.encode())
        est = E.SetEstimate(targets, zbar)
        for cls, extra in ((Estimate, {}), (Fused, {"phi": E.phi(est, 1.0), "fov": box(0, 0, 10, 10)})):
            refuted = () if phantom_in_d or folded else (9,)
            m = cls(0, 0, 20.0, 20.0, 0.8, targets, zbar, (), None, tentative, refuted, **extra)
            w.write(keys.estimate(0) if cls is Estimate else keys.fused(0), 0, m.encode())
        w.finish()


def test_the_audit_checks_only_targets_within_q_misses_and_counts_phantoms(small, tmp_path):
    d = dict(DOC, steps=1)
    d["uavs"] = dict(DOC["uavs"], count=1, start=[[20.0, 20.0, 0.8]])
    d["sensor"] = {"detection_probability": 0.5, "max_misses": 1, "false_alarm_rate": 0.1}
    sc = from_dict(d)
    _detector_log(tmp_path / "beyond.mcap", sc, [2, 0, 0], phantom_in_d=False)  # target 0 missed twice > q
    rep = audit(tmp_path / "beyond.mcap")
    assert rep.ok, rep.text()
    det = rep.detector_summary()
    assert det["checks_beyond_max_misses"] == 2 and det["false_alarms_made"] == 1 and det["false_alarms_proven"] == 1
    assert det["targets_confirmed"] == 2 and det["tentative"] == 0
    _detector_log(tmp_path / "within.mcap", sc, [1, 0, 0], phantom_in_d=True)  # within q: a violation
    rep = audit(tmp_path / "within.mcap")
    assert [v.target for v in rep.violations] == [0, 0]
    det = rep.detector_summary()
    assert det["tentative"] == 1 and det["false_alarms_proven"] == 0 and det["phantoms_confirmed"] == 0
    assert det["phantoms_folded"] == 0
    assert 9 not in rep.first_detected  # a phantom is no target
    _detector_log(tmp_path / "folded.mcap", sc, [2, 0, 0], phantom_in_d=False, folded=True)  # neither in D nor refuted
    det = audit(tmp_path / "folded.mcap").detector_summary()
    assert det["phantoms_folded"] == 1 and det["false_alarms_proven"] == 0 and det["phantoms_over_30_steps_unproven"] == 0


def test_the_audit_checks_each_layer_a_target_must_be_in(small, tmp_path):
    """q = 2: C_l holds every target missed at most l times. Target 0 is in the
    published Zbar (C_2) and in C_1 but not in C_0: a violation of C_0 if the world
    never missed it, none once it has been missed once (or twice)."""
    from setfleet.protocol.detector import Layers

    d = dict(DOC, steps=1)
    d["uavs"] = dict(DOC["uavs"], count=1, start=[[20.0, 20.0, 0.8]])
    d["sensor"] = {"detection_probability": 0.5, "max_misses": 2}
    sc = from_dict(d)
    everywhere = box(0, 0, 200, 200)
    c0 = everywhere.difference(box(0, 0, 50, 50))  # target 0 at (30, 40) is not in it
    targets = {1: box(140, 50, 160, 70), 2: box(90, 160, 110, 180)}
    layers = Layers((c0, everywhere), {j: (z, z) for j, z in targets.items()})

    def log(misses):
        path = tmp_path / f"layers-{misses[0]}.mcap"
        est = E.SetEstimate(targets, everywhere)
        with open(path, "wb") as f:
            w = LogWriter(f, "handmade", sc.to_toml(), detector=True)
            w.set_period(sc.period_s)
            truth = Truth(0, 0.0, tuple((j, x, y) for j, (x, y) in enumerate(sc.targets.positions)),
                          ((0, 20.0, 20.0, 60.0, 0.8),), tuple(misses), ())
            w.write(keys.WORLD_TRUTH, 0, truth.encode())
            for cls, extra in ((Estimate, {}), (Fused, {"phi": E.phi(est, 1.0), "fov": box(0, 0, 10, 10)})):
                m = cls(0, 0, 20.0, 20.0, 0.8, targets, everywhere, (), layers, None, None, **extra)
                w.write(keys.estimate(0) if cls is Estimate else keys.fused(0), 0, m.encode())
            w.finish()
        return audit(path)

    rep = log([0, 0, 0])
    assert [(v.target, v.kind) for v in rep.violations] == [(0, "estimate C_0"), (0, "fused C_0")]
    assert rep.violations[0].distance_m == pytest.approx(10.0)  # to the edge of the cut at y = 50
    # 3 targets in 2 messages, each in C_0, C_1 and the published set.
    assert rep.checks == 2 * 3 * 3
    for n in (1, 2):
        rep = log([n, 0, 0])
        assert rep.ok and not rep.violations, rep.text()
        assert rep.checks == 2 * 3 * 3 - 2 * n  # target 0 is no longer claimed by the layers below n


def test_a_log_whose_estimates_are_json_audits_and_replays_the_same(small, tmp_path):
    """Issue 13: estimates are protobuf in a log now; a log written before, with JSON
    estimates (jsonschema channels), is audited and replayed by the channel's encoding,
    with the same result. The JSON log is made from a real one, estimate by estimate."""
    import json

    import orjson
    from mcap.reader import make_reader
    from mcap.writer import Writer

    from setfleet.protocol.messages import decode_for_key
    from setfleet.tools.runlog.mcaplog import iter_messages, rest_of
    from setfleet.tools.runlog.reader import read_log

    res = run_inprocess(small, tmp_path / "run")
    old = tmp_path / "json-estimates.mcap"
    with open(res.log_path, "rb") as f, open(old, "wb") as g:
        reader = make_reader(f)
        w = Writer(g)
        w.start(profile="", library="setfleet test")
        for m in reader.iter_metadata():
            w.add_metadata(m.name, dict(m.metadata))
        schemas, channels = {}, {}
        for schema, channel, message in reader.iter_messages(log_time_order=False):
            est = channel.message_encoding == "protobuf"
            if channel.id not in channels:
                data = json.dumps(Estimate.SCHEMA).encode() if est else schema.data
                sid = schemas.setdefault(schema.name, w.register_schema(schema.name, "jsonschema", data))
                channels[channel.id] = w.register_channel(channel.topic, "json", sid)
            data = orjson.dumps(decode_for_key(rest_of(channel.topic), message.data).to_json()) if est else message.data
            w.add_message(channels[channel.id], message.log_time, data, message.publish_time, message.sequence)
        w.finish()
    assert {m.encoding for m in iter_messages(res.log_path) if m.kind == "estimate"} == {"protobuf"}
    assert {m.encoding for m in iter_messages(old) if m.kind == "estimate"} == {"json"}
    a, b = audit(res.log_path), audit(old)
    assert a.ok and b.ok, b.text()
    assert (a.checks, a.phi, a.messages, a.first_detected) == (b.checks, b.phi, b.messages, b.first_detected)
    ra, rb = list(read_log(res.log_path).messages()), list(read_log(old).messages())
    assert [(k, type(m), m.step) for k, m in ra] == [(k, type(m), m.step) for k, m in rb]
    assert all(x.to_json() == y.to_json() for (_, x), (_, y) in zip(ra, rb))


def test_a_cut_claims_no_target_inside_it(small, tmp_path):
    # Shared bases (issue 13): an estimate's Zbar sent as the cut of its sender's base
    # claims that no target is inside the cut; the audit checks that, without the base.
    sc = one_uav(small)
    for name, cut, bad in (("ok", box(150, 150, 200, 200), False), ("bad", box(140, 50, 160, 70), True)):
        path = tmp_path / f"{name}.mcap"
        zbar = box(0, 0, 200, 200).difference(box(0, 0, 50, 50))
        targets = {0: box(25, 35, 35, 45)}
        with open(path, "wb") as f:
            w = LogWriter(f, "handmade", sc.to_toml())
            w.set_period(sc.period_s)
            truth = Truth(0, 0.0, tuple((j, x, y) for j, (x, y) in enumerate(sc.targets.positions)), ((0, 20.0, 20.0, 60.0, 0.8),))
            w.write(keys.WORLD_TRUTH, 0, truth.encode())
            w.write(keys.estimate(0), 0, Estimate(0, 0, 20.0, 20.0, 0.8, targets, Cut(cut), base=bytes(16)).encode())
            fu = Fused(0, 0, 20.0, 20.0, 0.8, targets, zbar, phi=E.phi(E.SetEstimate(targets, zbar), sc.planner.alpha),
                       fov=box(0, 0, 10, 10))
            w.write(keys.fused(0), 0, fu.encode())
            w.finish()
        rep = audit(path)
        assert rep.ok is not bad, rep.text()
        assert [(v.kind, v.target) for v in rep.violations] == ([("estimate cut", 1)] if bad else [])
        if bad:  # target 1 at (150, 60): 10 m inside the cut's edge
            assert rep.violations[0].distance_m == pytest.approx(10.0)


def test_a_fused_set_holding_a_building_is_counted_though_outer(tmp_path, monkeypatch):
    """A published set lies in the free space; one that holds a building whole is still
    outer (no target is in a building), so no violation, but Phi counts the building's
    area: the audit counts such sets (a fault of 17 Dec, found on 24 Dec, did that)."""
    from setfleet.agents import node
    from setfleet.protocol.scenario import load_scenario, with_overrides

    sc = with_overrides(load_scenario("paper-moving"), steps=4)
    clean = audit(run_inprocess(sc, tmp_path / "clean").log_path)
    assert clean.ok and clean.containment()["fused_sets_holding_a_building"] == 0
    monkeypatch.setattr(node.H, "restore", lambda est, holes, layers=True: est)  # the sets as fused: filled
    rep = audit(run_inprocess(sc, tmp_path / "filled").log_path)
    assert rep.ok and not rep.violations  # outer all the same
    assert rep.containment()["fused_sets_holding_a_building"] >= 3 * 3  # every UAV's Zbar, steps 1-3
    assert (0, 1, "undetected") in rep.in_buildings and "hold a building whole" in rep.text()

