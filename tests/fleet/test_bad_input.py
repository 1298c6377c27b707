"""Bad payloads and impersonation during a real run: every process survives, nothing changes."""

from __future__ import annotations

import json
import os
import secrets
import subprocess
import threading
import time

import pytest
import shapely
import zenoh
from shapely.geometry import MultiPolygon, box

from setfleet.protocol.messages import Estimate
from setfleet.protocol.wire import PB

from setfleet.protocol.zenoh_bus import RUN_KEY_ENV, sign
from setfleet.tools.runlog.audit import audit
from setfleet.tools.runlog.logdiff import differences
from setfleet.tools.runlog.mcaplog import iter_messages
from helpers import SETFLEET, free_port, scenario_file, zenoh_peer

pytestmark = pytest.mark.slow  # real fleets of processes (or benches of them)

BOWTIE = {"type": "Polygon", "coordinates": [[[0, 0], [10, 10], [10, 0], [0, 10], [0, 0]]]}


def bad_payloads() -> list[tuple[str, bytes]]:
    est = {"step": 3, "uav": 1, "x": 1.0, "y": 1.0, "heading": 0.0, "detected": [], "targets": [],
           "undetected": {"type": "MultiPolygon", "coordinates": []}}
    out = []
    for key in ("uav/0/state", "uav/1/detections", "uav/1/estimate", "uav/2/fused", "world/truth", "uav/x/state", "nonsense"):
        out += [(key, b"not json"), (key, b"\xff\xfe\x00"), (key, b"[1, 2]"), (key, b'{"step": NaN}'), (key, b"{}")]
    out += [
        ("uav/0/state", json.dumps({"step": 2, "uav": 1, "x": 0, "y": 0, "z": 100, "heading": 0}).encode()),  # claims UAV 1
        ("uav/0/state", b'{"step": 2, "uav": 0, "x": NaN, "y": 0, "z": 100, "heading": 0}'),
        ("uav/0/state", json.dumps({"step": -1, "uav": 0, "x": 0, "y": 0, "z": 100, "heading": 0}).encode()),
        ("uav/1/estimate", json.dumps({**est, "undetected": BOWTIE}).encode()),  # invalid polygon
        ("uav/1/estimate", json.dumps({**est, "detected": [2**40]}).encode()),  # unknown target id
        ("uav/1/estimate", json.dumps({**est, "step": 10**6}).encode()),  # from the future
        ("uav/1/estimate", json.dumps({**est, "uav": 2}).encode()),  # key and payload disagree
        ("uav/1/detections", json.dumps({"step": 3, "uav": 1, "detections": [{"target": 0, "box": [5, 5, 0, 0]}]}).encode()),
        ("uav/1/estimate", b"[" * 100_000),  # deep nesting
        ("uav/2/estimate", b"x" * (17 * 1024 * 1024)),  # oversized
    ]
    return out + bad_binary_estimates()


def bad_binary_estimates() -> list[tuple[str, bytes]]:
    """Estimates in the binary form of issue 13 (protobuf, WKB sets), each broken one way."""
    good = Estimate(3, 1, 1.0, 1.0, 0.0, {0: box(0, 0, 5, 5)}, MultiPolygon([box(10, 10, 20, 20)])).encode()

    def mutated(f) -> bytes:
        p = PB["Estimate"].FromString(good)
        f(p)
        return p.SerializePartialToString()

    bowtie = shapely.to_wkb(shapely.Polygon([(0, 0), (10, 10), (10, 0), (0, 10), (0, 0)]))
    return [("uav/1/estimate", b) for b in (
        good[:-7], good[:11], b"\x08" * 40,  # cut short, not protobuf
        mutated(lambda p: setattr(p, "undetected_wkb", bowtie)),  # an invalid polygon
        mutated(lambda p: setattr(p.targets[0], "set_wkb", p.targets[0].set_wkb + b"\0")),  # trailing bytes
        mutated(lambda p: setattr(p, "x", float("nan"))),
        mutated(lambda p: p.ClearField("step")),  # a required field missing
        mutated(lambda p: setattr(p, "uav", 2)),  # key and payload disagree
        mutated(lambda p: p.targets.add(id=0, set_wkb=p.targets[0].set_wkb)),  # an id twice
    )]


def _fleet_with_intruder(tmp_path, intruder, key_env: str | None):
    """Run a 40-step fleet on a known hub while ``intruder(session, run_id)`` publishes."""
    sc = scenario_file(tmp_path, "paper-moving", steps=40)
    port = free_port()
    run_id = f"fuzz-{secrets.token_hex(3)}"
    env = dict(os.environ)
    if key_env:
        env[RUN_KEY_ENV] = key_env
    out = tmp_path / "run"
    p = subprocess.Popen(SETFLEET + ["run", str(sc), "--out", str(out), "--quiet", "--run-id", run_id,
                                     "--listen", f"tcp/127.0.0.1:{port}"],
                         stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, env=env)
    sent = 0
    with zenoh.open(zenoh_peer(port)) as session:
        started = threading.Event()
        sub = session.declare_subscriber(f"setfleet/{run_id}/uav/*/fused", lambda s: started.set())
        deadline = time.monotonic() + 120
        while not started.wait(0.1):
            assert time.monotonic() < deadline, "no step within 120 s"
            assert p.poll() is None, "the run ended before the intruder saw a step: " + p.stderr.read()
        while True:  # a burst every 50 ms until the run ends
            sent += intruder(session, run_id)
            try:
                p.wait(timeout=0.05)
                break
            except subprocess.TimeoutExpired:
                pass
        sub.undeclare()
    _, err = p.communicate(timeout=60)
    assert p.returncode == 0, err
    clean = tmp_path / "clean"
    r = subprocess.run(SETFLEET + ["run", str(sc), "--out", str(clean), "--quiet", "--executor", "inprocess"],
                       capture_output=True, text=True)
    assert r.returncode == 0, r.stderr
    return out, clean, sent


def test_malformed_payloads_are_counted_and_change_nothing(tmp_path):
    secret = secrets.token_hex(32)
    bad = bad_payloads()

    def intruder(session, run_id):
        for key, payload in bad:
            full = f"setfleet/{run_id}/{key}"
            session.put(full, payload, attachment=sign(bytes.fromhex(secret), full, payload))
        return len(bad)

    out, clean, sent = _fleet_with_intruder(tmp_path, intruder, secret)
    assert sent >= len(bad)
    s = json.loads((out / "summary.json").read_text())
    assert all(rc == 0 for rc in s["exit_codes"].values())
    assert sum(s["rejected"].values()) >= len(bad)
    assert s["containment"]["violations"] == 0
    assert differences(out / "log.mcap", clean / "log.mcap") == []  # no set touched, the log clean
    rep = audit(out / "log.mcap")  # the recorder's refusals, as the log keeps them
    assert sum(rep.rejected.values()) > 0 and "rejected   by the recorder" in rep.text()
    assert audit(clean / "log.mcap").rejected == {}


def test_an_outsider_copying_a_uav_is_refused(tmp_path):
    # Well-formed estimates, on UAV 1's key with UAV 1's id, that would shrink every
    # set to nothing: without the run's key they must not be accepted.
    forged = {"uav": 1, "x": 250.0, "y": 20.0, "heading": 1.571, "detected": [], "targets": [],
              "undetected": {"type": "Polygon", "coordinates": [[[0, 0], [1, 0], [1, 1], [0, 1], [0, 0]]]}, "plan": []}

    def intruder(session, run_id):
        for step in range(40):
            session.put(f"setfleet/{run_id}/uav/1/estimate", json.dumps({**forged, "step": step}).encode())
        return 40

    out, clean, sent = _fleet_with_intruder(tmp_path, intruder, None)
    s = json.loads((out / "summary.json").read_text())
    assert s["unauthenticated"] >= sent > 0 or s["unauthenticated"] > 0
    assert differences(out / "log.mcap", clean / "log.mcap") == []
    # Zbar in full, or as the cut of a shared base (issue 13): never the forged set.
    assert all(m.json().get("undetected", m.json().get("undetected_cut"))["coordinates"] != forged["undetected"]["coordinates"]
               for m in iter_messages(out / "log.mcap") if m.kind == "estimate")
