"""``setfleet bench speed --quick``: the table is made, every section is there, the audit is clean.

Figures are never asserted: the machine is shared and timings are noise here.
"""

from __future__ import annotations

import re

import pytest

from helpers import run

pytestmark = pytest.mark.slow  # real fleets of processes (or benches of them)

SECTIONS = (
    "## Realtime factor and start-up (processes over Zenoh)",
    "### CPU ms per step by process while stepping",
    "## Phases per UAV step",
    "## Bytes",
    "## Shared bases",
    "## Set vertex counts over time",
    "## Scaling",
    "## Audit",
    "## Targets",
)


def test_bench_speed_quick_makes_the_table_and_audits_clean(tmp_path):
    out = tmp_path / "bench"
    r = run(["bench", "speed", "--quick", "--out", str(out), "--no-progress", "--hosted-fleets", "6"], timeout=300)
    assert r.returncode == 0, r.stdout[-3000:] + r.stderr[-3000:]
    md = (out / "speed.md").read_text(encoding="utf-8")
    assert md.strip() == r.stdout.strip()
    m = re.search(r"Host calibration .*: (\d+\.\d+) at the start, (\d+\.\d+) at the end", md)
    assert m and all(float(x) > 0 for x in m.groups())
    # and one taken before each run, so that a figure goes with the host's speed then
    m = re.search(r"before each run (\d+\.\d+)( - (\d+\.\d+))? \(median (\d+\.\d+)\)", md)
    assert m and float(m.group(1)) > 0 and float(m.group(4)) >= float(m.group(1)), md[:800]
    # and the cores the host gave busy processes, which bounds what a fleet over Zenoh gains from them
    m = re.search(r"Cores the host gave (\d+) busy processes .*: (\d+\.\d+) at the start, (\d+\.\d+) at the end", md)
    assert m and all(float(x) > 0 for x in m.groups()), md[:1500]
    for s in SECTIONS:
        assert s in md, s
    # every phase of a UAV step, the world's step and every message kind are reported
    for phase in ("decode", "correct", "encode", "wait", "fuse", "plan", "encode_fused", "predict", "world step"):
        assert re.search(rf"\| paper-static \| {phase}\b", md), phase
    for kind in ("state", "detections", "estimate", "fused", "truth"):
        assert re.search(rf"\| paper-moving \| {kind} \| \d+ \|", md), kind
    # issue 13: the estimates' bytes beside what the same estimates weighed as JSON, and
    # decode a step, for the paper scenarios and the largest fleet
    for name in ("paper-moving", "scale-6-complete"):
        binary = re.search(rf"\| {name} \| estimate \| \d+ \| (\d+) \|", md)
        as_json = re.search(rf"\| {name} \| estimate, the same as JSON \(before issue 13\) \| \d+ \| (\d+) \|", md)
        assert binary and as_json and int(binary.group(1)) < int(as_json.group(1)), name
        assert re.search(rf"\| {name} \| decode a step \(all messages of a step; one sample per UAV", md), name
    # issue 13's shared bases: on a complete graph most sets go as cuts, and each is
    # taken from a base its receivers hold
    for name in ("scale-6-complete",):  # the scale fleets turn them on (comms.shared_bases)
        row = re.search(rf"^\| {name} \| (\d+) \| (\d+) \| [0-9.]+ \| (\d+) \| (\d+) \|$", md, re.M)
        assert row, name
        cut, full, used, unresolved = map(int, row.groups())
        assert cut > 0 and used > 0 and unresolved == 0, row.group(0)
    # the scaling table has the quick fleets, each with a realtime factor and memory
    for n in (3, 6):
        row = re.search(rf"^\| {n} \| complete \| .*$", md, re.M)
        assert row, n
        cells = [c.strip() for c in row.group(0).strip("|").split("|")]
        assert cells[6] != "-" and cells[7] != "-", cells  # RTF processes, in-process
        assert cells[13] != "-", cells  # RSS per UAV
        # the 6 UAVs again in 4 processes of 2 (--uavs-per-process), the 3 not
        assert (cells[8] != "-" and "2 a process" in cells[8]) == (n == 6), cells
        # the calibration before the run, and before the hosted one where there is one
        assert re.fullmatch(r"\d+\.\d{3}" + (r" / \d+\.\d{3}" if n == 6 else ""), cells[-1]), cells
    assert "Containment violations in all runs: 0" in md
    # issue 13's target of processes against the in-process executor, from both executors' runs
    for name in ("paper-static", "paper-moving"):
        assert re.search(rf"\| {name}: processes over Zenoh >= 0.8 x the in-process speed \(median RTFs\) \| \d+\.\d+ \| (met|MISSED) \| \d+\.\d{{3}}", md), name
    assert not re.search(r"\| (processes|inprocess) \| \d+ \| \d+ \| [1-9]", md), "a run with violations"
    assert (out / "scaling.png").stat().st_size > 1000
    assert (out / "runs" / "paper-static-proc-1" / "log.mcap").is_file()
    # issue 13 asks paper-static's 50 x of the default planner: run too, and in the targets
    assert re.search(r"^\| paper-static-sweep \| 10 x 1 s \| \d", md, re.M)
    assert re.search(r"\| the same with the default planner \(sweep; issue 13\) \| [0-9.]+x \| (met|MISSED) \|", md)
    assert (out / "runs" / "paper-static-sweep-proc-1" / "log.mcap").is_file()


def test_vertex_peaks_compare_the_largest_counts_early_and_late():
    from setfleet.tools.bench.stats import vertex_peaks

    counts = {k: (100 + k % 7, 50) for k in range(1000)}
    counts[150] = (400, 60)  # a peak in steps 100-200
    counts[950] = (380, 90)  # and a later one, for Z_j higher than any before
    assert vertex_peaks(counts, 0) == (400, 380)
    assert vertex_peaks(counts, 1) == (60, 90)
    assert vertex_peaks({k: (1, 1) for k in range(299)}, 0) == (None, None)  # too short to say


def test_the_long_runs_flatness_takes_out_a_host_that_slowed_between_its_windows():
    """The same work a step, on a host twice as slow over the last 100 steps: the CPU's
    ratio is 2, and 1 once the calibrations taken in both windows are applied; without
    calibrations in both windows there is no calibrated figure."""
    from setfleet.tools.bench.speed_report import LongRun

    cpu = [0.01] * 199 + [0.02] * 101  # xs[i] is step i + 1
    lr = LongRun(300, cpu, cpu, cpu, {}, 0, 0, {}, 5.0, 100.0, {100: 0.09, 150: 0.10, 200: 0.11, 200 + 50: 0.2, 299: 0.2})
    ce, cl, cal = lr.calibrated_flat()
    assert (ce, cl) == (0.10, 0.2) and cal == pytest.approx(1.0)
    lr.calibs = {150: 0.1}
    assert lr.calibrated_flat() == (None, None, None)


def test_the_48_uav_town_is_the_issues_3_km_one():
    """Issue 13's 48 UAVs fly a 3 km town (paper-moving's 500 m tiled 6 x 6), not what
    the scaling rule of 3 UAVs a tile would give them (4 x 4)."""
    from setfleet.tools.bench import speed as BS

    sc = BS.fleet_scenario(48, BS.TOWN_48_STEPS, graph="ring", tiles=(6, 6))
    paper = BS.load_scenario("paper-moving")
    assert sc.area.bounds == (0.0, 0.0, 3000.0, 3000.0) and sc.comms.graph == "ring" and sc.uavs.count == 48
    assert len(sc.obstacles) == 36 * len(paper.obstacles) and sc.targets.count == 216
    assert sc.name == BS.TOWN_48_KEY and BS.tiles_for(48) == (4, 4)


def test_the_cores_a_host_gives_are_measured_in_processes_that_all_end():
    import multiprocessing

    from setfleet.tools.bench.host import cores_delivered

    cores = cores_delivered(2, rounds=2, repeats=1)
    assert 0 < cores < float("inf")
    assert multiprocessing.active_children() == []
