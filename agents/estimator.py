r"""The set-membership estimator of one UAV (paper section 2).

A UAV's knowledge is a :class:`SetEstimate`: the ids D of the targets it has detected,
a set Z_j guaranteed to hold each detected target j, and a set Zbar guaranteed to hold
every target not yet detected. Three pure functions update it:

- :func:`predict`, eqs 6-7: every set grows by what a target can travel in one period,
  then loses what lies outside the area or inside a building;
- :func:`correct`, eqs 8-11: a detected target's set is cut to its measurement box
  :math:`h^{-1}(y - [w])`; a target first seen takes Zbar cut to its box; what the
  camera saw and found empty leaves every other set;
- :func:`fuse`, eqs 12-13: sets received from neighbours are intersected in, the
  undetected set of a neighbour that has not seen j standing for j's set.

Every operation is outer (see :mod:`setfleet.agents.geometry`), so the truth stays inside.

An imperfect detector (issue 12; ``sensor.max_misses`` = q > 0, ``false_alarm_rate``
> 0) is handled by the same three functions on a :class:`SetEstimate` that carries
layers and tentative targets; with q = 0 and no false alarm expected they run exactly
the code of the perfect detector.

Layers, and why the guarantee holds with at most q misses
    Every set (Zbar and each Z_j) is kept as q + 1 sets C_0 .. C_q, where C_m holds
    every place where the target can be *if it has been missed at most m times* (in
    the views this estimate knows of). C_q, every place consistent with the bound, is
    the set that is published as ``undetected`` or as Z_j (and the union of the
    issue's layers L_m = C_m minus C_{m-1}); C_0 .. C_{q-1} travel as ``layers``.

    A *known miss* of a target is a view (UAV i, step k) whose correction found the
    target inside what i's camera proved empty, S = cleared(F, free), without a
    detection. The world detects every target in S unless it misses it, and counts
    that miss (:class:`setfleet.world.targets.Detector`), so known misses are true
    misses: at most q of them. Invariant, for each target x and each set family C of
    an estimate that claims it: there is a set M of known misses, all of views the
    estimate has incorporated, with x in C_m for every m >= |M|. In particular x is in
    C_q, the published set. Each operation keeps it:

    - start: M empty, every C_m = free space.
    - prediction: each C_m is dilated (outer), so x_{k+1} is in C_m whenever x_k was.
    - detection of j with box b: C_m := C_m cut to b; x is in b, M unchanged.
    - correction, j not detected, view V = (i, k): C_m := C_m minus T_m with
      T_0 = S and T_m = erode(S minus C_{m-1}, 1 µm) for m >= 1. If x is not in S,
      x is in no T_m, and stays in every C_m (m >= |M|). If x is in S, V is a known
      miss, new to this estimate (a UAV corrects with its own view of step k once, and
      nothing it holds before that can know of it), so M' = M + {V} has at most q
      elements; for m >= |M'| >= 1, x is in C_{m-1} (m - 1 >= |M|), so in no T_m, which
      keeps a micrometre from C_{m-1}: x stays in C_m. A place in S leaves C_m only if
      it was outside C_{m-1}: it leaves C_q, Zbar, only after q + 1 such views.
      (The issue's correction, layer m -> (layer m minus F) union (layer m-1 meet F),
      is this one written for the layers L_m: the same sets, without their seams.)
    - fusion: C_m := the intersection over the sources of their C_m. With M_A, M_B
      the sources' known misses, take M the larger: x is in every source's C_m for
      m >= |M| >= both, so in the intersection. The true count is at least the larger
      of the two, never their sum, as the sources may know of the same misses. (The
      issue's fusion, layer m = (A_m meet B_<=m) union (A_<=m meet B_m), is the same:
      its union over layers <= m is A_<=m meet B_<=m.)
    - simplification over a vertex cap: a superset of each C_m.
    Nothing here needs the C_m nested (C_0 in C_1 in ...): rounding may break that
    by a hair, and the argument never uses it.

    Note the issue's wording "layer m holds every place consistent with a target
    missed *at least* m times" does not fit its own correction, whose layer 0 loses all
    of F: the layers of that correction hold the places consistent with *exactly* m
    known misses, and their unions C_m those with at most m, as above.

False alarms (``false_alarm_rate`` > 0)
    The world's false alarms have ids no target has, fresh each time, so an id
    detected in two different views is a target: *confirmed*. A new id is
    *tentative* until then (``tentative`` keeps the one view known to have seen it).
    A tentative Z_j that comes out empty held no target, since a target's set always
    holds it: j is a *proven* false alarm, dropped from D and remembered
    (``proven_false``), so that fusion does not bring it back. A new id whose box
    does not meet Zbar is proven false at once: a target not in D is in Zbar, and in
    its box. Phi counts tentative targets like the others: each is a place that may
    hold a target, and revisiting it is what confirms it or proves it false.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Iterable, Mapping

import shapely
from shapely.geometry.base import BaseGeometry

from setfleet.agents import buildings as B
from setfleet.agents import geometry as G
from setfleet.agents.simplify import outer_simplify
from setfleet.protocol.messages import Layers
from setfleet.world.sensor import FOV_MARGIN_M, cleared


@dataclass(frozen=True)
class SetEstimate:
    """D, Z = {Z_j}_{j in D} and Zbar at one step. Treat as immutable.

    With q > 0 misses allowed, ``layers`` holds C_0 .. C_{q-1} of Zbar and of each Z_j
    (the sets above are C_q); with false alarms expected, ``tentative`` maps the ids of
    D not yet confirmed to the view (uav, step) known to have detected them, and
    ``proven_false`` holds the ids proven false alarms. None: the perfect detector.
    """

    targets: Mapping[int, BaseGeometry]  # j -> Z_j, for j in D
    undetected: BaseGeometry  # Zbar
    layers: Layers | None = None
    tentative: Mapping[int, tuple[int, int]] | None = None
    proven_false: frozenset[int] = frozenset()

    @property
    def detected(self) -> tuple[int, ...]:
        return tuple(sorted(self.targets))

    @property
    def plain(self) -> bool:
        """The perfect detector's estimate: no layers, no tentative targets."""
        return self.layers is None and self.tentative is None

    def family(self, j: int | None, q: int) -> tuple[BaseGeometry, ...]:
        """C_0 .. C_q of Z_j (of Zbar for None, or for a j not in D). An estimate without
        layers (a neighbour that sent none) gives its set for every C_m, which holds every
        target it claims: the invariant with M empty."""
        top = self.targets[j] if j in self.targets else self.undetected
        if q == 0:
            return (top,)
        if self.layers is None:
            return (top,) * (q + 1)
        low = self.layers.targets[j] if j in self.targets else self.layers.undetected
        return (*low, top)

    @property
    def q(self) -> int:
        return 0 if self.layers is None else len(self.layers.undetected)


@dataclass(frozen=True)
class Motion:
    """The target dynamics the estimator assumes: x_{k+1} in x_k + [v] T (eq 1)."""

    reach_m: float  # max speed x period
    perturbation: str  # "disk" or "box"
    free: BaseGeometry = field(repr=False)  # area minus buildings: where targets can be

    def grow(self, g: BaseGeometry, steps: int = 1) -> BaseGeometry:
        """g_k^Z applied ``steps`` times, as one dilation by steps x reach, kept in the
        area and out of every building that g does not hold whole.

        A set the node predicts holds each building whole or not at all (its holes
        filled: :mod:`setfleet.agents.holes`), and a building it holds whole is one that
        meeting the free space F would only make a hole of again, for the wire to fill
        once more (on a 48-UAV town, 288 holes a Zbar). So the grown set meets F's outer
        boundary and loses the buildings g does not hold (their inner point outside g),
        where it used to meet F itself. Outer: it takes out a subset of the buildings that
        meeting F takes out, so it holds the meet with F, and every target; and its meet
        with F is that meet. A set that holds part of a building (past the vertex cap's
        simplification) may keep that part: larger, never smaller. A correction takes
        out, with what the camera saw, the buildings its footprint meets (:func:`correct`),
        so that a building held whole never outlives the ground around it."""
        if self.reach_m == 0 or g.is_empty or steps == 0:
            return g
        r = self.reach_m * steps
        grown = G.dilate_box(g, r) if self.perturbation == "box" else G.dilate_disk(g, r)
        outer, holes = B.shape_of(self.free)
        out = G.intersect(grown, G.near(outer, grown))
        if holes is None:
            return out
        near = holes.meeting(grown)
        if len(near):
            out_of_g = near[~shapely.contains_xy(g, holes.xs[near], holes.ys[near])]
            if len(out_of_g):
                out = G.subtract(out, holes.union(out_of_g))
        return out


def initial(free: BaseGeometry, max_misses: int = 0, false_alarms: bool = False) -> SetEstimate:
    """k = 0: nothing detected, every target somewhere in free space (Z_0)."""
    if max_misses == 0 and not false_alarms:
        return SetEstimate({}, free)
    layers = Layers((free,) * max_misses, {}) if max_misses > 0 else None
    return SetEstimate({}, free, layers, {} if false_alarms else None)


def _assemble(families: Mapping[int, tuple[BaseGeometry, ...]], zbar: tuple[BaseGeometry, ...], like: SetEstimate,
              tentative, proven) -> SetEstimate:
    """An estimate from the C_0 .. C_q of each set (the last one published)."""
    layers = None
    if like.layers is not None:
        layers = Layers(zbar[:-1], {j: f[:-1] for j, f in families.items()})
    return SetEstimate({j: f[-1] for j, f in families.items()}, zbar[-1], layers, tentative, frozenset(proven))


def _each(f, family: tuple[BaseGeometry, ...]) -> tuple[BaseGeometry, ...]:
    """f on each set of a family, once per distinct object (layers often share one)."""
    done: dict[int, BaseGeometry] = {}
    for g in family:
        if id(g) not in done:
            done[id(g)] = f(g)
    return tuple(done[id(g)] for g in family)


def predict(est: SetEstimate, motion: Motion, steps: int = 1) -> SetEstimate:
    """Eqs 6-7: D unchanged, every set grown by the reachable displacement."""
    if motion.reach_m == 0 or steps == 0:
        return est
    if est.plain:
        return SetEstimate({j: motion.grow(z, steps) for j, z in est.targets.items()}, motion.grow(est.undetected, steps))
    q = est.q
    grow = lambda g: motion.grow(g, steps)  # noqa: E731
    return _assemble({j: _each(grow, est.family(j, q)) for j in est.targets}, _each(grow, est.family(None, q)), est,
                     est.tentative, est.proven_false)


def correct(
    est: SetEstimate,
    fov: BaseGeometry,
    detections: Iterable[tuple[int, BaseGeometry]],
    free: BaseGeometry | None = None,
    view: tuple[int, int] = (0, 0),
    whole_buildings: bool = False,
) -> SetEstimate:
    """Eqs 8-11 for one UAV's visible FoV and its detections (target id, pre-image box).

    ``free`` bounds a box whose intersection with the prediction comes out empty (only a
    wrong prior can do that): the measurement alone is then what is known.

    ``whole_buildings``: the prediction may hold buildings whole (moving targets,
    :meth:`Motion.grow`); a view then also takes out the buildings its footprint meets,
    and a box is cut without them.

    ``view`` (uav, step) names this correction's view; it matters only with false alarms
    expected (a tentative target detected in a second view is confirmed).
    """
    seen = cleared(fov, free) if free is not None else G.erode(fov, FOV_MARGIN_M)
    whole = free is not None and whole_buildings
    if whole:
        seen = B.with_buildings(seen, free)
    if not est.plain:
        return _correct_layered(est, seen, dict(detections), free, view, whole)
    boxes = dict(detections)
    targets: dict[int, BaseGeometry] = {}
    for j, z in est.targets.items():
        if j in boxes:
            targets[j] = _cut(z, boxes[j], free, whole)  # eq 8
        else:
            targets[j] = G.subtract(z, seen)  # eq 10
    for j, b in boxes.items():
        if j not in est.targets:
            targets[j] = _cut(est.undetected, b, free, whole)  # eq 9
    return SetEstimate(targets, G.subtract(est.undetected, seen))  # eq 11


def _shift(family: tuple[BaseGeometry, ...], seen: BaseGeometry) -> tuple[BaseGeometry, ...]:
    """Not detected where ``seen`` was proven empty: C_m minus T_m (see the module's
    proof): T_0 = seen, T_m = what of seen lies outside C_{m-1}, a micrometre clear of it."""
    out = [G.subtract(family[0], seen)]
    for m in range(1, len(family)):
        c, below = family[m], family[m - 1]
        if c is below:  # T_m = seen minus (a set about C_m) does not meet C_m
            out.append(c)
            continue
        out.append(G.subtract(c, _outside(seen, below)))
    return tuple(out)


def _outside(s: BaseGeometry, c: BaseGeometry) -> BaseGeometry:
    """A subset of s minus c that keeps EPS_M clear of c (empty where GEOS fails)."""
    if s.is_empty or c.is_empty or G._apart(s, c):
        return s
    d = G._geos("outside", shapely.difference, s, G.near(c, s))
    return G.EMPTY if d is None else G.erode(d, G.EPS_M)


def _cut_family(family: tuple[BaseGeometry, ...], b: BaseGeometry, free: BaseGeometry | None,
                whole: bool = False) -> tuple[BaseGeometry, ...]:
    """Eqs 8-9 on every C_m; a box that misses C_q (a wrong prior) gives every C_m the
    measurement alone, which holds the target with M empty."""
    c = B.off_buildings(b, free) if whole else b  # sets that may hold buildings whole: none in a box
    out = _each(lambda g: G.intersect(g, c), family)
    if out[-1].is_empty:
        g = G.intersect(b, free) if free is not None else b
        return (g,) * len(family)
    return out


def _correct_layered(est: SetEstimate, seen: BaseGeometry, boxes: dict, free, view, whole: bool = False) -> SetEstimate:
    q = est.q
    tentative = None if est.tentative is None else dict(est.tentative)
    proven = set(est.proven_false)
    families: dict[int, tuple[BaseGeometry, ...]] = {}
    for j in est.targets:
        f = est.family(j, q)
        if j in boxes:
            families[j] = _cut_family(f, boxes[j], free, whole)  # eq 8
            if tentative is not None and j in tentative and tentative[j] != view:
                del tentative[j]  # a second view: a target
        else:
            families[j] = _shift(f, seen)  # eq 10
        if tentative is not None and j in tentative and families[j][-1].is_empty:
            del families[j], tentative[j]  # its set is empty: no target was there
            proven.add(j)
    zbar = est.family(None, q)
    for j, b in sorted(boxes.items()):
        if j in est.targets or j in proven:
            continue  # a refuted id seen again: only a broken bound on misses could do that
        if tentative is not None:
            if G.intersect(zbar[-1], b).is_empty:
                proven.add(j)  # a target not in D is in Zbar, and in its box
                continue
            tentative[j] = view
        families[j] = _cut_family(zbar, b, free, whole)  # eq 9
    return _assemble(families, _shift(zbar, seen), est, tentative, proven)  # eq 11


def _cut(z: BaseGeometry, b: BaseGeometry, free: BaseGeometry | None, whole: bool = False) -> BaseGeometry:
    out = G.intersect(z, B.off_buildings(b, free) if whole else b)
    if out.is_empty:
        return G.intersect(b, free) if free is not None else b
    return out


def fuse(own: SetEstimate, received: Iterable[SetEstimate]) -> SetEstimate:
    """Eqs 12-13: union of D, intersection of everything that holds each target.

    For target j, a neighbour that detected j contributes Z_lj; one that did not
    contributes its Zbar_l, which holds j since j is undetected for it. A set may come
    as a :class:`~setfleet.agents.geometry.Based` (base minus the region a camera cut,
    issue 13), which :func:`~setfleet.agents.geometry.meet` takes as that set.
    """
    received = list(received)
    if not received:
        return own
    if not own.plain:
        return _fuse_layered(own, received)
    ids = set(own.targets).union(*(r.targets for r in received))
    targets = {}
    for j in sorted(ids):
        targets[j] = G.meet([s.targets.get(j, s.undetected) for s in (own, *received)])
    return SetEstimate(targets, G.meet([s.undetected for s in (own, *received)]))


def _fuse_layered(own: SetEstimate, received: list[SetEstimate]) -> SetEstimate:
    """Eqs 12-13 on each C_m (see the module's proof); D loses the proven false alarms."""
    q = own.q
    proven = set(own.proven_false).union(*(r.proven_false for r in received))
    ids = (set(own.targets).union(*(r.targets for r in received))) - proven
    done: dict[tuple[int, ...], BaseGeometry] = {}  # layers are often the same sets: fused once

    def meet(fams: list[tuple[BaseGeometry, ...]]) -> tuple[BaseGeometry, ...]:
        out = []
        for m in range(q + 1):
            key = tuple(id(f[m]) for f in fams)
            if key not in done:
                done[key] = G.intersect_all(fams[0][m], [f[m] for f in fams[1:]])
            out.append(done[key])
        return tuple(out)

    families = {j: meet([s.family(j, q) for s in (own, *received)]) for j in sorted(ids)}
    zbar = meet([s.family(None, q) for s in (own, *received)])
    tentative = None
    if own.tentative is not None:
        tentative = {}
        for j in sorted(ids):
            views = set()
            confirmed = False
            for s in (own, *received):
                if j not in s.targets:
                    continue
                if s.tentative is None or j not in s.tentative:
                    confirmed = True  # that source knows of two views (or expects no false alarm)
                else:
                    views.add(tuple(s.tentative[j]))
            if not confirmed and len(views) == 1:
                tentative[j] = views.pop()
                if families[j][-1].is_empty:
                    del families[j], tentative[j]
                    proven.add(j)
    return _assemble(families, zbar, own, tentative, proven)


EARLY_FOLD_FRAC = 0.01  # an early fold may add at most this share of the set's area to any C_m of Zbar


def refutable_area(footprint: BaseGeometry, q: int, move_m: float) -> float:
    """The largest set area one pass can still refute (``fold``'s ``early_area``): q + 1
    views must each hold all of the set, and the camera moves ``move_m`` between views,
    so the set must be shorter than the footprint (``footprint`` at heading 0: along
    track is x) less q of those moves. The footprint's area at q = 0; a fifth of it at
    q = 3 on the paper's camera (82.8 m less 3 x 15 m); never less than a sixteenth."""
    x0, _, x1, _ = footprint.bounds
    shrink = max(1.0 - q * move_m / (x1 - x0), 0.25)
    return footprint.area * shrink * shrink


def fold(est: SetEstimate, alpha: float, min_area: float, early_area: float | None = None) -> SetEstimate:
    r"""Give up tentative targets that cost more than they hold: each goes back into Zbar.

    A tentative target j whose set C_q has grown past ``min_area`` (with moving targets
    a false alarm's set grows 5 m a step, and once no view can hold it, q + 1 empty
    views of all of it can no longer come) is *folded*: every C_m of Zbar becomes
    C_m(Zbar) union C_m(Z_j), and j leaves D, when that adds less to Phi's term of
    Zbar, alpha x area, than j's own term, its area over |D| (the mean over D of Phi
    would rise when a set below the mean leaves: that is no cost of j's). A false
    alarm's set lies almost wholly inside Zbar (it starts as Zbar cut to its box, and
    the same views cut both), so the union adds next to nothing to Zbar, while Phi, the
    log and the fusion lose a set as large as a good part of the town and its q layers.

    Soundness. The invariant of the module (a set of known misses M with x in C_m for
    m >= |M|) holds for every target afterwards: one not in D was in C_m(Zbar), which
    the union keeps; j itself, if it is a target at all, was in C_m(Z_j) for m >= |M_j|,
    so it is in the union, and Zbar now claims it as it claims every target not in D.
    D only lost j; fusion takes a neighbour's Zbar for j from then on (it holds j), and
    a neighbour that still has j brings it back with its Z_j, met with this Zbar: both
    hold j. Seen again, j is a new tentative target, cut from a Zbar that holds it.
    Static targets' sets never grow past their box, so nothing is folded there.

    ``early_area`` (below ``min_area``) folds sooner a set that Zbar already holds: one
    past ``early_area`` folds, under the same rule, only if joining it adds at most
    ``EARLY_FOLD_FRAC`` of its area to every C_m of Zbar. With q > 0 a set must lie in
    q + 1 views to be refuted, and one pass of a moving camera holds a set in that many
    views only while it is shorter than the footprint by q moves, so past that size the
    set would wait in D until it outgrew a footprint, with its q layers, in Phi and in
    every message. The condition keeps what made folding cheap: where part of the set
    lies on ground the fleet has cleared, joining it would put an island of Zbar behind
    the front in some C_m, and the set waits for ``min_area`` as before. Sound for the
    same reason as any fold.
    """
    if not est.tentative:
        return est
    q = est.q
    lo = min_area if early_area is None else min(early_area, min_area)
    big = sorted((z.area, j) for j, z in est.targets.items() if j in est.tentative and z.area > lo)
    if not big:
        return est
    n = len(est.targets)
    zbar = est.family(None, q)
    top, top_area = zbar[-1], zbar[-1].area
    folded = []
    for area, j in reversed(big):  # the largest first: the one worth most
        u = G.union([top, est.targets[j]])
        added = u.area - top_area
        if alpha * added > area / n:
            continue
        if area <= min_area and not _held(zbar, est.family(j, q), added, EARLY_FOLD_FRAC * area):
            continue
        folded.append(j)
        top, top_area = u, u.area
    if not folded:
        return est
    fams = [est.family(j, q) for j in folded]
    zbar = tuple(G.union([zbar[m], *(f[m] for f in fams)]) for m in range(q)) + (top,)
    families = {j: est.family(j, q) for j in est.targets if j not in folded}
    tentative = {j: v for j, v in est.tentative.items() if j not in folded}
    return _assemble(families, zbar, est, tentative, est.proven_false)


def _held(zbar: tuple[BaseGeometry, ...], fam: tuple[BaseGeometry, ...], added_top: float, most: float) -> bool:
    """Whether joining the family ``fam`` to Zbar's adds at most ``most`` m2 to each C_m
    (``added_top``: what it adds to C_q, known already)."""
    if added_top > most:
        return False
    return all(G.union([z, f]).area - z.area <= most for z, f in zip(zbar[:-1], fam[:-1]))


def phi(est: SetEstimate, alpha: float) -> float:
    """Phi(Z_i, Zbar_i) of section 1.2: mean detected-set area + alpha x undetected area."""
    n = len(est.targets)
    return sum(z.area for z in est.targets.values()) / max(1, n) + alpha * est.undetected.area


def bound_complexity(est: SetEstimate, max_vertices: int, tol_m: float, max_target_vertices: int | None = None,
                     layer_scale: float = 1.0) -> SetEstimate:
    """Outer-simplify a Zbar with more than ``max_vertices`` vertices, and a Z_j with more
    than ``max_target_vertices`` (default: the same).

    The layers below the published one, C_0 .. C_{q-1}, take ``layer_scale`` x those
    caps. Any superset of a C_m keeps the invariant (module docstring), so this is as
    sound as the cap itself; what a coarser C_{m-1} costs is clearing (the camera's
    T_m = S minus C_{m-1} loses the band by which it grew). A layer that is the
    published set itself (no view has told them apart) stays that set."""
    zcap = max_vertices if max_target_vertices is None else max_target_vertices

    def cap(g: BaseGeometry, n: int) -> BaseGeometry:
        return outer_simplify(g, tol_m) if G.vertex_count(g) > n else g

    if est.plain:
        return SetEstimate({j: cap(z, zcap) for j, z in est.targets.items()}, cap(est.undetected, max_vertices))
    q = est.q

    def family(f: tuple[BaseGeometry, ...], n: int) -> tuple[BaseGeometry, ...]:
        top, low = cap(f[-1], n), max(1, int(n * layer_scale))
        return (*_each(lambda g: top if g is f[-1] else cap(g, low), f[:-1]), top)

    return _assemble({j: family(est.family(j, q), zcap) for j in est.targets},
                     family(est.family(None, q), max_vertices), est, est.tentative, est.proven_false)
