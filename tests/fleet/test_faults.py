"""The fault suite: a real fleet per row of the matrix; the guarantee holds in every one."""

from __future__ import annotations

import subprocess
import sys

import pytest

from setfleet.tools.bench.faults import ROWS, run_row
from setfleet.tools.runlog.logdiff import contents, differences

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
