r"""A boolean raster of ground-plane sets, for the planner's prediction path only.

The estimator keeps exact (outer) polygons; the planner only has to *compare* candidate
trajectories, many times per step, so it works on a grid of square cells: a cell
belongs to a set when its centre does. Three operations matter:

- :meth:`Grid.rasterise`: a polygon or multipolygon (with holes) into a boolean mask,
  by an even-odd scanline fill done with numpy only (every ring edge flips the parity
  of the cells to the right of where it crosses a cell-centre row; a cumulative sum
  along the row gives the fill). Cost grows with the number of edge-row crossings,
  i.e. with the perimeter, not with the area or the number of vertices squared.
- :class:`Window`: a mask on a rectangle of cells (a footprint, a target set), so that
  the operations on small sets stay small.
- :class:`FovRaster`: the visible footprint of a camera pose (paper section 3, eq 15):
  the footprint quadrilateral minus the Blinn shadow of each building that can fall
  on it, both filled on the footprint's window, cached by quantised pose.
"""

from __future__ import annotations

import math
from collections import OrderedDict

import numpy as np
import shapely
from shapely.geometry.base import BaseGeometry

from setfleet.protocol.scenario import Scenario
from setfleet.world.sensor import SensorModel, shadow

DEFAULT_CELL_M = 4.0
# Where a cell's sample point lies in the cell, as a fraction of its side: a little off
# the centre, so that round coordinates (building walls, the area's border, at which
# the estimator leaves slivers of zero area) never fall exactly on a sample row.
SAMPLE_X, SAMPLE_Y = 0.5 + 0.0137, 0.5 + 0.0291


class Window:
    """``mask`` covers rows r0 .. r1 - 1 and columns c0 .. c1 - 1 of a grid. Immutable by use."""

    __slots__ = ("r0", "c0", "r1", "c1", "mask")

    def __init__(self, r0: int, c0: int, mask: np.ndarray):
        self.r0, self.c0, self.mask = r0, c0, mask
        self.r1, self.c1 = r0 + mask.shape[0], c0 + mask.shape[1]

    def __repr__(self) -> str:
        return f"Window(rows {self.r0}..{self.r1}, cols {self.c0}..{self.c1}, {self.count()} cells)"

    @property
    def empty(self) -> bool:
        return self.mask.size == 0

    def count(self) -> int:
        return int(np.count_nonzero(self.mask))


EMPTY_WINDOW = Window(0, 0, np.zeros((0, 0), dtype=bool))


def overlap(a: Window, b: Window) -> tuple[slice, slice, slice, slice] | None:
    """Slices (a rows, a cols, b rows, b cols) of the common rectangle, or None."""
    r0, r1 = max(a.r0, b.r0), min(a.r1, b.r1)
    c0, c1 = max(a.c0, b.c0), min(a.c1, b.c1)
    if r0 >= r1 or c0 >= c1:
        return None
    return (slice(r0 - a.r0, r1 - a.r0), slice(c0 - a.c0, c1 - a.c0), slice(r0 - b.r0, r1 - b.r0), slice(c0 - b.c0, c1 - b.c0))


class Grid:
    """Square cells of ``cell`` metres over ``bounds``; row index along y, column along x.

    A cell belongs to a set when its sample point (``SAMPLE_X``, ``SAMPLE_Y`` of the
    way across) does.
    """

    def __init__(self, bounds: tuple[float, float, float, float], cell: float = DEFAULT_CELL_M):
        xmin, ymin, xmax, ymax = bounds
        self.x0, self.y0, self.cell = float(xmin), float(ymin), float(cell)
        self.cols = max(1, math.ceil((xmax - xmin) / cell - 1e-9))
        self.rows = max(1, math.ceil((ymax - ymin) / cell - 1e-9))
        self.cell_area = cell * cell
        xs = self.x0 + (np.arange(self.cols) + SAMPLE_X) * cell
        ys = self.y0 + (np.arange(self.rows) + SAMPLE_Y) * cell
        self.xs, self.ys = xs, ys
        # Cells whose sample lies in the area (the last row / column may stick out).
        self.inside = (ys <= ymax)[:, None] & (xs <= xmax)[None, :]

    # --- indices ------------------------------------------------------------------
    def col_range(self, xlo: float, xhi: float) -> tuple[int, int]:
        """Columns whose centre may lie in [xlo, xhi], clipped to the grid."""
        c0 = math.floor((xlo - self.x0) / self.cell - SAMPLE_X)
        c1 = math.ceil((xhi - self.x0) / self.cell - SAMPLE_X) + 1
        return max(0, c0), min(self.cols, c1)

    def row_range(self, ylo: float, yhi: float) -> tuple[int, int]:
        r0 = math.floor((ylo - self.y0) / self.cell - SAMPLE_Y)
        r1 = math.ceil((yhi - self.y0) / self.cell - SAMPLE_Y) + 1
        return max(0, r0), min(self.rows, r1)

    def window_of(self, bounds: tuple[float, float, float, float]) -> tuple[int, int, int, int]:
        r0, r1 = self.row_range(bounds[1], bounds[3])
        c0, c1 = self.col_range(bounds[0], bounds[2])
        return r0, max(r0, r1), c0, max(c0, c1)

    def windows_of(self, xy: np.ndarray, half: float) -> tuple[np.ndarray, ...]:
        """:meth:`window_of` of the squares of half-side ``half`` around points (n, 2), at once."""
        x, y = xy[:, 0], xy[:, 1]
        c0 = np.clip(np.floor((x - half - self.x0) / self.cell - SAMPLE_X), 0, self.cols).astype(np.int64)
        c1 = np.clip(np.ceil((x + half - self.x0) / self.cell - SAMPLE_X) + 1, 0, self.cols).astype(np.int64)
        r0 = np.clip(np.floor((y - half - self.y0) / self.cell - SAMPLE_Y), 0, self.rows).astype(np.int64)
        r1 = np.clip(np.ceil((y + half - self.y0) / self.cell - SAMPLE_Y) + 1, 0, self.rows).astype(np.int64)
        return r0, np.maximum(r0, r1), c0, np.maximum(c0, c1)

    def cell_of(self, x: float, y: float) -> tuple[int, int]:
        """(row, column) of the cell that holds (x, y), clipped to the grid."""
        r = min(self.rows - 1, max(0, math.floor((y - self.y0) / self.cell)))
        c = min(self.cols - 1, max(0, math.floor((x - self.x0) / self.cell)))
        return r, c

    def centre(self, r: int, c: int) -> tuple[float, float]:
        return float(self.xs[c]), float(self.ys[r])

    # --- filling ------------------------------------------------------------------
    def fill_edges(self, edges: np.ndarray, r0: int, r1: int, c0: int, c1: int) -> np.ndarray:
        """Even-odd fill of closed rings given as edges (n, 4: ax, ay, bx, by) on a window."""
        nr, nc = r1 - r0, c1 - c0
        if nr <= 0 or nc <= 0 or len(edges) == 0:
            return np.zeros((max(nr, 0), max(nc, 0)), dtype=bool)
        ax, ay, bx, by = edges[:, 0], edges[:, 1], edges[:, 2], edges[:, 3]
        lo, hi = np.minimum(ay, by), np.maximum(ay, by)
        # Rows whose sample y is in [lo, hi): half-open, so a vertex on a row counts once.
        rs = np.ceil((lo - self.y0) / self.cell - SAMPLE_Y).astype(np.int64)
        re = np.ceil((hi - self.y0) / self.cell - SAMPLE_Y).astype(np.int64)
        rs = np.maximum(rs, r0)
        re = np.minimum(re, r1)
        n = re - rs
        keep = n > 0
        if not keep.any():
            return np.zeros((nr, nc), dtype=bool)
        ax, ay, bx, by, rs, n = ax[keep], ay[keep], bx[keep], by[keep], rs[keep], n[keep]
        tot = int(n.sum())
        idx = np.repeat(np.arange(len(n)), n)
        offs = np.arange(tot) - np.repeat(np.cumsum(n) - n, n)
        rows = rs[idx] + offs
        yc = self.y0 + (rows + SAMPLE_Y) * self.cell
        axi, ayi = ax[idx], ay[idx]
        xc = axi + (yc - ayi) * (bx[idx] - axi) / (by[idx] - ayi)
        # First column whose sample is strictly right of the crossing.
        cf = np.floor((xc - self.x0) / self.cell - SAMPLE_X).astype(np.int64) + 1
        cf = np.clip(cf, c0, c1) - c0
        flat = (rows - r0) * (nc + 1) + cf
        acc = np.bincount(flat, minlength=nr * (nc + 1)).reshape(nr, nc + 1)
        return (np.cumsum(acc, axis=1)[:, :nc] & 1).astype(bool)

    def rasterise(self, g: BaseGeometry, window: tuple[int, int, int, int] | None = None) -> np.ndarray:
        """The cells of the window (default: the whole grid) whose sample point is in g."""
        r0, r1, c0, c1 = window if window is not None else (0, self.rows, 0, self.cols)
        if g.is_empty:
            return np.zeros((r1 - r0, c1 - c0), dtype=bool)
        return self.fill_edges(ring_edges(g), r0, r1, c0, c1)

    def window(self, g: BaseGeometry) -> Window:
        """g on its own bounding window."""
        if g.is_empty:
            return EMPTY_WINDOW
        w = self.window_of(g.bounds)
        return Window(w[0], w[2], self.rasterise(g, w))

    def coarse_count(self, mask: np.ndarray, factor: int) -> np.ndarray:
        """Blocks of factor x factor cells: how many cells of the block are in the mask."""
        rr, cc = math.ceil(self.rows / factor), math.ceil(self.cols / factor)
        pad = np.zeros((rr * factor, cc * factor), dtype=np.int32)
        pad[: self.rows, : self.cols] = mask
        return pad.reshape(rr, factor, cc, factor).sum(axis=(1, 3))


def ring_edges(g: BaseGeometry) -> np.ndarray:
    """Every edge of every ring of a (multi)polygon, shape (n, 4)."""
    rings = shapely.get_rings(shapely.get_parts(g))
    if len(rings) == 0:
        return np.zeros((0, 4))
    coords, ring_idx = shapely.get_coordinates(rings, return_index=True)
    # Consecutive coordinates of the same ring form an edge (rings are closed).
    same = ring_idx[1:] == ring_idx[:-1]
    return np.hstack([coords[:-1][same], coords[1:][same]])


def convex_hull_ccw(pts: list[list[float]]) -> np.ndarray:
    """Andrew's monotone chain on a few points: the hull's vertices, counter-clockwise."""
    p = sorted(map(tuple, pts))
    if len(p) <= 2:
        return np.asarray(p, dtype=float)

    def half(seq):
        out: list = []
        for q in seq:
            while len(out) >= 2 and (out[-1][0] - out[-2][0]) * (q[1] - out[-2][1]) - (out[-1][1] - out[-2][1]) * (q[0] - out[-2][0]) <= 0:
                out.pop()
            out.append(q)
        return out

    lower, upper = half(p), half(reversed(p))
    return np.asarray(lower[:-1] + upper[:-1], dtype=float)


def in_convex(hull: np.ndarray, xs: np.ndarray, ys: np.ndarray) -> np.ndarray:
    """Cells (rows ys, columns xs) whose centre is inside a convex CCW polygon (boundary in)."""
    if len(hull) < 3:
        return np.zeros((len(ys), len(xs)), dtype=bool)
    q = hull
    e = np.empty_like(q)
    e[:-1] = q[1:] - q[:-1]
    e[-1] = q[0] - q[-1]  # edge vectors
    # cross(e, p - q) >= 0 for every edge: e_x (y - q_y) - e_y (x - q_x)
    a = e[:, 0, None] * (ys[None, :] - q[:, 1, None])  # (E, rows)
    b = e[:, 1, None] * (xs[None, :] - q[:, 0, None])  # (E, cols)
    return ((a[:, :, None] - b[:, None, :]) >= 0).all(axis=0)


def polygon_edges(pts: np.ndarray) -> np.ndarray:
    """The edges of the closed polygon through pts (n, 2)."""
    return np.hstack([pts, np.roll(pts, -1, axis=0)])


class FovRaster:
    """Visible footprints on a grid (paper section 3), cached.

    The footprint alone is invariant by translation, so its mask is cached by heading
    (quantised to ``ang_q`` rad) and by the pose's offset within its cell (quantised to
    1/``sub`` of a cell), then moved to the pose's cell: the error is at most
    cell/(2 sub) in position and ang_q/2 in heading. The shadow of each building whose
    shadow may fall on the footprint (a bounding-box test) is then removed exactly as
    the world does it (:func:`setfleet.world.sensor.shadow`, eq 15). Whole visible footprints are
    also cached by pose (``pos_q`` m, ``ang_q`` rad), which pays off because the tree of
    one step's candidate poses shares a level with the next step's.
    """

    def __init__(self, scenario: Scenario, grid: Grid, sensor: SensorModel | None = None,
                 pos_q: float = 0.25, ang_q: float = math.radians(0.5), sub: int = 8, cache_size: int = 8192):
        self.grid = grid
        self.sensor = sensor or SensorModel.from_scenario(scenario)
        self.z = scenario.uavs.altitude_m
        self.pos_q, self.ang_q, self.sub = pos_q, ang_q, sub
        self.n_ang = max(1, round(2 * math.pi / ang_q))
        self.cache: OrderedDict[tuple[int, int, int], Window] = OrderedDict()
        self.fp_cache: dict[tuple[int, int, int], tuple[int, int, np.ndarray]] = {}
        self.cache_size = cache_size
        self.hits = self.misses = 0
        cam = self.sensor.camera
        self.radius = math.hypot(self.z * math.tan(cam.across_rad / 2), self.z * math.tan(cam.along_rad / 2))
        self.K = math.ceil(self.radius / grid.cell) + 2
        self.local = Grid((-self.K * grid.cell, -self.K * grid.cell, (self.K + 1) * grid.cell, (self.K + 1) * grid.cell), grid.cell)
        self.obstacles = []
        for o in self.sensor.obstacles:
            v = o.vertex_array
            tall = bool(np.any(v[:, 2] >= self.z * (1 - 1e-6)))
            scale = math.inf if tall else self.z / (self.z - float(v[:, 2].max()))
            # Eq 15 with z3 = 0: a vertex v projects to v + a (u - v), a = -v3 / (z - v3),
            # i.e. to v (1 + r) - r u with r = v3 / (z - v3).
            ratio = None if tall else v[:, 2] / (self.z - v[:, 2])
            self.obstacles.append((o, scale, o.footprint.bounds, v[:, :2] * (1 + ratio[:, None]) if ratio is not None else None, ratio))
        self.all_inside = bool(grid.inside.all())
        # Every shadow point is at least as far from the UAV's ground point as the building
        # is (it is u + s (f - u), f in the footprint, s >= 1), so only buildings within
        # the footprint's circumradius of u can shadow it: index them on coarse cells.
        xmin, ymin, xmax, ymax = grid.x0, grid.y0, grid.x0 + grid.cols * grid.cell, grid.y0 + grid.rows * grid.cell
        self.idx_cell = 25.0
        self.idx_x0, self.idx_y0 = xmin - self.radius, ymin - self.radius
        nx = math.ceil((xmax - xmin + 2 * self.radius) / self.idx_cell)
        ny = math.ceil((ymax - ymin + 2 * self.radius) / self.idx_cell)
        half = self.idx_cell * math.sqrt(0.5)
        self.index: list[list[tuple]] = []
        for iy in range(ny):
            for ix in range(nx):
                cx = self.idx_x0 + (ix + 0.5) * self.idx_cell
                cy = self.idx_y0 + (iy + 0.5) * self.idx_cell
                near = []
                for ob in self.obstacles:
                    fb = ob[2]
                    dx = max(fb[0] - cx, 0.0, cx - fb[2])
                    dy = max(fb[1] - cy, 0.0, cy - fb[3])
                    if math.hypot(dx, dy) <= self.radius + half + 1e-6:
                        near.append(ob)
                self.index.append(near)
        self.idx_nx, self.idx_ny = nx, ny

    def _near(self, x: float, y: float) -> list[tuple]:
        ix = math.floor((x - self.idx_x0) / self.idx_cell)
        iy = math.floor((y - self.idx_y0) / self.idx_cell)
        if 0 <= ix < self.idx_nx and 0 <= iy < self.idx_ny:
            return self.index[iy * self.idx_nx + ix]
        return self.obstacles

    def prefill(self, headings) -> int:
        """Compute the footprint masks of these headings for every offset in a cell."""
        n = 0
        for h in headings:
            ha = round(h / self.ang_q) % self.n_ang
            for fx in range(self.sub):
                for fy in range(self.sub):
                    if (fx, fy, ha) not in self.fp_cache:
                        self._footprint(fx, fy, ha)
                        n += 1
        return n

    def key(self, x: float, y: float, heading: float) -> tuple[int, int, int]:
        return (round(x / self.pos_q), round(y / self.pos_q), round(heading / self.ang_q) % self.n_ang)

    def visible(self, x: float, y: float, heading: float) -> Window:
        k = self.key(x, y, heading)
        w = self.cache.get(k)
        if w is not None:
            self.hits += 1
            self.cache.move_to_end(k)
            return w
        self.misses += 1
        w = self._compute(x, y, heading)
        self.cache[k] = w
        if len(self.cache) > self.cache_size:
            self.cache.popitem(last=False)
        return w

    def _footprint(self, fx: int, fy: int, ha: int) -> tuple[int, int, np.ndarray]:
        """The footprint mask for a pose at offset (fx, fy)/sub in cell (0, 0) of ``local``."""
        key = (fx, fy, ha)
        hit = self.fp_cache.get(key)
        if hit is not None:
            return hit
        s = self.grid.cell
        px, py, h = (fx + 0.5) / self.sub * s, (fy + 0.5) / self.sub * s, ha * self.ang_q
        pts = np.asarray(self.sensor.camera.footprint(px, py, self.z, h).exterior.coords)[:-1]
        lg = self.local
        r0, r1, c0, c1 = lg.window_of((*pts.min(axis=0), *pts.max(axis=0)))
        mask = lg.fill_edges(polygon_edges(pts), r0, r1, c0, c1)
        mask.flags.writeable = False
        out = (r0 - self.K, c0 - self.K, mask)
        self.fp_cache[key] = out
        return out

    def _compute(self, x: float, y: float, heading: float) -> Window:
        g = self.grid
        s = g.cell
        fxc, fyc = (x - g.x0) / s, (y - g.y0) / s
        cx, cy = math.floor(fxc), math.floor(fyc)
        fx = min(self.sub - 1, int((fxc - cx) * self.sub))
        fy = min(self.sub - 1, int((fyc - cy) * self.sub))
        dr, dc, m = self._footprint(fx, fy, round(heading / self.ang_q) % self.n_ang)
        r0, c0 = cy + dr, cx + dc
        r1, c1 = r0 + m.shape[0], c0 + m.shape[1]
        rr0, cc0, rr1, cc1 = max(r0, 0), max(c0, 0), min(r1, g.rows), min(c1, g.cols)
        if rr0 >= rr1 or cc0 >= cc1:
            return EMPTY_WINDOW
        mask = m[rr0 - r0 : rr1 - r0, cc0 - c0 : cc1 - c0]
        if not self.all_inside:
            mask = mask & g.inside[rr0:rr1, cc0:cc1]
        # The footprint's extent on the ground, for the shadow test.
        xlo, xhi = g.x0 + cc0 * s, g.x0 + cc1 * s
        ylo, yhi = g.y0 + rr0 * s, g.y0 + rr1 * s
        copied = not self.all_inside
        xs, ys = g.xs[cc0:cc1], g.ys[rr0:rr1]
        for o, scale, fb, base, ratio in self._near(x, y):
            if math.isinf(scale):
                sb = (-math.inf, -math.inf, math.inf, math.inf)
            else:
                # The shadow lies in the hull of the building's footprint and of its image
                # scaled by z / (z - height) from the UAV's ground point.
                sb = (min(fb[0], x + (fb[0] - x) * scale), min(fb[1], y + (fb[1] - y) * scale),
                      max(fb[2], x + (fb[2] - x) * scale), max(fb[3], y + (fb[3] - y) * scale))
            if sb[2] < xlo or sb[0] > xhi or sb[3] < ylo or sb[1] > yhi:
                continue
            if base is None:  # as tall as the UAV: the world's outer bound of the shadow
                sh = shadow(o, x, y, self.z, self.sensor.reach)
                cut = g.fill_edges(ring_edges(sh), rr0, rr1, cc0, cc1) if not sh.is_empty else None
            else:
                hull = convex_hull_ccw((base - ratio[:, None] * np.array([x, y])).tolist())
                cut = in_convex(hull, xs, ys)
            if cut is None or not cut.any():
                continue
            if not copied:
                mask = mask.copy()
                copied = True
            mask &= ~cut
        if copied:
            mask.flags.writeable = False
        return Window(rr0, cc0, mask)
