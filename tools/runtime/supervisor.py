"""``setfleet run``: the fleet as OS processes over Zenoh, launched and stopped in order.

A declarative list of processes (world, recorder, one per UAV, or one per group of
UAVs with ``--uavs-per-process``) and a small runner, in the manner of ros2 launch.
Children are spawned with subprocess before the supervisor opens its own Zenoh session
(never a fork after Zenoh is open), each in its own session so a Ctrl-C reaches the
supervisor alone, which then stops them in order: UAVs and world first, the recorder
last, escalating SIGINT, SIGTERM, SIGKILL. The world and the recorder are required:
their death ends the run with an error. A UAV's death is a fault the fleet survives. Kills and freezes of ``[faults]`` are carried out
here, when the UAV has published its fused sets of the step before.
"""

from __future__ import annotations

import contextlib
import json
import os
import queue
import re
import secrets
import signal
import subprocess
import sys
import threading
import time
from dataclasses import dataclass
from pathlib import Path

import zenoh

from setfleet.protocol import keys
from setfleet.protocol.errors import SetfleetError
from setfleet.protocol.net import free_port
from setfleet.protocol.zenoh_bus import CLOSE_S, RUN_KEY_ENV, STARTUP_TIMEOUT_S, ZenohOptions, close_within, session_config
from setfleet.tools.runtime.groups import uav_groups
from setfleet.tools.runtime.outcome import ProcessesResult, collect
from setfleet.tools.runtime.hosts import ROUTER_RESTARTS, HostPlan, HostWatch, router_argv, wait_listening
from setfleet.tools.runtime.progress import StepBar
from setfleet.protocol.scenario import Scenario

STALL_TIMEOUT_S = 30.0
# Before the first state the processes are still importing and linking up, all at once:
# 50 of them took 28.6 s to the first step on 2 slow cores, a second such run hit the
# stall timeout, and in a third three UAVs gave up waiting for a neighbour after their
# own 30 s and started without it, which made it another run. So each process waits for
# its peers 30 s plus this much a process spawned, and the supervisor as long again as
# its stall timeout until every UAV has stepped.
STARTUP_S_PER_PROCESS = 1.0
KILL_GRACE_S = 0.2  # between a UAV halting (or pausing) and its SIGKILL (or SIGSTOP)
_STEP = re.compile(rb'^\{"step":(\d{1,9}),')  # our encoders put the step first
ESCALATION_S = (3.0, 2.0)  # after SIGINT, after SIGTERM
RECORDER_FINISH_S = 120.0  # after the last step, for the recorder to empty its queue
ROUTER_UP_S = 10.0  # for a host's router to accept connections


def startup_timeout_s(processes: int) -> float:
    """How long each process of a fleet of ``processes`` waits for its peers."""
    return STARTUP_TIMEOUT_S + STARTUP_S_PER_PROCESS * processes


class SupervisorError(SetfleetError, RuntimeError):
    """The run failed; ``result`` is what the processes left (counters, exit codes), for a
    summary of the log they wrote."""

    def __init__(self, message: str, result: "ProcessesResult | None" = None):
        super().__init__(message)
        self.result = result


class _Abort(Exception):
    pass


def _write_pids(out: Path, procs: list) -> None:
    pids = {p.name: p.popen.pid for p in procs if p.popen is not None}
    (out / "pids.json").write_text(json.dumps(pids, indent=1), encoding="utf-8")


@dataclass
class Proc:
    name: str
    argv: list[str]
    required: bool
    popen: subprocess.Popen | None = None
    log_path: Path | None = None
    stopped: bool = False  # SIGSTOPped by a freeze
    killed: bool = False  # SIGKILLed by a fault
    stopped_outside: bool = False  # found stopped (SIGSTOP from outside) once the world was done, and killed
    host: str | None = None  # with --hosts: the host it runs on
    router: bool = False  # a host's Zenoh router (started first, stopped last)
    restarts: int = 0


def plan_processes(sc: Scenario, out: Path, run_id: str, args) -> tuple[list[Proc], ZenohOptions]:
    """The launch description, and the options of the supervisor's own session."""
    scen_path = out / "scenario.toml"
    scen_path.write_text(sc.to_toml(), encoding="utf-8")
    plan: HostPlan | None = getattr(args, "hosts", None)
    if plan is not None:
        return plan_hosts(sc, out, scen_path, run_id, args, plan)
    mode = getattr(args, "mode", None)
    user_connect = list(getattr(args, "connect", []) or [])
    config = getattr(args, "config", None)
    hub_listen = list(getattr(args, "listen", []) or [])
    client = mode == "client"
    if client:
        hub_listen = []
    elif not hub_listen:
        hub_listen = [f"tcp/127.0.0.1:{free_port()}"]
    connect = ([] if client else hub_listen[:1]) + user_connect

    groups = uav_groups(sc, getattr(args, "uavs_per_process", 1))
    wait_s = startup_timeout_s(2 + len(groups))

    def common(name: str, listen: list[str], conn: list[str]) -> list[str]:
        a = ["--scenario", str(scen_path), "--run-id", run_id, "--stats", str(out / "stats" / f"{name.replace('/', '-')}.json")]
        for e in listen:
            a += ["--listen", e]
        for e in conn:
            a += ["--connect", e]
        if config:
            a += ["--config", config]
        if mode:
            a += ["--mode", mode]
        if getattr(args, "realtime", False):
            a += ["--realtime", repr(sc.period_s * getattr(args, "time_scale", 1.0))]
        # Nobody starts before the supervisor's session is linked to it: the kills and
        # freezes it carries out hang on seeing every UAV's messages.
        return a + ["--require", "supervisor", "--startup-timeout", repr(wait_s)]

    py = sys.executable
    procs = [Proc("world", [py, "-m", "setfleet.world", *common("world", hub_listen, user_connect)], True)]
    rerun = (["--spawn"] if getattr(args, "spawn", False) else []) + (
        ["--rerun-connect", args.rerun_connect] if getattr(args, "rerun_connect", None) else [])
    # Without a live viewer the recorder only logs: recording.rrd is made from log.mcap
    # once the run is over (setfleet run does it), so drawing never slows the fleet.
    if not rerun or getattr(args, "no_rrd", False):
        rerun.append("--no-rrd")
    procs.append(Proc("recorder", [py, "-m", "setfleet.tools.runtime.recorder", "--out", str(out), "--until-stopped", *rerun,
                                   *common("recorder", [], connect)], True))
    for group in groups:
        if len(group) == 1:
            name = f"uav/{group[0]}"
            procs.append(Proc(name, [py, "-m", "setfleet.agents", "--uav", str(group[0]), *common(name, [], connect)], False))
            continue
        name = f"uavs/{group[0]}-{group[-1]}"
        ids = [a for i in group for a in ("--uav", str(i))]
        argv = common(name, [], connect)
        argv[argv.index("--stats") + 1] = str(out / "stats" / "{name}.json")  # one file per UAV
        procs.append(Proc(name, [py, "-m", "setfleet.agents", *ids, *argv], False))
    return procs, ZenohOptions([], connect, config, mode)


def plan_hosts(sc: Scenario, out: Path, scen_path: Path, run_id: str, args, plan: HostPlan) -> tuple[list[Proc], ZenohOptions]:
    """With --hosts: a router per host, first; every other process a client of its host's."""
    config = getattr(args, "config", None)
    py = sys.executable
    procs = [Proc(f"router/{h.name}", router_argv(plan, h, py), True, host=h.name, router=True) for h in plan.hosts]

    def common(name: str) -> list[str]:
        h = plan.host_of(name)
        a = ["--scenario", str(scen_path), "--run-id", run_id, "--stats", str(out / "stats" / f"{name.replace('/', '-')}.json"),
             "--mode", "client", "--connect", h.router]
        if config:
            a += ["--config", config]
        if getattr(args, "realtime", False):
            a += ["--realtime", repr(sc.period_s * getattr(args, "time_scale", 1.0))]
        return a + ["--require", "supervisor", "--startup-timeout", repr(startup_timeout_s(2 + len(plan.hosts) + sc.uavs.count))]

    procs.append(Proc("world", [py, "-m", "setfleet.world", *common("world")], True, host=plan.ground.name))
    procs.append(Proc("recorder", [py, "-m", "setfleet.tools.runtime.recorder", "--out", str(out), "--until-stopped", "--no-rrd",
                                   *common("recorder")], True, host=plan.ground.name))
    for i in range(sc.uavs.count):
        name = f"uav/{i}"
        procs.append(Proc(name, [py, "-m", "setfleet.agents", "--uav", str(i), *common(name)], False, host=plan.host_of(name).name))
    return procs, ZenohOptions([], [plan.ground.router], config, "client")


def _host_watch(plan: HostPlan, procs: list[Proc], out: Path, env: dict, args) -> HostWatch:
    def respawn(p: Proc) -> None:
        _spawn(p, out, env, append=True)
        _write_pids(out, procs)

    restarts = getattr(args, "router_restarts", None)
    return HostWatch(plan, procs, respawn, ROUTER_RESTARTS if restarts is None else restarts)


def _spawn(p: Proc, out: Path, env: dict, append: bool = False) -> None:
    p.log_path = out / "logs" / f"{p.name.replace('/', '-')}.log"
    with open(p.log_path, "ab" if append else "wb") as logf:
        p.popen = subprocess.Popen(p.argv, stdout=logf, stderr=subprocess.STDOUT, stdin=subprocess.DEVNULL,
                                   env=env, start_new_session=True)


@contextlib.contextmanager
def _interruptible():
    """SIGINT raises KeyboardInterrupt here, whatever this process inherited: Python
    leaves a SIGINT that was ignored at start-up ignored (a process started in the
    background, or by a parent that ignores it), and a run would then never stop on it."""
    if threading.current_thread() is not threading.main_thread():
        yield
        return
    before = signal.signal(signal.SIGINT, signal.default_int_handler)
    try:
        yield
    finally:
        signal.signal(signal.SIGINT, before)


def run_processes(sc: Scenario, out: Path, run_id: str, args) -> ProcessesResult:
    with _interruptible():
        return _run_processes(sc, out, run_id, args)


def _run_processes(sc: Scenario, out: Path, run_id: str, args) -> ProcessesResult:
    out = Path(out)
    (out / "logs").mkdir(parents=True, exist_ok=True)
    (out / "stats").mkdir(parents=True, exist_ok=True)
    for f in (out / "stats").glob("*.json"):
        f.unlink()
    procs, own = plan_processes(sc, out, run_id, args)
    env = dict(os.environ)
    # Handed to our children only; a key already in the environment is kept, so that a
    # process started by hand (or a test's fuzzer) can be made an insider on purpose.
    env[RUN_KEY_ENV] = os.environ.get(RUN_KEY_ENV) or secrets.token_hex(32)
    env.setdefault("PYTHONUNBUFFERED", "1")
    t0 = time.perf_counter()
    quiet = getattr(args, "quiet", False)
    plan: HostPlan | None = getattr(args, "hosts", None)
    error: str | None = None
    interrupted = False
    progress = Progress()
    try:
        # The routers first: a client session fails at once if its router is not there.
        for p in procs:
            if p.router:
                _spawn(p, out, env)
        for p in procs:
            if p.router and not wait_listening(plan.host(p.host).router, ROUTER_UP_S, lambda: p.popen.poll() is None):
                error = f"the router of {plan.host(p.host).describe()} did not come up; see {p.log_path}"
                raise _Abort
        for p in procs:
            if not p.router:
                _spawn(p, out, env)
        _write_pids(out, procs)
        error = _supervise(sc, run_id, procs, own, quiet, progress,
                           _host_watch(plan, procs, out, env, args) if plan else None)
    except _Abort:
        pass
    except KeyboardInterrupt:
        interrupted = True
    except zenoh.ZError as exc:
        error = f"the supervisor could not join the run over Zenoh ({exc}); check --connect/--config"

    finally:
        _shutdown(procs, interrupted or error is not None)
    wall = progress.wall_s(progress.last_step + 1) or (time.perf_counter() - t0)
    result = collect(out, procs, wall, (progress.first_at - t0) if progress.first_at else None,
                      stopped=interrupted or error is not None)
    if interrupted:
        raise KeyboardInterrupt
    if error:
        raise SupervisorError(error, result)
    return result


@dataclass
class Progress:
    """When the fleet's states went by: the stepping's wall time, for the realtime factor."""

    first_at: float | None = None  # perf_counter of the first state seen
    last_at: float | None = None
    first_step: int = 0
    last_step: int = 0

    def note(self, k: int, now: float) -> None:
        if self.first_at is None:
            self.first_at, self.first_step = now, k
        if k >= self.last_step:
            self.last_at, self.last_step = now, k

    def wall_s(self, steps: int) -> float | None:
        """Seconds per step over what was seen, times the steps of the run."""
        if self.first_at is None or self.last_step <= self.first_step:
            return None
        return (self.last_at - self.first_at) / (self.last_step - self.first_step) * steps


def _supervise(sc: Scenario, run_id: str, procs: list[Proc], own: ZenohOptions, quiet: bool, progress: Progress,
               hosts: HostWatch | None = None) -> str | None:
    by_name = {p.name: p for p in procs}
    kills = {k.uav: k.at_step for k in sc.faults.kills}
    freezes = {f.uav: f for f in sc.faults.freezes}
    thawed: set[int] = set()
    steps_seen: dict[int, int] = {}
    q: queue.Queue = queue.Queue()
    last_progress = time.monotonic()
    kill_due: dict[int, float] = {}  # uav -> when to SIGKILL it (it has halted)
    stop_due: dict[int, float] = {}  # uav -> when to SIGSTOP it (it has paused)
    # Our own session opens only now, after every child is spawned.
    with _closing(zenoh.open(session_config(own))) as session, StepBar(sc.steps, enabled=not quiet) as bar:
        # States are small and say where each UAV is; a kill needs to see the fused
        # sets of the step before, so only those UAVs' fused keys are taken too.
        def enqueue(sample) -> None:
            q.put((str(sample.key_expr), bytes(sample.payload.to_bytes()[:48])))

        subs = [session.declare_subscriber(keys.full(run_id, "uav/*/state"), enqueue)]
        subs += [session.declare_subscriber(keys.full(run_id, keys.fused(u)), enqueue) for u in kills]
        # A kill at step 0 lands once the UAV is up (it halts before its first state), so
        # that the others' start-up barrier sees it come and go rather than wait for it.
        def on_alive(sample) -> None:
            name = keys.relative(run_id, str(sample.key_expr)) or ""
            if sample.kind == zenoh.SampleKind.PUT and name.startswith("alive/uav/"):
                q.put((keys.full(run_id, name[len("alive/"):] + "/up"), b""))

        subs.append(session.liveliness().declare_subscriber(keys.full(run_id, "alive/uav/*"), on_alive, history=True))
        if hosts is not None:
            def on_token(sample) -> None:
                name = keys.relative(run_id, str(sample.key_expr)) or ""
                if name.startswith("alive/"):
                    hosts.on_token(name[len("alive/"):], sample.kind == zenoh.SampleKind.PUT)

            subs.append(session.liveliness().declare_subscriber(keys.full(run_id, "alive/**"), on_token, history=True))
        # The supervisor's liveliness, held while it runs: a recorder that outlives it stops by itself.
        subs.append(session.liveliness().declare_token(keys.full(run_id, keys.alive("supervisor"))))
        while True:
            try:
                key, head = q.get(timeout=0.1)
            except queue.Empty:
                key, head = None, b""
            rest = keys.relative(run_id, key) if key is not None else None
            if rest and rest.endswith("/up"):
                uav = int(rest.split("/")[1])
                if kills.get(uav) == 0:
                    kill_due.setdefault(uav, time.monotonic() + KILL_GRACE_S)
                rest = None
            try:
                kind, uav = keys.parse(rest) if rest else (None, None)
            except ValueError:  # a stranger's key: the receivers count it, we ignore it
                kind, uav = None, None
            m = _STEP.match(head)
            k = int(m.group(1)) if m else None
            if k is None or uav is None or not 0 <= uav < sc.uavs.count:
                kind = None  # not ours to judge; the receivers reject it
            if kind == "fused" and kills.get(uav) == k + 1:
                # The UAV has halted; its last sets may still be on their way to the
                # others, so the kill lands a moment later.
                kill_due[uav] = time.monotonic() + KILL_GRACE_S
            elif kind == "state":
                steps_seen[uav] = max(steps_seen.get(uav, -1), k)
                progress.note(k, time.perf_counter())
                last_progress = time.monotonic()
                bar.update(max(steps_seen.values()) - 1)
                # A freeze lands once the UAV's state for the step is out (it has paused
                # itself there), so that nothing it published is lost in a stopped queue.
                f = freezes.get(uav)
                p = by_name[f"uav/{uav}"] if f is not None else None  # a UAV's own process (uav_groups)
                if f is not None and k == f.at_step and not p.stopped and uav not in thawed and uav not in stop_due:
                    stop_due[uav] = time.monotonic() + KILL_GRACE_S
                for j, f in freezes.items():
                    p = by_name[f"uav/{j}"]
                    if p.stopped and max(steps_seen.values()) >= f.at_step + f.steps:
                        _signal(p, signal.SIGCONT)
                        p.stopped = False
                        thawed.add(j)
            for uav, due in list(kill_due.items()):
                if time.monotonic() >= due:
                    _kill(by_name[f"uav/{uav}"])
                    del kill_due[uav]
            for uav, due in list(stop_due.items()):
                if time.monotonic() >= due:
                    _signal(by_name[f"uav/{uav}"], signal.SIGSTOP)
                    by_name[f"uav/{uav}"].stopped = True
                    del stop_due[uav]
            for p in procs:
                rc = p.popen.poll()
                if rc is not None and p.required and rc != 0 and not p.router:
                    return f"{p.name} exited with status {rc} before the run ended; see {p.log_path}"
            world = by_name.get("world")
            if world is not None and world.popen is not None and world.popen.poll() is not None:
                _end_stopped(procs)
            fleet_done = all(p.popen.poll() is not None for p in procs if p.name != "recorder" and not p.router)
            if hosts is not None and (err := hosts.check(steps_seen, sc.steps - 1, finished=fleet_done)):
                return err
            if fleet_done:
                # Everyone who publishes is gone (and lingered to flush): the recorder
                # is stopped by _shutdown, in order, with what is in its queue.
                bar.update(sc.steps - 1)
                return None
            # Until every UAV has stepped, one may still be waiting for its peers.
            everyone = sc.uavs.count - sum(1 for at in kills.values() if at == 0)
            limit = STALL_TIMEOUT_S + (0.0 if len(steps_seen) >= everyone else startup_timeout_s(len(procs)))
            if time.monotonic() - last_progress > limit and not any(p.stopped for p in procs):
                seen = ", ".join(f"uav {u} at {k}" for u, k in sorted(steps_seen.items())) or "nothing"
                return f"no progress for {limit:.0f} s (states seen: {seen}); see the logs in {procs[0].log_path.parent}"


@contextlib.contextmanager
def _closing(session):
    """The supervisor's session, closed within CLOSE_S even behind a dead link."""
    try:
        yield session
    finally:
        close_within(session, CLOSE_S)


def _signal(p: Proc, sig: int) -> None:
    if p.popen is not None and p.popen.poll() is None:
        try:
            os.kill(p.popen.pid, sig)
        except ProcessLookupError:
            pass


def _kill(p: Proc) -> None:
    _signal(p, signal.SIGKILL)
    p.killed = True


def _end_stopped(procs: list[Proc]) -> None:
    """The world is done: a UAV process that someone stopped (SIGSTOP, not a freeze of the
    scenario) will never exit, and the fleet went on without it. It is killed and named
    (``stopped_outside``), so that the run ends with the log it has, not after the stall
    timeout with an error."""
    for p in procs:
        if p.popen is not None and p.popen.poll() is None and not (p.required or p.router or p.stopped) and _state(p.popen.pid) == "T":
            p.stopped_outside = True
            _signal(p, signal.SIGKILL)
            p.popen.wait()


def _state(pid: int) -> str | None:
    """A process's state letter (``T``: stopped by a signal), from /proc; None elsewhere."""
    try:
        with open(f"/proc/{pid}/stat", "rb") as f:
            stat = f.read()
    except OSError:
        return None
    return stat[stat.rindex(b")") + 2 : stat.rindex(b")") + 3].decode()


def _shutdown(procs: list[Proc], interrupted: bool = False) -> None:
    """Stop whatever still runs: the fleet first, the recorder last, so it logs all.

    At the end of a run the recorder may still be working through its queue (it draws
    the Rerun recording as it goes): it is given the time it needs. After a Ctrl-C or an
    error, the escalation is quick: a second signal makes it finish at once.
    """
    fleet = [p for p in procs if p.name != "recorder" and not p.router]
    recorder = [p for p in procs if p.name == "recorder"]
    routers = [p for p in procs if p.router]  # last: the others leave over them
    for group in (fleet, recorder, routers):
        for p in group:
            if p.stopped and p.popen is not None:
                _signal(p, signal.SIGCONT)
                p.stopped = False
        first = RECORDER_FINISH_S if (group is recorder and not interrupted) else ESCALATION_S[0]
        for sig, wait in ((signal.SIGINT, first), (signal.SIGTERM, ESCALATION_S[1]), (signal.SIGKILL, 5.0)):
            alive = [p for p in group if p.popen is not None and p.popen.poll() is None]
            if not alive:
                break
            for p in alive:
                _signal(p, sig)
            deadline = time.monotonic() + wait
            for p in alive:
                try:
                    p.popen.wait(timeout=max(0.0, deadline - time.monotonic()))
                except subprocess.TimeoutExpired:
                    pass
