"""What an actor sees of the wire, and the deterministic in-memory bus.

An actor (the world, a UAV, the recorder) is a state machine driven by three calls:
``start`` once every peer it needs is alive, ``on_message`` for each payload on a key
it subscribes to, ``on_peer`` when a process appears or dies. It answers by publishing
bytes on relative keys through an :class:`Outbox`. It never touches a socket, a clock
or a file of the wire, so the same actor runs over Zenoh (:mod:`setfleet.protocol.zenoh_bus`)
and over :class:`InMemoryBus`, and both encode and decode every message.
"""

from __future__ import annotations

import logging
from abc import ABC, abstractmethod
from collections import Counter, deque
from typing import Callable, Protocol

from setfleet.protocol import keys
from setfleet.protocol.messages import Message, ProtocolError, decode_for_key

log = logging.getLogger(__name__)


class Outbox(Protocol):
    def publish(self, key: str, payload: bytes) -> None: ...


class Actor(ABC):
    """A process's logic, free of transport."""

    name: str  # "world", "uav/3", "recorder": also its liveliness token

    def __init__(self) -> None:
        self.rejected: Counter[str] = Counter()  # reason -> count
        self.published = 0
        # An actor that raises on a message is counted (``rejected["error"]``) and kept
        # alive; one that sets this is stopped instead, so that its peers go on without
        # it as after a kill (a UAV that raises mid-step never publishes that step, and a
        # live UAV that never publishes stalls them all). Alone in its process, the
        # process stops; hosted with others, it withdraws its token and the others go on.
        self.stops_on_error = False
        # Wall-clock seconds since the epoch, set by a real transport. Lockstep logic
        # never reads it; realtime mode (deadlines instead of barriers) does.
        self.clock: Callable[[], float] | None = None

    @abstractmethod
    def subscriptions(self) -> list[str]:
        """Relative key expressions to receive (``*`` and ``**`` allowed)."""

    def required_peers(self) -> list[str]:
        """Process names that must be alive before ``start``."""
        return []

    def doomed_peers(self) -> list[str]:
        """Required peers not waited for at the start: the scenario kills them at step 0,
        before they publish anything (they are told gone at ``start`` if never seen). A
        wait for one could only end at the start-up timeout, which on a loaded machine
        the supervisor's stall timeout can beat."""
        return []

    def start(self, out: Outbox) -> None:
        """Called once, when every required peer is alive."""

    @abstractmethod
    def on_message(self, key: str, payload: bytes, out: Outbox) -> None: ...

    def on_peer(self, name: str, alive: bool, out: Outbox) -> None:
        """A process's liveliness changed."""

    def on_left(self, name: str, out: Outbox) -> None:
        """A peer left for good: it stopped on its own error and said so (``keys.gone``),
        and its token is gone. Not a link that may come back: nothing to wait for. By
        default, as a peer whose token went."""
        self.on_peer(name, False, out)

    def on_tick(self, now_s: float, out: Outbox) -> None:
        """Wall-clock time passes (real transports only; never in lockstep logic)."""

    @property
    @abstractmethod
    def done(self) -> bool: ...

    def decode(self, key: str, payload: bytes) -> Message | None:
        """The message a payload on ``key`` holds, or None once one that is not a valid
        message of its key has been rejected (counted and logged)."""
        try:
            return decode_for_key(key, payload)
        except ProtocolError as exc:
            self.reject(key, str(exc))
            return None

    def reject(self, key: str, reason: str) -> None:
        """Count and log a payload that is refused: nothing else happens."""
        kind = key.split("/")[-1] if key else "?"
        self.rejected[kind] += 1
        n = self.rejected[kind]
        if n <= 20 or n % 1000 == 0:  # a flood must not fill the disk with the same line
            log.warning("%s rejected a message on %s (%s #%d): %s", self.name, key, kind, n, reason)


class InMemoryBus:
    """A single-process, deterministic bus: FIFO delivery, actors served in order.

    """

    def __init__(self, actors: list[Actor]):
        self.actors = list(actors)
        self.queue: deque[tuple[str, bytes]] = deque()
        self.delivered = 0
        self.published = 0
        self._dead: list[Actor] = []
        self._version = 0  # changes whenever an actor leaves or joins the bus

    def outbox(self, actor: Actor) -> Outbox:
        bus = self

        class _Out:
            def publish(self, key: str, payload: bytes) -> None:
                if actor in bus._dead:
                    return
                actor.published += 1
                bus.published += 1
                bus.queue.append((key, payload))

        return _Out()

    def kill(self, actor: Actor) -> None:
        """The actor's process is gone: nothing more from or to it; peers are told."""
        if actor in self._dead:
            return
        self._dead.append(actor)
        self.detach(actor)

    def detach(self, actor: Actor) -> None:
        """Cut off (a freeze past the lease): peers see it die, it receives nothing."""
        if actor in self.actors:
            self.actors.remove(actor)
            self._version += 1
            for other in list(self.actors):
                other.on_peer(actor.name, False, self.outbox(other))

    def attach(self, actor: Actor) -> None:
        """Back on the bus after a detach: peers see it come alive."""
        if actor not in self.actors and actor not in self._dead:
            for other in list(self.actors):
                other.on_peer(actor.name, True, self.outbox(other))
            self.actors.append(actor)
            self._version += 1

    def run(self, on_delivery: Callable[[str], None] | None = None) -> None:
        for a in list(self.actors):
            a.start(self.outbox(a))
        # An actor declares its subscriptions once, as on Zenoh; which actors take a key
        # is asked for every message (a 24-UAV step delivers about 600 to 26 actors).
        subs: dict[int, tuple[str, ...]] = {}
        boxes: dict[int, Outbox] = {}
        takers: dict[str, list[Actor]] = {}  # for the actors on the bus as of self._version
        version = self._version
        while self.queue:
            key, payload = self.queue.popleft()
            if version != self._version:
                takers.clear()
                version = self._version
            served = takers.get(key)
            if served is None:
                for a in self.actors:
                    if id(a) not in subs:
                        subs[id(a)] = tuple(a.subscriptions())
                        boxes[id(a)] = self.outbox(a)
                served = takers[key] = [a for a in self.actors if any(keys.matches(p, key) for p in subs[id(a)])]
            for a in served:  # those on the bus when the message is taken, as a snapshot
                self.delivered += 1
                a.on_message(key, payload, boxes[id(a)])
            if on_delivery is not None:
                on_delivery(key)
