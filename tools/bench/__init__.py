"""``setfleet bench``: benchmarks that print figures (never asserted in tests).

Each kind lives in its own module with ``add_arguments(parser)`` and ``main(args)``:
``quality`` (planners against baselines and the coverage bound), ``speed`` (realtime
factor, phases, bytes, scaling), ``faults`` (the fault matrix), ``network``
(transport faults between hosts, through a TCP fault proxy) and ``detector`` (what an
imperfect detector costs, and the guarantee under it).
"""

from __future__ import annotations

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
