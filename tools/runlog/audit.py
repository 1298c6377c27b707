"""``setfleet check``: recompute a run's guarantees from its MCAP log alone.

For every UAV's estimate and fused sets at every step, every true target must lie in
its set (Z_j when detected, Zbar otherwise). Phi_k is recomputed from the sets and
compared with what each UAV published; the first step at which every target is in some
UAV's D is found. Nothing from the run but the log is used. A set of an estimate sent
as a cut of the sender's base (shared bases, issue 13) claims that no target lies inside
the cut, and that is what is checked for it.

With an imperfect detector (issue 12) the guarantee is "every target missed at most
``sensor.max_misses`` times is in every set that claims it": containment is checked
for the targets whose ``misses`` in ``world/truth`` are within that bound (the others
are counted apart), and the false alarms the world made (``world/truth``
``false_alarms``) are counted, with what the UAVs made of them: still tentative,
proven false, or (wrongly) confirmed. The layers are checked too: a set's C_l holds
every target missed at most l times, so a target missed n times so far (``misses``
counts the misses of that step's views too) must be in C_l for every l from n to q,
in every message that carries ``layers``: every estimate (and the fused messages of
logs written before 16 Dec, which carried them too).

The recorder's refusals (its ``rejections`` metadata) are reported too: a message it
refused is not in the log, so its sets go unchecked. In a run without intruders there
should be none.
"""

from __future__ import annotations

import math
from collections import defaultdict
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import shapely
from mcap.exceptions import McapError

from setfleet.protocol.messages import Detections, Estimate, Fused, ProtocolError, Truth, decode_for_key
from setfleet.protocol.wire import Cut
from setfleet.tools.runlog.mcaplog import REJECTIONS_METADATA, SCENARIO_METADATA, iter_messages, read_metadata
from setfleet.protocol.scenario import ScenarioError, parse_scenario

PHI_REL_TOL = 1e-6


@dataclass
class Violation:
    step: int
    uav: int
    kind: str  # estimate | fused, with " C_l" when the set is the layer C_l (l < q) of an imperfect detector, " cut" for a cut (shared bases)
    target: int
    distance_m: float  # from the truth to the set it should be in


@dataclass
class AuditReport:
    path: str
    steps: int = 0
    uavs: int = 0
    targets: int = 0
    checks: int = 0
    violations: list[Violation] = field(default_factory=list)
    breaches: list[str] = field(default_factory=list)  # contract breaches
    phi: list[float | None] = field(default_factory=list)  # fleet Phi_k, eq 5
    undetected_area: list[float | None] = field(default_factory=list)
    all_detected_step: int | None = None
    first_detected: dict[int, int] = field(default_factory=dict)  # target -> first step in some D
    flags_first: dict[int, dict[int, int]] = field(default_factory=dict)  # flag bit -> uav -> first step its fused sets hold it
    messages: dict[str, int] = field(default_factory=dict)  # kind -> count
    scenario_name: str = ""
    alpha: float = 1.0
    truth_steps: list[int] = field(default_factory=list)  # steps that have a world/truth
    served: set = field(default_factory=set)  # (uav, step) with detections
    fused_at: set = field(default_factory=set)  # (uav, step) with fused sets
    unfinished: list[tuple[int, int]] = field(default_factory=list)  # (uav, step) served, never fused
    rejected: dict[str, int] = field(default_factory=dict)  # kind -> messages the recorder refused
    max_misses: int = 0  # sensor.max_misses of the scenario (q)
    detector: bool = False  # the scenario's detector is imperfect
    beyond_q: int = 0  # checks skipped: a target missed more than q times (the world never does that)
    phantoms: dict[int, tuple[int, int]] = field(default_factory=dict)  # false alarm id -> (step, uav)
    last_fused: dict[int, Fused] = field(default_factory=dict)  # uav -> its last fused sets
    last_step: int = -1
    # Fused sets that hold a building whole. Outer all the same (no target is in a
    # building), so no violation; but a published set lies in the free space, and Phi
    # would count the building's area. (uav, step, set) of the first few, and the count.
    in_buildings: list[tuple[int, int, str]] = field(default_factory=list)
    in_buildings_count: int = 0
    building_points: tuple = ((), ())  # a point inside each building, x and y

    def detector_summary(self) -> dict:
        """Tentative targets, false alarms proven and targets confirmed, over the fleet at
        the end of the run (an id counts once if some UAV has it so), and the phantoms."""
        tentative, proven, confirmed, held = set(), set(), set(), set()
        for m in self.last_fused.values():
            t = set(m.tentative or {})
            tentative |= t
            proven |= set(m.proven_false or ())
            confirmed |= set(m.targets) - t
            held |= set(m.targets)
        tentative -= confirmed | proven
        old = {j for j, (k, _) in self.phantoms.items() if k <= self.last_step - 30}
        return {
            "max_misses": self.max_misses,
            "false_alarms_made": len(self.phantoms),
            "tentative": len(tentative),
            "false_alarms_proven": len(proven),
            "targets_confirmed": len(confirmed - set(self.phantoms)),
            "phantoms_confirmed": len(confirmed & set(self.phantoms)),
            "phantoms_over_30_steps_unproven": len(old - proven),
            # unproven and in no UAV's D: folded back into Zbar (estimator.fold)
            "phantoms_folded": len(set(self.phantoms) - proven - held),
            "checks_beyond_max_misses": self.beyond_q,
        }

    @property
    def complete(self) -> bool:
        """Every step of the scenario is in the log (a run stopped early is not)."""
        return self.truth_steps == list(range(self.steps))

    @property
    def ok(self) -> bool:
        return not self.violations and not self.breaches

    def containment(self) -> dict[str, int]:
        return {"checks": self.checks, "violations": len(self.violations), "fused_sets_holding_a_building": self.in_buildings_count}

    def text(self) -> str:
        lines = [
            f"log        {self.path}",
            f"scenario   {self.scenario_name}: {self.steps} steps, {self.uavs} UAVs, {self.targets} targets",
            "messages   " + ", ".join(f"{k} {v}" for k, v in sorted(self.messages.items())),
            f"contain    {self.checks} checks, {len(self.violations)} violations",
        ]
        if self.in_buildings_count:
            lines.append(f"free space {self.in_buildings_count} fused sets hold a building whole (outer, but Phi counts "
                         f"its area); first (uav, step, set): {self.in_buildings[:5]}")
        if self.rejected:
            lines.append("rejected   by the recorder, so not checked: "
                         + ", ".join(f"{k} {v}" for k, v in sorted(self.rejected.items())))
        if self.unfinished:
            # Not a breach: a UAV back from a freeze abandons the step it was stopped in.
            lines.append(f"note       served but never fused (uav, step): {self.unfinished[:10]}")
        if not self.complete:
            last = self.truth_steps[-1] if self.truth_steps else None
            lines.append(f"steps      {len(self.truth_steps)} of {self.steps} in the log (last {last}): the run ended early")
        for v in self.violations[:10]:
            lines.append(f"  VIOLATION step {v.step} uav {v.uav} {v.kind}: target {v.target} {v.distance_m:.3g} m outside")
        final = next((p for p in reversed(self.phi) if p is not None), None)
        lines.append(f"detected   all {self.targets} by step {self.all_detected_step}" if self.all_detected_step is not None
                     else f"detected   {len(self.first_detected)} of {self.targets} targets, never all")
        if final is not None:
            lines.append(f"phi        first {self.phi[0]:.1f}, final {final:.1f}")
        if self.detector:
            d = self.detector_summary()
            lines.append(f"detector   q = {d['max_misses']}; false alarms made {d['false_alarms_made']}, proven "
                         f"{d['false_alarms_proven']}, tentative {d['tentative']}, confirmed phantoms "
                         f"{d['phantoms_confirmed']}; targets confirmed {d['targets_confirmed']}"
                         + (f"; {d['checks_beyond_max_misses']} checks skipped (a target missed more than q times)"
                            if d["checks_beyond_max_misses"] else ""))
        for b in self.breaches[:10]:
            lines.append(f"  BREACH {b}")
        if len(self.breaches) > 10:
            lines.append(f"  ... and {len(self.breaches) - 10} more breaches")
        lines.append("result     OK" if self.ok else "result     FAILED")
        return "\n".join(lines)


def audit(path: str | Path) -> AuditReport:
    rep = AuditReport(str(path))
    try:
        meta = read_metadata(path)
    except (McapError, OSError, ValueError) as exc:
        rep.breaches.append(f"not a readable MCAP file ({exc}); a log cut short by a crash can be mended with 'setfleet salvage'")
        return rep
    if SCENARIO_METADATA not in meta or "toml" not in meta[SCENARIO_METADATA]:
        rep.breaches.append("no 'scenario' metadata record with key 'toml'")
        return rep
    try:
        sc = parse_scenario(meta[SCENARIO_METADATA]["toml"], "log metadata")
    except ScenarioError as exc:
        rep.breaches.append(f"scenario metadata: {exc}")
        return rep
    for kind, n in meta.get(REJECTIONS_METADATA, {}).items():
        if n.isdigit() and int(n) > 0:
            rep.rejected[kind] = int(n)
    rep.scenario_name, rep.steps, rep.uavs, rep.targets = sc.name, sc.steps, sc.uavs.count, sc.targets.count
    rep.alpha = sc.planner.alpha
    rep.max_misses, rep.detector = sc.sensor.max_misses, sc.sensor.imperfect
    rep.phi = [None] * sc.steps
    rep.undetected_area = [None] * sc.steps
    blocked = shapely.get_parts(shapely.box(*sc.area.bounds).difference(sc.free_space))
    inside = shapely.get_coordinates(shapely.point_on_surface(blocked)) if len(blocked) else np.empty((0, 2))
    rep.building_points = (inside[:, 0], inside[:, 1])
    counts: dict[str, int] = defaultdict(int)

    step_msgs: list = []
    current = None
    try:
        for m in iter_messages(path):
            counts[m.kind] += 1
            try:
                msg = decode_for_key(m.rest, m.data, m.encoding)
            except ProtocolError as exc:
                rep.breaches.append(f"{m.topic}: {exc}")
                continue
            if current is not None and msg.step != current:
                _audit_step(rep, current, step_msgs)
                step_msgs = []
            current = msg.step
            step_msgs.append(msg)
    except (McapError, OSError, ValueError) as exc:
        rep.breaches.append(f"log unreadable part-way: {exc}")
    if current is not None:
        _audit_step(rep, current, step_msgs)
    rep.messages = dict(counts)
    t = rep.truth_steps
    if not t:  # an audit that checked nothing proves nothing: not OK
        rep.breaches.append("no step with its world/truth in the log: nothing to audit")
    if t and t != list(range(t[-1] + 1)):
        missing = sorted(set(range(t[-1] + 1)) - set(t))
        rep.breaches.append(f"steps without world/truth before the last one: {missing[:10]}")
    # A UAV served at a step publishes its fused sets for it, unless it died or froze there.
    last_seen = defaultdict(lambda: -1)
    for uav, k in rep.served:
        last_seen[uav] = max(last_seen[uav], k)
    for uav, k in sorted(rep.served - rep.fused_at):
        if k < last_seen[uav]:
            rep.unfinished.append((uav, k))
    return rep


def _audit_step(rep: AuditReport, k: int, msgs: list) -> None:
    truths = [m for m in msgs if isinstance(m, Truth)]
    sets = [m for m in msgs if isinstance(m, Estimate)]
    if not 0 <= k < rep.steps:
        rep.breaches.append(f"a message of step {k}, outside 0..{rep.steps - 1}")
        return
    if len(truths) != 1:
        if sets:
            rep.breaches.append(f"step {k}: {len(truths)} world/truth messages")
        return
    truth = truths[0]
    rep.truth_steps.append(k)
    for m in msgs:
        if isinstance(m, Detections):
            rep.served.add((m.uav, k))
        elif isinstance(m, Fused):
            rep.fused_at.add((m.uav, k))
    pts = {j: shapely.Point(x, y) for j, x, y in truth.targets}
    over = set()
    misses = None
    if truth.misses is not None:
        misses = {j: n for (j, _, _), n in zip(truth.targets, truth.misses)}
        over = {j for j, n in misses.items() if n > rep.max_misses}
    for f in truth.false_alarms or ():
        rep.phantoms.setdefault(f.id, (k, f.uav))
    rep.last_step = k
    fused_phi, fused_area, detected = [], [], set()
    for m in sets:
        kind = "fused" if isinstance(m, Fused) else "estimate"
        if isinstance(m, Fused):
            rep.last_fused[m.uav] = m
            bits = m.flags
            while bits:
                bit = bits & -bits
                rep.flags_first.setdefault(bit, {}).setdefault(m.uav, k)
                bits ^= bit
        for j, p in pts.items():
            if j in over:  # beyond the bound the estimator is given: no guarantee
                rep.beyond_q += 1
                continue
            s = m.targets.get(j, m.undetected)
            rep.checks += 1
            if isinstance(s, Cut):
                # Sent as the sender's base minus this region: what it claims is that no
                # target is inside it (the base is the prediction of its fused sets, checked).
                if s.region.contains(p):
                    rep.violations.append(Violation(k, m.uav, f"{kind} cut", j, float(s.region.boundary.distance(p))))
            elif not s.covers(p):
                rep.violations.append(Violation(k, m.uav, kind, j, float(s.distance(p)) if not s.is_empty else math.inf))
            if m.layers is not None and misses is not None:
                # C_l holds every target missed at most l times: so this one, in C_l
                # for every l from its misses so far up to q (C_q is s, above).
                low = m.layers.targets[j] if j in m.targets else m.layers.undetected
                for layer in range(misses[j], len(low)):
                    c = low[layer]
                    rep.checks += 1
                    if not c.covers(p):
                        rep.violations.append(Violation(k, m.uav, f"{kind} C_{layer}", j,
                                                        float(c.distance(p)) if not c.is_empty else math.inf))
        if isinstance(m, Fused):
            xs, ys = rep.building_points
            if len(xs):
                for name, g in (("undetected", m.undetected), *((f"target {j}", z) for j, z in sorted(m.targets.items()))):
                    if not g.is_empty and shapely.contains_xy(g, xs, ys).any():
                        rep.in_buildings_count += 1
                        if len(rep.in_buildings) < 20:
                            rep.in_buildings.append((m.uav, k, name))
            n = len(m.targets)
            phi = sum(z.area for z in m.targets.values()) / max(1, n) + rep.alpha * m.undetected.area
            if not math.isclose(phi, m.phi, rel_tol=PHI_REL_TOL, abs_tol=1e-6):
                rep.breaches.append(f"step {k} uav {m.uav}: published phi {m.phi} but its sets give {phi}")
            fused_phi.append(phi)
            fused_area.append(m.undetected.area)
            detected |= set(m.targets)
    if fused_phi:
        rep.phi[k] = sum(fused_phi) / len(fused_phi)
        rep.undetected_area[k] = sum(fused_area) / len(fused_area)
    for j in detected & set(pts):  # a false alarm's id is no target
        rep.first_detected.setdefault(j, k)
    if rep.all_detected_step is None and pts and set(pts) <= detected:
        rep.all_detected_step = k
