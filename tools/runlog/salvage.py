"""``setfleet salvage IN OUT``: a truncated log made valid, with every complete step.

A recorder killed mid-run leaves an MCAP file with no summary and a torn last chunk.
The records are read in order until the damage; the step in progress at that point
(the last one, unless it holds the world's truth and the fused sets of every UAV that
published in the step before) is left out, and the rest is written anew.
"""

from __future__ import annotations

import json
import sys
from collections import defaultdict
from dataclasses import dataclass
from pathlib import Path

from google.protobuf.message import DecodeError
from mcap.records import Channel, Message, Metadata, Schema
from mcap.stream_reader import StreamReader
from mcap.writer import CompressionType, Writer

from setfleet.protocol import wire
from setfleet.tools.runlog.reader import TolerantRecords

MCAP_MAGIC = b"\x89MCAP0\r\n"


@dataclass
class SalvageReport:
    messages_read: int
    messages_written: int
    steps_written: int
    dropped_step: int | None  # the first step left out (every later one is left out too)
    damage: str | None


def _scan(path: Path):
    schemas: dict[int, Schema] = {}
    channels: dict[int, Channel] = {}
    messages: list[Message] = []
    metadata: list[Metadata] = []
    with open(path, "rb") as f:
        records = TolerantRecords(StreamReader(f, skip_magic=False).records)
        for rec in records:
            if isinstance(rec, Schema):
                schemas[rec.id] = rec
            elif isinstance(rec, Channel):
                channels[rec.id] = rec
            elif isinstance(rec, Message):
                messages.append(rec)
            elif isinstance(rec, Metadata):
                metadata.append(rec)
    return schemas, channels, messages, metadata, records.damage


def _step(m: Message, channel: Channel, schemas: dict[int, Schema]) -> int | None:
    """The step a message belongs to, read from its payload in its channel's encoding
    (JSON, or the protobuf of the estimates), or None if it holds none."""
    if channel.message_encoding == wire.MESSAGE_ENCODING:
        schema = schemas.get(channel.schema_id)
        pb = wire.PB.get(schema.name.rpartition(".")[2]) if schema is not None else None
        try:
            return pb.FromString(m.data).step if pb is not None else None
        except DecodeError:
            return None
    try:
        step = json.loads(m.data)["step"]
    except (ValueError, KeyError, TypeError):
        return None
    return step if isinstance(step, int) else None


def salvage(src: str | Path, dst: str | Path) -> SalvageReport:
    schemas, channels, messages, metadata, damage = _scan(Path(src))
    by_step: dict[int, list[Message]] = defaultdict(list)
    for m in messages:
        if m.channel_id not in channels:
            continue
        step = _step(m, channels[m.channel_id], schemas)
        if step is not None:
            by_step[step].append(m)
    steps = sorted(by_step)
    dropped = None
    # Messages of a step can arrive after the next step's first ones, so more than the
    # last step may be torn: drop from the end until a step is whole.
    while steps and damage is not None and not _complete(by_step, channels, steps):
        dropped = steps[-1]
        steps = steps[:-1]
    with open(dst, "wb") as f:
        w = Writer(f, compression=CompressionType.ZSTD)
        w.start(profile="", library="setfleet salvage")
        sid = {s.id: w.register_schema(s.name, s.encoding, s.data) for s in schemas.values()}
        cid = {}
        for c in channels.values():
            cid[c.id] = w.register_channel(c.topic, c.message_encoding, sid.get(c.schema_id, 0), dict(c.metadata))
        written = 0
        for k in steps:
            for m in by_step[k]:
                w.add_message(cid[m.channel_id], m.log_time, m.data, m.publish_time, m.sequence)
                written += 1
        for md in metadata:
            w.add_metadata(md.name, dict(md.metadata))
        w.add_metadata("salvage", {"source": str(src), "damage": damage or "", "dropped_step": str(dropped)})
        w.finish()
    return SalvageReport(len(messages), written, len(steps), dropped, damage)


def _complete(by_step, channels, steps) -> bool:
    """Whether the last step holds its truth and the fused sets of every UAV served in it."""
    topics = [(channels[m.channel_id].topic, m) for m in by_step[steps[-1]]]
    if not any(t.endswith("/world/truth") for t, _ in topics):
        return False
    served: set[int] = set()
    for t, m in topics:
        if t.endswith("/detections"):
            try:
                served |= set(json.loads(m.data).get("served", []))
            except (ValueError, AttributeError):
                return False
    fused = {int(t.rsplit("/", 2)[-2]) for t, _ in topics if t.endswith("/fused")}
    return bool(served) and served <= fused


def add_parser(sub) -> None:
    p = sub.add_parser("salvage", help="rewrite a truncated log.mcap into a valid one with every complete step")
    p.add_argument("src", metavar="IN")
    p.add_argument("dst", metavar="OUT")
    p.set_defaults(func=main)


def main(args) -> int:
    src, dst = Path(args.src), Path(args.dst)
    if not src.is_file():
        print(f"setfleet salvage: no such file {src}", file=sys.stderr)
        return 2
    if dst.exists() and dst.resolve() == src.resolve():
        print(f"setfleet salvage: OUT is IN ({src}): the damaged log would be overwritten; give another OUT", file=sys.stderr)
        return 2
    with open(src, "rb") as f:
        if f.read(len(MCAP_MAGIC)) != MCAP_MAGIC:
            print(f"setfleet salvage: {src} is not an MCAP file (it does not start with the MCAP magic)", file=sys.stderr)
            return 2
    rep = salvage(src, dst)
    print(f"read {rep.messages_read} messages; wrote {rep.messages_written} in {rep.steps_written} steps to {args.dst}")
    if rep.damage:
        print(f"damage: {rep.damage}" + (f"; step {rep.dropped_step} was incomplete and is left out" if rep.dropped_step is not None else ""))
    else:
        print("the log was intact")
    if rep.steps_written == 0:
        print("setfleet salvage: no complete step to keep", file=sys.stderr)
        return 1
    return 0
