"""What the host gives the bench: the speed of one core, and how many cores at once.

This machine is shared. The same code runs up to twice as slowly at times (:func:`calibrate`
tells a slow host from slow code: 0.08-0.09 s on a quiet host, 0.14-0.20 s during one
bench of 25 Dec), and a fleet over Zenoh, which spreads over every core, also depends
on how many of them the host delivers while all are busy (:func:`cores_delivered`):
one reading of 25 Dec had two copies of the calibration side by side take 0.082-0.089
and 0.103-0.125 s where one alone took 0.082-0.089 (about 1.7 cores), the bench of
that afternoon 1.63-2.05. A fleet bound by CPU runs at most that many times its speed
on one core. Both use none of setfleet's code, so a change to setfleet never changes them.
"""

from __future__ import annotations

import json
import multiprocessing
import os
import statistics
import time


def _workload(rounds: int) -> None:
    import numpy as np
    import shapely
    from shapely import affinity

    rng = np.random.default_rng(0)
    a = shapely.MultiPoint(rng.uniform(0, 1000, (300, 2))).buffer(30.0, quad_segs=8)
    b = affinity.translate(a, 7.0, 3.0)
    payload = {"coordinates": np.round(rng.uniform(0, 1000, (2000, 2)), 3).tolist()}
    for _ in range(rounds):
        a.intersection(b)
        json.loads(json.dumps(payload))


def calibrate(rounds: int = 12, repeats: int = 5) -> float:
    """CPU seconds of a fixed workload (overlays of two fixed sets, JSON of a fixed
    payload), the median of ``repeats`` timings (about 0.12 s each)."""
    times = []
    for _ in range(repeats):
        t = time.process_time()
        _workload(rounds)
        times.append(time.process_time() - t)
    return statistics.median(times)


def _worker(orders, done) -> None:
    _workload(1)  # imports and first-call costs, before any clock
    done.put(None)
    while (rounds := orders.get()) is not None:
        t = time.perf_counter()
        _workload(rounds)
        done.put(time.perf_counter() - t)


def cores_delivered(n: int | None = None, rounds: int = 24, repeats: int = 3) -> float:
    """How many cores n busy processes get at once (default: one per CPU): n x the wall
    time of the workload in one process alone, over the mean wall time of the same
    workload in n processes started together; the median of ``repeats``. n on an idle
    host with n real cores; less where cores are hyperthreads or another tenant's.
    Wall time, not CPU time: a core taken away shows in the first, not always in the
    second."""
    n = n or os.cpu_count() or 1
    ctx = multiprocessing.get_context("spawn")  # no fork of a process that may hold Zenoh threads
    workers = [(ctx.Queue(), ctx.Queue()) for _ in range(n)]
    procs = [ctx.Process(target=_worker, args=w, daemon=True) for w in workers]
    for p in procs:
        p.start()
    try:
        for _, done in workers:
            done.get(timeout=120)  # every worker ready

        def run(k: int) -> list[float]:  # the workload in the first k workers at once
            for orders, _ in workers[:k]:
                orders.put(rounds)
            return [done.get(timeout=120) for _, done in workers[:k]]

        out = []
        for _ in range(repeats):
            (alone,) = run(1)
            out.append(n * alone / statistics.fmean(run(n)))
        return statistics.median(out)
    finally:
        for orders, _ in workers:
            orders.put(None)
        for p in procs:
            p.join(timeout=10)
