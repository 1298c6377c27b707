"""A fleet spread over hosts: which process runs where, and each host's Zenoh router.

``setfleet run --hosts N`` or ``--hosts FILE.toml``. Every host runs one Zenoh router
(``python -m setfleet.tools.runtime.router``, a zenoh session in router mode) and its
processes open client sessions to that router only; the routers of the other hosts
connect to the first host's (its *uplink*, by default), so whatever crosses from one
host to another crosses their routers' link, where a radio link would be. The first
host is the ground station: it runs the supervisor, the world and the recorder.

``--hosts N`` lays out N hosts on 127.0.0.1 with free ports: ``host0`` (the ground,
with every UAV when N = 1) and ``host1`` .. ``host<N-1>``, UAV i on host
1 + i mod (N - 1). A file says the same explicitly, with any endpoints (TLS ones too)
and a router configuration per host::

    [[host]]
    name = "ground"
    router = "tcp/127.0.0.1:7447"       # its router listens here
    config = "router-ground.json5"      # optional: the router's Zenoh configuration

    [[host]]
    name = "air-a"
    router = "tcp/127.0.0.1:7448"
    uplink = "tcp/127.0.0.1:7447"       # optional; default: the first host's router
    uavs = [0, 2]

Every UAV is on exactly one host; the ground station lists the UAVs it runs, if any.
"""

from __future__ import annotations

import re
import tomllib
from dataclasses import dataclass, field
from pathlib import Path

from setfleet.protocol.errors import SetfleetError
from setfleet.protocol.net import LOOPBACK, free_port

_NAME = re.compile(r"^[A-Za-z0-9][A-Za-z0-9_.-]{0,62}$")
_ENDPOINT = re.compile(r"^(tcp|tls|quic|udp|ws|unixsock-stream)/.+")
GROUND = ("supervisor", "world", "recorder")


class HostsError(SetfleetError, ValueError):
    """A host layout that cannot run: refused before anything starts."""


@dataclass(frozen=True)
class Host:
    name: str
    router: str  # the endpoint its router listens on, which its processes connect to
    uplink: str | None = None  # the endpoint its router connects to (None: the first host)
    uavs: tuple[int, ...] = ()
    config: str | None = None  # the router's Zenoh configuration file
    ground: bool = False

    @property
    def members(self) -> tuple[str, ...]:
        return (GROUND if self.ground else ()) + tuple(f"uav/{i}" for i in self.uavs)

    def describe(self) -> str:
        return f"host {self.name} (router {self.router}; {', '.join(self.members) or 'no process'})"


@dataclass(frozen=True)
class HostPlan:
    hosts: tuple[Host, ...]
    source: str = field(default="", compare=False)

    @property
    def ground(self) -> Host:
        return self.hosts[0]

    def host(self, name: str) -> Host:
        return next(h for h in self.hosts if h.name == name)

    def host_of(self, process: str) -> Host:
        for h in self.hosts:
            if process in h.members:
                return h
        raise KeyError(process)

    def uplink_of(self, h: Host) -> str | None:
        if h.ground:
            return h.uplink
        return h.uplink or self.ground.router


def layout(n: int, uav_count: int) -> HostPlan:
    """N hosts on 127.0.0.1, ports picked free now."""
    if n < 1:
        raise HostsError(f"--hosts: at least 1 host, got {n}")
    if n > uav_count + 1:
        raise HostsError(f"--hosts: {n} hosts for {uav_count} UAVs: at most {uav_count + 1} (the ground and one per UAV)")
    hosts = []
    for h in range(n):
        uavs = tuple(range(uav_count)) if n == 1 else tuple(i for i in range(uav_count) if h > 0 and 1 + i % (n - 1) == h)
        hosts.append(Host(f"host{h}", f"tcp/{LOOPBACK}:{free_port()}", None, uavs, None, ground=h == 0))
    return HostPlan(tuple(hosts), source=f"{n} hosts")


def load(path: str | Path, uav_count: int) -> HostPlan:
    """A hosts file (see the module's docstring); every error names the host and key."""
    p = Path(path)
    try:
        data = tomllib.loads(p.read_text(encoding="utf-8"))
    except OSError as exc:
        raise HostsError(f"--hosts {path}: cannot read it ({exc.strerror})") from None
    except tomllib.TOMLDecodeError as exc:
        raise HostsError(f"--hosts {path}: not TOML ({exc})") from None
    unknown = set(data) - {"host"}
    if unknown:
        raise HostsError(f"--hosts {path}: unknown key {sorted(unknown)[0]!r} (only [[host]] tables)")
    raw = data.get("host")
    if not isinstance(raw, list) or not raw or not all(isinstance(h, dict) for h in raw):
        raise HostsError(f"--hosts {path}: needs at least one [[host]] table")
    hosts: list[Host] = []
    placed: dict[int, str] = {}
    for n, h in enumerate(raw):
        where = f"--hosts {path}: host {n}"
        bad = set(h) - {"name", "router", "uplink", "uavs", "config"}
        if bad:
            raise HostsError(f"{where}: unknown key {sorted(bad)[0]!r}")
        name = h.get("name", f"host{n}")
        if not isinstance(name, str) or not _NAME.match(name):
            raise HostsError(f"{where}: name must be letters, digits, - _ . (got {name!r})")
        where = f"--hosts {path}: host {name!r}"
        if any(o.name == name for o in hosts):
            raise HostsError(f"{where}: a second host of that name")
        router = h.get("router")
        if not isinstance(router, str) or not _ENDPOINT.match(router):
            raise HostsError(f"{where}: router must be a Zenoh endpoint such as tcp/127.0.0.1:7447 (got {router!r})")
        uplink = h.get("uplink")
        if uplink is not None and (not isinstance(uplink, str) or not _ENDPOINT.match(uplink)):
            raise HostsError(f"{where}: uplink must be a Zenoh endpoint (got {uplink!r})")
        uavs = h.get("uavs", [])
        if not isinstance(uavs, list) or not all(isinstance(i, int) and not isinstance(i, bool) for i in uavs):
            raise HostsError(f"{where}: uavs must be a list of UAV ids")
        for i in uavs:
            if not 0 <= i < uav_count:
                raise HostsError(f"{where}: uav {i} is not in the scenario (UAVs 0 .. {uav_count - 1})")
            if i in placed:
                raise HostsError(f"{where}: uav {i} is already on host {placed[i]!r}")
            placed[i] = name
        config = h.get("config")
        if config is not None:
            if not isinstance(config, str):
                raise HostsError(f"{where}: config must be a file name")
            cp = Path(config) if Path(config).is_absolute() else p.parent / config
            if not cp.is_file():
                raise HostsError(f"{where}: config {config!r}: no such file")
            config = str(cp)
        hosts.append(Host(name, router, uplink, tuple(uavs), config, ground=n == 0))
    missing = sorted(set(range(uav_count)) - set(placed))
    if missing:
        raise HostsError(f"--hosts {path}: uav {missing[0]} is on no host")
    return HostPlan(tuple(hosts), source=str(p))


def resolve(spec: str | int, uav_count: int) -> HostPlan:
    """``--hosts``: a number of hosts, or a hosts file."""
    if isinstance(spec, int) or (isinstance(spec, str) and spec.isdigit()):
        return layout(int(spec), uav_count)
    return load(spec, uav_count)


def router_argv(plan: HostPlan, h: Host, python: str) -> list[str]:
    argv = [python, "-m", "setfleet.tools.runtime.router", "--name", h.name, "--listen", h.router]
    up = plan.uplink_of(h)
    if up:
        argv += ["--connect", up]
    if h.config:
        argv += ["--config", h.config]
    return argv


def endpoint_address(endpoint: str) -> tuple[str, int] | None:
    """(host, port) of a tcp/tls/quic/udp/ws endpoint, None if it has none."""
    m = re.match(r"^(?:tcp|tls|quic|udp|ws)/\[?([^\]#?]+?)\]?:(\d+)(?:[#?].*)?$", endpoint)
    return (m.group(1), int(m.group(2))) if m else None


def wait_listening(endpoint: str, timeout_s: float, alive=lambda: True) -> bool:
    """Wait until something accepts TCP connections on the endpoint's port (a router
    that is up). True at once for an endpoint without a TCP port to try."""
    import socket
    import time

    addr = endpoint_address(endpoint)
    if addr is None or endpoint.startswith(("udp/", "quic/")):
        return True
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline and alive():
        try:
            with socket.create_connection(addr, timeout=0.5):
                return True
        except OSError:
            time.sleep(0.05)
    return False


ROUTER_RESTARTS = 3  # a router that dies is started again this many times in a run
HOST_DOWN_S = 10.0  # a host none of whose unfinished processes is seen this long is lost
RESTART_DELAY_S = 0.3


class HostWatch:
    """The supervisor's view of the hosts: restarts routers that die, and tells when a
    host is lost (its router dead for good, or none of its unfinished processes seen
    for :data:`HOST_DOWN_S`), with an error that names it.

    ``procs`` are the supervisor's processes (``name``, ``host``, ``router``, ``popen``,
    ``killed``, ``stopped``, ``restarts``); ``respawn(proc)`` starts a router again.
    """

    def __init__(self, plan: HostPlan, procs, respawn, restarts: int = ROUTER_RESTARTS, down_s: float = HOST_DOWN_S):
        import time

        self._time = time.monotonic
        self.plan, self.procs, self.respawn = plan, procs, respawn
        self.restarts, self.down_s = restarts, down_s
        self.visible: set[str] = set()  # process names whose liveliness token the supervisor sees
        self.seen: set[str] = set()
        self.down_since: dict[str, float] = {}
        self.died_at: dict[str, float] = {}  # router name -> when it was found dead
        self.events: list[tuple[float, str]] = []  # (monotonic time, what happened): for the log and benches

    def on_token(self, name: str, alive: bool) -> None:
        if alive:
            self.visible.add(name)
            self.seen.add(name)
        else:
            self.visible.discard(name)

    def check(self, steps_seen: dict[int, int], last_step: int, finished: bool = False) -> str | None:
        """Called every loop of the supervisor; an error message once a host is lost."""
        now = self._time()
        for p in self.procs:
            if not p.router or p.popen is None:
                continue
            rc = p.popen.poll()
            if rc is None:
                continue
            host = self.plan.host(p.host)
            if p.restarts >= self.restarts:
                return (f"{host.describe()} is lost: its router exited with status {rc} and was restarted "
                        f"{p.restarts} times already (see {p.log_path})")
            if p.name not in self.died_at:
                self.died_at[p.name] = now
                self.events.append((now, f"router of host {p.host} exited ({rc})"))
            if now - self.died_at[p.name] >= RESTART_DELAY_S:
                del self.died_at[p.name]
                p.restarts += 1
                self.respawn(p)
                self.events.append((now, f"router of host {p.host} restarted"))
        for h in self.plan.hosts:
            waiting = [m for m in self._unfinished(h, steps_seen, last_step) if m in self.seen]
            if waiting and not any(m in self.visible for m in waiting):
                since = self.down_since.setdefault(h.name, now)
                if finished or now - since >= self.down_s:
                    steps = ", ".join(f"uav {m[4:]} last seen at step {steps_seen.get(int(m[4:]), -1)}"
                                      for m in waiting if m.startswith("uav/"))
                    what = ("stopped before the end of the run, cut off from the others" if finished
                            else f"unreachable for {now - since:.0f} s")
                    return (f"{h.describe()} is lost: {', '.join(waiting)} {what}" + (f" ({steps})" if steps else "")
                            + "; its router's link went down")
            elif h.name in self.down_since:
                self.events.append((now, f"host {h.name} back after {now - self.down_since.pop(h.name):.2f} s"))
        return None

    def _unfinished(self, h: Host, steps_seen: dict[int, int], last_step: int) -> list[str]:
        by_name = {p.name: p for p in self.procs}
        out = []
        for m in h.members:
            p = by_name.get(m)
            if p is None or p.killed or p.stopped:
                continue
            rc = p.popen.poll() if p.popen is not None else None
            if rc is not None and rc != 0:
                continue  # crashed: a fault of its own, not of the link
            if rc == 0 and not m.startswith("uav/"):
                continue  # the world and the recorder end with the run
            if m.startswith("uav/") and steps_seen.get(int(m[4:]), -1) >= last_step:
                continue
            out.append(m)
        return out
