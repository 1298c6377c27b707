"""Sets on the wire without the free space's holes (setfleet.agents.holes): filling a set
never loses a point of it, and fusing filled sets then putting the holes back gives the
fusion of the sets themselves. Hypothesis draws towns and camera cuts to try to break it."""

from __future__ import annotations

import numpy as np
import pytest
import shapely
from hypothesis import given, settings
from hypothesis import strategies as st
from shapely import affinity
from shapely.geometry import Point, box

from setfleet.agents import estimator as E
from setfleet.agents import geometry as G
from setfleet.agents.holes import Holes, fill, restore, ring_keys
from setfleet.protocol.messages import Layers

AREA = box(0, 0, 200, 200)


def test_a_ring_has_one_key_wherever_it_starts_and_whichever_way_it_turns():
    p = np.asarray(affinity.rotate(box(10, 10, 30, 40), 17).exterior.coords)[:-1]
    rings = [shapely.linearrings(np.vstack([q, q[:1]])) for k in range(len(p)) for q in (np.roll(p, k, axis=0), np.roll(p[::-1], k, axis=0))]
    assert len(set(ring_keys(np.asarray(rings, dtype=object)))) == 1
    other = [box(10, 10, 30, 41).exterior, box(10, 10, 30, 40).exterior]
    assert not set(ring_keys(np.asarray(other, dtype=object))) & set(ring_keys(np.asarray(rings[:1], dtype=object)))


@st.composite
def towns(draw):
    """A town of 1-5 buildings (boxes and rotated boxes that do not touch), and 1-4
    UAVs' sets: the free space less what their cameras saw, a camera at times right
    against a wall or over a whole building's surroundings."""
    buildings = []
    for _ in range(draw(st.integers(1, 5))):
        x, y = draw(st.floats(20, 160)), draw(st.floats(20, 160))
        w, h = draw(st.floats(5, 30)), draw(st.floats(5, 30))
        b = affinity.rotate(box(x, y, x + w, y + h), draw(st.sampled_from([0, 0, 17, 45])), origin="centroid")
        if b.within(AREA.buffer(-1)) and all(b.distance(o) > 0.5 for o in buildings):
            buildings.append(b)
    free = AREA.difference(shapely.union_all(buildings))
    sets = []
    for _ in range(draw(st.integers(1, 4))):
        s = free
        for _ in range(draw(st.integers(0, 4))):
            if buildings and draw(st.booleans()):
                # A camera over a building: its surroundings cleared, or one wall's strip.
                b = buildings[draw(st.integers(0, len(buildings) - 1))]
                cut = b.buffer(draw(st.sampled_from([3.0, 0.001]))) if draw(st.booleans()) else box(*b.bounds).buffer(4).intersection(
                    box(b.bounds[0] - 8, b.bounds[1] - 8, b.bounds[0] + 2, b.bounds[3] + 8))
            else:
                cx, cy, r = draw(st.floats(0, 200)), draw(st.floats(0, 200)), draw(st.floats(3, 50))
                cut = affinity.rotate(box(cx - r, cy - r, cx + r, cy + r), draw(st.floats(0, 90)))
            s = G.subtract(s, G.erode(cut.intersection(free), G.EPS_M))
        sets.append(s)
    return free, buildings, sets


def _points_in(g, n=60, seed=0):
    rng = np.random.default_rng(seed)
    x0, y0, x1, y1 = g.bounds
    pts = rng.uniform((x0, y0), (x1, y1), size=(n * 4, 2))
    return pts[shapely.contains_xy(g, pts[:, 0], pts[:, 1])][:n]


@settings(max_examples=40, deadline=None, derandomize=True)
@given(towns())
def test_filled_sets_fuse_to_the_fusion_of_the_sets(town):
    free, buildings, sets = town
    holes = Holes(free)
    filled = [holes.fill(s) for s in sets]
    for s, f in zip(sets, filled):
        assert s.difference(f).area < 1e-9  # never less
        assert abs(f.intersection(free).area - s.area) < 1e-6  # and nothing more in the free space
        assert sum(len(p.interiors) for p in getattr(f, "geoms", [f])) <= sum(len(p.interiors) for p in getattr(s, "geoms", [s]))
    want = G.intersect_all(sets[0], sets[1:])
    got = holes.restore(G.intersect_all(filled[0], filled[1:]))
    assert got.symmetric_difference(want).area < 1e-6
    pts = _points_in(want)
    assert shapely.contains_xy(got.buffer(1e-9), pts[:, 0], pts[:, 1]).all()  # outer: every point kept
    # And the holes are back: no point inside a building.
    for b in buildings:
        assert got.intersection(b).area < 1e-6


def test_an_estimate_is_filled_and_restored_set_by_set_keeping_which_sets_are_one():
    free = AREA.difference(box(50, 50, 80, 90))
    holes = Holes(free)
    z = free.difference(box(0, 0, 20, 20))
    est = E.SetEstimate({1: z, 2: box(100, 100, 110, 110)}, z)
    wire = fill(est, holes)
    assert wire.targets[1] is wire.undetected and not wire.undetected.interiors  # one object stays one
    assert wire.targets[2] is est.targets[2]  # nothing to fill: the very set
    back = restore(wire, holes)
    assert back.undetected is est.undetected  # the set it came from, not a copy
    assert back.undetected.intersection(box(50, 50, 80, 90)).area == 0
    assert not Holes(AREA)  # no building: nothing to do
    assert fill(est, Holes(AREA)) is est


def test_a_set_with_no_hole_to_fill_still_gets_its_holes_restored():
    """A prediction holds buildings whole: filling it leaves it as it is, and that must
    not be taken to mean that restoring it does too (it did: a fused Zbar that was the
    UAV's own wire set came out with every building in it, and Phi with their area)."""
    b = box(50, 50, 80, 90)
    holes = Holes(AREA.difference(b))
    whole = AREA.difference(box(0, 0, 20, 20))  # holds the building, filled
    holes.turn()
    assert holes.paired(whole, holes.fill) is whole
    holes.turn()
    back = holes.paired(whole, holes.restore)
    assert back.intersection(b).area == 0 and back.area == pytest.approx(whole.area - b.area)
    holes.turn()
    assert holes.paired(back, holes.fill) is whole  # and the pair holds the other way


@pytest.mark.parametrize("name, steps, keys", [
    ("paper-moving-4", 60, {}),
    ("paper-moving", 8, {"sensor.max_misses": 3, "sensor.detection_probability": 0.8, "sensor.false_alarm_rate": 0.05}),
])
def test_fused_sets_stay_in_the_free_space_but_for_the_simplifications_sliver(name, steps, keys, tmp_path):
    from shapely.geometry import shape

    from setfleet.agents.node import SIMPLIFY_TOL_M
    from setfleet.protocol.scenario import load_scenario, with_overrides
    from setfleet.tools.runlog.mcaplog import iter_messages
    from setfleet.tools.runtime.inprocess import run_inprocess

    sc = with_overrides(load_scenario(name), steps=steps, **keys)
    buildings = box(*sc.area.bounds).difference(sc.free_space)
    most = 1.1 * SIMPLIFY_TOL_M * buildings.length  # an outer simplification's band along every wall
    log = run_inprocess(sc, tmp_path).log_path
    worst = max(shape(m.json()["undetected"]).intersection(buildings).area for m in iter_messages(log) if m.kind == "fused")
    assert worst <= most


def test_restoring_the_published_sets_only_leaves_the_layers_filled_and_one_set_one():
    free = AREA.difference(box(50, 50, 80, 90))
    holes = Holes(free)
    top, low = AREA.difference(box(0, 0, 20, 20)), AREA.difference(box(0, 0, 40, 40))  # filled, as fused
    est = E.SetEstimate({1: top}, top, Layers((low, top), {1: (top, low)}))
    back = restore(est, holes, layers=False)
    assert back.undetected.intersection(box(50, 50, 80, 90)).area == 0  # the published sets in the free space
    assert back.targets[1] is back.undetected
    assert back.layers.undetected[0] is low and back.layers.targets[1][1] is low  # the layers as they were
    # a layer that was its published set stays that set, restored with it
    assert back.layers.undetected[1] is back.undetected and back.layers.targets[1][0] is back.targets[1]
    # and filling for the prediction gives back the sets fused, layers included
    again = fill(back, holes)
    assert again.undetected is top and again.layers.undetected == (low, top)
    full = restore(est, holes)
    assert full.layers.undetected[0].intersection(box(50, 50, 80, 90)).area == 0


def test_a_moving_fleet_with_layers_sends_the_same_whether_its_layers_are_restored_or_not(tmp_path, monkeypatch):
    """The node restores only the published sets of moving targets: nothing reads the
    layers but the prediction, which fills them again. Every message of the run must
    be what restoring them too gives."""
    from setfleet.agents import node
    from setfleet.agents import holes as H
    from setfleet.protocol.scenario import load_scenario, with_overrides
    from setfleet.tools.runlog.logdiff import differences
    from setfleet.tools.runtime.inprocess import run_inprocess

    sc = with_overrides(load_scenario("paper-moving"), steps=25, **{"sensor.max_misses": 2, "sensor.detection_probability": 0.8,
                                                                    "sensor.false_alarm_rate": 0.05})
    calls = []
    real = H.restore

    def spy(est, holes, layers=True):
        calls.append(layers)
        return real(est, holes, layers)

    monkeypatch.setattr(node.H, "restore", spy)
    skipped = run_inprocess(sc, tmp_path / "skipped").log_path
    assert calls and not any(calls)  # the run took the short way
    monkeypatch.setattr(node.H, "restore", lambda est, holes, layers=True: real(est, holes, True))
    full = run_inprocess(sc, tmp_path / "full").log_path
    assert differences(skipped, full) == []


def test_a_point_beside_a_wall_stays_in_a_fused_set():
    free = AREA.difference(box(50, 50, 80, 90))
    holes = Holes(free)
    a = free.difference(box(0, 0, 40, 200))
    b = free.difference(box(150, 0, 200, 200))
    got = holes.restore(G.intersect_all(holes.fill(a), [holes.fill(b)]))
    for p in [(49.999, 70), (80.001, 70), (65, 49.999), (65, 90.001)]:
        assert got.covers(Point(p))
    assert not got.covers(Point(65, 70))


@settings(max_examples=40, deadline=None, derandomize=True)
@given(towns(), st.sampled_from([0.5, 5.0, 15.0]), st.sampled_from(["disk", "box"]))
def test_a_set_grown_filled_is_the_set_grown_within_the_free_space(town, reach, perturbation):
    # The growth keeps a building the set held whole (filled) as it was, and takes out
    # the others: within the free space it is the growth of the set itself, it holds it,
    # and it holds each building whole or not at all.
    free, buildings, sets = town
    holes = Holes(free)
    motion = E.Motion(reach, perturbation, free)
    for s in sets:
        want, got = motion.grow(s), motion.grow(holes.fill(s))
        assert got.intersection(free).symmetric_difference(want).area < 1e-6 * max(1.0, want.area)
        pts = _points_in(want, seed=1)
        assert shapely.contains_xy(got.buffer(1e-9), pts[:, 0], pts[:, 1]).all()
        for b in buildings:
            inside = got.intersection(b).area
            assert inside < 1e-6 or inside > b.area - 1e-6, (inside, b.area)


def test_a_building_with_cleared_ground_round_it_is_not_filled_and_does_not_regrow():
    b = box(50, 50, 80, 90)
    free = AREA.difference(b)
    holes = Holes(free)
    s = free.difference(b.buffer(3.0))  # a camera saw all round it: the hole is b and a ring
    motion = E.Motion(0.5, "disk", free)
    assert holes.fill(s) is s
    grown = motion.grow(holes.fill(free.difference(box(0, 0, 10, 10))))
    assert grown.intersection(b).area > b.area - 1e-6  # a filled building stays filled once grown ...
    assert restore(E.SetEstimate({}, grown), holes).undetected.intersection(b).area < 1e-6  # ... and a hole once restored
    assert motion.grow(holes.fill(s)).intersection(b.buffer(2.0)).area < 1e-6  # nothing grows from its walls


def test_a_building_held_whole_goes_with_the_ground_seen_round_it():
    # A prediction holds a building whole. The ground a view clears takes the part of the
    # building inside the footprint's box (world.sensor.cleared), which would leave the
    # rest of it in the set, a piece of roof that each growth regrows from; a view
    # takes the whole building instead, and the set holds each building whole or not at all.
    b = box(50, 50, 80, 90)
    free = AREA.difference(b)
    holes = Holes(free)
    motion = E.Motion(3.0, "disk", free)
    grown = motion.grow(holes.fill(free))
    assert grown.intersection(b).area > b.area - 1e-6
    fov = box(20, 20, 65, 120).difference(b)  # the visible FoV, no ground under a roof: half the building's box
    kept = {w: E.correct(E.SetEstimate({}, grown), fov, [], free, whole_buildings=w).undetected.intersection(b).area
            for w in (True, False)}
    assert kept[True] < 1e-6
    assert 1.0 < kept[False] < b.area - 1.0  # without it, a piece of the building stays
