r"""The racetrack a lane's UAV flies on the front of moving targets (the sweep planner's,
:mod:`setfleet.agents.planners.sweep`).

The front
    Zbar of moving targets grows back wherever its border meets cleared ground, at the
    targets' speed (a little faster: our outer approximations add to it). Each UAV
    flies a racetrack in its lane: two straights along the sweep direction, one near
    each edge of the lane, joined by U-turns of a fixed number of steps whose lateral
    offset makes the two footprints span the lane. The down straight comes down until
    its last footprint reaches ``FRONT_BACK_M`` behind the front (the lowest Zbar in
    the town), and so does the first footprint of the up straight; the up straight
    climbs ``STRAIGHT_M`` past it. Every column of a lane is seen once a loop, over a
    band deeper than a footprint, so the front moves forward by what a loop clears
    minus what grows back meanwhile (flying along the front instead, the sketch of
    issue 11, sees a footprint's depth per visit). Two things measured as essential:
    neighbouring lanes loop in opposite senses, so that both fly over their common edge
    at the same time and in the same direction (one sense for all: the front never
    held), and every lane rides the same front, so that loops keep the same length and
    stay in phase. A neighbour's estimate that does not come (a dropped link) would put
    one loop a step out whenever the front jumps, and the fleet lost the front at 5 %
    drops: each UAV announces its racetrack's next steps, and the views a late
    neighbour took there are guessed at the front first; and on a graph limited by
    range the lanes heard of only through others are left out of it (:meth:`_front`).
    When a lane is clear its UAV pursues what is left elsewhere. A lane wider than two
    footprints cannot be held this way (3 UAVs on 500 m), nor ground no straight sees;
    the front then holds where it can.

The tight loop and the long loop
    The long loop's up straight climbs ``STRAIGHT_M`` past its first footprint; the tight
    loop's turns as soon as that footprint is flown, so that a loop is its two U-turns
    and a step or two of straight (12-14 steps against 19-20). It gains about as much a
    loop (28-32 m against 36-40): what a longer straight adds at the top of the band is
    lost in the column that only the down straights see, which is then seen later and
    regrows for longer. bare-square empties at step 192 instead of 227, and on a 300 m
    ring at 194 instead of 229. It has less margin, so it is flown only where it holds
    (``tight``): a column is seen once a loop, through one footprint's depth, which must
    cover the loop's climb (two steps) and what Zbar regrows over two U-turns and two
    steps, with ``TIGHT_SLACK_M`` to spare. With the bare square's U-turns of 5 steps it
    held up to 4.2 m/s and lost the front from 4.4 m/s, where the long loop still
    empties Zbar; paper-moving-4 (5 m/s) flies the long loop. It is flown only while it
    pays, too (:meth:`_tight_now`): not while the front stands still. Where many links
    drop (40 %) it loses the front that the long loop holds more often than not: a fleet
    that lost many estimates in its first steps flies the long loop from ``AGREE_STEP``
    on, every UAV at that step, on a flag they all pass on (``flags`` in the
    estimate, :meth:`_tight_now`).
"""

from __future__ import annotations

import math

import numpy as np

from setfleet.agents.dynamics import Pose, step, turn_towards
from setfleet.agents.planners.base import Neighbour, PlanContext

STALE_STEPS = 10  # neighbours last heard of longer ago are not in the team
LANE_OVERLAP_M = 1.5  # a racetrack's footprints reach this far into the next lane
FRONT_BACK_M = 12.0  # a straight's lowest sample sees this far behind the front
STRAIGHT_M = 30.0  # the long loop's up straights climb this far past their first sample (the tight loop's: 0)
TIGHT_SLACK_M = 2.0  # the tight loop is flown where a footprint's depth covers its climb and regrowth with this to spare
LOSSY_FLAG = 1  # the bit of Estimate.flags for "links lose many estimates" (:meth:`_tight_now`):
LOSSY_STEPS = 6  # a UAV raises it at this step if, over the steps 1 to this one,
LOSSY_SHARE = 0.35  # at least this share of the estimates it expected of the UAVs it hears came late;
AGREE_STEP = 10  # a fleet that knows of it flies the long loop from this step on
STUCK_STEPS = 40  # ... and the front's highest of the last this many steps beats that of the ones before
TOP_MARGIN_M = 5.0  # at the far edge the racetrack rides this far past the last footprint
TRACK_LOOKAHEAD_M = 20.0  # pure pursuit on a racetrack's straight
HEADING_TOL = 0.3  # a U-turn starts once the heading is this close to the straight's
PLAN_AHEAD_STEPS = 5  # on the front, the steps of the racetrack a UAV announces (3 lost the tight loop at 30 % drops; 6-10 the same as 5)


class Racetrack:
    """The racetrack of the planner's lane, mixed into
    :class:`setfleet.agents.planners.sweep.SweepPlanner`, whose frame (``to_frame``,
    ``to_world``, ``det``, ``v_hi``, the cells' ``cell_v`` and ``cell_lane``), lane
    (``lane``, ``lane_index``, ``lane_of``, ``in_lane``), camera (``half_along``,
    ``swath``, ``fovs``, ``grid``) and dynamics (``speed``, ``period``, ``step_m``,
    ``max_turn``) it flies in. :meth:`_racetrack` sets it up; :meth:`_front` reads the
    front a step, :meth:`_ride` flies it, :meth:`_ride_ahead` is what the UAV announces."""

    def _racetrack(self) -> None:
        """Every lane's racetrack: two straights along v, joined by U-turns of ``turns``
        steps of pi / turns each, whose lateral offset ``lat`` spans the lane.

        Lanes alternate the sense of their loops (even lanes clockwise in the frame),
        so that two neighbours fly over their common edge at the same time and in the
        same direction: Zbar cannot slip from one lane into the other behind the front
        (loops of one sense measured far worse: the front never held).
        """
        need = (self.lane[1] - self.lane[0]) - self.swath + 2 * LANE_OVERLAP_M
        k = max(2, math.ceil(math.pi / self.max_turn - 1e-9)) if self.max_turn > 0 else 2
        # A U-turn of k steps of pi / k moves the UAV step x cot(pi / 2k) across; the
        # straights must stay within a swath of each other, or a strip between is never seen.
        while self.step_m / math.tan(math.pi / (2 * k)) < need and self.step_m / math.tan(math.pi / (2 * (k + 1))) <= self.swath - 2 * LANE_OVERLAP_M:
            k += 1
        self.turns = k
        self.lat = self.step_m / math.tan(math.pi / (2 * k))
        self.sense = 1 if self.lane_index % 2 == 0 else -1
        cu = 0.5 * (self.lane[0] + self.lane[1])
        self.up_u, self.down_u = cu - self.sense * self.lat / 2, cu + self.sense * self.lat / 2
        self.phase, self.phase_step = "up", 0
        # The tight loop (see the module) climbs two steps a loop of two U-turns and two
        # steps; a column is seen once a loop, through one footprint's depth, which must
        # then cover the climb and what Zbar regrows meanwhile.
        vt = self.scenario.targets.max_speed_mps
        self.tight = vt > 0 and vt * (2 * k + 2) * self.period <= 2 * self.half_along - 2 * self.step_m - TIGHT_SLACK_M
        self.fronts: dict[int, float] = {}  # step -> the front ridden then, over the last 2 STUCK_STEPS
        self.front_moves = True  # the front rose over the last STUCK_STEPS (:meth:`_note_front`)
        self.lossy = False  # the fleet raised LOSSY_FLAG, and it is AGREE_STEP (:meth:`_tight_now`)
        self.expected = self.missed = 0  # this UAV's neighbours' estimates over steps 1 to LOSSY_STEPS, and those late

    def _heard(self, ctx: PlanContext) -> list[Neighbour]:
        """The other UAVs of the team: those heard of within ``STALE_STEPS``."""
        return [n for n in ctx.neighbours if n.uav != self.uav and ctx.step - n.step <= STALE_STEPS]

    def _front(self, zbar: np.ndarray, ctx: PlanContext) -> float | None:
        """The fleet's front: the lowest v of Zbar anywhere, None once this lane is
        clear. Every lane rides the same front, so the loops of neighbouring lanes keep
        the same length and stay in phase over their common edges (a front per lane, or
        one per kind of straight, let them drift apart and measured worse). The lanes
        are those of the team, the UAVs this one hears (:meth:`_team`): on a graph
        limited by range, a lane heard of only through others holds Zbar that is hops
        old here, regrown and without the jumps of its last loops, and the fleet's
        minimum over it pulled every loop low and out of step; without it the fleet
        flies as on the complete graph (docs/quality/README.md, *Lanes heard of only
        through others*).

        A neighbour whose estimates of the last steps have not come (a dropped link) has
        taken views since that this UAV's Zbar does not show, and at the front they are
        what matters: the lowest Zbar is most often the bottom of the tongue that the
        down straights clear together, and the front jumps a loop's worth at the step
        they do. A UAV that misses one of those views rides the old bottom a step longer,
        ends its loop a step after its neighbours and stays out of step with them for
        good. So the front is read from Zbar less the views each late neighbour took as
        far as one can guess: where it announced it would be (the next steps of its
        racetrack, :meth:`_ride_ahead`), and past them flying straight on. The guess
        only steers (the estimator never sees it; the sets stay outer). With every link
        up no neighbour is late, and the front is what it was (docs/quality/README.md,
        *A late neighbour's view*).
        """
        if not (zbar & self.in_lane).any():
            return None
        heard = self._heard(ctx)
        lanes = {self.lane_index} | {self.lane_of[n.uav] for n in heard if n.uav in self.lane_of}
        if len(lanes) < len(self.lane_of):  # lanes this UAV hears of only through others: left out
            zbar = zbar & np.isin(self.cell_lane, sorted(lanes))
        late = [n for n in heard if n.step < ctx.step]
        if late:
            guessed = zbar.copy()
            for n in late:  # the order does not matter: each takes its views out
                p = n.pose
                for i in range(1, ctx.step - n.step + 1):
                    if i < len(n.plan):  # where it said it would be
                        x, y = n.plan[i]
                        p = Pose(x, y, math.atan2(y - p.y, x - p.x))
                    else:
                        p = step(p, 0.0, self.speed, self.period, self.max_turn)
                    w = self.fovs.visible(p.x, p.y, p.heading)
                    if not w.empty:
                        guessed[w.r0 : w.r1, w.c0 : w.c1] &= ~w.mask
            if guessed.any():  # a guess that clears everything is no front
                zbar = guessed
        return float(self.cell_v[zbar].min())

    def _ride(self, pose: Pose, front: float) -> float:
        """One step of the racetrack: the down straights come down until their last
        footprint reaches ``FRONT_BACK_M`` behind the front, and so, one step higher
        (a U-turn climbs one step), does the first footprint of the up straights; the up
        straights climb ``STRAIGHT_M`` past that first footprint (the long loop), or not
        at all (the tight loop, see the module). At the far edge the up straight climbs
        at least until the down straight's first footprint, a step below where the top
        U-turn starts, reaches past the edge: else the top of the column that only the
        down straights see is never seen (the tight loop circled below it for good)."""
        pu, pv = self.to_frame(pose.x, pose.y)
        hu, hv = self._dir_to_frame(pose.heading)
        cap = self.v_hi - self.half_along + TOP_MARGIN_M
        low = min(front + self.half_along - FRONT_BACK_M, cap)
        v_bottom, v_top = low - self.step_m, low + (0.0 if self._tight_now() else STRAIGHT_M)
        if low >= cap:
            v_top = max(v_top, cap + self.step_m)
        # The frame's turn to the right, in the world (the frame may be a reflection).
        right = -self.sense * self.det
        step_turn = math.pi / self.turns
        if self.phase in ("top", "bottom"):
            self.phase_step += 1
            if self.phase_step < self.turns:
                return right * step_turn
            self.phase = "down" if self.phase == "top" else "up"
        if self.phase == "up":
            if pv >= v_top and hv > math.cos(HEADING_TOL):
                self.phase, self.phase_step = "top", 0
                return right * step_turn
            return turn_towards(pose, *self.to_world(self.up_u, max(pv, v_bottom) + TRACK_LOOKAHEAD_M))
        if pv <= v_bottom and hv < -math.cos(HEADING_TOL):
            self.phase, self.phase_step = "bottom", 0
            return right * step_turn
        return turn_towards(pose, *self.to_world(self.down_u, min(pv, v_top) - TRACK_LOOKAHEAD_M))

    def _tight_now(self) -> bool:
        """The tight loop where it holds (``tight``), while the front moves on, and not
        on a graph the fleet knows to be lossy.

        A front pinned beside a building (town-m1) is held a little lower by the tight
        loop than by the long one, whose straights see further past it: time-mean Zbar
        over steps 100-300 3-7 % higher on seeds 1 and 3. So the long loop is flown
        while the front stands still.

        The links: the tight loop has less margin to win back a loop that a late
        estimate put a step out. With 40 % of the links dropped it loses the front that
        the long loop holds: on bare-square, 10 seeds, the tight loop throughout 0.87 x
        the lawnmower's Phi (Zbar empty on 3), the long loop from the first step 0.53 x
        (9 of 10), every UAV changing to it at step 10 0.56 x. Without drops the tight
        loop empties Zbar at step 192, the long one at 227. But the UAVs must change
        together: a lane that changes loops alone falls out of step with its neighbours
        for good, and each UAV misses estimates of its own (measured: a UAV flying the
        long loop for 20 steps after each estimate it missed, with 5 and 10 % drops,
        emptied Zbar at 290-363 or never; every UAV deciding alone at step 60 from its
        share of late estimates, never). So the fleet changes at one step,
        ``AGREE_STEP``, on a flag that every UAV passes on (``LOSSY_FLAG`` in the
        estimate's ``flags``): a UAV raises it at step ``LOSSY_STEPS`` if it found
        ``LOSSY_SHARE`` of the estimates it expected late, and a flag of that step has 4
        steps to reach every UAV, over every path of the graph. The share, not any miss:
        with 10 and 20 % drops the tight loop empties the bare square at 192-193, and the
        long loop on any miss by step 5 took 224-226, Phi up to 24 % higher. With 4 UAVs
        a UAV hears 18 estimates by step 6; at 40 % drops it finds 7 of them late (35 %)
        about 2 times in 3, and at least one UAV of 4 does 98 times in 100; at 20 %
        about 1 in 20 does, and one of 4 about 1 in 5 (which then costs the long loop,
        no more). Measured on bare-square, 10 seeds each (docs/quality/README.md, *A
        loop the fleet changes together*): with 40 % drops the fleet flies, run for run,
        what every UAV changing at step 10 flew, Phi over steps 100-300 132,394 m2 by
        the median, 0.56 x the lawnmower's, Zbar empty on 6; with 30 % the flag on 8,
        Phi 109,116 against 122,664 for the tight loop throughout (better on 4 seeds,
        worse on 4), Zbar empty on 10 against 8; with 10 %, Zbar empty at 192-193 on
        each. Flying the long loop until ``AGREE_STEP`` instead, and the tight one after
        where no flag is known, gave a Phi 4 % lower at 40 % and Zbar empty on 9 of 10,
        but without drops it emptied the bare square at 209, past issue 11's 200. On
        seven generated towns with 40 % drops the flag is a wash (Phi 0.95-1.11 x the
        tight loop's by town, 1.00 by the median; their fronts are pinned by buildings).
        """
        return self.tight and self.front_moves and not self.lossy

    def _ride_ahead(self, pose: Pose, turn: float, front: float) -> list[float]:
        """The racetrack's turns after ``turn``, up to ``PLAN_AHEAD_STEPS`` in all, with
        the front held where it is: the plan a UAV announces, from which a neighbour that
        misses its next estimates guesses the views it took (:meth:`_front`). The
        racetrack's own state is left as it was."""
        saved = (self.phase, self.phase_step)
        turns, p = [], step(pose, turn, self.speed, self.period, self.max_turn)
        for _ in range(PLAN_AHEAD_STEPS - 1):
            t = self._ride(p, front)
            turns.append(t)
            p = step(p, t, self.speed, self.period, self.max_turn)
        self.phase, self.phase_step = saved
        return turns

    def _note_links(self, ctx: PlanContext) -> int:
        """The flags this UAV raises for the fleet: ``LOSSY_FLAG`` at step ``LOSSY_STEPS``
        if it found ``LOSSY_SHARE`` of the estimates it expected late (:meth:`_tight_now`).
        Only where the tight loop is flown: elsewhere the loop does not depend on it."""
        if not self.tight or not 1 <= ctx.step <= LOSSY_STEPS:
            return 0
        heard = self._heard(ctx)
        self.expected += len(heard)
        self.missed += sum(n.step < ctx.step for n in heard)
        lossy = ctx.step == LOSSY_STEPS and self.expected > 0 and self.missed >= LOSSY_SHARE * self.expected
        return LOSSY_FLAG if lossy else 0

    def _note_front(self, step_: int, front: float | None, flags: int) -> None:
        """The front ridden at ``step_`` (None: none), whether the front moves, and whether
        the fleet knows its links to be lossy (``flags``), for :meth:`_tight_now`: once a
        step, not at each of the racetrack's steps ahead."""
        self.lossy = step_ >= AGREE_STEP and bool(flags & LOSSY_FLAG)
        self.fronts = {k: f for k, f in self.fronts.items() if k > step_ - 2 * STUCK_STEPS}
        if front is not None:
            self.fronts[step_] = front
        recent = [f for k, f in self.fronts.items() if k > step_ - STUCK_STEPS]
        before = [f for k, f in self.fronts.items() if k <= step_ - STUCK_STEPS]
        self.front_moves = not (recent and before) or max(recent) > max(before) + self.grid.cell  # more than a cell

    def _dir_to_frame(self, heading: float) -> tuple[float, float]:
        return self.to_frame(math.cos(heading), math.sin(heading))
