"""A fleet over hosts on loopback: a Zenoh router per host, and real transport faults
through a TCP fault proxy on the uplink of one host (tools/bench/network.py)."""

from __future__ import annotations

import json
import os
import signal
import subprocess
import time
from pathlib import Path

import pytest
import zenoh

from setfleet.protocol.net import LOOPBACK
from setfleet.tools.bench.network import ROWS, Served, hosts_file, reference, run_row
from setfleet.tools.bench.proxy import FaultProxy
from setfleet.tools.runlog.logdiff import differences
from helpers import SETFLEET, free_port, run, scenario_file, socket_inodes, summary, wait_gone

pytestmark = pytest.mark.slow  # real fleets of processes

STEPS, AT = 20, 6


def _tcp_peers(pid: int) -> set[int]:
    """The remote ports of a process's established TCP connections on 127.0.0.1."""
    inodes = socket_inodes(pid)
    ports = set()
    for line in Path(f"/proc/{pid}/net/tcp").read_text().splitlines()[1:]:
        f = line.split()
        if f[3] == "01" and f[9] in inodes:  # ESTABLISHED
            ports.add(int(f[2].split(":")[1], 16))
    return ports


def _client(port: int) -> zenoh.Config:
    conf = zenoh.Config()
    conf.insert_json5("mode", '"client"')
    conf.insert_json5("scouting/multicast/enabled", "false")
    conf.insert_json5("connect/endpoints", json.dumps([f"tcp/{LOOPBACK}:{port}"]))
    conf.insert_json5("connect/timeout_ms", "-1")
    # The ground router comes up with the run, which may take only a few seconds: retry
    # often, or the run can be over before this observer is connected.
    conf.insert_json5("connect/retry", '{"period_init_ms": 50, "period_max_ms": 200, "period_increase_factor": 2}')
    return conf


def test_three_hosts_each_behind_its_router_give_the_in_process_log(tmp_path):
    steps = 60
    sc = scenario_file(tmp_path, "paper-moving", steps=steps)
    ports = [free_port() for _ in range(3)]
    hosts = tmp_path / "hosts.toml"
    hosts.write_text("".join(f'[[host]]\nname = "h{n}"\nrouter = "tcp/127.0.0.1:{p}"\nuavs = {uavs}\n\n'
                             for n, (p, uavs) in enumerate(zip(ports, ([], [0, 2], [1])))))
    out, run_id = tmp_path / "run", f"hosts-{os.getpid()}"
    p = subprocess.Popen(SETFLEET + ["run", str(sc), "--out", str(out), "--quiet", "--no-rrd", "--hosts", str(hosts),
                                     "--run-id", run_id], stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    with zenoh.open(_client(ports[0])) as session:
        assert Served(session, run_id).wait_step(3, p, 120), p.communicate()[1]
        pids = json.loads((out / "pids.json").read_text())
        where = {"world": 0, "recorder": 0, "uav/0": 1, "uav/2": 1, "uav/1": 2}
        for name, h in where.items():
            # A process's only link is to its host's router.
            assert _tcp_peers(pids[name]) == {ports[h]}, name
        for h in (1, 2):
            assert ports[0] in _tcp_peers(pids[f"router/h{h}"])  # the routers are linked to the ground's
        _, err = p.communicate(timeout=120)
    assert p.returncode == 0, err
    s = summary(out)
    assert s["containment"]["violations"] == 0 and s["messages_recorded"] == s["messages_published"] == steps * 13
    assert all(rc == 0 for rc in s["exit_codes"].values()) and "router/h2" in s["exit_codes"]
    r = run(["run", str(sc), "--out", str(tmp_path / "inproc"), "--quiet", "--no-rrd", "--executor", "inprocess"])
    assert r.returncode == 0, r.stderr
    assert differences(out / "log.mcap", tmp_path / "inproc" / "log.mcap") == []


def test_hosts_n_lays_out_one_router_per_host(tmp_path):
    sc = scenario_file(tmp_path, steps=8)
    r = run(["run", str(sc), "--out", str(tmp_path / "run"), "--quiet", "--no-rrd", "--hosts", "4"])
    assert r.returncode == 0, r.stderr
    s = summary(tmp_path / "run")
    assert {k for k in s["exit_codes"] if k.startswith("router/")} == {f"router/host{h}" for h in range(4)}
    assert s["messages_recorded"] == 8 * 13 and s["containment"]["violations"] == 0


@pytest.mark.parametrize("args, message", [
    (["--hosts", "0"], "at least 1 host"),
    (["--hosts", "5"], "at most 4"),
    (["--hosts", "2", "--executor", "inprocess"], "executor='processes'"),
    (["--hosts", "2", "--connect", "tcp/127.0.0.1:7447"], "no listen, connect or mode"),
    (["--router-restarts", "2"], "needs --hosts"),
    (["--hosts", "missing.toml"], "cannot read it"),
])
def test_bad_hosts_are_refused_before_anything_starts(tmp_path, args, message):
    r = run(["run", "paper-static", "--out", str(tmp_path / "run"), "--quiet", *args], timeout=60)
    assert r.returncode == 2 and message in r.stderr, r.stderr
    assert not (tmp_path / "run" / "pids.json").exists()


@pytest.mark.parametrize("text, message", [
    ('[[host]]\nname = "g"\nrouter = "tcp/127.0.0.1:1"\nuavs = [0, 1]\n', "uav 2 is on no host"),
    ('[[host]]\nrouter = "tcp/127.0.0.1:1"\nuavs = [0, 1, 2, 2]\n', "uav 2 is already on host"),
    ('[[host]]\nrouter = "127.0.0.1:1"\n', "router must be a Zenoh endpoint"),
    ('[[host]]\nrouter = "tcp/127.0.0.1:1"\nuavs = [0, 1, 2]\nport = 3\n', "unknown key 'port'"),
    ('[[host]]\nrouter = "tcp/127.0.0.1:1"\nuavs = [0, 1, 7]\n', "uav 7 is not in the scenario"),
])
def test_a_bad_hosts_file_names_the_host_and_key(tmp_path, text, message):
    (tmp_path / "hosts.toml").write_text(text)
    r = run(["run", "paper-static", "--out", str(tmp_path / "run"), "--quiet", "--hosts", str(tmp_path / "hosts.toml")], timeout=60)
    assert r.returncode == 2 and message in r.stderr, r.stderr


@pytest.fixture(scope="module")
def reference_log(tmp_path_factory):
    d = tmp_path_factory.mktemp("netref")
    sc = scenario_file(d, "paper-moving", steps=STEPS)
    return reference(sc, d / "inproc")


@pytest.mark.parametrize("row", ROWS, ids=[r.name for r in ROWS])
def test_network_row(row, tmp_path, reference_log):
    res = run_row(row, tmp_path, reference_log, "paper-moving", STEPS, AT, "lawnmower", timeout=240)
    assert res.violations == 0 and res.checks > 0
    if row.realtime:
        # Deadlines, not barriers: the world steps on, UAV 1's sets come late and are
        # fused stale, and nothing is ever wrong.
        assert res.exit == "ok", res.exit
        assert res.steps_completed == STEPS
    elif row.expect_ok:
        # Slower, never lossy, whatever the link does and for as long as it comes back
        # (a stall past the lease and a router restarted included): lockstep waits, what
        # was in flight is recovered, and the log is the in-process one.
        assert res.exit == "ok", res.exit
        assert res.lost_on_wire == 0 and res.lost_from_log == 0 and res.steps_completed == STEPS
        assert res.same_log
        if row.kind == "stall":
            assert res.recovery_s is not None and res.recovery_s >= 0.8 * row.value
        elif row.kind in ("reset", "router-kill"):
            assert res.recovery_s is not None
    else:
        assert "host air" in res.exit and "is lost" in res.exit, res.exit
        assert res.stop_s is not None and res.stop_s < 60  # bounded: the lease, the UAV's wait, HOST_DOWN_S


def test_every_process_exits_within_3_s_on_a_dead_link(tmp_path):
    sc = scenario_file(tmp_path, "paper-moving", steps=400)
    ground, air = free_port(), free_port()
    proxy = FaultProxy((LOOPBACK, ground)).start()
    out, run_id = tmp_path / "run", f"dead-{os.getpid()}"
    p = subprocess.Popen(SETFLEET + ["run", str(sc), "--out", str(out), "--quiet", "--no-rrd", "--run-id", run_id,
                                     "--hosts", str(hosts_file(tmp_path / "hosts.toml", ground, air, proxy.endpoint))],
                         stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    try:
        with zenoh.open(_client(ground)) as session:
            assert Served(session, run_id).wait_step(AT, p, 120)
            proxy.stall(None)  # the air host's uplink is dead from now on
            time.sleep(1.5)
            pids = json.loads((out / "pids.json").read_text())
            for name in ("uav/1", "uav/0"):  # behind the dead link, and on the ground
                t = time.monotonic()
                os.kill(pids[name], signal.SIGINT)
                assert not wait_gone([pids[name]], timeout=10), f"{name} still running"
                assert time.monotonic() - t < 3.0, f"{name} took {time.monotonic() - t:.1f} s to exit"
            t = time.monotonic()
            p.send_signal(signal.SIGINT)
            p.communicate(timeout=30)
            assert time.monotonic() - t < 15.0
        assert not wait_gone(json.loads((out / "pids.json").read_text()).values(), timeout=5)
    finally:
        if p.poll() is None:
            p.kill()
        proxy.close()
