r"""The research bench of the guidance (``setfleet bench quality``, issue 11 item 3).

This module is its command line; the runs, the bounds and the criterion grid are in
:mod:`setfleet.tools.bench.quality_runs`, the tables and targets in
:mod:`setfleet.tools.bench.quality_report`, the plots in :mod:`setfleet.tools.bench.quality_plots`.

Every planner, on many seeds, on the paper's scenarios and on generated towns, each
figure printed beside the limit it is measured against, as a ratio.

Runs
    Each (scenario, planner, seed) runs on the deterministic in-process executor
    (:func:`setfleet.tools.runtime.inprocess.run_inprocess`) and its log is audited
    (:func:`setfleet.tools.runlog.audit.audit`). The audit gives the fleet's Phi_k and mean Zbar area;
    the largest Zbar over the UAVs, the trajectories and the snapshots come from the
    recorder's tap, i.e. from the very messages written to the log (fused sets and
    ``world/truth``), so nothing is read from outside the log's content.

Scenarios (``--scenarios``)
    ``paper-static`` (``--static-steps``, 150), ``paper-moving`` (300 steps: the issue
    measures steps 100-300), ``paper-moving-4`` and ``bare-square`` (400), the comms
    variants of paper-moving ``paper-moving-ring300`` (``comms.graph = "ring"``,
    ``comms.range_m = 300``) and ``paper-moving-drop40`` (``faults.drop_probability =
    0.4``), 300 steps, the same two of bare-square ``bare-square-ring300`` and
    ``bare-square-drop40``, 400 steps, and ``--towns N`` towns of :mod:`setfleet.tools.bench.towns`:
    ``town-s1..N`` (static, ``--static-steps``) and ``town-m1..N`` (moving at 3-5 m/s,
    300 steps). Any built-in or town can also be named under a fault, to sweep one:
    ``<name>-drop<P>`` drops P % of the links (0-100), ``<name>-ring<R>`` makes the graph
    a ring whose links reach R m (``bare-square-drop30``, ``town-m6-drop40``,
    ``paper-moving-4-ring250``); they run the base's steps and seeds, and the default set
    stays the one above. ``--steps`` overrides every run's length.

Seeds (``--seeds``, 10)
    Seed 1 is the scenario as shipped (or the town as generated). Seeds 2..N also draw
    the targets' positions from the seed: a built-in's explicit positions are dropped
    from its document, so they are drawn uniformly in free space; a town redraws its
    targets with its own rules (against walls, in alleys, uniform), keeping the town.
    ``--keep-positions`` varies only the seed (noise and motion).

Planners (``--planners``)
    The kinds of ``setfleet.protocol.scenario.PLANNERS``. While the registry has no ``mpc-paper``,
    the bench adds two pseudo-planners made from the MPC: ``mpc-paper`` (criterion
    ``paper``, eq 21) and ``mpc-dmax`` (the paper's d_max exploration term, set through
    ``agents.planners.mpc.EXPLORE`` in the worker); once the registry has a real
    ``mpc-paper``, these go and the registry's kinds are run as they are. The plots and
    the targets are for ``--focus`` (default: the default planner, the kind a scenario
    without ``planner.kind`` gets, else the first selected).

Figures (medians over seeds; ``(n/m)``: reached in n of the m seeds; a run that never
reached a figure counts as later than every run that did, shown ``>N``)
    - ``detect``: first step at which every target is in some UAV's D; its ratio is to
      the coverage bound (the time to see everything once, not a lower bound on
      detection: a target may sit under a UAV's start);
    - ``Zbar<=1%``: first step at which the fleet-mean Zbar is at most 1 % of its
      initial area (the free area), beside the **coverage bound** free area / (UAVs x
      speed x swath x period), swath = the footprint's width across track
      (:meth:`setfleet.world.sensor.Camera.swath_m`);
    - ``empty``: the step from which Zbar is empty on *every* UAV to the end of the
      run: the largest fused Zbar area over the UAVs at most ``EMPTY_M2`` = 1 m^2 at
      that step and every later one. The outer approximations leave slivers (the field
      of view is eroded by 1 mm, so even a footprint over the whole area leaves a
      1 mm band along its edges) and a sliver of moving targets grows back by v_t per
      step: a fleet that does not keep it down has not cleared the area, so a dip
      below 1 m^2 that grows back does not count (``zbar_below`` in bench.json is the
      first dip). ``=0`` is the first step at which every UAV's Zbar is the empty set
      itself, the proof that no target is left undetected. Beside them the **rate bound**
      :math:`T \ge \int_0^A da / (S - v_t\,l(a))`, S = N v w, l(a) = min(sqrt(pi a'),
      Lcut), a' = min(a, A - a), A the free area, Lcut the shorter side of the area:
      clearing a disk-shaped front from a corner, and the front cannot be longer than
      the shortest cut of the area. With S <= v_t Lcut it is ``infeasible`` (no fleet
      can clear the area). With static targets it is the coverage bound. It ignores
      the buildings (they shorten real fronts, since walls do not regrow, so on a town
      it is not a strict bound);
    - ``Phi 1/3``: time mean of the fleet's Phi_k (eq 5, mean over the UAVs) over the
      last third of the run, with its ratio to the lawnmower's in the same scenario;
      ``Phi 100-300`` the same over steps 100 to 299 (runs of 300 steps or more), and
      ``Phi last100`` over the last 100 steps;
    - ``cleared``: the cleared area the fleet holds, free area minus the fleet-mean
      Zbar, time-mean over the last 100 steps (the run's whole second half if shorter),
      beside the issue's sustainable-front estimate for a simple sweep: a front of
      S / (2 v_t) metres closes a corner quarter-disk of (S / (2 v_t))^2 / pi m^2
      (45,000 m^2 for 3 UAVs at 5 m/s), the whole free area when that front reaches
      Lcut;
    - ``viol``: containment violations and contract breaches from the audit (must be 0);
    - a third table, once per moving scenario: the **widest straight front**, the
      longest free length (the line less the buildings) of a line across the area that
      a sweep along x or along y must cross, for the better of the two
      (:func:`setfleet.tools.bench.quality_bounds.widest_front`), against the S / (2 v_t)
      metres a simple sweep holds. Where the front is longer, no sweep whose front
      stays straight empties Zbar, however its loops are tuned; a front bent round the
      buildings may still (paper-moving-4: 500 m straight, 323-401 m bent round its
      rows, docs/quality/README.md).

Planner speed
    Every ``plan`` call of every run is timed, wall clock and the thread's CPU time
    (which other processes on the machine disturb less), by wrapping the ``plan`` of
    the class that :func:`setfleet.agents.planners.make_planner` makes for the scenario (an
    inner ``plan`` a subclass calls through ``super()`` is not counted twice). The
    speed table gives, per planner, the median and p99 per UAV step over the runs of
    paper-static and paper-moving (paper scale). With ``--jobs 2`` two runs share the
    machine: CPU time is the figure to trust.

Outer approximations (issue 11: "our own outer approximations count against the fleet")
    On the focus planner's seed-1 run of each moving scenario, every 10th fused Zbar of
    UAV 0 is grown once as the estimator grows it and exactly
    (:func:`setfleet.tools.bench.quality_runs.approximation_overhead`):
    the disk polygon's factor, what the outer simplification past the vertex cap adds,
    and the speed at which the front then effectively regrows (v_t times their sum).

Targets
    Each target of issue 11 with the measured value and ``met`` / ``NOT met`` (measured,
    never asserted in tests), for the default planner.

Plots (PNG, matplotlib's Agg backend) in ``--out`` (and ``docs/quality/`` with
``--docs``): ``snapshots-static.png`` (Fig. 3: UAV 0's fused Zbar at a few steps),
``snapshots-moving.png`` (Fig. 5), ``snapshots-bare.png``, ``trajectories-static.png``
(Fig. 4), ``trajectories-moving.png`` (Fig. 6), ``phi.png`` (Fig. 7: Phi_k and the
largest Zbar, median over seeds, every planner, the bounds drawn in) and
``criterion.png`` (Fig. 2: the MPC's predicted criterion over the heading sequences of
UAVs 0 and 1 at a step of paper-static, UAV 2 held at its choice). ``bench.json`` holds
the rows, the bounds, the speed, the targets and every run's figures.
"""

from __future__ import annotations

import argparse
import json
import math
import os
import shutil
import time
from concurrent.futures import ProcessPoolExecutor, as_completed
from dataclasses import fields
from pathlib import Path

from setfleet.tools.bench import at_least
from setfleet.tools.bench.quality_plots import plots
from setfleet.tools.bench.quality_report import grid, speed_rows, speed_text, summarise, table, targets, targets_text
from setfleet.tools.bench.quality_runs import (APPROX_EVERY, CRITERION_STEP, EMPTY_M2, SCENARIOS, SEEDS, STATIC_STEPS,
                                               TOWNS, RunResult, criterion_grid, default_planner, figure_planner,
                                               known_scenario, planner_kinds, run_task, town_names)


def _clean(obj):
    """JSON without NaN or infinities (None instead), tuples as lists."""
    if isinstance(obj, float):
        return obj if math.isfinite(obj) else None
    if isinstance(obj, dict):
        return {str(k): _clean(v) for k, v in obj.items()}
    if isinstance(obj, (list, tuple)):
        return [_clean(v) for v in obj]
    return obj


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("--seeds", type=at_least(1), help=f"seeds per scenario and planner (default {SEEDS}; --quick: 1)")
    p.add_argument("--towns", type=at_least(0),
                   help=f"generated towns: N static and N moving (default {TOWNS}; --quick: 0)")
    p.add_argument("--out", default="runs/bench-quality", help="folder for plots and bench.json")
    p.add_argument("--docs", action="store_true", help="also copy the plots into docs/quality/")
    p.add_argument("--quick", action="store_true",
                   help="a small run: 1 seed, 30 steps, no towns, the default planner, mpc and the lawnmower")
    p.add_argument("--scenarios", help=f"comma-separated subset of {','.join(SCENARIOS)}, town-sN, town-mN; "
                   "also any of them under a fault: <name>-dropP (P %% of the links dropped), <name>-ringR (a ring of range R m)")
    p.add_argument("--planners", help="comma-separated subset of the planners (default: every one)")
    p.add_argument("--steps", type=at_least(1), help="steps of every run (default: per scenario, see the module doc)")
    p.add_argument("--static-steps", type=at_least(1), default=STATIC_STEPS, help=f"steps of static runs (default {STATIC_STEPS})")
    p.add_argument("--keep-positions", action="store_true", help="seeds > 1 keep the scenario's target positions")
    p.add_argument("--jobs", type=at_least(1), default=min(2, os.cpu_count() or 1), help="parallel runs (processes)")
    p.add_argument("--focus", metavar="PLANNER",
                   help="the planner of the plots and the targets (default: the default planner, else the first)")
    p.add_argument("--no-criterion", action="store_true", help="skip the criterion figure (Fig. 2)")
    p.add_argument("--no-plots", action="store_true")


def main(args) -> int:
    from tqdm import tqdm

    kinds = planner_kinds()
    seeds, steps, towns = args.seeds, args.steps, args.towns
    plan = tuple(args.planners.split(",")) if args.planners else kinds
    if args.quick:
        seeds, steps, towns = seeds or 1, steps or 30, towns or 0
        if not args.planners:
            plan = tuple(dict.fromkeys(p for p in (default_planner(), "mpc", "lawnmower") if p in kinds))
    seeds, towns = seeds or SEEDS, TOWNS if towns is None else towns
    scen = tuple(args.scenarios.split(",")) if args.scenarios else (*SCENARIOS, *town_names(towns))
    for s in scen:
        if not known_scenario(s):
            print(f"setfleet bench quality: unknown scenario {s!r} (known: {', '.join(SCENARIOS)}, town-sN, town-mN, "
                  "<name>-dropP with P in 0-100, <name>-ringR)")
            return 2
    for p in plan:
        if p not in kinds:
            print(f"setfleet bench quality: unknown planner {p!r} (known: {', '.join(kinds)})")
            return 2
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    fig_planner = args.focus or figure_planner(plan)
    if fig_planner not in plan:
        print(f"setfleet bench quality: --focus {fig_planner!r} is not among the planners run ({', '.join(plan)})")
        return 2
    # Import what the runs use before any worker starts: forked workers share it.
    import setfleet.agents.planners.mpc  # noqa: F401
    import setfleet.tools.runlog.audit  # noqa: F401
    import setfleet.tools.runtime.inprocess  # noqa: F401

    tasks = [(name, planner, seed, steps, args.static_steps, args.keep_positions, planner == fig_planner and seed == 1)
             for name in scen for planner in plan for seed in range(1, seeds + 1)]
    results: list[RunResult] = []
    t0 = time.perf_counter()
    with tqdm(total=len(tasks), desc="runs", unit="run", leave=False) as bar:
        if args.jobs > 1 and len(tasks) > 1:
            with ProcessPoolExecutor(max_workers=args.jobs) as pool:
                futures = [pool.submit(run_task, t) for t in tasks]
                for f in as_completed(futures):
                    f.result()  # a failed run stops the bench here
                    bar.update(1)
                results = [f.result() for f in futures]  # in task order
        else:
            for t in tasks:
                results.append(run_task(t))
                bar.update(1)
    rows = summarise(results)
    speed = speed_rows(results)
    print(f"bench quality: {len(scen)} scenarios x {len(plan)} planners x {seeds} seeds, in-process, "
          f"{time.perf_counter() - t0:.0f} s (default planner: {default_planner()})")
    print("search: medians over seeds, (n/m) = reached in n of m; ratios to the coverage bound (cov) and the "
          f"moving-target rate bound; empty = largest Zbar over the UAVs <= {EMPTY_M2:g} m2 from then to the end; "
          "=0: every UAV's Zbar the empty set")
    print(table(rows))
    if any(r["bounds"]["buildings"] and r["bounds"]["target_speed"] for r in rows):
        print("(the rate bound ignores buildings; 'sweep est.' is the cleared area a simple sweep can hold, "
              "S/(2 v_t) of front, around a corner)")
    print()
    print("planner speed (plan() per UAV step, ms, over the runs of paper-static and paper-moving):")
    print(speed_text(speed) if speed else "  no paper-scale runs")
    approx = [(r.scenario, r.approximation) for r in results if r.approximation and r.seed == 1 and r.planner == fig_planner]
    if approx:
        print()
        print(f"outer approximations: Zbar's growth per step over the exact dilation (UAV 0's fused Zbar every "
              f"{APPROX_EVERY} steps, {fig_planner}, seed 1):")
        print(grid(("scenario", "disk polygon", "simplification", "total", "front regrows at", "front"),
                    [(n, f"x {a['disk_factor']:.3f}", f"+ {a['simplify_factor']:.3f}", f"x {a['total_factor']:.3f}",
                      f"{a['effective_speed_mps']:.2f} m/s", f"{a['front_m']:,.0f} m") for n, a in approx], left=1))
    items = targets(rows, speed, results, fig_planner)
    print()
    print(f"against the targets of issue 11 ({fig_planner}; measured, not asserted):")
    print(targets_text(items))
    crit = None
    if not args.no_plots and not args.no_criterion and "paper-static" in scen:
        crit = criterion_grid(min(CRITERION_STEP, (steps or args.static_steps) - 1))
    written = [] if args.no_plots else plots(results, out, fig_planner, crit)
    data = {"default_planner": default_planner(), "figure_planner": fig_planner, "seeds": seeds,
            "empty_m2": EMPTY_M2, "rows": rows, "speed": speed, "targets": items,
            "bounds": {r["scenario"]: r["bounds"] for r in rows},
            "runs": [{f.name: getattr(r, f.name) for f in fields(r)
                      if f.name not in ("trajectories", "snapshots", "plan_wall", "plan_cpu")} for r in results]}
    for run in data["runs"]:  # per-step series to 0.1 m2, written compactly: a full bench has ~1000 runs
        for key in ("phi", "zbar_mean", "zbar_max"):
            run[key] = [None if v is None else round(v, 1) for v in run[key]]
    (out / "bench.json").write_text(json.dumps(_clean(data), separators=(",", ":"), allow_nan=False) + "\n",
                                    encoding="utf-8")
    if args.docs and written:
        docs = Path(__file__).resolve().parents[2] / "docs" / "quality"
        docs.mkdir(parents=True, exist_ok=True)
        for p in written:
            shutil.copy2(p, docs / p.name)
        print(f"copied {len(written)} plots to {docs}")
    print(f"wrote {', '.join(str(p) for p in [*written, out / 'bench.json'])}")
    return 0
