"""``python -m setfleet.agents --uav I``: one UAV process (``--uav`` again: several UAVs
in one process, each its own actor on the process's Zenoh session)."""

import sys

from setfleet.agents.memo import share_in_this_process
from setfleet.agents.node import UavActor
from setfleet.protocol.node_main import main


def _flags(ap):
    ap.add_argument("--uav", type=int, action="append", required=True, help="a UAV's id (repeat to host several)")


def _refuse(reason: str):
    print(f"uav: {reason}", file=sys.stderr)
    raise SystemExit(2)


def _actors(sc, args):
    ids = args.uav
    if len(set(ids)) != len(ids):
        _refuse(f"--uav given twice for the same UAV: {ids}")
    bad = [i for i in ids if not 0 <= i < sc.uavs.count]
    if bad:
        _refuse(f"no UAV {bad[0]} in this scenario (it has {sc.uavs.count})")
    actors = [UavActor(sc, i, args.realtime) for i in ids]
    if len(actors) == 1:
        return actors[0]
    share_in_this_process()
    return actors


if __name__ == "__main__":
    sys.exit(main("uav", _actors, _flags))
