"""Transport faults: a fleet over two hosts, a real TCP fault proxy on the uplink.

Every row runs ``setfleet run --hosts FILE`` with two hosts on 127.0.0.1: ``ground``
(the supervisor, the world, the recorder, UAVs 0 and 2) and ``air`` (UAV 1), whose
router reaches the ground's only through a :class:`~setfleet.tools.bench.proxy.FaultProxy`.
At step ``at`` the row's fault is applied to that link (latency and bandwidth rows
from the start), and the run is audited. Figures: the recovery time (from the fault
to the first step that needs the link at which the world serves UAV 1 again: two steps
after the last one seen served when the fault hit, as the next may still be served from
messages already across), the steps completed, the
messages lost on the wire (published, never recorded) against the messages lost from
the log (in the in-process run of the same scenario, not in this one), violations,
and the exit ("ok", or the supervisor's error).
"""

from __future__ import annotations

import json
import os
import re
import signal
import statistics
import subprocess
import sys
import threading
import time
from dataclasses import asdict, dataclass
from pathlib import Path

import zenoh

from setfleet.protocol.net import LOOPBACK, free_port
from setfleet.protocol.scenario import load_scenario, with_overrides
from setfleet.tools.bench.proxy import FaultProxy
from setfleet.tools.bench import at_least
from setfleet.tools.runlog.audit import audit
from setfleet.tools.runlog.logdiff import contents

AIR_UAVS = (1,)


@dataclass(frozen=True)
class NetRow:
    name: str
    kind: str  # none | latency | bandwidth | stall | reset | router-kill
    value: float | None = None  # seconds of latency or stall (None: for ever), bytes/s
    restarts: int | None = None  # --router-restarts
    expect_ok: bool = True
    realtime: bool = False  # --realtime --time-scale 0.25: deadlines instead of barriers


ROWS: tuple[NetRow, ...] = (
    NetRow("none", "none"),
    NetRow("latency 50 ms", "latency", 0.05),
    NetRow("bandwidth 1 MB/s", "bandwidth", 1_000_000),
    NetRow("stall 2 s", "stall", 2.0),
    NetRow("realtime, stall 2 s", "stall", 2.0, realtime=True),
    NetRow("stall 8 s (past the 5 s lease)", "stall", 8.0),
    NetRow("reset", "reset"),
    NetRow("router killed, restarted", "router-kill"),
    NetRow("router killed for good", "router-kill", restarts=0, expect_ok=False),
    NetRow("link down for good", "stall", None, expect_ok=False),
)


@dataclass
class NetResult:
    fault: str
    exit: str
    violations: int
    checks: int
    steps_completed: int
    recovery_s: float | None
    lost_on_wire: int
    lost_from_log: int
    wall_s: float
    stop_s: float | None  # after the fault, for a run that ends with an error: until it ended
    stale_fused: int = 0  # estimates fused late (links "delayed"), in realtime: the deadlines missed
    same_log: bool = False  # every message of the log as in the in-process run, and no other


def hosts_file(path: Path, ground_port: int, air_port: int, uplink: str) -> Path:
    path.write_text(
        f'[[host]]\nname = "ground"\nrouter = "tcp/{LOOPBACK}:{ground_port}"\nuavs = [0, 2]\n\n'
        f'[[host]]\nname = "air"\nrouter = "tcp/{LOOPBACK}:{air_port}"\nuplink = "{uplink}"\nuavs = [1]\n',
        encoding="utf-8")
    return path


class Served:
    """The UAVs the world serves at each step, seen live on world/truth at the ground."""

    def __init__(self, session, run_id: str):
        self.steps: list[tuple[float, int, set[int]]] = []
        self.cond = threading.Condition()
        self.sub = session.declare_subscriber(f"setfleet/{run_id}/world/truth", self._on)

    def _on(self, sample) -> None:
        d = json.loads(bytes(sample.payload))
        with self.cond:
            self.steps.append((time.monotonic(), d["step"], {u["id"] for u in d["uavs"]}))
            self.cond.notify_all()

    def wait_step(self, k: int, proc: subprocess.Popen, timeout: float) -> bool:
        deadline = time.monotonic() + timeout
        with self.cond:
            while not self.steps or self.steps[-1][1] < k:
                if proc.poll() is not None or time.monotonic() > deadline:
                    return False
                self.cond.wait(0.2)
        return True

    def last_step(self) -> int:
        with self.cond:
            return self.steps[-1][1] if self.steps else -1

    def recovery_after(self, t: float, k: int) -> float | None:
        """Seconds from ``t`` to the first step after ``k`` served with UAV 1."""
        with self.cond:
            for at, step, uavs in self.steps:
                if at > t and step > k and set(AIR_UAVS) <= uavs:
                    return at - t
        return None


def reference(scenario_path: Path, out: Path) -> dict:
    r = subprocess.run([sys.executable, "-m", "setfleet.tools.cli", "run", str(scenario_path), "--out", str(out), "--quiet",
                        "--no-rrd", "--executor", "inprocess"], capture_output=True, text=True)
    if r.returncode != 0:
        raise RuntimeError(f"the in-process reference failed: {r.stderr}")
    return contents(out / "log.mcap")


def run_row(row: NetRow, out: Path, ref: dict | None = None, base: str = "paper-moving", steps: int = 40, at: int = 10,
            planner: str = "lawnmower", timeout: float = 300) -> NetResult:
    out.mkdir(parents=True, exist_ok=True)
    sc = with_overrides(load_scenario(base), steps=steps, **{"planner.kind": planner})
    scen = out / "scenario.in.toml"
    scen.write_text(sc.to_toml(), encoding="utf-8")
    if ref is None:
        ref = reference(scen, out / "inprocess")
    ground, air = free_port(), free_port()
    proxy = FaultProxy((LOOPBACK, ground)).start()
    if row.kind == "latency":
        proxy.latency_s = row.value
    elif row.kind == "bandwidth":
        proxy.rate_bps = row.value
    run_id = f"net-{os.getpid()}-{time.monotonic_ns()}"
    cmd = [sys.executable, "-m", "setfleet.tools.cli", "run", str(scen), "--out", str(out / "run"), "--quiet", "--no-rrd",
           "--hosts", str(hosts_file(out / "hosts.toml", ground, air, proxy.endpoint)), "--run-id", run_id]
    if row.restarts is not None:
        cmd += ["--router-restarts", str(row.restarts)]
    if row.realtime:
        cmd += ["--realtime", "--time-scale", "0.25"]
    t0 = time.monotonic()
    p = subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    conf = zenoh.Config()
    conf.insert_json5("mode", '"client"')
    conf.insert_json5("scouting/multicast/enabled", "false")
    conf.insert_json5("connect/endpoints", json.dumps([f"tcp/{LOOPBACK}:{ground}"]))
    conf.insert_json5("connect/timeout_ms", "-1")  # the ground router comes up with the run
    conf.insert_json5("connect/retry", '{"period_init_ms": 50, "period_max_ms": 200, "period_increase_factor": 2}')
    fault_at, recovery, stop_s = None, None, None
    try:
        with zenoh.open(conf) as session:
            served = Served(session, run_id)
            if row.kind not in ("none", "latency", "bandwidth") and served.wait_step(at, p, timeout):
                fault_at = time.monotonic()
                # The next step may still be served from UAV 1's messages already across
                # (the world's detections for it left before the fault): the step after
                # that is the first one that needs the link.
                needs_link = served.last_step() + 2
                if row.kind == "stall":
                    proxy.stall(row.value)
                elif row.kind == "reset":
                    proxy.reset()
                elif row.kind == "router-kill":
                    pids = json.loads((out / "run" / "pids.json").read_text())
                    os.kill(pids["router/air"], signal.SIGKILL)
            _, err = p.communicate(timeout=timeout)
            if fault_at is not None:
                recovery = served.recovery_after(fault_at, needs_link - 1)
                if p.returncode != 0:
                    stop_s = time.monotonic() - fault_at
    finally:
        if p.poll() is None:
            p.send_signal(signal.SIGINT)
            p.communicate(timeout=30)
        proxy.close()
    wall = time.monotonic() - t0
    log = out / "run" / "log.mcap"
    rep = audit(log)
    mine = contents(log) if log.exists() else {}
    summ = json.loads((out / "run" / "summary.json").read_text()) if (out / "run" / "summary.json").exists() else None
    published = sum(json.loads(f.read_text()).get("published", 0) for f in (out / "run" / "stats").glob("*.json"))
    recorded = sum(len(v) for v in mine.values())
    lost_log = sum(len(v) for k, v in ref.items() if k not in mine)
    exit_ = "ok" if p.returncode == 0 else (err.strip().splitlines() or [str(p.returncode)])[-1].removeprefix("setfleet run: ")
    if summ is None and p.returncode == 0:
        exit_ = "no summary"
    stale = sum(1 for (key, _), msgs in mine.items() if key.endswith("/fused") for m in msgs
                for link in m["links"] if link["status"] == "delayed")
    return NetResult(row.name, exit_, len(rep.violations), rep.checks, len({k for (key, k) in mine if key == "world/truth"}),
                     recovery, published - recorded, lost_log, wall, stop_s, stale, mine == ref)


def table(results: list[list[NetResult]]) -> str:
    """One line per row, medians (and ranges) over its repeats."""
    head = ("| fault | recovery s | steps completed | lost on the wire | lost from the log | stale sets fused | violations | exit |\n"
            "|---|---|---|---|---|---|---|---|")
    lines = [head]
    for reps in results:
        r0 = reps[0]
        rec = [r.recovery_s for r in reps if r.recovery_s is not None]
        rec_s = "-" if not rec else (f"{statistics.median(rec):.2f}" + (f" ({min(rec):.2f} - {max(rec):.2f})" if len(rec) > 1 else ""))
        stop = [r.stop_s for r in reps if r.stop_s is not None]
        # The ports differ from run to run: the table names the host alone.
        exits = sorted({re.sub(r" \(router [^)]*\)", "", re.sub(r" \(see [^)]*\)", "", r.exit)) for r in reps})
        ex = "; ".join(e if len(e) < 110 else e[:107] + "..." for e in exits)
        if stop:
            ex += f" (after {statistics.median(stop):.1f} s)"
        med = lambda f: statistics.median(f(r) for r in reps)  # noqa: E731
        lines.append(f"| {r0.fault} | {rec_s} | {med(lambda r: r.steps_completed):g} | {med(lambda r: r.lost_on_wire):g} | "
                     f"{med(lambda r: r.lost_from_log):g} | {med(lambda r: r.stale_fused):g} | {max(r.violations for r in reps)} of {med(lambda r: r.checks):g} | {ex} |")
    return "\n".join(lines)


def add_arguments(p) -> None:
    p.add_argument("--out", default="runs/bench-network", help="where the runs go")
    p.add_argument("--scenario", default="paper-moving")
    p.add_argument("--steps", type=at_least(2), default=60)
    p.add_argument("--at", type=at_least(1), default=15, help="the step at which the fault hits")
    p.add_argument("--planner", default="lawnmower")
    p.add_argument("--repeat", type=at_least(1), default=1, help="runs per row (the table gives medians and ranges)")
    p.add_argument("--only", action="append", help="run only the rows whose name contains this")
    p.add_argument("--json", metavar="FILE", help="write every run as a JSON list of objects")


def main(args) -> int:
    if args.at >= args.steps:
        print(f"bench network: --at {args.at} must come before the last step (--steps {args.steps})", file=sys.stderr)
        return 2
    rows = [r for r in ROWS if not args.only or any(o in r.name for o in args.only)]
    if not rows:
        print(f"bench network: no row matches {args.only}", file=sys.stderr)
        return 2
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    sc = with_overrides(load_scenario(args.scenario), steps=args.steps, **{"planner.kind": args.planner})
    (out / "scenario.in.toml").write_text(sc.to_toml(), encoding="utf-8")
    ref = reference(out / "scenario.in.toml", out / "inprocess")
    results = []
    for n, row in enumerate(rows):
        reps = [run_row(row, out / f"{n:02d}-{k}", ref, args.scenario, args.steps, args.at, args.planner)
                for k in range(args.repeat)]
        results.append(reps)
        print(f"{row.name}: " + ", ".join(f"{r.exit[:40]} in {r.wall_s:.1f} s" for r in reps), file=sys.stderr, flush=True)
    t = table(results)
    print(t)
    (out / "network.md").write_text(t + "\n", encoding="utf-8")
    if args.json:
        Path(args.json).write_text(json.dumps([asdict(r) for reps in results for r in reps], indent=1), encoding="utf-8")
    ok = all(r.violations == 0 and (r.exit == "ok") == row.expect_ok for row, reps in zip(rows, results) for r in reps)
    return 0 if ok else 1
