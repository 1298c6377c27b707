"""A process's peak memory in its stats file is its own, not that of the process that spawned it."""

from __future__ import annotations

import json
import subprocess
import sys

import pytest

CHILD = ("import json, resource; from setfleet.protocol.node_main import peak_rss_mb; "
         "print(json.dumps([peak_rss_mb(), resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024]))")


def test_a_spawned_process_reports_its_own_peak_not_its_parents():
    big = bytearray(400 * 1024 * 1024)  # the parent holds 400 MB, touched
    big[::4096] = b"\x01" * len(big[::4096])
    out = subprocess.run([sys.executable, "-c", CHILD], capture_output=True, text=True, check=True, timeout=60)
    own, maxrss = json.loads(out.stdout)
    del big
    if maxrss < 400:
        pytest.skip(f"this kernel does not carry ru_maxrss over exec ({maxrss:.0f} MB): nothing to tell apart")
    assert 0 < own < 200, (own, maxrss)
