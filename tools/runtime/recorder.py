"""The recorder as an actor: every message of the run into ``log.mcap``.

It subscribes to the whole run (``**``), checks each payload against its key's type
(a bad one is counted and left out, so the log stays valid), and ends a chunk at
every new step, so that a SIGKILL loses at most the step in progress. It is done when
the last step's truth and the last fused sets of every live UAV are in.
"""

from __future__ import annotations

from typing import IO, Callable

from setfleet.protocol import keys
from setfleet.protocol.bus import Actor, Outbox
from setfleet.protocol.messages import Message
from setfleet.tools.runlog.mcaplog import LogWriter, compact
from setfleet.protocol.scenario import Scenario


WORLD_GONE_GRACE_S = 5.0


class RecorderActor(Actor):
    name = "recorder"

    def __init__(self, scenario: Scenario, run_id: str, out: IO[bytes], on_message: Callable[[str, Message], None] | None = None,
                 until_stopped: bool = False):
        super().__init__()
        # Under the supervisor the recorder runs until it is told to stop: a UAV back from
        # a freeze may still publish after the others are done, and it knows who runs.
        self.until_stopped = until_stopped
        self.scenario = scenario
        self.out = out
        self.log = LogWriter(out, run_id, scenario.to_toml(), detector=scenario.sensor.imperfect)
        self.log.set_period(scenario.period_s)
        self.live = set(range(scenario.uavs.count))
        self.last_fused: set[int] = set()
        self.truth_done = False
        self.world_gone = False
        self.supervisor_gone = False
        self.world_gone_at: float | None = None
        self.now: float | None = None  # wall clock, from on_tick; only to stop waiting
        self.quiet_since: float | None = None
        self.timed_out = False
        self.step = -1
        self.recorded = 0
        self.seen: set[tuple[str, int]] = set()  # every key carries one message a step
        self.tap = on_message  # e.g. the live Rerun mapping
        self.closed = False

    def subscriptions(self) -> list[str]:
        return ["**"]

    @property
    def done(self) -> bool:
        if self.until_stopped:
            # A supervisor that died cannot stop us: once it and the world are gone
            # and all is quiet, stop by ourselves rather than outlive the run.
            return self.timed_out and self.supervisor_gone
        return self.timed_out or (self.truth_done and all(i in self.last_fused for i in self.live))

    def on_tick(self, now_s: float, out: Outbox) -> None:
        # Without the world nothing more can come: stop after a quiet spell.
        self.now = now_s
        if self.world_gone and self.world_gone_at is None:
            self.world_gone_at = now_s
        if self.world_gone_at is not None and now_s - max(self.world_gone_at, self.quiet_since or 0) > WORLD_GONE_GRACE_S:
            self.timed_out = True

    def on_peer(self, name: str, alive: bool, out: Outbox) -> None:
        if name == "supervisor":
            self.supervisor_gone = not alive
        elif name == "world":
            self.world_gone = not alive
        elif name.startswith("uav/"):
            uav = int(name.split("/")[1])
            if alive:
                self.live.add(uav)  # back from a freeze: its last sets are still to come
            else:
                self.live.discard(uav)

    def on_message(self, key: str, payload: bytes, out: Outbox) -> None:
        msg = self.decode(key, payload)
        if msg is None:
            return
        if not 0 <= msg.step < self.scenario.steps:
            self.reject(key, f"step {msg.step} outside the run's 0..{self.scenario.steps - 1}")
            return
        if (key, msg.step) in self.seen:
            self.reject(key, f"a second message on {key} for step {msg.step}")
            return
        self.seen.add((key, msg.step))
        if msg.step > self.step:
            if self.step >= 0:
                self.log.flush()
            self.step = msg.step
        self.log.write(key, msg.step, payload)
        self.quiet_since = self.now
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
            self.out.flush()

    def stats(self) -> dict:
        return {"recorded": self.recorded, "last_step": self.step}


def _flags(ap) -> None:
    ap.add_argument("--out", required=True, help="folder for log.mcap and recording.rrd")
    ap.add_argument("--no-rrd", action="store_true", help="do not write recording.rrd")
    ap.add_argument("--spawn", action="store_true", help="also stream to a native Rerun viewer")
    ap.add_argument("--rerun-connect", metavar="URL", help="also stream to the Rerun viewer at this gRPC URL")
    ap.add_argument("--until-stopped", action="store_true",
                    help="record until SIGINT/SIGTERM instead of stopping after the last step (the supervisor's way)")


def _make(scenario: Scenario, args) -> RecorderActor:
    from pathlib import Path

    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    mapper = None
    if not args.no_rrd or args.spawn or args.rerun_connect:
        from setfleet.tools.viewer.rerun_map import open_recording

        mapper = open_recording(scenario, rrd=None if args.no_rrd else out / "recording.rrd",
                                recording_id=args.run_id, spawn=args.spawn, connect=args.rerun_connect)
    actor = RecorderActor(scenario, args.run_id, open(out / "log.mcap", "wb"),
                          on_message=mapper.on_message if mapper else None, until_stopped=args.until_stopped)
    actor.mapper = mapper
    return actor


def _finish(actor: RecorderActor) -> None:
    actor.close()
    actor.out.close()
    compact(actor.out.name)
    if actor.mapper is not None:
        actor.mapper.close()


if __name__ == "__main__":
    import sys

    from setfleet.protocol.node_main import main

    sys.exit(main("recorder", _make, _flags, _finish))
