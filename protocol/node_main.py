"""The shell every process shares: flags, a Zenoh bus for one actor, a stats file.

``python -m setfleet.world``, ``python -m setfleet.agents --uav I`` and
``python -m setfleet.tools.runtime.recorder`` all come through :func:`main`: they take
``--scenario`` (a built-in name or a TOML file), ``--run-id`` and the Zenoh flags
``--listen --connect --config``, and write their counters to ``--stats FILE`` (JSON)
when they end. A process that hosts several actors (``--uav`` more than once) writes
one file per actor: FILE holds ``{name}``, which becomes the actor's name with ``-``
for ``/``.
"""

from __future__ import annotations

import argparse
import json
import logging
import os
import resource
import sys
import time
from pathlib import Path
from typing import Callable, Sequence

from setfleet.protocol.bus import Actor
from setfleet.protocol.net import add_zenoh_flags
from setfleet.protocol.zenoh_bus import ZenohBus, ZenohOptions, run_key
from setfleet.protocol.scenario import Scenario, ScenarioError, load_scenario


def peak_rss_mb() -> float:
    """This process's peak resident memory, in MB. From /proc (VmHWM) where there is
    one: Linux carries ru_maxrss over exec, so a process spawned by a larger one (a
    UAV by the supervisor) would report the supervisor's size as its own."""
    try:
        with open("/proc/self/status", "rb") as f:
            for line in f:
                if line.startswith(b"VmHWM:"):
                    return int(line.split()[1]) / 1024  # kB
    except (OSError, ValueError, IndexError):
        pass
    return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024


def add_common_flags(p: argparse.ArgumentParser) -> None:
    p.add_argument("--scenario", required=True, help="a built-in scenario name or a TOML file")
    p.add_argument("--run-id", required=True, help="keys are setfleet/<ID>/...")
    add_zenoh_flags(p)
    p.add_argument("--stats", metavar="FILE", help="write counters here as JSON at the end")
    p.add_argument("--startup-timeout", type=float, default=30.0, help="seconds to wait for the peers")
    p.add_argument("--require", action="append", default=[], metavar="NAME",
                   help="also wait for this process's liveliness token before starting (the supervisor uses it)")
    p.add_argument("--realtime", type=float, metavar="WALL_PERIOD_S",
                   help="realtime mode: a step every WALL_PERIOD_S seconds, deadlines instead of barriers")
    p.add_argument("-v", "--verbose", action="store_true")


def main(prog: str, make_actor: Callable[[Scenario, argparse.Namespace], Actor | Sequence[Actor]],
         extra_flags: Callable[[argparse.ArgumentParser], None] | None = None,
         finish: Callable[[Actor], None] | None = None, argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog=prog)
    add_common_flags(ap)
    if extra_flags:
        extra_flags(ap)
    args = ap.parse_args(argv)
    logging.basicConfig(level=logging.INFO if args.verbose else logging.WARNING,
                        format=f"%(asctime)s {prog} %(levelname)s: %(message)s")
    try:
        scenario = load_scenario(args.scenario)
    except ScenarioError as exc:
        print(f"{prog}: {exc}", file=sys.stderr)
        return 2
    try:
        made = make_actor(scenario, args)  # a plugin planner that does not import, say
    except ScenarioError as exc:
        print(f"{prog}: {exc}", file=sys.stderr)
        return 2
    actors = list(made) if isinstance(made, (list, tuple)) else [made]
    if args.stats and len(actors) > 1 and "{name}" not in args.stats:
        print(f"{prog}: --stats must hold {{name}} when a process hosts several actors", file=sys.stderr)
        return 2
    opts = ZenohOptions(args.listen, args.connect, args.config, args.mode)
    bus = ZenohBus(actors, args.run_id, opts, run_key(), args.startup_timeout, extra_required=args.require)
    bus.install_signal_handlers()
    t0 = time.monotonic()
    try:
        bus.run()
    finally:
        for actor in actors:
            if finish is not None:
                finish(actor)
            if args.stats:
                stats = {
                    "name": actor.name,
                    "published": actor.published,
                    "rejected": dict(actor.rejected),
                    # A process's own counts go with its first actor, once.
                    "unauthenticated": bus.unauthenticated if actor is actors[0] else 0,
                    "done": actor.done,
                    "stopped_on_error": actor.name in bus.failed_actors,
                    "wall_s": time.monotonic() - t0,
                    "startup_s": (bus.started_at - t0) if bus.started_at else None,
                    "max_rss_mb": peak_rss_mb(),
                    "process_actors": len(actors),
                    **getattr(actor, "stats", lambda: {})(),
                }
                if actor is not actors[0]:
                    stats.pop("repairs", None)  # the process's GEOS repairs, counted once
                Path(args.stats.replace("{name}", actor.name.replace("/", "-"))).write_text(json.dumps(stats), encoding="utf-8")
    done = all(a.done or getattr(a, "until_stopped", False) for a in actors)
    rc = 1 if bus.failed else 0 if done else 130  # 130: stopped before the end
    if not bus.closed_cleanly:
        # Zenoh's threads are still blocked behind a dead link: leave without them.
        logging.warning("%s: the Zenoh session did not close in time; leaving anyway", prog)
        sys.stdout.flush()
        sys.stderr.flush()
        os._exit(rc)
    return rc
