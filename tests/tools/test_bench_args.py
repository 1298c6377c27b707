"""The benches refuse a bad count at the command line: 0 seeds ran the default 980 runs,
0 repeats of the network bench ended in an IndexError, a fleet size of 'a' in a
ValueError traceback, and a faults filter that matched nothing in a FileNotFoundError."""

from __future__ import annotations

import pytest

from setfleet.tools.cli import build_parser, main


@pytest.mark.parametrize("argv, message", [
    (["bench", "quality", "--seeds", "0"], "--seeds: must be >= 1, got 0"),
    (["bench", "quality", "--towns", "-1"], "--towns: must be >= 0, got -1"),
    (["bench", "quality", "--jobs", "0"], "--jobs: must be >= 1, got 0"),
    (["bench", "quality", "--seeds", "x"], "--seeds: must be an integer, got 'x'"),
    (["bench", "speed", "--repeat", "0"], "--repeat: must be >= 1, got 0"),
    (["bench", "speed", "--long-steps", "-5"], "--long-steps: must be >= 0, got -5"),
    (["bench", "speed", "--fleets", "3,a"], "--fleets: must be an integer, got 'a'"),
    (["bench", "speed", "--hosted-fleets", "12,0"], "--hosted-fleets: must be >= 1, got 0"),
    (["bench", "network", "--repeat", "0"], "--repeat: must be >= 1, got 0"),
    (["bench", "faults", "--steps", "0"], "--steps: must be >= 1, got 0"),
])
def test_a_bad_count_is_a_usage_error(argv, message, capsys):
    with pytest.raises(SystemExit) as exc:
        build_parser().parse_args(argv)
    assert exc.value.code == 2
    assert message in capsys.readouterr().err


def test_good_counts_parse():
    args = build_parser().parse_args(["bench", "speed", "--fleets", "3, 6,12", "--repeat", "2", "--long-steps", "0"])
    assert (args.fleets, args.repeat, args.long_steps) == ([3, 6, 12], 2, 0)


def test_a_fault_after_the_run_or_a_filter_that_matches_nothing_stops_before_any_run(tmp_path, capsys):
    assert main(["bench", "network", "--steps", "20", "--at", "20", "--out", str(tmp_path / "n")]) == 2
    assert "--at 20 must come before the last step" in capsys.readouterr().err
    assert main(["bench", "faults", "--only", "no such row", "--out", str(tmp_path / "f")]) == 2
    err = capsys.readouterr().err
    assert "no row matches" in err and "drop 10%" in err
    assert not (tmp_path / "n").exists() and not (tmp_path / "f").exists()
