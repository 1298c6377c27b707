r"""The research bench of the guidance (``setfleet bench quality``, issue 11 item 3).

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
    300 steps). ``--steps`` overrides every run's length.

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
    - ``viol``: containment violations and contract breaches from the audit (must be 0).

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
    UAV 0 is grown once as the estimator grows it and exactly (:func:`approximation_overhead`):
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
import contextlib
import copy
import json
import math
import os
import re
import shutil
import statistics
import tempfile
import time
from concurrent.futures import ProcessPoolExecutor, as_completed
from dataclasses import dataclass, field, fields
from pathlib import Path

import numpy as np

from setfleet.tools.bench import at_least

BUILTINS = ("paper-static", "paper-moving", "paper-moving-4", "bare-square")
VARIANTS = {  # name -> (base, changes to its document)
    "paper-moving-ring300": ("paper-moving", {"comms": {"graph": "ring", "range_m": 300.0}}),
    "paper-moving-drop40": ("paper-moving", {"faults": {"drop_probability": 0.4}}),
    # The same faults where the fleet can clear: a front holds only while the lanes loop in step.
    "bare-square-ring300": ("bare-square", {"comms": {"graph": "ring", "range_m": 300.0}}),
    "bare-square-drop40": ("bare-square", {"faults": {"drop_probability": 0.4}}),
}
SCENARIOS = (*BUILTINS, *VARIANTS)
RUN_STEPS = {"paper-moving": 300, "paper-moving-4": 400, "bare-square": 400,
             "paper-moving-ring300": 300, "paper-moving-drop40": 300,
             "bare-square-ring300": 400, "bare-square-drop40": 400}
TOWN_MOVING_STEPS = 300
STATIC_STEPS = 150
SEEDS = 10
TOWNS = 3
ZBAR_FRACTION = 0.01
EMPTY_M2 = 1.0
PHI_WINDOW = (100, 300)  # the paper-moving window
SNAPSHOTS = {"paper-static": (1, 15, 40, 100), "paper-moving": (1, 15, 100, 299), "bare-square": (1, 50, 150, 399)}
SNAPSHOT_TRAIL = 50  # steps of trajectory drawn in a moving snapshot
APPROX_EVERY = 10  # the outer approximations' overhead is measured on every 10th fused Zbar of UAV 0
CRITERION_STEP = 10  # Fig. 2: the step of paper-static at which the criterion is drawn
SPEED_SCENARIOS = ("paper-static", "paper-moving")
_TOWN = re.compile(r"^town-([sm])(\d+)$")


# --- planners ---------------------------------------------------------------------------

def registry() -> tuple[str, ...]:
    from setfleet.protocol.scenario import PLANNERS

    return tuple(PLANNERS)


def pseudo_planners() -> dict[str, dict]:
    """Bench-only variants of the MPC, while the registry has no real mpc-paper."""
    reg = registry()
    if "mpc-paper" in reg or "mpc" not in reg:
        return {}
    return {"mpc-paper": {"criterion": "paper"}, "mpc-dmax": {"explore": "dmax"}}


def planner_kinds() -> tuple[str, ...]:
    return (*registry(), *pseudo_planners())


def default_planner() -> str:
    from setfleet.protocol.scenario import from_dict

    return from_dict({"targets": {"count": 0}}).planner.kind


def figure_planner(planners) -> str:
    d = default_planner()
    return d if d in planners else planners[0]


# --- scenarios ---------------------------------------------------------------------------

def town_names(n: int) -> tuple[str, ...]:
    return (*(f"town-s{i}" for i in range(1, n + 1)), *(f"town-m{i}" for i in range(1, n + 1)))


def known_scenario(name: str) -> bool:
    return name in SCENARIOS or _TOWN.match(name) is not None


def scenario_doc(name: str, planner: str, seed: int, steps: int | None = None, static_steps: int = STATIC_STEPS,
                 keep_positions: bool = False) -> dict:
    """The scenario document of one run (not yet validated)."""
    from setfleet.tools.bench.towns import draw_town
    from setfleet.protocol.scenario import load_scenario

    m = _TOWN.match(name)
    if m:
        kind = "static" if m.group(1) == "s" else "moving"
        doc = draw_town(int(m.group(2)), kind, None if seed == 1 or keep_positions else seed).doc
        if seed != 1:
            doc["seed"] = seed
    else:
        base, changes = VARIANTS.get(name, (name, {}))
        doc = copy.deepcopy(load_scenario(base).data)
        for section, kv in changes.items():
            doc[section].update(kv)
        doc["name"] = name
        doc["seed"] = seed
        if seed != 1 and not keep_positions:
            doc["targets"].pop("positions", None)
    pseudo = pseudo_planners().get(planner)
    doc.setdefault("planner", {})
    if pseudo is not None:
        doc["planner"]["kind"] = "mpc"
        if "criterion" in pseudo:
            doc["planner"]["criterion"] = pseudo["criterion"]
    else:
        doc["planner"]["kind"] = planner
    static = doc.get("targets", {}).get("max_speed_mps", 0.0) == 0.0
    if steps is not None:
        doc["steps"] = steps
    elif static:
        doc["steps"] = static_steps
    elif m:
        doc["steps"] = TOWN_MOVING_STEPS
    else:
        doc["steps"] = RUN_STEPS.get(name, doc["steps"])
    return doc


def scenario_for(name: str, planner: str, seed: int, steps: int | None = None, static_steps: int = STATIC_STEPS,
                 keep_positions: bool = False):
    from setfleet.protocol.scenario import from_dict

    return from_dict(scenario_doc(name, planner, seed, steps, static_steps, keep_positions))


# --- bounds -----------------------------------------------------------------------------

def sweep_rate(sc) -> float:
    """S = N v w: the area the fleet's footprints sweep per second (m^2/s)."""
    from setfleet.world.sensor import Camera

    swath = Camera.from_scenario(sc).swath_m(sc.uavs.altitude_m)
    return sc.uavs.count * sc.uavs.speed_mps * swath


def coverage_bound(sc) -> float:
    """Steps to sweep the free area once: free area / (UAVs x speed x swath x T)."""
    return sc.free_space.area / (sweep_rate(sc) * sc.period_s)


def rate_bound_s(area: float, S: float, vt: float, lcut: float, n: int = 200_000) -> float | None:
    """The moving-target clearing bound in seconds, None when infeasible (S <= vt Lcut).

    T >= integral over a in [0, A] of da / (S - vt l(a)), l(a) = min(sqrt(pi a'), Lcut),
    a' = min(a, A - a); midpoint rule on n points (the integrand is bounded and smooth
    but for two kinks, so this is exact to well under a second).
    """
    if vt == 0:
        return area / S
    if S <= vt * lcut:
        return None
    a = (np.arange(n) + 0.5) * (area / n)
    ap = np.minimum(a, area - a)
    ell = np.minimum(np.sqrt(math.pi * ap), lcut)
    return float(np.sum(1.0 / (S - vt * ell)) * (area / n))


def bounds_of(sc) -> dict:
    x0, y0, x1, y1 = sc.bounds
    lcut = min(x1 - x0, y1 - y0)
    A = sc.free_space.area
    S = sweep_rate(sc)
    vt = sc.targets.max_speed_mps
    rb = rate_bound_s(A, S, vt, lcut)
    if vt == 0:
        sustain = A
    else:
        front = S / (2 * vt)
        sustain = A if front >= lcut else min(A, front * front / math.pi)
    return {"free_area": A, "sweep_rate": S, "target_speed": vt, "lcut": lcut, "buildings": len(sc.obstacles),
            "coverage": coverage_bound(sc), "rate": None if rb is None else rb / sc.period_s,
            "sweep_front_m": S / (2 * vt) if vt else None, "sustain_area": sustain}


# --- one run ----------------------------------------------------------------------------

@dataclass
class RunResult:
    scenario: str
    planner: str
    seed: int
    steps: int
    uavs: int
    bounds: dict
    all_detected: int | None
    zbar_1pct: int | None
    zbar_empty: int | None  # from here to the end every UAV's Zbar <= EMPTY_M2
    zbar_below: int | None  # first step every UAV's Zbar <= EMPTY_M2 (it may grow back)
    zbar_zero: int | None  # first step every UAV's Zbar is the empty set
    phi_last_third: float
    phi_window: float | None  # steps PHI_WINDOW, when the run is that long
    phi_last_100: float
    cleared_held: float
    cleared_max_2nd_half: float
    violations: int
    checks: int
    wall_s: float
    plan_calls: int
    plan_wall_median_ms: float
    plan_wall_p99_ms: float
    plan_cpu_median_ms: float
    plan_cpu_p99_ms: float
    phi: list = field(repr=False)
    zbar_mean: list = field(repr=False)
    zbar_max: list = field(repr=False)
    plan_wall: list = field(default_factory=list, repr=False)  # seconds, per call (not in bench.json)
    plan_cpu: list = field(default_factory=list, repr=False)
    trajectories: dict | None = field(default=None, repr=False)  # for the plots
    snapshots: dict | None = field(default=None, repr=False)  # step -> UAV 0's fused Zbar
    approximation: dict | None = None  # what the outer approximations add to Zbar's growth (moving, figure runs)


@contextlib.contextmanager
def _explore(kind: str | None):
    if kind is None:
        yield
        return
    import setfleet.agents.planners.mpc as M

    old = M.EXPLORE
    M.EXPLORE = kind
    try:
        yield
    finally:
        M.EXPLORE = old


@contextlib.contextmanager
def timed_plans(sc):
    """Time every outermost ``plan`` call of the planner class the scenario makes."""
    from setfleet.agents.planners import make_planner

    cls = type(make_planner(sc, 0))
    had = "plan" in cls.__dict__
    original = cls.plan
    wall: list[float] = []
    cpu: list[float] = []
    depth = [0]

    def timed(self, ctx):
        if depth[0]:
            return original(self, ctx)
        depth[0] += 1
        t0, c0 = time.perf_counter(), time.thread_time()
        try:
            return original(self, ctx)
        finally:
            cpu.append(time.thread_time() - c0)
            wall.append(time.perf_counter() - t0)
            depth[0] -= 1

    cls.plan = timed
    try:
        yield wall, cpu
    finally:
        if had:
            cls.plan = original
        else:
            del cls.plan


def _mean(xs) -> float:
    xs = [x for x in xs if x is not None]
    return statistics.fmean(xs) if xs else math.nan


def run_one(name: str, planner: str, seed: int, steps: int | None = None, static_steps: int = STATIC_STEPS,
            keep_positions: bool = False, want_figures: bool = False) -> RunResult:
    sc = scenario_for(name, planner, seed, steps, static_steps, keep_positions)
    return run_scenario(sc, name, planner, seed, want_figures)


def run_scenario(sc, name: str, planner: str, seed: int, want_figures: bool = False) -> RunResult:
    """One audited in-process run of a validated scenario, and its figures."""
    from setfleet.protocol.messages import Fused, Truth
    from setfleet.tools.runlog.audit import audit
    from setfleet.tools.runtime.inprocess import run_inprocess

    n = sc.steps
    zmax = [None] * n
    nonempty = [0] * n  # UAVs whose fused Zbar is not the empty set
    uav_tracks: dict[int, list] = {}
    target_tracks: dict[int, list] = {}
    snaps_at = set(SNAPSHOTS.get(name, ())) if want_figures else set()
    snaps: dict[int, object] = {}
    moving = sc.targets.max_speed_mps > 0
    sampled: dict[int, object] = {}  # UAV 0's fused Zbar every APPROX_EVERY steps

    def tap(key, msg):
        if isinstance(msg, Fused):
            a = msg.undetected.area
            zmax[msg.step] = a if zmax[msg.step] is None else max(zmax[msg.step], a)
            nonempty[msg.step] += not msg.undetected.is_empty
            if msg.uav == 0 and msg.step in snaps_at:
                snaps[msg.step] = msg.undetected
            if want_figures and moving and msg.uav == 0 and msg.step % APPROX_EVERY == 0 and msg.step > 0:
                sampled[msg.step] = msg.undetected
        elif want_figures and isinstance(msg, Truth):
            for i, x, y, _z, _h in msg.uavs:
                uav_tracks.setdefault(i, []).append((x, y))
            for j, x, y in msg.targets:
                target_tracks.setdefault(j, []).append((x, y))

    pseudo = pseudo_planners().get(planner, {})
    with tempfile.TemporaryDirectory(prefix="setfleet-bq-") as tmp, _explore(pseudo.get("explore")), \
            timed_plans(sc) as (pw, pc):
        res = run_inprocess(sc, Path(tmp), tap=tap)
        rep = audit(res.log_path)
    b = bounds_of(sc)
    free = b["free_area"]
    zmean = rep.undetected_area
    t1 = next((k for k, a in enumerate(zmean) if a is not None and a <= ZBAR_FRACTION * free), None)
    t_empty, t_below, t_zero = empty_steps(zmax, nonempty)
    phi = rep.phi
    last100 = max(0, n - 100) if n >= 200 else n // 2
    lo, hi = PHI_WINDOW
    cleared = [free - a for a in zmean if a is not None]
    cleared_tail = [free - a for a in zmean[last100:] if a is not None]
    cleared_half = [free - a for a in zmean[n // 2:] if a is not None]
    return RunResult(
        name, planner, seed, n, sc.uavs.count, b, rep.all_detected_step, t1, t_empty, t_below, t_zero,
        _mean(phi[n - n // 3:] if n >= 3 else phi), _mean(phi[lo:hi]) if n >= hi else None,
        _mean(phi[max(0, n - 100):]),
        _mean(cleared_tail) if cleared else math.nan, max(cleared_half) if cleared_half else math.nan,
        len(rep.violations) + len(rep.breaches), rep.checks, res.wall_s,
        len(pw), _ms(statistics.median(pw)) if pw else math.nan, _ms(_quantile(pw, 0.99)),
        _ms(statistics.median(pc)) if pc else math.nan, _ms(_quantile(pc, 0.99)),
        list(phi), list(zmean), zmax,
        plan_wall=list(pw) if name in SPEED_SCENARIOS else [], plan_cpu=list(pc) if name in SPEED_SCENARIOS else [],
        trajectories={"uavs": uav_tracks, "targets": target_tracks} if want_figures else None,
        snapshots=snaps if want_figures else None,
        approximation=approximation_overhead(sc, list(sampled.values())) if sampled else None,
    )


def empty_steps(zmax: list, nonempty: list) -> tuple[int | None, int | None, int | None]:
    """From the largest fused Zbar area over the UAVs at each step (None: no fused sets)
    and the number of UAVs whose Zbar is not the empty set: the step from which Zbar
    stays at most EMPTY_M2 to the end, the first step it is, and the first step every
    Zbar is the empty set (None: never)."""
    below = [a is not None and a <= EMPTY_M2 for a in zmax]
    t_below = next((k for k, v in enumerate(below) if v), None)
    t_empty = None
    for k in range(len(below) - 1, -1, -1):
        if not below[k]:
            break
        t_empty = k
    t_zero = next((k for k, (a, m) in enumerate(zip(zmax, nonempty)) if a is not None and m == 0), None)
    return t_empty, t_below, t_zero


def approximation_overhead(sc, zbars: list) -> dict | None:
    """How much faster than the targets Zbar grows back through the outer approximations.

    For each fused Zbar: its exact growth in one step (the Minkowski sum with the disk of
    the targets' reach, within free space, drawn with 64 segments a quarter circle),
    the estimator's (:meth:`setfleet.agents.estimator.Motion.grow`: the circumscribed polygon of
    ``agents.geometry.QUAD_SEGS``), and what the outer simplification adds to the grown
    set within free space when it is over the node's vertex cap
    (``agents.node.MAX_SET_VERTICES``, by ``SIMPLIFY_TOL_M``). Their ratio is the speed, as a multiple of v_t, at which Zbar's
    front effectively regrows. Medians over the sets given (those with growth).
    """
    import shapely

    from setfleet.agents import estimator as E
    from setfleet.agents import geometry as G
    from setfleet.agents.simplify import outer_simplify
    from setfleet.agents.node import MAX_SET_VERTICES, SIMPLIFY_TOL_M

    r = sc.targets.max_speed_mps * sc.period_s
    if r <= 0:
        return None
    free = sc.free_space
    motion = E.Motion(r, sc.targets.perturbation, free)
    disk, simp, total, front = [], [], [], []
    for z in zbars:
        if z.is_empty:
            continue
        a0 = z.area
        exact = shapely.intersection(shapely.buffer(z, r, quad_segs=64), free).area - a0
        if exact <= 1e-6:
            continue
        grown = motion.grow(z)
        est = grown.area - a0
        # what it adds within free space (outside, the next prediction cuts it off)
        extra = (shapely.intersection(outer_simplify(grown, SIMPLIFY_TOL_M), free).area - grown.area
                 if G.vertex_count(grown) > MAX_SET_VERTICES else 0.0)
        disk.append(est / exact)
        simp.append(extra / exact)
        total.append((est + extra) / exact)
        front.append(exact / r)
    if not total:
        return None
    return {"sets": len(total), "disk_factor": statistics.median(disk), "simplify_factor": statistics.median(simp),
            "total_factor": statistics.median(total), "effective_speed_mps": statistics.median(total) * sc.targets.max_speed_mps,
            "front_m": statistics.median(front)}


def _ms(s: float) -> float:
    return 1e3 * s


def _run_task(task) -> RunResult:
    return run_one(*task)


def _quantile(xs: list[float], q: float) -> float:
    s = sorted(xs)
    if not s:
        return math.nan
    i = q * (len(s) - 1)
    lo, hi = math.floor(i), math.ceil(i)
    return s[lo] + (s[hi] - s[lo]) * (i - lo)


# --- Fig. 2: the criterion over two UAVs' heading choices ---------------------------------

def criterion_grid(step: int = CRITERION_STEP, name: str = "paper-static") -> dict | None:
    """The MPC's predicted joint cost over UAV 0's and UAV 1's heading sequences at ``step``.

    paper-static runs with the MPC for step + 1 steps; at ``step`` UAV 0's planner is
    caught with the team and the shared state of its search (``_joint_cost``'s
    arguments), then every pair of sequences of UAVs 0 and 1 is evaluated, the other
    members held at the joint choice the planner made. None if the MPC has changed shape.
    """
    import setfleet.agents.planners.mpc as M
    from setfleet.tools.runtime.inprocess import run_inprocess
    from setfleet.protocol.scenario import from_dict

    if "mpc" not in registry():
        return None
    doc = scenario_doc(name, "mpc", 1, steps=step + 1)
    sc = from_dict(doc)
    caught: dict = {}
    plan0, cost0 = M.MpcPlanner.plan, M.MpcPlanner._joint_cost

    def cost(self, team, seq, st):
        if getattr(self, "_bq_catch", False):
            caught.update(team=team, st=st)
        return cost0(self, team, seq, st)

    def plan(self, ctx):
        self._bq_catch = self.uav == 0 and ctx.step == step
        try:
            out = plan0(self, ctx)
        finally:
            self._bq_catch = False
        if self.uav == 0 and ctx.step == step and "st" in caught:
            team, st = caught["team"], caught["st"]
            joint = {u: tuple(self.options.index(t) for t in turns) for u, turns in self.last["joint"].items()}
            seqs = [tuple(s) for s in np.ndindex(*([len(self.options)] * self.h))]
            grid = np.full((len(seqs), len(seqs)), np.nan)
            for a, sa in enumerate(seqs):
                for b, sb in enumerate(seqs):
                    seq = dict(joint)
                    seq[0], seq[1] = sa, sb
                    grid[a, b] = cost0(self, team, seq, st)
            caught.update(grid=grid, seqs=seqs, options=self.options, chosen=(joint[0], joint[1]),
                          others={u: s for u, s in joint.items() if u not in (0, 1)}, h=self.h)
        return out

    M.MpcPlanner.plan, M.MpcPlanner._joint_cost = plan, cost
    try:
        with tempfile.TemporaryDirectory(prefix="setfleet-bq-") as tmp:
            run_inprocess(sc, Path(tmp))
    except Exception as exc:  # a planner reshaped by later work: the figure is skipped, said so
        print(f"criterion figure skipped: {type(exc).__name__}: {exc}")
        return None
    finally:
        M.MpcPlanner.plan, M.MpcPlanner._joint_cost = plan0, cost0
    if "grid" not in caught:
        return None
    return {"step": step, "scenario": name, **{k: caught[k] for k in ("grid", "seqs", "options", "chosen", "others", "h")}}


# --- tables -----------------------------------------------------------------------------

def _median_steps(values: list[int | None]) -> tuple[float | None, int]:
    """Median with "never" counted as later than everything; None when the median is never."""
    reached = sum(v is not None for v in values)
    keyed = sorted(v if v is not None else math.inf for v in values)
    med = statistics.median(keyed) if keyed else math.inf
    return (None if math.isinf(med) else med), reached


def _fmt_steps(v: float | None, reached: int, n: int, cap: int) -> str:
    s = f">{cap}" if v is None else (f"{v:.0f}" if float(v).is_integer() else f"{v:.1f}")
    return s if reached == n else f"{s} ({reached}/{n})"


def _ratio(v: float | None, bound: float | None, cap: int) -> str:
    if bound is None:
        return "-"
    return f"{v / bound:.2f}" if v is not None else f">{cap / bound:.2f}"


def _order(results):
    scen = []
    for r in results:
        if r.scenario not in scen:
            scen.append(r.scenario)
    kinds = planner_kinds()
    plan = sorted({r.planner for r in results}, key=lambda p: kinds.index(p) if p in kinds else 99)
    return scen, plan


def _med(xs) -> float | None:
    xs = [x for x in xs if x is not None and not (isinstance(x, float) and math.isnan(x))]
    return statistics.median(xs) if xs else None


def summarise(results: list[RunResult]) -> list[dict]:
    rows = []
    scen, plan = _order(results)
    for name in scen:
        lm = [r for r in results if r.scenario == name and r.planner == "lawnmower"]
        lm_third = _med(r.phi_last_third for r in lm)
        lm_window = _med(r.phi_window for r in lm)
        for planner in plan:
            rs = [r for r in results if r.scenario == name and r.planner == planner]
            if not rs:
                continue
            b = rs[0].bounds  # seeds move targets only: the same bounds
            det, det_n = _median_steps([r.all_detected for r in rs])
            z1, z1_n = _median_steps([r.zbar_1pct for r in rs])
            z0, z0_n = _median_steps([r.zbar_empty for r in rs])
            zb, zb_n = _median_steps([r.zbar_below for r in rs])
            zz, zz_n = _median_steps([r.zbar_zero for r in rs])
            third = _med(r.phi_last_third for r in rs)
            window = _med(r.phi_window for r in rs)
            rows.append({
                "scenario": name, "planner": planner, "seeds": len(rs), "steps": rs[0].steps, "uavs": rs[0].uavs,
                "bounds": b,
                "all_detected": det, "all_detected_reached": det_n,
                "zbar_1pct": z1, "zbar_1pct_reached": z1_n,
                "zbar_empty": z0, "zbar_empty_reached": z0_n,
                "zbar_below": zb, "zbar_below_reached": zb_n, "zbar_zero": zz, "zbar_zero_reached": zz_n,
                "coverage_bound": b["coverage"], "rate_bound": b["rate"],
                "detect_ratio": det / b["coverage"] if det is not None else None,
                "zbar_1pct_ratio": z1 / b["coverage"] if z1 is not None else None,
                "zbar_empty_ratio": z0 / b["rate"] if z0 is not None and b["rate"] else None,
                "phi_last_third": third,
                "phi_last_third_vs_lawnmower": third / lm_third if third is not None and lm_third else None,
                "phi_window": window,
                "phi_window_vs_lawnmower": window / lm_window if window is not None and lm_window else None,
                "phi_last_100": _med(r.phi_last_100 for r in rs),
                "cleared_held": _med(r.cleared_held for r in rs),
                "cleared_max_2nd_half": _med(r.cleared_max_2nd_half for r in rs),
                "sustain_area": b["sustain_area"],
                "violations": sum(r.violations for r in rs),
                "checks": sum(r.checks for r in rs),
                "plan_cpu_median_ms": _med(r.plan_cpu_median_ms for r in rs),
                "plan_cpu_p99_ms": _med(r.plan_cpu_p99_ms for r in rs),
                "wall_s": sum(r.wall_s for r in rs),
            })
    return rows


def _grid(head: tuple[str, ...], lines: list[tuple[str, ...]], left: int = 2) -> str:
    w = [max(len(h), *(len(x[i]) for x in lines)) if lines else len(h) for i, h in enumerate(head)]
    fmt = lambda xs: "  ".join(x.ljust(w[i]) if i < left else x.rjust(w[i]) for i, x in enumerate(xs))  # noqa: E731
    return "\n".join([fmt(head), fmt(tuple("-" * x for x in w)), *map(fmt, lines)])


def _num(v: float | None, nd: int = 0) -> str:
    return "-" if v is None or (isinstance(v, float) and math.isnan(v)) else f"{v:,.{nd}f}"


def table(rows: list[dict]) -> str:
    """Two tables: search (steps, beside their bounds) and holding (Phi, cleared area)."""
    head1 = ("scenario", "planner", "detect", "/cov", "Zbar<=1%", "cov.bound", "ratio", "empty", "rate bound", "ratio",
             "=0", "viol")
    l1 = []
    for r in rows:
        n, cap, b = r["seeds"], r["steps"], r["bounds"]
        rate = b["rate"]
        l1.append((
            r["scenario"], r["planner"],
            _fmt_steps(r["all_detected"], r["all_detected_reached"], n, cap), _ratio(r["all_detected"], b["coverage"], cap),
            _fmt_steps(r["zbar_1pct"], r["zbar_1pct_reached"], n, cap), f"{b['coverage']:.1f}",
            _ratio(r["zbar_1pct"], b["coverage"], cap),
            _fmt_steps(r["zbar_empty"], r["zbar_empty_reached"], n, cap),
            "infeasible" if rate is None else f"{rate:.1f}", _ratio(r["zbar_empty"], rate, cap),
            _fmt_steps(r["zbar_zero"], r["zbar_zero_reached"], n, cap), str(r["violations"]),
        ))
    head2 = ("scenario", "planner", "Phi 1/3", "/lawnm.", "Phi 100-300", "/lawnm.", "Phi last100", "cleared",
             "sweep est.", "plan CPU ms (p99)")
    l2 = []
    for r in rows:
        ratio = lambda v: "-" if v is None else f"{v:.2f}"  # noqa: E731
        l2.append((
            r["scenario"], r["planner"], _num(r["phi_last_third"]), ratio(r["phi_last_third_vs_lawnmower"]),
            _num(r["phi_window"]), ratio(r["phi_window_vs_lawnmower"]), _num(r["phi_last_100"]),
            _num(r["cleared_held"]), _num(r["sustain_area"]) if r["bounds"]["target_speed"] else "-",
            f"{_num(r['plan_cpu_median_ms'], 2)} ({_num(r['plan_cpu_p99_ms'], 1)})",
        ))
    return _grid(head1, l1) + "\n\n" + _grid(head2, l2)


def speed_rows(results: list[RunResult]) -> list[dict]:
    """Per planner: plan() per UAV step over the paper-scale runs (paper-static, paper-moving)."""
    out = []
    _, plan = _order(results)
    for planner in plan:
        rs = [r for r in results if r.planner == planner and r.scenario in SPEED_SCENARIOS and r.plan_wall]
        if not rs:
            continue
        wall = [x for r in rs for x in r.plan_wall]
        cpu = [x for r in rs for x in r.plan_cpu]
        out.append({"planner": planner, "scenarios": sorted({r.scenario for r in rs}), "runs": len(rs), "calls": len(wall),
                    "wall_median_ms": _ms(statistics.median(wall)), "wall_p99_ms": _ms(_quantile(wall, 0.99)),
                    "cpu_median_ms": _ms(statistics.median(cpu)), "cpu_p99_ms": _ms(_quantile(cpu, 0.99))})
    return out


def speed_text(speed: list[dict]) -> str:
    lines = [(s["planner"], f"{s['wall_median_ms']:.2f}", f"{s['wall_p99_ms']:.1f}", f"{s['cpu_median_ms']:.2f}",
              f"{s['cpu_p99_ms']:.1f}", str(s["calls"])) for s in speed]
    return _grid(("planner", "wall median", "wall p99", "CPU median", "CPU p99", "calls"), lines, left=1)


def targets(rows: list[dict], speed: list[dict], results: list[RunResult], planner: str) -> list[dict]:
    """Issue 11's targets, each with the measured value (for ``planner``) and met / NOT met."""
    by = {(r["scenario"], r["planner"]): r for r in rows}
    out = []

    def add(what: str, measured: str, met: bool | None):
        out.append({"target": what, "measured": measured, "met": met})

    def steps(v, reached, n, cap):
        return _fmt_steps(v, reached, n, cap)

    static = [r for r in rows if r["planner"] == planner and r["bounds"]["target_speed"] == 0]
    for r in static:
        n, cap = r["seeds"], r["steps"]
        lim = 1.25 * r["coverage_bound"]
        z = r["zbar_1pct"]
        add(f"{r['scenario']}: all targets found", f"{r['all_detected_reached']}/{n} runs", r["all_detected_reached"] == n)
        add(f"{r['scenario']}: Zbar<=1% within 1.25 x coverage bound ({lim:.1f})",
            steps(z, r["zbar_1pct_reached"], n, cap) + (f" = {z / r['coverage_bound']:.2f} x" if z is not None else ""),
            z is not None and r["zbar_1pct_reached"] == n and z <= lim)
        lm = [x for x in results if x.scenario == r["scenario"] and x.planner == "lawnmower"]
        me = {x.seed: x.zbar_1pct for x in results if x.scenario == r["scenario"] and x.planner == planner}
        if lm and planner != "lawnmower":
            later = sum(1 for x in lm if x.seed in me and (me[x.seed] if me[x.seed] is not None else math.inf)
                        > (x.zbar_1pct if x.zbar_1pct is not None else math.inf))
            add(f"{r['scenario']}: Zbar<=1% never later than the lawnmower", f"later on {later} of {len(lm)} seeds",
                later == 0)
    s1 = next((x for x in results if x.scenario == "paper-static" and x.planner == planner and x.seed == 1), None)
    if s1 is not None:
        add("paper-static seed 1 (make run): all 6 detected by step 100",
            f"step {s1.all_detected}" if s1.all_detected is not None else "never", s1.all_detected is not None and s1.all_detected < 100)
    r = by.get(("bare-square", planner))
    if r:
        add("bare-square: Zbar empty on every UAV by step 200",
            steps(r["zbar_empty"], r["zbar_empty_reached"], r["seeds"], r["steps"])
            + (f" (rate bound {r['rate_bound']:.0f})" if r["rate_bound"] else ""),
            r["zbar_empty"] is not None and r["zbar_empty"] <= 200)
        add("bare-square: time-mean Phi over the last 100 steps <= 20,000 m2", _num(r["phi_last_100"]),
            r["phi_last_100"] is not None and r["phi_last_100"] <= 20_000)
    r = by.get(("paper-moving-4", planner))
    if r:
        ok = r["zbar_empty"] is not None and r["zbar_empty"] < r["steps"]
        add(f"paper-moving-4: Zbar empty within {r['steps']} steps",
            steps(r["zbar_empty"], r["zbar_empty_reached"], r["seeds"], r["steps"])
            + f"; cleared area held {_num(r['cleared_held'])} m2 vs sweep estimate {_num(r['sustain_area'])}", ok)
    r = by.get(("paper-moving", planner))
    if r and r["phi_window"] is not None:
        add("paper-moving: time-mean Phi over steps 100-300 <= 190,000 m2", _num(r["phi_window"]), r["phi_window"] <= 190_000)
    for name in VARIANTS:
        r = by.get((name, planner))
        if r and planner != "lawnmower":
            v = r["phi_window_vs_lawnmower"]
            add(f"{name}: time-mean Phi (steps 100-300) <= 0.6 x lawnmower's",
                "no lawnmower run" if v is None else f"{v:.2f} x", None if v is None else v <= 0.6)
    sp = next((s for s in speed if s["planner"] == planner), None)
    if sp:
        add("planning <= 5 ms median per UAV step (paper scale)",
            f"{sp['wall_median_ms']:.2f} ms wall, {sp['cpu_median_ms']:.2f} ms CPU", sp["wall_median_ms"] <= 5)
        add("planning <= 20 ms p99 per UAV step", f"{sp['wall_p99_ms']:.1f} ms wall, {sp['cpu_p99_ms']:.1f} ms CPU",
            sp["wall_p99_ms"] <= 20)
    v = sum(r["violations"] for r in rows)
    add("every run audited: 0 containment violations (all planners)", f"{v} in {sum(r['checks'] for r in rows)} checks", v == 0)
    return out


def targets_text(items: list[dict]) -> str:
    w = max((len(t["target"]) for t in items), default=0)
    verdict = {True: "met", False: "NOT met", None: "n/a"}
    return "\n".join(f"  {t['target'].ljust(w)}  {t['measured']}: {verdict[t['met']]}" for t in items)


# --- plots ------------------------------------------------------------------------------

def _draw_map(ax, sc):
    for o in sc.obstacles:
        x, y = o.footprint.exterior.xy
        ax.fill(x, y, color="indianred", alpha=0.85, lw=0.5, ec="darkred")
    xmin, ymin, xmax, ymax = sc.bounds
    ax.set_xlim(xmin, xmax)
    ax.set_ylim(ymin, ymax)
    ax.set_aspect("equal")
    ax.set_xlabel("x (m)")
    ax.set_ylabel("y (m)")


def _fill_geom(ax, geom, **kw):
    """A polygon set with its holes (the buildings, cleared pockets) as one patch."""
    from matplotlib.patches import PathPatch
    from matplotlib.path import Path as MPath
    from shapely.geometry import Polygon
    from shapely.geometry.polygon import orient

    polys = [geom] if isinstance(geom, Polygon) else [g for g in getattr(geom, "geoms", []) if isinstance(g, Polygon)]
    verts, codes = [], []
    for p in polys:
        if p.is_empty:
            continue
        p = orient(p, 1.0)  # exterior counter-clockwise, holes clockwise: nonzero winding
        for ring in (p.exterior, *p.interiors):
            xy = list(ring.coords)
            verts += xy
            codes += [MPath.MOVETO] + [MPath.LINETO] * (len(xy) - 2) + [MPath.CLOSEPOLY]
    if verts:
        ax.add_patch(PathPatch(MPath(verts, codes), **kw))


def plots(results: list[RunResult], out: Path, fig_planner: str, crit: dict | None = None) -> list[Path]:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    written: list[Path] = []

    def save(fig, name):
        p = out / name
        fig.tight_layout()
        fig.savefig(p, dpi=100)
        plt.close(fig)
        written.append(p)

    def first(name):
        return next((r for r in results if r.scenario == name and r.planner == fig_planner and r.trajectories), None)

    # Fig. 3 and 5: UAV 0's fused Zbar at a few steps.
    for name, fname, title in (("paper-static", "snapshots-static.png", "cf. Fig. 3"),
                               ("paper-moving", "snapshots-moving.png", "cf. Fig. 5"),
                               ("bare-square", "snapshots-bare.png", "clearing")):
        r = first(name)
        if r is None or not r.snapshots:
            continue
        sc = scenario_for(name, r.planner, r.seed, r.steps)
        ks = sorted(r.snapshots)
        fig, axs = plt.subplots(1, len(ks), figsize=(max(7.0, 3.6 * len(ks)), 4.1), squeeze=False)
        for ax, k in zip(axs[0], ks):
            _draw_map(ax, sc)
            _fill_geom(ax, r.snapshots[k], color="steelblue", alpha=0.45, lw=0.3, ec="navy")
            trail = 0 if sc.targets.max_speed_mps == 0 else max(0, k - SNAPSHOT_TRAIL)  # moving: the last steps only
            for i, pts in sorted(r.trajectories["uavs"].items()):
                xs, ys = zip(*pts[trail : k + 1])
                ax.plot(xs, ys, lw=0.8)
                ax.plot(xs[-1], ys[-1], "^", color=ax.lines[-1].get_color(), ms=5)
            for j, pts in sorted(r.trajectories["targets"].items()):
                ax.plot(*pts[min(k, len(pts) - 1)], "*", color="green", ms=8, mec="darkgreen")
            ax.set_title(f"k = {k}: Zbar {r.snapshots[k].area:,.0f} m2" + (f", last {k - trail} steps" if trail else ""),
                         fontsize=9)
        fig.suptitle(f"{name}, {r.planner}, seed {r.seed}: UAV 0's fused Zbar (blue; {title})", fontsize=10)
        save(fig, fname)

    # Fig. 4 and 6: trajectories.
    for name, fname, title in (("paper-static", "trajectories-static.png", "cf. Fig. 4"),
                               ("paper-moving", "trajectories-moving.png", "cf. Fig. 6")):
        r = first(name)
        if r is None:
            continue
        sc = scenario_for(name, r.planner, r.seed, r.steps)
        fig, ax = plt.subplots(figsize=(6.4, 6.4))
        _draw_map(ax, sc)
        for i, pts in sorted(r.trajectories["uavs"].items()):
            xs, ys = zip(*pts)
            ax.plot(xs, ys, lw=1.0, label=f"UAV {i}")
            ax.plot(xs[0], ys[0], "o", color=ax.lines[-1].get_color(), ms=4)
        for j, pts in sorted(r.trajectories["targets"].items()):
            xs, ys = zip(*pts)
            if len(set(pts)) > 1:
                ax.plot(xs, ys, "-", color="green", lw=0.8)
            ax.plot(xs[-1], ys[-1], "*", color="green", ms=11, mec="darkgreen")
        ax.set_title(f"{name}, {r.planner}, seed {r.seed}, {r.steps} steps ({title})", fontsize=10)
        ax.legend(loc="upper right", fontsize=8)
        save(fig, fname)

    # Fig. 7: Phi_k and the largest Zbar, median over seeds, the bounds drawn in.
    names = [n for n in BUILTINS if any(r.scenario == n for r in results)]
    if names:
        _, planners = _order(results)
        fig, axs = plt.subplots(2, len(names), figsize=(4.6 * len(names), 7.6), squeeze=False)
        target_phi = {"paper-moving": 190_000, "bare-square": 20_000}
        for c, name in enumerate(names):
            b = next(r.bounds for r in results if r.scenario == name)
            for p_i, planner in enumerate(planners):
                rs = [r for r in results if r.scenario == name and r.planner == planner]
                if not rs:
                    continue
                n = min(len(r.phi) for r in rs)
                style = {"lw": 1.8 if planner == fig_planner else 1.0, "color": f"C{p_i}",
                         "ls": "--" if planner == "lawnmower" else "-"}
                med = [_med(r.phi[k] for r in rs) for k in range(n)]
                axs[0][c].plot(range(n), [np.nan if v is None else v for v in med], label=planner, **style)
                zm = [_med(r.zbar_max[k] for r in rs) for k in range(n)]
                axs[1][c].plot(range(n), [np.nan if v is None else max(v, 0.5) / b["free_area"] for v in zm], **style)
            for ax in axs[:, c]:
                ax.axvline(b["coverage"], color="k", ls=":", lw=1, label="coverage bound")
                if b["rate"] is not None and b["target_speed"] > 0:
                    ax.axvline(b["rate"], color="k", ls="-.", lw=1, label="rate bound")
                ax.grid(alpha=0.3)
                ax.set_xlabel("step k")
            if name in target_phi:
                axs[0][c].axhline(target_phi[name], color="grey", ls="--", lw=0.8, label="issue target")
            axs[0][c].set_yscale("log")
            axs[0][c].set_title(f"{name}: Phi_k (cf. Fig. 7)", fontsize=10)
            axs[0][c].set_ylabel("Phi_k (m2), median over seeds")
            axs[1][c].set_yscale("log")
            axs[1][c].axhline(ZBAR_FRACTION, color="grey", ls=":", lw=0.8)
            axs[1][c].set_title(f"{name}: largest Zbar over the UAVs", fontsize=10)
            axs[1][c].set_ylabel("Zbar / free area, median over seeds")
        for ax in axs[0]:
            ax.legend(fontsize=7)
        save(fig, "phi.png")

    # Fig. 2: the criterion over two UAVs' heading sequences.
    if crit is not None:
        g, seqs, opts = crit["grid"], crit["seqs"], crit["options"]
        fig, ax = plt.subplots(figsize=(7.2, 6.2))
        im = ax.imshow(g.T, origin="lower", cmap="viridis", aspect="auto")
        fig.colorbar(im, ax=ax, label="predicted criterion (m2)")
        lab = [",".join(f"{math.degrees(opts[i]):+.0f}" for i in s) for s in seqs]
        step = max(1, len(seqs) // 13)
        ax.set_xticks(range(0, len(seqs), step), lab[::step], rotation=90, fontsize=7)
        ax.set_yticks(range(0, len(seqs), step), lab[::step], fontsize=7)
        a, b = seqs.index(crit["chosen"][0]), seqs.index(crit["chosen"][1])
        ax.plot(a, b, "r*", ms=14, label="the joint choice")
        lo = np.unravel_index(np.nanargmin(g), g.shape)
        ax.plot(lo[0], lo[1], "wo", mfc="none", ms=12, label="minimum of this slice")
        ax.set_xlabel("UAV 0: heading changes (deg) at k+1, ..., k+h")
        ax.set_ylabel("UAV 1: heading changes (deg)")
        ax.set_title(f"{crit['scenario']}, mpc, k = {crit['step']}: criterion over two UAVs' choices\n"
                     f"(cf. Fig. 2; the other UAVs at their choice)", fontsize=10)
        ax.legend(fontsize=8, loc="upper right")
        save(fig, "criterion.png")
    return written


# --- command line -------------------------------------------------------------------------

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
    p.add_argument("--scenarios", help=f"comma-separated subset of {','.join(SCENARIOS)}, town-sN, town-mN")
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
            print(f"setfleet bench quality: unknown scenario {s!r} (known: {', '.join(SCENARIOS)}, town-sN, town-mN)")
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
                futures = [pool.submit(_run_task, t) for t in tasks]
                for f in as_completed(futures):
                    f.result()  # a failed run stops the bench here
                    bar.update(1)
                results = [f.result() for f in futures]  # in task order
        else:
            for t in tasks:
                results.append(_run_task(t))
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
        print(_grid(("scenario", "disk polygon", "simplification", "total", "front regrows at", "front"),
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
