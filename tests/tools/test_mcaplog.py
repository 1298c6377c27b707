"""The log's writer: a finished log is written again in large chunks, record for record."""

from __future__ import annotations

import shutil

import zstandard
from mcap.reader import make_reader
from mcap.records import Chunk
from mcap.stream_reader import StreamReader

from setfleet.protocol.scenario import load_scenario, with_overrides
from setfleet.tools.runlog.audit import audit
from setfleet.tools.runlog.mcaplog import COMPACT_LEVEL, compact, iter_messages, read_metadata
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
