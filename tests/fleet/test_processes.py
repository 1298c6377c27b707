"""The fleet as real processes over real Zenoh sessions on loopback."""

from __future__ import annotations

import contextlib
import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest
import zenoh
from mcap.reader import make_reader

from setfleet.tools.runlog.audit import audit
from setfleet.tools.runlog.logdiff import contents, differences
from setfleet.tools.runlog.mcaplog import iter_messages
from setfleet.tools.viewer.rrd import read_rrd
from setfleet.tools.runlog.salvage import salvage
from helpers import SETFLEET, free_port, run, scenario_file, steps_in, summary, wait_gone, watch_fleet

pytestmark = pytest.mark.slow  # real fleets of processes (or benches of them)


def test_processes_and_inprocess_give_the_same_messages(tmp_path):
    sc = scenario_file(tmp_path, "paper-moving", steps=40)
    a, b = tmp_path / "proc", tmp_path / "inproc"
    r1 = run(["run", str(sc), "--out", str(a), "--quiet"])
    assert r1.returncode == 0, r1.stderr
    r2 = run(["run", str(sc), "--out", str(b), "--quiet", "--executor", "inprocess"])
    assert r2.returncode == 0, r2.stderr
    assert differences(a / "log.mcap", b / "log.mcap") == []
    c = contents(a / "log.mcap")
    assert len([k for k in c if k[0].endswith("/fused")]) == 3 * 40
    s = summary(a)
    assert s["containment"]["violations"] == 0 and s["containment"]["checks"] > 0
    assert s["messages_published"] == s["messages_recorded"] == 40 * (3 * 4 + 1)
    assert s["executor"] == "processes"
    assert all(rc == 0 for rc in s["exit_codes"].values())
    for name in ("world", "recorder", "uav-0", "uav-1", "uav-2"):
        assert (a / "logs" / f"{name}.log").is_file()
    # recording.rrd is drawn from log.mcap once the run is over, by either executor
    for d in (a, b):
        rec = read_rrd(d / "recording.rrd")
        assert rec.steps == set(range(40))
        assert {f"/uav/{i}/zbar" for i in range(3)} | {"/fleet/zbar"} <= set(rec.at)


def test_a_set_geos_gets_wrong_is_redone_and_every_uav_takes_it(tmp_path):
    """The random town where GEOS made a Zbar with nested holes (tests/data): as
    processes, no message is refused, the run completes and equals the in-process one,
    and both summaries count the same repairs.

    Since the camera clears ground up to the walls (world.sensor.cleared) the run no
    longer subtracts that exact FoV, and GEOS no longer fails on it; the stored pair
    still does, and the repair of that very difference is tested on it in
    tests/agents/test_geometry.py."""
    data = Path(__file__).parents[1] / "data"
    sums = []
    a, b = tmp_path / "proc", tmp_path / "inproc"
    for out, extra in ((a, []), (b, ["--executor", "inprocess"])):
        r = run(["run", str(data / "nested_holes.toml"), "--out", str(out), "--quiet", "--no-rrd", *extra])
        assert r.returncode == 0, r.stderr
        s = summary(out)
        assert s["rejected"] == {} and s["containment"]["violations"] == 0
        sums.append(s["geometry_repairs"])
        rep = audit(out / "log.mcap")
        assert rep.ok and rep.complete and rep.rejected == {}
    assert sums[0] == sums[1]
    assert differences(a / "log.mcap", b / "log.mcap") == []


def test_no_rrd_writes_none_and_removes_a_stale_one(tmp_path):
    out = tmp_path / "run"
    out.mkdir()
    (out / "recording.rrd").write_bytes(b"of an earlier run")
    r = run(["run", str(scenario_file(tmp_path, steps=5)), "--out", str(out), "--no-rrd"])
    assert r.returncode == 0, r.stderr
    assert not (out / "recording.rrd").exists() and (out / "log.mcap").is_file()
    assert "recording.rrd" not in r.stdout


def test_paper_static_runs_as_processes(tmp_path):
    out = tmp_path / "run"
    r = run(["run", "paper-static", "--planner", "lawnmower", "--out", str(out)])
    assert r.returncode == 0, r.stderr
    s = summary(out)
    assert s["steps"] == 100 and s["uavs"] == 3 and s["targets"] == 6
    assert s["all_detected_step"] is not None
    assert s["containment"]["violations"] == 0
    assert "containment" in r.stdout and "realtime factor" in r.stdout
    assert audit(out / "log.mcap").ok


def test_a_uav_killed_mid_run_leaves_the_others_going(tmp_path):
    sc = scenario_file(tmp_path, steps=40, **{"faults.kills": [{"uav": 1, "at_step": 12}]})
    out = tmp_path / "run"
    r = run(["run", str(sc), "--out", str(out), "--quiet"])
    assert r.returncode == 0, r.stderr
    s = summary(out)
    assert s["exit_codes"]["uav/1"] == -signal.SIGKILL
    assert s["exit_codes"]["uav/0"] == 0 and s["exit_codes"]["uav/2"] == 0
    fused = contents(out / "log.mcap")
    assert ("uav/0/fused", 39) in fused and ("uav/2/fused", 39) in fused
    assert max(k for (key, k) in fused if key == "uav/1/fused") == 11
    assert s["containment"]["violations"] == 0
    # The survivors noticed: from step 12 on, UAV 1's link is 'lost' in their fused sets.
    late = fused[("uav/0/fused", 20)][0]
    assert {"from": 1, "status": "lost", "age": 0} in late["links"]


def test_a_uav_killed_at_step_0_never_holds_up_the_start(tmp_path):
    sc = scenario_file(tmp_path, steps=15, **{"faults.kills": [{"uav": 0, "at_step": 0}]})
    out = tmp_path / "run"
    r = run(["run", str(sc), "--out", str(out), "--quiet"])
    assert r.returncode == 0, r.stderr
    c = contents(out / "log.mcap")
    assert [key for key, _ in c if key.startswith("uav/0/")] == []
    assert ("uav/1/fused", 14) in c and ("uav/2/fused", 14) in c
    r = run(["run", str(sc), "--out", str(tmp_path / "inproc"), "--quiet", "--executor", "inprocess"])
    assert differences(out / "log.mcap", tmp_path / "inproc" / "log.mcap") == []


LONG_STEPS = 3000


@contextlib.contextmanager
def long_run(out, tmp_path, ignore_sigint: bool = False):
    """A run long enough to be interrupted, once its world has served a few steps.

    Yields (process, complete steps in the log then); the run is stopped on the way out
    whatever the test did, so no fleet outlives its test.
    """
    port, run_id = free_port(), f"long-{os.getpid()}-{time.monotonic_ns()}"
    # Long: at 30 x realtime 400 steps were over in 13 s, and under load the test's
    # signal could come after the last step (the run then drew its recording).
    p = subprocess.Popen(SETFLEET + ["run", "paper-moving", "--planner", "lawnmower", "--steps", str(LONG_STEPS), "--out", str(out), "--quiet",
                                     "--listen", f"tcp/127.0.0.1:{port}", "--run-id", run_id],
                         stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
                         preexec_fn=(lambda: signal.signal(signal.SIGINT, signal.SIG_IGN)) if ignore_sigint else None)
    try:
        with watch_fleet(port, run_id) as fleet:
            fleet.wait_step(8, p)
        steps = salvage(out / "log.mcap", tmp_path / "peek.mcap").steps_written
        assert steps >= 1, "the run never got going"
        yield p, steps
    finally:
        if p.poll() is None:
            p.send_signal(signal.SIGINT)
            try:
                p.communicate(timeout=30)
            except subprocess.TimeoutExpired:
                p.kill()


def test_sigint_to_the_supervisor_leaves_a_finished_log(tmp_path):
    out = tmp_path / "run"
    with long_run(out, tmp_path) as (p, _):
        p.send_signal(signal.SIGINT)
        p.communicate(timeout=30)  # stopped within that, or the test fails
        assert p.returncode == 130
    with open(out / "log.mcap", "rb") as f:
        reader = make_reader(f)
        assert reader.get_summary() is not None  # finished: it has its summary section
    rep = audit(out / "log.mcap")
    assert rep.checks > 0 and not rep.violations
    assert 0 < len(steps_in(out / "log.mcap")) < LONG_STEPS
    pids = json.loads((out / "pids.json").read_text())
    for pid in pids.values():
        with pytest.raises(ProcessLookupError):
            os.kill(pid, 0)


def signalled_run(out: Path, sig: int, steps: int) -> tuple[int, str]:
    """paper-moving (lawnmower) over Zenoh, with UAV 1's process sent ``sig`` from outside
    once the world has served step 5: the run's exit code and stderr."""
    port, run_id = free_port(), f"signalled-{os.getpid()}-{sig}"
    p = subprocess.Popen(SETFLEET + ["run", "paper-moving", "--planner", "lawnmower", "--steps", str(steps), "--out", str(out),
                                     "--quiet", "--no-rrd", "--listen", f"tcp/127.0.0.1:{port}", "--run-id", run_id],
                         stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    pid = None
    try:
        with watch_fleet(port, run_id) as fleet:
            fleet.wait_step(5, p)
        pid = json.loads((out / "pids.json").read_text())["uav/1"]
        os.kill(pid, sig)
        _, err = p.communicate(timeout=180)
    finally:
        if p.poll() is None:
            p.kill()
            p.communicate()
        if pid is not None and wait_gone([pid], timeout=5):
            os.kill(pid, signal.SIGKILL)  # ours to clean up if the test fails
    return p.returncode, err


def test_a_uav_killed_from_outside_is_reported_and_the_run_exits_1(tmp_path):
    # The fleet survives it as a fault of the scenario, but no fault of the scenario did
    # it: the run used to end with status 0 and nothing said.
    out = tmp_path / "run"
    rc, err = signalled_run(out, signal.SIGKILL, 80)
    assert rc == 1, err
    assert "uav/1 was killed by signal 9 before the end, not by the scenario's faults" in err
    s = json.loads((out / "summary.json").read_text())
    assert s["died"] == {"uav/1": -signal.SIGKILL} and s["stopped_on_error"] == []
    assert s["containment"]["violations"] == 0 and all(phi is not None for phi in s["phi"])
    fused = contents(out / "log.mcap")
    assert ("uav/0/fused", 79) in fused and ("uav/2/fused", 79) in fused


def test_a_uav_stopped_from_outside_is_ended_once_the_world_is_done(tmp_path):
    # SIGSTOP, never resumed: the fleet went on without it, but its process never exits,
    # and the run used to end after the fleet with "no progress" (an error, rc 1).
    out = tmp_path / "run"
    rc, err = signalled_run(out, signal.SIGSTOP, 60)
    assert rc == 1, err
    assert "uav/1 was stopped from outside (SIGSTOP) and never resumed" in err and "no progress" not in err
    s = json.loads((out / "summary.json").read_text())
    assert "error" not in s and s["stopped_outside"] == ["uav/1"] and s["died"] == {}
    assert s["containment"]["violations"] == 0 and all(phi is not None for phi in s["phi"])
    fused = contents(out / "log.mcap")
    assert ("uav/0/fused", 59) in fused and ("uav/2/fused", 59) in fused


def test_a_run_started_with_sigint_ignored_still_stops_on_it(tmp_path):
    # A parent that ignores SIGINT (a background job, a test runner's worker) hands that
    # on, and Python then installs no handler of its own: the supervisor sets one.
    with long_run(tmp_path / "run", tmp_path, ignore_sigint=True) as (p, _):
        p.send_signal(signal.SIGINT)
        p.communicate(timeout=30)
        assert p.returncode == 130


def test_salvage_recovers_every_step_before_a_recorder_kill(tmp_path):
    out = tmp_path / "run"
    with long_run(out, tmp_path) as (p, before):
        pids = json.loads((out / "pids.json").read_text())
        os.kill(pids["recorder"], signal.SIGKILL)
        _, err = p.communicate(timeout=30)
        assert p.returncode == 1 and "recorder exited" in err
    s = json.loads((out / "summary.json").read_text())  # a failed run still says what it left
    assert "recorder exited" in s["error"] and s["exit_codes"]["recorder"] == -signal.SIGKILL
    rep = salvage(out / "log.mcap", tmp_path / "salvaged.mcap")
    assert rep.damage is not None
    steps = steps_in(tmp_path / "salvaged.mcap")
    assert steps == set(range(len(steps))) and len(steps) >= before
    a = audit(tmp_path / "salvaged.mcap")
    assert a.ok, a.text()
    c = contents(tmp_path / "salvaged.mcap")
    for k in steps:  # every channel of every whole step, the protobuf estimates too
        assert all((f"uav/{i}/{kind}", k) in c for i in range(3) for kind in ("fused", "estimate", "detections", "state"))


def test_a_fleet_through_a_router(tmp_path):
    port = free_port()
    conf = zenoh.Config()
    conf.insert_json5("mode", '"router"')
    conf.insert_json5("scouting/multicast/enabled", "false")
    conf.insert_json5("listen/endpoints", json.dumps([f"tcp/127.0.0.1:{port}"]))
    out = tmp_path / "run"
    with zenoh.open(conf):
        r = run(["run", "paper-static", "--planner", "lawnmower", "--steps", "15", "--out", str(out), "--quiet",
                 "--mode", "client", "--connect", f"tcp/127.0.0.1:{port}"])
    assert r.returncode == 0, r.stderr
    s = summary(out)
    assert s["messages_recorded"] == 15 * 13 and s["containment"]["violations"] == 0


def test_a_router_down_means_a_clear_failure_not_a_hang(tmp_path):
    out = tmp_path / "run"
    port = free_port()  # nothing listens there
    r = run(["run", "paper-static", "--steps", "5", "--out", str(out), "--quiet", "--mode", "client",
             "--connect", f"tcp/127.0.0.1:{port}"], timeout=90)
    assert r.returncode == 1
    assert "could not join" in r.stderr or "exited" in r.stderr


def test_two_runs_at_once_do_not_mix(tmp_path):
    sc = scenario_file(tmp_path, steps=25)
    outs = [tmp_path / "a", tmp_path / "b"]
    ps = [subprocess.Popen(SETFLEET + ["run", str(sc), "--out", str(o), "--quiet", "--run-id", f"twin-{n}"],
                           stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True) for n, o in enumerate(outs)]
    for p in ps:
        p.communicate(timeout=120)
        assert p.returncode == 0
    for n, o in enumerate(outs):
        topics = {m.topic for m in iter_messages(o / "log.mcap")}
        assert topics and all(t.startswith(f"setfleet/twin-{n}/") for t in topics)
        assert summary(o)["messages_recorded"] == 25 * 13
    assert differences(outs[0] / "log.mcap", outs[1] / "log.mcap") == []


def test_a_killed_supervisor_leaves_no_process_behind(tmp_path):
    sc = scenario_file(tmp_path, "paper-moving", steps=60)
    out = tmp_path / "run"
    port, run_id = free_port(), f"orphans-{os.getpid()}"
    p = subprocess.Popen(SETFLEET + ["run", str(sc), "--out", str(out), "--quiet", "--listen", f"tcp/127.0.0.1:{port}",
                                     "--run-id", run_id],
                         stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    with watch_fleet(port, run_id) as fleet:
        fleet.wait_step(4, p, timeout=60)
    p.kill()
    p.communicate(timeout=10)
    pids = json.loads((out / "pids.json").read_text())
    left = wait_gone(pids.values(), timeout=60)
    for pid in left:  # ours to clean up if the test fails
        os.kill(pid, signal.SIGKILL)
    assert not left, "children outlived their supervisor"
    with open(out / "log.mcap", "rb") as f:
        assert make_reader(f).get_summary() is not None  # the recorder finished its file


def test_uavs_hosted_together_give_the_same_messages(tmp_path):
    """--uavs-per-process: UAVs 0-2 in one process, UAV 3 alone, on a ring (0 and 3 hear
    each other across processes, 0-1-2 within one): the log equals the in-process run's,
    message for message, and every UAV writes its own stats."""
    sc = scenario_file(tmp_path, "paper-moving-4", steps=30, **{"comms.graph": "ring"})
    a, b = tmp_path / "hosted", tmp_path / "inproc"
    r1 = run(["run", str(sc), "--out", str(a), "--quiet", "--no-rrd", "--uavs-per-process", "3"])
    assert r1.returncode == 0, r1.stderr
    r2 = run(["run", str(sc), "--out", str(b), "--quiet", "--no-rrd", "--executor", "inprocess"])
    assert r2.returncode == 0, r2.stderr
    assert differences(a / "log.mcap", b / "log.mcap") == []
    s = summary(a)
    assert set(s["exit_codes"]) == {"world", "recorder", "uavs/0-2", "uav/3"}
    assert all(rc == 0 for rc in s["exit_codes"].values())
    assert s["messages_published"] == s["messages_recorded"] == 30 * (4 * 4 + 1)
    assert s["containment"]["violations"] == 0
    for i in range(4):
        st = json.loads((a / "stats" / f"uav-{i}.json").read_text())
        assert st["name"] == f"uav/{i}" and st["done"] and st["published"] == 30 * 3  # state, estimate, fused
        assert st["process_actors"] == (3 if i < 3 else 1)


def test_uavs_per_process_refuses_what_it_cannot_do(tmp_path):
    killing = scenario_file(tmp_path, steps=10, **{"faults.kills": [{"uav": 1, "at_step": 5}]})
    r = run(["run", str(killing), "--out", str(tmp_path / "k"), "--quiet", "--uavs-per-process", "2"])
    assert r.returncode == 2 and "one UAV per process" in r.stderr
    assert not (tmp_path / "k" / "log.mcap").exists()
    plain = scenario_file(tmp_path, steps=10)
    r = run(["run", str(plain), "--out", str(tmp_path / "z"), "--quiet", "--uavs-per-process", "0"])
    assert r.returncode == 2 and "at least 1" in r.stderr
    r = run(["run", str(plain), "--out", str(tmp_path / "z"), "--quiet", "--uavs-per-process", "many"])
    assert r.returncode == 2 and "'auto' or a number" in r.stderr
    r = run(["run", str(plain), "--out", str(tmp_path / "i"), "--quiet", "--executor", "inprocess", "--uavs-per-process", "2"])
    assert r.returncode == 2 and "processes" in r.stderr
    # The UAV process itself: an id twice, or one the scenario has not.
    for ids in (["0", "0"], ["0", "7"]):
        argv = [sys.executable, "-m", "setfleet.agents", "--scenario", str(plain), "--run-id", "x"]
        r = subprocess.run([*argv, *(a for i in ids for a in ("--uav", i))], capture_output=True, text=True, timeout=60)
        assert r.returncode == 2 and ("twice" in r.stderr or "no UAV 7" in r.stderr), r.stderr
