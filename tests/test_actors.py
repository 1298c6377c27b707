"""The actors on their own, driven by hand, and the in-memory bus that carries them.

No executor here: each test hands an actor the payloads a transport would and reads
what it publishes, so a broken barrier or a message sent too early shows up at the
actor that sends it.
"""

from __future__ import annotations

import math

import pytest
from shapely.geometry import box

from setfleet.agents.node import UavActor
from setfleet.protocol import keys
from setfleet.protocol.bus import Actor, InMemoryBus
from setfleet.protocol.messages import Detections, Estimate, Fused, State, Truth, decode_for_key
from setfleet.protocol.scenario import load_scenario, with_overrides
from setfleet.protocol.wire import Cut
from setfleet.world.node import AWAY_S, WorldActor


class Box:
    """An outbox that keeps what is published, decoded."""

    def __init__(self):
        self.sent: list[tuple[str, object]] = []

    def publish(self, key: str, payload: bytes) -> None:
        self.sent.append((key, decode_for_key(key, payload)))

    def take(self) -> list[tuple[str, object]]:
        out, self.sent = self.sent, []
        return out


def scenario(**changes):
    return with_overrides(load_scenario("paper-static"), **{"planner.kind": "lawnmower", "steps": 5, **changes})


def state(step: int, uav: int, sc) -> bytes:
    x, y, h = sc.uavs.start[uav]
    return State(step, uav, x, y, sc.uavs.altitude_m, h).encode()


# --- the in-memory bus ---------------------------------------------------------------

class Toy(Actor):
    def __init__(self, name: str, subs: list[str], first: list[str] = (), reply: dict[str, str] | None = None):
        super().__init__()
        self.name, self.subs, self.first, self.reply = name, subs, list(first), reply or {}
        self.got: list[str] = []
        self.peers: list[tuple[str, bool]] = []

    def subscriptions(self):
        return self.subs

    def start(self, out):
        for key in self.first:
            out.publish(key, b"x")

    def on_message(self, key, payload, out):
        self.got.append(key)
        if key in self.reply:
            out.publish(self.reply[key], b"y")

    def on_peer(self, name, alive, out):
        self.peers.append((name, alive))

    @property
    def done(self):
        return True


def test_the_bus_delivers_in_publish_order_to_every_matching_subscriber():
    a = Toy("a", ["b/**"], first=["a/1", "a/2"])
    b = Toy("b", ["a/*"], reply={"a/1": "b/x/1"})
    c = Toy("c", ["a/2", "b/*/1"])
    order = []
    bus = InMemoryBus([a, b, c])
    bus.run(order.append)
    assert order == ["a/1", "a/2", "b/x/1"]  # FIFO: b's reply comes after what was queued first
    assert b.got == ["a/1", "a/2"] and c.got == ["a/2", "b/x/1"] and a.got == ["b/x/1"]
    assert (a.published, b.published, bus.published, bus.delivered) == (2, 1, 3, 5)


def test_a_killed_actor_is_mourned_silenced_and_never_comes_back():
    a = Toy("a", ["b/*"])
    b = Toy("b", ["a/*"], first=["b/1"])
    bus = InMemoryBus([a, b])
    out_b = bus.outbox(b)
    bus.kill(b)
    assert a.peers == [("b", False)]
    out_b.publish("b/2", b"late")  # from beyond: dropped
    bus.attach(b)  # a dead process does not come back
    assert b not in bus.actors and a.peers == [("b", False)]
    bus.run()
    assert a.got == [] and bus.published == 0


def test_detach_and_attach_are_a_freeze_and_a_thaw():
    a = Toy("a", ["b/*"])
    b = Toy("b", ["a/*"])
    bus = InMemoryBus([a, b])
    bus.detach(b)
    bus.outbox(a).publish("a/1", b"lost")
    bus.run()
    assert b.got == []  # what is sent meanwhile is lost
    bus.attach(b)
    assert a.peers == [("b", False), ("b", True)]
    bus.outbox(a).publish("a/2", b"heard")
    bus.run()
    assert b.got == ["a/2"]


# --- the world -----------------------------------------------------------------------

def test_the_world_waits_for_every_state_then_serves_each_uav_and_the_truth():
    # target 0 right under UAV 0's start, so that step 0 has a detection to check
    sc = scenario(**{"targets.positions": [[22.0, 24.0]] + [list(p) for p in load_scenario("paper-static").targets.positions[1:]]})
    w, out = WorldActor(sc), Box()
    w.on_message(keys.state(0), state(0, 0, sc), out)
    w.on_message(keys.state(1), state(0, 1, sc), out)
    assert out.take() == [] and w.k == 0  # the barrier holds
    w.on_message(keys.state(2), state(0, 2, sc), out)
    sent = out.take()
    assert [k for k, _ in sent] == [keys.detections(0), keys.detections(1), keys.detections(2), keys.WORLD_TRUTH]
    for i, (_, d) in enumerate(sent[:3]):
        assert isinstance(d, Detections) and d.step == 0 and d.uav == i and d.served == (0, 1, 2)
        w_x, w_y = sc.sensor.noise_box_m
        for det in d.detections:  # each box is y - [w]: as wide as the noise box, and holds the truth
            x0, y0, x1, y1 = det.box
            tx, ty = sc.targets.positions[det.target]
            assert (x1 - x0, y1 - y0) == pytest.approx((2 * w_x, 2 * w_y))
            assert x0 <= tx <= x1 and y0 <= ty <= y1
    assert [d.target for d in sent[0][1].detections] == [0]
    truth = sent[3][1]
    assert isinstance(truth, Truth) and truth.step == 0 and [u[0] for u in truth.uavs] == [0, 1, 2]
    assert [c for _, x, y in truth.targets for c in (x, y)] == pytest.approx([c for p in sc.targets.positions for c in p])
    assert w.k == 1


def test_the_world_rejects_what_does_not_belong_and_steps_without_the_dead():
    sc = scenario()
    w, out = WorldActor(sc), Box()
    for i in range(3):
        w.on_message(keys.state(i), state(0, i, sc), out)
    out.take()
    w.on_message(keys.state(0), state(0, 0, sc), out)  # a step that is over
    w.on_message(keys.state(1), b"{not json", out)
    w.on_message(keys.state(2), state(0, 1, sc), out)  # key and payload disagree
    assert sum(w.rejected.values()) == 3 and out.take() == []
    w.on_message(keys.state(0), state(1, 0, sc), out)
    w.on_message(keys.state(1), state(1, 1, sc), out)
    assert out.take() == []
    w.on_peer("uav/2", False, out)  # UAV 2 dies: the world no longer waits for it
    sent = out.take()
    assert [k for k, _ in sent] == [keys.detections(0), keys.detections(1), keys.WORLD_TRUTH]
    assert sent[0][1].served == (0, 1)


class Clock:
    """The wall clock a real transport gives an actor, moved by the test."""

    def __init__(self):
        self.t = 1000.0

    def __call__(self) -> float:
        return self.t


def test_in_lockstep_the_world_waits_out_a_token_the_scenario_did_not_take():
    sc = scenario()
    w, out, clock = WorldActor(sc), Box(), Clock()
    w.clock = clock
    for i in range(3):
        w.on_message(keys.state(i), state(0, i, sc), out)
    out.take()
    w.on_message(keys.state(0), state(1, 0, sc), out)
    w.on_message(keys.state(1), state(1, 1, sc), out)
    w.on_peer("uav/2", False, out)  # a router restarted, a link stalled past its lease
    clock.t += AWAY_S - 1
    w.on_tick(clock.t, out)
    assert out.take() == [] and w.k == 1  # still waiting for UAV 2
    w.on_peer("uav/2", True, out)  # the link is back, and so is what was in flight
    w.on_message(keys.state(2), state(1, 2, sc), out)
    sent = out.take()
    assert [k for k, _ in sent] == [keys.detections(0), keys.detections(1), keys.detections(2), keys.WORLD_TRUTH]
    assert w.stats()["waited_out"] == 1
    # Gone for longer than AWAY_S: the world steps on without it.
    w.on_message(keys.state(0), state(2, 0, sc), out)
    w.on_message(keys.state(1), state(2, 1, sc), out)
    w.on_peer("uav/2", False, out)
    clock.t += AWAY_S + 0.1
    w.on_tick(clock.t, out)
    assert [m.served for k, m in out.take() if k == keys.detections(0)] == [(0, 1)]


def test_a_kill_or_freeze_of_the_scenario_is_not_waited_for():
    sc = scenario(**{"faults.kills": [{"uav": 2, "at_step": 1}], "faults.freezes": [{"uav": 1, "at_step": 3, "steps": 2}]})
    assert sc.faults.scheduled_out(2, 0) and not sc.faults.scheduled_out(1, 0) and sc.faults.scheduled_out(1, 2)
    w, out = WorldActor(sc), Box()
    w.clock = Clock()
    for i in range(3):
        w.on_message(keys.state(i), state(0, i, sc), out)
    out.take()
    w.on_message(keys.state(0), state(1, 0, sc), out)
    w.on_message(keys.state(1), state(1, 1, sc), out)
    w.on_peer("uav/2", False, out)  # killed at step 1, as the scenario says: no wait
    assert [m.served for k, m in out.take() if k == keys.detections(0)] == [(0, 1)]


def _served(out):
    return [m.served for k, m in out.take() if k == keys.detections(0)]


@pytest.mark.parametrize("back", [True, False])
def test_in_lockstep_the_world_waits_for_a_frozen_uav_at_the_step_it_is_back(back):
    sc = scenario(**{"faults.freezes": [{"uav": 1, "at_step": 0, "steps": 2}]})
    assert sc.faults.freezes[0].back_step == 2
    w, out = WorldActor(sc), Box()
    w.clock = Clock()
    for i in range(3):
        w.on_message(keys.state(i), state(0, i, sc), out)
    w.on_peer("uav/1", False, out)  # frozen, as the scenario says: not waited for while away
    assert _served(out) == [(0, 1, 2)]
    for i in (0, 2):
        w.on_message(keys.state(i), state(1, i, sc), out)
    assert _served(out) == [(0, 2)]
    for i in (0, 2):
        w.on_message(keys.state(i), state(2, i, sc), out)
    assert out.take() == [] and w.k == 2  # step 2 waits for UAV 1, however long it takes to wake
    if back:
        w.on_message(keys.state(1), state(2, 1, sc), out)  # its token may come after its state
        assert _served(out) == [(0, 1, 2)] and not w.rejected
    else:
        w.clock.t += AWAY_S + 0.1
        w.on_tick(w.clock.t, out)
        assert _served(out) == [(0, 2)]


def test_in_lockstep_a_uav_waits_out_a_neighbour_gone_unscheduled():
    from setfleet.agents.node import AWAY_S

    sc = scenario()
    uavs = [UavActor(sc, i) for i in range(3)]
    outs = [Box() for _ in uavs]
    clock = Clock()
    for u, o in zip(uavs, outs):
        u.clock = clock
        u.start(o)
        o.take()
        u.on_message(keys.detections(u.uav), detections_for(sc, u.uav), o)
    ests = [o.take() for o in outs]
    u0, out = uavs[0], outs[0]
    u0.on_message(keys.estimate(1), ests[1][0][1].encode(), out)
    u0.on_peer("uav/2", False, out)
    u0.on_peer("world", False, out)
    clock.t += AWAY_S - 1
    u0.on_tick(clock.t, out)
    assert out.take() == [] and not u0.done  # waits for UAV 2, and for the world
    u0.on_peer("world", True, out)
    u0.on_peer("uav/2", True, out)
    u0.on_message(keys.estimate(2), ests[2][0][1].encode(), out)
    sent = out.take()
    # the next state first: the world steps while the UAV encodes its fused sets
    assert [k for k, _ in sent] == [keys.state(0), keys.fused(0)]
    assert {l.sender: l.status for l in sent[1][1].links} == {1: "delivered", 2: "delivered"}


@pytest.mark.parametrize("at_step", [0, 1])
def test_a_uav_killed_by_the_scenario_stays_silent_until_its_kill_lands(at_step):
    # Over processes the SIGKILL lands a moment after the UAV halts; under load its
    # neighbours may be steps ahead by then. Their estimates must not make it catch up.
    sc = scenario(steps=8, **{"faults.kills": [{"uav": 0, "at_step": at_step}]})
    others = [UavActor(sc, i) for i in (1, 2)]
    ahead = []
    for u in others:
        o = Box()
        u.start(o)
        o.take()
        u.on_message(keys.detections(u.uav), detections_for(sc, u.uav), o)
        ahead.append(o.take()[0][1])
    u0, out = UavActor(sc, 0), Box()
    u0.start(out)
    if at_step == 1:
        u0.on_message(keys.detections(0), detections_for(sc, 0), out)
        for e in ahead:
            u0.on_message(keys.estimate(e.uav), e.encode(), out)
        assert [k for k, _ in out.take()] == [keys.state(0), keys.estimate(0), keys.fused(0)]  # its last sets
    assert u0.halted and out.take() == []
    for step in (4, 5):
        for e in ahead:
            later = Estimate(**{**e.__dict__, "step": step})
            u0.on_message(keys.estimate(e.uav), later.encode(), out)
    assert out.take() == [] and u0.halted and u0.resyncs == 0


def test_the_world_finishes_after_its_last_step():
    sc = scenario(steps=2)
    w, out = WorldActor(sc), Box()
    for k in range(2):
        assert not w.done
        for i in range(3):
            w.on_message(keys.state(i), state(k, i, sc), out)
    assert w.done and [m.step for k, m in out.take() if k == keys.WORLD_TRUTH] == [0, 1]


# --- a UAV ---------------------------------------------------------------------------

def detections_for(sc, uav: int, step: int = 0, served=(0, 1, 2)) -> bytes:
    w, out = WorldActor(sc), Box()
    for i in served:
        w.on_message(keys.state(i), state(step, i, sc), out)
    return next(m for k, m in out.sent if k == keys.detections(uav)).encode()


def test_a_lone_uav_corrects_fuses_and_moves_on_its_own_detections():
    sc = scenario(**{"comms.graph": "none"})
    u, out = UavActor(sc, 0), Box()
    u.start(out)
    [(key, st)] = out.take()
    x, y, h = sc.uavs.start[0]
    assert key == keys.state(0) and (st.step, st.x, st.y, st.heading) == (0, x, y, h)
    u.on_message(keys.detections(0), detections_for(sc, 0), out)
    sent = out.take()
    assert [k for k, _ in sent] == [keys.estimate(0), keys.state(0), keys.fused(0)]
    est, nxt, fused = (m for _, m in sent)
    assert isinstance(est, Estimate) and isinstance(fused, Fused) and est.step == fused.step == 0
    # no neighbour: the fused sets are its own, and Zbar lost what the camera saw; the
    # estimate carries them without the buildings' holes, which the fused sets keep
    holes = sum(len(p.interiors) for p in getattr(sc.free_space, "geoms", [sc.free_space]))
    assert holes > 0 and len(est.undetected.interiors) == 0 and len(fused.undetected.interiors) == holes
    assert fused.undetected.equals(est.undetected.intersection(sc.free_space))
    assert fused.undetected.area < sc.free_space.area
    assert fused.phi >= 0 and fused.fov.area > 0
    assert nxt.step == 1 and math.dist((nxt.x, nxt.y), (x, y)) == pytest.approx(sc.uavs.speed_mps * sc.period_s)


def test_a_uav_waits_for_its_neighbours_and_fusion_only_shrinks_its_sets():
    sc = scenario()
    uavs = [UavActor(sc, i) for i in range(3)]
    outs = [Box() for _ in uavs]
    for u, o in zip(uavs, outs):
        u.start(o)
        o.take()
        u.on_message(keys.detections(u.uav), detections_for(sc, u.uav), o)
    ests = [o.take() for o in outs]
    assert all([k for k, _ in e] == [keys.estimate(i)] for i, e in enumerate(ests))  # then each waits
    own = ests[0][0][1]
    u0, out = uavs[0], outs[0]
    u0.on_message(keys.estimate(1), ests[1][0][1].encode(), out)
    assert out.take() == []  # still waiting for UAV 2
    u0.on_message(keys.estimate(2), ests[2][0][1].encode(), out)
    sent = out.take()
    assert [k for k, _ in sent] == [keys.state(0), keys.fused(0)]
    fused = sent[1][1]
    assert own.undetected.buffer(1e-6).covers(fused.undetected)  # fusion intersects: it never grows
    assert fused.undetected.area <= min(e[0][1].undetected.area for e in ests) + 1e-6
    assert {l.sender: l.status for l in fused.links} == {1: "delivered", 2: "delivered"}


def test_a_uav_refuses_an_estimate_from_outside_its_neighbourhood():
    sc = scenario(**{"comms.graph": "line"})  # 0 - 1 - 2
    u, out = UavActor(sc, 0), Box()
    assert u.subscriptions() == [keys.detections(0), keys.estimate(1)]
    u.start(out)
    far = UavActor(sc, 2)
    far.start(Box())
    fbox = Box()
    far.on_message(keys.detections(2), detections_for(sc, 2), fbox)
    est2 = fbox.sent[0][1]
    u.on_message(keys.estimate(2), est2.encode(), out)
    assert sum(u.rejected.values()) == 1


def test_a_uav_of_an_imperfect_detector_refuses_sets_cut_from_a_shared_base():
    # Cuts come only with a perfect detector (agents/shared.py): a UAV that keeps layers
    # has no base to take them from, and counts such an estimate as bad input.
    sc = scenario(**{"sensor.max_misses": 1, "sensor.detection_probability": 0.9})
    u, out = UavActor(sc, 0), Box()
    u.start(out)
    u.on_message(keys.detections(0), detections_for(sc, 0), out)
    out.take()
    forged = Estimate(0, 1, 0.0, 0.0, 0.0, {}, Cut(box(0, 0, 1, 1)), base=bytes(16))
    u.on_message(keys.estimate(1), forged.encode(), out)
    assert sum(u.rejected.values()) == 1 and out.take() == []
