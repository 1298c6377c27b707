"""Shared bases (issue 13): which sets a UAV sends as cuts of its base, and how it takes
the cuts its neighbours send.

On a complete graph every UAV fuses the same estimates, so every UAV holds the same fused
sets, and predicts them to the same sets k|k-1: its *base* (the predicted sets without
the free space's holes, as the wire carries sets). Each UAV's estimate is that base cut
by its own camera. So a UAV sends, for each set, the region its camera cut from the base
(:func:`setfleet.agents.geometry.cut_from`: tens of vertices where the set has hundreds),
with the digest of its base (:func:`setfleet.protocol.wire.base_digest`); a neighbour that
holds a base of that digest takes the set as base minus the region, and fuses all the
regions cut from its base in one overlay (:func:`setfleet.agents.geometry.meet`).

Soundness. A target lies in every set that claims it (the estimator's invariant), so in
none of the regions (each region is a box minus the set it was cut from), and in the
receiver's own base (the prediction of its own sound fused sets). So base minus the
union of the regions holds it, whoever sent them and whatever the boxes; where the
digests match, the base is the sender's, bit for bit, and base minus a region is the
sender's set. A receiver that does not hold the base (it lost a message, rejoined, or
has other neighbours) cannot rebuild the set, and takes in its place a set that holds
every target the sender's set claims: for a Z_j, its own base Z_j, or its own base Zbar
if it has not detected j (j is then undetected for it too); for a Zbar, which claims
every target the sender has not detected, its own base Zbar joined with its own base
Z_j of each target it has detected and the sender has not (its Zbar alone would lack
those). Only the neighbour's camera of this step is lost to it.

When to send cuts. Only where the scenario asks for them (``[comms] shared_bases``, off
by default: see the README on bare-square), where a UAV and its neighbours hear the
same UAVs (a complete graph without a range:
:func:`setfleet.protocol.graph.fuses_as_its_neighbours`), and
only when its fused sets are, as far as it can tell, those of every neighbour: at the
last fusion every neighbour expected delivered on time, from the base this UAV held, and
nothing came late. Otherwise, and every ``KEY_FRAME_STEPS``
steps whatever the sync, every set goes in full, so a receiver that lost track always
gets back: the fleet's fusion of full sets is the same on every UAV again. Only the
perfect detector's estimates (no layers) take cuts.
"""

from __future__ import annotations

from setfleet.agents import estimator as E
from setfleet.agents import geometry as G
from setfleet.agents import holes as H
from setfleet.protocol.messages import Estimate
from setfleet.protocol.wire import Cut, base_digest

KEY_FRAME_STEPS = 25


class SharedBases:
    """One UAV's base, its sync with its neighbours, and counts of what went which way."""

    def __init__(self, free, enabled: bool):
        self.enabled = enabled
        self.holes = H.Holes(free)  # its own memo: the wire's keeps its pairs
        self.base: E.SetEstimate | None = None
        self.id: bytes | None = None  # the base's digest, named in every estimate
        self.in_sync = True  # at step 0 every UAV starts from the same sets
        self.counts = {"sent": 0, "full": 0, "used": 0, "unresolved": 0}  # sets

    def outgoing(self, predicted: E.SetEstimate, wire: E.SetEstimate, k: int) -> tuple[E.SetEstimate, E.SetEstimate]:
        """(the sets to send, each a set or a Cut; this UAV's own sets as it fuses them,
        each a set or a Based), from its predicted sets k|k-1 and its wire sets k|k.

        A UAV fuses its own sets as its neighbours take them, so that all of them that
        hold the base fuse the same sets, to the same vertices."""
        if not self.enabled:
            return wire, wire
        self.base = H.fill(predicted, self.holes)
        self.id = base_digest(self.base.undetected, self.base.targets)
        if not self.in_sync or k % KEY_FRAME_STEPS == 0:
            self.counts["full"] += 1 + len(wire.targets)
            return wire, wire
        send, mine = {}, {}
        for j, s in [(None, wire.undetected), *sorted(wire.targets.items())]:
            b = self.base.undetected if j is None else self.base.targets.get(j)
            c = None if b is None else G.cut_from(b, s)
            # Worth it when smaller than the set: not for a set that cameras cut all over,
            # nor a new target's (no base of its own).
            if c is not None and G.vertex_count(c) < G.vertex_count(s):
                send[j], mine[j] = Cut(c), G.Based(b, c)
                self.counts["sent"] += 1
            else:
                send[j], mine[j] = s, s
                self.counts["full"] += 1
        return (E.SetEstimate({j: send[j] for j in wire.targets}, send[None]),
                E.SetEstimate({j: mine[j] for j in wire.targets}, mine[None]))

    def holds(self, msg: Estimate) -> bool:
        """Whether this UAV holds the base that msg's cuts are taken from."""
        return self.id is not None and msg.base == self.id

    def resolve(self, msg: Estimate) -> E.SetEstimate:
        """A neighbour's sets, its cuts as Based sets of this UAV's base if it holds the
        base they name, else as sets that hold what they claim (see the module)."""
        cut = [j for j, z in msg.targets.items() if isinstance(z, Cut)]
        if isinstance(msg.undetected, Cut):
            cut.append(None)
        if not cut:
            return E.SetEstimate(msg.targets, msg.undetected)
        held = self.holds(msg)
        self.counts["used" if held else "unresolved"] += len(cut)
        b = self.base

        def take(j: int | None, z):
            if not isinstance(z, Cut):
                return z
            if held:
                return G.Based(b.undetected if j is None else b.targets[j], z.region)
            if j is not None:
                return b.targets.get(j, b.undetected)
            also = [z for t, z in sorted(b.targets.items()) if t not in msg.targets]
            return G.union([b.undetected, *also]) if also else b.undetected

        return E.SetEstimate({j: take(j, z) for j, z in msg.targets.items()}, take(None, msg.undetected))
