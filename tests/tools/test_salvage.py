"""``setfleet salvage`` on a torn log, and the refusals that keep a damaged log from
being lost: OUT the same file as IN, a file that is not MCAP at all."""

from __future__ import annotations

from collections import Counter

from setfleet.protocol.scenario import load_scenario, with_overrides
from setfleet.tools.cli import main
from setfleet.tools.runlog.audit import audit
from setfleet.tools.runlog.logdiff import contents
from setfleet.tools.runlog.mcaplog import LogWriter
from setfleet.tools.runlog.salvage import salvage
from setfleet.tools.runtime.inprocess import run_inprocess

from helpers import per_step_chunks


def torn_log(tmp_path, keep: float = 0.75):
    """A paper-moving log as a recorder killed part-way leaves it: one chunk a step, cut."""
    sc = with_overrides(load_scenario("paper-moving"), steps=12, **{"planner.kind": "lawnmower"})
    res = run_inprocess(sc, tmp_path / "run")
    whole = per_step_chunks(res.log_path, tmp_path / "per-step.mcap")
    data = whole.read_bytes()
    torn = tmp_path / "torn.mcap"
    torn.write_bytes(data[: int(len(data) * keep)])
    return res.log_path, torn


def test_salvage_keeps_every_channel_of_the_whole_steps(tmp_path):
    # The estimates are protobuf, not JSON: salvage read the step of every message as
    # JSON and so left every estimate out of the log it wrote.
    full, torn = torn_log(tmp_path)
    out = tmp_path / "salvaged.mcap"
    rep = salvage(torn, out)
    assert rep.damage is not None and 0 < rep.steps_written < 12
    got, want = contents(out), contents(full)
    kinds = Counter(key.rsplit("/", 1)[1] for key, _ in got)
    assert kinds["estimate"] == kinds["fused"] == 3 * rep.steps_written
    assert all(got[k] == want[k] for k in got)  # what is kept is kept as it was
    assert audit(out).ok


def test_salvage_refuses_to_overwrite_its_input_or_to_read_what_is_not_mcap(tmp_path, capsys):
    _, torn = torn_log(tmp_path)
    before = torn.read_bytes()
    assert main(["salvage", str(torn), str(torn)]) == 2
    assert "OUT is IN" in capsys.readouterr().err and torn.read_bytes() == before
    text = tmp_path / "notes.mcap"
    text.write_text("not a log\n")
    assert main(["salvage", str(text), str(tmp_path / "out.mcap")]) == 2
    assert "is not an MCAP file" in capsys.readouterr().err and not (tmp_path / "out.mcap").exists()


def test_a_log_with_no_whole_step_is_no_salvage_and_no_pass(tmp_path, capsys):
    _, torn = torn_log(tmp_path, keep=0.02)
    out = tmp_path / "out.mcap"
    assert main(["salvage", str(torn), str(out)]) == 1
    assert "no complete step" in capsys.readouterr().err
    empty = tmp_path / "empty.mcap"  # a log as the recorder starts it, with no step yet
    with open(empty, "wb") as f:
        LogWriter(f, "r", load_scenario("paper-moving").to_toml()).finish({})
    rep = audit(empty)  # an audit that checked nothing proves nothing
    assert not rep.ok and rep.checks == 0 and any("nothing to audit" in b for b in rep.breaches)


def test_check_names_a_file_that_is_not_mcap_instead_of_raising(tmp_path):
    for data in (b"", b"hello\n", b"\x89MCAP0\r\n\x01"):
        p = tmp_path / "x.mcap"
        p.write_bytes(data)
        rep = audit(p)
        assert not rep.ok and any("not a readable MCAP file" in b for b in rep.breaches)
