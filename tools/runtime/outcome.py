"""What a run of processes left (``setfleet run``): its processes' stats files and exit
codes, gathered once they are all gone into a :class:`ProcessesResult`, from which the
summary is written. ``procs`` are the supervisor's :class:`~setfleet.tools.runtime.supervisor.Proc`."""

from __future__ import annotations

import json
from collections import Counter
from dataclasses import dataclass, field
from pathlib import Path


@dataclass
class ProcessesResult:
    wall_s: float
    startup_s: float | None
    published: int
    recorded: int
    rejected: dict[str, int]
    exit_codes: dict[str, int | None]
    unauthenticated: int = 0
    stats: dict[str, dict] = field(default_factory=dict)
    repairs: dict[str, int] = field(default_factory=dict)  # GEOS results redone, by operation
    planner_errors: dict[str, dict] = field(default_factory=dict)  # UAV -> {count, first}: steps it held its heading
    stopped_on_error: list[str] = field(default_factory=list)  # actors that raised and stopped (Actor.stops_on_error)
    died: dict[str, int] = field(default_factory=dict)  # UAV processes that ended badly on their own: name -> exit code
    stopped_outside: list[str] = field(default_factory=list)  # UAV processes stopped from outside, killed once the world was done


def actors_of(process: str) -> set[str]:
    """The actors of a process by its name: ``uav/3`` itself, ``uavs/0-5`` six UAVs."""
    if process.startswith("uavs/"):
        first, last = (int(x) for x in process[len("uavs/"):].split("-"))
        return {f"uav/{i}" for i in range(first, last + 1)}
    return {process}


def collect(out: Path, procs: list, wall: float, startup: float | None, stopped: bool = False) -> ProcessesResult:
    """What the processes left. ``died``: a UAV process that ended with a failure status
    when nothing told it to (not the fault plan's kill, not the stop of a failed or
    interrupted run, not after one of its UAVs stopped on its own error, which
    ``stopped_on_error`` names): killed from outside, out of memory, a crash of the
    interpreter. The fleet went on without it, as after a kill, and the run says so."""
    stats = {}
    for f in sorted((out / "stats").glob("*.json")):
        try:
            stats[f.stem] = json.loads(f.read_text(encoding="utf-8"))
        except (OSError, json.JSONDecodeError):
            continue
    rejected: Counter[str] = Counter()
    repairs: Counter[str] = Counter()
    for s in stats.values():
        rejected.update(s.get("rejected", {}))
        repairs.update(s.get("repairs", {}))
    stopped_on_error = sorted(s.get("name", name) for name, s in stats.items() if s.get("stopped_on_error"))
    died = {} if stopped else {
        p.name: p.popen.returncode for p in procs
        if p.popen is not None and p.popen.returncode not in (0, None) and not (p.required or p.router or p.killed)
        and not p.stopped_outside and not (actors_of(p.name) & set(stopped_on_error))
    }
    return ProcessesResult(
        wall_s=wall,
        startup_s=startup,
        published=sum(s.get("published", 0) for s in stats.values()),
        recorded=stats.get("recorder", {}).get("recorded", 0),
        rejected=dict(rejected),
        repairs=dict(repairs),
        exit_codes={p.name: p.popen.returncode for p in procs if p.popen is not None},
        unauthenticated=sum(s.get("unauthenticated", 0) for s in stats.values()),
        stats=stats,
        planner_errors={name.split("-", 1)[1]: {"count": s["planner_errors"], "first": s.get("planner_first_error")}
                        for name, s in stats.items() if name.startswith("uav-") and s.get("planner_errors")},
        stopped_on_error=stopped_on_error,
        died=died,
        stopped_outside=sorted(p.name for p in procs if p.stopped_outside),
    )
