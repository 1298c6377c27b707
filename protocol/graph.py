"""The communication graph of section 1.3: who hears whose estimates.

Undirected. With ``range_m > 0`` an edge also needs its two UAVs within range at the
step (a time-varying graph); that test happens at the receiver, on the positions
carried by the estimates.
"""

from __future__ import annotations

import math

from setfleet.protocol.scenario import Comms


def edges(comms: Comms, count: int) -> set[frozenset[int]]:
    g = comms.graph
    if g == "complete":
        return {frozenset((i, j)) for i in range(count) for j in range(i + 1, count)}
    if g == "ring":
        return {frozenset((i, (i + 1) % count)) for i in range(count)} if count > 2 else edges_line(count)
    if g == "line":
        return edges_line(count)
    if g == "star":
        return {frozenset((0, i)) for i in range(1, count)}
    if g == "none":
        return set()
    if g == "explicit":
        return {frozenset(e) for e in comms.edges}
    raise ValueError(f"unknown graph {g!r}")


def edges_line(count: int) -> set[frozenset[int]]:
    return {frozenset((i, i + 1)) for i in range(count - 1)}


def neighbours(comms: Comms, count: int, uav: int) -> list[int]:
    """N_i: the UAVs that share an edge with ``uav``, in id order."""
    return sorted(j for e in edges(comms, count) if uav in e for j in e if j != uav)


def fuses_as_its_neighbours(comms: Comms, count: int, uav: int) -> bool:
    """Whether ``uav`` and each of its neighbours hear exactly the same UAVs (it and they),
    so that with every estimate delivered they all fuse the same estimates: a complete
    graph, or a clique that no other UAV touches, and no range to break it up."""
    if comms.range_m > 0:
        return False
    es = edges(comms, count)

    def closed(i: int) -> set[int]:
        return {i} | {j for e in es if i in e for j in e}

    mine = closed(uav)
    return len(mine) > 1 and all(closed(j) == mine for j in mine)


def in_range(comms: Comms, a: tuple[float, float], b: tuple[float, float]) -> bool:
    return comms.range_m <= 0 or math.dist(a, b) <= comms.range_m
