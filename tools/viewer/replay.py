"""``setfleet replay LOG.mcap``: the run as a Rerun recording, a viewer, or a picture.

The recording is made from the log's messages alone, through the same mapping the
recorder uses live (:mod:`setfleet.tools.viewer.rerun_map`). The log is read as a stream, record after
record, with chunk CRCs checked, so a log cut short by a crash or a partial copy
replays up to the damage: what is complete is replayed, and the damage is reported.

Everything served listens on 127.0.0.1 only: ``--web`` and ``--screenshot`` run the
viewer binary of rerun-sdk with ``--bind 127.0.0.1`` (the SDK's ``serve_web_viewer``
has no bind address and listens on all interfaces), and ``--spawn`` starts the native
viewer the same way.
"""

from __future__ import annotations

import argparse
import sys
import tempfile
import time
from pathlib import Path

from setfleet.tools.runlog.reader import LogStream, ReplayError, read_log  # noqa: F401 - the replay API
from setfleet.tools.viewer import rerun_map as M
from setfleet.tools.viewer.screenshot import ScreenshotError, capture, colour_fraction, find_chromium, serve_rrd


# --- the command -------------------------------------------------------------------

def add_parser(subparsers) -> argparse.ArgumentParser:
    p = subparsers.add_parser(
        "replay", help="a log.mcap as a Rerun recording: save it, view it, or take a screenshot",
        description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    p.add_argument("log", help="a log.mcap (one cut short replays up to the damage)")
    p.add_argument("--save", metavar="OUT.rrd", help="where to write the recording (default: recording.rrd next to the log)")
    p.add_argument("--step", type=int, metavar="K", help="with --screenshot: the picture of step K (default: the last)")
    p.add_argument("--spawn", action="store_true", help="open the recording in the native Rerun viewer")
    p.add_argument("--web", action="store_true", help="serve the Rerun web viewer and the recording on 127.0.0.1")
    p.add_argument("--web-port", type=int, default=9090, help="port of the web viewer (--web)")
    p.add_argument("--screenshot", metavar="OUT.png",
                   help="render the recording in headless Chromium (Rerun web viewer) and save a PNG")
    p.add_argument("--size", default="1600x1000", metavar="WxH", help="screenshot size in pixels")
    p.add_argument("--timeout", type=float, default=120.0, help="seconds to wait for the viewer to draw the map")
    p.set_defaults(func=cmd_replay)
    return p


def cmd_replay(args) -> int:
    log = Path(args.log)
    if args.step is not None and (args.step < 0 or not args.screenshot):
        print("setfleet replay: --step K is the step of a --screenshot, K >= 0", file=sys.stderr)
        return 2
    rrd = Path(args.save) if args.save else log.parent / "recording.rrd"
    t0 = time.perf_counter()
    try:
        res = _to_rrd(log, rrd)
    except ReplayError as exc:
        print(f"setfleet replay: {exc}", file=sys.stderr)
        return 1
    wall = time.perf_counter() - t0
    print(f"wrote {rrd}: {res.messages} messages, {res.steps} steps"
          + (f" (0..{res.last_step})" if res.last_step is not None else "") + f" in {wall:.1f} s")
    if res.damaged:
        print(f"setfleet replay: the log is damaged; replayed what precedes the damage ({res.damaged})", file=sys.stderr)
    if res.skipped:
        print(f"setfleet replay: left out {res.skipped} messages that did not decode", file=sys.stderr)
    if args.screenshot:
        if args.step is not None and (res.last_step is None or args.step > res.last_step):
            print(f"setfleet replay: --step {args.step}: the log holds "
                  + (f"steps 0..{res.last_step}" if res.last_step is not None else "no step"), file=sys.stderr)
            return 2
        if find_chromium() is None:
            print("setfleet replay: --screenshot needs Chromium (apt-get install chromium, or set $CHROMIUM)", file=sys.stderr)
            return 1
        try:
            w, h = (int(v) for v in args.size.lower().split("x"))
            if args.step is None:
                screenshot(rrd, args.screenshot, width=w, height=h, timeout=args.timeout)
            else:  # the viewer shows the last step it has: give it steps 0..K only
                with tempfile.TemporaryDirectory(prefix="setfleet-replay-") as d:
                    part = Path(d) / f"step{args.step}.rrd"
                    _to_rrd(log, part, args.step)
                    screenshot(part, args.screenshot, width=w, height=h, timeout=args.timeout)
        except (ScreenshotError, ValueError) as exc:
            print(f"setfleet replay: screenshot: {exc}", file=sys.stderr)
            return 1
        print(f"wrote {args.screenshot}")
    if args.spawn:
        proc, url = M.spawn_viewer(rrd=rrd)
        print(f"native viewer started (pid {proc.pid}), listening on {url}")
    if args.web:
        return _serve_web(rrd, args.web_port)
    return 0


def _to_rrd(log: Path, rrd: Path, max_step: int | None = None) -> "M.ReplayResult":
    """:func:`log_to_rrd` with a bar of its steps on a terminal (a 24-UAV log of 1000
    steps takes minutes)."""
    from tqdm import tqdm

    try:
        steps = read_log(log).scenario.steps
    except ReplayError:
        steps = None  # log_to_rrd says why
    if steps is not None and max_step is not None:
        steps = min(steps, max_step + 1)
    with tqdm(total=steps, desc="recording.rrd", unit="step", disable=None, leave=False) as bar:
        return M.log_to_rrd(log, rrd, max_step=max_step, on_step=lambda k: bar.update(max(0, k + 1 - bar.n)))


def map_ready(img) -> bool:
    """The viewer has drawn the map: the buildings' slate covers a part of the page.

    (Zbar's amber may be all but gone late in a run, so it is not waited for; that the
    viewer has taken in every step is the job of :func:`setfleet.tools.viewer.screenshot.capture`,
    which waits for the picture to stand still.)
    """

    return colour_fraction(img, M.BUILDING, 12) > 0.005


def screenshot(rrd: str | Path, out: str | Path, *, width: int = 1600, height: int = 1000, timeout: float = 120.0) -> bytes:
    """Serve ``rrd`` on 127.0.0.1, open it in headless Chromium, wait for the map, save ``out``."""

    with serve_rrd(rrd) as served:
        return capture(served.viewer_url(), out, ready=map_ready, timeout=timeout, width=width, height=height)


def _serve_web(rrd: Path, port: int) -> int:
    import signal


    def stop(signum, frame):  # SIGTERM as Ctrl-C: the viewer is stopped on the way out
        raise KeyboardInterrupt

    signal.signal(signal.SIGTERM, stop)
    with serve_rrd(rrd, web_port=port) as served:
        print(f"Rerun web viewer on {served.viewer_url()} (127.0.0.1 only); Ctrl-C to stop")
        try:
            served.process.wait()
        except KeyboardInterrupt:
            pass
    return 0
