"""The in-process executor: every actor in one process over the in-memory bus.

Deterministic (FIFO delivery, actors in a fixed order), so the same scenario and seed
give byte-identical logs; used by tests and benchmarks, and by ``--executor
inprocess``. The faults of ``[faults]`` that are about processes are emulated at the
points the UAV itself marks: a kill removes it once it has halted; a freeze cuts it
off the bus once it has paused and the world has served its last state (its peers see
it die, what is sent meanwhile is lost, as past a Zenoh lease: long after that state is
served) and puts it back when the world reaches the end of the freeze.
"""

from __future__ import annotations

import time
from collections import Counter
from dataclasses import dataclass, field
from pathlib import Path
from typing import Callable

from setfleet.agents import geometry as G
from setfleet.agents.memo import shared
from setfleet.agents.node import UavActor
from setfleet.protocol import keys
from setfleet.protocol.bus import InMemoryBus
from setfleet.tools.runlog.mcaplog import compact
from setfleet.tools.runtime.recorder import RecorderActor
from setfleet.world.node import WorldActor
from setfleet.protocol.scenario import Scenario


@dataclass
class InProcessResult:
    log_path: Path
    wall_s: float
    published: int
    recorded: int
    rejected: dict[str, int]
    uavs: list[UavActor]
    repairs: dict[str, int]  # GEOS results redone, by operation
    fusions_shared: int = 0  # intersections taken from the memo, computed before by some UAV (agents/memo.py)
    planner_errors: dict[str, dict] = field(default_factory=dict)  # UAV -> {count, first}: steps it held its heading


def run_inprocess(
    scenario: Scenario,
    out_dir: Path,
    run_id: str = "inprocess",
    on_step: Callable[[int], None] | None = None,
    tap=None,
    share_fusions: bool = True,
) -> InProcessResult:
    """One run; ``share_fusions``: the UAVs compute each fusion they share once
    (:mod:`setfleet.agents.memo`; the same run either way)."""
    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    log_path = out_dir / "log.mcap"
    thaw_at = {f.uav: f.at_step + f.steps for f in scenario.faults.freezes}
    repairs_before = Counter(G.REPAIRS)
    with open(log_path, "wb") as f, shared(share_fusions and scenario.uavs.count > 1) as memo:
        recorder = RecorderActor(scenario, run_id, f, on_message=tap)
        world = WorldActor(scenario)
        uavs = [UavActor(scenario, i) for i in range(scenario.uavs.count)]
        bus = InMemoryBus([world, *uavs, recorder])
        frozen: list[UavActor] = []
        t0 = time.perf_counter()
        last = -1

        def after_delivery(key: str) -> None:
            nonlocal last
            for u in uavs:
                if u.halted:
                    bus.kill(u)
                elif u.paused and u not in frozen and u in bus.actors and world.k > u.k:
                    frozen.append(u)
                    bus.detach(u)
            for u in list(frozen):
                if world.k >= thaw_at[u.uav]:
                    frozen.remove(u)
                    bus.attach(u)
                    u.resume(bus.outbox(u))
            if on_step is not None and key == keys.WORLD_TRUTH and world.k != last:
                last = world.k
                on_step(world.k)

        bus.run(after_delivery)
        wall = time.perf_counter() - t0
        recorder.close()
    compact(log_path)
    rejected: Counter[str] = Counter()
    for a in [world, *uavs, recorder]:
        rejected.update(a.rejected)
    errors = {str(u.uav): {"count": u.planner.errors, "first": u.planner.first} for u in uavs if u.planner.errors}
    return InProcessResult(log_path, wall, bus.published, recorder.recorded, dict(rejected), uavs,
                           dict(Counter(G.REPAIRS) - repairs_before), memo.hits if memo is not None else 0, errors)
