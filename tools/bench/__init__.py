"""``setfleet bench``: benchmarks that print figures (never asserted in tests).

Each kind lives in its own module with ``add_arguments(parser)`` and ``main(args)``:
``quality`` (planners against baselines and the coverage bound), ``speed`` (realtime
factor, phases, bytes, scaling), ``faults`` (the fault matrix), ``network``
(transport faults between hosts, through a TCP fault proxy) and ``detector`` (what an
imperfect detector costs, and the guarantee under it).
"""

from __future__ import annotations

import argparse
import importlib

KINDS = {
    "quality": "setfleet.tools.bench.quality",
    "speed": "setfleet.tools.bench.speed",
    "faults": "setfleet.tools.bench.faults",
    "network": "setfleet.tools.bench.network",
    "detector": "setfleet.tools.bench.detector",
}


def add_parser(sub) -> None:
    p = sub.add_parser("bench", help="benchmarks: quality, speed, faults, network, detector")
    kinds = p.add_subparsers(dest="kind", required=True)
    for kind, module in KINDS.items():
        try:
            mod = importlib.import_module(module)
        except ImportError:
            continue
        kp = kinds.add_parser(kind, help=(mod.__doc__ or "").strip().splitlines()[0] if mod.__doc__ else None)
        mod.add_arguments(kp)
        kp.set_defaults(func=mod.main)


def at_least(least: int):
    """An argparse type: an integer >= ``least``. A count of 0 seeds or -1 repeats is an
    error at the command line, not a default taken in silence or a traceback later."""

    def parse(text: str) -> int:
        try:
            value = int(text)
        except ValueError:
            raise argparse.ArgumentTypeError(f"must be an integer, got {text!r}") from None
        if value < least:
            raise argparse.ArgumentTypeError(f"must be >= {least}, got {value}")
        return value

    return parse


def int_list(least: int):
    """An argparse type: comma-separated integers, each >= ``least`` ("3,6,12")."""
    one = at_least(least)

    def parse(text: str) -> list[int]:
        return [one(x.strip()) for x in text.split(",") if x.strip()]

    return parse
