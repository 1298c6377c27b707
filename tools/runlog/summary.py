"""``summary.json`` (docs/architecture.md section 5) and the table printed after a run."""

from __future__ import annotations

import json
from pathlib import Path

from setfleet.agents.planners.racetrack import LOSSY_FLAG
from setfleet.tools.runlog.audit import AuditReport


def build(report: AuditReport, run_id: str, wall_s: float, period_s: float, **extra) -> dict:
    steps_done = sum(1 for p in report.phi if p is not None)
    return {
        "run_id": run_id,
        "scenario": report.scenario_name,
        "steps": report.steps,
        "uavs": report.uavs,
        "targets": report.targets,
        "all_detected_step": report.all_detected_step,
        "phi": report.phi,
        "undetected_area": report.undetected_area,
        "containment": report.containment(),
        "wall_s": wall_s,
        "realtime_factor": (steps_done * period_s / wall_s) if wall_s > 0 else None,
        "first_detected": {str(j): k for j, k in sorted(report.first_detected.items())},
        "contract_breaches": len(report.breaches),
        **({"detector": report.detector_summary()} if report.detector else {}),
        # The planners' flags for the fleet (the estimate's ``flags``): when each was first
        # held, and by when every UAV that held it did.
        **({"fleet_flags": {str(bit): {"first_step": min(by.values()), "uavs": len(by), "last_uav_step": max(by.values())}
                            for bit, by in sorted(report.flags_first.items())}} if report.flags_first else {}),
        **extra,
    }


def write(out_dir: Path, summary: dict) -> Path:
    path = out_dir / "summary.json"
    path.write_text(json.dumps(summary, indent=2) + "\n", encoding="utf-8")
    return path


def table(summary: dict) -> str:
    phi = [p for p in summary["phi"] if p is not None]
    det = summary.get("first_detected", {})
    rows = [
        ("scenario", summary["scenario"]),
        ("run id", summary["run_id"]),
        ("targets detected", f"{len(det)} of {summary['targets']}"
         + (f" (all by step {summary['all_detected_step']})" if summary["all_detected_step"] is not None else "")),
        ("first detections", ", ".join(f"{j}@{k}" for j, k in det.items()) or "-"),
        ("final Phi", f"{phi[-1]:.1f}" if phi else "-"),
        ("containment", f"{summary['containment']['checks']} checks, {summary['containment']['violations']} violations"
         + (f"; {held} fused sets hold a building whole (Phi counts it)"
            if (held := summary["containment"].get("fused_sets_holding_a_building")) else "")),
        ("wall time", f"{summary['wall_s']:.2f} s"),
        ("steps per second", f"{len(phi) / summary['wall_s']:.1f}" if summary["wall_s"] > 0 else "-"),
        ("realtime factor", f"{summary['realtime_factor']:.1f} x" if summary["realtime_factor"] else "-"),
    ]
    if "detector" in summary:
        d = summary["detector"]
        rows.append(("detector", f"q = {d['max_misses']}: {d['targets_confirmed']} targets confirmed, {d['tentative']} "
                                 f"tentative, {d['false_alarms_proven']} of {d['false_alarms_made']} false alarms proven"
                                 + (f", {d['phantoms_folded']} folded into Zbar" if d.get("phantoms_folded") else "")))
    for bit, f in summary.get("fleet_flags", {}).items():
        rows.append((f"fleet flag {bit}", f"held from step {f['first_step']}, by {f['uavs']} of {summary['uavs']} UAVs"
                                         f" from step {f['last_uav_step']}" + (" (the sweep's: lossy links)" if bit == str(LOSSY_FLAG) else "")))
    if "messages_published" in summary:
        rows.append(("messages", f"{summary['messages_published']} published, {summary['messages_recorded']} recorded"))
    if summary.get("rejected"):
        rows.append(("rejected", ", ".join(f"{k} {v}" for k, v in sorted(summary["rejected"].items()))))
    if summary.get("geometry_repairs"):
        rows.append(("GEOS redone", ", ".join(f"{k} {v}" for k, v in sorted(summary["geometry_repairs"].items()))
                     + " (invalid results, redone outer)"))
    w = max(len(r[0]) for r in rows)
    return "\n".join(f"{a:<{w}}  {b}" for a, b in rows)
