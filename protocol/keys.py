"""The key space (docs/architecture.md section 4, a contract).

Every key is ``setfleet/<run>/<rest>``. Actors speak in the ``<rest>`` part; the
transport adds and strips the run prefix, so that several runs share a network
without mixing.
"""

from __future__ import annotations

import functools
import re

ROOT = "setfleet"
_RUN_ID = re.compile(r"^[A-Za-z0-9_.-]{1,64}$")

WORLD_TRUTH = "world/truth"


def state(uav: int) -> str:
    return f"uav/{uav}/state"


def detections(uav: int) -> str:
    return f"uav/{uav}/detections"


def estimate(uav: int) -> str:
    return f"uav/{uav}/estimate"


def fused(uav: int) -> str:
    return f"uav/{uav}/fused"


def alive(name: str) -> str:
    """Liveliness token of a process: ``alive/world``, ``alive/uav/3``, ``alive/recorder``."""
    return f"alive/{name}"


def gone(name: str) -> str:
    """Liveliness token of an actor that stopped on its own error and left for good
    (``gone/uav/3``): its peers drop it at once, once its ``alive`` token is gone too."""
    return f"gone/{name}"


def check_run_id(run_id: str) -> str:
    if not _RUN_ID.match(run_id):
        raise ValueError(f"run id {run_id!r}: use 1 to 64 of A-Z a-z 0-9 _ . -")
    return run_id


def prefix(run_id: str) -> str:
    return f"{ROOT}/{check_run_id(run_id)}"


def full(run_id: str, rest: str) -> str:
    return f"{prefix(run_id)}/{rest}"


def relative(run_id: str, key: str) -> str | None:
    """``<rest>`` of a full key of this run, or None for a key of another run."""
    p = prefix(run_id) + "/"
    return key[len(p):] if key.startswith(p) else None


# A UAV id in canonical decimal (no leading zero): ``uav/07/state`` is not a key, or
# one UAV could speak under two names.
_UAV_KEY = re.compile(r"^uav/(0|[1-9]\d{0,5})/(state|detections|estimate|fused)$")


def parse(rest: str) -> tuple[str, int | None]:
    """(kind, uav) of a relative key: ('estimate', 2), ('truth', None); ValueError if unknown."""
    if rest == WORLD_TRUTH:
        return "truth", None
    m = _UAV_KEY.match(rest)
    if not m:
        raise ValueError(f"unknown key {rest!r}")
    return m.group(2), int(m.group(1))


@functools.lru_cache(maxsize=1 << 16)
def matches(pattern: str, key: str) -> bool:
    """Zenoh-style matching of a relative key by a pattern with ``*`` and ``**``.

    Cached: the in-process bus asks it of every subscription for every message, about the
    same few hundred keys each step (a 24-UAV step spent 13 % of its CPU here)."""
    return _match(pattern.split("/"), key.split("/"))


def _match(p: list[str], k: list[str]) -> bool:
    if not p:
        return not k
    if p[0] == "**":
        return any(_match(p[1:], k[i:]) for i in range(len(k) + 1))
    if not k:
        return False
    return (p[0] == "*" or p[0] == k[0]) and _match(p[1:], k[1:])
