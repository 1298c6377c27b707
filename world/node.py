"""The world as an actor: ARCHITECTURE.md section 2, steps 2 and 5.

It owns the ground truth. At step k it waits for the state of every UAV it served at
k-1 that is still alive, computes each one's visible FoV and detections, publishes
``uav/<i>/detections`` (with the list of UAVs served at k) and ``world/truth``, then
moves the targets to k+1. A UAV that comes back from a freeze is not waited for: it is
served again from the first step whose state it sends in time (it may send the state of
the next step early; that one is kept).
"""

from __future__ import annotations

import time

import numpy as np

from protocol import keys
from protocol.bus import Actor, Outbox
from protocol.messages import Detection, Detections, ProtocolError, State, Truth, decode_for_key
from world.scenario import Scenario
from world.sensor import SensorModel
from world.targets import TargetMotion, detect, noise


class WorldActor(Actor):
    name = "world"

    def __init__(self, scenario: Scenario):
        super().__init__()
        self.scenario = scenario
        self.sensor = SensorModel.from_scenario(scenario)
        self.motion = TargetMotion(scenario)
        self.positions = self.motion.initial(scenario)
        self.k = 0
        self.alive = set(range(scenario.uavs.count))
        self.expected = set(self.alive)  # served at k-1 and alive: waited for at k
        self.states: dict[int, State] = {}
        self.early: dict[int, State] = {}  # states for k+1
        self.finished = False
        self.step_times: list[float] = []  # seconds per step: measurement only

    def stats(self) -> dict:
        return {"timings": {"world_step": self.step_times}}

    def subscriptions(self) -> list[str]:
        return ["uav/*/state"]

    def required_peers(self) -> list[str]:
        return ["recorder"] + [f"uav/{i}" for i in range(self.scenario.uavs.count)]

    @property
    def done(self) -> bool:
        return self.finished

    def on_peer(self, name: str, alive: bool, out: Outbox) -> None:
        if not name.startswith("uav/"):
            return
        i = int(name.split("/")[1])
        if alive:
            self.alive.add(i)
        else:
            self.alive.discard(i)
            self.expected.discard(i)
            self.states.pop(i, None)
            self.early.pop(i, None)
            self._try_step(out)

    def on_message(self, key: str, payload: bytes, out: Outbox) -> None:
        try:
            msg = decode_for_key(key, payload)
        except ProtocolError as exc:
            self.reject(key, str(exc))
            return
        if not isinstance(msg, State):
            self.reject(key, f"unexpected {type(msg).__name__}")
            return
        if msg.uav >= self.scenario.uavs.count or msg.uav not in self.alive:
            self.reject(key, f"UAV {msg.uav} is not in the run")
        elif msg.step == self.k and msg.uav not in self.states:
            self.states[msg.uav] = msg
            self._try_step(out)
        elif msg.step == self.k + 1 and msg.uav not in self.early and msg.uav not in self.expected:
            self.early[msg.uav] = msg
        else:
            self.reject(key, f"state of step {msg.step} while at step {self.k}")

    def _try_step(self, out: Outbox) -> None:
        if self.finished:
            return
        if not self.alive:
            self.finished = True
            return
        if any(i not in self.states for i in self.expected) or not self.states:
            return
        t0 = time.perf_counter()
        k, sc = self.k, self.scenario
        w = sc.sensor.noise_box_m
        uavs = []
        served = tuple(sorted(self.states))
        for i in served:
            s = self.states[i]
            fov = self.sensor.visible(s.x, s.y, s.z, s.heading)
            dets = []
            for j in detect(fov, self.positions):
                y = self.positions[j] + noise(sc.seed, k, i, j, w)
                dets.append(Detection(j, (y[0] - w[0], y[1] - w[1], y[0] + w[0], y[1] + w[1])))
            out.publish(keys.detections(i), Detections(k, i, tuple(dets), served).encode())
            uavs.append((i, s.x, s.y, s.z, s.heading))
        targets = tuple((j, float(p[0]), float(p[1])) for j, p in enumerate(self.positions))
        out.publish(keys.WORLD_TRUTH, Truth(k, k * sc.period_s, targets, tuple(uavs)).encode())
        self.expected = set(served) & self.alive
        self.states, self.early = self.early, {}
        self.step_times.append(time.perf_counter() - t0)
        if k == sc.steps - 1:
            self.finished = True
            return
        self.positions = self.motion.step(np.asarray(self.positions), k)
        self.k += 1
        self._try_step(out)  # only UAVs back from a freeze may be in already
