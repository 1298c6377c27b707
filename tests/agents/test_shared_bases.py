"""Shared bases (issue 13): a set sent as the region its camera cut from a base both UAVs
hold, and fused as the base minus the union of those regions.

The soundness claim (agents/geometry.py, ``cut_from`` and ``meet``): whatever the sets,
base minus a set's cut keeps every point of the set that lies in the base; fused, the
cuts keep every point of the intersection inside the base; for a fleet's sets (the base
cut by each camera) that is the intersection itself, and the same on every UAV.
"""

from __future__ import annotations

from collections import Counter

import numpy as np
import pytest
import shapely
from hypothesis import given, settings
from hypothesis import strategies as st
from shapely.affinity import rotate
from shapely.geometry import Point, box

from setfleet.agents import estimator as E
from setfleet.agents import geometry as G
from setfleet.agents import node as N
from setfleet.agents import shared as S
from setfleet.protocol.scenario import ScenarioError
from setfleet.protocol.scenario.load import load_scenario, with_overrides
from setfleet.protocol.messages import Estimate
from setfleet.protocol.wire import Cut
from setfleet.tools.runlog.audit import audit
from setfleet.tools.runlog.mcaplog import iter_messages
from setfleet.tools.bench.speed import fleet_scenario
from setfleet.tools.runtime.inprocess import run_inprocess


def holds(got, exact) -> bool:
    """got covers exact, up to the rounding margin."""
    return exact.difference(got.buffer(1e-6)).area < 1e-9


def _base(kind: int):
    """A many-vertex base, as a fleet's Zbar is: a disk with holes, or a town's square
    with blocks cut out, or two parts."""
    disk = Point(0, 0).buffer(300, quad_segs=32)
    if kind == 0:
        return disk.difference(box(-40, -40, 40, 40)).difference(Point(150, -120).buffer(30, quad_segs=8))
    if kind == 1:
        town = box(-300, -300, 300, 300)
        for x in range(-250, 250, 90):
            town = town.difference(rotate(box(x, x / 2, x + 35, x / 2 + 20), x / 3))
        return town.difference(Point(0, 0).buffer(60, quad_segs=16))
    return disk.difference(box(-400, -5, 400, 5))  # two halves


cams = st.lists(
    st.tuples(st.floats(-320, 320), st.floats(-320, 320), st.floats(5, 90), st.floats(5, 60), st.floats(0, 180)),
    min_size=1, max_size=7)


def _camera(x, y, w, h, a):
    return rotate(box(x - w, y - h, x + w, y + h), a)


@settings(max_examples=120, deadline=None, derandomize=True)
@given(st.integers(0, 2), cams, st.lists(st.tuples(st.floats(-350, 350), st.floats(-350, 350)), max_size=6),
       st.lists(st.integers(0, 6), max_size=3))
def test_cuts_fused_hold_every_point_of_the_intersection_and_are_it_for_a_fleet(kind, views, shifts, wild):
    base = _base(kind)
    sets = [G.subtract(base, _camera(*v)) for v in views]
    # Try to break it: sets that are no cut of the base at all (moved, or grown past it).
    for n, i in enumerate(wild):
        s = sets[i % len(sets)]
        sets[i % len(sets)] = shapely.affinity.translate(s, 3.0 * (n + 1), -2.0) if n % 2 == 0 else s.buffer(4.0)
    sent = []
    for s in sets:
        c = G.cut_from(base, s)
        if c is not None:
            # What a receiver rebuilds keeps every point of s in the base.
            assert holds(G.cut_all(base, [c]), G.polygonal(s.intersection(base)))
        sent.append(s if c is None else G.Based(base, c))
    got = G.meet(sent)
    exact = G.polygonal(shapely.intersection_all([base, *sets]))
    assert holds(got, exact)
    for x, y in shifts:  # a target anywhere the sets claim it could be is still claimed
        if exact.buffer(-1e-6).contains(Point(x, y)):
            assert got.covers(Point(x, y))
    if not wild:
        assert got.symmetric_difference(exact).area < 1e-6  # exact for a fleet's sets


def test_the_same_cuts_fuse_to_the_same_vertices_whoever_fuses():
    rng = np.random.default_rng(4)
    base = _base(1)
    views = [_camera(*rng.uniform(-280, 280, 2), 40, 25, rng.uniform(0, 90)) for _ in range(8)]
    cuts = [G.cut_from(base, G.subtract(base, v)) for v in views]
    assert all(c is not None and not c.is_empty for c in cuts)
    results = []
    for _ in range(4):
        order = rng.permutation(len(cuts))
        # Each UAV decodes its own copies: equal content, other objects.
        results.append(G.meet([G.Based(base, shapely.from_wkb(shapely.to_wkb(cuts[i]))) for i in order]))
    assert all(shapely.equals_exact(r, results[0], tolerance=0.0) for r in results)


def test_a_cut_is_small_and_what_no_camera_touched_costs_nothing():
    base = _base(0)
    s = G.subtract(base, _camera(200, 50, 30, 20, 10))
    c = G.cut_from(base, s)
    assert G.vertex_count(c) < 40 < G.vertex_count(s)
    assert c.area < 2 * 60 * 40 + 1
    assert G.cut_from(base, base).is_empty  # the set is the base: nothing to send but the name
    assert G.cut_from(base, G.EMPTY) is None and G.cut_from(G.EMPTY, base) is None
    # A set with little left of the base (a target's set within Zbar) goes in full.
    assert G.cut_from(base, Point(100, 100).buffer(20, quad_segs=8)) is None


def test_meet_mixes_cuts_and_full_sets_and_empty_ones():
    base = _base(0)
    a = G.subtract(base, _camera(200, 50, 30, 20, 10))
    b = G.subtract(base, _camera(-150, 120, 30, 20, 40))
    full = box(-300, -300, 100, 300)
    got = G.meet([G.Based(base, G.cut_from(base, a)), b, full])
    exact = shapely.intersection_all([a, b, full])
    assert holds(got, exact) and got.symmetric_difference(exact).area < 1e-6
    assert G.meet([G.Based(base, G.cut_from(base, a)), G.EMPTY]).is_empty
    assert G.meet([G.Based(G.EMPTY, box(0, 0, 1, 1)), a]).is_empty


# --- a fleet: what it sends, and what it fuses -------------------------------------------

def _run(tmp_path, name, **changes):
    # The lawnmower flies the same paths whatever the sets: two runs differ by their sets only.
    sc = with_overrides(load_scenario("paper-moving"), steps=30,
                        **{"planner.kind": "lawnmower", "comms.shared_bases": True, **changes})
    res = run_inprocess(sc, tmp_path / name)
    rep = audit(res.log_path)
    assert rep.ok and rep.violations == [], rep.text()
    ests = [m.decode() for m in iter_messages(res.log_path) if m.kind == "estimate"]
    cuts = Counter()
    for e in ests:
        for z in (e.undetected, *e.targets.values()):
            cuts["cut" if isinstance(z, Cut) else "full"] += 1
    return rep, ests, cuts


def test_a_complete_graph_sends_cuts_and_fuses_what_full_sets_give(tmp_path, monkeypatch):
    # No vertex cap: it would simplify at other steps where the sets' vertices differ
    # (with it, Phi agrees to 2e-5 either way).
    monkeypatch.setattr(N, "MAX_SET_VERTICES", 10**6)
    monkeypatch.setattr(N, "MAX_TARGET_VERTICES", 10**6)
    rep, ests, cuts = _run(tmp_path, "cuts")
    assert all(e.base is not None for e in ests)
    assert cuts["cut"] > cuts["full"]  # paper-moving's 3 UAVs on a complete graph: mostly in sync
    # Every key frame in full, whatever the sync.
    assert not any(isinstance(z, Cut) for e in ests if e.step % S.KEY_FRAME_STEPS == 0
                   for z in (e.undetected, *e.targets.values()))
    monkeypatch.setattr(S, "KEY_FRAME_STEPS", 1)  # every step a key frame: no cut at all
    ref, _, full = _run(tmp_path, "full")
    assert full["cut"] == 0
    # The same sets, up to the overlay's rounding.
    for a, b in zip(rep.phi, ref.phi):
        assert a == pytest.approx(b, rel=1e-9)
    assert rep.all_detected_step == ref.all_detected_step


def test_lost_messages_send_the_fleet_back_to_full_sets_and_keep_it_sound(tmp_path):
    rep, ests, cuts = _run(tmp_path, "drops", **{"faults.drop_probability": 0.3})
    # A UAV whose fusion missed a neighbour, or whose neighbours named another base,
    # sends in full at the next step; the audit (in _run) finds every target held.
    assert cuts["full"] > cuts["cut"] > 0
    by = {(e.uav, e.step): e for e in ests}
    fused = {(m.decode().uav, m.decode().step): m.decode() for m in iter_messages(rep.path) if m.kind == "fused"}
    for (u, k), f in fused.items():
        if any(l.status != "delivered" for l in f.links) and (u, k + 1) in by:
            e = by[(u, k + 1)]
            assert not any(isinstance(z, Cut) for z in (e.undetected, *e.targets.values()))


def test_a_ring_or_a_scenario_without_the_key_names_no_base(tmp_path):
    # On a ring each UAV fuses other estimates than its neighbours, so no base is ever
    # shared: nothing to compute, nothing to send (protocol.graph.fuses_as_its_neighbours).
    for n, sc in enumerate((fleet_scenario(6, steps=4, planner="lawnmower", graph="ring"),
                            with_overrides(load_scenario("paper-moving"), steps=4))):  # off by default
        assert sc.comms.shared_bases is (n == 0)
        res = run_inprocess(sc, tmp_path / str(n))
        ests = [m.decode() for m in iter_messages(res.log_path) if m.kind == "estimate"]
        assert ests and all(e.base is None and not e.has_cuts for e in ests)
    with pytest.raises(ScenarioError, match="comms.shared_bases"):
        with_overrides(load_scenario("paper-moving"), **{"comms.shared_bases": "yes"})


def _shared(free, targets: dict, zbar) -> S.SharedBases:
    s = S.SharedBases(free, True)
    est = E.SetEstimate(targets, zbar)
    s.in_sync = False
    s.outgoing(est, est, 1)  # holds est as its base
    return s


def test_cuts_a_receiver_cannot_rebuild_stand_for_sets_that_hold_what_they_claim():
    free = box(0, 0, 100, 100)
    zbar = free.difference(box(0, 0, 40, 40))
    mine = _shared(free, {2: box(10, 10, 20, 20)}, zbar)  # it has detected 2
    theirs = _shared(free, {5: box(60, 60, 70, 70)}, zbar.difference(box(80, 80, 90, 90)))
    assert mine.id != theirs.id and not mine.holds(Estimate(1, 1, 0, 0, 0, {}, zbar, base=theirs.id))
    # The sender has not detected 2: its Zbar claims target 2, wherever it is in Z_2.
    msg = Estimate(1, 1, 0.0, 0.0, 0.0, {5: Cut(box(60, 60, 62, 62))}, Cut(box(50, 50, 60, 60)), base=theirs.id)
    got = mine.resolve(msg)
    assert got.undetected.covers(box(10, 10, 20, 20)) and got.undetected.covers(zbar)
    assert got.targets[5].covers(zbar)  # a target this UAV has not detected is in its Zbar
    assert mine.counts["unresolved"] == 2 and mine.counts["used"] == 0
    # A receiver that holds the base takes each cut as base minus region.
    same = _shared(free, {5: box(60, 60, 70, 70)}, zbar.difference(box(80, 80, 90, 90)))
    assert same.holds(msg)
    got = same.resolve(msg)
    assert isinstance(got.undetected, G.Based) and got.undetected.base is same.base.undetected
    assert G.meet([got.targets[5]]).equals(box(60, 60, 70, 70).difference(box(60, 60, 62, 62)))


def test_a_cut_that_geos_fails_is_no_cut(monkeypatch):
    # subtract() answers a failed overlay with a superset, which is outer for a set but
    # would cut targets out of one; cut_from sends the set in full instead.
    base = _base(0)
    s = G.subtract(base, _camera(200, 50, 30, 20, 10))

    def broken(a, b, **kw):
        raise shapely.errors.GEOSException("TopologyException: side location conflict")

    monkeypatch.setattr(shapely, "difference", broken)
    assert G.cut_from(base, s) is None
