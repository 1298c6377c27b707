"""One UAV as an actor: the lockstep loop of ARCHITECTURE.md section 2, steps 1, 3, 4.

At step k the UAV has its predicted sets k|k-1. It publishes its state, waits for the
world's detections, corrects (eqs 8-11) and publishes its estimate; it waits for the
step-k estimate of every live neighbour, passes each through the link model, fuses
what is delivered (eqs 12-13) together with late estimates due now (predicted forward
to k first), publishes the fused sets with Phi, FoV and plan, moves and predicts.
"""

from __future__ import annotations

import logging
from collections import defaultdict

from agents import estimator as E
from agents.dynamics import Pose, step
from agents.planners import make_planner
from agents.planners.base import Neighbour, PlanContext
from protocol import graph, keys
from protocol.bus import Actor, Outbox
from protocol.links import LinkModel
from protocol.messages import Detections, Estimate, Fused, Link, ProtocolError, State, decode_for_key
from world.scenario import Scenario
from world.sensor import SensorModel

log = logging.getLogger(__name__)

# A Zbar or Z_j with more vertices than this is outer-simplified by SIMPLIFY_TOL_M (it
# then gains at most perimeter x tol of area, so a static run may see Zbar grow by that
# much once in a long while; below the cap, sets are exact).
MAX_SET_VERTICES = 1500
SIMPLIFY_TOL_M = 0.25


class UavActor(Actor):
    def __init__(self, scenario: Scenario, uav: int):
        super().__init__()
        self.scenario = scenario
        self.uav = uav
        self.name = f"uav/{uav}"
        self.sensor = SensorModel.from_scenario(scenario)
        free = scenario.free_space
        self.free = free
        self.motion = E.Motion(scenario.targets.max_speed_mps * scenario.period_s, scenario.targets.perturbation, free)
        self.links = LinkModel(scenario.faults, scenario.seed)
        self.planner = make_planner(scenario, uav)
        self.neighbours = graph.neighbours(scenario.comms, scenario.uavs.count, uav)
        self.live = set(self.neighbours)
        x, y, h = scenario.uavs.start[uav]
        self.pose = Pose(x, y, h)
        self.sets = E.initial(free)  # predicted k|k-1
        self.local: E.SetEstimate | None = None  # k|k, after correction
        self.k = 0
        self.phase = "idle"  # idle -> detections -> neighbours -> (next step) ... -> done
        self.inbox: dict[int, dict[int, Estimate]] = defaultdict(dict)  # step -> sender -> estimate
        self.late: dict[int, list[Estimate]] = defaultdict(list)  # fuse step -> delayed estimates
        self.known: dict[int, Neighbour] = {}  # last delivered pose and plan per neighbour
        self.plan: tuple[tuple[float, float], ...] = ()
        self.fov = None

    # --- actor interface ------------------------------------------------------------
    def subscriptions(self) -> list[str]:
        return [keys.detections(self.uav)] + [keys.estimate(j) for j in self.neighbours]

    def required_peers(self) -> list[str]:
        return ["world", "recorder"] + [f"uav/{j}" for j in self.neighbours]

    @property
    def done(self) -> bool:
        return self.phase == "done"

    def start(self, out: Outbox) -> None:
        self.phase = "detections"
        self._publish_state(out)

    def on_peer(self, name: str, alive: bool, out: Outbox) -> None:
        if not name.startswith("uav/"):
            return
        j = int(name.split("/")[1])
        if j not in self.neighbours:
            return
        if alive:
            self.live.add(j)
        else:
            self.live.discard(j)
            self._try_fuse(out)

    def on_message(self, key: str, payload: bytes, out: Outbox) -> None:
        try:
            msg = decode_for_key(key, payload)
        except ProtocolError as exc:
            self.reject(key, str(exc))
            return
        if isinstance(msg, Detections):
            self._on_detections(msg, out)
        elif isinstance(msg, Estimate) and not isinstance(msg, Fused):
            if msg.uav not in self.neighbours:
                self.reject(key, f"UAV {msg.uav} is not a neighbour")
            elif msg.step < self.k - self.scenario.faults.delay_steps:
                self.reject(key, f"estimate of step {msg.step} is stale (now {self.k})")
            elif msg.step > self.k + 1:
                # In lockstep a neighbour is never more than one step ahead.
                self.reject(key, f"estimate of step {msg.step} is from the future (now {self.k})")
            elif msg.step in self.inbox and msg.uav in self.inbox[msg.step]:
                self.reject(key, f"second estimate from UAV {msg.uav} for step {msg.step}")
            else:
                self.inbox[msg.step][msg.uav] = msg
                self._try_fuse(out)
        else:
            self.reject(key, f"unexpected {type(msg).__name__}")

    # --- the step -----------------------------------------------------------------
    def _publish_state(self, out: Outbox) -> None:
        z = self.scenario.uavs.altitude_m
        out.publish(keys.state(self.uav), State(self.k, self.uav, self.pose.x, self.pose.y, z, self.pose.heading).encode())

    def _on_detections(self, msg: Detections, out: Outbox) -> None:
        if self.phase != "detections" or msg.step != self.k:
            self.reject(keys.detections(self.uav), f"detections for step {msg.step} while at {self.k} ({self.phase})")
            return
        p, z = self.pose, self.scenario.uavs.altitude_m
        self.fov = self.sensor.visible(p.x, p.y, z, p.heading)
        boxes = [(d.target, _box(d.box)) for d in msg.detections]
        self.local = E.correct(self.sets, self.fov, boxes, self.free)
        out.publish(keys.estimate(self.uav), self._estimate(Estimate, self.local).encode())
        self.phase = "neighbours"
        self._try_fuse(out)

    def _estimate(self, cls, sets: E.SetEstimate, **extra):
        p = self.pose
        return cls(self.k, self.uav, p.x, p.y, p.heading, dict(sets.targets), sets.undetected, self.plan, **extra)

    def _try_fuse(self, out: Outbox) -> None:
        if self.phase != "neighbours":
            return
        got = self.inbox.get(self.k, {})
        if any(j not in got for j in self.live):
            return
        k = self.k
        received: list[E.SetEstimate] = []
        links: list[Link] = []
        for j in self.neighbours:
            msg = got.get(j)
            if msg is None:
                links.append(Link(j, "lost"))
                continue
            if not graph.in_range(self.scenario.comms, (self.pose.x, self.pose.y), (msg.x, msg.y)):
                links.append(Link(j, "out_of_range"))
                continue
            d = self.links.decide(j, self.uav, k)
            if d.status != "delivered":
                links.append(Link(j, d.status))
            elif d.delay > 0:
                self.late[k + d.delay].append(msg)
                links.append(Link(j, "delayed", d.delay))
            else:
                received.append(E.SetEstimate(msg.targets, msg.undetected))
                self._remember(msg)
                links.append(Link(j, "delivered"))
        for msg in sorted(self.late.pop(k, []), key=lambda m: (m.uav, m.step)):
            if msg.uav not in self.live:
                continue
            # Sets of step k - d hold the targets at k - d: predict them to k first.
            received.append(E.predict(E.SetEstimate(msg.targets, msg.undetected), self.motion, k - msg.step))
            self._remember(msg)
            links.append(Link(msg.uav, "delivered", k - msg.step))
        fused = E.fuse(self.local, received)
        fused = E.bound_complexity(fused, MAX_SET_VERTICES, SIMPLIFY_TOL_M)
        ctx = PlanContext(self.uav, k, self.pose, fused, tuple(self.known[j] for j in sorted(self.known)), self.scenario, self.sensor)
        plan = self.planner.plan(ctx)
        self.plan = plan.positions
        phi = E.phi(fused, self.scenario.planner.alpha)
        out.publish(keys.fused(self.uav), self._estimate(Fused, fused, phi=phi, fov=self.fov, links=tuple(links)).encode())
        self.inbox.pop(k, None)
        if k == self.scenario.steps - 1:
            self.phase = "done"
            return
        u = self.scenario.uavs
        self.pose = step(self.pose, plan.turns[0], u.speed_mps, self.scenario.period_s, u.max_turn_rad)
        self.sets = E.predict(fused, self.motion)
        self.k += 1
        self.phase = "detections"
        self._publish_state(out)

    def _remember(self, msg: Estimate) -> None:
        prev = self.known.get(msg.uav)
        if prev is None or prev.step <= msg.step:
            self.known[msg.uav] = Neighbour(msg.uav, Pose(msg.x, msg.y, msg.heading), msg.plan, msg.step)


def _box(b: tuple[float, float, float, float]):
    from shapely.geometry import box

    from agents.geometry import EPS_M

    return box(b[0] - EPS_M, b[1] - EPS_M, b[2] + EPS_M, b[3] + EPS_M)
