"""``setfleet replay``: recordings from real logs, whole or cut short, served on the
loopback only, and a screenshot taken in a real (headless) Chromium."""

from __future__ import annotations

import os
import shutil
import subprocess
import time
import urllib.parse
import urllib.request
from pathlib import Path

import numpy as np
import pytest
import shapely
from mcap.records import Chunk
from mcap.stream_reader import StreamReader

from setfleet.protocol.messages import Fused
from setfleet.tools.viewer import meshes as MESH
from setfleet.tools.viewer import processes as P
from setfleet.tools.viewer import rerun_map as M
from setfleet.tools.viewer import rrd as RRD
from setfleet.tools.cli import main as setfleet
from setfleet.tools.runtime.inprocess import run_inprocess
from setfleet.tools.runlog.reader import ReplayError, read_log
from setfleet.tools.viewer.screenshot import colour_fraction, decode_png, find_chromium, is_blank, serve_rrd
from setfleet.protocol.scenario import load_scenario, with_overrides
from helpers import per_step_chunks, socket_inodes

STEPS = 15


@pytest.fixture(scope="module")
def log(tmp_path_factory) -> Path:
    out = tmp_path_factory.mktemp("replay")
    sc = with_overrides(load_scenario("paper-static"), **{"planner.kind": "lawnmower", "steps": STEPS})
    run_inprocess(sc, out, "replay-test")
    # Damage comes to a log a recorder was writing, one chunk a step; a finished log is
    # compacted into one chunk.
    return per_step_chunks(out / "log.mcap", out / "per-step.mcap")


def all_messages(path: Path) -> list[tuple[str, int]]:
    return [(rest, msg.step) for rest, msg in read_log(path).messages()]


def rrd_verify(path: Path) -> subprocess.CompletedProcess:
    return subprocess.run([P.rerun_binary(), "rrd", "verify", str(path)], capture_output=True, text=True, timeout=60,
                          env=P.quiet_env())


def test_replay_writes_recording_next_to_the_log(log, tmp_path, capsys):
    copy = tmp_path / "log.mcap"
    shutil.copy(log, copy)
    assert setfleet(["replay", str(copy)]) == 0
    assert f"{STEPS} steps" in capsys.readouterr().out
    rrd = tmp_path / "recording.rrd"
    assert rrd.stat().st_size > 0
    assert rrd_verify(rrd).returncode == 0
    assert RRD.read_rrd(rrd).steps == set(range(STEPS))


def test_replay_save_elsewhere(log, tmp_path):
    out = tmp_path / "sub" / "x.rrd"
    assert setfleet(["replay", str(log), "--save", str(out)]) == 0
    assert out.exists() and not (tmp_path / "recording.rrd").exists()


@pytest.mark.parametrize("fraction", [0.35, 0.6, 0.85])
def test_a_truncated_log_replays_what_is_complete(log, tmp_path, fraction, capsys):
    data = log.read_bytes()
    cut = tmp_path / "log.mcap"
    end = _chunk_spans(log)[-1][1]  # a fraction of the messages, not of the index after them
    cut.write_bytes(data[: int(end * fraction)])
    full = all_messages(log)
    stream = read_log(cut)
    got = [(rest, msg.step) for rest, msg in stream.messages()]
    assert stream.damaged is not None and not stream.complete
    assert 0 < len(got) < len(full)
    assert got == full[: len(got)], "the messages replayed are the log's first ones, in order"

    assert setfleet(["replay", str(cut)]) == 0
    err = capsys.readouterr().err
    assert "damaged" in err
    rrd = tmp_path / "recording.rrd"
    assert rrd_verify(rrd).returncode == 0
    back = RRD.read_rrd(rrd)
    steps = {k for _, k in got}
    assert back.steps == steps
    # every fused set that made it is in the recording, with its area
    for rest, msg in read_log(cut).messages():
        if isinstance(msg, Fused):
            comps = back.at[f"/uav/{msg.uav}/zbar"]
            v = np.asarray(comps["Mesh3D:vertex_positions"][msg.step])
            i = np.asarray(comps["Mesh3D:triangle_indices"][msg.step])
            assert MESH.mesh_area(v, i) == pytest.approx(msg.undetected.area, rel=1e-5)


def _chunk_spans(path: Path) -> list[tuple[int, int]]:
    """(start, end) byte offsets of every Chunk record of an MCAP file."""
    spans = []
    with open(path, "rb") as f:
        reader = StreamReader(f, emit_chunks=True)
        start = f.tell()
        for rec in reader.records:
            end = f.tell()
            if isinstance(rec, Chunk):
                spans.append((start, end))
            start = end
    return spans


def test_a_corrupted_chunk_stops_the_replay_there(log, tmp_path):
    data = bytearray(log.read_bytes())
    spans = _chunk_spans(log)
    assert len(spans) >= 4
    start, end = spans[len(spans) // 2]
    data[(start + end) // 2] ^= 0xFF  # inside the chunk's compressed records
    bad = tmp_path / "log.mcap"
    bad.write_bytes(bytes(data))
    full = all_messages(log)
    stream = read_log(bad)
    got = [(rest, msg.step) for rest, msg in stream.messages()]
    assert stream.damaged is not None
    assert got == full[: len(got)] and len(got) < len(full)


def test_a_log_cut_before_its_scenario_is_refused(log, tmp_path, capsys):
    cut = tmp_path / "log.mcap"
    cut.write_bytes(log.read_bytes()[:40])
    with pytest.raises(ReplayError, match="scenario"):
        read_log(cut)
    assert setfleet(["replay", str(cut)]) == 1
    assert "scenario" in capsys.readouterr().err
    assert not (tmp_path / "recording.rrd").exists()


@pytest.mark.parametrize("args, says", [
    (["--step", "3"], "--step K is the step of a --screenshot"),
    (["--screenshot", "x.png", "--step", "-1"], "--step K is the step of a --screenshot, K >= 0"),
    (["--screenshot", "x.png", "--step", str(STEPS)], f"--step {STEPS}: the log holds steps 0..{STEPS - 1}"),
])
def test_a_step_the_log_does_not_hold_is_refused_before_any_screenshot(log, tmp_path, capsys, args, says):
    # A step past the log's end gave the picture of the last one, under the name asked.
    assert setfleet(["replay", str(log), "--save", str(tmp_path / "x.rrd"), *[str(tmp_path / a) if a.endswith(".png") else a
                                                                              for a in args]]) == 2
    assert says in capsys.readouterr().err and not (tmp_path / "x.png").exists()


def test_not_an_mcap_file_is_refused(tmp_path):
    junk = tmp_path / "log.mcap"
    junk.write_bytes(b"not a log at all" * 10)
    with pytest.raises(ReplayError):
        read_log(junk)


def _listening(pid: int) -> list[tuple[str, int]]:
    """(address, port) of every TCP socket that process ``pid`` listens on."""
    inodes = socket_inodes(pid)
    out = []
    for table, v6 in (("/proc/net/tcp", False), ("/proc/net/tcp6", True)):
        try:
            lines = Path(table).read_text().splitlines()[1:]
        except OSError:
            continue
        for line in lines:
            f = line.split()
            if f[3] != "0A" or f[9] not in inodes:  # 0A: LISTEN
                continue
            host, port = f[1].split(":")
            if v6:
                addr = "::1" if host == "00000000000000000000000001000000" else host
            else:
                addr = ".".join(str(int(host[i:i + 2], 16)) for i in (6, 4, 2, 0))
            out.append((addr, int(port, 16)))
    return out


def test_the_web_viewer_and_the_recording_are_served_on_the_loopback_only(log, tmp_path):
    rrd = tmp_path / "recording.rrd"
    M.log_to_rrd(log, rrd)
    with serve_rrd(rrd) as served:
        page = urllib.parse.urlsplit(served.web_url)
        assert page.hostname == "127.0.0.1"
        assert urllib.parse.urlsplit(served.rrd_url).hostname == "127.0.0.1"
        # serve_rrd returns once the viewer's web page answers: its sockets are open.
        socks = _listening(served.process.pid)
        assert socks, "the viewer listens somewhere"
        assert all(addr in ("127.0.0.1", "::1") for addr, _ in socks), socks
        assert page.port in {p for _, p in socks}
        rrd_port = urllib.parse.urlsplit(served.rrd_url).port
        assert [a for a, p in _listening(os.getpid()) if p == rrd_port] == ["127.0.0.1"]
        with urllib.request.urlopen(served.rrd_url, timeout=10) as r:
            assert r.read() == rrd.read_bytes()
    assert served.process.poll() is not None, "the viewer is stopped on exit"


@pytest.mark.skipif(find_chromium() is None, reason="Chromium is not installed (apt-get install chromium): "
                                                    "the screenshot test needs a real browser")
def test_screenshot_shows_the_map(log, tmp_path):
    png = tmp_path / "shot.png"
    copy = tmp_path / "log.mcap"
    shutil.copy(log, copy)
    t0 = time.monotonic()
    assert setfleet(["replay", str(copy), "--screenshot", str(png), "--size", "1200x800", "--timeout", "150"]) == 0
    took = time.monotonic() - t0
    img = decode_png(png.read_bytes())
    assert img.shape == (800, 1200, 3)
    assert not is_blank(img)
    zbar = colour_fraction(img, M.ZBAR, 12)
    building = colour_fraction(img, M.BUILDING, 12)
    assert zbar > 0.05, f"Zbar's amber covers {zbar:.1%} of the page"
    assert building > 0.01, f"the buildings' slate covers {building:.1%} of the page"
    # Both are drawn to the same scales (the map, the 3D view): their pixels are in the
    # ratio of their areas at the last step.
    sets = [msg for _, msg in read_log(log).messages() if isinstance(msg, Fused) and msg.step == STEPS - 1]
    expected = shapely.intersection_all([f.undetected for f in sets]).area / sum(
        o.footprint.area for o in load_scenario("paper-static").obstacles)
    assert 0.7 * expected < zbar / building < 1.4 * expected, (zbar / building, expected)
    print(f"screenshot in {took:.1f} s: Zbar {zbar:.1%}, buildings {building:.1%}")
