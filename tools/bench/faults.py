"""The fault matrix: how much the fleet can lose before the search suffers.

Every row is a real fleet of processes over Zenoh with one fault of ``[faults]`` (or a
realtime run with injected latency); the guarantee (0 containment violations) must
hold in every row, while Phi and detection times show what the fault costs.
"""

from __future__ import annotations

import json
import statistics
import subprocess
import sys
from collections import Counter
from dataclasses import dataclass, field
from pathlib import Path

from setfleet.tools.runlog.audit import audit
from setfleet.tools.bench import at_least
from setfleet.tools.runlog.logdiff import contents
from setfleet.protocol.scenario import load_scenario, with_overrides


@dataclass(frozen=True)
class FaultRow:
    name: str
    faults: dict = field(default_factory=dict)  # [faults] keys
    realtime_scale: float | None = None  # --realtime --time-scale this

    def scenario(self, base: str, steps: int, planner: str | None):
        changes = {f"faults.{k}": v for k, v in self.faults.items()}
        changes["steps"] = steps
        if planner:
            changes["planner.kind"] = planner
        return with_overrides(load_scenario(base), **changes)


ROWS: tuple[FaultRow, ...] = (
    FaultRow("none"),
    FaultRow("drop 10%", {"drop_probability": 0.1}),
    FaultRow("drop 30%", {"drop_probability": 0.3}),
    FaultRow("drop 60%", {"drop_probability": 0.6}),
    FaultRow("delay 1 step", {"delay_steps": 1}),
    FaultRow("delay 3 steps", {"delay_steps": 3}),
    FaultRow("partition 0-1 and 1-2, steps 10-30", {"partitions": [{"from_step": 10, "to_step": 30, "edges": [[0, 1], [1, 2]]}]}),
    FaultRow("kill uav 1 at step 15", {"kills": [{"uav": 1, "at_step": 15}]}),
    FaultRow("freeze uav 2, steps 10-18", {"freezes": [{"uav": 2, "at_step": 10, "steps": 8}]}),
    FaultRow("realtime, 50 ms latency", {"latency_ms": 50.0, "jitter_ms": 10.0}, 0.25),
    FaultRow("realtime, 200 ms latency", {"latency_ms": 200.0, "jitter_ms": 20.0}, 0.25),
)


@dataclass
class RowResult:
    row: FaultRow
    returncode: int
    stderr: str
    out: Path
    violations: int
    checks: int
    mean_phi: float | None
    all_detected_step: int | None
    links: Counter
    unlogged: dict  # process -> published but not in the log
    exit_codes: dict
    log: Path  # the log read (salvaged if the run left it unfinished)


def run_row(row: FaultRow, out: Path, base: str = "paper-moving", steps: int = 100, planner: str | None = "lawnmower",
            timeout: float = 600) -> RowResult:
    out.mkdir(parents=True, exist_ok=True)
    sc = row.scenario(base, steps, planner)
    path = out / "scenario.in.toml"
    path.write_text(sc.to_toml(), encoding="utf-8")
    cmd = [sys.executable, "-m", "setfleet.tools.cli", "run", str(path), "--out", str(out), "--quiet"]
    if row.realtime_scale is not None:
        cmd += ["--realtime", "--time-scale", str(row.realtime_scale)]
    r = subprocess.run(cmd, capture_output=True, text=True, timeout=timeout)
    log = out / "log.mcap"
    rep = audit(log)
    if rep.breaches and not rep.checks:
        # Unreadable (a recorder that died): what was flushed still counts.
        from setfleet.tools.runlog.salvage import salvage

        log = out / "salvaged.mcap"
        salvage(out / "log.mcap", log)
        rep = audit(log)
    s = json.loads((out / "summary.json").read_text()) if (out / "summary.json").exists() else {}
    c = contents(log)
    links: Counter = Counter()
    logged: Counter = Counter()
    for (key, _), msgs in c.items():
        sender = "world" if key.endswith("detections") or key == "world/truth" else "/".join(key.split("/")[:2])
        logged[sender] += len(msgs)
        if key.endswith("/fused"):
            for m in msgs:
                links.update(l["status"] for l in m["links"])
    unlogged = {}
    for stats in (out / "stats").glob("*.json"):
        st = json.loads(stats.read_text())
        if st["name"] == "recorder":
            continue
        missing = st["published"] - logged.get(st["name"], 0)
        if missing:
            unlogged[st["name"]] = missing
    phis = [p for p in rep.phi[len(rep.phi) // 2:] if p is not None]
    return RowResult(row, r.returncode, r.stderr, out, len(rep.violations), rep.checks,
                     statistics.fmean(phis) if phis else None, rep.all_detected_step, links, unlogged,
                     s.get("exit_codes", {}), log)


def table(results: list[RowResult]) -> str:
    head = "| fault | violations | time-mean Phi (2nd half) | all detected at | dropped | delayed | lost | unlogged | exit |"
    lines = [head, "|" + "---|" * 9]
    for r in results:
        lk = r.links
        lines.append(
            f"| {r.row.name} | {r.violations} of {r.checks} | {r.mean_phi:,.0f} | {r.all_detected_step} | "
            f"{lk['dropped'] + lk['partitioned']} | {lk['delayed']} | {lk['lost']} | {sum(r.unlogged.values())} | "
            f"{'ok' if r.returncode == 0 else r.returncode} |"
            if r.mean_phi is not None else f"| {r.row.name} | run failed ({r.returncode}) | | | | | | | |"
        )
    return "\n".join(lines)


def plot(results: list[RowResult], path: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(9, 5))
    for n, r in enumerate(results):
        rep = audit(r.log)
        ks = [k for k, p in enumerate(rep.phi) if p is not None]
        # Ten colours in the cycle: the rows past them are dashed so none look alike.
        ax.plot(ks, [rep.phi[k] for k in ks], label=r.row.name, lw=1.2, ls="-" if n < 10 else "--")
    ax.set_xlabel("step k")
    ax.set_ylabel("fleet Phi_k (m²)")
    ax.set_title("Phi_k under faults (paper-moving, lawnmower)")
    ax.legend(fontsize=7, ncol=2)
    ax.grid(alpha=0.3)
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=110, bbox_inches="tight")
    plt.close(fig)


def add_arguments(p) -> None:
    p.add_argument("--out", default="runs/bench-faults", help="where the runs go")
    p.add_argument("--scenario", default="paper-moving")
    p.add_argument("--steps", type=at_least(1), default=100)
    p.add_argument("--planner", default="lawnmower", help="planner for every row (default lawnmower)")
    p.add_argument("--plot", default="docs/faults/phi.png", help="PNG of Phi_k per fault")
    p.add_argument("--only", action="append", help="run only the rows whose name contains this")


def main(args) -> int:
    from tqdm import tqdm

    rows = [r for r in ROWS if not args.only or any(o in r.name for o in args.only)]
    if not rows:
        print(f"bench faults: no row matches {args.only} (rows: {', '.join(r.name for r in ROWS)})", file=sys.stderr)
        return 2
    results = []
    for n, row in enumerate(tqdm(rows, desc="fault rows", unit="row")):
        results.append(run_row(row, Path(args.out) / f"{n:02d}", args.scenario, args.steps, args.planner))
    t = table(results)
    print(t)
    (Path(args.out) / "faults.md").write_text(t + "\n", encoding="utf-8")
    if args.plot:
        plot(results, Path(args.plot))
        print(f"plot: {args.plot}")
    return 0 if all(r.violations == 0 and r.returncode == 0 for r in results) else 1
