r"""Views: where a camera is worth sending, and which UAV of a team goes where.

The sweep (:mod:`setfleet.agents.planners.sweep`) flies passes and racetracks; what they
leave, and everything once Zbar is empty, is taken by *views*. This module values them
on the planner's raster and assigns them.

Pursuit
    Once Zbar is empty on this UAV it has proved that no target is left undetected
    (the prediction of an empty set is empty); the job is then to see the detected
    targets again before their sets grow. Candidate goals are views (a lattice of
    ``VIEW_SPACING_M``, each seeing the disk inscribed in the footprint minus the
    shadows), worth alpha x the Zbar they see plus 1 / |D| of every detected set they
    cover (what Phi would lose if nothing were there); each member of the team (this
    UAV and the neighbours it has heard from) takes in turn, in the order of UAV ids,
    the view of best value / (time + ``T0_S``) that the members before it left, its
    cells then worth nothing to the next. So UAVs with the same information reach the
    same assignment, no two chase the same pocket, a small set is revisited from one
    view and the set of a target lost long ago is swept like Zbar.

Imperfect detectors (issue 12)
    With ``max_misses`` = q > 0 a place leaves Zbar, or a tentative target's set, only
    once seen q + 1 times, and what is left of a tentative target after q views is
    often a sliver along a wall, smaller than a raster cell, so the raster does not see
    it and no view is worth flying to. Once Zbar is down to ``TENTATIVE_AFTER`` of the
    town (before, Zbar, which may hide real targets, is worth more), the tentative
    targets come first: their sets rasterised grown by ``TENTATIVE_GROW_M`` (every cell
    they touch) and each cell worth ``TENTATIVE_WEIGHT`` of Zbar's. A tentative target
    is one of Phi's terms until it is confirmed or refuted, and one more view of its
    last sliver refutes a false alarm (paper-static, p = 0.8, q = 3, 0.05 false alarms,
    seeds 1-8: false alarms older than 30 steps left unproven at step 200 went from 6 to
    0, Zbar at 1 % at the same step 138). What is left last is often a *speck* (under
    ``SPECK_M2``): a millimetre at a building's corner, the margin by which cleared
    ground stops short of the edge of the shadow that corner casts, which no view from
    that side ever clears. A speck is valued exactly, not on the raster: at each view,
    by the share of it cleared from the view and from the circle the UAV flies round its
    goal (``_share``), keeping only the views within ``SPECK_SHARE`` of the best (seeds
    1-16: the last false alarm left unproven, a speck, went; 0 of 16 seeds left one).

Decentralised and deterministic, like the sweep: the values come from this UAV's fused
sets, the team from the poses its neighbours published.
"""

from __future__ import annotations

import json
import math
from collections import OrderedDict

import numpy as np
import shapely
from shapely.geometry.base import BaseGeometry

from setfleet.agents.dynamics import Pose
from setfleet.agents.model import UavModel
from setfleet.agents.planners.base import PlanContext
from setfleet.agents.raster import FovRaster, Grid
from setfleet.protocol.scenario import Scenario
from setfleet.world.sensor import cleared

VIEW_SPACING_M = 8.0  # candidate view positions
MAX_VIEWS = 900  # candidate views per plan, at most (a coarser lattice past that)
T0_S = 4.0  # a goal's score is value / (travel time + T0_S)
TENTATIVE_AFTER = 0.01  # tentative targets come first once Zbar is this fraction of the free space
TENTATIVE_WEIGHT = 20.0  # ... each cell of one worth this many of Zbar's
TENTATIVE_GROW_M = 3.0  # ... rasterised grown by this (a cell's half-diagonal): every cell it touches
SPECK_M2 = 0.1  # a tentative set smaller than this is valued only at the views that exactly clear it ...
SPECK_SHARE = 0.75  # ... and only those that clear nearly as much of it, around them, as the best
WARM_MAX_VIEWS = 5000  # a lattice this small is computed before the first step (a 500 m town: 3,969)


_LATTICES: "OrderedDict[str, dict[tuple[int, int], np.ndarray]]" = OrderedDict()
LATTICES_KEPT = 4  # maps whose lattices a process keeps (a quality bench runs many towns)


def _lattice(scenario: Scenario, grid: Grid, reach: float) -> dict[tuple[int, int], np.ndarray]:
    """The cells each view sees, one dict for every planner of this process that flies
    the same map (in-process runs, UAVs hosted together, a bench's seeds): what a view
    sees depends on the map, the camera, the altitude, the raster and the reach only,
    never on the UAV, so planners that share it decide exactly as apart."""
    d = scenario.data
    sig = json.dumps([d["area"], d["obstacles"], d["sensor"]["fov_full_angle_rad"], d["uavs"]["altitude_m"],
                      grid.cell, list(scenario.bounds), reach], sort_keys=True)
    hit = _LATTICES.get(sig)
    if hit is None:
        hit = _LATTICES[sig] = {}
        if len(_LATTICES) > LATTICES_KEPT:
            _LATTICES.popitem(last=False)
    _LATTICES.move_to_end(sig)
    return hit


class Views:
    """The view lattice of one UAV's planner: what each view sees, and the assignment.

    ``reach`` is the radius of the disk inscribed in the footprint (what a view sees
    whatever the heading), ``radius`` the UAV's turning radius."""

    def __init__(self, scenario: Scenario, model: UavModel, grid: Grid, fovs: FovRaster, reach: float, radius: float):
        self.scenario, self.model, self.grid, self.fovs = scenario, model, grid, fovs
        self.reach, self.radius = reach, radius
        u = scenario.uavs
        self.speed, self.step_m = u.speed_mps, u.speed_mps * scenario.period_s
        self.alpha = scenario.planner.alpha
        wx, wy = scenario.sensor.noise_box_m
        self.box_area = 4.0 * wx * wy
        self.free_area = scenario.free_space.area
        self.seen = _lattice(scenario, grid, reach)  # flat cell indices a view sees (shared, see _lattice)
        self.speck_views: dict[tuple, float] = {}  # (speck's WKB, view x, view y) -> the share of it the view clears
        span = math.ceil(reach / VIEW_SPACING_M) + 1
        # A view sees a block of the mask when they are within a footprint's reach (and
        # a block's diagonal) of each other.
        # For each row offset dy, the column offsets form one run -w..w (a disk).
        self.view_rows = [(dy, max(dx for dx in range(span + 1) if math.hypot(dx, dy) * VIEW_SPACING_M <= reach + 1.5 * VIEW_SPACING_M))
                          for dy in range(-span, span + 1)
                          if math.hypot(0, dy) * VIEW_SPACING_M <= reach + 1.5 * VIEW_SPACING_M]

    def view(self, key: tuple[int, int]) -> np.ndarray:
        """Flat indices of the cells seen from a view position (heading-free: the disk
        inscribed in the footprint, minus the shadows)."""
        hit = self.seen.get(key)
        if hit is not None:
            return hit
        x, y = key[0] * VIEW_SPACING_M, key[1] * VIEW_SPACING_M
        w = self.fovs.visible(x, y, 0.0)
        g = self.grid
        if w.empty:
            out = np.zeros(0, dtype=np.int64)
        else:
            rr, cc = np.nonzero(w.mask)
            rr, cc = rr + w.r0, cc + w.c0
            keep = np.hypot(g.xs[cc] - x, g.ys[rr] - y) <= self.reach
            out = (rr[keep] * g.cols + cc[keep]).astype(np.int64)
        out.flags.writeable = False  # shared by the planners of the map (_lattice)
        self.seen[key] = out
        return out

    def warm(self) -> int:
        """What every view of the lattice sees, computed now (at start-up, from the map
        alone) rather than at the step that first asks: on paper-static the views were
        computed during the run, the largest part of the planner's CPU. A lattice larger
        than ``WARM_MAX_VIEWS`` stays lazy; one another planner of the process has
        computed is there already. Returns the views computed."""
        xmin, ymin, xmax, ymax = self.scenario.bounds
        kx = range(math.ceil(xmin / VIEW_SPACING_M), math.floor(xmax / VIEW_SPACING_M) + 1)
        ky = range(math.ceil(ymin / VIEW_SPACING_M), math.floor(ymax / VIEW_SPACING_M) + 1)
        if len(kx) * len(ky) > WARM_MAX_VIEWS:
            return 0
        n = len(self.seen)
        for i in kx:
            for j in ky:
                self.view((i, j))
        return len(self.seen) - n

    def candidates(self, mask: np.ndarray) -> list[tuple[int, int]]:
        """View positions (lattice keys) within a footprint's reach of a cell of the
        mask, inside the area, in sorted order."""
        g = self.grid
        rr, cc = np.nonzero(mask)
        if len(rr) == 0:
            return []
        xmin, ymin, xmax, ymax = self.scenario.bounds
        k0x, k0y = math.ceil(xmin / VIEW_SPACING_M), math.ceil(ymin / VIEW_SPACING_M)
        nx, ny = math.floor(xmax / VIEW_SPACING_M) - k0x + 1, math.floor(ymax / VIEW_SPACING_M) - k0y + 1
        if nx <= 0 or ny <= 0:
            return []
        span = math.ceil(self.reach / VIEW_SPACING_M) + 1
        occ = np.zeros((ny + 2 * span, nx + 2 * span), dtype=bool)
        bx = np.floor(g.xs[cc] / VIEW_SPACING_M).astype(int) - k0x + span
        by = np.floor(g.ys[rr] / VIEW_SPACING_M).astype(int) - k0y + span
        ok = (bx >= 0) & (bx < occ.shape[1]) & (by >= 0) & (by < occ.shape[0])
        occ[by[ok], bx[ok]] = True
        near = np.zeros((ny, nx), dtype=bool)
        run = np.zeros((occ.shape[0], occ.shape[1] + 1), dtype=np.int32)
        run[:, 1:] = occ.cumsum(1)  # blocks marked in a run of a row: a difference of two sums
        i = np.arange(nx)
        for dy, w in self.view_rows:
            rows = run[span + dy : span + dy + ny]
            near |= (rows[:, span + i + w + 1] - rows[:, span + i - w]) > 0
        iy, ix = np.nonzero(near)
        return sorted(zip((ix + k0x).tolist(), (iy + k0y).tolist()))

    def travel(self, pose: Pose, x, y):
        """Time to bring the UAV over (x, y), scalars or arrays: straight flight after
        turning towards it."""
        dx, dy = np.subtract(x, pose.x), np.subtract(y, pose.y)
        d = np.hypot(dx, dy)
        turn = np.where(d > 1e-6, np.abs((np.arctan2(dy, dx) - pose.heading + math.pi) % (2 * math.pi) - math.pi), 0.0)
        return (d + turn * self.radius) / self.speed

    def pursue(self, ctx: PlanContext, zbar: np.ndarray, team: list[tuple[int, Pose]]) -> tuple[tuple[int, int], float, float] | None:
        """The view this UAV goes for in the team's sequential greedy assignment (see the
        module), as (lattice key, x, y), or None when nothing is worth a view.

        A view is worth what Phi would lose if the camera saw nothing there: alpha x its
        Zbar, plus 1 / |D| of each detected set it covers (a target seen again shrinks
        to its measurement box, one not seen loses what the camera covered: either way
        at least that much goes, up to the box). So a small set is revisited from one
        view, and the set of a target lost long ago is swept like Zbar."""
        weight = self.alpha * zbar.astype(float)
        n = len(ctx.sets.targets)
        # Once Zbar is down to TENTATIVE_AFTER of the town, the tentative targets (D's
        # ids seen once, maybe false alarms) come first: see the module.
        tentative = ctx.sets.tentative or {}
        refute = bool(tentative) and zbar.sum() * self.grid.cell_area <= TENTATIVE_AFTER * self.free_area
        specks: list[BaseGeometry] = []
        for j in sorted(ctx.sets.targets):
            z = ctx.sets.targets[j]
            if z.is_empty:
                continue
            if refute and j in tentative and z.area < SPECK_M2:
                specks.append(z)
                continue
            if refute and j in tentative:
                w = self.grid.window(z.buffer(TENTATIVE_GROW_M))
                if not w.empty:
                    weight[w.r0 : w.r1, w.c0 : w.c1] += w.mask * TENTATIVE_WEIGHT
                continue
            if z.area <= self.box_area:
                continue
            w = self.grid.window(z)
            if not w.empty:
                weight[w.r0 : w.r1, w.c0 : w.c1] += w.mask / n
        flat = weight.ravel()
        want = weight > 0
        for z in specks:
            r, c = self.grid.cell_of(*z.representative_point().coords[0])
            want[r, c] = True
        if not want.any():
            return None
        cands = self.candidates(want)
        if len(cands) > MAX_VIEWS:
            # Large sets: views on a coarser lattice (a footprint is ten spacings wide).
            stride = math.ceil(math.sqrt(len(cands) / MAX_VIEWS))
            cands = [k for k in cands if k[0] % stride == 0 and k[1] % stride == 0]
        views = [(k, self.view(k)) for k in cands]
        views = [(k, idx) for k, idx in views if len(idx)]
        if not views:
            return None
        keys = np.array([k for k, _ in views], dtype=float) * VIEW_SPACING_M
        sizes = np.array([len(idx) for _, idx in views])
        starts = np.concatenate([[0], np.cumsum(sizes)[:-1]])
        cells = np.concatenate([idx for _, idx in views])
        # Each speck, worth TENTATIVE_WEIGHT cells times the share of it a view exactly clears.
        clears = [self._clearing(z, keys) for z in specks]
        for uav, pose in team:
            value = self.grid.cell_area * np.add.reduceat(flat[cells], starts)
            for c in clears:
                value += c * (TENTATIVE_WEIGHT * self.grid.cell_area)
            score = np.where(value > 0, value / (self.travel(pose, keys[:, 0], keys[:, 1]) + T0_S), -1.0)
            i = int(np.argmax(score))  # ties: the first, in the sorted order of the views
            if score[i] <= 0:
                continue
            flat[views[i][1]] = 0.0  # what this member's view takes is not worth the next one's trip
            clears = [c * (1.0 - c[i]) for c in clears if c[i] < 1.0]
            if uav == ctx.uav:
                return views[i][0], float(keys[i, 0]), float(keys[i, 1])
        return None

    def _clearing(self, z: BaseGeometry, keys: np.ndarray) -> np.ndarray:
        """The share of the small set z that each view (positions ``keys``) proves empty,
        exactly: the disk inscribed in the footprint (for any heading), within the area,
        minus the shadows, cleared the way the estimator clears a view
        (:func:`setfleet.world.sensor.cleared`). A raster cell is too coarse for what is
        left of a tentative target at a building's corner: a millimetre that the views
        from one side leave (the margin by which cleared ground stops short of a
        shadow's edge), and only a view from the other side clears."""
        zx, zy = z.representative_point().coords[0]
        near = np.hypot(keys[:, 0] - zx, keys[:, 1] - zy) <= self.reach
        out = np.zeros(len(keys))
        digest = shapely.to_wkb(z)
        for i in np.flatnonzero(near):
            k = (digest, float(keys[i, 0]), float(keys[i, 1]))
            hit = self.speck_views.get(k)
            if hit is None:
                hit = self.speck_views[k] = self._share(float(keys[i, 0]), float(keys[i, 1]), z)
            out[i] = hit
        out[out < SPECK_SHARE * out.max(initial=0.0)] = 0.0  # only the views nearly as good as the best
        return out

    def _share(self, x: float, y: float, z: BaseGeometry) -> float:
        """The mean share of z cleared from (x, y) and from eight points around it at the
        turning radius: a UAV that goes for a goal circles it at that radius, and a place
        leaves a set only once q + 1 views have cleared it."""
        r = self.radius if math.isfinite(self.radius) else 0.5 * self.step_m
        ring = [(r * math.cos(a), r * math.sin(a)) for a in np.arange(8) * (math.pi / 4)]
        return float(np.mean([self._share_from(x + dx, y + dy, z) for dx, dy in [(0.0, 0.0), *ring]]))

    def _share_from(self, x: float, y: float, z: BaseGeometry) -> float:
        sensor, alt = self.model.sensor, self.scenario.uavs.altitude_m
        try:
            disk = shapely.Point(x, y).buffer(self.reach, quad_segs=8)  # inscribed: inside the disk
            fov = disk.intersection(sensor.area)
            shadows = sensor.shadows(x, y, alt, 0.0)  # those on the heading-0 footprint, which holds the disk
            if shadows:
                fov = fov.difference(shapely.union_all(shadows))
            seen = cleared(fov, self.scenario.free_space)
            if seen.covers(z):
                return 1.0
            return float(z.intersection(seen).area / z.area) if z.area > 0 else 0.0
        except shapely.errors.GEOSException:
            return 0.0  # this view only steers: worth nothing rather than a planner that stops
