"""The log's writer: a finished log is written again in large chunks, record for record."""

from __future__ import annotations

import random
import shutil

import zstandard
from mcap.reader import make_reader
from mcap.records import Chunk, Message
from mcap.stream_reader import StreamReader
from mcap.writer import CompressionType, Writer

from setfleet.protocol.scenario import load_scenario, with_overrides
from setfleet.tools.runlog.audit import audit
from setfleet.tools.runlog.mcaplog import COMPACT_FAST_LEVEL, COMPACT_LEVEL, compact, iter_messages, read_metadata
from setfleet.tools.runtime.inprocess import run_inprocess

from helpers import per_step_chunks


def chunks(path) -> int:
    with open(path, "rb") as f:
        return len(make_reader(f).get_summary().chunk_indexes)


def test_compaction_keeps_every_record_and_shrinks_the_log(tmp_path):
    sc = with_overrides(load_scenario("paper-static"), steps=40, **{"planner.kind": "lawnmower"})
    res = run_inprocess(sc, tmp_path / "run")
    assert chunks(res.log_path) == 1  # the executor's log is compacted once the run is over
    # The log as the recorder writes it while the run goes: one chunk a step.
    per_step = per_step_chunks(res.log_path, tmp_path / "per-step.mcap")
    assert chunks(per_step) == sc.steps
    compacted = tmp_path / "compacted.mcap"
    shutil.copy(per_step, compacted)
    compact(compacted)
    assert chunks(compacted) == 1
    assert list(iter_messages(compacted)) == list(iter_messages(per_step))
    assert read_metadata(compacted) == read_metadata(per_step)
    assert compacted.stat().st_size < 0.5 * per_step.stat().st_size
    a, b = audit(per_step), audit(compacted)
    assert a.ok and b.ok and (a.checks, a.messages) == (b.checks, b.messages)
    assert not list(tmp_path.glob("*.compacting"))


def test_compaction_compresses_harder_than_the_library_default(tmp_path):
    """mcap 1.6 compresses every chunk at zstd level 3; ``compact`` swaps in a stronger
    level. Should a new mcap stop looking the compressor up where ``compact`` puts it, the
    chunk would come out at level 3 and this would fail."""
    sc = with_overrides(load_scenario("paper-static"), steps=30, **{"planner.kind": "lawnmower"})
    res = run_inprocess(sc, tmp_path / "run")
    with open(res.log_path, "rb") as f:
        chunk = next(r for r in StreamReader(f, skip_magic=False, emit_chunks=True).records if isinstance(r, Chunk))
    assert chunk.compression == "zstd"
    raw = zstandard.ZstdDecompressor().decompress(chunk.data, max_output_size=chunk.uncompressed_size)
    assert len(raw) == chunk.uncompressed_size
    assert len(chunk.data) < 0.9 * len(zstandard.compress(raw, 3))
    assert len(chunk.data) <= len(zstandard.ZstdCompressor(level=COMPACT_LEVEL).compress(raw))


def _chunk(path) -> tuple[bytes, bytes]:
    """The one chunk of a compacted log: as stored, and its content."""
    with open(path, "rb") as f:
        chunk = next(r for r in StreamReader(f, skip_magic=False, emit_chunks=True).records if isinstance(r, Chunk))
    return chunk.data, zstandard.ZstdDecompressor().decompress(chunk.data, max_output_size=chunk.uncompressed_size)


def _messages(path) -> list[bytes]:
    with open(path, "rb") as f:
        return [r.data for r in StreamReader(f, skip_magic=False).records if isinstance(r, Message)]


def test_compaction_saves_the_slow_level_for_messages_that_repeat_each_other(tmp_path):
    """Level 17 is kept for messages that repeat each other (a static run's sets); messages
    that do not (a large fleet's) take level 9, which level 17 would beat by a few per
    cent at a small fraction of the speed. Two logs of 300 messages: each a copy of the
    one before with a few bytes changed, and each all fresh bytes."""
    rng = random.Random(7)
    base = bytearray(rng.randbytes(4000))
    logs = {}
    for name in ("repeating", "fresh"):
        path = logs[name] = tmp_path / f"{name}.mcap"
        with open(path, "wb") as f:
            w = Writer(f, compression=CompressionType.ZSTD, chunk_size=16 * 1024)
            w.start(profile="", library="test")
            ch = w.register_channel("t", "application/octet-stream", 0)
            for i in range(300):
                if name == "repeating":
                    base[rng.randrange(len(base))] = rng.randrange(256)
                    data = bytes(base)
                else:
                    data = rng.randbytes(4000)
                w.add_message(ch, i, data, i, i)
            w.finish()
        sent = _messages(path)
        compact(path)
        assert _messages(path) == sent
    for name, level in (("repeating", COMPACT_LEVEL), ("fresh", COMPACT_FAST_LEVEL)):
        stored, raw = _chunk(logs[name])
        assert stored == zstandard.ZstdCompressor(level=level).compress(raw), name
