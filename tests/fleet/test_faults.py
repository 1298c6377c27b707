"""The fault suite: a real fleet per row of the matrix; the guarantee holds in every one."""

from __future__ import annotations

import subprocess
import sys

import pytest

from setfleet.tools.bench.faults import ROWS, run_row
from setfleet.tools.runlog.logdiff import contents, differences
from setfleet.tools.runlog.mcaplog import iter_messages

from helpers import scenario_file, summary

pytestmark = pytest.mark.slow  # real fleets of processes (or benches of them)

STEPS = 40
# Rows whose every decision is a function of (seed, sender, receiver, step): the
# in-process executor must give exactly the same messages.
LOCKSTEP = ("none", "drop", "delay", "partition", "kill", "freeze")


@pytest.mark.parametrize("row", ROWS, ids=[r.name for r in ROWS])
def test_fault_row(row, tmp_path):
    res = run_row(row, tmp_path / "run", "paper-moving", STEPS, "lawnmower", timeout=300)
    assert res.returncode == 0, res.stderr
    assert res.checks > 0 and res.violations == 0
    assert res.unlogged == {}, "published messages missing from the log"
    c = contents(res.out / "log.mcap")
    killed = {k["uav"] for k in row.faults.get("kills", [])}
    frozen = {f["uav"]: (f["at_step"], f["at_step"] + f["steps"]) for f in row.faults.get("freezes", [])}
    for i in set(range(3)) - killed - set(frozen):
        assert (f"uav/{i}/fused", STEPS - 1) in c, f"UAV {i} stopped stepping"
    for i, (at, back) in frozen.items():
        # Away from its state of step `at` on, back at step `back` whatever the load.
        fused = sorted(k for key, k in c if key == f"uav/{i}/fused")
        assert fused == [*range(at), *range(back, STEPS)], f"UAV {i} fused steps {fused}"
    statuses = res.links
    if "drop" in row.name:
        assert statuses["dropped"] > 0
    if "delay" in row.name or "200 ms" in row.name:
        assert statuses["delayed"] > 0
    if "partition" in row.name:
        assert statuses["partitioned"] > 0
    if killed:
        assert res.exit_codes["uav/1"] == -9 and statuses["lost"] > 0
    if row.name.startswith(LOCKSTEP):
        r = subprocess.run([sys.executable, "-m", "setfleet.tools.cli", "run", str(res.out / "scenario.in.toml"), "--out",
                            str(tmp_path / "inproc"), "--quiet", "--executor", "inprocess"], capture_output=True, text=True)
        assert r.returncode == 0, r.stderr
        assert differences(res.out / "log.mcap", tmp_path / "inproc" / "log.mcap") == []


IMPERFECT_ROWS = [r for r in ROWS if r.name in ("drop 30%", "delay 3 steps", "kill uav 1 at step 15")]


@pytest.mark.parametrize("row", IMPERFECT_ROWS, ids=[r.name for r in IMPERFECT_ROWS])
def test_an_imperfect_detector_keeps_the_guarantee_under_faults(row, tmp_path):
    """Issue 12 asks for no violation on every fault row too: a real fleet with a camera
    that misses (p = 0.7, up to q = 3 times) and sees false alarms, under the row's fault."""
    base = scenario_file(tmp_path, "paper-moving", **{"sensor.detection_probability": 0.7, "sensor.max_misses": 3,
                                                      "sensor.false_alarm_rate": 0.05})
    # 60 steps: with UAV 1 killed at step 15, 40 steps saw no target missed.
    res = run_row(row, tmp_path / "run", str(base), 60, "lawnmower", timeout=300)
    assert res.returncode == 0, res.stderr
    assert res.checks > 0 and res.violations == 0
    d = summary(res.out)["detector"]
    assert d["false_alarms_made"] > 0 and d["phantoms_confirmed"] == 0 and d["checks_beyond_max_misses"] == 0
    c = contents(res.out / "log.mcap")
    misses = [t["misses"] for (key, _), msgs in c.items() if key == "world/truth" for m in msgs for t in m["targets"]]
    assert max(misses) > 0, "the camera never missed: the row tests nothing of issue 12"


def test_a_flag_one_uav_raises_reaches_every_process_over_zenoh(tmp_path):
    """The sweep's lossy-links flag (the estimate's ``flags``) in a real fleet: 4 UAV
    processes on the bare square with 40 % of the links dropped. Every UAV holds it by
    the step the fleet changes loops at, and the log is the in-process executor's, bit
    for bit."""
    from setfleet.agents.planners.racetrack import AGREE_STEP, LOSSY_FLAG

    sc = scenario_file(tmp_path, "bare-square", steps=AGREE_STEP + 2, **{"planner.kind": "sweep", "faults.drop_probability": 0.4})
    out = tmp_path / "run"
    r = subprocess.run([sys.executable, "-m", "setfleet.tools.cli", "run", str(sc), "--out", str(out), "--quiet", "--no-rrd"],
                       capture_output=True, text=True, timeout=300)
    assert r.returncode == 0, r.stderr
    held = {}
    for m in iter_messages(out / "log.mcap"):
        if m.kind == "fused":
            f = m.decode()
            held[(f.uav, f.step)] = f.flags
    assert all(held[(u, AGREE_STEP)] & LOSSY_FLAG for u in range(4)), held
    assert not any(held[(u, 0)] for u in range(4))
    r = subprocess.run([sys.executable, "-m", "setfleet.tools.cli", "run", str(sc), "--out", str(tmp_path / "inproc"), "--quiet",
                        "--no-rrd", "--executor", "inprocess"], capture_output=True, text=True, timeout=300)
    assert r.returncode == 0, r.stderr
    assert differences(out / "log.mcap", tmp_path / "inproc" / "log.mcap") == []
