"""The report of ``setfleet bench speed``: the results of its runs, their statistics, the tables and plots.

:mod:`setfleet.tools.bench.speed` runs the fleets and hands what it measured (:class:`Run`,
:class:`LongRun`) to :func:`report`, which writes the markdown of ``speed.md``.
"""

from __future__ import annotations

import math
import os
import statistics
from dataclasses import dataclass, field
from pathlib import Path

from setfleet.agents.node import MAX_SET_VERTICES, MAX_SET_VERTICES_STATIC, MAX_TARGET_VERTICES, SIMPLIFY_TOL_M
from setfleet.protocol.scenario import Scenario
from setfleet.tools.bench.speed_plots import plot_long, plot_scaling
from setfleet.tools.bench.stats import (JSON_ESTIMATE, fmt, fmt_rtf, flat_ratio, log_sizes, mean_per_step, median, quantile,
                                        sample_steps, table, vertex_peaks, vertex_series)

PHASES = ("decode", "correct", "encode", "wait", "fuse", "plan", "encode_fused", "predict")
KINDS = ("state", "detections", "estimate", "fused", "truth")
# The targets of issues 7 and 13 (issue 13's where both set one), reported, never asserted.
TARGET_RTF_STATIC = 50.0
TARGET_FIRST_STEP_S = 3.0
TARGET_RTF_24 = {"complete": 2.0, "ring": 4.0}  # 24 UAVs on the 1.5 km town, by graph
TARGET_RTF_48 = 1.0  # 48 UAVs on the 3 km town, ring or a 600 m range
TARGET_RSS_UAV_MB = 150.0
TARGET_FLAT_RATIO = 1.1
TARGET_PROC_OVER_INPROC = 0.8  # processes over Zenoh against the in-process executor, by speed


@dataclass
class Run:
    label: str
    executor: str
    out: Path
    returncode: int
    cmd_s: float  # the command, start to exit
    summary: dict
    cpu_s: float  # user + system of the command and everything it waited for
    maxrss_mb: float  # of the command's largest process (in-process: the whole fleet)
    first_step_s: float | None = None  # command -> first step (processes)
    stats: dict[str, dict] = field(default_factory=dict)  # process -> its stats file
    # CPU seconds of each process (processes: supervisor, world, recorder, uav/i; in-process:
    # the one process) while stepping: from the first step (log.mcap first written, at the
    # end of step 0) to the end of the log (its footer) or the process's exit, from /proc.
    step_cpu_s: dict[str, float] = field(default_factory=dict)
    stepping_steps: int = 0  # steps those CPU seconds cover (all but step 0)
    per_process: int = 1  # UAVs a UAV process hosts (setfleet run --uavs-per-process)
    # The host calibration (host.calibrate) taken just before the run: the same code ran
    # 2 x slower at times within minutes, so each figure goes with the host's speed then.
    calib_s: float | None = None
    cores: float | None = None  # cores the host gave busy processes just before (host.cores_delivered), large fleets only

    @property
    def ok(self) -> bool:
        return self.returncode == 0 and self.violations == 0

    @property
    def violations(self) -> int:
        return int(self.summary.get("containment", {}).get("violations", -1)) if self.summary else -1

    @property
    def checks(self) -> int:
        return int(self.summary.get("containment", {}).get("checks", 0)) if self.summary else 0

    @property
    def rtf(self) -> float | None:
        return self.summary.get("realtime_factor") if self.summary else None

    @property
    def wall_s(self) -> float | None:
        return self.summary.get("wall_s") if self.summary else None

    def cpu_ms(self, name: str | None = None) -> float | None:
        """CPU ms per step while stepping: of one process, or summed over all of them."""
        if not self.step_cpu_s or self.stepping_steps < 1:
            return None
        c = sum(self.step_cpu_s.values()) if name is None else self.step_cpu_s.get(name)
        return None if c is None else c * 1000 / self.stepping_steps

    @property
    def steps(self) -> int:
        return int(self.summary.get("steps", 0)) if self.summary else 0


@dataclass
class LongRun:
    steps: int
    wall: list[float]  # seconds per step (world's truth to world's truth)
    cpu: list[float]  # CPU seconds of this process per step
    uav: list[float]  # summed UAV phases per step (max over UAVs), seconds
    phases: dict[str, list[float]]  # UAV 0's timings, one entry a step (decode: summed a step)
    violations: int
    checks: int
    vertices: dict[int, tuple[int, int]]
    wall_s: float
    rss_mb: float
    calibs: dict[int, float] = field(default_factory=dict)  # step -> host calibration taken there

    def calibrated_flat(self) -> tuple[float | None, float | None, float | None]:
        """The host's calibration over steps 100-200 and over the last 100 (medians), and
        the CPU's flatness ratio with the host's change between them taken out."""
        early = [c for k, c in self.calibs.items() if 100 <= k <= 200]
        late = [c for k, c in self.calibs.items() if k >= self.steps - 100]
        _, _, ratio = flat_ratio(self.cpu, self.steps)
        if not early or not late or ratio is None:
            return None, None, None
        ce, cl = statistics.median(early), statistics.median(late)
        return ce, cl, ratio * ce / cl


def _rows_scaling(runs: dict[str, list[Run]], scaled: dict[str, Scenario]) -> list[dict]:
    rows = []
    for key, sc in scaled.items():
        n = sc.uavs.count
        rs = runs.get(key, [])
        proc = next((r for r in rs if r.executor == "processes" and r.per_process == 1), None)
        hosted = next((r for r in rs if r.executor == "processes" and r.per_process > 1), None)
        inproc = next((r for r in rs if r.executor == "inprocess"), None)
        uav_rss = [s.get("max_rss_mb") for k, s in (proc.stats.items() if proc else []) if k.startswith("uav-")]
        uav_cpu = [proc.cpu_ms(k) for k in (proc.step_cpu_s if proc else []) if k.startswith("uav/")]
        rows.append({
            "uavs": n, "sc": sc, "graph": sc.comms.graph,
            "rtf_proc": proc.rtf if proc else None, "rtf_inproc": inproc.rtf if inproc else None,
            "rtf_hosted": hosted.rtf if hosted else None, "per_process": hosted.per_process if hosted else None,
            "rss_hosted": max((s.get("max_rss_mb") or 0 for k, s in hosted.stats.items() if k.startswith("uav-")), default=None)
            if hosted else None,
            "wall_proc": proc.wall_s if proc else None, "wall_inproc": inproc.wall_s if inproc else None,
            "cpu_proc": proc.cpu_ms() if proc else None,
            "cpu_inproc": inproc.cpu_ms() if inproc else None,
            "rss_uav": max(uav_rss) if uav_rss else None,
            "rss_world": proc.stats.get("world", {}).get("max_rss_mb") if proc else None,
            "rss_recorder": proc.stats.get("recorder", {}).get("max_rss_mb") if proc else None,
            "rss_inproc": inproc.maxrss_mb if inproc else None,
            "cpu_uav": statistics.fmean(uav_cpu) if uav_cpu and None not in uav_cpu else None,
            "cpu_recorder": proc.cpu_ms("recorder") if proc else None,
            "first": proc.first_step_s if proc else None,
            "calib_proc": proc.calib_s if proc else None, "calib_hosted": hosted.calib_s if hosted else None,
            "cores_proc": proc.cores if proc else None, "cores_hosted": hosted.cores if hosted else None,
            "violations": sum(max(0, r.violations) for r in rs) if rs and all(r.violations >= 0 for r in rs) else None,
            "ok": bool(rs) and all(r.ok for r in rs),
        })
    return rows


def report(args, runs, papers, scaled, lr: LongRun | None, repeat: int, fleets: list[int],
           load0, calib: tuple[float, float], bench_s: float, plots: Path, cores: tuple[float, float]) -> str:
    load1 = os.getloadavg()
    every = [r.calib_s for rs in runs.values() for r in rs if r.calib_s is not None]
    L: list[str] = []
    L.append("# setfleet bench speed")
    L.append("")
    own = [n for n, sc in papers.items() if sc.planner.kind != args.planner]  # the default planner's (speed.main)
    L.append(f"Planner {args.planner}" + (f" (and for {', '.join(own)}, the default planner, processes only)" if own else "")
             + f"; {repeat} run(s) of each paper scenario (medians); "
             f"{os.cpu_count()} CPUs; load average {load0[0]:.1f} at the start, {load1[0]:.1f} at the end; "
             f"bench took {bench_s:.0f} s{' (--quick)' if args.quick else ''}. Host calibration (a fixed workload "
             f"outside setfleet, CPU s; higher is a slower host): {calib[0]:.3f} at the start, {calib[1]:.3f} at the end"
             + (f"; before each run {calib_range(every)} (median {statistics.median(every):.3f})" if every else "")
             + ". The tables give the calibration before each run (\"calibration\"): read a figure with it. "
             f"Cores the host gave {os.cpu_count()} busy processes at once (the same workload side by side against alone, "
             f"wall time): {cores[0]:.2f} at the start, {cores[1]:.2f} at the end; a fleet over Zenoh bound by CPU runs at "
             "most that many times its speed on one core, so the large fleets' targets give it before each run.")
    L.append("Realtime factor: steps x period / wall time of the stepping (summary.json). Processes: "
             "`setfleet run` over Zenoh on loopback, the recorder writing log.mcap; in-process: "
             "`setfleet run --executor inprocess` (one process, in-memory bus). Both draw recording.rrd from log.mcap once "
             "the run is over: that is in the command's total, not in the stepping.")

    # -- paper runs --
    L.append("")
    L.append("## Realtime factor and start-up (processes over Zenoh)")
    L.append("")
    rows = []
    for name, sc in papers.items():
        rs = runs.get(name, [])
        proc = [r for r in rs if r.executor == "processes"]
        inproc = [r for r in rs if r.executor == "inprocess"]
        wp, wi = median(r.wall_s for r in proc), median(r.wall_s for r in inproc)
        rows.append([
            name, f"{sc.steps} x {sc.period_s:g} s", fmt_rtf(median(r.rtf for r in proc)),
            fmt(min((r.rtf for r in proc if r.rtf), default=None)) + " - " + fmt(max((r.rtf for r in proc if r.rtf), default=None)),
            fmt(median(r.summary.get("startup_s") for r in proc), ".2f"), fmt(median(r.first_step_s for r in proc), ".2f"),
            fmt(median(r.cmd_s for r in proc), ".1f"), fmt_rtf(median(r.rtf for r in inproc)),
            fmt(wp / wi if wp and wi else None, ".2f"),
            fmt(median(r.cpu_ms() for r in proc), ".0f") + " / " + fmt(median(r.cpu_ms() for r in inproc), ".0f"),
            calib_range(r.calib_s for r in proc),
        ])
    L.append(table(["scenario", "steps", "RTF (median)", "RTF range", "start-up to first step (s, supervisor)",
                    "command to first step (s)", "command total (s)", "in-process RTF", "processes / in-process wall",
                    "CPU ms per step while stepping, processes / in-process", "calibration before the processes' runs"], rows))
    L.append("")
    L.append("Start-up (supervisor) is summary.json's startup_s: from spawning the processes to the first fused sets. "
             "Command to first step adds the interpreter and imports of `setfleet run` (from the moment the bench "
             "starts the command). CPU per step: user + system of every process of the run (supervisor included), sampled from /proc from the end of step 0 (log.mcap first written) to the end of the log, divided by the steps in between.")

    # -- CPU by process --
    L.append("")
    L.append("### CPU ms per step by process while stepping (processes executor, median over runs)")
    L.append("")
    rows = []
    for name, sc in papers.items():
        proc = [r for r in runs.get(name, []) if r.executor == "processes"]
        names = sorted({k for r in proc for k in r.step_cpu_s}, key=_proc_order)
        rows.append([name] + [f"{k}: {fmt(median(r.cpu_ms(k) for r in proc), '.1f')}" for k in names]
                    + [f"all: {fmt(median(r.cpu_ms() for r in proc), '.1f')}"])
    width = max((len(r) for r in rows), default=1)
    L.append(table(["scenario"] + ["ms per step"] * (width - 1), [r + [""] * (width - len(r)) for r in rows]))

    # The detailed tables: the paper scenarios and the largest scaled fleet.
    detailed = list(papers) + [k for k, sc in scaled.items() if sc.uavs.count == max(fleets, default=0)]

    # -- phases --
    L.append("")
    L.append("## Phases per UAV step (ms; processes executor, every UAV and run pooled)")
    L.append("")
    rows = []
    for name in detailed:
        proc = [r for r in runs.get(name, []) if r.executor == "processes"]
        pooled: dict[str, list[float]] = {}
        for r in proc:
            for k, s in r.stats.items():
                if k.startswith("uav-"):
                    for ph, v in s.get("timings", {}).items():
                        pooled.setdefault(ph, []).extend(v)
                    m = mean_per_step(s.get("timings", {}), "decode")
                    if m is not None:
                        pooled.setdefault("decode a step", []).append(m)
        world = [x for r in proc for x in r.stats.get("world", {}).get("timings", {}).get("world_step", [])]
        for ph in PHASES + tuple(sorted(set(pooled) - set(PHASES))):
            v = pooled.get(ph)
            if not v:
                continue
            note = " (per message)" if ph == "decode" else (" (for the neighbours' estimates)" if ph == "wait" else "")
            note = " (all messages of a step; one sample per UAV: its total / its steps)" if ph == "decode a step" else note
            rows.append([name, ph + note, fmt(median(v) * 1000, ".2f"), fmt(quantile(v, 0.9) * 1000, ".2f"), len(v)])
        if world:
            rows.append([name, "world step", fmt(median(world) * 1000, ".2f"), fmt(quantile(world, 0.9) * 1000, ".2f"), len(world)])
    L.append(table(["scenario", "phase", "median", "p90", "samples"], rows))

    # -- bytes --
    L.append("")
    L.append("## Bytes (log.mcap payloads, first processes run)")
    L.append("")
    rows = []
    for name in detailed:
        proc = [r for r in runs.get(name, []) if r.executor == "processes" and (r.out / "log.mcap").is_file()]
        if not proc:
            continue
        sizes, nsteps = log_sizes(proc[0].out / "log.mcap")
        as_json = sizes.pop(JSON_ESTIMATE, None)
        total = sum(sum(v) for v in sizes.values())
        for kind in KINDS + tuple(sorted(set(sizes) - set(KINDS))):
            v = sizes.get(kind)
            if v:
                rows.append([name, kind, len(v), fmt(statistics.fmean(v), ".0f"), max(v), fmt(sum(v) / max(1, nsteps), ".0f")])
            if kind == "estimate" and as_json:
                rows.append([name, "estimate, the same as JSON (before issue 13)", len(as_json), fmt(statistics.fmean(as_json), ".0f"),
                             max(as_json), fmt(sum(as_json) / max(1, nsteps), ".0f")])
        rows.append([name, "**all**", sum(len(v) for v in sizes.values()), fmt(total / max(1, sum(len(v) for v in sizes.values())), ".0f"),
                     max(max(v) for v in sizes.values()), fmt(total / max(1, nsteps), ".0f")])
        rows.append([name, "log.mcap on disk (zstd)", "", "", "", fmt((proc[0].out / "log.mcap").stat().st_size / max(1, nsteps), ".0f")])
    L.append(table(["scenario", "kind", "messages", "mean bytes", "max bytes", "bytes per step"], rows))
    L.append("")
    L.append("Bytes per step count each message once; over Zenoh an estimate goes to each neighbour (23 on a complete "
             "graph of 24), and each decodes it. Since issue 13 estimates are protobuf with WKB sets; the row after "
             "them is the same estimates written as the JSON (GeoJSON sets) that was sent before.")

    # -- shared bases --
    L.append("")
    L.append("## Shared bases (sets of the estimates, all UAVs of the first processes run)")
    L.append("")
    rows = []
    for name in detailed:
        proc = [r for r in runs.get(name, []) if r.executor == "processes"]
        if not proc:
            continue
        c: dict[str, int] = {}
        for k, st in proc[0].stats.items():
            if k.startswith("uav-"):
                for kind, n in st.get("cuts", {}).items():
                    c[kind] = c.get(kind, 0) + n
        sent = c.get("sent", 0) + c.get("full", 0)
        rows.append([name, c.get("sent", 0), c.get("full", 0), fmt(c.get("sent", 0) / sent if sent else None, ".2f"),
                     c.get("used", 0), c.get("unresolved", 0)])
    L.append(table(["scenario", "sent as cuts", "sent in full", "share cut", "cuts taken from a base held",
                    "cuts not rebuildable"], rows))
    L.append("")
    L.append("Where every UAV hears the same UAVs (a complete graph) each set goes as the region its camera cut from "
             "the base that sender and receivers hold, named by its digest (agents/shared.py); in full after a lost "
             "or late estimate, a base not held, and every 25 steps. A ring sends everything in full (0 and 0 here).")

    # -- vertices --
    L.append("")
    L.append("## Set vertex counts over time (fused sets, largest over UAVs; first processes run)")
    L.append("")
    rows = []
    for name in papers:
        proc = [r for r in runs.get(name, []) if r.executor == "processes" and (r.out / "log.mcap").is_file()]
        if not proc:
            continue
        vs = vertex_series(proc[0].out / "log.mcap")
        ks = sorted(vs)
        if not ks:
            continue
        picks = [ks[min(len(ks) - 1, i)] for i in sample_steps(len(ks))]
        rows.append([name, "Zbar"] + [vs[k][0] for k in picks] + [max(v[0] for v in vs.values())])
        rows.append([name, "Z_j"] + [vs[k][1] for k in picks] + [max(v[1] for v in vs.values())])
        header_steps = picks
    if rows:
        L.append(table(["scenario", "set"] + [f"k={k}" for k in header_steps] + ["max"], rows))
    L.append("")
    L.append(f"A set with more vertices than its cap is outer-simplified at {SIMPLIFY_TOL_M} m (agents/node.py): with moving "
             f"targets MAX_SET_VERTICES = {MAX_SET_VERTICES} (Zbar) and MAX_TARGET_VERTICES = {MAX_TARGET_VERTICES} (Z_j), with static "
             f"ones {MAX_SET_VERTICES_STATIC}. The cap triggers the simplification; what is left can exceed it (every building is a hole "
             "of Zbar, and a round Z_j keeps the vertices its curvature needs at that tolerance).")

    # -- scaling --
    srows = _rows_scaling(runs, scaled)
    L.append("")
    L.append("## Scaling (paper-moving's 500 m town tiled, area per UAV about constant)")
    L.append("")
    rows = []
    for r in srows:
        sc = r["sc"]
        xmin, ymin, xmax, ymax = sc.bounds
        wp, wi = r["wall_proc"], r["wall_inproc"]
        rows.append([
            r["uavs"], r["graph"], f"{(xmax - xmin) / 1000:g} x {(ymax - ymin) / 1000:g} km", sc.targets.count, len(sc.obstacles), sc.steps,
            fmt_rtf(r["rtf_proc"]), fmt_rtf(r["rtf_inproc"]),
            (fmt_rtf(r["rtf_hosted"]) + f" ({r['per_process']} a process, {fmt(r['rss_hosted'], '.0f')} MB)") if r["per_process"] else "-",
            fmt(wp / wi if wp and wi else None, ".2f"),
            fmt(r["cpu_proc"], ".0f") + " / " + fmt(r["cpu_inproc"], ".0f"),
            fmt(r["cpu_uav"], ".1f"), fmt(r["cpu_recorder"], ".1f"),
            fmt(r["rss_uav"], ".0f"), fmt(r["rss_world"], ".0f"), fmt(r["rss_recorder"], ".0f"), fmt(r["rss_inproc"], ".0f"),
            fmt(r["first"], ".2f"), fmt(r["violations"], "d"),
            fmt(r["calib_proc"], ".3f") + (f" / {fmt(r['calib_hosted'], '.3f')}" if r["per_process"] else ""),
        ])
    L.append(table(["UAVs", "graph", "area", "targets", "buildings", "steps", "RTF processes", "RTF in-process",
                    "RTF, UAVs hosted together (UAVs and RSS a process)", "processes / in-process wall", "CPU ms/step stepping, proc / in-proc", "CPU ms/step per UAV process",
                    "CPU ms/step recorder", "RSS MB per UAV (max)", "RSS MB world", "RSS MB recorder",
                    "RSS MB in-process", "command to first step (s)", "violations", "calibration before the run (processes / hosted)"], rows))
    L.append("")
    L.append("With paper-moving's complete graph each UAV receives, decodes and fuses the estimate of every other "
             "UAV, so the work per step grows as the square of the fleet; with a ring, two neighbours each. "
             "RSS is each process's peak resident set, its own VmHWM (not ru_maxrss, which Linux carries over exec "
             "from the spawning supervisor; Zenoh shared memory is off by default: each sender's pool was mapped into "
             "every receiver). \"UAVs hosted together\": the same fleet with `setfleet run --uavs-per-process`, "
             "each UAV still its own actor with its own keys (the same log); on two cores "
             "one process a UAV costs more in switching than the UAVs' work.")

    # -- long run --
    if lr is not None:
        L.append("")
        L.append(f"## Long run: paper-moving, {lr.steps} steps, in-process with the Rerun mapping")
        L.append("")
        rows = []
        for lab, xs in (("wall per step", lr.wall), ("CPU per step (whole process)", lr.cpu),
                        ("UAV phases per step (slowest UAV)", lr.uav)):
            e, late, ratio = flat_ratio(xs, lr.steps)
            rows.append([lab, fmt(e * 1000 if e else None, ".2f"), fmt(late * 1000 if late else None, ".2f"), fmt(ratio, ".2f"),
                         fmt(median(xs[99:199]) * 1000 if len(xs) > 200 else None, ".2f"),
                         fmt(median(xs[-100:]) * 1000 if xs else None, ".2f")])
        for ph in PHASES:
            xs = lr.phases.get(ph)
            if not xs:
                continue
            e, late, ratio = flat_ratio(xs[1:], lr.steps)
            rows.append([f"UAV 0: {ph}", fmt(e * 1000 if e else None, ".2f"), fmt(late * 1000 if late else None, ".2f"),
                         fmt(ratio, ".2f"), fmt(median(xs[100:200]) * 1000 if len(xs) > 200 else None, ".2f"),
                         fmt(median(xs[-100:]) * 1000, ".2f")])
        L.append(table(["cost", "mean, steps 100-200 (ms)", "mean, last 100 (ms)", "ratio last / 100-200",
                        "median, 100-200", "median, last 100"], rows))
        ks = sorted(lr.vertices)
        picks = [ks[min(len(ks) - 1, i)] for i in sample_steps(len(ks), 11)] if ks else []
        L.append("")
        L.append(table(["set"] + [f"k={k}" for k in picks] + ["max"],
                       [["Zbar"] + [lr.vertices[k][0] for k in picks] + [max(v[0] for v in lr.vertices.values())],
                        ["Z_j"] + [lr.vertices[k][1] for k in picks] + [max(v[1] for v in lr.vertices.values())]]))
        L.append("")
        L.append(f"Wall {lr.wall_s:.1f} s ({lr.steps * 1.0 / lr.wall_s:.1f} steps/s), peak RSS {lr.rss_mb:.0f} MB, "
                 f"audit: {lr.checks} checks, {lr.violations} violations.")
        ce, cl, cal = lr.calibrated_flat()
        if cal is not None:
            L.append(f"Host calibration during the run (taken between steps, outside their timings): {ce:.3f} over steps "
                     f"100-200, {cl:.3f} over the last 100; the CPU's ratio times their ratio (the host's change taken out, as far as "
                     f"a calibration of 0.4 s tells it: a reading, not the target): {cal:.2f}.")

    # -- audit --
    L.append("")
    L.append("## Audit (containment of the truth in every set, every run)")
    L.append("")
    rows = []
    allruns = [r for rs in runs.values() for r in rs]
    for r in allruns:
        rows.append([r.label, r.executor, r.returncode, r.checks, r.violations if r.violations >= 0 else "no summary"])
    if lr is not None:
        rows.append([f"long run ({lr.steps} steps)", "inprocess (in the bench)", 0, lr.checks, lr.violations])
    L.append(table(["run", "executor", "exit", "checks", "violations"], rows))
    total_v = sum(max(0, r.violations) for r in allruns) + (lr.violations if lr else 0)
    missing = sum(1 for r in allruns if r.violations < 0)
    L.append("")
    L.append(f"Containment violations in all runs: {total_v}" + (f" ({missing} run(s) without a summary)" if missing else ""))

    # -- targets --
    L.append("")
    L.append("## Targets (issues 7 and 13)")
    L.append("")
    trows = []
    st = [r for r in runs.get("paper-static", []) if r.executor == "processes"]
    rtf = median(r.rtf for r in st)
    first = median(r.first_step_s for r in st)
    trows.append([f"paper-static, processes, >= {TARGET_RTF_STATIC:g}x realtime (T = 1 s), planner {args.planner}",
                  fmt(rtf) + "x", _verdict(rtf, TARGET_RTF_STATIC, True), calib_range(r.calib_s for r in st)])
    for name in own:
        dp = [r for r in runs.get(name, []) if r.executor == "processes"]
        dr = median(r.rtf for r in dp)
        trows.append([f"the same with the default planner ({papers[name].planner.kind}; issue 13)", fmt(dr) + "x",
                      _verdict(dr, TARGET_RTF_STATIC, True), calib_range(r.calib_s for r in dp)])
    trows.append([f"paper-static, first step within {TARGET_FIRST_STEP_S:g} s of the command", fmt(first, ".2f") + " s",
                  _verdict(first, TARGET_FIRST_STEP_S, False), calib_range(r.calib_s for r in st)])
    for name in ("paper-static", "paper-moving"):
        rs = runs.get(name, [])
        wp = median(r.rtf for r in rs if r.executor == "processes")
        wi = median(r.rtf for r in rs if r.executor == "inprocess")
        ratio = wp / wi if wp and wi else None
        trows.append([f"{name}: processes over Zenoh >= {TARGET_PROC_OVER_INPROC:g} x the in-process speed (median RTFs)",
                      fmt(ratio, ".2f"), _verdict(ratio, TARGET_PROC_OVER_INPROC, True), calib_range(r.calib_s for r in rs)])
    for big in (r for r in srows if r["uavs"] in (24, 48)):
        target = TARGET_RTF_24.get(big["graph"]) if big["uavs"] == 24 else TARGET_RTF_48
        if target is None:
            continue
        x0, y0, x1, y1 = big["sc"].bounds
        trows.append([f"{big['uavs']} UAVs on {(x1 - x0) / 1000:g} x {(y1 - y0) / 1000:g} km ({big['graph']} graph), >= {target:g}x realtime",
                      fmt_rtf(big["rtf_proc"]) + "x", _verdict(big["rtf_proc"], target, True), _host(big["calib_proc"], big["cores_proc"])])
        if big["per_process"]:
            trows.append([f"the same, its UAVs in {math.ceil(big['uavs'] / big['per_process'])} processes ({big['per_process']} each)",
                          fmt_rtf(big["rtf_hosted"]) + "x", _verdict(big["rtf_hosted"], target, True), _host(big["calib_hosted"], big["cores_hosted"])])
        trows.append([f"{big['uavs']} UAVs ({big['graph']} graph), < {TARGET_RSS_UAV_MB:g} MB resident per UAV process",
                      fmt(big["rss_uav"], ".0f") + " MB", _verdict(big["rss_uav"], TARGET_RSS_UAV_MB, False), ""])
    if lr is not None:
        _, _, ratio = flat_ratio(lr.cpu, lr.steps)
        ce, cl, _ = lr.calibrated_flat()
        trows.append([f"cost per step flat: last 100 steps <= {TARGET_FLAT_RATIO:g} x steps 100-200 (CPU)", fmt(ratio, ".2f"),
                      _verdict(ratio, TARGET_FLAT_RATIO, False), f"{ce:.3f} -> {cl:.3f} (in the two windows)" if ce is not None else ""])
        for i, name in enumerate(("Zbar", "Z_j")):
            early, late = vertex_peaks(lr.vertices, i)
            trows.append([f"{name} vertices do not grow: largest in the last 100 steps <= {TARGET_FLAT_RATIO:g} x largest in steps 100-200",
                          f"{fmt(late, 'd')} / {fmt(early, 'd')}",
                          _verdict(late / early if early and late is not None else None, TARGET_FLAT_RATIO, False), ""])
    trows.append(["containment violations = 0", str(total_v), "met" if total_v == 0 and not missing else "MISSED", ""])
    L.append(table(["target", "measured", "", "calibration before the run(s)"], trows))
    if args.quick:
        L.append("")
        L.append("(--quick: a few steps, small fleets; the figures are not the targets' conditions.)")
    L.append("")
    L.append(f"Plots: {plots / 'scaling.png'}" + (f", {plots / 'cost_per_step.png'}" if lr is not None else ""))
    try:
        plot_scaling(srows, plots / "scaling.png", TARGET_RTF_24, TARGET_RSS_UAV_MB)
        if lr is not None:
            plot_long(lr, plots / "cost_per_step.png")
    except Exception as exc:  # a plot must not lose the table
        L.append(f"(plotting failed: {exc})")
    return "\n".join(L)


def _proc_order(name: str):
    head, _, tail = name.partition("/")
    return ({"supervisor": 0, "world": 1, "recorder": 2}.get(head, 3), int(tail) if tail.isdigit() else 0)


def _host(calib: float | None, cores: float | None) -> str:
    """A run's calibration, and the cores the host gave when it was taken."""
    return fmt(calib, ".3f") + ("" if cores is None else f"; {cores:.2f} cores")


def calib_range(values) -> str:
    """The calibrations of some runs: one figure, or their range."""
    v = [x for x in values if x is not None]
    if not v:
        return "-"
    return f"{v[0]:.3f}" if len(v) == 1 or min(v) == max(v) else f"{min(v):.3f} - {max(v):.3f}"


def _verdict(x, target, at_least: bool) -> str:
    if x is None:
        return "not measured"
    ok = x >= target if at_least else x <= target
    return "met" if ok else "MISSED"
