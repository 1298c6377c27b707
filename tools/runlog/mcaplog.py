"""The MCAP log of a run (docs/architecture.md section 5, a contract).

One channel per key (topic = the full key), message encoding ``json``, schema
encoding ``jsonschema`` with a schema named ``setfleet.<Type>``, but for the
``estimate`` channels: message and schema encoding ``protobuf``, the schema
``setfleet.Estimate`` a ``FileDescriptorSet`` (:mod:`setfleet.protocol.wire`), as the
UAVs sent them (issue 13). A metadata record ``scenario`` whose ``toml`` holds the
resolved scenario. Any MCAP reader can read it.
Log times are simulated time (step x period) plus the arrival rank within the step,
so the in-process executor writes byte-identical logs for the same scenario and seed.
"""

from __future__ import annotations

import json
import os
import struct
from dataclasses import dataclass
from pathlib import Path
from typing import IO, Iterator

import mcap.writer
import zstandard
from mcap.exceptions import McapError
from mcap.reader import make_reader
from mcap.records import Attachment, Channel, Header, Message, Metadata, Schema
from mcap.stream_reader import StreamReader
from mcap.writer import CompressionType, Writer

from setfleet.protocol import keys, wire
from setfleet.protocol.messages import BY_KIND, TYPES, decode_for_key, schema_of

SCENARIO_METADATA = "scenario"
RUN_METADATA = "run"
REJECTIONS_METADATA = "rejections"


# While a run goes, the recorder ends a chunk at every step, so that a recorder killed
# mid-run loses at most the step in progress (`setfleet salvage`). Each chunk is then
# compressed on its own, and successive steps, which repeat most of each other's sets,
# share nothing: once the run has ended cleanly the log is written again in chunks this
# large (paper-static with an imperfect detector, 150 steps: 8.5 MB -> 1.7 MB).
COMPACT_CHUNK_BYTES = 64 * 1024 * 1024
# ... and compressed at this zstd level, not the library's 3: its longer matches find the
# vertices that successive steps, an estimate and its fused message, and an imperfect
# detector's layers repeat (paper-static, p 0.8, q 3, 150 steps: 0.71 MB at level 9,
# 0.61 at 17).
COMPACT_LEVEL = 17
# Level 17 pays only where the messages repeat each other that much. Elsewhere it finds
# little more than level 9, at a rate that falls with the matches it finds: 12-15 MB of
# messages a second on paper-static (37-44 x smaller at level 9, and 5-16 % smaller again
# at 17), 6-8 on paper-moving (4 x, 2 % more), 1.8 on 24 UAVs of a 1.5 km town on a ring
# (2.2 x, 4 % more: 52 MB of messages kept the recorder busy for 28 s after a 16 s run,
# against 1 s at level 9). So a log whose messages come out of a quick level-3 pass less
# than ``COMPACT_REPEATS`` x smaller, or that holds more than ``COMPACT_FAST_BYTES`` of
# them, takes ``COMPACT_FAST_LEVEL``. The pass costs about 1 % of level 17's time, and the
# choice depends on the content alone: the same run, the same log.
COMPACT_FAST_LEVEL = 9
COMPACT_REPEATS = 10.0
COMPACT_FAST_BYTES = 256 * 1024 * 1024


class _Zstd:
    """What ``mcap.writer`` calls for a chunk (``zstandard.compress``), at a chosen level.
    mcap 1.6 has no parameter for it; its Writer looks the module up when it compresses."""

    def __init__(self, level: int):
        self._c = zstandard.ZstdCompressor(level=level)

    def compress(self, data: bytes) -> bytes:
        return self._c.compress(data)


def _level(path: Path) -> int:
    """The zstd level for compacting this log (see ``COMPACT_REPEATS``)."""
    size, packed = 0, 0
    c = zstandard.ZstdCompressor(level=3).compressobj()
    with open(path, "rb") as f:
        for rec in StreamReader(f, skip_magic=False).records:
            if isinstance(rec, Message):
                size += len(rec.data)
                if size > COMPACT_FAST_BYTES:
                    return COMPACT_FAST_LEVEL
                packed += len(c.compress(rec.data))
    packed += len(c.flush())
    return COMPACT_LEVEL if size >= COMPACT_REPEATS * packed else COMPACT_FAST_LEVEL


def compact(path: str | Path) -> None:
    """Write a finished log again in chunks of ``COMPACT_CHUNK_BYTES``: the same schemas,
    channels, messages (in the same order, with the same times and sequence numbers),
    metadata and attachments, so every reader reads the same log. The new file replaces
    the old one only once complete (a crash meanwhile leaves the old one)."""
    path = Path(path)
    tmp = path.with_name(path.name + ".compacting")
    level = _level(path)
    default = mcap.writer.zstandard
    with open(path, "rb") as src, open(tmp, "wb") as dst:
        mcap.writer.zstandard = _Zstd(level)
        try:
            _copy(src, dst)
        finally:
            mcap.writer.zstandard = default
    os.replace(tmp, path)


def _copy(src: IO[bytes], dst: IO[bytes]) -> None:
    w = Writer(dst, compression=CompressionType.ZSTD, chunk_size=COMPACT_CHUNK_BYTES)
    sid: dict[int, int] = {}
    cid: dict[int, int] = {}
    for rec in StreamReader(src, skip_magic=False).records:
        if isinstance(rec, Header):
            w.start(profile=rec.profile, library=rec.library)
        elif isinstance(rec, Schema) and rec.id not in sid:
            sid[rec.id] = w.register_schema(rec.name, rec.encoding, rec.data)
        elif isinstance(rec, Channel) and rec.id not in cid:
            cid[rec.id] = w.register_channel(rec.topic, rec.message_encoding, sid.get(rec.schema_id, 0), dict(rec.metadata))
        elif isinstance(rec, Message):
            w.add_message(cid[rec.channel_id], rec.log_time, rec.data, rec.publish_time, rec.sequence)
        elif isinstance(rec, Metadata):
            w.add_metadata(rec.name, dict(rec.metadata))
        elif isinstance(rec, Attachment):
            w.add_attachment(rec.create_time, rec.log_time, rec.name, rec.media_type, rec.data)
    w.finish()


class LogWriter:
    def __init__(self, out: IO[bytes], run_id: str, scenario_toml: str, detector: bool = False):
        self.run_id = run_id
        self.w = Writer(out, compression=CompressionType.ZSTD, chunk_size=4 * 1024 * 1024)
        self.w.start(profile="", library="setfleet")
        self.schemas = {t.TYPE: self._schema(t, detector) for t in TYPES}
        self.channels: dict[str, int] = {}
        self.seq = 0
        self.rank: dict[int, int] = {}
        self.w.add_metadata(SCENARIO_METADATA, {"toml": scenario_toml})
        self.w.add_metadata(RUN_METADATA, {"run_id": run_id})
        self.period_ns = 0

    def _schema(self, t, detector: bool) -> int:
        if t.WIRE == wire.MESSAGE_ENCODING:
            return self.w.register_schema(name=f"setfleet.{t.TYPE}", encoding=wire.SCHEMA_ENCODING, data=wire.schema_data())
        return self.w.register_schema(
            name=f"setfleet.{t.TYPE}", encoding="jsonschema", data=json.dumps(schema_of(t, detector)).encode()
        )

    def set_period(self, period_s: float) -> None:
        self.period_ns = int(round(period_s * 1e9))

    def write(self, rest: str, step: int, payload: bytes) -> None:
        topic = keys.full(self.run_id, rest)
        ch = self.channels.get(topic)
        if ch is None:
            kind, _ = keys.parse(rest)
            t = BY_KIND[kind]
            ch = self.w.register_channel(topic=topic, message_encoding=t.WIRE, schema_id=self.schemas[t.TYPE])
            self.channels[topic] = ch
        r = self.rank.get(step, 0)
        self.rank[step] = r + 1
        t = step * self.period_ns + r
        self.w.add_message(channel_id=ch, log_time=t, data=payload, publish_time=t, sequence=self.seq)
        self.seq += 1

    def flush(self) -> None:
        """End the current chunk and push it to the file: a crash loses nothing before."""
        self.w.flush()

    def finish(self, rejections: dict[str, int] | None = None) -> None:
        self.w.add_metadata(REJECTIONS_METADATA, {k: str(v) for k, v in sorted((rejections or {}).items())})
        self.w.finish()


@dataclass(frozen=True)
class LoggedMessage:
    topic: str
    rest: str  # the key without setfleet/<run>/
    kind: str  # state | detections | estimate | fused | truth
    log_time: int
    data: bytes
    encoding: str = "json"  # the channel's message encoding: json, or protobuf (estimates)

    def json(self) -> dict:
        """The payload as JSON: a protobuf estimate in its JSON form (GeoJSON sets)."""
        if self.encoding == "json":
            return json.loads(self.data)
        return decode_for_key(self.rest, self.data, self.encoding).to_json()

    def decode(self):
        """The message, decoded and checked (a :class:`ProtocolError` if it is not one)."""
        return decode_for_key(self.rest, self.data, self.encoding)


def rest_of(topic: str) -> str:
    """The key of a topic without its ``setfleet/<run>/`` prefix."""
    parts = topic.split("/", 2)
    return parts[2] if len(parts) == 3 and parts[0] == keys.ROOT else topic


def _reader(f):
    """The mcap library's reader, which meets a file too short for its magic or a record
    header with a bare ``struct.error``: that is a file that is not a (whole) MCAP log."""
    try:
        return make_reader(f)
    except struct.error as exc:
        raise McapError(f"not an MCAP file: {exc}") from None


def read_metadata(path: str | Path) -> dict[str, dict[str, str]]:
    with open(path, "rb") as f:
        reader = _reader(f)
        try:
            return {m.name: dict(m.metadata) for m in reader.iter_metadata()}
        except struct.error as exc:
            raise McapError(f"a record cut short: {exc}") from None


def iter_messages(path: str | Path) -> Iterator[LoggedMessage]:
    """Every message in log-time order (which is step order)."""
    with open(path, "rb") as f:
        reader = _reader(f)
        try:
            yield from _messages(reader)
        except struct.error as exc:
            raise McapError(f"a record cut short: {exc}") from None


def _messages(reader) -> Iterator[LoggedMessage]:
    for _schema, channel, message in reader.iter_messages(log_time_order=True):
        rest = rest_of(channel.topic)
        try:
            kind, _ = keys.parse(rest)
        except ValueError:
            kind = "unknown"
        yield LoggedMessage(channel.topic, rest, kind, message.log_time, message.data, channel.message_encoding)
