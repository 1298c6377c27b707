"""Scenario files (docs/architecture.md section 3, a contract): defaults and validation.

A scenario is TOML. Built-ins ship as package data under ``protocol/scenario/builtin`` and are
named by their file stem (``paper-static``); any other argument is a path. Every
problem is reported as one :class:`ScenarioError` naming the key and the reason, so the
CLI can print it and exit with status 2 before anything starts.
"""

from __future__ import annotations

import copy
import math
import re
from importlib.metadata import entry_points
from typing import Any

import numpy as np
import shapely
from shapely.geometry import Point, Polygon, box

from setfleet.protocol.scenario.model import (
    Comms,
    Faults,
    Freeze,
    Kill,
    Obstacle,
    Partition,
    PlannerSpec,
    Scenario,
    ScenarioError,
    Sensor,
    Targets,
    Uavs,
)

GRAPHS = ("complete", "ring", "line", "star", "none", "explicit")
PLANNERS = ("sweep", "mpc", "mpc-paper", "greedy", "lawnmower", "random", "straight")
CRITERIA = ("paper", "tracking")
PERTURBATIONS = ("disk", "box")
MAX_MISSES = 16  # sensor.max_misses: every set of a UAV is kept as q + 1 sets
MAX_FALSE_ALARM_RATE = 100.0  # sensor.false_alarm_rate, per UAV and step
# A planner from outside setfleet (setfleet.agents.planners.plugins imports and checks it).
ENTRY_POINT_GROUP = "setfleet.planners"
_PLUGIN = re.compile(r"^[A-Za-z_][A-Za-z0-9_]*(\.[A-Za-z_][A-Za-z0-9_]*)*:[A-Za-z_][A-Za-z0-9_]*$")


# --- the schema: for each section, key -> (kind, default). ``REQUIRED`` has no default.
REQUIRED = object()
_TOP = {"name": ("str", "unnamed"), "steps": ("int", 100), "period_s": ("float", 1.0), "seed": ("int", 1)}
_SECTIONS: dict[str, dict[str, tuple[str, Any]]] = {
    "area": {"bounds": ("floats4", [0.0, 0.0, 500.0, 500.0])},
    "uavs": {
        "count": ("int", 3),
        "altitude_m": ("float", 100.0),
        "speed_mps": ("float", 15.0),
        "max_turn_rad": ("float", math.pi / 4),
        "start": ("points3", None),
    },
    "sensor": {
        "fov_full_angle_rad": ("floats2", [math.pi / 4, math.pi / 4]),
        "noise_box_m": ("floats2", [10.0, 10.0]),
        "detection_probability": ("float", 1.0),
        "max_misses": ("int", 0),
        "false_alarm_rate": ("float", 0.0),
    },
    "targets": {
        "count": ("int", 6),
        "max_speed_mps": ("float", 0.0),
        "perturbation": ("str", "disk"),
        "positions": ("points2", None),
    },
    "comms": {"graph": ("str", "complete"), "edges": ("edges", []), "range_m": ("float", 0.0), "shared_bases": ("bool", False)},
    "planner": {
        "kind": ("str", "sweep"),
        "horizon": ("int", 2),
        "headings": ("int", 5),
        "alpha": ("float", 1.0),
        "mu": ("float", 0.1),
        "criterion": ("str", "tracking"),
    },
    "faults": {
        "drop_probability": ("float", 0.0),
        "delay_steps": ("int", 0),
        "partitions": ("tables", []),
        "kills": ("tables", []),
        "freezes": ("tables", []),
        "latency_ms": ("float", 0.0),
        "jitter_ms": ("float", 0.0),
    },
}
_OBSTACLE_KEYS = {"footprint", "height", "vertices"}
# Keys added after logs existed: the resolved document (which a log keeps as its
# scenario metadata) holds them only when the scenario gives them, so a scenario that
# does not keeps the resolved text, and the log, it always had.
_UNWRITTEN_DEFAULTS = {("sensor", "detection_probability"), ("sensor", "max_misses"), ("sensor", "false_alarm_rate")}


def _check_kind(key: str, value: Any, kind: str) -> Any:
    def num(v: Any, k: str) -> float:
        if isinstance(v, bool) or not isinstance(v, (int, float)):
            raise ScenarioError(k, f"expected a number, got {type(v).__name__} {v!r}")
        if not math.isfinite(v):
            raise ScenarioError(k, f"must be finite, got {v!r}")
        return float(v)

    def points(v: Any, dim: int) -> list[list[float]]:
        if not isinstance(v, list):
            raise ScenarioError(key, f"expected a list of [{'x, y' if dim == 2 else 'x, y, heading'}], got {v!r}")
        out = []
        for n, p in enumerate(v):
            if not isinstance(p, list) or len(p) != dim:
                raise ScenarioError(f"{key}[{n}]", f"expected {dim} numbers, got {p!r}")
            out.append([num(c, f"{key}[{n}]") for c in p])
        return out

    if kind == "bool":
        if not isinstance(value, bool):
            raise ScenarioError(key, f"expected true or false, got {value!r}")
        return value
    if kind == "str":
        if not isinstance(value, str):
            raise ScenarioError(key, f"expected a string, got {value!r}")
        return value
    if kind == "int":
        if isinstance(value, bool) or not isinstance(value, int):
            raise ScenarioError(key, f"expected an integer, got {value!r}")
        return value
    if kind == "float":
        return num(value, key)
    if kind in ("floats2", "floats4"):
        n = int(kind[-1])
        if not isinstance(value, list) or len(value) != n:
            raise ScenarioError(key, f"expected a list of {n} numbers, got {value!r}")
        return [num(v, key) for v in value]
    if kind == "points2":
        return points(value, 2)
    if kind == "points3":
        return points(value, 3)
    if kind == "edges":
        if not isinstance(value, list):
            raise ScenarioError(key, f"expected a list of [i, j] pairs, got {value!r}")
        out = []
        for n, e in enumerate(value):
            if not (isinstance(e, list) and len(e) == 2 and all(isinstance(x, int) and not isinstance(x, bool) for x in e)):
                raise ScenarioError(f"{key}[{n}]", f"expected a pair of UAV ids [i, j], got {e!r}")
            out.append(list(e))
        return out
    if kind == "tables":
        if not isinstance(value, list) or not all(isinstance(t, dict) for t in value):
            raise ScenarioError(key, f"expected a list of tables, got {value!r}")
        return value
    raise AssertionError(kind)


def _resolve(doc: dict) -> dict:
    """Type-check every key and fill in defaults; unknown keys are refused."""
    if not isinstance(doc, dict):
        raise ScenarioError("<toml>", "the document must be a table")
    known = set(_TOP) | set(_SECTIONS) | {"obstacles"}
    for key in doc:
        if key not in known:
            raise ScenarioError(key, f"unknown key (known: {', '.join(sorted(known))})")
    out: dict[str, Any] = {}
    for key, (kind, default) in _TOP.items():
        out[key] = _check_kind(key, doc[key], kind) if key in doc else default
    for section, keys in _SECTIONS.items():
        given = doc.get(section, {})
        if not isinstance(given, dict):
            raise ScenarioError(section, "expected a table")
        for key in given:
            if key not in keys:
                raise ScenarioError(f"{section}.{key}", f"unknown key (known: {', '.join(keys)})")
        out[section] = {
            key: (_check_kind(f"{section}.{key}", given[key], kind) if key in given else copy.deepcopy(default))
            for key, (kind, default) in keys.items()
            if key in given or (section, key) not in _UNWRITTEN_DEFAULTS
        }
    obstacles = doc.get("obstacles", [])
    if not isinstance(obstacles, list) or not all(isinstance(o, dict) for o in obstacles):
        raise ScenarioError("obstacles", "expected an array of tables [[obstacles]]")
    out["obstacles"] = []
    for n, o in enumerate(obstacles):
        key = f"obstacles[{n}]"
        for k in o:
            if k not in _OBSTACLE_KEYS:
                raise ScenarioError(f"{key}.{k}", "unknown key (known: footprint, height, vertices)")
        if "vertices" in o:
            if "footprint" in o or "height" in o:
                raise ScenarioError(key, "give either vertices, or footprint and height, not both")
            out["obstacles"].append({"vertices": _check_kind(f"{key}.vertices", o["vertices"], "points3")})
        elif "footprint" in o and "height" in o:
            out["obstacles"].append(
                {
                    "footprint": _check_kind(f"{key}.footprint", o["footprint"], "points2"),
                    "height": _check_kind(f"{key}.height", o["height"], "float"),
                }
            )
        else:
            raise ScenarioError(key, "needs footprint and height, or vertices")
    return out


def _obstacle(key: str, spec: dict) -> Obstacle:
    if "vertices" in spec:
        pts = np.asarray(spec["vertices"], dtype=float)
        if len(pts) < 4:
            raise ScenarioError(f"{key}.vertices", "a polytope needs at least 4 vertices")
        if np.any(pts[:, 2] < 0):
            raise ScenarioError(f"{key}.vertices", "vertices must be at or above the ground (z >= 0)")
        if not np.any(pts[:, 2] > 0):
            raise ScenarioError(f"{key}.vertices", "a polytope needs a vertex above the ground (z > 0)")
    else:
        fp = spec["footprint"]
        height = spec["height"]
        if height <= 0:
            raise ScenarioError(f"{key}.height", f"must be > 0, got {height}")
        if len(fp) < 3:
            raise ScenarioError(f"{key}.footprint", "needs at least 3 corners")
        poly = Polygon(fp)
        if not poly.is_valid or poly.area <= 0:
            raise ScenarioError(f"{key}.footprint", "is not a simple polygon with positive area")
        hull = poly.convex_hull
        if not math.isclose(hull.area, poly.area, rel_tol=1e-9, abs_tol=1e-9):
            raise ScenarioError(f"{key}.footprint", "is not convex (obstacles must be convex polytopes)")
        pts = np.array([[x, y, z] for z in (0.0, height) for x, y in fp], dtype=float)
    hull2 = shapely.MultiPoint(pts[:, :2]).convex_hull
    if not isinstance(hull2, Polygon) or hull2.area <= 0:
        raise ScenarioError(key, "the polytope has no ground footprint with positive area")
    return Obstacle(tuple(map(tuple, pts.tolist())), shapely.normalize(hull2), float(pts[:, 2].max()))


def _neighbour_pairs(graph: str, n: int, edges: list[list[int]], key: str = "comms.edges") -> None:
    for e_n, (i, j) in enumerate(edges):
        for u in (i, j):
            if not 0 <= u < n:
                raise ScenarioError(f"{key}[{e_n}]", f"names UAV {u}, but uavs.count = {n}")
        if i == j:
            raise ScenarioError(f"{key}[{e_n}]", "an edge joins two different UAVs")


# The name starts the default run id (``<name>-<8 hex>``, at most 64 characters of the
# key space's alphabet) and the default output folder (``runs/<name>``).
_NAME = re.compile(r"^[A-Za-z0-9][A-Za-z0-9_.-]{0,47}$")


def _plugin_kind(kind: str) -> bool:
    """``module:Class``, or a name in the entry points of setfleet.planners (read from
    the installed packages' metadata, nothing imported)."""
    if _PLUGIN.match(kind):
        return True
    return any(ep.name == kind for ep in entry_points(group=ENTRY_POINT_GROUP))


def from_dict(doc: dict) -> Scenario:
    d = _resolve(doc)
    if not _NAME.match(d["name"]):
        raise ScenarioError("name", f"{d['name']!r}: use 1 to 48 of A-Z a-z 0-9 _ . -, starting with a letter or digit")
    if d["steps"] < 1:
        raise ScenarioError("steps", f"must be >= 1, got {d['steps']}")
    if d["period_s"] <= 0:
        raise ScenarioError("period_s", f"must be > 0, got {d['period_s']}")
    xmin, ymin, xmax, ymax = d["area"]["bounds"]
    if not (xmax > xmin and ymax > ymin):
        raise ScenarioError("area.bounds", "needs xmin < xmax and ymin < ymax")
    area = box(xmin, ymin, xmax, ymax)
    obstacles = tuple(_obstacle(f"obstacles[{n}]", o) for n, o in enumerate(d["obstacles"]))
    for n, o in enumerate(obstacles):
        if not area.covers(o.footprint):
            raise ScenarioError(f"obstacles[{n}]", "lies (partly) outside area.bounds")

    u = d["uavs"]
    if u["count"] < 1:
        raise ScenarioError("uavs.count", f"must be >= 1, got {u['count']}")
    for key in ("altitude_m", "speed_mps"):
        if u[key] <= 0:
            raise ScenarioError(f"uavs.{key}", f"must be > 0, got {u[key]}")
    if not 0 < u["max_turn_rad"] <= math.pi:
        raise ScenarioError("uavs.max_turn_rad", f"must be in (0, pi], got {u['max_turn_rad']}")
    if u["start"] is None:
        # Default: spread along the bottom edge, heading north.
        n = u["count"]
        u["start"] = [
            [xmin + (xmax - xmin) * (i + 0.5) / n, ymin + 0.04 * (ymax - ymin), math.pi / 2] for i in range(n)
        ]
    if len(u["start"]) != u["count"]:
        raise ScenarioError("uavs.start", f"has {len(u['start'])} entries, but uavs.count = {u['count']}")
    for n, (x, y, _) in enumerate(u["start"]):
        if not area.covers(Point(x, y)):
            raise ScenarioError(f"uavs.start[{n}]", f"({x}, {y}) is outside area.bounds")
        for m, o in enumerate(obstacles):
            if o.height >= u["altitude_m"] and o.footprint.covers(Point(x, y)):
                raise ScenarioError(f"uavs.start[{n}]", f"({x}, {y}) is inside obstacles[{m}] at the flight altitude")

    s = d["sensor"]
    for a in s["fov_full_angle_rad"]:
        if not 0 < a < math.pi:
            raise ScenarioError("sensor.fov_full_angle_rad", f"each angle must be in (0, pi), got {a}")
    for w in s["noise_box_m"]:
        if w < 0:
            raise ScenarioError("sensor.noise_box_m", f"must be >= 0, got {w}")
    p_det = s.get("detection_probability", 1.0)
    if not 0 <= p_det <= 1:
        raise ScenarioError("sensor.detection_probability", f"must be in [0, 1], got {p_det}")
    q = s.get("max_misses", 0)
    if q < 0:
        raise ScenarioError("sensor.max_misses", f"must be >= 0, got {q}")
    if q > MAX_MISSES:
        raise ScenarioError("sensor.max_misses", f"must be <= {MAX_MISSES} (each miss allowed is one more set per set), got {q}")
    rate = s.get("false_alarm_rate", 0.0)
    if rate < 0:
        raise ScenarioError("sensor.false_alarm_rate", f"must be >= 0, got {rate}")
    if rate > MAX_FALSE_ALARM_RATE:
        raise ScenarioError("sensor.false_alarm_rate", f"must be <= {MAX_FALSE_ALARM_RATE} per UAV and step, got {rate}")

    t = d["targets"]
    if t["count"] < 0:
        raise ScenarioError("targets.count", f"must be >= 0, got {t['count']}")
    if t["max_speed_mps"] < 0:
        raise ScenarioError("targets.max_speed_mps", f"must be >= 0, got {t['max_speed_mps']}")
    if t["perturbation"] not in PERTURBATIONS:
        raise ScenarioError("targets.perturbation", f"must be one of {', '.join(PERTURBATIONS)}, got {t['perturbation']!r}")
    free = area.difference(shapely.union_all([o.footprint for o in obstacles])) if obstacles else area
    if t["positions"] is None:
        t["positions"] = _draw_positions(free, t["count"], d["seed"])
    if len(t["positions"]) != t["count"]:
        raise ScenarioError("targets.positions", f"has {len(t['positions'])} entries, but targets.count = {t['count']}")
    for n, (x, y) in enumerate(t["positions"]):
        if not area.covers(Point(x, y)):
            raise ScenarioError(f"targets.positions[{n}]", f"({x}, {y}) is outside area.bounds")
        for m, o in enumerate(obstacles):
            if o.footprint.intersects(Point(x, y)):
                raise ScenarioError(f"targets.positions[{n}]", f"({x}, {y}) is inside obstacles[{m}]")

    c = d["comms"]
    if c["graph"] not in GRAPHS:
        raise ScenarioError("comms.graph", f"must be one of {', '.join(GRAPHS)}, got {c['graph']!r}")
    _neighbour_pairs(c["graph"], u["count"], c["edges"])
    if c["edges"] and c["graph"] != "explicit":
        raise ScenarioError("comms.edges", f"only used with graph = \"explicit\" (graph is {c['graph']!r})")
    if c["range_m"] < 0:
        raise ScenarioError("comms.range_m", f"must be >= 0, got {c['range_m']}")

    p = d["planner"]
    if p["kind"] not in PLANNERS and not _plugin_kind(p["kind"]):
        raise ScenarioError("planner.kind", f"must be one of {', '.join(PLANNERS)}, 'module:Class' or a name of the "
                                            f"entry points '{ENTRY_POINT_GROUP}', got {p['kind']!r}")
    if p["criterion"] not in CRITERIA:
        raise ScenarioError("planner.criterion", f"must be one of {', '.join(CRITERIA)}, got {p['criterion']!r}")
    if p["horizon"] < 1:
        raise ScenarioError("planner.horizon", f"must be >= 1, got {p['horizon']}")
    if p["headings"] < 1:
        raise ScenarioError("planner.headings", f"must be >= 1, got {p['headings']}")
    for key in ("alpha", "mu"):
        if p[key] < 0:
            raise ScenarioError(f"planner.{key}", f"must be >= 0, got {p[key]}")

    f = d["faults"]
    if not 0 <= f["drop_probability"] <= 1:
        raise ScenarioError("faults.drop_probability", f"must be in [0, 1], got {f['drop_probability']}")
    if f["delay_steps"] < 0:
        raise ScenarioError("faults.delay_steps", f"must be >= 0, got {f['delay_steps']}")
    for key in ("latency_ms", "jitter_ms"):
        if f[key] < 0:
            raise ScenarioError(f"faults.{key}", f"must be >= 0, got {f[key]}")
    partitions = tuple(_partition(n, p_, u["count"]) for n, p_ in enumerate(f["partitions"]))
    kills = tuple(_uav_event("kills", n, k, u["count"], ("uav", "at_step")) for n, k in enumerate(f["kills"]))
    freezes = tuple(
        _uav_event("freezes", n, k, u["count"], ("uav", "at_step", "steps")) for n, k in enumerate(f["freezes"])
    )

    return Scenario(
        name=d["name"],
        steps=d["steps"],
        period_s=d["period_s"],
        seed=d["seed"],
        bounds=(xmin, ymin, xmax, ymax),
        obstacles=obstacles,
        uavs=Uavs(u["count"], u["altitude_m"], u["speed_mps"], u["max_turn_rad"], tuple(map(tuple, u["start"]))),
        sensor=Sensor(tuple(s["fov_full_angle_rad"]), tuple(s["noise_box_m"]), p_det, q, rate),
        targets=Targets(t["count"], t["max_speed_mps"], t["perturbation"], tuple(map(tuple, t["positions"]))),
        comms=Comms(c["graph"], tuple(map(tuple, c["edges"])), c["range_m"], c["shared_bases"]),
        planner=PlannerSpec(p["kind"], p["horizon"], p["headings"], p["alpha"], p["mu"], p["criterion"]),
        faults=Faults(
            f["drop_probability"], f["delay_steps"], partitions, kills, freezes, f["latency_ms"], f["jitter_ms"]
        ),
        data=d,
    )


def _int_field(key: str, table: dict, name: str) -> int:
    if name not in table:
        raise ScenarioError(f"{key}.{name}", "is missing")
    v = table[name]
    if isinstance(v, bool) or not isinstance(v, int):
        raise ScenarioError(f"{key}.{name}", f"expected an integer, got {v!r}")
    return v


def _partition(n: int, table: dict, count: int) -> Partition:
    key = f"faults.partitions[{n}]"
    for k in table:
        if k not in ("from_step", "to_step", "edges"):
            raise ScenarioError(f"{key}.{k}", "unknown key (known: from_step, to_step, edges)")
    a, b = _int_field(key, table, "from_step"), _int_field(key, table, "to_step")
    if b < a:
        raise ScenarioError(key, f"to_step ({b}) is before from_step ({a})")
    edges = _check_kind(f"{key}.edges", table.get("edges", []), "edges")
    _neighbour_pairs("explicit", count, edges, f"{key}.edges")
    return Partition(a, b, tuple(map(tuple, edges)))


def _uav_event(section: str, n: int, table: dict, count: int, names: tuple[str, ...]):
    key = f"faults.{section}[{n}]"
    for k in table:
        if k not in names:
            raise ScenarioError(f"{key}.{k}", f"unknown key (known: {', '.join(names)})")
    vals = [_int_field(key, table, name) for name in names]
    if not 0 <= vals[0] < count:
        raise ScenarioError(f"{key}.uav", f"names UAV {vals[0]}, but uavs.count = {count}")
    if any(v < 0 for v in vals[1:]):
        raise ScenarioError(key, "steps must be >= 0")
    return Kill(*vals) if section == "kills" else Freeze(*vals)


# Drawn targets keep this far from walls and borders (more than setfleet.world.targets keeps),
# so that rounding to 3 decimals never puts one in a wall and a moving one can move.
DRAW_MARGIN_M = 0.1
_DRAW_TRIES_PER_TARGET = 10_000


def _draw_positions(free, count: int, seed: int) -> list[list[float]]:
    """Target positions drawn uniformly in free space, reproducible from the seed.

    A draw is kept only if, rounded to the millimetre as written in the resolved
    scenario, it still lies in free space at least DRAW_MARGIN_M from any wall.
    """
    if count == 0:
        return []
    inner = free.buffer(-DRAW_MARGIN_M, join_style="mitre")
    if inner.is_empty:
        raise ScenarioError("targets.count", f"no free space at least {DRAW_MARGIN_M} m from the buildings to draw targets in")
    rng = np.random.default_rng([seed, 0x7A6])
    xmin, ymin, xmax, ymax = inner.bounds
    shapely.prepare(inner)
    out: list[list[float]] = []
    for _ in range(_DRAW_TRIES_PER_TARGET * count):
        x, y = rng.uniform(xmin, xmax), rng.uniform(ymin, ymax)
        p = [round(float(x), 3), round(float(y), 3)]
        if inner.contains(Point(p)):
            out.append(p)
            if len(out) == count:
                return out
    raise ScenarioError("targets.count", f"free space too small to draw {count} targets (give targets.positions)")
