"""The plots of ``setfleet bench quality``, like the paper's Figs. 2-7
(:mod:`setfleet.tools.bench.quality`)."""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np

from setfleet.tools.bench.quality_report import med, order
from setfleet.tools.bench.quality_runs import BUILTINS, SNAPSHOT_TRAIL, ZBAR_FRACTION, RunResult, scenario_for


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
        _, planners = order(results)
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
                phi_med = [med(r.phi[k] for r in rs) for k in range(n)]
                axs[0][c].plot(range(n), [np.nan if v is None else v for v in phi_med], label=planner, **style)
                zm = [med(r.zbar_max[k] for r in rs) for k in range(n)]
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

