"""Statistics and log measures for the benches: medians, quantiles, table cells, bytes and vertices of a log."""

from __future__ import annotations

import math
import statistics
from pathlib import Path

import orjson
import shapely

from setfleet.protocol.messages import Fused, decode_for_key
from setfleet.tools.runlog.mcaplog import iter_messages


def median(xs) -> float | None:
    xs = [x for x in xs if x is not None]
    return statistics.median(xs) if xs else None


def quantile(xs, q: float, empty: float | None = None) -> float | None:
    """The q-quantile of the values that are not None, interpolated linearly between
    order statistics; ``empty`` when there are none."""
    xs = sorted(x for x in xs if x is not None)
    if not xs:
        return empty
    i = q * (len(xs) - 1)
    lo, hi = math.floor(i), math.ceil(i)
    return xs[lo] + (xs[hi] - xs[lo]) * (i - lo)


def fmt(x, spec: str = ".1f", none: str = "-") -> str:
    return none if x is None else format(x, spec)


def fmt_rtf(x) -> str:
    """A realtime factor with the digits that matter: 25.2, 2.20, 0.078."""
    if x is None:
        return "-"
    return format(x, ".1f" if x >= 10 else ".2f" if x >= 0.1 else ".3f")


def table(header: list[str], rows: list[list]) -> str:
    out = ["| " + " | ".join(header) + " |", "|" + "|".join(" --- " for _ in header) + "|"]
    out += ["| " + " | ".join(str(c) for c in r) + " |" for r in rows]
    return "\n".join(out)


JSON_ESTIMATE = "estimate as JSON"  # what the same estimates weighed before issue 13


def log_sizes(path: Path) -> tuple[dict[str, list[int]], int]:
    """Bytes of every message by kind, and the number of steps, from a log; for estimates
    sent in binary (issue 13), also what each would weigh as the JSON of before
    (``JSON_ESTIMATE``: its JSON form, GeoJSON sets, written as the UAVs wrote it)."""
    sizes: dict[str, list[int]] = {}
    steps = set()
    for m in iter_messages(path):
        sizes.setdefault(m.kind, []).append(len(m.data))
        if m.kind == "estimate" and m.encoding != "json":
            sizes.setdefault(JSON_ESTIMATE, []).append(len(orjson.dumps(m.json(), option=orjson.OPT_SERIALIZE_NUMPY)))
        if m.kind == "truth":
            steps.add(m.log_time)
    return sizes, len(steps)


def mean_per_step(timings: dict[str, list[float]], phase: str) -> float | None:
    """A UAV's seconds in a phase per step it fused: for decode, timed once a message
    (its detections and its neighbours' estimates), the step's total."""
    n, v = len(timings.get("fuse", [])), timings.get(phase, [])
    return sum(v) / n if n and v else None


def vertex_series(path: Path) -> dict[int, tuple[int, int]]:
    """Step -> (largest Zbar, largest Z_j) vertex count over the UAVs' fused sets."""
    out: dict[int, tuple[int, int]] = {}
    for m in iter_messages(path):
        if m.kind != "fused":
            continue
        f = decode_for_key(m.rest, m.data, m.encoding)
        assert isinstance(f, Fused)
        zb = int(shapely.get_num_coordinates(f.undetected))
        zj = max((int(shapely.get_num_coordinates(z)) for z in f.targets.values()), default=0)
        a, b = out.get(f.step, (0, 0))
        out[f.step] = (max(a, zb), max(b, zj))
    return out


def sample_steps(steps: int, n: int = 10) -> list[int]:
    return sorted({min(steps - 1, round(i * (steps - 1) / (n - 1))) for i in range(n)}) if steps > 1 else [0]


def flat_ratio(xs: list[float], steps: int) -> tuple[float | None, float | None, float | None]:
    """Mean of the last 100 steps, of steps 100-200, and their ratio (xs[i]: step i+1)."""
    if steps < 300 or len(xs) < 250:
        return None, None, None
    early = statistics.fmean(xs[99:199])
    late = statistics.fmean(xs[-100:])
    return early, late, late / early if early > 0 else None


def vertex_peaks(vertices: dict[int, tuple[int, int]], i: int) -> tuple[int | None, int | None]:
    """The largest count of set i (0: Zbar, 1: Z_j) over steps 100-200 and over the last
    100 steps. The caps trigger an outer simplification at a fixed tolerance, which can
    leave more vertices than the cap (a town's buildings are all holes of Zbar): what must
    hold is that the counts stop growing."""
    ks = sorted(vertices)
    if len(ks) < 300:
        return None, None
    return max(vertices[k][i] for k in ks[100:201]), max(vertices[k][i] for k in ks[-100:])
