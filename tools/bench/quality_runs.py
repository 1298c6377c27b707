"""The runs of ``setfleet bench quality`` (:mod:`setfleet.tools.bench.quality`, whose
docstring is the reference): its scenarios and planners, one audited run and its figures
(beside the bounds of :mod:`setfleet.tools.bench.quality_bounds`), and the MPC's
criterion grid (Fig. 2)."""

from __future__ import annotations

import contextlib
import copy
import math
import re
import statistics
import tempfile
import time
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from setfleet.tools.bench.quality_bounds import bounds_of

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
_FAULT = re.compile(r"^(?P<base>.+)-(?:drop(?P<drop>\d{1,3})|ring(?P<ring>\d{1,5}))$")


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


def variant(name: str) -> tuple[str, dict] | None:
    """A scenario under a fault: ``VARIANTS``, or any built-in or generated town followed
    by ``-drop<P>`` (P % of the links dropped, 0-100) or ``-ring<R>`` (a ring whose links
    reach R m), so that a fault can be swept without editing the bench: the base's steps,
    its seeds."""
    if name in VARIANTS:
        return VARIANTS[name]
    m = _FAULT.match(name)
    if m is None or not (m["base"] in BUILTINS or _TOWN.match(m["base"])):
        return None
    if m["drop"] is not None:
        return (m["base"], {"faults": {"drop_probability": int(m["drop"]) / 100}}) if int(m["drop"]) <= 100 else None
    return (m["base"], {"comms": {"graph": "ring", "range_m": float(m["ring"])}}) if int(m["ring"]) > 0 else None


def known_scenario(name: str) -> bool:
    return name in BUILTINS or variant(name) is not None or _TOWN.match(name) is not None


def scenario_doc(name: str, planner: str, seed: int, steps: int | None = None, static_steps: int = STATIC_STEPS,
                 keep_positions: bool = False) -> dict:
    """The scenario document of one run (not yet validated)."""
    from setfleet.tools.bench.towns import draw_town
    from setfleet.protocol.scenario import load_scenario

    base, changes = variant(name) or (name, {})
    m = _TOWN.match(base)
    if m:
        kind = "static" if m.group(1) == "s" else "moving"
        doc = draw_town(int(m.group(2)), kind, None if seed == 1 or keep_positions else seed).doc
        if seed != 1:
            doc["seed"] = seed
    else:
        doc = copy.deepcopy(load_scenario(base).data)
        doc["seed"] = seed
        if seed != 1 and not keep_positions:
            doc["targets"].pop("positions", None)
    for section, kv in changes.items():
        doc.setdefault(section, {}).update(kv)
    doc["name"] = name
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
        doc["steps"] = RUN_STEPS.get(name, RUN_STEPS.get(base, doc["steps"]))
    return doc


def scenario_for(name: str, planner: str, seed: int, steps: int | None = None, static_steps: int = STATIC_STEPS,
                 keep_positions: bool = False):
    from setfleet.protocol.scenario import from_dict

    return from_dict(scenario_doc(name, planner, seed, steps, static_steps, keep_positions))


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
        len(pw), ms(statistics.median(pw)) if pw else math.nan, ms(quantile(pw, 0.99)),
        ms(statistics.median(pc)) if pc else math.nan, ms(quantile(pc, 0.99)),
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


def ms(s: float) -> float:
    return 1e3 * s


def run_task(task) -> RunResult:
    return run_one(*task)


def quantile(xs: list[float], q: float) -> float:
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

