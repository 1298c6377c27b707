"""Reading a log that may be damaged: record after record, up to the first damage.

A log cut short by a crash, or a partial copy, ends in a torn record or chunk. The one
tolerant reader of the project: :func:`read_log` (``setfleet replay``, the Rerun
mapping offline) and ``setfleet salvage`` both read through :class:`TolerantRecords`.
"""

from __future__ import annotations

import struct
from dataclasses import dataclass
from pathlib import Path
from typing import Iterable, Iterator

from mcap.exceptions import McapError
from mcap.records import Channel, Chunk, DataEnd, Footer, Message as McapMessage, Metadata
from mcap.stream_reader import CRCValidationError, StreamReader

from setfleet.protocol.errors import SetfleetError
from setfleet.protocol.messages import Message, ProtocolError, decode_for_key
from setfleet.protocol.scenario import Scenario, ScenarioError, parse_scenario
from setfleet.tools.runlog.mcaplog import RUN_METADATA, SCENARIO_METADATA, rest_of


def _why(exc: BaseException) -> str:
    return f"{type(exc).__name__}: {exc}" if str(exc) else type(exc).__name__


class TolerantRecords:
    """The records of a stream of MCAP records in file order, up to the first damage.

    A log cut short by a crash, or a partial copy, ends in a torn record or chunk:
    iteration stops there, and :attr:`damage` says why (None if the end was reached).
    The one tolerant reader of the project: ``setfleet replay`` and ``setfleet salvage``
    both read through it.
    """

    def __init__(self, records: Iterable):
        self._records = records
        self.damage: str | None = None

    def __iter__(self) -> Iterator:
        try:
            yield from self._records
        except (McapError, CRCValidationError, EOFError, ValueError, struct.error, OSError) as exc:
            self.damage = _why(exc)
        except Exception as exc:  # noqa: BLE001 - a torn zstd frame raises the decompressor's own error
            self.damage = _why(exc)


class ReplayError(SetfleetError, RuntimeError):
    """The log cannot be replayed at all (no scenario in it, not an MCAP file)."""


@dataclass
class LogStream:
    """A log opened for replay: its scenario, then its messages, read once, in file order."""

    path: Path
    scenario: Scenario
    run_id: str | None
    _records: Iterator
    _pending: list
    damaged: str | None = None  # set once reading stopped at damage
    skipped: int = 0  # messages that did not decode (left out)
    complete: bool = False  # the end of the data section was reached

    def messages(self) -> Iterator[tuple[str, Message]]:
        """(key without ``setfleet/<run>/``, decoded message), in the order recorded."""
        channels: dict[int, tuple[str, str]] = {}  # id -> topic, message encoding
        for rec in self._iter():
            if isinstance(rec, Channel):
                channels[rec.id] = (rec.topic, rec.message_encoding)
            elif isinstance(rec, McapMessage):
                if rec.channel_id not in channels:
                    self.skipped += 1
                    continue
                topic, encoding = channels[rec.channel_id]
                rest = rest_of(topic)
                try:
                    msg = decode_for_key(rest, rec.data, encoding)
                except ProtocolError:
                    self.skipped += 1
                    continue
                yield rest, msg
            elif isinstance(rec, (DataEnd, Footer)):
                self.complete = True
                return

    def _iter(self) -> Iterator:
        yield from self._pending
        self._pending = []
        records = TolerantRecords(self._records)
        yield from records
        self.damaged = records.damage


def read_log(path: str | Path) -> LogStream:
    """Open ``path`` for replay: find the scenario metadata, keep the rest for later.

    The metadata records are written at the start of the log, so even a log cut short
    has its scenario. Raises :class:`ReplayError` when there is no scenario to be had.
    """
    path = Path(path)
    try:
        f = open(path, "rb")
    except OSError as exc:
        raise ReplayError(f"{path}: {exc}") from None
    records = StreamReader(f, validate_crcs=True, record_size_limit=1 << 30).records
    pending: list = []
    meta: dict[str, dict[str, str]] = {}
    damage = None
    try:
        for rec in records:
            if isinstance(rec, Metadata):
                meta[rec.name] = dict(rec.metadata)
                if SCENARIO_METADATA in meta and RUN_METADATA in meta:
                    break
                continue
            pending.append(rec)
            if isinstance(rec, (Chunk, McapMessage)) or len(pending) > 10_000:
                # The recorder writes its metadata before any message: stop looking.
                if SCENARIO_METADATA in meta:
                    break
    except Exception as exc:  # noqa: BLE001 - any damage before the scenario is fatal below
        damage = f"{type(exc).__name__}: {exc}"
    if SCENARIO_METADATA not in meta or "toml" not in meta[SCENARIO_METADATA]:
        f.close()
        why = f" (reading stopped: {damage})" if damage else ""
        raise ReplayError(f"{path}: no 'scenario' metadata record with key 'toml'{why}")
    try:
        sc = parse_scenario(meta[SCENARIO_METADATA]["toml"], f"{path} metadata")
    except ScenarioError as exc:
        f.close()
        raise ReplayError(f"{path}: {exc}") from None
    run_id = meta.get(RUN_METADATA, {}).get("run_id")

    def rest():
        try:
            if damage is None:
                yield from records
            else:
                raise EOFError(damage)
        finally:
            f.close()

    return LogStream(path, sc, run_id, rest(), pending)
