"""UAV dynamics (eq 2): constant speed and altitude, the input is a heading change."""

from __future__ import annotations

import math
from dataclasses import dataclass


@dataclass(frozen=True)
class Pose:
    x: float
    y: float
    heading: float


def wrap(a: float) -> float:
    """An angle in (-pi, pi]."""
    a = math.fmod(a + math.pi, 2 * math.pi)
    if a <= 0:
        a += 2 * math.pi
    return a - math.pi


def step(p: Pose, turn: float, speed: float, period: float, max_turn: float) -> Pose:
    """Turn by ``turn`` (clipped to the turn limit), then fly one period."""
    h = wrap(p.heading + max(-max_turn, min(max_turn, turn)))
    d = speed * period
    return Pose(p.x + d * math.cos(h), p.y + d * math.sin(h), h)


def turn_towards(p: Pose, x: float, y: float) -> float:
    """The heading change that points the UAV at (x, y), before clipping."""
    return wrap(math.atan2(y - p.y, x - p.x) - p.heading)
