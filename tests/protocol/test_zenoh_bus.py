"""The Zenoh bus with several actors in one process: real sessions on 127.0.0.1."""

from __future__ import annotations

import threading
import time
from collections import Counter

import zenoh

from setfleet.protocol.bus import Actor
from setfleet.protocol.net import free_port
from setfleet.protocol.zenoh_bus import ZenohBus, ZenohOptions

N = 5  # messages each actor sends


class Chatter(Actor):
    """Publishes N numbered messages on ``chat/<me>`` once every other chatter is up, and
    is done once it holds N from each of them."""

    def __init__(self, me: str, others: list[str]):
        super().__init__()
        self.name, self.me, self.others = f"chat-{me}", me, others
        self.got: Counter[tuple[str, bytes]] = Counter()

    def subscriptions(self) -> list[str]:
        return [f"chat/{o}" for o in self.others]

    def required_peers(self) -> list[str]:
        return [f"chat-{o}" for o in self.others]

    def start(self, out) -> None:
        for i in range(N):
            out.publish(f"chat/{self.me}", f"{self.me}:{i}".encode())

    def on_message(self, key: str, payload: bytes, out) -> None:
        self.got[(key, payload)] += 1

    @property
    def done(self) -> bool:
        return sum(self.got.values()) >= N * len(self.others)


def _run(buses: list[ZenohBus]) -> None:
    threads = [threading.Thread(target=b.run, daemon=True) for b in buses]
    for t in threads:
        t.start()
    for t in threads:
        t.join(30)
    for b in buses:
        b.stop.set()
    assert not any(t.is_alive() for t in threads)


def test_co_hosted_actors_hear_each_other_and_the_rest_once_each():
    """Two actors on one bus, one on another: each message reaches each subscriber
    exactly once, signed, whether it crossed the wire or stayed in the process, and
    each actor counts what it published itself."""
    port = free_port()
    secret = b"k" * 32
    a, b, c = Chatter("a", ["b", "c"]), Chatter("b", ["a", "c"]), Chatter("c", ["a", "b"])
    hub = ZenohBus([a, b], "bus-test", ZenohOptions([f"tcp/127.0.0.1:{port}"], []), secret, startup_timeout_s=20)
    lone = ZenohBus(c, "bus-test", ZenohOptions([], [f"tcp/127.0.0.1:{port}"]), secret, startup_timeout_s=20)
    _run([hub, lone])
    for actor in (a, b, c):
        want = Counter({(f"chat/{o}", f"{o}:{i}".encode()): 1 for o in actor.others for i in range(N)})
        assert actor.got == want, actor.name
        assert actor.published == N and not actor.rejected
    assert hub.unauthenticated == lone.unauthenticated == 0


class Shouter(Chatter):
    """A chatter done once it has sent its N."""

    @property
    def done(self) -> bool:
        return self.published >= N


def test_a_co_hosted_actor_refuses_what_is_not_signed_for_the_run():
    """The actors of a bus hold one key; a peer signing with another is refused by each
    of them, counted, and nothing it sent is taken."""
    port = free_port()
    a, b = Chatter("a", ["b", "x"]), Chatter("b", ["a", "x"])
    x = Shouter("x", ["a", "b"])
    hub = ZenohBus([a, b], "bus-test2", ZenohOptions([f"tcp/127.0.0.1:{port}"], []), b"k" * 32, startup_timeout_s=20)
    stranger = ZenohBus(x, "bus-test2", ZenohOptions([], [f"tcp/127.0.0.1:{port}"]), b"z" * 32, startup_timeout_s=20)
    threads = [threading.Thread(target=bus.run, daemon=True) for bus in (hub, stranger)]
    for t in threads:
        t.start()
    threads[1].join(30)
    deadline = time.monotonic() + 20
    while (a.rejected["x"] < N or b.rejected["x"] < N or len(a.got) < N or len(b.got) < N) and time.monotonic() < deadline:
        time.sleep(0.05)
    hub.stop.set()
    threads[0].join(30)
    assert not any(t.is_alive() for t in threads)
    assert a.got == Counter({("chat/b", f"b:{i}".encode()): 1 for i in range(N)})
    assert b.got == Counter({("chat/a", f"a:{i}".encode()): 1 for i in range(N)})
    assert a.rejected["x"] == N and b.rejected["x"] == N
    assert hub.unauthenticated == 2 * N


class Fragile(Chatter):
    """A chatter that raises on every message it gets, and is never done."""

    def on_message(self, key: str, payload: bytes, out) -> None:
        super().on_message(key, payload, out)
        raise RuntimeError("a bug")

    @property
    def done(self) -> bool:
        return False


def test_an_actor_that_raises_is_kept_alive_unless_a_dead_peer_is_better():
    """By default the error is counted and the actor goes on; one that sets
    ``stops_on_error`` (a UAV, whose peers wait for every step it owes them) stops its
    bus at once, marked failed, so that its peers see it gone as after a kill."""
    for stops in (False, True):
        port = free_port()
        f, s = Fragile("f", ["s"]), Shouter("s", ["f"])
        f.stops_on_error = stops
        fb = ZenohBus(f, f"fragile-{stops}", ZenohOptions([f"tcp/127.0.0.1:{port}"], []), startup_timeout_s=20)
        sb = ZenohBus(s, f"fragile-{stops}", ZenohOptions([], [f"tcp/127.0.0.1:{port}"]), startup_timeout_s=20)
        t = threading.Thread(target=fb.run, daemon=True)
        t.start()
        _run([sb])
        t.join(10 if stops else 3)
        assert fb.failed == stops and t.is_alive() != stops
        assert f.rejected["error"] == (1 if stops else N)
        fb.stop.set()
        t.join(10)
        assert not t.is_alive()


class Watcher(Chatter):
    """A chatter that notes the peers that left for good, and is never done."""

    def __init__(self, me: str, others: list[str]):
        super().__init__(me, others)
        self.left: list[str] = []

    def on_left(self, name: str, out) -> None:
        self.left.append(name)

    @property
    def done(self) -> bool:
        return False


def test_a_co_hosted_actor_that_stops_on_its_error_leaves_for_good_and_the_others_go_on():
    """It withdraws its token after declaring ``gone``: a peer in its process and one
    elsewhere are told it left (``on_left``, once), the process goes on, and the failed
    actor gets nothing more. A ``gone`` token alone, from anyone, drops no one alive."""
    port, run = free_port(), "gone-test"
    f, here, there = Fragile("f", ["h", "t"]), Watcher("h", ["f", "t"]), Watcher("t", ["f", "h"])
    f.stops_on_error = True
    hub = ZenohBus([f, here], run, ZenohOptions([f"tcp/127.0.0.1:{port}"], []), startup_timeout_s=20)
    lone = ZenohBus(there, run, ZenohOptions([], [f"tcp/127.0.0.1:{port}"]), startup_timeout_s=20)
    threads = [threading.Thread(target=b.run, daemon=True) for b in (hub, lone)]
    for t in threads:
        t.start()
    try:
        deadline = time.monotonic() + 20
        while not (here.left and there.left) and time.monotonic() < deadline:
            time.sleep(0.05)
        assert here.left == ["chat-f"] and there.left == ["chat-f"]
        assert threads[0].is_alive() and hub.failed_actors == {"chat-f"} and f.rejected["error"] == 1
        conf = zenoh.Config()
        conf.insert_json5("scouting/multicast/enabled", "false")
        conf.insert_json5("connect/endpoints", f'["tcp/127.0.0.1:{port}"]')
        with zenoh.open(conf) as stranger:
            token = stranger.liveliness().declare_token(f"setfleet/{run}/gone/chat-h")
            time.sleep(1.0)
            assert there.left == ["chat-f"]  # chat-h's own token is still there
            token.undeclare()
    finally:
        for b in (hub, lone):
            b.stop.set()
        for t in threads:
            t.join(10)
    assert not any(t.is_alive() for t in threads)
