"""Each fusion computed once by the UAVs of one process that fuse the same sets.

On a complete graph every UAV fuses the same sets (its own estimate's and every other
UAV's, eqs 12-13), and :func:`setfleet.agents.geometry.intersect_all` takes them in an
order fixed by their vertices, so every UAV computes the same intersection (and with
shared bases, the same cut of its base, ``geometry.cut_all``). Where
several UAVs share a process (the in-process executor, which the tests and benches run,
and ``setfleet run --uavs-per-process``), each computed it again: on paper-moving, 3
UAVs, fusion was a fifth of the process's CPU with the perfect detector and a third with
q = 3 (its C_0 .. C_3 are fused one by one). :class:`FusionMemo` computes each once a
process: keyed by the sets' content (their WKB, in the order the intersection takes
them), it keeps what came out, and gives each later caller the same.

Nothing a run does changes with it. An intersection's result is a function of its
sets' content, and either a fresh object or one of the sets given (the one that needed
no cut). So a hit gives a fresh copy, made from the result's WKB (the same vertices in
the same order), or the caller's own set at the same place in its order: a UAV's sets,
and which of them are one object (short cuts of the estimator go by that), are what it
would have computed alone, whatever the other UAVs of its process did before it, and
whatever the memo dropped meanwhile. What GEOS failed at and the intersection redid is
counted again (``geometry.REPAIRS``). The tests compare whole logs with and without it.

A process that hosts one UAV leaves it off: there is nobody to share with, and the keys
cost about 11 us a set (WKB and its digest). So does a memo that finds almost nothing to
share (UAVs next to each other on a ring fuse different sets): past ``TRIAL`` look-ups
with fewer than ``MIN_HIT_SHARE`` of them found, it stops looking, which changes nothing
either. The judgement comes within a few steps: a complete graph finds most of its first
200 (187 on 24 UAVs), a ring none, and over a ring's 40 steps 11 of 2,000 (the bench's
24 UAVs in one process), where judging at 2,000 had 6 UAVs of a process pay for the keys
through the whole run. What it keeps is bounded by ``BUDGET_BYTES`` of WKB (issue 13's
150 MB a UAV process).
"""

from __future__ import annotations

import hashlib
from collections import Counter, OrderedDict
from contextlib import contextmanager
from typing import Callable, Iterator

import numpy as np
import shapely
from shapely.geometry.base import BaseGeometry

from setfleet.agents import geometry as G

BUDGET_BYTES = 24 << 20  # of results' WKB kept (a Zbar's is 2-25 KB); a step of 24 UAVs on a complete graph needs about 60 results
TRIAL = 200  # look-ups before the memo judges whether it pays (6 UAVs of a ring make about 50 a step) ...
MIN_HIT_SHARE = 0.05  # ... by the share of them it found


class FusionMemo:
    """Intersections by content, the least recently used dropped past ``budget`` bytes."""

    def __init__(self, budget: int = BUDGET_BYTES):
        self.budget, self.used = budget, 0
        self._kept: OrderedDict[tuple, tuple[str, object, Counter]] = OrderedDict()
        self.hits = self.misses = 0
        self.on = True

    def intersect(self, sets: list[tuple[BaseGeometry, np.ndarray | None]],
                  compute: Callable[[list[tuple[BaseGeometry, np.ndarray | None]]], BaseGeometry],
                  op: str = "meet") -> BaseGeometry:
        """compute(sets), or what it gave for sets of the same content, in the same order
        (``op`` names the operation: ``geometry.cut_all``'s base and regions are "cut")."""
        if not self.on:
            return compute(sets)
        if self.hits + self.misses == TRIAL and self.hits < MIN_HIT_SHARE * TRIAL:
            self.on = False
            self._kept.clear()
            self.used = 0
            return compute(sets)
        key = (op, *(hashlib.blake2b(shapely.to_wkb(g), digest_size=16).digest() for g, _ in sets))
        kept = self._kept.get(key)
        if kept is not None:
            self._kept.move_to_end(key)
            self.hits += 1
            kind, value, repairs = kept
            G.REPAIRS.update(repairs)
            if kind == "given":
                return sets[value][0]
            return G.EMPTY if kind == "empty" else shapely.from_wkb(value)
        self.misses += 1
        before = Counter(G.REPAIRS)
        out = compute(sets)
        repairs = Counter(G.REPAIRS) - before
        at = next((i for i, (g, _) in enumerate(sets) if g is out), None)
        if at is not None:
            self._kept[key] = ("given", at, repairs)
        elif out is G.EMPTY:
            self._kept[key] = ("empty", None, repairs)
        else:
            self._kept[key] = ("new", shapely.to_wkb(out), repairs)
            self.used += len(self._kept[key][1])
        while self.used > self.budget and self._kept:
            _, (kind, value, _) = self._kept.popitem(last=False)
            self.used -= len(value) if kind == "new" else 0
        return out


@contextmanager
def shared(on: bool = True, budget: int = BUDGET_BYTES) -> Iterator[FusionMemo | None]:
    """While in it (and ``on``), the UAVs of this process share their fusions."""
    before = G.MEMO
    G.MEMO = FusionMemo(budget) if on else None
    try:
        yield G.MEMO
    finally:
        G.MEMO = before


def share_in_this_process() -> None:
    """The UAVs of this process share their fusions from now on (a process that hosts several)."""
    G.MEMO = FusionMemo()
