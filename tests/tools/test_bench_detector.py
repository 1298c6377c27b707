"""``setfleet bench detector``: its ratios from real runs, its bad input, the quick bench."""

from __future__ import annotations

import json

import pytest

from setfleet.tools.bench import detector as BD
from setfleet.tools.cli import main


def _run(seed: int, q: int, cpu: float, log: float) -> BD.Run:
    return BD.Run("paper-moving", seed, 0.8, q, 0.05, 150, cpu, log, 100, 0, 0, None, None, {})


def test_ratios_are_taken_within_a_seed_and_rounds_by_their_median():
    # seed 1 is a slow host: its q = 3 costs 3 x its own q = 0, not 3 x seed 2's
    runs = [_run(1, 0, 20.0, 1.0), _run(1, 0, 22.0, 1.0), _run(1, 0, 100.0, 1.0),  # a stalled round: the median ignores it
            _run(1, 3, 63.0, 2.0), _run(1, 3, 60.0, 2.0), _run(1, 3, 66.0, 2.0),
            _run(2, 0, 10.0, 0.5), _run(2, 3, 20.0, 1.5)]
    rows = BD.cost_rows(runs, (0, 3))
    assert [r["q"] for r in rows] == [0, 3]
    assert rows[0]["cpu_ratio"] == (1.0, 1.0, 1.0)
    med, lo, hi = rows[1]["cpu_ratio"]
    assert (lo, hi) == pytest.approx((2.0, 63.0 / 22.0)) and med == pytest.approx((2.0 + 63.0 / 22.0) / 2)
    assert rows[1]["log_ratio"] == pytest.approx((2.5, 2.0, 3.0))
    assert rows[1]["added_ms"] == pytest.approx(((63.0 + 20.0) / 2 - (22.0 + 10.0) / 2) / 3)  # per layer, from q = 0


@pytest.mark.parametrize("argv, says", [
    (["--q", "0,-1"], "--q must be integers >= 0"),
    (["--q", "a"], "comma-separated integers"),
    (["--p", "1.5"], "--p must be in (0, 1]"),
    (["--p", "0"], "--p must be in (0, 1]"),
    (["--rate", "-0.1"], "--rate must be >= 0"),
    (["--steps", "1"], "--steps must be >= 2"),
    (["--scenario", "no-such-town"], "no-such-town"),
])
def test_bad_input_is_one_clear_error_and_exit_2(argv, says, tmp_path, capsys):
    assert main(["bench", "detector", "--out", str(tmp_path), "--no-progress", *argv]) == 2
    assert says in capsys.readouterr().err
    assert not (tmp_path / "detector.json").exists()


@pytest.mark.parametrize("flag", ["--fusions", "--executor"])
def test_an_unknown_way_of_running_is_refused_by_the_parser(flag, tmp_path, capsys):
    with pytest.raises(SystemExit) as stop:
        main(["bench", "detector", "--out", str(tmp_path), "--no-progress", flag, "some"])
    assert stop.value.code == 2 and "invalid choice: 'some'" in capsys.readouterr().err
    assert not (tmp_path / "detector.json").exists()


def test_quick_bench_measures_real_runs(tmp_path, capsys):
    assert main(["bench", "detector", "--quick", "--out", str(tmp_path), "--no-progress"]) == 0
    out = capsys.readouterr().out
    data = json.loads((tmp_path / "detector.json").read_text())
    assert data["qs"] == [0, 1] and [r["q"] for r in data["cost_table"]] == [0, 1]
    assert [r["q"] for r in data["cost_table_alone"]] == [0, 1]
    q0, q1 = data["cost_table"]
    runs = {r["q"]: r for r in data["cost"] if r["shared"]}
    alone = {r["q"]: r for r in data["cost"] if not r["shared"] and r["executor"] == "inprocess"}
    zenoh = {r["q"]: r for r in data["cost"] if r["executor"] == "processes"}
    assert sorted(alone) == [0, 1] and data["cost_table_alone"][1]["cpu_ms"][0] == alone[1]["cpu_ms"]
    # the same runs either way: only the CPU may differ (over Zenoh the run id, in every topic, is another)
    assert all(alone[q]["log_mb"] == runs[q]["log_mb"] and alone[q]["checks"] == runs[q]["checks"] for q in (0, 1))
    assert sorted(zenoh) == [0, 1] and all(zenoh[q]["checks"] == runs[q]["checks"] for q in (0, 1))
    assert all(zenoh[q]["detector"] == runs[q]["detector"] for q in (0, 1))
    # over Zenoh: every process's CPU a step, and a UAV process's a UAV step, which is part of it
    assert [r["q"] for r in data["cost_table_processes"]] == [0, 1]
    assert data["cost_table_processes"][1]["cpu_ms"][0] == zenoh[1]["cpu_ms"]
    assert data["cost_table_processes_uav"][1]["cpu_ms"][0] == zenoh[1]["uav_cpu_ms"]
    assert all(0 < r["uav_cpu_ms"] < r["cpu_ms"] for r in zenoh.values())
    assert "over Zenoh, one UAV a process: a UAV process, a UAV step:" in out
    assert q1["cpu_ms"][0] == runs[1]["cpu_ms"] > 0 and q0["cpu_ratio"][0] == 1.0
    # the ratio is the runs' own: q = 1 carries a layer more, so it writes more
    assert q1["log_ratio"][0] == pytest.approx(runs[1]["log_mb"] / runs[0]["log_mb"]) and q1["log_ratio"][0] > 1
    assert {(r["p"], r["q"]) for r in data["quality"]} == {(1.0, 0), (0.8, 3)}
    assert all(r["checks"] > 0 and r["violations"] == 0 and r["breaches"] == 0 for k in ("cost", "quality", "soundness")
               for r in data[k])
    imperfect = [r for r in data["quality"] if r["q"] == 3][0]
    assert imperfect["detector"]["max_misses"] == 3 and imperfect["detector"]["false_alarms_made"] > 0
    assert len(data["soundness"]) == 1 and "| paper-static | 1 |" in out
    assert (tmp_path / "cost.png").stat().st_size > 1000
