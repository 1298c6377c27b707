"""The estimator under an imperfect detector (issue 12): misses within q and false alarms.

The property test drives the estimator itself (correct, fuse, fold, predict) with a
camera flown by Hypothesis over a small town, and lets Hypothesis choose every miss (any
view of a target in the FoV, as long as that target's misses stay within q) and every
false alarm (where, how many, with which box). Two or three UAVs fuse each other's sets,
sometimes one step late, may fold tentative targets back into Zbar (real targets
detected once among them), and simplify the layers below the published set past a lower
vertex cap than that set's. Every target must stay in every set that claims it, every
C_m of the layers included from its count of misses up, and no target may ever be
proven a false alarm.
"""

from __future__ import annotations

import math

import numpy as np
import shapely
from hypothesis import given, settings
from hypothesis import strategies as st
from shapely.geometry import Point, Polygon, box

import setfleet.agents.estimator as E
from setfleet.agents import geometry as G
from setfleet.protocol.scenario import Obstacle
from setfleet.world.sensor import Camera, SensorModel
from setfleet.world.targets import detect

W = 10.0  # noise box half-width


def prism(x0, y0, x1, y1, h) -> Obstacle:
    fp = [(x0, y0), (x1, y0), (x1, y1), (x0, y1)]
    return Obstacle(tuple((x, y, z) for z in (0.0, h) for x, y in fp), shapely.normalize(Polygon(fp)), h)


AREA = box(0, 0, 200, 200)
OBST = (prism(80, 80, 120, 130, 40.0),)
FREE = AREA.difference(OBST[0].footprint)
SENSOR = SensorModel(Camera(math.pi / 4, math.pi / 4), AREA, OBST, 2 * math.hypot(200, 200))


def _box(y) -> Polygon:
    return G.grown_box((float(y[0]) - W, float(y[1]) - W, float(y[0]) + W, float(y[1]) + W))


@st.composite
def runs(draw):
    q = draw(st.integers(0, 3))
    fa = draw(st.booleans())
    n_uav = draw(st.integers(1, 3))
    steps = draw(st.integers(4, 12))
    speed = draw(st.sampled_from([0.0, 0.0, 2.0]))
    n_t = draw(st.integers(1, 3))
    xs = st.floats(1.0, 199.0)
    targets = []
    while len(targets) < n_t:
        p = (draw(xs), draw(xs))
        if FREE.buffer(-0.05).contains(Point(p)):
            targets.append(p)
    # A camera pose per UAV and step, often over the same ground again.
    poses = [[(draw(st.floats(20, 180)), draw(st.floats(20, 180)), draw(st.floats(-3.1, 3.1))) for _ in range(n_uav)]
             for _ in range(steps)]
    seed = draw(st.integers(0, 2**31 - 1))
    # Folding tentative targets back into Zbar: never, or past a set area small enough
    # that real targets detected once get folded too.
    # (min_area, early_area): the early band folds only what Zbar already holds.
    fold = draw(st.sampled_from([None, (0.0, None), (60.0, None), (400.0, None), (400.0, 60.0), (1e9, 0.0)]))
    # The vertex cap of C_0 .. C_{q-1}, as a share of the published set's: as the node's
    # for moving targets, and much coarser.
    layer_scale = draw(st.sampled_from([1.0, 0.75, 0.1]))
    return q, fa, n_uav, steps, speed, targets, poses, seed, fold, layer_scale, draw


@settings(max_examples=60, deadline=None, derandomize=True)
@given(runs())
def test_every_target_within_q_misses_stays_in_every_set(run):
    q, fa, n_uav, steps, speed, targets, poses, seed, fold, layer_scale, draw = run
    rng = np.random.default_rng(seed)
    motion = E.Motion(speed, "disk", FREE)
    ests = [E.initial(FREE, q, fa) for _ in range(n_uav)]
    pos = np.array(targets, dtype=float)
    misses = [0] * len(targets)
    next_id = 100
    prev_local = None
    for k in range(steps):
        local = []
        for i in range(n_uav):
            x, y, h = poses[k][i]
            fov = SENSOR.visible(x, y, 100.0, h)
            dets = []
            for j in detect(fov, pos, FREE):
                if misses[j] < q and draw(st.booleans()):
                    misses[j] += 1  # missed
                else:
                    dets.append((j, _box(pos[j] + rng.uniform(-W, W, 2))))
            if fa and not fov.is_empty:
                for _ in range(draw(st.integers(0, 2))):
                    x0, y0, x1, y1 = fov.bounds
                    p = (draw(st.floats(x0, x1)), draw(st.floats(y0, y1)))
                    dets.append((next_id, _box(p)))
                    next_id += 1
            local.append(E.correct(ests[i], fov, dets, FREE, (i, k)))
        fused = []
        for i in range(n_uav):
            others = [local[l] for l in range(n_uav) if l != i]
            if prev_local is not None and draw(st.booleans()):
                others.append(E.predict(prev_local[(i + 1) % n_uav], motion))  # a late one
            f = E.fuse(local[i], others)
            if fold is not None:
                f = E.fold(f, draw(st.sampled_from([0.01, 1.0, 100.0])), *fold)
            fused.append(E.bound_complexity(f, 64, 0.25, None, layer_scale))
        for est in [*local, *fused]:
            for j, p in enumerate(pos):
                pt = Point(p)
                assert j not in est.proven_false, f"target {j} proven a false alarm"
                fam = est.family(j, q)
                # the published set, and C_m from the target's true count of misses up
                assert est.targets.get(j, est.undetected).covers(pt), f"step {k}: target {j} outside its set"
                for m in range(misses[j], q + 1):
                    assert fam[m].covers(pt), f"step {k}: target {j} ({misses[j]} misses) outside C_{m}"
            if not fa:
                assert all(j < 100 for j in est.targets)
        prev_local = local
        ests = [E.predict(f, motion) for f in fused]
        if speed > 0:
            for j in range(len(pos)):
                for _ in range(8):
                    d = rng.uniform(-speed, speed, 2) / math.sqrt(2)
                    c = pos[j] + d
                    if FREE.buffer(-0.05).contains(Point(c)) and FREE.contains(shapely.LineString([pos[j], c])):
                        pos[j] = c
                        break


# --- what the layers and the tentative targets do, by example ------------------------

PLAIN = box(0, 0, 100, 100)
FOV = box(10, 10, 50, 50)


def test_q_zero_without_false_alarms_is_the_perfect_detector_s_estimate():
    est = E.initial(PLAIN, 0, False)
    assert est.plain and est == E.SetEstimate({}, PLAIN)
    out = E.correct(est, FOV, [(0, box(20, 20, 30, 30))], PLAIN, (0, 0))
    assert out.plain and out == E.correct(E.SetEstimate({}, PLAIN), FOV, [(0, box(20, 20, 30, 30))], PLAIN)


def test_a_place_leaves_zbar_only_once_seen_in_q_plus_1_views():
    for q in (1, 2, 3):
        est = E.initial(PLAIN, q, False)
        for n in range(q + 1):
            assert est.undetected.covers(Point(30, 30)), (q, n)
            est = E.correct(est, FOV, [], PLAIN, (0, n))
        assert not est.undetected.covers(Point(30, 30))
        assert est.undetected.covers(Point(60, 60))
        assert math.isclose(est.undetected.area, PLAIN.area - FOV.area, rel_tol=1e-4)


def test_layers_fuse_by_the_larger_count():
    # A saw the FoV once, B twice (q = 2): the fused C_m are the intersections.
    a = E.correct(E.initial(PLAIN, 2, False), FOV, [], PLAIN, (0, 0))
    b = E.correct(E.correct(E.initial(PLAIN, 2, False), FOV, [], PLAIN, (1, 0)), FOV, [], PLAIN, (1, 1))
    f = E.fuse(a, [b])
    for m in range(3):
        assert f.family(None, 2)[m].equals(a.family(None, 2)[m].intersection(b.family(None, 2)[m]))
    assert f.undetected.covers(Point(30, 30))  # twice is not three times


def test_a_false_alarm_is_proven_once_its_place_is_seen_q_plus_1_times():
    q = 2
    est = E.initial(PLAIN, q, True)
    est = E.correct(est, FOV, [(77, box(25, 25, 35, 35))], PLAIN, (0, 0))
    assert est.tentative == {77: (0, 0)} and 77 in est.targets
    for n in range(1, q + 2):
        assert 77 in est.targets
        est = E.correct(est, FOV, [], PLAIN, (0, n))
    assert 77 not in est.targets and est.proven_false == {77} and not est.tentative
    # fusion does not bring it back
    other = E.correct(E.initial(PLAIN, q, True), FOV, [(77, box(25, 25, 35, 35))], PLAIN, (1, 0))
    assert 77 not in E.fuse(est, [other]).targets and 77 not in E.fuse(other, [est]).targets


def test_a_box_that_misses_zbar_is_proven_false_at_once_and_a_second_view_confirms():
    est = E.SetEstimate({}, PLAIN.difference(box(0, 0, 60, 60)), None, {})
    out = E.correct(est, FOV, [(5, box(20, 20, 30, 30)), (6, box(70, 70, 80, 80))], PLAIN, (0, 3))
    assert out.proven_false == {5} and out.tentative == {6: (0, 3)}
    again = E.correct(out, box(60, 60, 90, 90), [(6, box(71, 71, 81, 81))], PLAIN, (0, 4))
    assert again.tentative == {} and 6 in again.targets  # confirmed
    other = E.correct(E.SetEstimate({}, PLAIN, None, {}), FOV, [(6, box(72, 72, 82, 82))], PLAIN, (1, 3))
    assert E.fuse(out, [other]).tentative == {}  # two UAVs' views confirm too
    assert E.fuse(out, [out]).tentative == {6: (0, 3)}  # the same view twice does not


def test_a_tentative_set_past_a_view_folds_into_zbar_when_it_costs_less_than_it_holds():
    q = 1
    est = E.correct(E.initial(PLAIN, q, True), FOV, [(7, box(25, 25, 35, 35))], PLAIN, (0, 0))
    grown = E.predict(est, E.Motion(20.0, "disk", PLAIN), 2)  # a set of about 5,000 m2
    assert 7 in grown.tentative and grown.targets[7].area > 4000
    zbar = grown.family(None, q)
    assert E.fold(grown, 1.0, 10_000.0) is grown  # under the threshold: kept
    out = E.fold(grown, 1.0, 1000.0)
    assert 7 not in out.targets and 7 not in out.tentative and 7 not in out.proven_false
    for m in range(q + 1):  # Zbar holds what the set held, and what it held before
        assert out.family(None, q)[m].covers(grown.family(7, q)[m]) and out.family(None, q)[m].covers(zbar[m])
    assert E.phi(out, 1.0) < E.phi(grown, 1.0)
    # Zbar already holds all but a sliver of the set: folded. Where Zbar is far from the set
    # (here, cleared), the union would cost alpha x the set's area, more than its term
    # of Phi: kept.
    cleared = E.SetEstimate(grown.targets, G.subtract(grown.undetected, box(0, 0, 80, 80)),
                            E.Layers((G.subtract(zbar[0], box(0, 0, 80, 80)),), grown.layers.targets), grown.tentative)
    assert E.fold(cleared, 1.5, 1000.0).targets.keys() == {7}
    # A confirmed target is never folded; seen again, a folded one is a new tentative target.
    assert 7 in E.fold(E.SetEstimate(grown.targets, grown.undetected, grown.layers, {}), 1.0, 1000.0).targets
    again = E.correct(out, box(0, 0, 100, 100), [(7, box(40, 40, 50, 50))], PLAIN, (0, 3))
    assert again.tentative == {7: (0, 3)} and again.targets[7].covers(box(40, 40, 50, 50))


def test_the_layers_below_the_published_set_take_a_lower_vertex_cap():
    fine = Point(50, 50).buffer(30.0, quad_segs=100)  # 401 vertices
    rough = Point(50, 50).buffer(40.0, quad_segs=100)
    est = E.SetEstimate({3: rough}, rough, E.Layers((fine, rough), {3: (fine, fine)}))
    out = E.bound_complexity(est, 500, 0.25, 500, layer_scale=0.5)
    for j in (None, 3):
        before, after = est.family(j, 2), out.family(j, 2)
        assert after[-1] is before[-1]  # the published set is under its own cap: as it was
        assert all(a.covers(b) for a, b in zip(after, before))  # every layer outer
    low = out.family(None, 2)
    assert G.vertex_count(low[0]) <= 250 and low[0] is not fine
    assert low[1] is low[2]  # a layer that is the published set stays that set
    assert E.bound_complexity(est, 500, 0.25).layers == est.layers  # by default, the same cap


def test_a_set_one_pass_cannot_refute_folds_early_only_where_zbar_already_holds_it():
    q = 1
    est = E.correct(E.initial(PLAIN, q, True), FOV, [(7, box(25, 25, 35, 35))], PLAIN, (0, 0))
    grown = E.predict(est, E.Motion(20.0, "disk", PLAIN), 2)  # about 5,000 m2, in Zbar
    area = grown.targets[7].area
    assert E.fold(grown, 1.0, 10_000.0) is grown  # under the footprint: kept, as before
    out = E.fold(grown, 1.0, 10_000.0, early_area=1_000.0)
    assert 7 not in out.targets and 7 not in out.tentative
    for m in range(q + 1):
        assert out.family(None, q)[m].covers(grown.family(7, q)[m])
    # Part of the set on ground cleared in C_0 only (seen once): joining it would put an
    # island into Zbar's C_0, so it waits for the footprint.
    c0 = G.subtract(grown.family(None, q)[0], box(0, 0, 40, 40))
    island = E.SetEstimate(grown.targets, grown.undetected, E.Layers((c0,), grown.layers.targets), grown.tentative)
    assert 7 in E.fold(island, 1.0, 10_000.0, early_area=1_000.0).targets
    assert 7 not in E.fold(island, 1.0, 1_000.0).targets  # past the footprint the old rule alone
    assert 7 in E.fold(grown, 1.0, 10_000.0, early_area=area + 1.0).targets  # not yet past it


def test_a_tentative_set_folds_once_q_plus_1_views_of_one_pass_could_no_longer_hold_it():
    from setfleet.protocol.scenario import load_scenario

    sc = load_scenario("paper-moving")
    fp = SensorModel.from_scenario(sc).footprint(0.0, 0.0, sc.uavs.altitude_m, 0.0)
    areas = [E.refutable_area(fp, q, 15.0) for q in range(7)]
    assert areas[0] == fp.area  # q = 0: a footprint, as before
    side = math.sqrt(fp.area)  # the paper's camera: a square footprint, 82.8 m
    assert math.isclose(areas[3], (side - 3 * 15.0) ** 2)  # 37.8 m left along track
    assert areas == sorted(areas, reverse=True)
    assert math.isclose(areas[6], fp.area / 16)  # 90 m of flight: never below a quarter of the side
    # along track is what counts: a footprint twice as long across gives the same shrink
    wide = box(0, 0, side, 2 * side)
    assert math.isclose(E.refutable_area(wide, 3, 15.0) / wide.area, areas[3] / fp.area)
