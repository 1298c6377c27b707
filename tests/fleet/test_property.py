"""The guarantee over random scenarios (docs/architecture.md section 6).

Hypothesis draws small worlds: an area of random size and place, 1-3 convex buildings
(prisms or tapered polytopes, some taller than the UAVs), 1-3 UAVs, 1-4 targets static
or moving, a disk or box perturbation, a noise box whose draws land on its corners a
third of the time, a random graph and range, drops, delays, partitions and kills. Each one runs in the in-process
executor and its log must audit clean: every true target in every set of every UAV at
every step, Phi as published, and no message refused by the recorder (a UAV's own set
refused would go unchecked).

The examples are drawn from a fixed seed (``derandomize``), so a run of the suite is the
same on every machine. To search further, draw that many new ones at random:
``SETFLEET_EXPLORE=2000 .venv/bin/python -m pytest tests/fleet/test_property.py``.
"""

from __future__ import annotations

import math
import os
import tempfile
from pathlib import Path

import numpy as np
import pytest
from hypothesis import HealthCheck, assume, example, given, note, settings
from hypothesis import strategies as st
from shapely.geometry import MultiPoint, Point

from setfleet.tools.runlog.audit import audit
from setfleet.tools.runtime.inprocess import run_inprocess
from setfleet.protocol.scenario import ScenarioError, from_dict, load_scenario, with_overrides

pytestmark = pytest.mark.slow  # 100 random towns through the executor

DATA = Path(__file__).parents[1] / "data"
EXPLORE = int(os.environ.get("SETFLEET_EXPLORE", "0"))


def _building(rng: np.random.Generator, bounds, altitude: float) -> dict:
    xmin, ymin, xmax, ymax = bounds
    r = rng.uniform(6.0, min(40.0, (xmax - xmin) / 5, (ymax - ymin) / 5))
    cx, cy = rng.uniform(xmin + r + 1, xmax - r - 1), rng.uniform(ymin + r + 1, ymax - r - 1)
    ang = np.sort(rng.uniform(0, 2 * math.pi, int(rng.integers(3, 8))))
    base = np.column_stack([cx + r * np.cos(ang), cy + r * np.sin(ang)])
    hull = MultiPoint(base).convex_hull
    if hull.geom_type != "Polygon" or hull.area < 20:
        base = np.array([[cx - r, cy - r], [cx + r, cy - r], [cx + r, cy + r], [cx - r, cy + r]])
        hull = MultiPoint(base).convex_hull
    fp = [[round(x, 3), round(y, 3)] for x, y in np.asarray(hull.exterior.coords)[:-1]]
    height = round(float(rng.uniform(5.0, 1.3 * altitude)), 2)  # some taller than the UAVs
    if rng.uniform() < 0.35:  # a tapered tower: the roof is the base shrunk to its middle
        k = rng.uniform(0.2, 0.8)
        top = [[cx + k * (x - cx), cy + k * (y - cy), height] for x, y in fp]
        return {"vertices": [[x, y, 0.0] for x, y in fp] + top}
    return {"footprint": fp, "height": height}


@st.composite
def scenarios(draw):
    seed = draw(st.integers(0, 2**31 - 1))
    rng = np.random.default_rng(seed)
    w = draw(st.floats(120.0, 400.0))
    h = draw(st.floats(120.0, 400.0))
    x0 = draw(st.floats(-200.0, 200.0))
    y0 = draw(st.floats(-200.0, 200.0))
    bounds = [round(x0, 2), round(y0, 2), round(x0 + w, 2), round(y0 + h, 2)]
    altitude = draw(st.floats(30.0, 120.0))
    n_obs = draw(st.integers(1, 3))
    obstacles = [_building(rng, bounds, altitude) for _ in range(n_obs)]
    n_uavs = draw(st.integers(1, 3))
    starts = []
    for _ in range(n_uavs):
        x = rng.uniform(bounds[0], bounds[2])
        y = rng.uniform(bounds[1], bounds[3])
        starts.append([round(x, 2), round(y, 2), round(float(rng.uniform(-math.pi, math.pi)), 3)])
    speed = draw(st.sampled_from([0.0, 0.0, 1.0, 3.0, 6.0]))
    n_targets = draw(st.integers(1, 4))
    targets = {"count": n_targets, "max_speed_mps": speed, "perturbation": draw(st.sampled_from(["disk", "box"]))}
    doc = {
        "name": "property",
        "steps": draw(st.integers(10, 16)),
        "period_s": draw(st.sampled_from([0.5, 1.0, 2.0])),
        "seed": seed,
        "area": {"bounds": bounds},
        "obstacles": obstacles,
        "uavs": {
            "count": n_uavs,
            "altitude_m": round(altitude, 2),
            "speed_mps": draw(st.floats(5.0, 20.0)),
            "max_turn_rad": draw(st.floats(0.3, math.pi)),
            "start": starts,
        },
        "sensor": {
            "fov_full_angle_rad": [draw(st.floats(0.4, 2.0)), draw(st.floats(0.4, 2.0))],
            "noise_box_m": [draw(st.floats(0.0, 15.0)), draw(st.floats(0.0, 15.0))],
        },
        "targets": targets,
        "comms": {
            "graph": draw(st.sampled_from(["complete", "ring", "line", "star", "none"])),
            "range_m": draw(st.sampled_from([0.0, 0.0, 150.0])),
        },
        "planner": {"kind": draw(st.sampled_from(["straight", "lawnmower"]))},
        "faults": {
            "drop_probability": draw(st.sampled_from([0.0, 0.0, 0.3])),
            "delay_steps": draw(st.sampled_from([0, 0, 1, 2])),
        },
    }
    if n_uavs > 1 and draw(st.booleans()):
        steps = doc["steps"]
        a = draw(st.integers(0, steps - 1))
        doc["faults"]["partitions"] = [{"from_step": a, "to_step": draw(st.integers(a, steps)), "edges": [[0, 1]]}]
        if draw(st.booleans()):
            doc["faults"]["kills"] = [{"uav": draw(st.integers(0, n_uavs - 1)), "at_step": draw(st.integers(1, steps - 1))}]
    try:
        sc = from_dict(doc)
    except ScenarioError as exc:  # a UAV started inside a tall building, say
        note(f"refused: {exc}")
        assume(False)
    if draw(st.booleans()):
        # Put a target on the border of the area or right against a building: where
        # the sets' edges are, and rounding bites.
        free = sc.free_space
        pos = [list(p) for p in sc.targets.positions]
        blocked = [o.footprint for o in sc.obstacles]
        edge = draw(st.sampled_from(["area", "wall"]))
        if edge == "area":
            t = draw(st.floats(0.0, 1.0))
            pos[0] = [round(bounds[0] + t * (bounds[2] - bounds[0]), 3), bounds[1]]
        else:
            ring = blocked[0].exterior
            p = ring.interpolate(draw(st.floats(0.0, 1.0)), normalized=True)
            c = blocked[0].centroid
            d = math.hypot(p.x - c.x, p.y - c.y) or 1.0
            pos[0] = [p.x + 0.02 * (p.x - c.x) / d, p.y + 0.02 * (p.y - c.y) / d]
        if free.covers(Point(pos[0])) and not any(b.intersects(Point(pos[0])) for b in blocked):
            doc["targets"]["positions"] = pos
            try:
                sc = from_dict(doc)
            except ScenarioError:
                del doc["targets"]["positions"]
    return sc


@settings(max_examples=EXPLORE or 100, derandomize=not EXPLORE, deadline=None,
          suppress_health_check=[HealthCheck.too_slow, HealthCheck.filter_too_much])
@given(scenarios())
# Found by a random search: GEOS made a Zbar minus a camera's footprint with nested holes.
@example(load_scenario(DATA / "nested_holes.toml"))
def test_truth_stays_in_every_set(sc):
    note(sc.to_toml())
    with tempfile.TemporaryDirectory() as d:
        res = run_inprocess(sc, Path(d))
        rep = audit(res.log_path)
    assert rep.checks > 0
    assert rep.complete, rep.text()  # a set refused can stall the fleet: every step must be there
    assert not rep.breaches, rep.breaches[:5]
    assert not rep.violations, rep.text()
    assert not rep.rejected, rep.text()
    assert not rep.in_buildings_count, rep.text()  # published sets lie in the free space


@settings(max_examples=EXPLORE or 25, derandomize=not EXPLORE, deadline=None,
          suppress_health_check=[HealthCheck.too_slow, HealthCheck.filter_too_much])
@given(scenarios(), st.sampled_from([0.5, 0.7, 0.8, 0.9, 1.0]), st.integers(0, 3), st.sampled_from([0.0, 0.1, 0.5]))
def test_truth_within_q_misses_stays_in_every_set(sc, p, q, rate):
    """The same towns, fleets and faults with an imperfect detector (issue 12): the world
    misses targets (at most q times each) and makes false alarms, and the log must still
    audit clean, no target ever beyond q, no false alarm confirmed."""
    sc = with_overrides(sc, **{"sensor.detection_probability": p, "sensor.max_misses": q, "sensor.false_alarm_rate": rate})
    note(sc.to_toml())
    with tempfile.TemporaryDirectory() as d:
        res = run_inprocess(sc, Path(d))
        rep = audit(res.log_path)
    assert rep.complete, rep.text()
    assert not rep.breaches, rep.breaches[:5]
    assert not rep.violations, rep.text()
    assert not rep.rejected, rep.text()
    assert not rep.in_buildings_count, rep.text()
    det = rep.detector_summary()
    assert det["checks_beyond_max_misses"] == 0 and det["phantoms_confirmed"] == 0, det
