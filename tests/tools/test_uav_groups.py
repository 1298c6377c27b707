"""How ``setfleet run --uavs-per-process`` groups the UAVs into processes."""

from __future__ import annotations

import pytest

from setfleet.protocol.scenario import load_scenario, with_overrides
from setfleet.tools.bench.speed import fleet_scenario
from setfleet.tools.runtime import groups
from setfleet.tools.runtime.groups import LaunchError, uav_groups


def test_groups_are_consecutive_and_cover_every_uav_once():
    sc = load_scenario("paper-moving-4")
    assert uav_groups(sc, 1) == [[0], [1], [2], [3]]
    assert uav_groups(sc, 3) == [[0, 1, 2], [3]]
    assert uav_groups(sc, 9) == [[0, 1, 2, 3]]


def test_auto_is_two_uav_processes_a_core_and_one_uav_each_where_groups_cannot_go(monkeypatch):
    monkeypatch.setattr(groups.os, "cpu_count", lambda: 2)
    big = fleet_scenario(48, steps=5, graph="ring")
    assert [len(g) for g in uav_groups(big, "auto")] == [12, 12, 12, 12]
    assert uav_groups(load_scenario("paper-static"), "auto") == [[0], [1], [2]]  # 3 UAVs: one each
    assert len(uav_groups(big, "auto", hosts=True)) == 48
    killing = with_overrides(big, **{"faults.kills": [{"uav": 1, "at_step": 2}]})
    assert len(uav_groups(killing, "auto")) == 48


@pytest.mark.parametrize("bad", [0, -2, "some", 2.5])
def test_a_count_that_is_no_count_is_refused(bad):
    with pytest.raises(LaunchError, match="at least 1"):
        uav_groups(load_scenario("paper-static"), bad)


def test_groups_refuse_faults_that_stop_a_uav_and_host_plans():
    freezing = with_overrides(load_scenario("paper-static"), **{"faults.freezes": [{"uav": 0, "at_step": 3, "steps": 2}]})
    with pytest.raises(LaunchError, match="one UAV per process"):
        uav_groups(freezing, 2)
    with pytest.raises(LaunchError, match="--hosts"):
        uav_groups(load_scenario("paper-static"), 2, hosts=True)


def test_the_api_refuses_groups_before_anything_starts(tmp_path):
    from setfleet.tools import api

    sc = api.load_scenario("paper-static", steps=3)
    with pytest.raises(api.LaunchError, match="processes"):
        api.run(sc, tmp_path / "r", executor="inprocess", uavs_per_process=2)
    killing = api.load_scenario("paper-static", steps=3, **{"faults.kills": [{"uav": 0, "at_step": 1}]})
    with pytest.raises(api.LaunchError, match="one UAV per process"):
        api.run(killing, tmp_path / "k", executor="processes", uavs_per_process=3)
    assert not (tmp_path / "r").exists() and not (tmp_path / "k").exists()
