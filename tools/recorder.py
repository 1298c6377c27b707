"""The recorder as an actor: every message of the run into ``log.mcap``.

It subscribes to the whole run (``**``), checks each payload against its key's type
(a bad one is counted and left out, so the log stays valid), and ends a chunk at
every new step, so that a SIGKILL loses at most the step in progress. It is done when
the last step's truth and the last fused sets of every live UAV are in.
"""

from __future__ import annotations

from typing import IO, Callable

from protocol import keys
from protocol.bus import Actor, Outbox
from protocol.messages import Message, ProtocolError, decode_for_key
from tools.mcaplog import LogWriter
from world.scenario import Scenario


class RecorderActor(Actor):
    name = "recorder"

    def __init__(self, scenario: Scenario, run_id: str, out: IO[bytes], on_message: Callable[[str, Message], None] | None = None):
        super().__init__()
        self.scenario = scenario
        self.log = LogWriter(out, run_id, scenario.to_toml())
        self.log.set_period(scenario.period_s)
        self.live = set(range(scenario.uavs.count))
        self.last_fused: set[int] = set()
        self.truth_done = False
        self.world_gone = False
        self.step = -1
        self.recorded = 0
        self.tap = on_message  # e.g. the live Rerun mapping
        self.closed = False

    def subscriptions(self) -> list[str]:
        return ["**"]

    @property
    def done(self) -> bool:
        if self.world_gone:
            return True
        return self.truth_done and all(i in self.last_fused for i in self.live)

    def on_peer(self, name: str, alive: bool, out: Outbox) -> None:
        if alive:
            return
        if name == "world":
            self.world_gone = True
        elif name.startswith("uav/"):
            self.live.discard(int(name.split("/")[1]))

    def on_message(self, key: str, payload: bytes, out: Outbox) -> None:
        try:
            msg = decode_for_key(key, payload)
        except ProtocolError as exc:
            self.reject(key, str(exc))
            return
        if msg.step > self.step:
            if self.step >= 0:
                self.log.flush()
            self.step = msg.step
        self.log.write(key, msg.step, payload)
        self.recorded += 1
        last = self.scenario.steps - 1
        kind, uav = keys.parse(key)
        if msg.step == last and kind == "truth":
            self.truth_done = True
        if msg.step == last and kind == "fused":
            self.last_fused.add(uav)
        if self.tap is not None:
            self.tap(key, msg)

    def close(self) -> None:
        if not self.closed:
            self.closed = True
            self.log.finish(dict(self.rejected))
