"""The ``setfleet`` command: run, check, salvage, replay, bench, scenarios."""

from __future__ import annotations

import argparse
import logging
import secrets
import sys
from pathlib import Path

from setfleet.protocol.net import add_zenoh_flags
from setfleet.protocol.scenario import CRITERIA, PLANNERS, ScenarioError, builtin_names, load_scenario, with_overrides
from setfleet.tools.runtime.outcome import actors_of


def _scenario_from_args(args) -> "Scenario":  # noqa: F821
    sc = load_scenario(args.scenario)
    return with_overrides(
        sc,
        **{
            "planner.kind": args.planner,
            "planner.criterion": getattr(args, "criterion", None),
            "seed": args.seed,
            "steps": args.steps,
        },
    )


def _per_process(text: str) -> int | str:
    if text == "auto":
        return text
    try:
        return int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"'auto' or a number of UAVs, got {text!r}") from None


def add_run_flags(p: argparse.ArgumentParser) -> None:
    """The Zenoh flags of every process, which ``setfleet run`` passes on, and the run id."""
    add_zenoh_flags(p)
    p.add_argument("--run-id", metavar="ID", help="the run id: keys are setfleet/<ID>/... (default: random)")
    p.add_argument("--hosts", metavar="N|FILE",
                   help="spread the fleet over N hosts on 127.0.0.1, or the hosts of a TOML file, each behind its "
                        "own Zenoh router (docs/hosts.md)")
    p.add_argument("--uavs-per-process", type=_per_process, default=1, metavar="K|auto",
                   help="host K UAVs in each UAV process (default 1; auto: two UAV processes a core; for fleets "
                        "larger than the cores, README: Speed)")
    p.add_argument("--router-restarts", type=int, metavar="N",
                   help="with --hosts: start a router that dies again up to N times (default 3)")


def _log_of(logs: Path, name: str) -> Path:
    """The log of the process that ran actor ``name``: its own, or that of the UAVs it
    shared a process with (``--uavs-per-process``: ``uavs-<first>-<last>.log``)."""
    own = logs / f"{name.replace('/', '-')}.log"
    shared = [f for f in sorted(logs.glob("uavs-*-*.log")) if name in actors_of(f.stem.replace("-", "/", 1))]
    return own if own.exists() or not shared else shared[0]


def cmd_run(args) -> int:
    from setfleet.tools import api
    from setfleet.tools.runlog import summary as S

    sc = _scenario_from_args(args)
    out = Path(args.out or f"runs/{sc.name}")
    out.mkdir(parents=True, exist_ok=True)
    run_id = args.run_id or f"{sc.name}-{secrets.token_hex(4)}"
    if args.realtime and args.executor == "inprocess":
        print("setfleet run: --realtime needs --executor processes (in-process runs are lockstep)", file=sys.stderr)
        return 2
    if args.time_scale <= 0:
        print("setfleet run: --time-scale must be > 0", file=sys.stderr)
        return 2
    if args.fusions_alone and args.executor != "inprocess":
        print("setfleet run: --fusions-alone is for --executor inprocess (a process of one UAV fuses alone)", file=sys.stderr)
        return 2
    if args.router_restarts is not None and (args.router_restarts < 0 or args.hosts is None):
        print("setfleet run: --router-restarts needs --hosts and a count >= 0", file=sys.stderr)
        return 2
    try:
        res = api.run(sc, out, executor=args.executor, run_id=run_id, rrd=not args.no_rrd, progress=not args.quiet,
                      realtime=args.realtime, time_scale=args.time_scale, spawn=args.spawn,
                      rerun_connect=args.rerun_connect, listen=args.listen, connect=args.connect, config=args.config,
                      mode=args.mode, hosts=args.hosts, router_restarts=args.router_restarts,
                      uavs_per_process=args.uavs_per_process, share_fusions=not args.fusions_alone)
    except (api.HostsError, api.LaunchError) as exc:
        print(f"setfleet run: {exc}", file=sys.stderr)
        return 2
    except api.SupervisorError as exc:
        print(f"setfleet run: {exc}", file=sys.stderr)
        if (out / "summary.json").exists():  # on stdout: the error stays stderr's last line, for scripts
            print(f"what the run left is audited in {out / 'summary.json'} (setfleet check {out / 'log.mcap'})")
        return 1
    rrd = out / "recording.rrd"
    if not args.quiet:
        print(S.table(res.summary))
        print(f"wrote {out / 'log.mcap'}, " + ("" if args.no_rrd else f"{rrd}, ") + f"{out / 'summary.json'}")
        print(f"replay: setfleet replay {out / 'log.mcap'} --spawn" + ("" if args.no_rrd else f"   (or open {rrd} in the Rerun viewer)"))
    failed = res.summary.get("planner_errors") or {}
    for uav, e in sorted(failed.items(), key=lambda t: int(t[0])):
        log = _log_of(out / "logs", f"uav/{uav}")
        print(f"setfleet run: uav {uav}'s planner failed at {e['count']} step{'s' * (e['count'] != 1)} (first, {e['first']}); "
              f"it held its heading there (traceback in {log if log.exists() else 'the log above'})", file=sys.stderr)
    for name in res.summary.get("stopped_on_error") or []:
        print(f"setfleet run: {name} raised and stopped, and the fleet went on without it (see "
              f"{_log_of(out / 'logs', name)})", file=sys.stderr)
    for name, rc in sorted((res.summary.get("died") or {}).items()):
        how = f"was killed by signal {-rc}" if rc < 0 else f"exited with status {rc}"
        print(f"setfleet run: {name} {how} before the end, not by the scenario's faults, and the fleet went on "
              f"without it (see {_log_of(out / 'logs', name)})", file=sys.stderr)
    for name in res.summary.get("stopped_outside") or []:
        print(f"setfleet run: {name} was stopped from outside (SIGSTOP) and never resumed; the fleet went on without "
              f"it, and it was killed once the world was done", file=sys.stderr)
    bad = failed or any(res.summary.get(k) for k in ("stopped_on_error", "died", "stopped_outside"))
    return 0 if res.ok and not bad else 1


def cmd_check(args) -> int:
    from setfleet.tools.runlog.audit import audit

    rep = audit(args.log)
    print(rep.text())
    return 0 if rep.ok else 1


def cmd_scenarios(args) -> int:
    if args.show:
        print(load_scenario(args.show).to_readable_toml(), end="")
        return 0
    for n in builtin_names():
        sc = load_scenario(n)
        print(f"{n:16} {sc.uavs.count} UAVs, {sc.targets.count} targets at <= {sc.targets.max_speed_mps} m/s, "
              f"{len(sc.obstacles)} buildings, {sc.steps} steps")
    return 0


def build_parser() -> argparse.ArgumentParser:
    ap = argparse.ArgumentParser(prog="setfleet", description=__doc__)
    ap.add_argument("-v", "--verbose", action="store_true")
    sub = ap.add_subparsers(dest="cmd", required=True)

    r = sub.add_parser("run", help="run a scenario: a fleet of processes over Zenoh, or in one process")
    r.add_argument("scenario", help=f"a built-in ({', '.join(builtin_names())}) or a TOML file")
    r.add_argument("--out", help="output folder (default runs/<scenario name>)")
    r.add_argument("--executor", choices=["processes", "inprocess"], default="processes")
    r.add_argument("--planner", metavar="KIND",
                   help=f"override planner.kind: {', '.join(PLANNERS)}, or module:Class (a planner of your own)")
    r.add_argument("--criterion", choices=CRITERIA, help="override planner.criterion")
    r.add_argument("--seed", type=int, help="override seed")
    r.add_argument("--steps", type=int, help="override steps")
    r.add_argument("--realtime", action="store_true", help="wall-clock period with deadlines instead of barriers")
    r.add_argument("--time-scale", type=float, default=1.0, metavar="F",
                   help="with --realtime: a step takes F x period_s of wall time (0.25: four times faster)")
    r.add_argument("--quiet", action="store_true", help="no progress bar, no table")
    r.add_argument("--spawn", action="store_true", help="also stream to a native Rerun viewer")
    r.add_argument("--rerun-connect", metavar="URL", help="also stream to a Rerun viewer at this gRPC URL")
    r.add_argument("--fusions-alone", action="store_true",
                   help="in-process: every UAV computes its own fusions, as a process of one UAV does (the same run, "
                        "more CPU: to compare the executors)")
    r.add_argument("--no-rrd", action="store_true",
                   help="write no recording.rrd (sweeps: setfleet replay makes one from log.mcap when wanted)")
    add_run_flags(r)
    r.set_defaults(func=cmd_run)

    c = sub.add_parser("check", help="audit a log: containment, Phi, detections, contract")
    c.add_argument("log", help="a log.mcap")
    c.set_defaults(func=cmd_check)

    s = sub.add_parser("scenarios", help="list the built-in scenarios")
    s.add_argument("--show", metavar="NAME", help="print a scenario resolved, every default written out")
    s.set_defaults(func=cmd_scenarios)

    for name, module in (("salvage", "setfleet.tools.runlog.salvage"), ("replay", "setfleet.tools.viewer.replay"), ("bench", "setfleet.tools.bench")):
        try:
            mod = __import__(module, fromlist=["add_parser"])
        except ImportError:
            continue
        mod.add_parser(sub)
    return ap


def main(argv: list[str] | None = None) -> int:
    ap = build_parser()
    args = ap.parse_args(argv)
    logging.basicConfig(level=logging.INFO if args.verbose else logging.WARNING, format="%(levelname)s %(name)s: %(message)s")
    try:
        return args.func(args)
    except ScenarioError as exc:
        print(f"setfleet: {exc}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print("setfleet: interrupted", file=sys.stderr)
        return 130


if __name__ == "__main__":
    sys.exit(main())
