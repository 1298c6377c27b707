"""The imperfect detector: what misses and false alarms cost, and whether the guarantee holds.

``setfleet bench detector`` measures issue 12's targets; every run is in-process (the
same runs as ``--executor inprocess``, deterministic) and audited from its log.

cost
    One scenario (default paper-moving, 150 steps) with detection probability p and
    false-alarm rate r (default 0.8 and 0.05), at each q of ``--q`` (default 0-3; at
    q = 0 the world misses nothing, so only the false alarms remain). CPU a step is the
    process time of the step loop over its steps: start-up, the planner's warm-up, the
    log's compaction and the audit do not grow with a run and are left out (with them
    in, a 150-step run of q = 0 costs about 3 ms a step more, and every ratio to it
    looks smaller). Each seed runs at every q in turn, round after round, so a host
    that slows down slows the q alike; a seed's figure is its median over the rounds,
    a ratio is taken within a seed, and the table prints the median over the seeds with
    their range. The issue's bounds: q = 3 at most 2.5 x the CPU of q = 0 and 3 x its
    log, and a cost linear in q (each layer's increment is printed). Four tables of the
    same runs (the same logs), run three ways:

    - in-process (``--executor``), the UAVs sharing the fusions they all compute, as
      the in-process executor and ``--uavs-per-process`` run them
      (:mod:`setfleet.agents.memo`), and each UAV fusing alone (``--fusions``). The
      step loop holds the whole fleet: the world, every UAV and the recorder.
    - over Zenoh, one UAV a process, as ``setfleet run`` launches a fleet (without
      ``recording.rrd``, whose drawing would add to both q alike): the CPU of every
      process from the first step to the end of the log (:func:`setfleet.tools.bench.
      speed.run_cli`, from /proc), per step, and of the UAV processes alone per UAV
      step. This is the fleet as it is deployed. The in-process "alone" table is the
      same work without Zenoh's receiving, publishing and waiting, which grow less
      with q than the estimator does, and with the recorder in the loop.
quality
    paper-static (200 steps) with p = 0.8, q = 3, r = 0.05 against the perfect detector,
    the same planner and seeds: the step all targets are found, the step Zbar is at 1 %
    of the free space, and the false alarms older than 30 steps left unproven at the end
    (the issue: within 2 x the steps of the perfect detector, and none).
soundness
    paper-static, paper-moving and bare-square, each with p in {0.7, 0.8, 0.9} and q in
    {1, 2, 3} and the same r: containment violations, contract breaches, phantoms
    confirmed, and checks skipped because a target was missed more than q times (the
    world never misses more, so that count must be 0 too).

The figures go to stdout, and to ``--out``: ``detector.json`` (``cost_table``,
``cost_table_alone``, ``cost_table_processes`` and ``cost_table_processes_uav``, the
tables' rows; ``cost``, ``quality`` and ``soundness``, every run) and ``cost.png`` (each
table's ratio to q = 0 against q, with the issue's bound).
"""

from __future__ import annotations

import argparse
import json
import math
import statistics
import sys
import tempfile
import time
from dataclasses import asdict, dataclass, field
from pathlib import Path

from setfleet.protocol.scenario import ScenarioError, load_scenario, with_overrides
from setfleet.tools.bench.quality_runs import ZBAR_FRACTION  # "Zbar at 1 %" of the free space, as there
from setfleet.tools.bench.stats import fmt, table

SOUND_SCENARIOS = ("paper-static", "paper-moving", "bare-square")
SOUND_GRID = tuple((p, q) for p in (0.7, 0.8, 0.9) for q in (1, 2, 3))
FUSIONS = ("shared", "alone", "both")
EXECUTORS = ("inprocess", "processes", "both")


@dataclass
class Run:
    scenario: str
    seed: int
    p: float
    q: int
    rate: float
    steps: int
    cpu_ms: float  # the step loop's process time over its steps
    log_mb: float
    checks: int
    violations: int
    breaches: int
    all_found: int | None
    zbar_1pct: int | None
    detector: dict = field(default_factory=dict)  # the audit's detector summary
    shared: bool = True  # the UAVs shared their fusions (one process: agents/memo.py)
    executor: str = "inprocess"  # or "processes": one UAV a process over Zenoh
    uav_cpu_ms: float | None = None  # processes: a UAV process's CPU per UAV step


def scenario(name: str, steps: int, seed: int, p: float, q: int, rate: float, planner: str | None = None):
    """``name`` with the detector's keys set (p = 1, q = 0, r = 0: the perfect detector)."""
    keys = {"steps": steps, "seed": seed, "sensor.detection_probability": p, "sensor.max_misses": q,
            "sensor.false_alarm_rate": rate}
    if planner:
        keys["planner.kind"] = planner
    return with_overrides(load_scenario(name), **keys)


def run(name: str, steps: int, seed: int, p: float, q: int, rate: float, planner: str | None = None,
        shared: bool = True) -> Run:
    from setfleet.tools.runtime.inprocess import run_inprocess

    sc = scenario(name, steps, seed, p, q, rate, planner)
    marks: list[float] = []
    with tempfile.TemporaryDirectory(prefix="setfleet-bd-") as tmp:
        res = run_inprocess(sc, Path(tmp), on_step=lambda k: marks.append(time.process_time()), share_fusions=shared)
        cpu = (marks[-1] - marks[0]) / (len(marks) - 1) * 1000  # steps >= 2: at least two marks
        return _audited(sc, (name, seed, p, q, rate, steps), res.log_path, cpu, shared=shared)


def run_processes(name: str, steps: int, seed: int, p: float, q: int, rate: float, planner: str | None = None) -> Run:
    """The same run as :func:`run`, over Zenoh with one UAV a process (``setfleet run
    --executor processes --no-rrd``). ``cpu_ms``: every process's CPU from the end of
    step 0 to the end of the log, per step; ``uav_cpu_ms``: the UAV processes' alone,
    per UAV step."""
    from setfleet.tools.bench.speed import run_cli

    sc = scenario(name, steps, seed, p, q, rate, planner)
    with tempfile.TemporaryDirectory(prefix="setfleet-bd-") as tmp:
        f = Path(tmp) / "scenario.toml"
        f.write_text(sc.to_toml(), encoding="utf-8")
        res = run_cli(f"q{q}-s{seed}", f, Path(tmp) / "run", "processes", extra=("--no-rrd",))
        log, cpu, n = res.out / "log.mcap", res.step_cpu_s, res.stepping_steps
        if res.returncode != 0 or not log.is_file() or not cpu or n < 1:
            err = (res.out / "bench-stderr.txt").read_text(encoding="utf-8", errors="replace").strip().splitlines()[-5:]
            what = f"exited {res.returncode}" if res.returncode != 0 else "left no log or no stepping CPU"
            raise RuntimeError(f"setfleet run ({name}, seed {seed}, q = {q}) over Zenoh {what}"
                               + (":\n  " + "\n  ".join(err) if err else ""))
        uavs = sum(v for k, v in cpu.items() if k.startswith("uav"))
        return _audited(sc, (name, seed, p, q, rate, steps), log, sum(cpu.values()) / n * 1000, shared=False,
                        executor="processes", uav_cpu_ms=uavs / n / sc.uavs.count * 1000)


def _audited(sc, key: tuple, log: Path, cpu_ms: float, **how) -> Run:
    """The Run of one finished run: ``key`` (scenario name, seed, p, q, rate, steps), its
    log audited, its size, and the step Zbar reached 1 % of the free space."""
    from setfleet.tools.runlog.audit import audit

    rep = audit(log)
    free = sc.free_space.area
    z1 = next((k for k, a in enumerate(rep.undetected_area) if a is not None and a <= ZBAR_FRACTION * free), None)
    return Run(*key, cpu_ms, log.stat().st_size / 1e6, rep.checks, len(rep.violations), len(rep.breaches),
               rep.all_detected_step, z1, rep.detector_summary(), **how)


def _median_range(xs: list[float]) -> tuple[float, float, float] | None:
    xs = [x for x in xs if x is not None]
    return (statistics.median(xs), min(xs), max(xs)) if xs else None


def cost_rows(runs: list[Run], qs: tuple[int, ...], cpu_attr: str = "cpu_ms") -> list[dict]:
    """Per q: CPU a step (``cpu_attr`` of each run) and log size (median over seeds of
    each seed's median over its rounds), their ratios to q = 0 within each seed, and the
    CPU each layer adds."""
    seeds = sorted({r.seed for r in runs})

    def per_seed(q: int, attr: str) -> dict[int, float]:
        out = {}
        for s in seeds:
            xs = [getattr(r, attr) for r in runs if r.seed == s and r.q == q]
            if xs:
                out[s] = statistics.median(xs)
        return out

    base_cpu, base_log = per_seed(qs[0], cpu_attr), per_seed(qs[0], "log_mb")
    rows, prev = [], None
    for q in qs:
        cpu, log = per_seed(q, cpu_attr), per_seed(q, "log_mb")
        med = statistics.median(cpu.values()) if cpu else math.nan
        rows.append({
            "q": q, "seeds": len(cpu), "cpu_ms": _median_range(list(cpu.values())),
            "cpu_ratio": _median_range([cpu[s] / base_cpu[s] for s in cpu if s in base_cpu]),
            "log_mb": _median_range(list(log.values())),
            "log_ratio": _median_range([log[s] / base_log[s] for s in log if s in base_log]),
            "added_ms": None if prev is None else (med - prev[1]) / (q - prev[0]),  # a layer's CPU, from the last q
        })
        prev = (q, med)
    return rows


def _mr(v, spec: str, unit: str = "") -> str:
    return "-" if v is None else f"{format(v[0], spec)}{unit} ({format(v[1], spec)}-{format(v[2], spec)})"


# (detector.json key, way of running, Run attribute, title, plot label)
COST_TABLES = (
    ("cost_table", "shared", "cpu_ms", "in-process, the UAVs sharing their fusions (the step loop: world, UAVs, recorder)",
     "in-process, fusions shared"),
    ("cost_table_alone", "alone", "cpu_ms", "in-process, each UAV fusing alone (the step loop: world, UAVs, recorder)",
     "in-process, fusions alone"),
    ("cost_table_processes", "processes", "cpu_ms",
     "over Zenoh, one UAV a process: every process (world, UAVs, recorder, supervisor), a step", "over Zenoh, every process"),
    ("cost_table_processes_uav", "processes", "uav_cpu_ms", "over Zenoh, one UAV a process: a UAV process, a UAV step",
     "over Zenoh, a UAV process"),
)


def _way(r: Run) -> str:
    return "processes" if r.executor == "processes" else ("shared" if r.shared else "alone")


def cost_text(rows: list[dict]) -> str:
    b = rows[0]["q"]  # the ratios' base: the smallest q run
    return table(["q", "seeds", "CPU a step, ms", f"CPU / q = {b}'s", "CPU a layer adds", "log, MB", f"log / q = {b}'s"],
                 [[r["q"], r["seeds"], _mr(r["cpu_ms"], ".1f"), _mr(r["cpu_ratio"], ".2f", " x"),
                   "-" if r["added_ms"] is None else f"{r['added_ms']:.1f} ms", _mr(r["log_mb"], ".2f"),
                   _mr(r["log_ratio"], ".2f", " x")] for r in rows])


def quality_text(perfect: list[Run], imperfect: list[Run]) -> str:
    def med(rs: list[Run], attr: str):
        xs = [getattr(r, attr) for r in rs]
        got = [x for x in xs if x is not None]
        return (statistics.median(got) if got else None), len(got), len(xs)

    lines = []
    for label, rs in (("perfect detector", perfect), (f"p = {imperfect[0].p}, q = {imperfect[0].q}, r = {imperfect[0].rate}", imperfect)):
        f, nf, n = med(rs, "all_found")
        z, nz, _ = med(rs, "zbar_1pct")
        left = [r.detector.get("phantoms_over_30_steps_unproven", 0) for r in rs]
        made = [r.detector.get("false_alarms_made", 0) for r in rs]
        lines.append([label, f"{fmt(f, '.0f')} ({nf}/{n})", f"{fmt(z, '.0f')} ({nz}/{n})", sum(made), sum(left),
                      sum(r.violations for r in rs)])
    zp, zi = med(perfect, "zbar_1pct")[0], med(imperfect, "zbar_1pct")[0]
    ratio = f"Zbar at 1 %: {zi / zp:.2f} x the perfect detector's steps (the issue: at most 2 x)" if zp and zi else \
        "Zbar at 1 %: not reached by both"
    return table(["detector", "all found at (reached)", "Zbar at 1 % at (reached)", "false alarms made",
                  "older than 30 steps, unproven at the end", "violations"], lines) + "\n" + ratio


def soundness_text(runs: list[Run]) -> str:
    rows = []
    for name in dict.fromkeys(r.scenario for r in runs):
        rs = [r for r in runs if r.scenario == name]
        rows.append([name, len(rs), sum(r.checks for r in rs), sum(r.violations for r in rs), sum(r.breaches for r in rs),
                     sum(r.detector.get("phantoms_confirmed", 0) for r in rs),
                     sum(r.detector.get("checks_beyond_max_misses", 0) for r in rs),
                     sum(r.detector.get("false_alarms_made", 0) for r in rs)])
    return table(["scenario", "runs", "checks", "violations", "contract breaches", "phantoms confirmed",
                  "checks beyond q", "false alarms made"], rows)


def plot_cost(tables: dict[str, list[dict]], title: str, path: Path) -> None:
    """CPU a step over q = 0's against q, one line a table (the median seed's ratio, the
    seeds' range shaded), with the issue's bound: linear, 2.5 x at q = 3."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(6.5, 4.2))
    qs = []
    for i, (label, rows) in enumerate(tables.items()):
        rows = [r for r in rows if r["cpu_ratio"]]
        x = [r["q"] for r in rows]
        qs = sorted(set(qs) | set(x))
        ax.plot(x, [r["cpu_ratio"][0] for r in rows], marker="o", color=f"C{i}", label=label)
        ax.fill_between(x, [r["cpu_ratio"][1] for r in rows], [r["cpu_ratio"][2] for r in rows], color=f"C{i}", alpha=0.15)
    if qs:
        ax.plot(qs, [1 + 0.5 * (q - qs[0]) for q in qs], "k--", lw=1, label="the issue: linear, 2.5 x at q = 3")
        ax.set_xticks(qs)
    ax.set_xlabel("q (sensor.max_misses)")
    ax.set_ylabel(f"CPU a step / q = {qs[0] if qs else 0}'s (median seed; range shaded)")
    ax.set_title(title, fontsize=10)
    ax.legend(fontsize=8)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("--scenario", default="paper-moving", help="scenario of the cost table (default paper-moving)")
    p.add_argument("--steps", type=int, default=150, help="steps of the cost runs (default 150)")
    p.add_argument("--q", default="0,1,2,3", help="the q of the cost table, comma-separated (default 0,1,2,3)")
    p.add_argument("--p", type=float, default=0.8, help="detection probability (default 0.8)")
    p.add_argument("--rate", type=float, default=0.05, help="false alarms per UAV and step (default 0.05)")
    p.add_argument("--seeds", type=int, default=4, help="seeds of the cost and quality tables (default 4)")
    p.add_argument("--rounds", type=int, default=2, help="rounds of the cost runs, in turns (default 2)")
    p.add_argument("--planner", help="planner.kind of every run (default: the scenario's)")
    p.add_argument("--executor", choices=EXECUTORS, default="both",
                   help="cost runs in-process, over Zenoh with one UAV a process (setfleet run), or both (default)")
    p.add_argument("--fusions", choices=FUSIONS, default="both",
                   help="in-process cost runs with the UAVs sharing their fusions (as in one process), each UAV fusing "
                        "alone (as one UAV a process), or both (default)")
    p.add_argument("--quality-steps", type=int, default=200, help="steps of the paper-static runs (default 200)")
    p.add_argument("--soundness-steps", type=int, default=60, help="steps of the soundness runs (default 60)")
    p.add_argument("--no-quality", action="store_true", help="skip the quality table")
    p.add_argument("--no-soundness", action="store_true", help="skip the soundness grid")
    p.add_argument("--quick", action="store_true", help="a smoke test: 20 steps, 1 seed, 1 round, q 0 and 1, "
                   "quality over 40 steps, one soundness run")
    p.add_argument("--out", default="runs/bench-detector", help="folder for detector.json and cost.png")
    p.add_argument("--no-progress", action="store_true", help="no progress bar")


def _args_error(args) -> str | None:
    try:
        qs = tuple(int(x) for x in args.q.split(","))
    except ValueError:
        return f"--q must be comma-separated integers, got {args.q!r}"
    if not qs or min(qs) < 0:
        return f"--q must be integers >= 0, got {args.q!r}"
    if not 0 < args.p <= 1:
        return f"--p must be in (0, 1], got {args.p}"
    if args.rate < 0:
        return f"--rate must be >= 0, got {args.rate}"
    for name, least in (("seeds", 1), ("rounds", 1), ("steps", 2), ("quality_steps", 2), ("soundness_steps", 2)):
        if getattr(args, name) < least:
            return f"--{name.replace('_', '-')} must be >= {least}, got {getattr(args, name)}"
    try:
        scenario(args.scenario, args.steps, 1, args.p, qs[0], args.rate, args.planner)
    except ScenarioError as exc:
        return str(exc)
    return None


def main(args) -> int:
    from tqdm import tqdm

    if args.quick:
        args.steps, args.seeds, args.rounds, args.q = 20, 1, 1, "0,1"
        args.quality_steps, args.soundness_steps = 40, 20
    err = _args_error(args)
    if err:
        print(f"setfleet bench detector: {err}", file=sys.stderr)
        return 2
    qs = tuple(sorted(set(int(x) for x in args.q.split(","))))
    ways = ({"shared": ("shared",), "alone": ("alone",), "both": ("shared", "alone")}[args.fusions]
            if args.executor != "processes" else ()) + (("processes",) if args.executor != "inprocess" else ())
    cost_tasks = [((args.scenario, args.steps, s, args.p, q, args.rate), w) for _ in range(args.rounds)
                  for s in range(1, args.seeds + 1) for q in qs for w in ways]
    qual_tasks = [] if args.no_quality else [
        ("paper-static", args.quality_steps, s, p, q, r) for s in range(1, args.seeds + 1)
        for p, q, r in ((1.0, 0, 0.0), (0.8, 3, 0.05))]
    grid = [(n, p, q) for n in SOUND_SCENARIOS for p, q in SOUND_GRID]
    sound_tasks = [] if args.no_soundness else [
        (n, args.soundness_steps, 1, p, q, args.rate) for n, p, q in (grid[:1] if args.quick else grid)]
    tasks = ([("cost", t, w) for t, w in cost_tasks] + [("quality", t, "shared") for t in qual_tasks]
             + [("soundness", t, "shared") for t in sound_tasks])
    done: dict[str, list[Run]] = {"cost": [], "quality": [], "soundness": []}
    t0 = time.perf_counter()
    with tqdm(total=len(tasks), desc="runs", unit="run", leave=False, disable=args.no_progress or None) as bar:
        for kind, t, way in tasks:
            if way == "processes":
                try:
                    done[kind].append(run_processes(*t, planner=args.planner))
                except RuntimeError as exc:
                    print(f"setfleet bench detector: {exc}", file=sys.stderr)
                    return 1
            else:
                done[kind].append(run(*t, planner=args.planner, shared=way == "shared"))
            bar.update(1)
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    zenoh = sum(w == "processes" for _, _, w in tasks)
    print(f"bench detector: {len(tasks)} runs ({len(tasks) - zenoh} in-process, {zenoh} over Zenoh), "
          f"{time.perf_counter() - t0:.0f} s")
    print(f"\ncost: {args.scenario}, {args.steps} steps, p = {args.p}, r = {args.rate}; {args.seeds} seed(s) x "
          f"{args.rounds} round(s) in turns; medians over seeds (range); ratios within a seed")
    tables, plotted = {}, {}
    for key, way, attr, label, short in COST_TABLES:
        runs = [r for r in done["cost"] if _way(r) == way]
        if not runs:
            continue
        tables[key] = rows = cost_rows(runs, qs, attr)
        plotted[short] = rows
        print(f"\n{label}:")
        print(cost_text(rows))
        top = rows[-1]
        if qs[0] == 0 and top["q"] == 3 and top["cpu_ratio"]:
            print(f"q = 3 against q = 0: CPU {top['cpu_ratio'][0]:.2f} x (the issue: at most 2.5 x), "
                  f"log {top['log_ratio'][0]:.2f} x (at most 3 x)")
    written = [out / "detector.json"]
    if len(qs) > 1 and plotted:
        plot_cost(plotted, f"{args.scenario}: p = {args.p}, r = {args.rate}, {args.steps} steps, {args.seeds} seed(s)",
                  out / "cost.png")
        written.append(out / "cost.png")
    if done["quality"]:
        print(f"\nquality: paper-static, {args.quality_steps} steps, seeds 1-{args.seeds}; medians over seeds")
        print(quality_text([r for r in done["quality"] if r.q == 0], [r for r in done["quality"] if r.q > 0]))
    if done["soundness"]:
        print(f"\nsoundness: {args.soundness_steps} steps, seed 1, r = {args.rate}, "
              f"p x q = {', '.join(f'({p}, {q})' for p, q in (SOUND_GRID[:1] if args.quick else SOUND_GRID))}")
        print(soundness_text(done["soundness"]))
    data = {"qs": list(qs), **tables, **{k: [asdict(r) for r in v] for k, v in done.items()}}
    (out / "detector.json").write_text(json.dumps(data, indent=1, default=lambda x: None) + "\n", encoding="utf-8")
    print(f"\nwrote {', '.join(str(p) for p in written)}")
    bad = sum(r.violations + r.breaches for v in done.values() for r in v)
    return 1 if bad else 0
