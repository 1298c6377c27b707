"""The public API (docs/api.md): a run from Python, a planner from outside setfleet, the root error."""

from __future__ import annotations

import json
import math
import os
import re
import subprocess
import sys
from pathlib import Path

import pytest

from setfleet.protocol.errors import SetfleetError
from setfleet.protocol.scenario import ScenarioError
from setfleet.tools import api
from setfleet.tools.runlog.logdiff import differences
from setfleet.tools.runlog.mcaplog import iter_messages
from helpers import SETFLEET

ROOT = Path(__file__).resolve().parents[2]
STEPS = 6

PLUGIN = '''
from setfleet.tools.api import Plan, PlanContext, Planner, rollout


class Circler(Planner):
    """Turn left as hard as allowed, every step."""

    def plan(self, ctx: PlanContext) -> Plan:
        return rollout(ctx.pose, (self.scenario.uavs.max_turn_rad,), self.scenario)


class NotAPlanner:
    pass


class Boom(Planner):
    """Circles, but raises at step 3."""

    def plan(self, ctx: PlanContext) -> Plan:
        if ctx.step == 3:
            raise RuntimeError("boom at step 3")
        return rollout(ctx.pose, (self.scenario.uavs.max_turn_rad,), self.scenario)


class BreaksItsUav(Planner):
    """Circles; at step 3 it breaks UAV 1's estimator (a stand-in for a bug there): the
    next Phi, UAV 1's own (one thread serves the UAVs of a process in turn), raises."""

    def plan(self, ctx: PlanContext) -> Plan:
        if ctx.step == 3 and ctx.uav == 1:
            import setfleet.agents.estimator as E
            real = E.phi

            def phi(*args, **kwargs):
                E.phi = real
                raise RuntimeError("an estimator bug")

            E.phi = phi
        return rollout(ctx.pose, (self.scenario.uavs.max_turn_rad,), self.scenario)


class NoTurn(Planner):
    """Returns a plan with no finite turn, and at step 2 one that announces no finite position."""

    def plan(self, ctx: PlanContext) -> Plan:
        if ctx.step == 2:
            return Plan((0.1,), ((float("inf"), 0.0),))
        return rollout(ctx.pose, (float("nan"),), self.scenario)


class BadFlags(Planner):
    """Circles, with flags for the fleet that no estimate can carry at steps 1-3."""

    def plan(self, ctx: PlanContext) -> Plan:
        plan = rollout(ctx.pose, (self.scenario.uavs.max_turn_rad,), self.scenario)
        bad = {1: -1, 2: 2**32, 3: True}.get(ctx.step)
        return plan if bad is None else Plan(plan.turns, plan.positions, bad)
'''


@pytest.fixture
def plugin_dir(tmp_path, monkeypatch):
    d = tmp_path / "plugins"
    d.mkdir()
    (d / "my_circler.py").write_text(PLUGIN, encoding="utf-8")
    monkeypatch.syspath_prepend(str(d))
    yield d
    sys.modules.pop("my_circler", None)


def headings(log: Path) -> dict[int, list[float]]:
    out: dict[int, list[float]] = {}
    for m in iter_messages(log):
        if m.kind == "truth":
            for u in m.json()["uavs"]:
                out.setdefault(u["id"], []).append(u["heading"])
    return out


def assert_circles(log: Path, turn: float) -> None:
    hs = headings(log)
    assert len(hs) == 3
    for seq in hs.values():
        assert len(seq) == STEPS
        for a, b in zip(seq, seq[1:]):
            d = (b - a + math.pi) % (2 * math.pi) - math.pi
            assert d == pytest.approx(turn, abs=1e-9)


@pytest.mark.slow
def test_a_planner_from_outside_setfleet_runs_in_both_executors(plugin_dir, tmp_path):
    sc = api.load_scenario("paper-static", steps=STEPS, **{"planner.kind": "my_circler:Circler"})
    turn = sc.uavs.max_turn_rad
    inproc = api.run(sc, tmp_path / "inproc", executor="inprocess", rrd=False)
    assert inproc.ok
    assert_circles(inproc.log_path, turn)
    env = {**os.environ, "PYTHONPATH": os.pathsep.join([str(plugin_dir), os.environ.get("PYTHONPATH", "")])}
    scen = tmp_path / "circler.toml"
    scen.write_text(sc.to_toml(), encoding="utf-8")
    r = subprocess.run([*SETFLEET, "run", str(scen), "--out", str(tmp_path / "proc"), "--quiet", "--no-rrd"],
                       capture_output=True, text=True, timeout=240, env=env, cwd=tmp_path)
    assert r.returncode == 0, r.stderr
    assert_circles(tmp_path / "proc" / "log.mcap", turn)
    assert differences(tmp_path / "proc" / "log.mcap", inproc.log_path) == []


@pytest.mark.slow
def test_a_planner_in_the_working_folder_needs_no_path(plugin_dir, tmp_path):
    """``setfleet run --planner my_circler:Circler`` from the plugin's folder: the command
    (a console script, whose path does not hold the working folder) and its processes
    find it."""
    env = {k: v for k, v in os.environ.items() if k != "PYTHONPATH"}
    setfleet = str(Path(sys.executable).with_name("setfleet"))
    r = subprocess.run([setfleet, "run", "paper-static", "--planner", "my_circler:Circler", "--steps", str(STEPS),
                        "--out", str(tmp_path / "proc"), "--quiet", "--no-rrd"],
                       capture_output=True, text=True, timeout=240, env=env, cwd=plugin_dir)
    assert r.returncode == 0, r.stderr
    assert_circles(tmp_path / "proc" / "log.mcap", api.load_scenario("paper-static").uavs.max_turn_rad)


@pytest.mark.slow
def test_the_api_runs_over_processes_and_gives_the_series(plugin_dir, tmp_path):
    sc = api.load_scenario("paper-static", steps=STEPS, **{"planner.kind": "lawnmower"})
    res = api.run(sc, tmp_path / "proc", executor="processes", rrd=False)
    assert res.ok and res.summary["executor"] == "processes"
    assert res.log_path.is_file() and res.summary_path.is_file() and res.rrd_path is None
    s = res.series()
    assert len(s["phi"]) == len(s["undetected_area"]) == len(s["detected"]) == STEPS
    assert s["detected"] == sorted(s["detected"])  # D only grows
    assert set(s["phi_uav"]) == {0, 1, 2} and all(len(v) == STEPS and None not in v for v in s["phi_uav"].values())
    # the fleet's Phi_k is the mean of the UAVs'
    for k in range(STEPS):
        assert s["phi"][k] == pytest.approx(sum(v[k] for v in s["phi_uav"].values()) / 3, rel=1e-9)


@pytest.mark.parametrize("kind, says", [
    ("no_such_module_xyz:Planner", "cannot import module 'no_such_module_xyz'"),
    ("my_circler:Missing", "has no 'Missing'"),
    ("my_circler:NotAPlanner", "is not a subclass of"),
    ("no-such-planner", "must be one of"),
])
def test_a_planner_that_cannot_be_built_is_refused_with_exit_2(plugin_dir, tmp_path, kind, says):
    env = {**os.environ, "PYTHONPATH": os.pathsep.join([str(plugin_dir), os.environ.get("PYTHONPATH", "")])}
    r = subprocess.run([*SETFLEET, "run", "paper-static", "--planner", kind, "--steps", "2", "--out",
                        str(tmp_path / "out"), "--quiet", "--executor", "inprocess"],
                       capture_output=True, text=True, timeout=120, env=env, cwd=tmp_path)
    assert r.returncode == 2, r.stderr
    assert "planner.kind" in r.stderr and says in r.stderr
    assert not (tmp_path / "out" / "log.mcap").exists()


def test_the_api_refuses_a_bad_plugin_before_anything_starts(plugin_dir, tmp_path):
    sc = api.load_scenario("paper-static", steps=2, **{"planner.kind": "my_circler:NotAPlanner"})
    with pytest.raises(ScenarioError) as exc:
        api.run(sc, tmp_path / "out")
    assert exc.value.key == "planner.kind"
    assert not (tmp_path / "out" / "log.mcap").exists()


def test_every_error_of_setfleet_has_one_root():
    from setfleet.protocol.messages import ProtocolError
    from setfleet.tools.runlog.reader import ReplayError
    from setfleet.tools.runtime.supervisor import SupervisorError
    from setfleet.tools.viewer.screenshot import ScreenshotError

    for cls, base in ((ScenarioError, ValueError), (ProtocolError, ValueError), (ReplayError, RuntimeError),
                      (SupervisorError, RuntimeError), (ScreenshotError, RuntimeError)):
        assert issubclass(cls, SetfleetError) and issubclass(cls, base)
    with pytest.raises(SetfleetError):
        api.load_scenario("paper-static", steps=-1)


def test_the_example_of_docs_api_runs(tmp_path, monkeypatch):
    """The first code block of docs/api.md, run as written (in a scratch folder)."""
    text = (ROOT / "docs" / "api.md").read_text(encoding="utf-8")
    code = re.findall(r"```python\n(.*?)```", text, re.S)[0]
    monkeypatch.chdir(tmp_path)
    exec(compile(code, "docs/api.md", "exec"), {})
    assert (tmp_path / "runs" / "api-demo" / "log.mcap").is_file()


def held_at(log: Path, step: int) -> bool:
    """Every UAV held its heading into step + 1 and circled on either side."""
    turn = api.load_scenario("paper-static").uavs.max_turn_rad
    for seq in headings(log).values():
        d = [(b - a + math.pi) % (2 * math.pi) - math.pi for a, b in zip(seq, seq[1:])]
        if d[step] != pytest.approx(0.0, abs=1e-9) or any(x != pytest.approx(turn, abs=1e-9) for i, x in enumerate(d) if i != step):
            return False
    return True


def test_a_planner_that_raises_costs_its_uav_a_step_of_guidance_not_the_run(plugin_dir, tmp_path):
    # It used to stall a fleet over Zenoh (the UAV published nothing for the step, and
    # every lockstep peer waited) and to end an in-process run in a traceback.
    sc = api.load_scenario("paper-static", steps=STEPS, **{"planner.kind": "my_circler:Boom"})
    res = api.run(sc, tmp_path / "out", executor="inprocess", rrd=False)
    assert res.ok and res.summary["containment"]["checks"] > 0
    assert res.summary["planner_errors"] == {str(i): {"count": 1, "first": "step 3: RuntimeError: boom at step 3"} for i in range(3)}
    assert held_at(res.log_path, 3)
    nan = api.run(api.load_scenario("paper-static", steps=STEPS, **{"planner.kind": "my_circler:NoTurn"}), tmp_path / "nan",
                  executor="inprocess", rrd=False)
    assert nan.ok and {e["count"] for e in nan.summary["planner_errors"].values()} == {STEPS}
    assert "a plan needs finite turns" in nan.summary["planner_errors"]["0"]["first"]
    assert api.run(api.load_scenario("paper-static", steps=STEPS, **{"planner.kind": "my_circler:Circler"}), tmp_path / "ok",
                   executor="inprocess", rrd=False).summary["planner_errors"] == {}
    # flags an estimate cannot carry (negative, past 32 bits, a bool) are a planner's error too
    flags = api.run(api.load_scenario("paper-static", steps=STEPS, **{"planner.kind": "my_circler:BadFlags"}),
                    tmp_path / "flags", executor="inprocess", rrd=False)
    assert flags.ok and {e["count"] for e in flags.summary["planner_errors"].values()} == {3}
    assert "step 1: ProtocolError: a plan's flags: expected an integer in [0, 4294967295], got -1" == \
        flags.summary["planner_errors"]["0"]["first"]


@pytest.mark.slow
def test_over_zenoh_a_planner_that_raises_is_reported_and_the_run_ends(plugin_dir, tmp_path):
    env = {**os.environ, "PYTHONPATH": os.pathsep.join([str(plugin_dir), os.environ.get("PYTHONPATH", "")])}
    out = tmp_path / "out"
    r = subprocess.run([*SETFLEET, "run", "paper-static", "--planner", "my_circler:Boom", "--steps", str(STEPS), "--out",
                        str(out), "--quiet", "--no-rrd"], capture_output=True, text=True, timeout=240, env=env, cwd=tmp_path)
    assert r.returncode == 1, r.stderr
    assert "uav 1's planner failed at 1 step (first, step 3: RuntimeError: boom at step 3)" in r.stderr
    assert "no progress" not in r.stderr
    assert "RuntimeError: boom at step 3" in (out / "logs" / "uav-1.log").read_text()
    assert held_at(out / "log.mcap", 3)


@pytest.mark.slow
def test_a_uav_that_raises_outside_its_planner_drops_out_and_the_fleet_goes_on(plugin_dir, tmp_path):
    # It used to stay alive without publishing its step: every lockstep peer waited, and
    # the run failed after the supervisor's 30 s. Now it stops, as after a kill.
    env = {**os.environ, "PYTHONPATH": os.pathsep.join([str(plugin_dir), os.environ.get("PYTHONPATH", "")])}
    out = tmp_path / "out"
    r = subprocess.run([*SETFLEET, "run", "paper-static", "--planner", "my_circler:BreaksItsUav", "--steps", "8", "--out",
                        str(out), "--quiet", "--no-rrd"], capture_output=True, text=True, timeout=240, env=env, cwd=tmp_path)
    assert r.returncode == 1, r.stderr
    assert "uav/1 raised and stopped, and the fleet went on without it" in r.stderr and "no progress" not in r.stderr
    s = json.loads((out / "summary.json").read_text())
    assert s["stopped_on_error"] == ["uav/1"] and s["exit_codes"]["uav/1"] == 1
    assert s["containment"]["violations"] == 0 and all(p is not None for p in s["phi"])  # every step, without UAV 1
    assert "RuntimeError: an estimator bug" in (out / "logs" / "uav-1.log").read_text()
    world = (out / "logs" / "world.log").read_text()  # dropped at once, not waited for: it said it left (keys.gone)
    assert "uav/1 stopped on its own error at step 4; stepping on without it" in world and "unreachable for" not in world


@pytest.mark.slow
def test_a_uav_that_raises_in_a_shared_process_drops_out_and_the_others_go_on(plugin_dir, tmp_path):
    # The three UAVs in one process: UAV 1 used to stay in it alive and silent, and the run
    # failed after the supervisor's 30 s without progress. Now it withdraws as if killed.
    env = {**os.environ, "PYTHONPATH": os.pathsep.join([str(plugin_dir), os.environ.get("PYTHONPATH", "")])}
    out = tmp_path / "out"
    r = subprocess.run([*SETFLEET, "run", "paper-static", "--planner", "my_circler:BreaksItsUav", "--steps", "8", "--out",
                        str(out), "--quiet", "--no-rrd", "--uavs-per-process", "3"],
                       capture_output=True, text=True, timeout=240, env=env, cwd=tmp_path)
    assert r.returncode == 1, r.stderr
    assert f"uav/1 raised and stopped, and the fleet went on without it (see {out / 'logs' / 'uavs-0-2.log'})" in r.stderr
    assert "no progress" not in r.stderr
    s = json.loads((out / "summary.json").read_text())
    assert s["stopped_on_error"] == ["uav/1"] and s["exit_codes"]["uavs/0-2"] == 1
    assert s["containment"]["violations"] == 0 and all(p is not None for p in s["phi"])
    fused = {(m.rest, json.loads(m.data)["step"]) for m in iter_messages(out / "log.mcap") if m.kind == "fused"}
    assert {k for r, k in fused if r == "uav/1/fused"} == {0, 1, 2}  # it raised in step 3, before publishing it
    assert all((f"uav/{i}/fused", k) in fused for i in (0, 2) for k in range(8))  # the others flew every step
    assert "RuntimeError: an estimator bug" in (out / "logs" / "uavs-0-2.log").read_text()
    world = (out / "logs" / "world.log").read_text()
    assert "uav/1 stopped on its own error at step 4; stepping on without it" in world and "unreachable for" not in world
