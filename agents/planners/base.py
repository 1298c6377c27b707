"""The planner role: choose the next heading change from what the UAV knows.

A planner sees a :class:`PlanContext` (its own pose, its fused sets, its neighbours'
last known poses and plans, the map), never the truth, and returns a :class:`Plan`:
the turns for the next steps, of which the node applies the first (receding horizon).
"""

from __future__ import annotations

import logging
import math
import numbers
from abc import ABC, abstractmethod
from dataclasses import dataclass, field

from setfleet.agents.dynamics import Pose, step
from setfleet.agents.estimator import SetEstimate
from setfleet.agents.model import UavModel, derive
from setfleet.protocol.fields import MAX_FLAGS, _int
from setfleet.protocol.scenario import Scenario
from setfleet.world.sensor import SensorModel

log = logging.getLogger(__name__)


@dataclass(frozen=True)
class Neighbour:
    uav: int
    pose: Pose
    plan: tuple[tuple[float, float], ...]  # its announced positions for k+1, k+2, ...
    step: int  # step of the estimate these come from


@dataclass(frozen=True)
class PlanContext:
    uav: int
    step: int
    pose: Pose
    sets: SetEstimate
    neighbours: tuple[Neighbour, ...]
    scenario: Scenario = field(repr=False)
    sensor: SensorModel = field(repr=False)
    # The fleet's flags as this UAV knows them: its planner's and every one it has heard
    # (Estimate.flags), the same on every UAV a few steps after one raised them.
    flags: int = 0


@dataclass(frozen=True)
class Plan:
    turns: tuple[float, ...]  # heading changes for k+1, ..., k+h
    positions: tuple[tuple[float, float], ...]  # where they take the UAV
    flags: int = 0  # bits to raise for the whole fleet (Estimate.flags): raised, they stay


def rollout(pose: Pose, turns: tuple[float, ...], scenario: Scenario) -> Plan:
    u = scenario.uavs
    pts, p = [], pose
    for t in turns:
        p = step(p, t, u.speed_mps, scenario.period_s, u.max_turn_rad)
        pts.append((p.x, p.y))
    return Plan(tuple(turns), tuple(pts))


class Planner(ABC):
    """One per UAV; may keep state between steps (a lawnmower's waypoint)."""

    def __init__(self, scenario: Scenario, uav: int, model: UavModel | None = None):
        self.scenario = scenario
        self.uav = uav
        # What the UAV derived from the scenario (sensor, motion, neighbours); a planner
        # built on its own (a test, a bench) derives it here.
        self.model = model if model is not None else derive(scenario, uav)

    @abstractmethod
    def plan(self, ctx: PlanContext) -> Plan: ...


class Guarded:
    """A planner whose failures cost a step of guidance, never the fleet.

    A planner that raises, or returns a turn or an announced position that is not a
    finite number, would leave its UAV without a step to publish: in lockstep the world
    and every neighbour then wait for it, and the run stalls (a plugin that raised at
    step 3 held a fleet for the supervisor's 30 s without progress, and left no
    summary). So the UAV holds its heading for that step and goes on; its sets, and so
    the guarantee, do not depend on the planner. Every failure is counted (``errors``,
    in the run's summary as ``planner_errors``), the first is logged with its traceback
    and kept (``first``)."""

    def __init__(self, planner: Planner):
        self.planner = planner
        self.errors = 0
        self.first: str | None = None

    def plan(self, ctx: PlanContext) -> Plan:
        try:
            plan = self.planner.plan(ctx)
            if not plan.turns or not all(isinstance(t, numbers.Real) and math.isfinite(t) for t in plan.turns):
                raise ValueError(f"a plan needs finite turns, got {plan.turns!r}")
            if not all(len(p) == 2 and all(isinstance(c, numbers.Real) and math.isfinite(c) for c in p) for p in plan.positions):
                raise ValueError("a plan's positions are finite (x, y) pairs")  # the UAV announces them
            _int(plan.flags, "a plan's flags", MAX_FLAGS)  # the estimate's own check
            return plan
        except Exception as exc:  # a planner's bug, whatever it is: see the class
            self.errors += 1
            if self.first is None:
                self.first = f"step {ctx.step}: {type(exc).__name__}: {exc}"
                log.exception("uav %d: the planner failed at step %d; the UAV holds its heading", ctx.uav, ctx.step)
            elif self.errors in (10, 100) or self.errors % 1000 == 0:
                log.error("uav %d: the planner has failed %d times", ctx.uav, self.errors)
            return rollout(ctx.pose, (0.0,), ctx.scenario)
