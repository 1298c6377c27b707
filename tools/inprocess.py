"""The in-process executor: every actor in one process over the in-memory bus.

Deterministic (FIFO delivery, actors in a fixed order), so the same scenario and seed
give byte-identical logs; used by tests and benchmarks, and by ``--executor
inprocess``. Kills of ``[faults]`` take a UAV out right after it publishes its fused
sets of the step before, the same point at which the supervisor kills a process.
"""

from __future__ import annotations

import time
from collections import Counter
from dataclasses import dataclass
from pathlib import Path
from typing import Callable

from agents.node import UavActor
from protocol import keys
from protocol.bus import Actor, InMemoryBus
from tools.recorder import RecorderActor
from world.node import WorldActor
from world.scenario import Scenario


@dataclass
class InProcessResult:
    log_path: Path
    wall_s: float
    published: int
    recorded: int
    rejected: dict[str, int]


def run_inprocess(
    scenario: Scenario,
    out_dir: Path,
    run_id: str = "inprocess",
    on_step: Callable[[int], None] | None = None,
    tap=None,
) -> InProcessResult:
    out_dir.mkdir(parents=True, exist_ok=True)
    log_path = out_dir / "log.mcap"
    with open(log_path, "wb") as f:
        recorder = RecorderActor(scenario, run_id, f, on_message=tap)
        world = WorldActor(scenario)
        uavs = [UavActor(scenario, i) for i in range(scenario.uavs.count)]
        kill_after = {k.uav: k.at_step - 1 for k in scenario.faults.kills}
        doomed: list[Actor] = []

        def intercept(actor: Actor, key: str, payload: bytes) -> bool:
            if actor in doomed:
                return False
            if isinstance(actor, UavActor) and actor.uav in kill_after:
                if kill_after[actor.uav] < 0 or (key == keys.fused(actor.uav) and actor.k == kill_after[actor.uav]):
                    doomed.append(actor)
                    return kill_after[actor.uav] >= 0  # the fused message itself goes out
            return True

        bus = InMemoryBus([world, *uavs, recorder], intercept=intercept)
        t0 = time.perf_counter()
        last = -1

        def on_delivery(key: str) -> None:
            nonlocal last
            for a in list(doomed):
                if a in bus.actors:
                    bus.kill(a)
            if on_step is not None and key == keys.WORLD_TRUTH and world.k != last:
                last = world.k
                on_step(world.k)

        bus.run(on_delivery)
        wall = time.perf_counter() - t0
        recorder.close()
    rejected: Counter[str] = Counter()
    for a in [world, *uavs, recorder]:
        rejected.update(a.rejected)
    return InProcessResult(log_path, wall, bus.published, recorder.recorded, dict(rejected))
