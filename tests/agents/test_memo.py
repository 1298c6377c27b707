"""Fusions shared by the UAVs of one process (setfleet.agents.memo).

The memo must change nothing a run does: the same vertices, the same objects where the
intersection gives back one of its own sets, the same counts of GEOS repairs, and the
same log, vertex for vertex, as every UAV computing every fusion itself.
"""

from __future__ import annotations

import math
from pathlib import Path

import shapely
from hypothesis import given, settings
from hypothesis import strategies as st
from shapely.geometry import Polygon, box

from setfleet.agents import geometry as G
from setfleet.agents import memo as M
from setfleet.protocol.scenario import load_scenario, with_overrides
from setfleet.tools.runlog.logdiff import differences
from setfleet.tools.runtime.inprocess import run_inprocess


def _copy(g):
    return shapely.from_wkb(shapely.to_wkb(g))


def _disk(cx: float, cy: float, r: float, n: int = 96, start: int = 0) -> Polygon:
    pts = [(cx + r * math.cos(2 * math.pi * i / n), cy + r * math.sin(2 * math.pi * i / n)) for i in range(n)]
    return Polygon(pts[start:] + pts[:start])


def _zbar() -> Polygon:
    return box(0, 0, 500, 500).difference(box(200, 200, 260, 300))


def test_a_hit_is_a_fresh_copy_of_the_result_vertex_for_vertex():
    a, b = _zbar().difference(_disk(100, 100, 60)), _zbar().difference(_disk(400, 120, 50))
    plain = G.intersect_all(a, [b])
    with M.shared() as memo:
        first = G.intersect_all(a, [b])
        again = G.intersect_all(_copy(a), [_copy(b)])  # other objects, the same sets: another UAV's
    assert (memo.misses, memo.hits) == (1, 1)
    assert shapely.equals_exact(first, plain, tolerance=0.0)
    assert shapely.equals_exact(again, plain, tolerance=0.0)
    assert again is not first  # each caller its own object, as if it had computed it


def test_a_hit_gives_the_callers_own_set_where_the_intersection_gave_one_back():
    # The same disk written from another vertex: not equal vertex for vertex, so both
    # go in, but no vertex differs, so no window cuts and the first set comes back.
    a, b = _disk(0, 0, 50), _disk(0, 0, 50, start=7)
    with M.shared() as memo:
        first = G.intersect_all(a, [b])
        assert first is a or first is b
        a2, b2 = _copy(a), _copy(b)
        again = G.intersect_all(a2, [b2])
    assert memo.hits == 1
    assert again is (a2 if first is a else b2)


cuts = st.lists(st.tuples(st.floats(0, 450), st.floats(0, 450), st.floats(5, 120), st.floats(5, 120)),
                min_size=0, max_size=4)


@settings(max_examples=60, deadline=None, derandomize=True)
@given(st.lists(cuts, min_size=2, max_size=4), st.integers(0, 3))
def test_what_a_hit_gives_is_what_the_caller_would_have_computed(fleet, first):
    # A fleet's sets: one Zbar, each UAV's cut where its camera looked (some cut nowhere).
    sets = [_zbar().difference(shapely.union_all([box(x, y, x + w, y + h) for x, y, w, h in c]))
            if c else _zbar() for c in fleet]
    a, others = sets[first % len(sets)], [g for i, g in enumerate(sets) if i != first % len(sets)]
    alone = G.intersect_all(a, others)
    with M.shared():
        G.intersect_all(_copy(a), [_copy(g) for g in others])  # another UAV, first
        got = G.intersect_all(a, others)
    assert shapely.equals_exact(got, alone, tolerance=0.0)
    mine = [a, *others]
    assert any(got is g for g in mine) == any(alone is g for g in mine)  # one of my sets, or a fresh one
    if any(alone is g for g in mine):
        assert got is alone


def test_repairs_are_counted_again_on_a_hit():
    sets = sorted(((g, shapely.get_coordinates(g)) for g in (_zbar(), _disk(250, 250, 240))),
                  key=lambda s: G._order_key(s[1]))

    def redone(ss):  # an intersection during which GEOS failed once and was redone
        G.REPAIRS["test redo"] += 1
        return G._intersect_sorted(ss)

    memo = M.FusionMemo()
    before = G.REPAIRS["test redo"]
    memo.intersect(sets, redone)
    memo.intersect([(_copy(g), p) for g, p in sets], redone)
    assert memo.hits == 1 and G.REPAIRS["test redo"] - before == 2
    del G.REPAIRS["test redo"]


def _sorted(p):
    return sorted(((g, shapely.get_coordinates(g)) for g in p), key=lambda x: G._order_key(x[1]))


def test_the_least_recently_used_is_dropped_past_its_budget():
    pairs = [(_zbar(), _disk(100 + 100 * i, 100, 60)) for i in range(3)]
    two = sum(len(shapely.to_wkb(G._intersect_sorted(_sorted(p)))) for p in pairs[1:])
    memo = M.FusionMemo(budget=two)  # room for the last two results
    for p in pairs:
        memo.intersect(_sorted(p), G._intersect_sorted)
    memo.intersect(_sorted(pairs[2]), G._intersect_sorted)
    memo.intersect(_sorted(pairs[0]), G._intersect_sorted)  # dropped when the third came in
    assert (memo.hits, memo.misses) == (1, 4) and memo.used <= two


def test_a_memo_that_finds_nothing_stops_looking():
    memo = M.FusionMemo()
    for i in range(M.TRIAL + 5):  # every set new: nothing to share
        memo.intersect(_sorted((_zbar(), _disk(100 + (i % 300), 100 + i / 1000, 60, n=16))), G._intersect_sorted)
    assert memo.hits == 0 and memo.misses == M.TRIAL and not memo.on and memo.used == 0


def _memos_of(run) -> list:
    """The memos a run made (spied on as it looks up)."""
    seen, before = [], M.FusionMemo.intersect

    def spy(self, sets, compute, op="meet"):
        if not any(m is self for m in seen):
            seen.append(self)
        return before(self, sets, compute, op)

    M.FusionMemo.intersect = spy
    try:
        run()
    finally:
        M.FusionMemo.intersect = before
    return seen


def test_on_a_ring_the_memo_stops_within_a_few_steps_and_on_a_complete_graph_it_stays(tmp_path):
    from setfleet.tools.bench.speed import fleet_scenario

    # 12 UAVs on a ring look up about 20 fusions a step at first, and share almost none.
    ring = fleet_scenario(12, 12, graph="ring")
    (memo,) = _memos_of(lambda: run_inprocess(ring, tmp_path / "ring"))
    assert not memo.on and memo.hits < M.MIN_HIT_SHARE * M.TRIAL and memo.used == 0
    complete = with_overrides(load_scenario("paper-moving"), steps=30)
    (memo,) = _memos_of(lambda: run_inprocess(complete, tmp_path / "complete"))
    assert memo.on and memo.hits + memo.misses > M.TRIAL and memo.hits > memo.misses


def test_off_outside_its_block():
    with M.shared():
        assert G.MEMO is not None
    assert G.MEMO is None
    with M.shared(on=False):
        assert G.MEMO is None


def _same_run(tmp_path: Path, sc) -> int:
    on = run_inprocess(sc, tmp_path / "on")
    off = run_inprocess(sc, tmp_path / "off", share_fusions=False)
    assert off.fusions_shared == 0
    assert differences(str(off.log_path), str(on.log_path), limit=3) == []
    assert on.repairs == off.repairs
    return on.fusions_shared


def test_a_run_is_the_same_with_its_fusions_shared(tmp_path):
    sc = with_overrides(load_scenario("paper-moving"), steps=12)
    assert _same_run(tmp_path, sc) > 0


def test_a_run_with_layers_and_false_alarms_is_the_same_with_its_fusions_shared(tmp_path):
    sc = with_overrides(load_scenario("paper-moving"), steps=12, **{
        "sensor.max_misses": 2, "sensor.detection_probability": 0.8, "sensor.false_alarm_rate": 0.05})
    assert _same_run(tmp_path, sc) > 0


def test_fusing_alone_is_refused_where_every_process_fuses_alone(tmp_path, capsys):
    from setfleet.tools.cli import main

    out = tmp_path / "run"
    assert main(["run", "paper-static", "--out", str(out), "--quiet", "--fusions-alone"]) == 2
    assert "--fusions-alone is for --executor inprocess" in capsys.readouterr().err
    assert not (out / "log.mcap").exists()


def test_the_cli_runs_in_process_with_each_uav_fusing_alone(tmp_path):
    from setfleet.tools.cli import main

    args = ["run", "paper-moving", "--steps", "6", "--executor", "inprocess", "--quiet", "--no-rrd"]
    assert main([*args, "--out", str(tmp_path / "shared")]) == 0
    assert main([*args, "--out", str(tmp_path / "alone"), "--fusions-alone"]) == 0
    assert differences(str(tmp_path / "shared" / "log.mcap"), str(tmp_path / "alone" / "log.mcap"), limit=3) == []


def test_a_run_with_shared_bases_is_the_same_with_its_fusions_shared(tmp_path):
    # Sets sent as cuts of a shared base: a UAV fuses them by one cut of its base (cut_all),
    # which the memo takes too.
    sc = with_overrides(load_scenario("paper-moving"), steps=12, **{"comms.shared_bases": True})
    before = M.FusionMemo.intersect
    ops = []

    def spy(self, sets, compute, op="meet"):
        ops.append(op)
        return before(self, sets, compute, op)

    M.FusionMemo.intersect = spy
    try:
        assert _same_run(tmp_path, sc) > 0
    finally:
        M.FusionMemo.intersect = before
    assert "cut" in ops
