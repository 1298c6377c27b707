"""The plots of ``setfleet bench speed``: the cost per step of the long run, and the scaling."""

from __future__ import annotations

from pathlib import Path

from setfleet.agents.node import MAX_SET_VERTICES, MAX_TARGET_VERTICES


def plot_long(lr, path: Path) -> None:
    """The long run's cost and vertex counts per step (``lr``: a :class:`~setfleet.tools.bench.speed_report.LongRun`)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    import numpy as np

    def smooth(xs, w=25):
        x = np.asarray(xs, float) * 1000
        if len(x) < w:
            return x
        return np.convolve(x, np.ones(w) / w, mode="valid")

    fig, (a, b) = plt.subplots(2, 1, figsize=(9, 7), sharex=True)
    k = np.arange(1, len(lr.wall) + 1)
    for xs, lab in ((lr.wall, "wall per step"), (lr.cpu, "CPU per step (whole process)"), (lr.uav, "UAV phases per step (slowest UAV)")):
        s = smooth(xs)
        a.plot(k[: len(s)] + (len(k) - len(s)) // 2, s, label=lab)
    a.axvspan(100, 200, color="0.85", label="steps 100-200")
    a.axvspan(len(k) - 100, len(k), color="0.7", alpha=0.5, label="last 100 steps")
    a.set_ylabel("ms (25-step moving mean)")
    a.set_title(f"Cost per step, paper-moving in-process, {lr.steps} steps")
    a.legend(loc="upper left", fontsize=8)
    a.set_ylim(bottom=0)
    ks = sorted(lr.vertices)
    b.plot(ks, [lr.vertices[s][0] for s in ks], label="Zbar (largest over UAVs)")
    b.plot(ks, [lr.vertices[s][1] for s in ks], label="Z_j (largest)")
    b.axhline(MAX_SET_VERTICES, color="k", ls="--", lw=1, label=f"Zbar cap: MAX_SET_VERTICES = {MAX_SET_VERTICES}")
    b.axhline(MAX_TARGET_VERTICES, color="0.5", ls=":", lw=1, label=f"Z_j cap: MAX_TARGET_VERTICES = {MAX_TARGET_VERTICES}")
    b.set_xlabel("step k")
    b.set_ylabel("vertices")
    b.legend(loc="lower right", fontsize=8)
    b.set_ylim(bottom=0)
    fig.tight_layout()
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=110)
    plt.close(fig)


def plot_scaling(rows: list[dict], path: Path, rtf_targets: dict[str, float], rss_target_mb: float) -> None:
    """Realtime factor and memory against fleet size, the targets drawn in (24 UAVs by graph)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, (a, b) = plt.subplots(1, 2, figsize=(11, 4.2))
    ns = sorted({r["uavs"] for r in rows})
    for g, style in zip(sorted({r["graph"] for r in rows}), ("-", "--", ":", "-.")):
        rs = sorted((r for r in rows if r["graph"] == g), key=lambda r: r["uavs"])
        n = [r["uavs"] for r in rs]
        a.plot(n, [r["rtf_proc"] or float("nan") for r in rs], "o" + style, color="C0", label=f"processes, {g} graph")
        a.plot(n, [r["rtf_inproc"] or float("nan") for r in rs], "s" + style, color="C1", label=f"in-process, {g} graph")
        hosted = [r for r in rs if r.get("rtf_hosted")]
        if hosted:
            a.plot([r["uavs"] for r in hosted], [r["rtf_hosted"] for r in hosted], "D" + style, color="C4",
                   label=f"UAVs hosted together, {g} graph")
        b.plot(n, [r["rss_uav"] or float("nan") for r in rs], "o" + style, color="C0", label=f"UAV process (largest), {g}")
        b.plot(n, [r["rss_recorder"] or float("nan") for r in rs], "v" + style, color="C2", label=f"recorder, {g}")
        b.plot(n, [r["rss_inproc"] or float("nan") for r in rs], "s" + style, color="C1", label=f"in-process (whole fleet), {g}")
        b.plot(n, [r["rss_world"] or float("nan") for r in rs], "^" + style, color="C3", label=f"world, {g}")
    for (g, t), ls in zip(sorted(rtf_targets.items()), (":", "-.")):
        a.axhline(t, color="k", ls=ls, lw=1, label=f"target for 24 UAVs, {g} graph: {t:g}x")
    b.axhline(rss_target_mb, color="k", ls=":", lw=1, label=f"target per UAV: {rss_target_mb:g} MB")
    for ax in (a, b):
        ax.set_xscale("log", base=2)
        ax.set_xticks(ns, [str(x) for x in ns])
        ax.set_xlabel("UAVs (area grows with the fleet: 3 UAVs per 500 m tile)")
        ax.legend(fontsize=7)
    a.set_yscale("log")
    a.set_ylabel("realtime factor")
    a.set_title("Realtime factor")
    b.set_ylabel("peak resident memory (MB)")
    b.set_title("Memory")
    fig.tight_layout()
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=110)
    plt.close(fig)
