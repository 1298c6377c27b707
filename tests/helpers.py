"""What the process-level tests share: running the CLI and making scenario files."""

from __future__ import annotations

import contextlib
import json
import os
import select
import subprocess
import sys
import threading
import time
import tomllib
from pathlib import Path

import zenoh

from setfleet.protocol.net import free_port  # noqa: F401 - the tests import it from here
from setfleet.tools.runlog.mcaplog import LogWriter, iter_messages, read_metadata
from setfleet.protocol.scenario import load_scenario, with_overrides

SETFLEET = [sys.executable, "-m", "setfleet.tools.cli"]


def run(args: list[str], timeout: float = 120, env: dict | None = None) -> subprocess.CompletedProcess:
    return subprocess.run(SETFLEET + args, capture_output=True, text=True, timeout=timeout, env=env)


def scenario_file(tmp_path: Path, name: str = "paper-static", **changes) -> Path:
    sc = with_overrides(load_scenario(name), **{"planner.kind": "lawnmower", **changes})
    p = tmp_path / f"{name}.toml"
    p.write_text(sc.to_toml(), encoding="utf-8")
    return p


def summary(out: Path) -> dict:
    return json.loads((out / "summary.json").read_text())


def zenoh_peer(port: int) -> zenoh.Config:
    """A test's own Zenoh session joining a fleet whose hub listens on 127.0.0.1:port. It
    retries the connection as the fleet's processes do (50 ms, growing to 500 ms), so it
    may open before the hub is up without missing a short run."""
    conf = zenoh.Config()
    conf.insert_json5("mode", '"peer"')
    conf.insert_json5("scouting/multicast/enabled", "false")
    conf.insert_json5("listen/endpoints", '["tcp/127.0.0.1:0"]')
    conf.insert_json5("connect/endpoints", json.dumps([f"tcp/127.0.0.1:{port}"]))
    conf.insert_json5("connect/retry", '{"period_init_ms": 50, "period_max_ms": 500, "period_increase_factor": 2}')
    return conf


class FleetWatch:
    """The steps a run's world has served, seen live on its ``world/truth`` key."""

    def __init__(self, session, run_id: str):
        self.step = -1
        self._cond = threading.Condition()
        self._sub = session.declare_subscriber(f"setfleet/{run_id}/world/truth", self._on)

    def _on(self, sample) -> None:
        step = json.loads(bytes(sample.payload))["step"]
        with self._cond:
            self.step = max(self.step, step)
            self._cond.notify_all()

    def wait_step(self, k: int, proc: subprocess.Popen, timeout: float = 120) -> None:
        """Block until the world has served step k (woken by each truth message; the
        run's process is checked on the way, so a dead run fails the test at once)."""
        deadline = time.monotonic() + timeout
        with self._cond:
            while self.step < k:
                assert proc.poll() is None, f"the run ended before step {k}"
                assert time.monotonic() < deadline, f"no step {k} within {timeout} s"
                self._cond.wait(0.5)


@contextlib.contextmanager
def watch_fleet(port: int, run_id: str):
    """A :class:`FleetWatch` on the fleet whose hub is 127.0.0.1:port (``setfleet run
    --listen tcp/127.0.0.1:PORT --run-id RUN``)."""
    with zenoh.open(zenoh_peer(port)) as session:
        yield FleetWatch(session, run_id)


def wait_gone(pids, timeout: float = 60) -> set[int]:
    """Wait for processes (not ours to reap) to end, woken by their pidfds; the pids left."""
    fds: dict[int, int] = {}
    for pid in pids:
        try:
            fds[os.pidfd_open(pid)] = pid
        except ProcessLookupError:
            pass
    poller = select.poll()
    for fd in fds:
        poller.register(fd, select.POLLIN)
    left = set(fds)
    deadline = time.monotonic() + timeout
    try:
        while left and (remaining := deadline - time.monotonic()) > 0:
            for fd, _ in poller.poll(remaining * 1000):
                poller.unregister(fd)
                left.discard(fd)
    finally:
        for fd in fds:
            os.close(fd)
    return {fds[fd] for fd in left}


def steps_in(path: Path) -> set[int]:
    return {m.json()["step"] for m in iter_messages(path) if m.kind == "truth"}


def socket_inodes(pid: int) -> set[str]:
    """The inodes of a process's sockets, to find its rows in /proc/net/tcp."""
    inodes = set()
    for fd in os.listdir(f"/proc/{pid}/fd"):
        try:
            link = os.readlink(f"/proc/{pid}/fd/{fd}")
        except OSError:
            continue  # closed meanwhile
        if link.startswith("socket:["):
            inodes.add(link[8:-1])
    return inodes


def per_step_chunks(src: Path, dst: Path) -> Path:
    """The log ``src`` as the recorder writes it while a run goes (one chunk a step), the
    way a crashed recorder leaves it: the finished log is compacted into a few chunks."""
    meta = read_metadata(src)
    period_s = tomllib.loads(meta["scenario"]["toml"]).get("period_s", 1.0)
    period_ns = int(round(period_s * 1e9))
    with open(dst, "wb") as f:
        w = LogWriter(f, meta["run"]["run_id"], meta["scenario"]["toml"])
        w.set_period(period_s)
        step = None
        for m in iter_messages(src):
            k = m.log_time // period_ns
            if step is not None and k != step:
                w.flush()
            step = k
            w.write(m.rest, k, m.data)
        w.finish({k: int(v) for k, v in meta.get("rejections", {}).items()})
    return dst
