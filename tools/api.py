"""The public Python API of setfleet: load a scenario, run it, read the result (docs/api.md).

::

    from setfleet.tools import api

    sc = api.load_scenario("paper-static", steps=20, **{"planner.kind": "lawnmower"})
    res = api.run(sc, "runs/demo", executor="inprocess")   # or executor="processes"
    res.summary["all_detected_step"], res.log_path, res.series()["phi"]

``setfleet run`` is this function with a progress bar and a table. A planner of your own
runs with ``planner.kind = "my_module:MyPlanner"`` (see
:mod:`setfleet.agents.planners.plugins`); every error setfleet raises on purpose is a
:class:`SetfleetError`, a wrong scenario a :class:`ScenarioError`.
"""

from __future__ import annotations

import argparse
import json
import secrets
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Sequence

from setfleet.agents.planners.base import Plan, PlanContext, Planner, rollout
from setfleet.agents.planners.plugins import check_planner
from setfleet.protocol.errors import ProtocolError, SetfleetError
from setfleet.protocol.scenario import Scenario, ScenarioError, builtin_names, with_overrides
from setfleet.protocol.scenario import load_scenario as _load
from setfleet.tools.runlog import summary as S
from setfleet.tools.runlog.audit import audit
from setfleet.tools.runlog.mcaplog import iter_messages
from setfleet.tools.runtime.hosts import HostPlan, HostsError
from setfleet.tools.runtime.hosts import resolve as resolve_hosts
from setfleet.tools.runtime.progress import StepBar
from setfleet.tools.runtime.groups import LaunchError, uav_groups
from setfleet.tools.runtime.supervisor import SupervisorError

__all__ = [
    "HostPlan", "HostsError", "LaunchError", "Plan", "PlanContext", "Planner", "ProtocolError", "RunResult", "Scenario", "ScenarioError", "SetfleetError",
    "SupervisorError", "builtin_names", "load_scenario", "rollout", "run",
]

EXECUTORS = ("inprocess", "processes")


def load_scenario(spec: str | Path, **overrides: Any) -> Scenario:
    """A built-in name or a TOML file, with dotted keys overridden (``steps=20``,
    ``**{"planner.kind": "lawnmower"}``); raises :class:`ScenarioError` if it cannot run."""
    sc = _load(spec)
    return with_overrides(sc, **overrides) if overrides else sc


def _processes_extra(res) -> dict:
    """What a processes run adds to its summary."""
    return {"executor": "processes", "messages_published": res.published, "messages_recorded": res.recorded,
            "rejected": res.rejected, "geometry_repairs": res.repairs, "planner_errors": res.planner_errors,
            "unauthenticated": res.unauthenticated, "startup_s": res.startup_s, "exit_codes": res.exit_codes,
            "stopped_on_error": res.stopped_on_error, "died": res.died,
            "stopped_outside": res.stopped_outside}


@dataclass
class RunResult:
    """What a run left: its folder, log, summary and (unless ``rrd=False``) recording."""

    scenario: Scenario
    out: Path
    run_id: str
    summary: dict
    ok: bool  # the audit found no violation and no breach of the contract

    @property
    def log_path(self) -> Path:
        return self.out / "log.mcap"

    @property
    def summary_path(self) -> Path:
        return self.out / "summary.json"

    @property
    def rrd_path(self) -> Path | None:
        p = self.out / "recording.rrd"
        return p if p.exists() else None

    def series(self) -> dict[str, list]:
        """Per-step series, index k is step k: ``phi`` (the fleet's Phi_k, eq 5),
        ``undetected_area`` (the fleet's mean area of Zbar_k), ``detected`` (targets some
        UAV has detected by step k), and ``phi_uav`` (uav -> that UAV's published Phi_k,
        None where it published none), the last read from the log."""
        steps = len(self.summary["phi"])
        first = [int(k) for k in self.summary.get("first_detected", {}).values()]
        per_uav: dict[int, list[float | None]] = {i: [None] * steps for i in range(self.scenario.uavs.count)}
        for m in iter_messages(self.log_path):
            if m.kind == "fused":
                d = json.loads(m.data)
                if 0 <= d["step"] < steps and d["uav"] in per_uav:
                    per_uav[d["uav"]][d["step"]] = d["phi"]
        return {
            "phi": list(self.summary["phi"]),
            "undetected_area": list(self.summary["undetected_area"]),
            "detected": [sum(1 for f in first if f <= k) for k in range(steps)],
            "phi_uav": per_uav,
        }


def run(scenario: Scenario, out: str | Path | None = None, *, executor: str = "inprocess", run_id: str | None = None,
        rrd: bool = True, progress: bool = False, realtime: bool = False, time_scale: float = 1.0,
        spawn: bool = False, rerun_connect: str | None = None, listen: Sequence[str] = (),
        connect: Sequence[str] = (), config: str | None = None, mode: str | None = None,
        hosts: "int | str | HostPlan | None" = None, router_restarts: int | None = None,
        uavs_per_process: int | str = 1, share_fusions: bool = True) -> RunResult:
    """Run ``scenario`` into ``out`` (default ``runs/<name>``) and audit its log.

    ``executor``: ``"inprocess"`` (every actor in this process, deterministic) or
    ``"processes"`` (one OS process each, over Zenoh on 127.0.0.1). ``rrd``: draw
    ``recording.rrd`` from the log after the run. ``spawn`` / ``rerun_connect``: stream
    to a Rerun viewer as the run goes. ``realtime``, ``time_scale`` and the Zenoh
    options (``listen``, ``connect``, ``config``, ``mode``) are those of ``setfleet run``
    and need ``executor="processes"``. ``hosts``: spread the fleet over hosts, each
    behind its own Zenoh router (a number of hosts on 127.0.0.1, a hosts file, or a
    :class:`HostPlan`; see :mod:`setfleet.tools.runtime.hosts`), ``router_restarts``
    how many times a router that dies is started again. ``uavs_per_process``: UAVs
    hosted by each UAV process (default 1; more, or ``"auto"``, for large fleets on few
    cores, see :func:`setfleet.tools.runtime.groups.uav_groups`). ``share_fusions``
    (in-process): the UAVs compute each fusion they share once (:mod:`setfleet.agents.memo`;
    False: each its own, as a process of one UAV does; the same run). Raises :class:`ScenarioError` before anything
    starts if the scenario's planner cannot be built, :class:`SupervisorError` if the
    fleet fails.
    """
    if executor not in EXECUTORS:
        raise ValueError(f"executor must be one of {', '.join(EXECUTORS)}, got {executor!r}")
    if realtime and executor == "inprocess":
        raise ValueError("realtime needs executor='processes' (in-process runs are lockstep)")
    if time_scale <= 0:
        raise ValueError("time_scale must be > 0")
    if not share_fusions and executor != "inprocess":
        raise ValueError("share_fusions=False is for executor='inprocess' (a process of one UAV fuses alone)")
    if hosts is not None:
        if executor != "processes":
            raise HostsError("hosts need executor='processes' (in-process runs have no network)")
        if listen or connect or mode:
            raise HostsError("hosts lay out every endpoint themselves: no listen, connect or mode with them")
        if not isinstance(hosts, HostPlan):
            hosts = resolve_hosts(hosts, scenario.uavs.count)
    if uavs_per_process != 1:
        if executor != "processes":
            raise LaunchError("uavs_per_process needs executor='processes' (in-process, every actor shares one process)")
        uav_groups(scenario, uavs_per_process, hosts is not None)  # a clear error before anything starts
    check_planner(scenario)
    out = Path(out or f"runs/{scenario.name}")
    out.mkdir(parents=True, exist_ok=True)
    run_id = run_id or f"{scenario.name}-{secrets.token_hex(4)}"
    # With a viewer attached the recording is drawn as the run goes; else it is made
    # from log.mcap after the run, off the fleet's clock (the same messages either way).
    live = bool(spawn or rerun_connect)
    if executor == "inprocess":
        from setfleet.tools.runtime.inprocess import run_inprocess
        from setfleet.tools.viewer.rerun_map import open_recording

        mapper = None
        if live:
            mapper = open_recording(scenario, rrd=out / "recording.rrd" if rrd else None, recording_id=run_id,
                                    spawn=spawn, connect=rerun_connect, offline=False)
        try:
            with StepBar(scenario.steps, enabled=progress) as bar:
                res = run_inprocess(scenario, out, run_id, on_step=bar.update, tap=mapper.on_message if mapper else None,
                                    share_fusions=share_fusions)
        finally:
            if mapper is not None:
                mapper.close()
        extra = {"executor": "inprocess", "messages_published": res.published, "messages_recorded": res.recorded,
                 "rejected": res.rejected, "geometry_repairs": res.repairs, "planner_errors": res.planner_errors}
        wall = res.wall_s
    else:
        from setfleet.tools.runtime.supervisor import run_processes

        opts = argparse.Namespace(mode=mode, connect=list(connect), config=config, listen=list(listen),
                                  realtime=realtime, time_scale=time_scale, spawn=spawn, rerun_connect=rerun_connect,
                                  no_rrd=not rrd, quiet=not progress, hosts=hosts, router_restarts=router_restarts,
                                  uavs_per_process=uavs_per_process)
        try:
            res = run_processes(scenario, out, run_id, opts)
        except SupervisorError as exc:
            # The log of a failed run is still whole (the recorder finishes it last): its
            # audit and the failure go to summary.json, so that nothing of the run is lost.
            if exc.result is not None and (out / "log.mcap").exists():
                S.write(out, S.build(audit(out / "log.mcap"), run_id, exc.result.wall_s, scenario.period_s,
                                     **_processes_extra(exc.result), error=str(exc)))
            raise
        extra = _processes_extra(res)
        wall = res.wall_s
    rep = audit(out / "log.mcap")
    summ = S.build(rep, run_id, wall, scenario.period_s, **extra)
    S.write(out, summ)
    path = out / "recording.rrd"
    if not live and rrd:
        from setfleet.tools.viewer.rerun_map import log_to_rrd

        with StepBar(scenario.steps, enabled=progress, desc="recording.rrd") as bar:
            log_to_rrd(out / "log.mcap", path, on_step=bar.update)
    elif not rrd and path.exists():
        path.unlink()  # a recording of an earlier run in this folder would not be of this one
    return RunResult(scenario, out, run_id, summ, rep.ok)
