r"""Front sweep: systematic coverage that keeps what it has cleared, then pursuit.

The paper's MPC (section 4, :mod:`setfleet.agents.planners.mpc`) looks h = 2 steps ahead. Over
that horizon the only thing that pays is footprint area on Zbar now, so the fleet
neither sweeps the town systematically (static targets: the lawnmower beats it) nor
keeps a cleared region whose border it can defend (moving targets: Zbar grows back
everywhere at the targets' speed, and the fleet ends up circling what it found). This
planner plans on what the sets say at the scale of the whole town:

Lanes
    The area is cut across the sweep direction into one lane per UAV (UAVs take lanes
    in the order of their start position across it; every UAV computes the same cut
    from the scenario). The sweep direction points away from the side of the area the
    fleet starts nearest to.

Static targets: passes, detours, then views
    Each lane is covered by the fewest passes along the sweep direction whose
    footprints leave at most ``GAP`` of a swath between them (slivers that thin hold
    less than 1 % of a town and are wiped by the views that follow). A pass ends as
    soon as its corridor holds no Zbar ahead of the footprint, and is skipped when it
    holds none at all. Ground in the shadow of a building from every pass of its lane
    is known from the map before the flight: a pass turns aside, on the way, to the
    nearby view that sees the most of it (``DETOUR_MIN_M2`` within
    ``DETOUR_REACH_M``), rather than leaving it for a trip back across the town (on
    paper-static: Zbar at 1 % at step 70 instead of 97). What is left then is taken
    by *views*, see Pursuit.

Moving targets: a front
    Each UAV flies a racetrack in its lane, which keeps a front that only moves forward
    where the fleet can hold it: :mod:`setfleet.agents.planners.racetrack` (the loops,
    how they stay in step, and which loop is flown where).

Moving targets, lanes too wide to hold: trackers
    Where the racetracks cannot span their lanes (``holds`` false: 3 UAVs on the paper's
    500 m), a strip between two lanes is never seen, its Zbar grows sideways at the
    targets' speed, and the front stays pinned near the start edge whatever the fleet
    does. Phi is then mostly Zbar, which the fleet cannot shrink, plus the mean set of
    the detected targets, which it can: a target left alone has a set that grows to
    the size of Zbar (paper-moving, seed 1: 196,519 m2 at step 120), a target seen every
    few steps keeps a set about its measurement box. So there the confirmed targets of
    largest set, ``TRACKERS`` at most, each take the nearest UAV still free, which flies
    to its set's centroid and circles the target once found (another set becomes the
    largest as soon as this one is a box again); at least one UAV rides the front
    (:meth:`_track`). A tentative target (an imperfect detector) comes before them
    while its set is small enough for a view to cover, smallest first: it is then
    confirmed, or refuted by q + 1 views that find nothing, before it grows into a set
    no view refutes and that stays in Phi for ever (paper-moving, p 0.8, q 2, 0.05 false
    alarms, seeds 1-4: false alarms older than 30 steps left unproven 24 / 16 / 32 / 24
    -> 11 / 0 / 9 / 2, and Phi lower on every seed). On paper-moving (seeds 1-3) the time-mean Phi over
    steps 100-300 went from 235,593 / 223,417 / 303,414 m2 to 200,344 / 202,752 /
    201,460, with Zbar as before; on the generated towns whose lanes cannot be held
    it fell or stayed (docs/quality/README.md). Lanes that hold keep their UAVs on the
    front: there the front is what clears, and a tracker would let it go.

Pursuit (both)
    Once Zbar is empty on this UAV, and wherever a pass or the front has nothing left,
    the UAV takes views of what is left: :mod:`setfleet.agents.planners.views` (the
    team's sequential greedy assignment, and the tentative targets of an imperfect
    detector).

Decentralised and deterministic: a UAV decides from its own fused sets and from the
poses its neighbours published, never from the truth, with no random draw.
The raster is the planner's own (:mod:`setfleet.agents.raster`): it only steers; the estimator
stays exact and outer.
"""

from __future__ import annotations

import dataclasses
import math

import numpy as np

from setfleet.agents.dynamics import Pose, turn_towards
from setfleet.agents.planners.base import Plan, PlanContext, Planner, rollout
from setfleet.agents.planners.racetrack import LANE_OVERLAP_M, Racetrack
from setfleet.agents.planners.views import T0_S, VIEW_SPACING_M, Views
from setfleet.agents.raster import Grid, FovRaster

CELL_M = 4.0
GAP = 0.02  # passes may leave this fraction of a swath unseen between them
LOOKAHEAD_M = 30.0  # pure pursuit on a pass
DETOUR_MIN_M2 = 150.0  # a pass turns aside for a view of at least this much blind Zbar ...
DETOUR_REACH_M = 60.0  # ... within this distance
TRACKERS = 2  # lanes too wide to hold: at most this many UAVs track (1 measured slightly worse)
TENTATIVE_TRACK_M2 = 5000.0  # ... tentative targets first while their set is this small (about a view's disk)


class SweepPlanner(Racetrack, Planner):
    def __init__(self, scenario, uav, model=None):
        super().__init__(scenario, uav, model)
        u = scenario.uavs
        self.speed, self.period, self.max_turn = u.speed_mps, scenario.period_s, u.max_turn_rad
        self.step_m = self.speed * self.period
        cam = self.model.camera
        self.half_across = u.altitude_m * math.tan(cam.across_rad / 2)
        self.half_along = u.altitude_m * math.tan(cam.along_rad / 2)
        self.swath = 2 * self.half_across
        # Turning radius of the dynamics: a chord of one step per max turn.
        self.radius = self.step_m / (2 * math.sin(self.max_turn / 2)) if self.max_turn > 0 else math.inf
        self.moving = scenario.targets.max_speed_mps > 0
        self.grid = Grid(scenario.bounds, CELL_M)
        self.fovs = FovRaster(scenario, self.grid, self.model.sensor)
        self._frame(scenario)
        self._lanes(scenario)
        self.passes = self._passes()
        self._racetrack()
        # The racetrack spans its lane (a lane at most about two footprints wide): else the
        # front cannot hold, and the detected targets come first (see Trackers).
        self.holds = self.lat + self.swath + 1e-6 >= (self.lane[1] - self.lane[0]) + 2 * LANE_OVERLAP_M
        self.tracking: int | None = None  # the target this UAV tracks (diagnostics)
        self.pass_index = 0
        # What each pass will see (static targets), made from the map before the first step.
        self.pass_sight: list[np.ndarray] | None = None if self.moving else self._pass_views()
        self.unseen_later: tuple[int, np.ndarray] | None = None  # (pass, lane cells no later pass sees)
        self.goal: tuple | None = None  # the view last pursued (diagnostics)
        self.views = Views(scenario, self.model, self.grid, self.fovs, min(self.half_across, self.half_along), self.radius)
        self.views.warm()
        self.mode = "sweep"
        self.last: dict = {}

    # --- the frame: u across the lanes, v along the sweep ----------------------------
    def _frame(self, scenario) -> None:
        xmin, ymin, xmax, ymax = scenario.bounds
        sx = sum(p[0] for p in scenario.uavs.start) / len(scenario.uavs.start)
        sy = sum(p[1] for p in scenario.uavs.start) / len(scenario.uavs.start)
        # The side the fleet starts nearest to; ties prefer the bottom edge.
        sides = [(sy - ymin, 0), (ymax - sy, 1), (sx - xmin, 2), (xmax - sx, 3)]
        side = min(sides)[1]
        # (u, v) = A (x, y): an orthogonal map; v grows away from the start side.
        self.A = {0: np.array([[1.0, 0.0], [0.0, 1.0]]), 1: np.array([[1.0, 0.0], [0.0, -1.0]]),
                  2: np.array([[0.0, 1.0], [1.0, 0.0]]), 3: np.array([[0.0, 1.0], [-1.0, 0.0]])}[side]
        corners = self.A @ np.array([[xmin, xmax, xmin, xmax], [ymin, ymin, ymax, ymax]])
        self.u_lo, self.u_hi = float(corners[0].min()), float(corners[0].max())
        self.v_lo, self.v_hi = float(corners[1].min()), float(corners[1].max())
        self.det = float(round(np.linalg.det(self.A)))
        # Every cell's (u, v), to look at the raster in the frame.
        g = self.grid
        xs, ys = np.meshgrid(g.xs, g.ys)
        uv = np.tensordot(self.A, np.stack([xs, ys]), axes=1)
        self.cell_u, self.cell_v = uv[0], uv[1]

    def to_frame(self, x: float, y: float) -> tuple[float, float]:
        a = self.A
        return a[0, 0] * x + a[0, 1] * y, a[1, 0] * x + a[1, 1] * y

    def to_world(self, u: float, v: float) -> tuple[float, float]:
        a = self.A  # orthogonal: the inverse is the transpose
        return a[0, 0] * u + a[1, 0] * v, a[0, 1] * u + a[1, 1] * v

    def _lanes(self, scenario) -> None:
        n = scenario.uavs.count
        order = sorted(range(n), key=lambda i: (self.to_frame(*scenario.uavs.start[i][:2])[0], i))
        width = (self.u_hi - self.u_lo) / n
        self.lane_of = {uav: order.index(uav) for uav in range(n)}
        k = self.lane_index = self.lane_of[self.uav]
        self.lane = (self.u_lo + k * width, self.u_lo + (k + 1) * width)
        self.in_lane = (self.cell_u >= self.lane[0]) & (self.cell_u < self.lane[1])
        self.cell_lane = np.clip(((self.cell_u - self.u_lo) // width).astype(int), 0, n - 1)

    # --- static: the passes --------------------------------------------------------------
    def _passes(self) -> list[tuple[float, int]]:
        """(u of the pass, direction along v) in the order flown."""
        lo, hi = self.lane
        n = max(1, math.ceil((hi - lo) / (self.swath * (1 + GAP)) - 1e-9))
        spacing = (hi - lo) / n
        us = [lo + spacing * (i + 0.5) for i in range(n)]
        su, _ = self.to_frame(*self.scenario.uavs.start[self.uav][:2])
        if abs(us[-1] - su) < abs(us[0] - su):
            us.reverse()
        return [(uu, 1 if i % 2 == 0 else -1) for i, uu in enumerate(us)]

    def _corridor(self, zbar: np.ndarray, u: float, v_from: float, direction: int) -> int:
        """Zbar cells in a pass's corridor from v_from on, in its direction."""
        sel = zbar & (np.abs(self.cell_u - u) <= self.half_across)
        sel &= (self.cell_v >= v_from) if direction > 0 else (self.cell_v <= v_from)
        return int(np.count_nonzero(sel))

    def _fly_pass(self, pose: Pose, zbar: np.ndarray) -> float | None:
        """The turn that follows the current pass, or None once every pass is done."""
        pu, pv = self.to_frame(pose.x, pose.y)
        while self.pass_index < len(self.passes):
            u, d = self.passes[self.pass_index]
            # What lies ahead of the footprint's leading edge (the cells under it now are
            # being seen): done when nothing is left there.
            lead = pv + d * (self.half_along - CELL_M) if abs(pu - u) < self.half_across else (self.v_lo if d > 0 else self.v_hi)
            end = self.v_hi - self.half_along if d > 0 else self.v_lo + self.half_along
            past_end = (pv >= end) if d > 0 else (pv <= end)
            if self._corridor(zbar, u, lead, d) == 0 or (past_end and abs(pu - u) < self.half_across):
                self.pass_index += 1
                continue
            detour = self._detour(pose, zbar, pv, d)
            if detour is not None:
                self.mode = "detour"
                return turn_towards(pose, *detour)
            tv = pv + d * LOOKAHEAD_M
            if abs(pu - u) >= self.half_across:  # not on the pass yet: aim at its start
                tv = (self.v_lo + self.half_along) if d > 0 else (self.v_hi - self.half_along)
                if (tv - pv) * d < 0:
                    tv = pv + d * LOOKAHEAD_M
            return turn_towards(pose, *self.to_world(u, tv))
        return None

    def _pass_views(self) -> list[np.ndarray]:
        """What each pass will see (its footprints every half step along it), so that a
        pass knows which Zbar no later pass of its lane will."""
        out = []
        for u, d in self.passes:
            seen = np.zeros((self.grid.rows, self.grid.cols), dtype=bool)
            heading = self._angle_to_world(0.0, float(d))
            v = self.v_lo
            while v <= self.v_hi:
                w = self.fovs.visible(*self.to_world(u, v), heading)
                if not w.empty:
                    seen[w.r0 : w.r1, w.c0 : w.c1] |= w.mask
                v += 0.5 * self.step_m
            out.append(seen)
        return out

    def _detour(self, pose: Pose, zbar: np.ndarray, pv: float, d: int) -> tuple[float, float] | None:
        """A view nearby of Zbar that no pass left in the lane will see (ground in a
        building's shadow from every pass), worth ``DETOUR_MIN_M2``: taken now, on the
        way, rather than by a long trip once the passes are done."""
        if self.pass_sight is None:
            self.pass_sight = self._pass_views()
        if self.unseen_later is None or self.unseen_later[0] != self.pass_index:
            later = np.zeros_like(zbar)
            for m in self.pass_sight[self.pass_index + 1 :]:
                later |= m
            self.unseen_later = (self.pass_index, ~later & self.in_lane)
        blind = zbar & self.unseen_later[1]
        # Only what the current pass has already gone by (ahead of it, it may yet see).
        blind &= (self.cell_v <= pv + d * self.half_along) if d > 0 else (self.cell_v >= pv + d * self.half_along)
        if not blind.any():
            return None
        flat = blind.ravel()
        # A view sees only cells within its reach: those that see no blind cell from
        # above (the square around them holds too few) are never worth their raster.
        counts = np.zeros((blind.shape[0] + 1, blind.shape[1] + 1), dtype=np.int32)
        counts[1:, 1:] = blind.cumsum(0).cumsum(1)
        keys = self._detour_keys(pose)
        r0, r1, c0, c1 = self.grid.windows_of(keys * VIEW_SPACING_M, self.views.reach)
        above = self.grid.cell_area * (counts[r1, c1] - counts[r0, c1] - counts[r1, c0] + counts[r0, c0])
        keys = keys[above >= DETOUR_MIN_M2]
        if not len(keys):
            return None
        # What each view sees of the blind cells, all at once (one sum per view).
        seen = [self.views.view(k) for k in map(tuple, keys.tolist())]
        sizes = np.array([len(i) for i in seen], dtype=np.int64)
        value = np.zeros(len(keys))
        if sizes.any():
            starts = np.concatenate([[0], np.cumsum(sizes[sizes > 0])[:-1]])
            value[sizes > 0] = self.grid.cell_area * np.add.reduceat(flat[np.concatenate(seen)].astype(np.int64), starts)
        worth = value >= DETOUR_MIN_M2
        if not worth.any():
            return None
        xs, ys = keys[worth, 0] * VIEW_SPACING_M, keys[worth, 1] * VIEW_SPACING_M
        i = int(np.argmax(value[worth] / (self.views.travel(pose, xs, ys) + T0_S)))  # ties: the first, in key order
        return float(xs[i]), float(ys[i])

    def _detour_keys(self, pose: Pose) -> np.ndarray:
        """The view lattice within ``DETOUR_REACH_M`` of the UAV and inside the area, in
        sorted order (the order :meth:`Views.candidates` gives, so ties go the same way)."""
        xmin, ymin, xmax, ymax = self.scenario.bounds
        kx = range(max(math.ceil(xmin / VIEW_SPACING_M), math.floor((pose.x - DETOUR_REACH_M) / VIEW_SPACING_M)),
                   min(math.floor(xmax / VIEW_SPACING_M), math.ceil((pose.x + DETOUR_REACH_M) / VIEW_SPACING_M)) + 1)
        ky = range(max(math.ceil(ymin / VIEW_SPACING_M), math.floor((pose.y - DETOUR_REACH_M) / VIEW_SPACING_M)),
                   min(math.floor(ymax / VIEW_SPACING_M), math.ceil((pose.y + DETOUR_REACH_M) / VIEW_SPACING_M)) + 1)
        ij = np.array([(i, j) for i in kx for j in ky], dtype=np.int64).reshape(-1, 2)
        near = np.hypot(ij[:, 0] * VIEW_SPACING_M - pose.x, ij[:, 1] * VIEW_SPACING_M - pose.y) <= DETOUR_REACH_M
        return ij[near]

    def _dir_to_frame(self, heading: float) -> tuple[float, float]:
        return self.to_frame(math.cos(heading), math.sin(heading))

    def _angle_to_world(self, du: float, dv: float) -> float:
        x, y = self.to_world(du, dv)
        return math.atan2(y, x)

    # --- trackers: lanes too wide to hold ------------------------------------------------------
    def _track(self, ctx: PlanContext) -> tuple[float, float] | None:
        """Where this UAV goes as a tracker, or None if it is not one (see the module).

        First the tentative targets whose set is still under ``TENTATIVE_TRACK_M2``,
        smallest first, then the confirmed targets, largest set first (the sets that grow
        fastest): ``TRACKERS`` of them each take the nearest member of the team still
        free (travel time to the set's centroid; ties by UAV id), leaving at least one
        member to ride the front. One tracker goes from target to target: once it finds
        one, that set is a box again and another set is the largest."""
        tentative = ctx.sets.tentative or {}
        # New false alarms first, while a view can still cover their set and so refute them.
        small = sorted((z.area, j, z) for j, z in ctx.sets.targets.items() if j in tentative and 0 < z.area <= TENTATIVE_TRACK_M2)
        sets = small + sorted(((z.area, j, z) for j, z in ctx.sets.targets.items() if j not in tentative and not z.is_empty),
                              key=lambda t: (-t[0], t[1]))
        team = self._team(ctx)
        free = dict(team)
        for _, j, z in sets[:TRACKERS]:
            if len(free) <= 1:
                break
            c = z.centroid
            who = min(free, key=lambda u: (float(self.views.travel(free[u], c.x, c.y)), u))
            del free[who]
            if who == self.uav:
                self.tracking = j
                return c.x, c.y
        return None

    # --- the plan -----------------------------------------------------------------------------
    def _team(self, ctx: PlanContext) -> list[tuple[int, Pose]]:
        return sorted([(self.uav, ctx.pose), *((n.uav, n.pose) for n in self._heard(ctx))], key=lambda t: t[0])

    def plan(self, ctx: PlanContext) -> Plan:
        zbar = self.grid.rasterise(ctx.sets.undetected) if not ctx.sets.undetected.is_empty else np.zeros((self.grid.rows, self.grid.cols), dtype=bool)
        turn = front = None
        self.tracking = None
        if self.moving and not self.holds:
            goal = self._track(ctx)
            if goal is not None:
                self.mode = "track"
                turn = turn_towards(ctx.pose, *goal)
        if self.moving:
            front = self._front(zbar, ctx) if turn is None else None
            self._note_front(ctx.step, front, ctx.flags)
            if front is not None:
                self.mode = "front"
                turn = self._ride(ctx.pose, front)
        else:
            turn = self._fly_pass(ctx.pose, zbar)
            if turn is not None:
                self.mode = "pass"
        if turn is None:
            self.mode = "pursue"
            mine = self.views.pursue(ctx, zbar, self._team(ctx))
            if mine is None:
                turn = self._ride(ctx.pose, self.v_lo)  # nothing to see: hold the lane
            else:
                self.goal, gx, gy = mine
                turn = turn_towards(ctx.pose, gx, gy)
        self.last = {"mode": self.mode, "pass": self.pass_index, "goal": self.goal, "tracking": self.tracking, "front": front}
        ahead = self._ride_ahead(ctx.pose, turn, front) if self.mode == "front" else []
        plan = rollout(ctx.pose, (turn, *ahead), self.scenario)
        return dataclasses.replace(plan, flags=self._note_links(ctx)) if self.moving else plan
