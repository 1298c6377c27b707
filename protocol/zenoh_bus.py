"""The actors' bus over a Zenoh session: one process, one actor (or several UAVs).

Embedded default: peer mode on loopback, multicast scouting off, explicit endpoints,
no router or daemon to install. Each process listens on its own endpoint and connects
to the hub's (the world's); gossip then links the peers directly. ``--config`` (a Zenoh
JSON5 file) comes first and ``--listen``/``--connect`` on top, so a fleet can span
machines through Zenoh routers.

Zenoh callbacks only enqueue; the actor runs on the main thread. Every payload is
signed with the run key (HMAC-SHA256 of key and payload, in the Zenoh attachment)
when one is given; a receiver with a key refuses unsigned or wrongly signed messages.
"""

from __future__ import annotations

import hashlib
import hmac
import json
import logging
import os
import queue
import signal
import threading
import time
from dataclasses import dataclass, field

import zenoh
import zenoh.ext as zext

from setfleet.protocol import keys
from setfleet.protocol.bus import Actor

log = logging.getLogger(__name__)

RUN_KEY_ENV = "SETFLEET_RUN_KEY"
STARTUP_TIMEOUT_S = 30.0
LEASE_MS = 3000  # a frozen or unreachable peer is declared dead after this
# Zenoh orders data and liveliness on different priorities: a token's undeclaration can
# overtake the last puts. A finished actor keeps its session this long before leaving.
LINGER_S = 0.3
TICK_S = 0.005  # how often an idle actor is told the time in realtime mode (deadlines)
# In lockstep nothing waits on the clock but timeouts of seconds: a process that woke
# every 5 ms for nothing cost a 24-UAV fleet about a tenth of its CPU.
LOCKSTEP_TICK_S = 0.1
CLOSE_S = 1.0  # at most this long to undeclare and close the session once stopped
# Zenoh's reliability holds per link: what is in flight when a link drops (a router
# restarted, a stall past the lease) is gone. Zenoh's advanced publishers keep their last
# samples per key, announce their sequence numbers, and advanced subscribers fetch what
# they missed once the link is back, in order and once. In lockstep a key carries one
# sample a step, and the fleet waits while a link is down: a few samples cover it.
CACHE_SAMPLES = 8
HEARTBEAT_S = 0.5  # sequence numbers announced this often (always: a lost one must be repeated)


@dataclass
class ZenohOptions:
    listen: list[str] = field(default_factory=list)
    connect: list[str] = field(default_factory=list)
    config: str | None = None
    mode: str | None = None  # peer | client | router; None: the config's, else peer


def session_config(opts: ZenohOptions) -> zenoh.Config:
    conf = zenoh.Config.from_file(opts.config) if opts.config else zenoh.Config()
    if opts.mode:
        conf.insert_json5("mode", json.dumps(opts.mode))
    elif not opts.config:
        conf.insert_json5("mode", '"peer"')
    if not opts.config:
        # Loopback by default: nothing is discovered by multicast, nothing leaves the host.
        conf.insert_json5("scouting/multicast/enabled", "false")
        conf.insert_json5("transport/link/tx/lease", str(LEASE_MS))
        # Zenoh's shared memory maps every sender's 16 MB pool into each receiver:
        # off, a UAV of a 12-UAV complete graph holds 73 MB instead of 297 MB.
        conf.insert_json5("transport/shared_memory/enabled", "false")
        conf.insert_json5("connect/retry", '{"period_init_ms": 50, "period_max_ms": 500, "period_increase_factor": 2}')
        conf.insert_json5("listen/endpoints", json.dumps(opts.listen or ["tcp/127.0.0.1:0"]))
    elif opts.listen:
        conf.insert_json5("listen/endpoints", json.dumps(opts.listen))
    if opts.connect:
        conf.insert_json5("connect/endpoints", json.dumps(opts.connect))
    return conf


def close_within(what, timeout_s: float) -> bool:
    """Run ``what`` (a callable, or a session's ``close``) on a thread for at most
    ``timeout_s``; False if it was still blocked then (the caller should ``os._exit``)."""
    fn = what.close if hasattr(what, "close") else what
    t = threading.Thread(target=fn, daemon=True, name="zenoh-close")
    t.start()
    t.join(timeout_s)
    return not t.is_alive()


def run_key() -> bytes | None:
    k = os.environ.get(RUN_KEY_ENV)
    return bytes.fromhex(k) if k else None


def sign(secret: bytes, full_key: str, payload: bytes) -> bytes:
    return hmac.new(secret, full_key.encode() + b"\0" + payload, hashlib.sha256).digest()


class _Outbox:
    """What one actor of a bus publishes through: the bus's session, its own counter."""

    def __init__(self, bus: "ZenohBus", actor: Actor):
        self.bus, self.actor = bus, actor

    def publish(self, rest: str, payload: bytes) -> None:
        self.bus.put(rest, payload)
        self.actor.published += 1


class _Seat:
    """One actor of a bus and where it stands: what it waits for, what came before."""

    def __init__(self, bus: "ZenohBus", actor: Actor, extra_required: list[str]):
        self.actor = actor
        self.out = _Outbox(bus, actor)
        self.required = set(actor.required_peers()) | set(extra_required)
        self.awaited = self.required - set(actor.doomed_peers())
        self.started = False
        self.failed = False  # stopped on its own error (Actor.stops_on_error): it gets nothing more
        self.held: list = []


class ZenohBus:
    """Runs actors over one Zenoh session until all are done or told to stop.

    One actor per process is the default (a UAV, the world, the recorder). A process may
    host several UAVs (``--uav`` given more than once, ``setfleet run
    --uavs-per-process``): each keeps its own subscriptions, liveliness token and
    start-up wait, publishes on its own keys and is served in turn on this thread, so
    the messages on the wire are those of one process per UAV. What one co-hosted
    actor publishes goes on the wire as ever, and to the others straight into the
    inbox, signed the same; their subscribers take remote samples only, so nothing comes
    twice (against Zenoh's own delivery within the session: 48 UAVs in 4 processes 0.65 ->
    0.69-0.71 x realtime, 24 within the noise; README, *Speed*).
    """

    def __init__(self, actor: Actor | list[Actor], run_id: str, opts: ZenohOptions, secret: bytes | None = None,
                 startup_timeout_s: float = STARTUP_TIMEOUT_S, extra_required: list[str] | None = None):
        self.actors = list(actor) if isinstance(actor, (list, tuple)) else [actor]
        if not self.actors:
            raise ValueError("a bus needs at least one actor")
        self.actor = self.actors[0]
        self.run_id = keys.check_run_id(run_id)
        self.opts = opts
        self.secret = secret
        self.startup_timeout_s = startup_timeout_s
        self.extra_required = list(extra_required or [])
        self.inbox: queue.Queue = queue.Queue()
        self.stop = threading.Event()
        self.hurry = threading.Event()
        self.alive: set[str] = set()
        self.seen: set[str] = set()  # ever alive
        self.publishers: dict[str, zext.AdvancedPublisher] = {}
        self.session: zenoh.Session | None = None
        self.unauthenticated = 0
        self.started_at: float | None = None
        self.closed_cleanly = True
        self.failed_actors: set[str] = set()  # actors that stopped on their own error (Actor.stops_on_error)
        self._tokens: dict[int, object] = {}  # seat -> its liveliness token, while declared
        self._gone_tokens: list = []  # those of the failed actors (keys.gone), to the end
        self.left: set[str] = set()  # peers that said they left for good (keys.gone)
        self.left_told: set[str] = set()  # ... and whose tokens went too: the actors were told
        # Several actors: each one's subscriptions, and which of them take a key (cached).
        self._local = [tuple(a.subscriptions()) for a in self.actors] if len(self.actors) > 1 else None
        self._takers: dict[str, list[int]] = {}

    @property
    def failed(self) -> bool:
        """An actor stopped on its own error (alone in its process, the process stopped)."""
        return bool(self.failed_actors)

    # --- callbacks: enqueue only ----------------------------------------------------
    def _on_sample(self, seat: int, sample: zenoh.Sample) -> None:
        att = sample.attachment
        self.inbox.put(("msg", str(sample.key_expr), sample.payload.to_bytes(), att.to_bytes() if att is not None else None, seat))

    def _on_liveliness(self, sample: zenoh.Sample) -> None:
        self.inbox.put(("peer", str(sample.key_expr), sample.kind == zenoh.SampleKind.PUT, None, None))

    def _on_gone(self, sample: zenoh.Sample) -> None:
        if sample.kind == zenoh.SampleKind.PUT:
            self.inbox.put(("gone", str(sample.key_expr), True, None, None))

    # --- the outbox -------------------------------------------------------------------
    def put(self, rest: str, payload: bytes) -> None:
        """Publish on a relative key (each actor's :class:`_Outbox` counts its own)."""
        full = keys.full(self.run_id, rest)
        pub = self.publishers.get(full)
        if pub is None:
            pub = zext.declare_advanced_publisher(
                self.session, full, congestion_control=zenoh.CongestionControl.BLOCK, reliability=zenoh.Reliability.RELIABLE,
                cache=zext.CacheConfig(CACHE_SAMPLES), sample_miss_detection=zext.MissDetectionConfig(heartbeat=HEARTBEAT_S),
            )
            self.publishers[full] = pub
        att = sign(self.secret, full, payload) if self.secret else None
        pub.put(payload, attachment=att)
        if self._local is not None:
            takers = self._takers.get(rest)
            if takers is None:
                takers = self._takers[rest] = [i for i, subs in enumerate(self._local) if any(keys.matches(p, rest) for p in subs)]
            for i in takers:
                self.inbox.put(("msg", full, payload, att, i))

    # --- the loop -----------------------------------------------------------------------
    def install_signal_handlers(self) -> None:
        # The first SIGINT/SIGTERM: stop, after handling what has already arrived. The
        # second: stop now (what is queued is dropped, the actor still finishes).
        def handler(signum, frame):
            if self.stop.is_set():
                self.hurry.set()
            self.stop.set()

        signal.signal(signal.SIGINT, handler)
        signal.signal(signal.SIGTERM, handler)
        # A SIGCONT after a freeze: the actor picks up what it held meanwhile.
        signal.signal(signal.SIGCONT, lambda signum, frame: self.inbox.put(("resume", None, None, None, None)))

    def run(self) -> None:
        for a in self.actors:
            a.clock = time.time
        prefix = keys.prefix(self.run_id)
        session = zenoh.open(session_config(self.opts))
        self.session = session
        subs, live_sub, gone_sub, tokens = [], None, None, []
        # One actor: whatever the session's peers send, its own too (as ever). Several: the
        # local ones come straight from put().
        origin = zenoh.Locality.ANY if self._local is None else zenoh.Locality.REMOTE
        try:
            for i, a in enumerate(self.actors):
                subs += [zext.declare_advanced_subscriber(session, f"{prefix}/{p}", lambda s, i=i: self._on_sample(i, s),
                                                          recovery=zext.RecoveryConfig(heartbeat=True), allowed_origin=origin)
                         for p in a.subscriptions()]
            live_sub = session.liveliness().declare_subscriber(f"{prefix}/alive/**", self._on_liveliness, history=True)
            gone_sub = session.liveliness().declare_subscriber(f"{prefix}/gone/**", self._on_gone, history=True)
            # The tokens come after the subscribers: whoever sees one can already reach us.
            self._tokens = {i: session.liveliness().declare_token(keys.full(self.run_id, keys.alive(a.name)))
                            for i, a in enumerate(self.actors)}
            self._loop()
        finally:
            self.session = None
            tokens, self._tokens = list(self._tokens.values()) + self._gone_tokens, {}
            self._gone_tokens = []
            listeners = [d for d in (live_sub, gone_sub) if d is not None]

            def teardown() -> None:
                for d in tokens + listeners + subs:
                    d.undeclare()
                session.close()

            # On a dead link Zenoh's close can block for seconds (eclipse-zenoh/zenoh
            # issue 2675): a process told to stop leaves within CLOSE_S regardless.
            self.closed_cleanly = close_within(teardown, CLOSE_S)

    def _loop(self) -> None:
        seats = [_Seat(self, a, self.extra_required) for a in self.actors]
        realtime = any(getattr(a, "wall_period_s", None) is not None for a in self.actors)
        tick = TICK_S if realtime else LOCKSTEP_TICK_S
        deadline = time.monotonic() + self.startup_timeout_s
        # After a freeze (SIGCONT) the peers have closed our links: hold the actors until
        # the world has been seen gone and back, and the recorder is there, or what they
        # send is lost.
        resume_by: float | None = None
        resumed_at = 0.0
        dropped = False
        while not self.stop.is_set():
            if resume_by is not None and (
                (dropped and {"world", "recorder"} <= self.alive) or time.monotonic() > resume_by
            ):
                log.warning("%s: resuming %.2f s after SIGCONT (links %s)", self.actor.name,
                            time.monotonic() - resumed_at, "back" if dropped else "never dropped")
                resume_by = None
                for st in seats:
                    st.actor.resume(st.out)
                    for name in sorted(set(st.actor.required_peers()) - self.alive):
                        st.actor.on_peer(name, False, st.out)
            # Seen once is enough: a peer killed at step 0 comes and goes before we start.
            for st in seats:
                if not st.started and (st.awaited <= self.seen or time.monotonic() > deadline):
                    self._start(st)
            if all(st.started and (st.actor.done or st.failed) for st in seats):
                time.sleep(LINGER_S)
                return
            try:
                item = self.inbox.get(timeout=tick)
            except queue.Empty:
                item = None
            for st in seats:
                if st.started and not st.failed:
                    st.actor.on_tick(time.time(), st.out)
            if item is None:
                continue
            if item[0] == "resume":
                if any(st.started for st in seats) and all(hasattr(st.actor, "resume") for st in seats):
                    # The world's link may have dropped before the SIGCONT reached us.
                    resume_by, dropped = time.monotonic() + 2 * LEASE_MS / 1000, "world" not in self.alive
                    resumed_at = time.monotonic()
                continue
            if item[0] == "peer":
                name = keys.relative(self.run_id, item[1])
                if name is None or not name.startswith("alive/"):
                    continue
                name = name[len("alive/"):]
                if item[2]:
                    self.alive.add(name)
                    self.seen.add(name)
                else:
                    self.alive.discard(name)
                    dropped = dropped or (resume_by is not None and name == "world")
                    if name in self.left:
                        self._tell_left(seats, name)
                        continue
                for st in seats:
                    if st.started and not st.failed:
                        st.actor.on_peer(name, item[2], st.out)
                continue
            if item[0] == "gone":
                name = keys.relative(self.run_id, item[1])
                if name is None or not name.startswith("gone/"):
                    continue
                name = name[len("gone/"):]
                self.left.add(name)
                if name in self.seen and name not in self.alive:
                    self._tell_left(seats, name)
                continue
            st = seats[item[4]]
            if st.started:
                self._dispatch(st, item)
            else:
                st.held.append(item)
        if any(st.started for st in seats):
            self._drain(seats)

    def _start(self, st: _Seat) -> None:
        if not st.awaited <= self.seen:
            log.warning("%s: starting without %s", st.actor.name, sorted(st.awaited - self.seen))
        st.started = True
        if self.started_at is None:
            self.started_at = time.monotonic()
        st.actor.start(st.out)
        for name in sorted(st.required - self.alive):
            st.actor.on_peer(name, False, st.out)
        held, st.held = st.held, []
        for item in held:
            self._dispatch(st, item)

    def _drain(self, seats: list[_Seat]) -> None:
        """Told to stop: what has already arrived is still handled (the recorder logs it)."""
        while not self.hurry.is_set():
            try:
                item = self.inbox.get_nowait()
            except queue.Empty:
                return
            if item[0] == "msg" and seats[item[4]].started:
                self._dispatch(seats[item[4]], item)

    def _dispatch(self, st: _Seat, item) -> None:
        _, full, payload, att, _ = item
        actor = st.actor
        if st.failed:
            return
        rest = keys.relative(self.run_id, full)
        if rest is None:
            return
        if self.secret is not None:
            if att is None or not hmac.compare_digest(att, sign(self.secret, full, payload)):
                self.unauthenticated += 1
                actor.reject(rest, "unauthenticated: no valid signature for this run")
                return
        try:
            actor.on_message(rest, payload, st.out)
        except Exception:  # an actor bug must not take the process down mid-run ...
            log.exception("%s failed on a message on %s", actor.name, rest)
            actor.rejected["error"] += 1
            if actor.stops_on_error:  # ... unless a dead peer is better (Actor)
                log.error("%s stops: its peers go on without it", actor.name)
                self.failed_actors.add(actor.name)
                st.failed, st.held = True, []  # nothing more for it (what a start held included)
                self._say_gone(actor)
                if len(self.actors) == 1:
                    self.stop.set()
                    self.hurry.set()
                else:
                    self._withdraw(st)

    def _tell_left(self, seats: list[_Seat], name: str) -> None:
        """A peer said it left for good, and its token is gone: the only two things that
        make it so. Either alone is not enough: a token goes with a link that may come back,
        and anyone who knows the run id can declare a ``gone`` token (liveliness is not
        signed), but only the peer itself can withdraw its token."""
        if name in self.left_told:
            return
        self.left_told.add(name)
        for st in seats:
            if st.started and not st.failed:
                st.actor.on_left(name, st.out)

    def _say_gone(self, actor: Actor) -> None:
        """Before an actor that stopped on its own error withdraws its token: its peers
        drop it at once, without the wait a lost link gets (``on_left``)."""
        if self.session is not None:
            self._gone_tokens.append(self.session.liveliness().declare_token(keys.full(self.run_id, keys.gone(actor.name))))

    def _withdraw(self, st: _Seat) -> None:
        """A co-hosted actor that stopped on its own error leaves as if its process had
        been killed: its token goes, so that its peers, here and elsewhere, see it gone
        and go on without it, and it gets nothing more. The process goes on with the
        others (before, it stayed alive without publishing, and its lockstep peers
        waited until the supervisor's stall timeout ended the run)."""
        token = self._tokens.pop(self.actors.index(st.actor), None)
        if token is not None:
            token.undeclare()
