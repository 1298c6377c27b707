"""One UAV as an actor: the lockstep loop of docs/architecture.md section 2, steps 1, 3, 4.

At step k the UAV has its predicted sets k|k-1. It publishes its state, waits for the
world's detections, corrects (eqs 8-11) and publishes its estimate; it waits for the
step-k estimate of every live neighbour, passes each through the link model, fuses
what is delivered (eqs 12-13) together with late estimates due now (predicted forward
to k first) and plans. It then publishes its state of step k + 1 (the world's step
needs only that), the fused sets of step k with Phi, FoV and plan, and predicts.
"""

from __future__ import annotations

import logging
import time
from collections import defaultdict
from contextlib import contextmanager

from setfleet.agents import estimator as E, geometry as G, holes as H
from setfleet.agents.dynamics import Pose, step
from setfleet.agents.model import derive
from setfleet.agents.planners import make_planner
from setfleet.agents.planners.base import Guarded, Neighbour, PlanContext
from setfleet.agents.shared import SharedBases
from setfleet.protocol import graph, keys
from setfleet.protocol.bus import Actor, Outbox
from setfleet.protocol.links import LinkModel
from setfleet.protocol.messages import Detections, Estimate, Fused, Layers, Link, State
from setfleet.protocol.scenario import Scenario

log = logging.getLogger(__name__)

# A Zbar or Z_j with more vertices than this, counted without the buildings' holes (as sent), is
# outer-simplified by SIMPLIFY_TOL_M (agents/simplify.py; below the cap, sets are exact; the holes go
# back exact after). Every set is decoded, fused and encoded by every neighbour each step, so the caps
# set the cost: on paper-moving, 256 against 1500 halves the CPU and the log for 0.7 % more mean Phi;
# a Z_j (a blob around one target) needs fewer: 128 cuts 15 % of the CPU of 24 UAVs on a ring for 0.1 %
# more Phi on paper-moving. With static targets sets only shrink, and their vertices grow only with
# what the cameras cut out: there the larger cap keeps Zbar from ever growing in a 100-step run.
MAX_SET_VERTICES = 256
MAX_TARGET_VERTICES = 128
MAX_SET_VERTICES_STATIC = 1500
SIMPLIFY_TOL_M = 0.25
LAYER_VERTEX_SCALE = 0.75  # C_0 .. C_{q-1} of moving sets: 10 % of a q = 3 log; half lost clearing (README)
WORLD_GONE_S = 3.0  # realtime: the world's token gone this long, the run is over for this UAV
# Lockstep: a peer whose token goes without the scenario taking it off (a router restarted, a link
# stalled past its lease) is waited for this long, and what it sent meanwhile is recovered by the bus:
# lockstep loses nothing. The world's AWAY_S, plus time for its own verdict to arrive first. Not
# for a peer that said it left for good (on_left).
AWAY_S = 20.0
CATCH_UP_S = 0.05  # left behind: the UAV rejoins from the newest step heard this long after the first


class UavActor(Actor):
    def __init__(self, scenario: Scenario, uav: int, wall_period_s: float | None = None):
        super().__init__()
        self.wall_period_s = wall_period_s  # None: lockstep; else realtime, deadlines
        self.deadline: float | None = None
        self.overdue: list[tuple[Estimate, float]] = []  # realtime: estimates past their step
        self.scenario, self.uav = scenario, uav
        self.stops_on_error = True  # a step it could not finish would hold every lockstep peer: a dead peer is better
        self.name = f"uav/{uav}"
        self.model = derive(scenario, uav)
        self.sensor, self.motion, self.free = self.model.sensor, self.model.motion, self.model.free
        moving = self.motion.reach_m > 0
        self.max_vertices = MAX_SET_VERTICES if moving else MAX_SET_VERTICES_STATIC
        self.max_target_vertices = MAX_TARGET_VERTICES if moving else MAX_SET_VERTICES_STATIC
        self.layer_scale = LAYER_VERTEX_SCALE if moving else 1.0
        self.links = LinkModel(scenario.faults, scenario.seed)
        self.planner = Guarded(make_planner(scenario, uav, self.model))
        self.neighbours = self.model.neighbours
        self.live = set(self.neighbours)  # alive, by liveliness
        self.waiting_for: set[int] = set()  # neighbours served at this step
        self.pose = Pose(*scenario.uavs.start[uav])
        self.max_misses = scenario.sensor.max_misses
        self.false_alarms = scenario.sensor.false_alarm_rate > 0
        self.sets = E.initial(self.free, self.max_misses, self.false_alarms)  # predicted k|k-1
        # With moving targets, a tentative target whose set has outgrown a footprint goes
        # back into Zbar when that costs Phi less than the set, and one that one pass can
        # no longer refute (q > 0) when Zbar already holds it (estimator.fold).
        fp, move = self.sensor.footprint(0.0, 0.0, scenario.uavs.altitude_m, 0.0), scenario.uavs.speed_mps * scenario.period_s
        self.fold_m2 = fp.area if self.false_alarms and moving else None
        self.fold_early_m2 = E.refutable_area(fp, self.max_misses, move) if self.fold_m2 is not None else None
        self.local: E.SetEstimate | None = None  # k|k, after correction
        # What goes on the wire and into fusion: the local sets without the free space's
        # holes (agents/holes.py); fusion puts them back.
        self.holes = H.Holes(self.free)
        self.wire: E.SetEstimate | None = None
        # Shared bases (agents/shared.py): the sets sent as cuts of the base, and
        # ``shared``, this UAV's own sets as it fuses them (as its neighbours take them).
        plain = self.max_misses == 0 and not self.false_alarms
        self.bases = SharedBases(self.free, plain and scenario.comms.shared_bases
                                 and graph.fuses_as_its_neighbours(scenario.comms, scenario.uavs.count, uav))
        self.shared: E.SetEstimate | None = None
        self.k = 0
        self.phase = "idle"  # idle -> detections -> neighbours -> (next step) ... -> done
        # step -> sender -> (estimate, wall time it is available at: receipt + injected latency)
        self.inbox: dict[int, dict[int, tuple[Estimate, float]]] = defaultdict(dict)
        self.late: dict[int, list[Estimate]] = defaultdict(list)  # fuse step -> delayed estimates
        self.known: dict[int, Neighbour] = {}  # last delivered pose and plan per neighbour
        self.plan: tuple[tuple[float, float], ...] = ()
        self.flags = 0  # the planners' flags for the fleet: this UAV's and every one heard (Estimate.flags)
        self.fov = None
        self.resyncs = 0
        self.resync_lead = 2  # steps ahead of the fleet to rejoin at; doubles on a miss
        self.world_gone_since: float | None = None
        self.away: dict[int, float] = {}  # lockstep: neighbour -> when its token went, still waited for
        self.ahead: int | None = None  # the newest step heard from a fleet this UAV fell behind
        self.ahead_at = 0.0  # when the first of those came
        self.skipped = 0  # realtime: steps the world did not serve in time
        # Faults of [faults] that concern this UAV. At a kill it halts after its fused
        # sets of the step before; at a freeze it pauses once its state is out. Either
        # way the executor (or the supervisor) does the rest at a point that does not
        # depend on timing: kill, or stop and later resume.
        f = scenario.faults
        self.kill_at = f.kill_step(uav)
        self.freeze_at = {fr.at_step for fr in f.freezes if fr.uav == uav}
        # Lockstep: where the scenario brings each UAV back from a freeze (the world waits
        # for it there), and the step this one last came back at.
        self.back_steps = {j: f.back_steps(j) for j in range(scenario.uavs.count)} if wall_period_s is None else {}
        self.back_at = -1
        self.paused = False
        self.held: list[tuple[str, bytes]] = []
        # Seconds per phase, one entry a step: measurement only (the bench reads them); no decision depends on them.
        self.timings: dict[str, list[float]] = defaultdict(list)
        self._waiting_since: float | None = None

    @contextmanager
    def _timed(self, phase: str):
        t = time.perf_counter()
        try:
            yield
        finally:
            self.timings[phase].append(time.perf_counter() - t)

    def stats(self) -> dict:
        # REPAIRS is per process: in a processes run, this UAV's.
        return {"timings": dict(self.timings), "resyncs": self.resyncs, "skipped": self.skipped, "repairs": dict(G.REPAIRS),
                "cuts": dict(self.bases.counts), "planner_errors": self.planner.errors, "planner_first_error": self.planner.first}

    # --- actor interface ------------------------------------------------------------
    def subscriptions(self) -> list[str]:
        return [keys.detections(self.uav)] + [keys.estimate(j) for j in self.neighbours]

    def required_peers(self) -> list[str]:
        return ["world", "recorder"] + [f"uav/{j}" for j in self.neighbours]

    def doomed_peers(self) -> list[str]:
        return [f"uav/{k.uav}" for k in self.scenario.faults.kills if k.at_step == 0]

    @property
    def done(self) -> bool:
        return self.phase == "done"

    @property
    def halted(self) -> bool:
        """Waiting to be killed: nothing more will come from this UAV."""
        return self.phase == "halted"

    def start(self, out: Outbox) -> None:
        if self.kill_at == 0:
            self.phase = "halted"
            return
        self.phase = "detections"
        self._publish_state(out)

    @property
    def realtime(self) -> bool:
        return self.wall_period_s is not None

    def _available_at(self, msg: Estimate) -> float:
        if not self.realtime or self.clock is None:
            return 0.0
        return self.clock() + self.links.latency_s(msg.uav, self.uav, msg.step)

    def on_tick(self, now_s: float, out: Outbox) -> None:
        gone_s = WORLD_GONE_S if self.realtime else AWAY_S
        if self.world_gone_since is not None and now_s - self.world_gone_since > gone_s and not self.paused:
            log.warning("%s: the world is gone at step %d; stopping", self.name, self.k)
            self.phase = "done"
            return
        if self.ahead is not None and now_s - self.ahead_at >= CATCH_UP_S and not self.paused:
            step, self.ahead = self.ahead, None
            self._catch_up(step, out)
        for j in [j for j, t in self.away.items() if now_s - t > AWAY_S]:
            log.warning("%s: uav/%d unreachable for %.0f s; fusing without it", self.name, j, AWAY_S)
            del self.away[j]
            self.live.discard(j)
            self._try_fuse(out)
        if not self.realtime or self.paused or self.deadline is None:
            return
        if self.phase == "neighbours":
            self._try_fuse(out)
        elif self.phase == "detections" and now_s > self.deadline + self.wall_period_s:
            # The world did not serve this step in time: nothing seen is nothing
            # learnt, the predicted sets stand as they are.
            self.deadline += self.wall_period_s
            self.waiting_for = set(self.neighbours)
            self.local = self.sets
            self.wire = H.fill(self.local, self.holes)
            self.fov = G.EMPTY
            out.publish(keys.estimate(self.uav), self._estimate(Estimate, self._share()).encode())
            self._waiting_since = time.perf_counter()
            self.phase = "neighbours"
            self.skipped += 1
            self._try_fuse(out)

    def resume(self, out: Outbox) -> None:
        """Back from a freeze: what arrived meanwhile is handled now, in order. In lockstep
        it rejoins at the step the scenario brings it back at, which the world waits for."""
        self.paused = False
        self.bases.in_sync = False  # the fleet went on without this UAV
        back = [s for s in self.back_steps.get(self.uav, ()) if s > self.k]
        if back:
            self.back_at = min(back)
            self._resync(self.back_at, out)
        held, self.held = self.held, []
        for key, payload in held:
            self.on_message(key, payload, out)

    def on_left(self, name: str, out: Outbox) -> None:
        if name.startswith("uav/"):
            self.live.discard(int(name.split("/")[1]))  # so that on_peer does not wait for it
        self.on_peer(name, False, out)

    def on_peer(self, name: str, alive: bool, out: Outbox) -> None:
        if name == "world":
            # No world, no detections: nothing more to do, once it is gone for good (a
            # link can drop and come back, after a freeze).
            self.world_gone_since = None if alive else (self.clock() if self.clock else None)
            return
        if not name.startswith("uav/"):
            return
        j = int(name.split("/")[1])
        if j not in self.neighbours:
            return
        if alive:
            self.live.add(j)
            self.away.pop(j, None)
        elif not self.realtime and self.clock is not None and j in self.live and not self.scenario.faults.scheduled_out(j, self.k):
            self.away.setdefault(j, self.clock())
        else:
            self.away.pop(j, None)
            self.live.discard(j)
            self._try_fuse(out)

    def on_message(self, key: str, payload: bytes, out: Outbox) -> None:
        if self.halted:
            # Killed by the scenario, the SIGKILL still to land: under load the others may
            # be steps ahead by then, and an estimate from there would make it catch up and
            # publish again (a kill at step 0 then showed up in the log).
            return
        if self.paused:
            self.held.append((key, payload))
            return
        t = time.perf_counter()
        msg = self.decode(key, payload)
        if msg is None:
            return
        if msg.step < self.back_at:
            return  # sent while this UAV was frozen, for a step it does not take part in
        self.timings["decode"].append(time.perf_counter() - t)
        if isinstance(msg, Detections):
            self._on_detections(msg, out)
        elif isinstance(msg, Estimate) and not isinstance(msg, Fused):
            at = self._available_at(msg)
            if msg.uav not in self.neighbours:
                self.reject(key, f"UAV {msg.uav} is not a neighbour")
            elif msg.has_cuts and not self.bases.enabled:
                self.reject(key, "sets cut from a shared base, in a run whose detector is imperfect")
            elif self.realtime and msg.step < self.k:
                # It missed its deadline: used later, predicted forward, as a stale one.
                self.overdue.append((msg, at))
            elif msg.step < self.k - self.scenario.faults.delay_steps:
                self.reject(key, f"estimate of step {msg.step} is stale (now {self.k})")
            elif msg.step >= self.scenario.steps:
                self.reject(key, f"estimate of step {msg.step}, past the run's last step")
            elif msg.step > self.k + 1:
                # A served neighbour is never more than one step ahead: this UAV was left
                # behind (frozen, or its state came too late). Catch up instead of waiting.
                if self.clock is None:
                    self._catch_up(msg.step, out)
                else:
                    # Over Zenoh what was missed comes first, in a burst (the bus recovers it
                    # in order): rejoin from the newest step heard CATCH_UP_S after the first.
                    if self.ahead is None:
                        self.ahead_at = self.clock()
                    self.ahead = max(self.ahead or 0, msg.step)
                if msg.step >= self.k - self.scenario.faults.delay_steps:
                    self.inbox[msg.step][msg.uav] = (msg, at)
            elif msg.step in self.inbox and msg.uav in self.inbox[msg.step]:
                self.reject(key, f"second estimate from UAV {msg.uav} for step {msg.step}")
            else:
                self.inbox[msg.step][msg.uav] = (msg, at)
                self._try_fuse(out)
        else:
            self.reject(key, f"unexpected {type(msg).__name__}")

    # --- the step -----------------------------------------------------------------
    def _state(self, k: int, pose: Pose) -> bytes:
        return State(k, self.uav, pose.x, pose.y, self.scenario.uavs.altitude_m, pose.heading).encode()

    def _publish_state(self, out: Outbox) -> None:
        out.publish(keys.state(self.uav), self._state(self.k, self.pose))
        self._frozen_after_state()

    def _frozen_after_state(self) -> None:
        """A freeze of the fault plan starts once the state of its step is out."""
        if self.k in self.freeze_at:
            self.freeze_at.discard(self.k)
            self.paused = True

    def _on_detections(self, msg: Detections, out: Outbox) -> None:
        if self.phase != "detections" or msg.step != self.k:
            self.reject(keys.detections(self.uav), f"detections for step {msg.step} while at {self.k} ({self.phase})")
            return
        p, z = self.pose, self.scenario.uavs.altitude_m
        self.fov = self.sensor.visible(p.x, p.y, z, p.heading)
        boxes = [(d.target, G.grown_box(d.box)) for d in msg.detections]
        self.waiting_for = set(msg.served) & set(self.neighbours) if msg.served else set(self.neighbours)
        for j in self.waiting_for - self.live:
            if msg.step in self.back_steps.get(j, ()):
                # Served back from its freeze: its estimate is on its way, though its token
                # may not be yet; waited for like a neighbour whose link dropped.
                self.live.add(j)
                if self.clock is not None:
                    self.away.setdefault(j, self.clock())
        if msg.deadline is not None:
            self.deadline = msg.deadline
        self.resync_lead = 2
        with self._timed("correct"):
            self.local = E.correct(self.sets, self.fov, boxes, self.free, (self.uav, self.k),
                                   whole_buildings=self.motion.reach_m > 0)
        with self._timed("encode"):
            self.wire = H.fill(self.local, self.holes)
            payload = self._estimate(Estimate, self._share()).encode()
        out.publish(keys.estimate(self.uav), payload)
        self._waiting_since = time.perf_counter()
        self.phase = "neighbours"
        self._try_fuse(out)

    def _share(self) -> E.SetEstimate:
        """The wire sets to send, in full or as cuts (and ``shared``, as fused here)."""
        send, self.shared = self.bases.outgoing(self.sets, self.wire, self.k)
        return send

    def _estimate(self, cls, sets: E.SetEstimate, **extra):
        p = self.pose
        if cls is Estimate and self.bases.id is not None:
            extra["base"] = self.bases.id
        if not sets.plain:
            if cls is Estimate:
                # Only the estimate carries C_0 .. C_{q-1}: the neighbours fuse them. The
                # fused message, for the log, carries C_q: its layers are what this UAV
                # fused from the logged estimates, and they were most of a q = 3 log
                # (docs/architecture.md, section 8).
                extra["layers"] = sets.layers
            if sets.tentative is not None:
                extra["tentative"] = dict(sets.tentative)
                extra["proven_false"] = tuple(sorted(sets.proven_false))
        return cls(self.k, self.uav, p.x, p.y, p.heading, dict(sets.targets), sets.undetected, self.plan, flags=self.flags, **extra)

    def _sets_of(self, msg: Estimate) -> E.SetEstimate:
        """A neighbour's sets as this UAV's estimator takes them. Without layers (or with
        a count other than this UAV's q), each of its sets stands for every layer, which
        still holds what it claims; without tentative ids, its targets count as confirmed."""
        if self.max_misses == 0 and not self.false_alarms:
            return self.bases.resolve(msg)
        layers = msg.layers if (msg.layers is not None and len(msg.layers.undetected) == self.max_misses) else None
        if self.max_misses > 0 and layers is None:
            layers = Layers((msg.undetected,) * self.max_misses, {j: (z,) * self.max_misses for j, z in msg.targets.items()})
        if self.max_misses == 0:
            layers = None
        tentative = (msg.tentative or {}) if self.false_alarms else None
        return E.SetEstimate(msg.targets, msg.undetected, layers, tentative, frozenset(msg.proven_false or ()))

    def _try_fuse(self, out: Outbox) -> None:
        if self.phase != "neighbours":
            return
        got = self.inbox.get(self.k, {})
        now = self.clock() if (self.realtime and self.clock is not None) else 0.0
        missing = [j for j in self.waiting_for & self.live if j not in got or got[j][1] > now]
        if missing and not (self.realtime and self.deadline is not None and now >= self.deadline):
            return
        if self.realtime:
            # Past the deadline: what is not in yet is used later, as a stale estimate.
            for j in list(got):
                if got[j][1] > now:
                    self.overdue.append(got.pop(j))
        if self._waiting_since is not None:
            self.timings["wait"].append(time.perf_counter() - self._waiting_since)
            self._waiting_since = None
        k = self.k
        received: list[E.SetEstimate] = []
        links: list[Link] = []
        # Shared bases: this UAV's next estimate may go as cuts only if its fused sets are
        # those of every neighbour, as far as it can tell: every neighbour expected at this
        # step delivered on time, from the base this UAV holds, and nothing came late.
        expected = self.waiting_for & self.live
        sync = self.bases.enabled
        for j in self.neighbours:
            msg = got.get(j, (None, 0.0))[0]
            if msg is None:
                links.append(Link(j, "delayed" if any(m.uav == j for m, _ in self.overdue) else "lost"))
                sync = sync and j not in expected
                continue
            if not graph.in_range(self.scenario.comms, (self.pose.x, self.pose.y), (msg.x, msg.y)):
                links.append(Link(j, "out_of_range"))
                sync = False
                continue
            d = self.links.decide(j, self.uav, k)
            if d.status != "delivered":
                links.append(Link(j, d.status))
                sync = False
            elif d.delay > 0:
                self.late[k + d.delay].append(msg)
                links.append(Link(j, "delayed", d.delay))
                sync = False
            else:
                received.append(self._sets_of(msg))
                self._remember(msg)
                links.append(Link(j, "delivered"))
                sync = sync and self.bases.holds(msg)
        due = [m for m, at in self.overdue if at <= now]
        self.overdue = [(m, at) for m, at in self.overdue if at > now]
        for msg in sorted(self.late.pop(k, []) + due, key=lambda m: (m.uav, m.step)):
            # Sets of step k - d hold the targets at k - d: predict them to k first (a set
            # rebuilt from a cut, first rebuilt: prediction takes sets).
            sets = self._sets_of(msg)
            sets = E.SetEstimate({j: G.meet([z]) for j, z in sets.targets.items()}, G.meet([sets.undetected]),
                                 sets.layers, sets.tentative, sets.proven_false)
            received.append(E.predict(sets, self.motion, k - msg.step))
            self._remember(msg)
            links.append(Link(msg.uav, "delivered", k - msg.step))
            sync = False
        self.bases.in_sync = sync
        with self._timed("fuse"):
            # Simplified without the buildings' holes, which then go back exact (moving targets: in the
            # published sets only, see holes.restore): the cap counts the vertices the fleet cut.
            fused = E.fuse(self.shared, received) if received else self.wire
            if self.fold_m2 is not None:
                fused = E.fold(fused, self.scenario.planner.alpha, self.fold_m2, self.fold_early_m2)
            fused = E.bound_complexity(fused, self.max_vertices, SIMPLIFY_TOL_M, self.max_target_vertices, self.layer_scale)
            fused = H.restore(fused, self.holes, layers=self.motion.reach_m == 0)
        ctx = PlanContext(self.uav, k, self.pose, fused, tuple(self.known[j] for j in sorted(self.known)), self.scenario, self.sensor, self.flags)
        with self._timed("plan"):
            plan = self.planner.plan(ctx)
        self.plan = plan.positions
        self.flags |= plan.flags
        phi = E.phi(fused, self.scenario.planner.alpha)
        last, halts = k == self.scenario.steps - 1, self.kill_at == k + 1
        if not (last or halts):
            # The world waits for every UAV's next pose, and nothing else, to take its
            # step: it goes first, so that the world steps while this UAV encodes its
            # fused sets and predicts (paper-moving over Zenoh: see README, Speed).
            u = self.scenario.uavs
            nxt = step(self.pose, plan.turns[0], u.speed_mps, self.scenario.period_s, u.max_turn_rad)
            out.publish(keys.state(self.uav), self._state(k + 1, nxt))
        with self._timed("encode_fused"):
            payload = self._estimate(Fused, fused, phi=phi, fov=self.fov, links=tuple(links)).encode()
        out.publish(keys.fused(self.uav), payload)
        self.inbox.pop(k, None)
        if last:
            self.phase = "done"
            return
        if halts:
            self.phase = "halted"
            return
        self.pose = nxt
        with self._timed("predict"):
            # Moving targets: grown without the buildings' holes, which the growth puts
            # back (it meets the free space), at a third of the vertices (agents/holes.py).
            self.sets = E.predict(H.fill(fused, self.holes) if self.motion.reach_m > 0 else fused, self.motion)
        self.k += 1
        self.phase = "detections"
        self._frozen_after_state()

    def _catch_up(self, step: int, out: Outbox) -> None:
        self._resync(step + self.resync_lead, out)
        self.resync_lead = min(2 * self.resync_lead, 32)  # the world runs on meanwhile

    def _resync(self, target: int, out: Outbox) -> None:
        """Jump to step ``target``: the sets predicted forward, the pose held, step abandoned."""
        if target <= self.k or target >= self.scenario.steps or self.phase in ("done", "halted"):
            return
        log.warning("%s: away at step %d, rejoining at step %d", self.name, self.k, target)
        self.bases.in_sync = False
        self.sets = E.predict(self.sets, self.motion, target - self.k)
        self.k = target
        self.resyncs += 1
        for s in [s for s in self.inbox if s < target - self.scenario.faults.delay_steps]:
            del self.inbox[s]
        self.phase = "detections"
        self._publish_state(out)

    def _remember(self, msg: Estimate) -> None:
        self.flags |= msg.flags
        prev = self.known.get(msg.uav)
        if prev is None or prev.step <= msg.step:
            self.known[msg.uav] = Neighbour(msg.uav, Pose(msg.x, msg.y, msg.heading), msg.plan, msg.step)

