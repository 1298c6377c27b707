"""``setfleet bench quality``: the bounds it prints, its figures on real runs, the quick bench."""

from __future__ import annotations

import argparse
import json
import math

import pytest

from setfleet.tools.bench import quality as BQ
from setfleet.tools.bench import quality_bounds as QB
from setfleet.tools.bench import quality_runs as QR
from setfleet.protocol.scenario import PLANNERS, from_dict, load_scenario

SWATH = 2 * 100 * math.tan(math.pi / 8)  # 82.8 m: the paper's camera at 100 m


# --- the bounds -------------------------------------------------------------------------

def test_coverage_bound_is_free_area_over_the_fleet_sweep_rate():
    sc = load_scenario("paper-static")
    assert QB.coverage_bound(sc) == pytest.approx(sc.free_space.area / (3 * 15 * SWATH), rel=1e-6)
    assert QB.coverage_bound(sc) == pytest.approx(59.6, abs=0.05)  # issue 11


@pytest.mark.parametrize("uavs, vt, issue_s", [(3, 5.0, 158), (4, 5.0, 86), (3, 4.0, 122), (4, 4.0, 75)])
def test_rate_bound_reproduces_the_issue_on_the_bare_square(uavs, vt, issue_s):
    S = uavs * 15 * SWATH
    assert QB.rate_bound_s(500 * 500, S, vt, 500.0) == pytest.approx(issue_s, abs=1.0)


def test_rate_bound_of_the_scenarios():
    b = QB.bounds_of(load_scenario("bare-square"))  # 4 UAVs, 4 m/s, no building
    assert b["rate"] == pytest.approx(75, abs=1.0) and b["free_area"] == 250_000 and b["lcut"] == 500
    # more than the coverage bound (targets regrow Zbar), which it equals with static targets
    assert b["rate"] > b["coverage"]
    st = QB.bounds_of(load_scenario("paper-static"))
    assert st["rate"] == pytest.approx(st["coverage"], rel=1e-9)
    # infeasible: the front the fleet would have to hold outgrows what it clears
    assert QB.rate_bound_s(250_000, 3 * 15 * SWATH, 8.0, 500.0) is None
    fast = from_dict({"targets": {"max_speed_mps": 8.0}, "uavs": {"count": 3}})
    assert QB.bounds_of(fast)["rate"] is None
    # the issue's sustainable front for 3 UAVs at 5 m/s: ~373 m, a corner region of ~45,000 m2
    pm = QB.bounds_of(load_scenario("paper-moving"))
    assert pm["sweep_front_m"] == pytest.approx(373, abs=1) and pm["sustain_area"] == pytest.approx(44_000, rel=0.03)


def test_widest_straight_front():
    # No building: every straight front is the side of the square; both axes alike.
    b = QB.bounds_of(load_scenario("bare-square"))
    assert b["straight_front_m"] == pytest.approx(500) and b["straight_front_along"] == "x or y"
    # paper-moving-4: 4 UAVs at 5 m/s hold 497 m, and the bands of 500 m between its rows
    # of buildings (y = 185-190, 250-275, and the bottom 100 m) are longer.
    pm4 = QB.bounds_of(load_scenario("paper-moving-4"))
    assert pm4["straight_front_m"] == pytest.approx(500) and pm4["sweep_front_m"] < pm4["straight_front_m"]
    # A wall from edge to edge shortens every front across it, and only those: sweeping
    # along it (fronts at right angles to the wall) meets the whole 500 m beside it.
    wall = {"targets": {"max_speed_mps": 5.0},
            "obstacles": [{"footprint": [[200.0, 0.0], [250.0, 0.0], [250.0, 500.0], [200.0, 500.0]], "height": 20.0}]}
    sc = from_dict(wall)
    assert QB.widest_front(sc, "y") == pytest.approx(450) and QB.widest_front(sc, "x") == pytest.approx(500)
    assert QB.bounds_of(sc)["straight_front_m"] == pytest.approx(450) and QB.bounds_of(sc)["straight_front_along"] == "y"
    # A gap of 2 m between two buildings is found, not stepped over (a 5 m sampling would).
    gap = {"obstacles": [{"footprint": [[0.0, 0.0], [100.0, 0.0], [100.0, 250.0], [0.0, 250.0]], "height": 20.0},
                         {"footprint": [[0.0, 252.0], [100.0, 252.0], [100.0, 500.0], [0.0, 500.0]], "height": 20.0}]}
    assert QB.widest_front(from_dict(gap), "y") == pytest.approx(500)
    tight = {"obstacles": [{"footprint": [[0.0, 0.0], [100.0, 0.0], [100.0, 250.0], [0.0, 250.0]], "height": 20.0},
                           {"footprint": [[0.0, 250.0], [100.0, 250.0], [100.0, 500.0], [0.0, 500.0]], "height": 20.0}]}
    assert QB.widest_front(from_dict(tight), "y") == pytest.approx(400)
    # Two buildings whose walls cross: the free length is largest where they overlap most,
    # at the height where the walls cross (y = 250), which is no building's vertex.
    cross = {"obstacles": [{"footprint": [[100.0, 0.0], [120.0, 0.0], [400.0, 500.0], [380.0, 500.0]], "height": 20.0},
                           {"footprint": [[380.0, 0.0], [400.0, 0.0], [120.0, 500.0], [100.0, 500.0]], "height": 20.0}]}
    assert QB.widest_front(from_dict(cross), "y") == pytest.approx(480)
    # Static targets: no front to hold.
    assert QB.bounds_of(load_scenario("paper-static"))["straight_front_m"] is None


# --- scenarios, seeds, planners -------------------------------------------------------------

def test_scenarios_steps_seeds_and_variants():
    doc = QR.scenario_doc("paper-moving", "lawnmower", 1)
    assert doc["steps"] == 300 and doc["targets"]["positions"] == load_scenario("paper-moving").data["targets"]["positions"]
    assert "positions" not in QR.scenario_doc("paper-moving", "lawnmower", 2)["targets"]
    assert QR.scenario_doc("paper-moving", "lawnmower", 2, keep_positions=True)["targets"]["positions"]
    assert QR.scenario_doc("paper-static", "lawnmower", 1)["steps"] == 150
    assert QR.scenario_doc("paper-moving-4", "lawnmower", 1)["steps"] == 400
    assert QR.scenario_doc("bare-square", "lawnmower", 3)["steps"] == 400
    ring = QR.scenario_for("paper-moving-ring300", "lawnmower", 1)
    assert (ring.comms.graph, ring.comms.range_m, ring.name, ring.steps) == ("ring", 300.0, "paper-moving-ring300", 300)
    drop = QR.scenario_for("paper-moving-drop40", "lawnmower", 2)
    assert drop.faults.drop_probability == 0.4 and drop.seed == 2
    bdrop, bring = QR.scenario_for("bare-square-drop40", "sweep", 1), QR.scenario_for("bare-square-ring300", "sweep", 1)
    assert (bdrop.faults.drop_probability, bdrop.steps, bdrop.uavs.count) == (0.4, 400, 4)
    assert (bring.comms.graph, bring.comms.range_m, bring.steps, bring.faults.drop_probability) == ("ring", 300.0, 400, 0.0)
    s1, s2 = QR.scenario_for("town-s2", "lawnmower", 1), QR.scenario_for("town-s2", "lawnmower", 2)
    assert s1.obstacles == s2.obstacles and s1.targets.positions != s2.targets.positions and s1.steps == 150
    assert QR.scenario_for("town-m1", "lawnmower", 1).steps == 300
    assert QR.known_scenario("town-m12") and not QR.known_scenario("town-x1")
    # Any built-in under a fault, by its name: the base's steps, the fault in the document.
    d30, r250 = QR.scenario_for("paper-moving-4-drop30", "sweep", 3), QR.scenario_for("bare-square-ring250", "sweep", 1)
    assert (d30.faults.drop_probability, d30.steps, d30.uavs.count, d30.seed, d30.name) == (0.3, 400, 4, 3, "paper-moving-4-drop30")
    assert (r250.comms.graph, r250.comms.range_m, r250.steps) == ("ring", 250.0, 400)
    assert QR.scenario_for("paper-static-drop100", "lawnmower", 1).faults.drop_probability == 1.0
    town, faulty = QR.scenario_for("town-m6", "sweep", 2), QR.scenario_for("town-m6-drop40", "sweep", 2)
    assert faulty.faults.drop_probability == 0.4 and town.faults.drop_probability == 0.0 and faulty.name == "town-m6-drop40"
    assert (faulty.obstacles, faulty.targets, faulty.uavs, faulty.steps) == (town.obstacles, town.targets, town.uavs, town.steps)
    for bad in ("bare-square-drop101", "bare-square-ring0", "town-x1-drop10", "nowhere-drop10", "bare-square-drop", "bare-square-dropx"):
        assert not QR.known_scenario(bad), bad


def test_planners_come_from_the_registry():
    kinds = QR.planner_kinds()
    assert set(PLANNERS) <= set(kinds)
    if "mpc-paper" in PLANNERS:
        assert "mpc-dmax" not in kinds  # the bench's pseudo-planners are gone
    else:
        assert {"mpc-paper", "mpc-dmax"} <= set(kinds)
        sc = QR.scenario_for("paper-static", "mpc-paper", 1)
        assert (sc.planner.kind, sc.planner.criterion) == ("mpc", "paper")
    for k in PLANNERS:
        assert QR.scenario_for("paper-static", k, 1).planner.kind == k


# --- figures of real runs ------------------------------------------------------------------

def _tiny(**targets) -> dict:
    """A 60 m square one UAV's footprint (83 m wide) covers from its first position."""
    return {"name": "tiny", "steps": 4, "area": {"bounds": [0.0, 0.0, 60.0, 60.0]},
            "uavs": {"count": 1, "start": [[30.0, 30.0, math.pi / 2]]},
            "targets": {"count": 2, "positions": [[10.0, 10.0], [50.0, 45.0]], **targets},
            "planner": {"kind": "straight"}}


def test_zbar_empty_is_found_and_stays_empty_with_static_targets():
    sc = from_dict(_tiny())
    r = QR.run_scenario(sc, "tiny", "straight", 1, want_figures=True)
    assert r.violations == 0 and r.checks > 0
    assert r.zbar_empty == 0 and r.zbar_below == 0 and r.zbar_1pct == 0 and r.all_detected == 0
    assert all(a is not None and a <= QR.EMPTY_M2 for a in r.zbar_max)
    assert r.cleared_held == pytest.approx(3600, abs=1)
    assert sorted(r.trajectories["uavs"]) == [0] and len(r.trajectories["uavs"][0]) == 4
    assert r.plan_calls == 4  # one per UAV step, timed though StraightPlanner is not MpcPlanner


def test_empty_steps_count_only_a_zbar_that_stays_empty():
    # a dip below 1 m2 that grows back (a sliver of moving targets) is not "empty"
    assert QR.empty_steps([5000.0, 0.24, 128.0, 308.0], [1, 1, 1, 1]) == (None, 1, None)
    assert QR.empty_steps([5000.0, 0.5, 0.0, 0.0], [2, 1, 0, 0]) == (1, 1, 2)
    assert QR.empty_steps([5000.0, 0.5, 3.0, 0.5], [1, 1, 1, 1]) == (3, 1, None)
    assert QR.empty_steps([None, 0.0], [0, 0]) == (1, 1, 1)  # a step without fused sets is not empty


def test_moving_targets_once_zbar_is_the_empty_set_it_stays_empty():
    # The first footprint covers the whole square (but for what the FoV's erosion may
    # leave along the edges); the UAV then flies off.
    r = QR.run_scenario(from_dict(_tiny(max_speed_mps=2.0)), "tiny", "straight", 1)
    assert r.violations == 0 and r.zbar_below == 0 and r.zbar_max[0] <= QR.EMPTY_M2
    assert (r.zbar_empty, r.zbar_below, r.zbar_zero) == QR.empty_steps(r.zbar_max, [int(a > 0) for a in r.zbar_max])
    if r.zbar_zero is not None:  # the prediction of an empty set is empty
        assert all(a == 0 for a in r.zbar_max[r.zbar_zero:]) and r.zbar_empty <= r.zbar_zero


def test_zbar_not_empty_is_reported_never():
    doc = _tiny()
    doc["area"]["bounds"] = [0.0, 0.0, 300.0, 300.0]
    r = QR.run_scenario(from_dict(doc), "tiny", "straight", 1)
    assert r.zbar_empty is None and r.zbar_below is None and r.zbar_zero is None and min(r.zbar_max) > 1000


def test_timed_plans_counts_each_call_once_and_restores_the_class():
    from setfleet.agents.planners import make_planner

    sc = QR.scenario_for("paper-static", "lawnmower", 1, steps=3)
    cls = type(make_planner(sc, 0))
    before = cls.__dict__.get("plan")
    r = QR.run_scenario(sc, "paper-static", "lawnmower", 1)
    assert r.plan_calls == 3 * 3 and len(r.plan_cpu) == 9
    assert cls.__dict__.get("plan") is before


# --- the quick bench -------------------------------------------------------------------

def test_quick_bench_prints_every_figure_and_writes_bench_json_and_plots(tmp_path, capsys):
    ap = argparse.ArgumentParser()
    BQ.add_arguments(ap)
    args = ap.parse_args(["--quick", "--out", str(tmp_path), "--scenarios", "paper-static,paper-moving,bare-square,town-m1",
                          "--planners", "mpc,lawnmower", "--steps", "8", "--jobs", "1"])
    assert BQ.main(args) == 0
    out = capsys.readouterr().out
    for s in ("Zbar<=1%", "rate bound", "Phi 1/3", "cleared", "planner speed", "against the targets of issue 11",
              "widest straight front m"):
        assert s in out
    fronts = [line.split() for line in out.splitlines() if line.startswith(("paper-moving ", "bare-square ", "town-m1 "))
              and line.split()[-1] in ("yes", "no")]
    assert {f[0]: f[-1] for f in fronts} == {"paper-moving": "no", "bare-square": "yes", "town-m1": "yes"}
    data = json.loads((tmp_path / "bench.json").read_text())
    rows = {(r["scenario"], r["planner"]): r for r in data["rows"]}
    assert set(rows) == {(s, p) for s in ("paper-static", "paper-moving", "bare-square", "town-m1") for p in ("mpc", "lawnmower")}
    for r in rows.values():
        assert r["violations"] == 0 and r["checks"] > 0
        for key in ("all_detected", "zbar_1pct", "zbar_empty", "coverage_bound", "rate_bound", "phi_last_third",
                    "phi_last_third_vs_lawnmower", "phi_last_100", "cleared_held", "sustain_area", "plan_cpu_median_ms"):
            assert key in r
    assert rows[("paper-static", "mpc")]["coverage_bound"] == pytest.approx(59.6, abs=0.05)
    assert rows[("bare-square", "mpc")]["rate_bound"] == pytest.approx(75, abs=1)
    assert rows[("paper-moving", "lawnmower")]["phi_last_third_vs_lawnmower"] == 1.0
    speed = {s["planner"]: s for s in data["speed"]}
    assert speed["mpc"]["calls"] == 8 * 3 * 2 and speed["lawnmower"]["calls"] == 8 * 3 * 2
    assert len(data["runs"]) == 8 and all(len(r["phi"]) == 8 for r in data["runs"])
    assert data["targets"] and all(t["met"] in (True, False, None) for t in data["targets"])
    names = ["snapshots-static.png", "snapshots-moving.png", "snapshots-bare.png", "trajectories-static.png",
             "trajectories-moving.png", "phi.png", "criterion.png"]
    for name in names:
        assert (tmp_path / name).read_bytes()[:8] == b"\x89PNG\r\n\x1a\n", name


def test_approximation_overhead_of_the_disk_polygon():
    from shapely.geometry import box

    sc = load_scenario("bare-square")  # targets at 4 m/s: reach 4 m a step
    z = box(100, 100, 200, 200)
    a = QR.approximation_overhead(sc, [z])
    exact = 4 * 100 * 4 + math.pi * 16
    assert a["sets"] == 1 and a["front_m"] == pytest.approx(exact / 4, rel=1e-3)
    # the circumscribed polygon grows the set a little more than the exact dilation, never less
    assert 1.0 < a["disk_factor"] < 1.05 and a["simplify_factor"] == 0.0
    assert a["effective_speed_mps"] == pytest.approx(4.0 * a["total_factor"])
    assert QR.approximation_overhead(load_scenario("paper-static"), [z]) is None
