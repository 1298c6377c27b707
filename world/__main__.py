"""``python -m world``: the world process."""

import sys

from protocol.node_main import main
from world.node import WorldActor

if __name__ == "__main__":
    sys.exit(main("world", lambda sc, args: WorldActor(sc, args.realtime)))
