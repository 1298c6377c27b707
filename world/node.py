"""The world as an actor: docs/architecture.md section 2, steps 2 and 5.

It owns the ground truth. At step k it waits for the state of every UAV it served at
k-1 that is still alive, computes each one's visible FoV and detections, publishes
``uav/<i>/detections`` (with the list of UAVs served at k) and ``world/truth``, then
moves the targets to k+1. A UAV frozen by the scenario is not waited for while it is
away; in lockstep it is waited for at the step the scenario brings it back at
(``Freeze.back_step``), so a freeze run does not depend on how fast the UAV wakes. A UAV
that fell behind otherwise is served again from the first step whose state it sends in
time (it may send the state of a later step early, up to MAX_EARLY steps ahead: that one
is kept for its step).

In realtime mode the barrier holds for step 0 only: from then on step k happens at
t0 + k x wall period, with whatever states are in, and each UAV is given a deadline
(``deadline`` in its detections) by which to fuse.
"""

from __future__ import annotations

import logging
import time

import numpy as np

from setfleet.protocol import keys
from setfleet.protocol.bus import Actor, Outbox
from setfleet.protocol.messages import MAX_TARGET_ID, Detection, Detections, FalseAlarm, State, Truth
from setfleet.protocol.scenario import Scenario
from setfleet.world.sensor import SensorModel
from setfleet.world.targets import Detector, TargetMotion, detect, noise

log = logging.getLogger(__name__)


# In realtime mode a UAV must fuse step k by t0 + (k + this) x wall period.
DEADLINE_FRACTION = 0.75
MAX_EARLY = 64  # how far ahead a catching-up UAV may announce the step it rejoins at
# Lockstep: a UAV whose liveliness token goes without the scenario taking it off (a router
# restarted, a link stalled past its lease) is waited for this long before the world steps
# on without it. Longer than the supervisor's HOST_DOWN_S, so that a host that never
# comes back ends the run with the supervisor's error that names it.
AWAY_S = 15.0


class WorldActor(Actor):
    name = "world"

    def __init__(self, scenario: Scenario, wall_period_s: float | None = None):
        super().__init__()
        self.wall_period_s = wall_period_s  # None: lockstep
        self.t0: float | None = None
        self.scenario = scenario
        self.sensor = SensorModel.from_scenario(scenario)
        self.free = scenario.free_space
        self.motion = TargetMotion(scenario)
        self.positions = self.motion.initial(scenario)
        self.detector = Detector(scenario, MAX_TARGET_ID)
        self.k = 0
        self.alive = set(range(scenario.uavs.count))
        self.expected = set(self.alive)  # served at k-1 and alive: waited for at k
        self.states: dict[int, State] = {}
        self.early: dict[int, dict[int, State]] = {}  # step > k -> uav -> state
        self.finished = False
        self.step_times: list[float] = []  # seconds per step: measurement only
        self.late_steps = 0  # realtime: steps served more than a period late
        self.away: dict[int, float] = {}  # lockstep: UAV -> when its token went, still waited for
        self.waited_out = 0  # UAVs that came back before AWAY_S (measurement)
        # Lockstep: step -> UAVs back from a freeze then (and not killed by then), waited for.
        self.back: dict[int, set[int]] = {}
        if wall_period_s is None:
            faults = scenario.faults
            for i in range(scenario.uavs.count):
                killed = faults.kill_step(i)
                end = scenario.steps if killed is None else min(killed, scenario.steps)
                for step in faults.back_steps(i):
                    if step < end:
                        self.back.setdefault(step, set()).add(i)
        self.back_wait_since: float | None = None

    def stats(self) -> dict:
        return {"timings": {"world_step": self.step_times}, "late_steps": self.late_steps, "waited_out": self.waited_out}

    def subscriptions(self) -> list[str]:
        return ["uav/*/state"]

    def required_peers(self) -> list[str]:
        return ["recorder"] + [f"uav/{i}" for i in range(self.scenario.uavs.count)]

    def doomed_peers(self) -> list[str]:
        return [f"uav/{k.uav}" for k in self.scenario.faults.kills if k.at_step == 0]

    @property
    def done(self) -> bool:
        return self.finished

    def on_peer(self, name: str, alive: bool, out: Outbox) -> None:
        if not name.startswith("uav/"):
            return
        i = int(name.split("/")[1])
        if alive:
            self.alive.add(i)
            if self.away.pop(i, None) is not None:
                self.waited_out += 1
                log.warning("world: uav/%d is back at step %d", i, self.k)
        elif self.wall_period_s is None and self.clock is not None and i in self.alive and not self.scenario.faults.scheduled_out(i, self.k):
            # Lockstep loses nothing: wait for it (what it sent meanwhile is recovered by
            # the bus), up to AWAY_S.
            log.warning("world: uav/%d is unreachable at step %d; waiting up to %.0f s", i, self.k, AWAY_S)
            self.away.setdefault(i, self.clock())
        else:
            self._drop(i, out)

    def on_left(self, name: str, out: Outbox) -> None:
        if name.startswith("uav/") and int(name.split("/")[1]) in self.alive:
            log.warning("world: %s stopped on its own error at step %d; stepping on without it", name, self.k)
            self._drop(int(name.split("/")[1]), out)

    def _drop(self, i: int, out: Outbox) -> None:
        self.away.pop(i, None)
        self.alive.discard(i)
        self.expected.discard(i)
        self.states.pop(i, None)
        for states in self.early.values():
            states.pop(i, None)
        self._try_step(out)

    def on_message(self, key: str, payload: bytes, out: Outbox) -> None:
        msg = self.decode(key, payload)
        if msg is None:
            return
        if not isinstance(msg, State):
            self.reject(key, f"unexpected {type(msg).__name__}")
            return
        if msg.uav in self.back.get(msg.step, ()) and msg.step >= self.k:
            self.alive.add(msg.uav)  # back from its freeze: its token may come a moment later
        if msg.uav >= self.scenario.uavs.count or msg.uav not in self.alive:
            self.reject(key, f"UAV {msg.uav} is not in the run")
        elif msg.step == self.k and msg.uav not in self.states:
            self.states[msg.uav] = msg
            self._try_step(out)
        elif (
            self.k < msg.step <= self.k + MAX_EARLY
            and msg.uav not in self.early.get(msg.step, {})
            and (msg.uav not in self.expected or (self.wall_period_s is not None and msg.step == self.k + 1))
        ):
            self.early.setdefault(msg.step, {})[msg.uav] = msg
        else:
            self.reject(key, f"state of step {msg.step} while at step {self.k}")

    def on_tick(self, now_s: float, out: Outbox) -> None:
        for i in [i for i, t in self.away.items() if now_s - t > AWAY_S]:
            log.warning("world: uav/%d unreachable for %.0f s; stepping on without it", i, AWAY_S)
            self._drop(i, out)
        if self.back_wait_since is not None and now_s - self.back_wait_since > AWAY_S:
            late = self.back.pop(self.k, set()) - set(self.states)
            log.warning("world: %s not back from a freeze at step %d after %.0f s; stepping on without",
                        ", ".join(f"uav/{i}" for i in sorted(late)), self.k, AWAY_S)
            self.back_wait_since = None
            self._try_step(out)
        if self.wall_period_s is not None and self.t0 is not None and not self.finished:
            if now_s >= self.t0 + self.k * self.wall_period_s:
                self._try_step(out, on_time=True)

    def _try_step(self, out: Outbox, on_time: bool = False) -> None:
        if self.finished:
            return
        if not self.alive:
            self.finished = True
            return
        realtime = self.wall_period_s is not None and self.t0 is not None
        if realtime and not on_time:
            return  # the clock decides, not the barrier
        if not realtime and (any(i not in self.states for i in self.expected) or not self.states):
            return
        if not realtime and self.back.get(self.k, set()) - set(self.states):
            if self.back_wait_since is None and self.clock is not None:
                self.back_wait_since = self.clock()
            return
        self.back_wait_since = None
        if realtime and self.clock is not None and self.clock() - (self.t0 + self.k * self.wall_period_s) > self.wall_period_s:
            self.late_steps += 1  # served more than a period late: the machine is too slow
        t0 = time.perf_counter()
        k, sc = self.k, self.scenario
        w = sc.sensor.noise_box_m
        uavs = []
        served = tuple(sorted(self.states))
        if self.wall_period_s is not None and self.t0 is None and self.clock is not None:
            self.t0 = self.clock()  # step 0, after its barrier, sets the clock
        deadline = (self.t0 + (k + DEADLINE_FRACTION) * self.wall_period_s) if self.t0 is not None else None
        phantoms: list[FalseAlarm] = []
        for i in served:
            s = self.states[i]
            fov = self.sensor.visible(s.x, s.y, s.z, s.heading)
            dets = []
            for j in self.detector.keep(k, i, detect(fov, self.positions, self.free)):
                y = self.positions[j] + noise(sc.seed, k, i, j, w)
                dets.append(Detection(j, (y[0] - w[0], y[1] - w[1], y[0] + w[0], y[1] + w[1])))
            for j, box in self.detector.false_alarms(k, i, fov):
                dets.append(Detection(j, box))
                phantoms.append(FalseAlarm(i, j, box))
            out.publish(keys.detections(i), Detections(k, i, tuple(dets), served, deadline).encode())
            uavs.append((i, s.x, s.y, s.z, s.heading))
        targets = tuple((j, float(p[0]), float(p[1])) for j, p in enumerate(self.positions))
        if sc.sensor.imperfect:
            truth = Truth(k, k * sc.period_s, targets, tuple(uavs), tuple(self.detector.misses), tuple(phantoms))
        else:
            truth = Truth(k, k * sc.period_s, targets, tuple(uavs))
        out.publish(keys.WORLD_TRUTH, truth.encode())
        self.expected = set(served) & self.alive
        self.states = self.early.pop(k + 1, {})
        self.step_times.append(time.perf_counter() - t0)
        if k == sc.steps - 1:
            self.finished = True
            return
        self.positions = self.motion.step(np.asarray(self.positions), k)
        self.k += 1
        if self.t0 is None:
            self._try_step(out)  # lockstep: only UAVs back from a freeze may be in already
