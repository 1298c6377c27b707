"""A host's Zenoh router: a zenoh session in router mode, nothing else (no zenohd needed).

``python -m setfleet.tools.runtime.router --name HOST --listen ENDPOINT [--connect
ENDPOINT] [--config FILE]``. The host's processes open client sessions to its listen
endpoint; ``--connect`` is its uplink, another host's router (retried for ever, every
50 ms growing to 500 ms, so a router may start before its uplink and reconnects after
a reset). ``--config`` (a Zenoh JSON5 file: TLS, access control) comes first and the
flags on top; multicast scouting and gossip are always off: a host layout is explicit.
Runs until SIGINT or SIGTERM; it leaves within :data:`EXIT_S` even on a dead link.
"""

from __future__ import annotations

import argparse
import json
import logging
import os
import signal
import sys
import threading

import zenoh

from setfleet.protocol.zenoh_bus import close_within

ROUTER_LEASE_MS = 5000  # a host silent this long is cut off (its tokens are undeclared)
EXIT_S = 2.0


def router_config(listen: list[str], connect: list[str], config: str | None, lease_ms: int = ROUTER_LEASE_MS) -> zenoh.Config:
    conf = zenoh.Config.from_file(config) if config else zenoh.Config()
    conf.insert_json5("mode", '"router"')
    conf.insert_json5("scouting/multicast/enabled", "false")
    conf.insert_json5("scouting/gossip/enabled", "false")
    if not config:
        conf.insert_json5("transport/link/tx/lease", str(lease_ms))
        conf.insert_json5("transport/shared_memory/enabled", "false")
    conf.insert_json5("connect/retry", '{"period_init_ms": 50, "period_max_ms": 500, "period_increase_factor": 2}')
    conf.insert_json5("listen/endpoints", json.dumps(listen))
    conf.insert_json5("connect/endpoints", json.dumps(connect))
    return conf


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="setfleet-router", description=__doc__.splitlines()[0])
    ap.add_argument("--name", required=True, help="the host's name (for the log)")
    ap.add_argument("--listen", action="append", required=True, metavar="ENDPOINT")
    ap.add_argument("--connect", action="append", default=[], metavar="ENDPOINT")
    ap.add_argument("--config", metavar="FILE", help="a Zenoh JSON5 configuration, applied first")
    ap.add_argument("--lease-ms", type=int, default=ROUTER_LEASE_MS)
    args = ap.parse_args(argv)
    logging.basicConfig(level=logging.WARNING, format=f"%(asctime)s router {args.name} %(levelname)s: %(message)s")
    zenoh.init_log_from_env_or("error")  # RUST_LOG=... for more
    stop = threading.Event()
    signal.signal(signal.SIGINT, lambda *_: stop.set())
    signal.signal(signal.SIGTERM, lambda *_: stop.set())
    try:
        session = zenoh.open(router_config(args.listen, args.connect, args.config, args.lease_ms))
    except zenoh.ZError as exc:
        print(f"router {args.name}: cannot open on {args.listen} ({exc})", file=sys.stderr)
        return 1
    print(f"router {args.name}: listening on {', '.join(args.listen)}; uplink {', '.join(args.connect) or 'none'}", flush=True)
    while not stop.wait(0.2):
        pass
    close_within(session, EXIT_S)
    sys.stdout.flush()
    os._exit(0)  # never wait on the runtime's threads behind a dead link


if __name__ == "__main__":
    sys.exit(main())
