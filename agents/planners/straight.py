"""Fly straight; at a border, turn (within the turn limit) to the reflected heading."""

from __future__ import annotations

import math

from setfleet.agents.dynamics import step, wrap
from setfleet.agents.planners.base import Plan, PlanContext, Planner, rollout


class StraightPlanner(Planner):
    def plan(self, ctx: PlanContext) -> Plan:
        s = self.scenario
        xmin, ymin, xmax, ymax = s.bounds
        nxt = step(ctx.pose, 0.0, s.uavs.speed_mps, s.period_s, s.uavs.max_turn_rad)
        h = ctx.pose.heading
        if not xmin <= nxt.x <= xmax:
            h = math.pi - h
        if not ymin <= nxt.y <= ymax:
            h = -h
        return rollout(ctx.pose, (wrap(h - ctx.pose.heading),), s)
