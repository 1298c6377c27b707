"""Which UAVs share a UAV process (``setfleet run --uavs-per-process K|auto``)."""

from __future__ import annotations

import math
import os

from setfleet.protocol.errors import SetfleetError
from setfleet.protocol.scenario import Scenario


class LaunchError(SetfleetError, ValueError):
    """Launch options that cannot go together: refused before anything starts."""


def uav_groups(sc: Scenario, per_process: int | str, hosts: bool = False) -> list[list[int]]:
    """The UAVs of each UAV process: consecutive ids, ``per_process`` to a process.

    One UAV a process is the contract's default: a UAV then fails, freezes and is killed
    alone. On a machine with fewer cores than UAVs the processes cost each other more
    than their work (48 UAVs on 2 cores: 2.6 times the CPU of the same steps in one
    process; README, *Speed*), so a large fleet may put several UAVs in one process,
    each still its own actor with its own keys. Consecutive ids, because a ring's
    neighbours are. A fault that kills or freezes a UAV stops its whole process, and a
    host plan places processes by UAV, so neither goes with groups.

    ``"auto"``: two UAV processes a core (24 and 48 UAVs ran fastest so on 2 cores, in 4
    processes), and one UAV a process where the fleet is that small, where faults kill
    or freeze UAVs, or with hosts."""
    faults = bool(sc.faults.kills or sc.faults.freezes)
    if per_process == "auto":
        per_process = 1 if faults or hosts else max(1, math.ceil(sc.uavs.count / (2 * (os.cpu_count() or 1))))
    if not isinstance(per_process, int) or per_process < 1:
        raise LaunchError(f"uavs per process must be 'auto' or at least 1, got {per_process!r}")
    if per_process > 1 and faults:
        raise LaunchError("a scenario that kills or freezes UAVs needs one UAV per process "
                          "(the fault would stop every UAV of the process)")
    if per_process > 1 and hosts:
        raise LaunchError("--hosts places one UAV per process: no --uavs-per-process with it")
    n = sc.uavs.count
    return [list(range(i, min(i + per_process, n))) for i in range(0, n, per_process)]
