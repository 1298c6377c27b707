"""The sweep planner (the default guidance): its geometry, and whole runs it must win.

Real planners on real scenarios, deterministic in-process runs audited from their
logs: no mocks, no wall-clock figures (``setfleet bench quality`` measures those).
"""

from __future__ import annotations

import copy
import dataclasses
import math

import numpy as np
import pytest
from shapely.geometry import MultiPolygon, Point, box
from shapely.ops import unary_union

from setfleet.agents.dynamics import Pose, step
from setfleet.agents.estimator import SetEstimate
from setfleet.agents.planners import make_planner
from setfleet.agents.planners.base import Neighbour, PlanContext
from setfleet.agents.planners.racetrack import PLAN_AHEAD_STEPS
from setfleet.agents.planners.sweep import SweepPlanner
from setfleet.tools.runlog.audit import audit
from setfleet.tools.runlog.mcaplog import iter_messages
from setfleet.tools.runlog.summary import build as build_summary, table as summary_table
from setfleet.tools.runtime.inprocess import run_inprocess
from setfleet.protocol.scenario import from_dict, load_scenario
from setfleet.world.sensor import SensorModel, cleared


def field(n: int, width: float = 500.0, height: float = 500.0, speed: float = 0.0, steps: int = 10, start_y: float = 20.0,
          heading: float = math.pi / 2, **planner) -> "Scenario":  # noqa: F821
    return from_dict({
        "name": "field", "steps": steps, "seed": 1,
        "area": {"bounds": [0.0, 0.0, width, height]},
        "uavs": {"count": n, "start": [[width * (i + 0.5) / n, start_y, heading] for i in range(n)]},
        "targets": {"count": 3, "max_speed_mps": speed},
        "planner": {"kind": "sweep", **planner},
    })


def ctx(sc, uav: int, pose: Pose, zbar, step: int = 0, targets=None) -> PlanContext:
    return PlanContext(uav, step, pose, SetEstimate(targets or {}, zbar), (), sc, SensorModel.from_scenario(sc))


def test_it_is_the_default_and_every_builtin_uses_it():
    assert field(2).planner.kind == "sweep"
    for name in ("paper-static", "paper-moving", "paper-moving-4", "bare-square"):
        assert load_scenario(name).planner.kind == "sweep"
    assert isinstance(make_planner(field(2), 0), SweepPlanner)


def test_lanes_tile_the_area_and_passes_cover_their_lane():
    sc = field(3)
    planners = [SweepPlanner(sc, i) for i in range(3)]
    lanes = sorted(p.lane for p in planners)
    assert lanes[0][0] == 0.0 and lanes[-1][1] == 500.0
    assert all(a[1] == pytest.approx(b[0]) for a, b in zip(lanes, lanes[1:]))
    for p in planners:
        lo, hi = p.lane
        us = sorted(u for u, _ in p.passes)
        # Two passes of a 82.8 m swath in a 166.7 m lane: the gaps between footprints
        # stay within GAP of a swath.
        assert len(us) == 2
        edges = [lo] + [x for u in us for x in (u - p.half_across, u + p.half_across)] + [hi]
        gaps = [edges[i + 1] - edges[i] for i in range(0, len(edges), 2)]
        assert max(gaps) <= 0.02 * p.swath
        assert [d for _, d in p.passes] == [1, -1]  # away from the start side first


def test_the_sweep_starts_from_the_side_the_fleet_starts_on():
    north = field(2, start_y=480.0, heading=-math.pi / 2)
    p = SweepPlanner(north, 0)
    # v grows away from the start side: from the top edge, downwards.
    assert p.to_frame(0.0, 400.0)[1] < p.to_frame(0.0, 100.0)[1]
    assert p.to_world(*p.to_frame(123.0, 45.0)) == pytest.approx((123.0, 45.0))


def test_racetracks_span_their_lane_and_mirror_their_neighbours():
    sc = field(4, speed=4.0)
    ps = [SweepPlanner(sc, i) for i in range(4)]
    for p in ps:
        lo, hi = p.lane
        # The two straights' footprints reach both edges of the lane and meet in between.
        assert min(p.up_u, p.down_u) - p.half_across <= lo and max(p.up_u, p.down_u) + p.half_across >= hi
        assert abs(p.up_u - p.down_u) <= p.swath
    # Neighbours come down (and go up) over their common edge together.
    assert ps[0].down_u > ps[0].up_u and ps[1].down_u < ps[1].up_u
    assert ps[0].sense == -ps[1].sense == ps[2].sense


def test_the_same_inputs_give_the_same_plan():
    sc = field(3, speed=4.0)
    zbar = box(0, 100, 500, 500)
    plans = []
    for _ in range(2):
        p = SweepPlanner(sc, 1)
        plans.append([p.plan(ctx(sc, 1, Pose(250.0, 40.0 + 15 * k, math.pi / 2), zbar, k)).turns for k in range(12)])
    assert plans[0] == plans[1]


def test_the_front_takes_out_what_a_late_neighbour_saw_and_leaves_out_lanes_not_heard():
    """A neighbour whose estimate of this step is missing (a dropped link) has cleared
    ground that this UAV's Zbar still holds: at the front, the bottom of a tongue that
    the down straights clear together. The front is read from Zbar less the view that
    the late neighbour took where its plan said, or flying straight on from the last
    pose it sent; a neighbour on time, and ground beyond that view, count as they are.
    A lane heard of only through others is left out."""
    sc = field(4, speed=4.0)
    band = box(0.0, 160.0, 500.0, 500.0)
    # UAV 3 (lane 375-500 m) flies south at y = 140: straight on, its view of step 10 is
    # centred at y = 125 and sees y 84-166.
    uav3 = Pose(437.5, 140.0, -math.pi / 2)
    on_time = (Neighbour(1, Pose(187.5, 150.0, math.pi / 2), (), 10), Neighbour(2, Pose(312.5, 150.0, math.pi / 2), (), 10))

    def front(step_of_3: int, zbar, plan=()) -> float:
        p = SweepPlanner(sc, 0)
        p.plan(PlanContext(0, 10, Pose(62.5, 150.0, math.pi / 2), SetEstimate({}, zbar), (*on_time, Neighbour(3, uav3, plan, step_of_3)),
                           sc, SensorModel.from_scenario(sc)))
        assert p.mode == "front"
        return p.last["front"]

    tongue = unary_union([band, box(420.0, 100.0, 455.0, 300.0)])
    assert front(10, tongue) == pytest.approx(100.0, abs=4.0)  # on time: its view is in Zbar already
    assert front(9, tongue) == pytest.approx(160.0, abs=4.0)  # late: its view of step 10 took the tongue's bottom
    deep = unary_union([band, box(420.0, 40.0, 455.0, 300.0)])
    assert front(9, deep) == pytest.approx(40.0, abs=4.0)  # below that view: still the front
    assert front(9, unary_union([band, box(20.0, 100.0, 55.0, 300.0)])) == pytest.approx(100.0, abs=4.0)  # elsewhere
    # A lane this UAV hears of only through others (no estimate from UAV 3 at all): its
    # Zbar here is hops old, and left out of the front.
    p = SweepPlanner(sc, 0)
    p.plan(PlanContext(0, 10, Pose(62.5, 150.0, math.pi / 2), SetEstimate({}, deep), on_time[:1], sc, SensorModel.from_scenario(sc)))
    assert p.last["front"] == pytest.approx(160.0, abs=4.0)

    # A neighbour that announced where it will be (its racetrack's next steps) is taken
    # there, not straight on: UAV 3 said it turns east, so the tongue stays.
    assert front(9, tongue, ((437.5, 140.0), (437.5, 125.0))) == pytest.approx(160.0, abs=4.0)
    assert front(9, tongue, ((437.5, 140.0), (490.0, 140.0))) == pytest.approx(100.0, abs=4.0)


def test_on_the_front_a_uav_announces_the_racetrack_it_will_fly():
    """What the neighbours take a late UAV's views from: the next steps of its racetrack,
    which it then flies while the front stands still (here into the top U-turn)."""
    sc = field(4, speed=4.0)
    u = sc.uavs
    zbar = box(0.0, 200.0, 500.0, 500.0)
    p = SweepPlanner(sc, 1)
    pose = Pose(p.up_u, 235.0, math.pi / 2)
    first = p.plan(ctx(sc, 1, pose, zbar, 0))
    assert p.mode == "front" and len(first.positions) == PLAN_AHEAD_STEPS
    assert any(abs(t) > 0.1 for t in first.turns)  # the U-turn starts within them
    flown, plan = [], first
    for k in range(PLAN_AHEAD_STEPS):
        if k:
            plan = p.plan(ctx(sc, 1, pose, zbar, k))
        pose = step(pose, plan.turns[0], u.speed_mps, sc.period_s, u.max_turn_rad)
        flown.append((pose.x, pose.y))
    assert np.allclose(flown, first.positions)


def test_the_tight_loop_where_a_footprint_covers_it_and_the_long_loop_elsewhere():
    """The tight loop (no straight past the first footprint) is flown where a footprint's
    depth covers its climb and what Zbar regrows over its two U-turns, and while the
    front moves on; else the long loop."""
    p = SweepPlanner(field(4, speed=4.0), 0)  # bare-square: 4 m/s x 12 s = 48 m of 52.8
    assert p.turns == 5 and p.tight and p._tight_now()
    assert not SweepPlanner(field(4, speed=5.0), 0).tight  # paper-moving-4: 60 m
    assert SweepPlanner(field(6, speed=5.0), 0).tight  # narrower lanes: U-turns of 4 steps, 50 m
    sc = field(4, speed=4.0)
    for rate, tight_after in ((0.0, False), (2.0, True)):  # a front that stands still, one that climbs 2 m a step
        p = SweepPlanner(sc, 0)
        for k in range(90):
            p.plan(ctx(sc, 0, Pose(p.up_u, 150.0, math.pi / 2), box(0.0, 200.0 + rate * k, 500.0, 500.0), k))
            assert p.mode == "front"
            assert p._tight_now() == (k < 40 or tight_after), k


def test_a_uav_that_found_many_estimates_late_raises_the_flag_and_the_fleet_changes_loops_at_one_step():
    """A UAV raises ``LOSSY_FLAG`` at step ``LOSSY_STEPS`` if at least ``LOSSY_SHARE``
    of the estimates it expected came late, and only then; every UAV that knows of the
    flag (its own or heard: ``ctx.flags``) flies the long loop from ``AGREE_STEP`` on."""
    from setfleet.agents.planners.racetrack import AGREE_STEP, LOSSY_FLAG, LOSSY_SHARE, LOSSY_STEPS
    sc = field(4, speed=4.0)
    expected = 3 * LOSSY_STEPS  # three neighbours heard at steps 1..LOSSY_STEPS
    enough = math.ceil(LOSSY_SHARE * expected)
    for late_total in (0, enough - 1, enough):
        p, raised = SweepPlanner(sc, 0), {}
        late = sorted(range(expected), key=lambda i: (i * 7) % expected)[:late_total]  # spread over the steps
        for k in range(1, LOSSY_STEPS + 4):
            others = tuple(Neighbour(j, Pose(p.up_u + 125.0 * j, 150.0, math.pi / 2), (),
                                     k - 1 if 3 * (k - 1) + j - 1 in late else k) for j in (1, 2, 3))
            c = ctx(sc, 0, Pose(p.up_u, 150.0, math.pi / 2), box(0.0, 200.0, 500.0, 500.0), k)
            raised[k] = p.plan(dataclasses.replace(c, neighbours=others)).flags
        assert raised == {k: LOSSY_FLAG if (k == LOSSY_STEPS and late_total >= enough) else 0 for k in raised}, late_total
    for flags, long_from in ((0, None), (LOSSY_FLAG, AGREE_STEP), (2, None)):  # bit 2: another planner's, not this one
        p = SweepPlanner(sc, 0)
        for k in range(AGREE_STEP + 20):
            c = ctx(sc, 0, Pose(p.up_u, 150.0, math.pi / 2), box(0.0, 200.0 + 2.0 * k, 500.0, 500.0), k)
            p.plan(dataclasses.replace(c, flags=flags if k >= 3 else 0))
            assert p._tight_now() == (long_from is None or k < long_from), (flags, k)
    assert SweepPlanner(field(4, speed=5.0), 0).plan(ctx(field(4, speed=5.0), 0, Pose(62.5, 150.0, 1.5), box(0, 200, 500, 500),
                                                         LOSSY_STEPS)).flags == 0  # no tight loop: nothing to raise


def test_the_flag_reaches_every_uav_and_is_never_lowered(tmp_path):
    """With 40 % of the links dropped the flag, raised at ``LOSSY_STEPS`` by the UAVs that
    found many estimates late, is on every UAV's estimates by ``AGREE_STEP`` and stays
    there; without drops no UAV raises it (the log is what it was before the field)."""
    from setfleet.agents.planners.racetrack import AGREE_STEP, LOSSY_FLAG, LOSSY_STEPS
    for drop in (0.0, 0.4):
        doc = copy.deepcopy(field(4, speed=4.0, steps=AGREE_STEP + 3).data)
        doc["faults"] = {"drop_probability": drop}
        res = run_inprocess(from_dict(doc), tmp_path / str(drop))
        flags = {}
        for m in iter_messages(res.log_path):
            if m.kind == "estimate":
                e = m.decode()
                flags[(e.uav, e.step)] = e.flags
        assert len(flags) == 4 * (AGREE_STEP + 3)
        summary = build_summary(audit(res.log_path), "run", res.wall_s, 1.0)
        fleet_flags = summary.get("fleet_flags")
        if drop == 0.0:
            assert set(flags.values()) == {0} and fleet_flags is None
            continue
        # The run's summary says when: the estimate of step k carries the flags of k - 1.
        first = min(k for (u, k), f in flags.items() if f & LOSSY_FLAG) - 1
        last = max(min(k for (v, k), f in flags.items() if v == u and f & LOSSY_FLAG) for u in range(4)) - 1
        assert fleet_flags == {str(LOSSY_FLAG): {"first_step": first, "uavs": 4, "last_uav_step": last}}
        assert f"held from step {first}, by 4 of 4 UAVs from step {last}" in summary_table(summary)
        for u in range(4):
            seen = [flags[(u, k)] for k in range(AGREE_STEP + 3)]
            assert all(f == 0 for f in seen[:LOSSY_STEPS + 1])  # an estimate of step k carries the flags of k - 1
            assert all(a & ~b == 0 for a, b in zip(seen, seen[1:]))  # never lowered
            assert all(f & LOSSY_FLAG for f in seen[AGREE_STEP:]), (u, seen)


def test_the_tight_loop_empties_the_bare_square_by_step_200(tmp_path):
    """Issue 11's bare square (500 m, 4 UAVs from the bottom edge, 4 m/s targets, complete
    graph): the tight loop empties Zbar on every UAV at step 192 (the long loop: 227),
    and the guarantee holds."""
    res = run_inprocess(field(4, speed=4.0, steps=205), tmp_path / "run")
    rep = audit(res.log_path)
    assert rep.ok and not rep.violations
    empty = next((k for k, a in enumerate(rep.undetected_area) if a == 0.0), None)
    assert empty is not None and empty <= 200, empty


def test_at_the_far_edge_the_tight_loop_sees_past_it():
    """At the far edge the tight loop's up straight climbs until the down straight's first
    footprint, a step below where the top U-turn starts, reaches past the edge. Else the
    top of the column that only the down straights see is never seen, and the loops
    circle below it for good (bare-square at 4.2 m/s: the front stuck 34 m from the edge
    from step 212 on). Two neighbouring lanes, a band of Zbar along the far edge that
    regrows by 4 m a step, and what the two cameras clear taken out each step."""
    sc = field(4, speed=4.0)
    sensor = SensorModel.from_scenario(sc)
    u = sc.uavs
    ps = [SweepPlanner(sc, i) for i in (0, 1)]
    assert all(p.tight for p in ps)
    pair = box(0.0, 0.0, 250.0, 500.0)  # the two lanes
    zbar = box(0.0, 470.0, 250.0, 500.0)
    poses = [Pose(p.up_u, 403.6, math.pi / 2) for p in ps]
    for k in range(30):
        plans = [p.plan(PlanContext(i, k, poses[i], SetEstimate({}, zbar), (Neighbour(1 - i, poses[1 - i], (), k),), sc, sensor))
                 for i, p in enumerate(ps)]
        poses = [step(q, plan.turns[0], u.speed_mps, sc.period_s, u.max_turn_rad) for q, plan in zip(poses, plans)]
        zbar = zbar.buffer(4.0).intersection(pair)
        for q in poses:
            zbar = zbar.difference(cleared(sensor.visible(q.x, q.y, u.altitude_m, q.heading), sc.free_space))
        if zbar.area < 1.0:
            break
    assert zbar.area < 1.0, zbar.area


def test_a_fleet_holds_its_front_through_dropped_links_and_on_a_limited_ring(tmp_path):
    """With 20 % of the links dropped, or on a ring limited to 250 m (each UAV hears the
    next lane's only), the fleet empties Zbar within a few steps of when it does on the
    complete graph: the loops stay in step (a late neighbour's views are guessed, and
    lanes heard of only through others are left out of the front), and the guarantee
    holds. Before, 119 and 157 steps against 101."""
    runs = {}
    for name, change in (("complete", {}), ("drop", {"faults": {"drop_probability": 0.2}}),
                         ("ring", {"comms": {"graph": "ring", "range_m": 250.0}})):
        doc = copy.deepcopy(field(4, width=400.0, height=400.0, speed=3.0, steps=200).data)
        doc.update(change)
        res = run_inprocess(from_dict(doc), tmp_path / name)
        rep = audit(res.log_path)
        assert rep.ok and not rep.violations
        runs[name] = next((k for k, a in enumerate(rep.undetected_area) if a == 0.0), None)
    assert None not in runs.values()
    assert runs["drop"] <= runs["complete"] + 5 and runs["ring"] <= runs["complete"] + 5


def test_view_candidates_and_detour_lattice_are_the_brute_force_ones():
    """The fast paths (a disk of offsets as one run per row, the detour's lattice around
    the UAV, the windows of many squares at once) choose exactly what the plain loops did."""
    from setfleet.agents.planners.views import VIEW_SPACING_M
    from setfleet.agents.planners.sweep import DETOUR_REACH_M
    sc = load_scenario("paper-static")
    p = SweepPlanner(sc, 0)
    views, g = p.views, p.grid
    xmin, ymin, xmax, ymax = sc.bounds
    rng = np.random.default_rng(3)
    span = math.ceil(views.reach / VIEW_SPACING_M) + 1
    offsets = [(dx, dy) for dx in range(-span, span + 1) for dy in range(-span, span + 1)
               if math.hypot(dx, dy) * VIEW_SPACING_M <= views.reach + 1.5 * VIEW_SPACING_M]
    for density in (0.0005, 0.003, 0.05):
        mask = rng.random((g.rows, g.cols)) < density
        rr, cc = np.nonzero(mask)
        blocks = {(math.floor(g.xs[c] / VIEW_SPACING_M), math.floor(g.ys[r] / VIEW_SPACING_M)) for r, c in zip(rr, cc)}
        kx = range(math.ceil(xmin / VIEW_SPACING_M), math.floor(xmax / VIEW_SPACING_M) + 1)
        ky = range(math.ceil(ymin / VIEW_SPACING_M), math.floor(ymax / VIEW_SPACING_M) + 1)
        naive = sorted((i, j) for i in kx for j in ky if any((i - dx, j - dy) in blocks for dx, dy in offsets))
        assert views.candidates(mask) == naive and (density == 0.0005 or naive)
    for x, y in rng.uniform([-30, -30], [530, 530], size=(20, 2)):
        pose = Pose(float(x), float(y), 0.0)
        every = [(i, j) for i in kx for j in ky
                 if math.hypot(i * VIEW_SPACING_M - x, j * VIEW_SPACING_M - y) <= DETOUR_REACH_M]
        assert [tuple(k) for k in p._detour_keys(pose).tolist()] == sorted(every)
    pts = rng.uniform(0, 500, size=(200, 2))  # view positions: inside the area
    r0, r1, c0, c1 = g.windows_of(pts, views.reach)
    for k, (x, y) in enumerate(pts):
        assert (r0[k], r1[k], c0[k], c1[k]) == g.window_of((x - views.reach, y - views.reach, x + views.reach, y + views.reach))


def test_the_view_lattice_is_made_before_the_first_step_and_shared_by_one_map(monkeypatch):
    """Every view of a 500 m town is computed when the planner is made; a second planner
    of the same map takes the same lattice, one of another map (or of the same map with
    another camera) its own; and a lattice computed lazily, view by view, holds the
    same cells."""
    from setfleet.agents.planners import views as V
    sc = load_scenario("paper-static")
    V._LATTICES.clear()
    a, b = SweepPlanner(sc, 0), SweepPlanner(sc, 2)
    assert a.views.seen is b.views.seen and len(a.views.seen) == 63 * 63
    other = copy.deepcopy(sc.data)
    other["sensor"]["fov_full_angle_rad"] = [0.6, 0.6]
    c = SweepPlanner(from_dict(other), 0)
    assert c.views.seen is not a.views.seen
    monkeypatch.setattr(V, "WARM_MAX_VIEWS", 0)
    V._LATTICES.clear()
    lazy = SweepPlanner(sc, 1)
    assert len(lazy.views.seen) == 0
    for key in [(0, 0), (31, 31), (12, 40), (62, 5), (25, 17)]:
        assert np.array_equal(lazy.views.view(key), a.views.seen[key]), key
    moving = SweepPlanner(load_scenario("bare-square"), 0)
    assert moving.pass_sight is None  # passes only with static targets


def test_pursuit_goes_for_what_is_left():
    """Nothing left in the lane but a pocket far away: the UAV heads for it."""
    sc = field(2)
    p = SweepPlanner(sc, 0)
    p.pass_index = len(p.passes)  # its passes are done
    pocket = box(430, 430, 460, 460)
    plan = p.plan(ctx(sc, 0, Pose(100.0, 100.0, 0.0), pocket))
    assert p.mode == "pursue"
    assert plan.turns[0] > 0  # a left turn, towards the north-east
    # Once Zbar is empty a large detected set is worth a visit too.
    plan = p.plan(ctx(sc, 0, Pose(100.0, 100.0, 0.0), MultiPolygon(), targets={0: box(300, 0, 500, 200)}))
    assert plan.turns[0] < 0  # towards the south-east


def test_a_tentative_target_left_as_a_sliver_comes_first_once_zbar_is_small():
    """An imperfect detector: what is left of a tentative target after q views is a sliver
    smaller than a raster cell. Once Zbar is down to 1 % the UAV heads for it rather than
    for a confirmed target's larger set; before that, Zbar comes first."""
    doc = copy.deepcopy(field(2).data)
    doc["sensor"] = {"detection_probability": 0.8, "max_misses": 2, "false_alarm_rate": 0.05}
    sc = from_dict(doc)
    p = SweepPlanner(sc, 0)
    p.pass_index = len(p.passes)
    sliver = box(440.0, 100.0, 440.5, 101.0)  # 0.5 m2, south-east of the UAV
    confirmed = box(300.0, 300.0, 320.0, 320.0)  # a static target's box: nothing to gain there
    pose = Pose(250.0, 200.0, 0.0)  # heading east

    def plan(zbar, tentative):
        est = SetEstimate({0: confirmed, 1: sliver}, zbar, None, tentative, frozenset())
        p.goal = None
        out = p.plan(PlanContext(0, 50, pose, est, (), sc, SensorModel.from_scenario(sc)))
        return p.mode, out.turns[0]

    mode, turn = plan(MultiPolygon(), {1: (0, 10)})
    assert mode == "pursue" and turn < 0 and p.goal is not None  # towards the sliver, to the south-east
    assert math.dist((p.goal[0] * 8.0, p.goal[1] * 8.0), (440.0, 100.0)) < 41.4
    plan(MultiPolygon(), {})  # confirmed, both: their sets are their boxes, nothing to pursue
    assert p.goal is None
    pocket = box(0.0, 430.0, 70.0, 500.0)  # 4,900 m2 of Zbar, 2 % of the town, to the north-west
    mode, turn = plan(pocket, {1: (0, 10)})
    assert turn > 0 and p.goal[1] * 8.0 > 400  # Zbar first


def test_a_speck_left_at_a_building_corner_is_sought_from_where_a_view_clears_it():
    """What is left of a tentative target can be a millimetre at a building's corner: the
    margin by which cleared ground stops short of a shadow's edge, left by every view from
    which that corner casts the shadow. A raster cell hides that; the UAV must go where a
    view, computed exactly, clears it (here south-west of the corner, seeing both walls)
    and keeps clearing it as the UAV circles there (q + 1 views are needed), not to the
    nearest view of its cell."""
    doc = copy.deepcopy(field(2).data)
    doc["sensor"] = {"detection_probability": 0.8, "max_misses": 2, "false_alarm_rate": 0.05}
    doc["obstacles"] = [{"footprint": [[200.0, 200.0], [260.0, 200.0], [260.0, 260.0], [200.0, 260.0]], "height": 30.0}]
    sc = from_dict(doc)
    sensor = SensorModel.from_scenario(sc)
    speck = Point(200.0, 200.0).buffer(0.0015).difference(box(200.0, 200.0, 260.0, 260.0))  # 5e-6 m2
    p = SweepPlanner(sc, 0)
    p.pass_index = len(p.passes)

    def clears(x, y):  # the disk inscribed in the footprint, from (x, y), as the estimator clears it
        fov = Point(x, y).buffer(p.views.reach - 1.0).intersection(sensor.area)
        fov = fov.difference(unary_union(sensor.shadows(x, y, sc.uavs.altitude_m, 0.0)))
        return cleared(fov, sc.free_space).covers(speck)

    def around(x, y):  # of 8 points at the turning radius round (x, y), those that clear it
        return sum(clears(x + p.radius * math.cos(a), y + p.radius * math.sin(a)) for a in np.arange(8) * math.pi / 4)

    assert clears(180.0, 180.0) and not clears(230.0, 170.0)  # the corner casts a shadow seen from the east
    est = SetEstimate({1: speck}, MultiPolygon(), None, {1: (0, 10)}, frozenset())
    for pose in (Pose(300.0, 150.0, math.pi), Pose(230.0, 150.0, math.pi)):  # east of the corner
        p.goal = None
        p.plan(PlanContext(0, 50, pose, est, (), sc, sensor))
        assert p.mode == "pursue" and p.goal is not None
        gx, gy = p.goal[0] * 8.0, p.goal[1] * 8.0
        assert gx <= 200.0 and gy < 200.0 and clears(gx, gy)
        assert around(gx, gy) >= 4  # the circle the UAV flies round its goal: mostly where it clears
    assert around(216.0, 168.0) <= 1  # the nearest view east of the corner, which the raster would take


def test_where_lanes_cannot_be_held_the_nearest_uav_tracks_the_largest_detected_set():
    """3 UAVs on 500 m: the racetracks cannot span their lanes, so the confirmed targets
    of largest set, 2 at most, each take the nearest UAV still free; the others, and
    every UAV where the lanes can be held (4 UAVs), ride the front. A tentative target
    comes first while its set is small."""
    sc = field(3, speed=5.0)
    poses = {0: Pose(80.0, 60.0, math.pi / 2), 1: Pose(250.0, 60.0, math.pi / 2), 2: Pose(420.0, 60.0, math.pi / 2)}
    near_2 = box(440.0, 300.0, 480.0, 340.0)  # the larger set, nearest UAV 2
    near_0 = box(60.0, 200.0, 70.0, 210.0)
    zbar = box(0.0, 100.0, 500.0, 500.0)

    def modes(sc, targets, tentative=None):
        out = {}
        for uav, pose in poses.items():
            p = SweepPlanner(sc, uav)
            others = tuple(Neighbour(u, q, (), 10) for u, q in poses.items() if u != uav)
            plan = p.plan(PlanContext(uav, 10, pose, SetEstimate(targets, zbar, None, tentative), others, sc,
                                      SensorModel.from_scenario(sc)))
            out[uav] = (p.mode, p.tracking, plan.turns[0])
        return out

    assert not SweepPlanner(sc, 0).holds
    m = modes(sc, {0: near_0, 1: near_2})
    assert m[2][:2] == ("track", 1) and m[2][2] < 0  # to the north-east of a UAV heading north: a right turn
    assert m[0][:2] == ("track", 0) and m[1][0] == "front"
    # A tentative target (maybe a false alarm) comes first while a view can cover its set,
    # smallest first; not once its set has grown past that.
    wide = box(380.0, 300.0, 480.0, 400.0)  # 10,000 m2
    m = modes(sc, {0: box(40.0, 300.0, 120.0, 380.0), 1: near_2, 3: wide}, {1: (2, 9), 3: (1, 4)})
    assert m[2][:2] == ("track", 1) and m[0][:2] == ("track", 0) and m[1][0] == "front"
    m = modes(sc, {1: near_2, 3: wide}, {1: (2, 9), 3: (1, 4)})
    assert m[2][:2] == ("track", 1) and m[0][0] == m[1][0] == "front"
    m = modes(sc, {0: near_0, 1: near_2, 2: box(240.0, 400.0, 290.0, 450.0)})  # the largest set, nearest UAV 1
    assert m[1][:2] == ("track", 2) and m[2][:2] == ("track", 1) and m[0][0] == "front"  # TRACKERS, one left
    held = field(4, speed=4.0)
    assert SweepPlanner(held, 0).holds
    poses = {i: Pose(62.5 + 125.0 * i, 60.0, math.pi / 2) for i in range(4)}
    assert all(mode == "front" for mode, _, _ in modes(held, {0: near_0, 1: near_2}).values())


def audited(sc, tmp_path):
    res = run_inprocess(sc, tmp_path)
    rep = audit(res.log_path)
    assert rep.ok and not rep.violations and not rep.breaches
    return rep


def test_paper_static_finds_every_target_by_step_100_and_beats_the_lawnmower(tmp_path):
    """What ``make run`` runs: the paper reports all 6 found by k = 100."""
    base = load_scenario("paper-static")
    rep = audited(base, tmp_path / "sweep")
    assert rep.all_detected_step is not None and rep.all_detected_step <= 100
    doc = copy.deepcopy(base.data)
    doc["planner"]["kind"] = "lawnmower"
    lawn = audited(from_dict(doc), tmp_path / "lawn")
    free = base.free_space.area
    first = lambda r: next((k for k, a in enumerate(r.undetected_area) if a is not None and a <= 0.01 * free), None)  # noqa: E731
    assert first(rep) is not None and (first(lawn) is None or first(rep) < first(lawn))


def test_a_small_fleet_empties_zbar_of_moving_targets_and_it_stays_empty(tmp_path):
    """3 UAVs, targets at 2 m/s on a bare 300 m square: Zbar is emptied on every UAV,
    which proves every target found, and the prediction of the empty set keeps it so."""
    sc = field(3, width=300.0, height=300.0, speed=2.0, steps=160)
    res = run_inprocess(sc, tmp_path)
    rep = audit(res.log_path)
    assert rep.ok and not rep.violations
    zbar = [u.sets.undetected for u in res.uavs]
    assert all(z.is_empty for z in zbar)
    assert rep.all_detected_step is not None
    empty_at = next(k for k, a in enumerate(rep.undetected_area) if a == 0.0)
    assert all(a == 0.0 for a in rep.undetected_area[empty_at:])
    assert np.isfinite(rep.phi[-1])
