"""Speed and scale: realtime factor, start-up, phases, bytes, vertices, fleet sizes, long runs.

``setfleet bench speed`` runs the fleet as it ships (``setfleet run``, one OS process per
UAV over Zenoh on loopback, the recorder writing log.mcap, recording.rrd drawn from it after the run) and
prints, in markdown (also written to ``OUT/speed.md``):

- the realtime factor (steps x period / wall time of the stepping, from summary.json)
  and the start-up time to the first step, of paper-static and paper-moving, medians
  over ``--repeat`` runs, and paper-static again with the default planner when the
  bench's is another (issue 13's target is the default's; processes only). The time
  from the command to the first step is measured here:
  the supervisor writes ``scenario.toml`` in its run folder just before it takes the
  clock its ``startup_s`` counts from, so command -> first step = (mtime of that file -
  time the command was started) + startup_s;
- the phases of a UAV step (median and p90, from each UAV's stats file), the world's step,
  and the CPU each process spent per step (sampled from /proc while the run goes);
- bytes per message by kind and per step, from log.mcap, with the binary estimates beside
  what the same estimates weighed as the JSON of before issue 13 (for the paper scenarios
  and the largest fleet, with its phases and the decode time a UAV step), and the vertex
  counts of Zbar and the Z_j over time, from the fused messages;
- a scaling table for fleets of 3, 6, 12 and 24 UAVs: the 500 m town of paper-moving tiled
  (1x1, 2x1, 2x2, 3x3) so that the area per UAV stays about constant, 6 targets drawn per
  tile from the seed, with the realtime factor, resident memory per process, and the same
  run with the in-process executor (one process, in-memory bus, recording.rrd drawn the same way;
  ``--fusions-alone``, each UAV computing its own fusions as a process of one UAV does, so
  that the two executors do the same work) for the transport overhead (processes wall /
  in-process wall), and for 12 and 24 UAVs the same
  fleet with its UAVs in 4 processes (``setfleet run --uavs-per-process``);
- a long paper-moving run (1000 steps, in-process) showing that the cost per step stays
  flat in k (last 100 steps against steps 100-200) and the set vertex counts bounded;
- the audit of every run (containment violations must be 0);
- the host (:mod:`setfleet.tools.bench.host`): the speed of one core before every run,
  and the cores it gave busy processes at the start, at the end and before each run of
  24 UAVs or more over Zenoh, whose targets are read with them.

Figures are printed, never asserted (the tests check only that the table is made and the
audit is clean): a shared 2-core machine makes them noisy, so medians and ratios measured
in one run are what to quote. ``--quick`` is a small version for a test.
"""

from __future__ import annotations

import argparse
import copy
import json
import math
import os
import shutil
import signal
import subprocess
import sys
import time
from pathlib import Path

from setfleet.protocol.scenario import PLANNERS, Scenario, from_dict, load_scenario, with_overrides
from setfleet.tools.bench import at_least, int_list
from setfleet.tools.bench.host import calibrate, cores_delivered
from setfleet.tools.bench.speed_report import LongRun, Run, report
from setfleet.tools.bench.stats import (  # noqa: F401 - the statistics lived here; importable from here still
    flat_ratio, fmt, fmt_rtf, median, quantile, sample_steps, table, vertex_peaks, vertex_series)

SETFLEET = [sys.executable, "-m", "setfleet.tools.cli"]
TILE_M = 500.0
TARGETS_PER_TILE = 6
UAVS_PER_TILE = 3
RUN_TIMEOUT_S = 1800.0
POLL_S = 0.05
# The hosted runs' UAV processes (--uavs-per-process n / 4): on 2 cores 24 UAVs ran fastest
# in 4 (complete graph 1.43-1.62 x realtime, against 1.31-1.45 in 2 and 0.96-0.97 in 24).
HOSTED_PROCESSES = 4
TOWN_48_KEY = "scale-48-ring-6x6"  # issue 13: 48 UAVs on a 3 km town, ring
TOWN_48_STEPS = 20
MCAP_MAGIC = b"\x89MCAP0\r\n"
REPO = Path(__file__).resolve().parents[2]



def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("--quick", action="store_true",
                   help="a small, fast version (10 steps, fleets of 3 and 6 on a complete graph, one repeat, no long run), for a test")
    p.add_argument("--out", default="runs/bench-speed", help="folder for the runs and speed.md (default runs/bench-speed)")
    p.add_argument("--repeat", type=at_least(1), default=None, help="runs of each paper scenario, medians printed (default 3; --quick: 1)")
    p.add_argument("--planner", choices=PLANNERS, default="lawnmower",
                   help="planner of every run (default lawnmower: the bench measures transport and estimation, not planning)")
    p.add_argument("--steps", type=at_least(1), help="steps of the paper and scaling runs (default the scenario's 100; --quick: 10)")
    p.add_argument("--scenarios", default="paper-static,paper-moving",
                   help="the paper scenarios of the first tables (default paper-static,paper-moving)")
    p.add_argument("--fleets", type=int_list(1), default=None, help="fleet sizes of the scaling table (default 3,6,12,24; --quick: 3,6)")
    p.add_argument("--scale-steps", type=at_least(1), default=None,
                   help="steps of the scaling runs (default 40: the sets reach their size in about 20; --quick: --steps)")
    p.add_argument("--hosted-fleets", type=int_list(1), default=None,
                   help=f"fleet sizes of the scaling table also run with their UAVs in {HOSTED_PROCESSES} processes "
                        "(--uavs-per-process; default 12,24; --quick: none)")
    p.add_argument("--scale-graphs", default=None,
                   help="communication graphs of the scaling runs (default complete,ring; --quick: complete): with a "
                        "complete graph each UAV decodes and fuses every other UAV's estimate, with a ring two")
    p.add_argument("--no-town-48", action="store_true",
                   help="skip issue 13's 48 UAVs on the 3 km town (6 x 6 tiles, ring, 20 steps; run with their UAVs in "
                        f"{HOSTED_PROCESSES} processes too; --quick: skipped)")
    p.add_argument("--config", metavar="FILE", help="a Zenoh JSON5 configuration file for every processes run (setfleet run --config)")
    p.add_argument("--long-steps", type=at_least(0), default=1000, help="steps of the long in-process run (0: none; --quick: none)")
    p.add_argument("--plots", metavar="DIR",
                   help="folder for the PNG plots and a copy of speed.md (default docs/speed in the source tree; --quick: OUT)")
    p.add_argument("--no-progress", action="store_true", help="no progress bar")


# --- scenarios ----------------------------------------------------------------------

def tiles_for(n: int) -> tuple[int, int]:
    """Tiles (x, y) of the 500 m town for n UAVs, about 3 UAVs per tile: 3 -> 1x1, 6 -> 2x1,
    12 -> 2x2, 24 -> 3x3."""
    t = max(1.0, n / UAVS_PER_TILE)
    tx = math.ceil(math.sqrt(t) - 1e-9)
    ty = math.ceil(t / tx - 1e-9)
    return tx, ty


def fleet_scenario(n: int, steps: int | None = None, planner: str = "lawnmower", seed: int = 1,
                   graph: str = "complete", shared_bases: bool = True, tiles: tuple[int, int] | None = None) -> Scenario:
    """paper-moving grown for n UAVs: its town tiled (``tiles``, default
    :func:`tiles_for`), 6 targets a tile drawn from the seed, UAVs spread along the south
    edge (the scenario default), the rest as paper-moving but the communication graph,
    and shared bases on (``comms.shared_bases``: issue 13's scale targets are measured
    with them)."""
    base = load_scenario("paper-moving")
    tx, ty = tiles or tiles_for(n)
    doc = copy.deepcopy(base.data)
    doc["name"] = f"scale-{n}-{graph}" + ("" if tiles is None else f"-{tx}x{ty}")
    doc["comms"]["graph"] = graph
    doc["comms"]["shared_bases"] = shared_bases
    doc["seed"] = seed
    if steps is not None:
        doc["steps"] = steps
    doc["area"]["bounds"] = [0.0, 0.0, TILE_M * tx, TILE_M * ty]
    obstacles = []
    for i in range(tx):
        for j in range(ty):
            dx, dy = TILE_M * i, TILE_M * j
            for o in base.data["obstacles"]:
                if "vertices" in o:
                    obstacles.append({"vertices": [[x + dx, y + dy, z] for x, y, z in o["vertices"]]})
                else:
                    obstacles.append({"footprint": [[x + dx, y + dy] for x, y in o["footprint"]], "height": o["height"]})
    doc["obstacles"] = obstacles
    doc["uavs"]["count"] = n
    doc["uavs"].pop("start", None)  # default: spread along the south edge, heading north
    doc["targets"]["count"] = TARGETS_PER_TILE * tx * ty
    doc["targets"].pop("positions", None)  # drawn in free space from the seed
    doc["planner"]["kind"] = planner
    return from_dict(doc)


def paper_scenario(name: str, steps: int | None, planner: str) -> Scenario:
    return with_overrides(load_scenario(name), **{"planner.kind": planner, "steps": steps})


# --- one run of the CLI ---------------------------------------------------------------


_TCK = os.sysconf("SC_CLK_TCK") if hasattr(os, "sysconf") else 100


def _proc_cpu(pid: int) -> float | None:
    """User + system CPU seconds of a live process, from /proc (None once it is gone)."""
    try:
        with open(f"/proc/{pid}/stat", "rb") as f:
            rest = f.read().rsplit(b")", 1)[1].split()
    except (OSError, IndexError):
        return None
    return (int(rest[11]) + int(rest[12])) / _TCK


def run_cli(label: str, scenario_file: Path, out: Path, executor: str, config: str | None = None, per_process: int = 1,
            extra: tuple[str, ...] = ()) -> Run:
    """``setfleet run FILE --out OUT --quiet --executor E`` (and ``extra``) as a child; its rusage and timings."""
    if out.exists():
        shutil.rmtree(out)
    out.mkdir(parents=True)
    cmd = SETFLEET + ["run", str(scenario_file), "--out", str(out), "--quiet", "--executor", executor]
    if config and executor == "processes":
        cmd += ["--config", config]
    if per_process > 1:
        cmd += ["--uavs-per-process", str(per_process)]
    cmd += list(extra)
    if executor == "inprocess":
        cmd += ["--fusions-alone"]  # the work of one UAV a process: the ratio compares the executors, not the memo
    t_cmd = time.time()
    t0 = time.perf_counter()
    with open(out / "bench-stdout.txt", "wb") as so, open(out / "bench-stderr.txt", "wb") as se:
        p = subprocess.Popen(cmd, stdout=so, stderr=se, stdin=subprocess.DEVNULL)
    pids: dict[str, int] = {("supervisor" if executor == "processes" else "inprocess"): p.pid}
    have_children = executor != "processes"
    cpu: dict[str, float] = {}  # last seen
    cpu_first: dict[str, float] | None = None  # at the first step
    cpu_end: dict[str, float] | None = None  # when the log was finished
    log = out / "log.mcap"
    size0: int | None = None
    last_size = -1
    status, ru = None, None
    while True:
        pid, st, usage = os.wait4(p.pid, os.WNOHANG)
        if pid == p.pid:
            status, ru = st, usage
            break
        if time.perf_counter() - t0 > RUN_TIMEOUT_S:
            p.send_signal(signal.SIGINT)
            _, status, ru = os.wait4(p.pid, 0)
            break
        if not have_children and (out / "pids.json").is_file():
            try:
                pids.update(json.loads((out / "pids.json").read_text(encoding="utf-8")))
                have_children = True
            except (OSError, ValueError):
                pass
        for name, q in pids.items():
            c = _proc_cpu(q)
            if c is not None:
                cpu[name] = c
        size = log.stat().st_size if log.is_file() else None
        if size is not None:
            if size0 is None:
                size0 = size
            elif cpu_first is None and size > size0 and have_children:
                cpu_first = dict(cpu)
            if cpu_end is None and cpu_first is not None and size != last_size and size > 16:
                with open(log, "rb") as f:
                    f.seek(-8, os.SEEK_END)
                    if f.read(8) == MCAP_MAGIC:
                        cpu_end = dict(cpu)
            last_size = size
        time.sleep(POLL_S)
    cmd_s = time.perf_counter() - t0
    p.returncode = os.waitstatus_to_exitcode(status)
    summ = {}
    if (out / "summary.json").is_file():
        summ = json.loads((out / "summary.json").read_text(encoding="utf-8"))
    stats = {}
    for f in sorted((out / "stats").glob("*.json")) if (out / "stats").is_dir() else []:
        try:
            stats[f.stem] = json.loads(f.read_text(encoding="utf-8"))
        except (OSError, ValueError):
            pass
    first = None
    if executor == "processes" and summ.get("startup_s") is not None and (out / "scenario.toml").is_file():
        first = (out / "scenario.toml").stat().st_mtime - t_cmd + summ["startup_s"]
    step_cpu = {}
    if cpu_first is not None:
        # To the end of the log: what the command does after (the audit, the summary,
        # drawing recording.rrd) is not stepping; it is in the command's time.
        end = cpu_end if cpu_end is not None else cpu
        step_cpu = {k: end[k] - cpu_first.get(k, 0.0) for k in end}
    return Run(label, executor, out, p.returncode, cmd_s, summ, ru.ru_utime + ru.ru_stime, ru.ru_maxrss / 1024, first,
               stats, step_cpu, max(0, int(summ.get("steps", 0)) - 1) if summ else 0, per_process)


# --- statistics -------------------------------------------------------------------------


# --- the long run -----------------------------------------------------------------------


def long_run(sc: Scenario, out: Path) -> LongRun:
    """An in-process run with the Rerun mapping on (as ``setfleet run --executor inprocess``)."""
    import resource

    from setfleet.tools.runlog.audit import audit
    from setfleet.tools.runtime.inprocess import run_inprocess
    from setfleet.tools.viewer.rerun_map import open_recording

    if out.exists():
        shutil.rmtree(out)
    out.mkdir(parents=True)
    marks: list[tuple[int, float, float]] = []
    # The host's speed within both windows of the flatness target (steps 100-200, the last
    # 100): a host that slows between them makes the CPU look less flat than the code is.
    at = {k for k in (100, 150, 200, sc.steps - 100, sc.steps - 50, sc.steps - 1) if 0 < k < sc.steps} if sc.steps >= 300 else set()
    calibs: dict[int, float] = {}
    spent = [0.0, 0.0]  # wall and CPU of the calibrations, not the steps'

    def on_step(k: int) -> None:
        marks.append((k, time.perf_counter() - spent[0], time.process_time() - spent[1]))
        if k in at:
            t, c = time.perf_counter(), time.process_time()
            calibs[k] = calibrate(repeats=3)
            spent[0] += time.perf_counter() - t
            spent[1] += time.process_time() - c

    mapper = open_recording(sc, rrd=out / "recording.rrd", recording_id="bench-long", offline=True)
    try:
        res = run_inprocess(sc, out, "bench-long", on_step=on_step, tap=mapper.on_message)
    finally:
        mapper.close()
    wall = [b[1] - a[1] for a, b in zip(marks, marks[1:])]
    cpu = [b[2] - a[2] for a, b in zip(marks, marks[1:])]
    per_uav = [_uav_step_costs(u.timings) for u in res.uavs]
    uav = [max(v[k] for v in per_uav) for k in range(min(len(v) for v in per_uav))] if per_uav else []
    rep = audit(res.log_path)
    t0 = res.uavs[0].timings if res.uavs else {}
    phases = {ph: list(v) for ph, v in t0.items() if ph not in ("decode", "wait")}
    if "decode" in t0 and sc.steps:
        per = len(t0["decode"]) / sc.steps  # messages decoded a step (detections + neighbours' estimates)
        n = max(1, round(per))
        phases["decode"] = [sum(t0["decode"][i:i + n]) for i in range(0, len(t0["decode"]), n)]
    return LongRun(sc.steps, wall, cpu, uav, phases, len(rep.violations), rep.checks, vertex_series(res.log_path), res.wall_s,
                   resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024, calibs)


def _uav_step_costs(timings: dict[str, list[float]]) -> list[float]:
    """A UAV's own work at each step: its phases with one entry a step, summed (decode
    has one entry a message, wait is time spent on others; predict has none at the last
    step). Index k is step k."""
    own = ("correct", "encode", "fuse", "plan", "encode_fused")
    n = min((len(timings.get(ph, [])) for ph in own), default=0)
    pred = timings.get("predict", [])
    return [sum(timings[ph][k] for ph in own) + (pred[k] if k < len(pred) else 0.0) for k in range(n)]


# --- plots --------------------------------------------------------------------------------


# --- the bench ----------------------------------------------------------------------------

def main(args) -> int:
    from tqdm import tqdm

    quick = args.quick
    repeat = args.repeat if args.repeat is not None else (1 if quick else 3)
    steps = args.steps if args.steps is not None else (10 if quick else None)
    fleets = args.fleets if args.fleets is not None else ([3, 6] if quick else [3, 6, 12, 24])
    long_steps = 0 if quick else args.long_steps
    out = Path(args.out)
    plots = Path(args.plots) if args.plots else (out if quick else REPO / "docs" / "speed")
    out.mkdir(parents=True, exist_ok=True)
    (out / "scenarios").mkdir(exist_ok=True)
    load0 = os.getloadavg()
    calib0, cores0 = calibrate(), cores_delivered()
    t_bench = time.perf_counter()

    papers = {name: paper_scenario(name, steps, args.planner) for name in args.scenarios.split(",") if name.strip()}
    # Issue 13 asks paper-static's 50 x of the default planner, which plans at every step:
    # run it too when the bench's planner is another (the lawnmower's runs measure the
    # transport and the estimator alone).
    default = load_scenario("paper-static").planner.kind
    if "paper-static" in papers and args.planner != default:
        papers[f"paper-static-{default}"] = paper_scenario("paper-static", steps, default)
    graphs = [g for g in (args.scale_graphs or ("complete" if quick else "complete,ring")).split(",") if g.strip()]
    scale_steps = args.scale_steps if args.scale_steps is not None else (steps if quick else 40)
    scaled = {f"scale-{n}-{g}": fleet_scenario(n, scale_steps, args.planner, graph=g) for g in graphs for n in fleets}
    hosted = set(args.hosted_fleets if args.hosted_fleets is not None else ([] if quick else [12, 24]))
    big = [] if quick or args.no_town_48 else [TOWN_48_KEY]
    for key in big:  # issue 13's 3 km town, whatever --fleets asks: its target is for this one
        scaled[key] = fleet_scenario(48, TOWN_48_STEPS, args.planner, graph="ring", tiles=(6, 6))
    files: dict[str, Path] = {}
    for name, sc in list(papers.items()) + list(scaled.items()):
        files[name] = out / "scenarios" / f"{name}.toml"
        files[name].write_text(sc.to_toml(), encoding="utf-8")

    jobs: list[tuple[str, str, str, Path, int]] = []  # (group, label, executor, out, UAVs a UAV process)
    for name in papers:
        for r in range(repeat):
            jobs.append((name, f"{name} #{r + 1}", "processes", out / "runs" / f"{name}-proc-{r + 1}", 1))
            if papers[name].planner.kind != args.planner:
                continue  # the default planner's speed over Zenoh; the executors are compared on the runs above
            jobs.append((name, f"{name} #{r + 1}", "inprocess", out / "runs" / f"{name}-inproc-{r + 1}", 1))
    for key, sc in scaled.items():
        jobs.append((key, f"{sc.uavs.count} UAVs, {sc.comms.graph}", "processes", out / "runs" / f"{key}-proc", 1))
        jobs.append((key, f"{sc.uavs.count} UAVs, {sc.comms.graph}", "inprocess", out / "runs" / f"{key}-inproc", 1))
    for key, sc in scaled.items():
        if sc.uavs.count in hosted or key in big:
            jobs.append((key, f"{sc.uavs.count} UAVs, {sc.comms.graph}, {HOSTED_PROCESSES} UAV processes", "processes",
                         out / "runs" / f"{key}-hosted", math.ceil(sc.uavs.count / HOSTED_PROCESSES)))
    runs: dict[str, list[Run]] = {}
    bar = tqdm(total=len(jobs) + (1 if long_steps else 0), desc="bench speed", unit="run",
               disable=True if args.no_progress else None, file=sys.stderr)
    for group, label, executor, run_out, per in jobs:
        bar.set_postfix_str(f"{label} {executor}")
        calib = calibrate(repeats=3)
        # The large fleets spread over every core: how many the host gives goes with them.
        cores = cores_delivered() if executor == "processes" and scaled.get(group) and scaled[group].uavs.count >= 24 else None
        run = run_cli(label, files[group], run_out, executor, args.config, per)
        run.calib_s, run.cores = calib, cores
        runs.setdefault(group, []).append(run)
        bar.update(1)
    lr = None
    if long_steps:
        bar.set_postfix_str(f"long run, {long_steps} steps")
        lsc = paper_scenario("paper-moving", long_steps, args.planner)
        lr = long_run(lsc, out / "runs" / "long-moving-inproc")
        bar.update(1)
    bar.close()

    bench_s = time.perf_counter() - t_bench
    text = report(args, runs, papers, scaled, lr, repeat, fleets, load0, (calib0, calibrate()), bench_s, plots,
                  (cores0, cores_delivered()))
    print(text)
    (out / "speed.md").write_text(text + "\n", encoding="utf-8")
    if plots != out:
        plots.mkdir(parents=True, exist_ok=True)
        (plots / "speed.md").write_text(text + "\n", encoding="utf-8")
    bad = [r for rs in runs.values() for r in rs if not r.ok]
    if lr is not None and lr.violations:
        return 1
    return 1 if bad else 0


