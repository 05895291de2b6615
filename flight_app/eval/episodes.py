"""Followable episodes: a seeded route program over a world's geometry, its reference path, its text.

A program is built one step at a time from where the reference UAV is (position, heading,
altitude); each step is kept only if a person could follow it there:

* a road step starts at an intersection, with the heading within 30 degrees of a road (so "the road
  on your left" is one road), and ends over the k-th intersection on the map;
* a referent is ahead (within 60 degrees of the heading, 25-130 m away), its words pick out exactly
  one object with a margin of 10 m over the nearest rival (:func:`flight_app.route.margin_m`), no
  object of its caption stands within 10 m of it (5 m cells keep them apart), ordinal / side /
  relation references have 1-3 same-caption distractors within ``DISTRACTOR_M``, at least one of
  them nearer than the target and in sight (so the plain "nearest" reading is wrong), every object
  of the caption is clearly (``CLEAR_M``) ahead or behind for an ordinal and left or right for a
  side; a relation ("nearest to the pond") is judged from the target's centre to the nearest part
  of the anchor's footprint; and the target, its anchor and, for an ordinal, every object it counts, cover at least
  ``MIN_PIXELS`` in at least two frames the camera took before the clause (along the leg that came
  here, and 45 degrees left and right where it starts; the simulated camera at 160 x 120, pixels
  within ``SEEN_DEPTH_M``);
* a passed referent is plain (its caption alone singles it out), 35-110 m ahead, with no object of
  its caption within ``PASS_SEPARATION_M``, and beside and beyond it inside the reach;
* distances are said "about" a round number within 15 % of the truth;
* the episode starts on a road (at an intersection in half of them) within ``START_WITHIN_M`` of
  the origin, at a heading drawn over the full circle;
* the path stays within ``REACH_M`` of the origin, the goal is at least 40 m from the start and the
  path length is within the split's range.

An episode that fails is dropped with its reason counted (:class:`Generated`). The same arguments
give the same episodes. Pure numpy (the renderer); no I/O.
"""

from __future__ import annotations

import itertools
import math
from collections import Counter
from collections.abc import Callable
from dataclasses import dataclass, field, replace

import numpy as np

from flight_app.eval.phrasing import Phraser
from flight_app.mapping.geometry import CameraMount, Pose
from flight_app.route import (
    ARM_DEG,
    RELATION_MAX_M,
    Candidate,
    Climb,
    FollowRoad,
    GoTo,
    Move,
    Pass,
    Referent,
    Side,
    Step,
    Stop,
    Turn,
    margin_m,
    names,
    pass_points,
    program_tags,
    ranked,
    relative,
    resolve,
    step_from_dict,
    step_to_dict,
)
from flight_app.sim.camera import d435_like_intrinsics
from flight_app.sim.scenario import Scenario, approach_point
from flight_app.sim.world import CLASS_IDS, SceneObject, World, generate_world, referent_objects, render

REACH_M = 180.0
START_WITHIN_M = 100.0  # episodes start on a road this near the origin
MIN_PIXELS = 12  # at 160 x 120: 48 at the evaluation camera's 320 x 240
SEEN_DEPTH_M = 55.0  # pixels farther than this do not count (the simulated depth ends at 60 m)
STANDOFF_M = 5.0
MARGIN_M = 10.0
PASS_SEPARATION_M = 25.0  # a passed object's nearest one of its caption stands this far off at least
SEPARATION_M = 10.0  # objects of one caption this far apart at least (5 m cells keep them apart)
DISTRACTOR_M = 80.0  # same-caption objects this near the clause start are its distractors
#: Ordinals and sides need every object of the caption clearly ahead / behind or left / right: a
#: UAV that follows the words stands a few metres and degrees off the reference pose.
CLEAR_M = 10.0
_VIEW = d435_like_intrinsics(160, 120)
_MOUNT = CameraMount(pitch_deg=-30.0)


def _gap_m(a: SceneObject, b: SceneObject) -> float:
    dn = max(a.north[0] - b.north[1], b.north[0] - a.north[1], 0.0)
    de = max(a.east[0] - b.east[1], b.east[0] - a.east[1], 0.0)
    return math.hypot(dn, de)


@dataclass
class _Pose:
    ne: tuple[float, float]
    heading_deg: float
    altitude_m: float


@dataclass
class Generated:
    """The episodes of a split and why others were dropped (reason -> count)."""

    episodes: list[Scenario]
    dropped: Counter[str] = field(default_factory=Counter)


class _Builder:
    """One program under construction over ``world``; each ``add_*`` returns False (and sets
    ``reason``) when the step would not be followable from where the UAV is."""

    def __init__(
        self,
        world: World,
        rng: np.random.Generator,
        start_yaw_deg: float,
        altitude_m: float,
        start_ne_m: tuple[float, float] = (0.0, 0.0),
    ) -> None:
        self.world = world
        self.rng = rng
        self.objects = referent_objects(world)
        self.by_id = {o.instance_id: o for o in self.objects}
        self.candidates = [Candidate(o.instance_id, o.caption, o.centre, ((*o.north, *o.east),)) for o in self.objects]
        self.candidate = {c.key: c for c in self.candidates}
        n0, e0 = start_ne_m
        self.pose = _Pose((n0, e0), start_yaw_deg % 360.0, altitude_m)
        self.path: list[tuple[float, float, float]] = [(n0, e0, 0.0), (n0, e0, -altitude_m)]
        # Where the camera looked on the way here (north, east, down, yaw): the take-off first.
        self.looked: list[tuple[float, float, float, float]] = [
            (n0, e0, -a, self.pose.heading_deg) for a in (altitude_m / 2, altitude_m)
        ]
        self.steps: list[Step] = []
        self.used: list[int] = []
        self.distractors: list[int] = []
        self.reason = ""
        self._seen_in: dict[tuple[tuple[float, float, float, float], ...], Counter[int]] = {}

    # ---------------------------------------------------------------- helpers
    def _fail(self, reason: str) -> bool:
        self.reason = reason
        return False

    def _go(self, ne: tuple[float, float], heading_deg: float | None = None) -> None:
        frm = self.pose.ne
        if heading_deg is None:
            heading_deg = math.degrees(math.atan2(ne[1] - frm[1], ne[0] - frm[0])) % 360.0
        leg = math.dist(frm, ne)
        n = max(1, int(leg // 5.0))
        down = -self.pose.altitude_m
        self.looked = [
            (frm[0] + (ne[0] - frm[0]) * k / n, frm[1] + (ne[1] - frm[1]) * k / n, down, heading_deg)
            for k in range(n + 1)
        ]
        self.pose = _Pose(ne, heading_deg % 360.0, self.pose.altitude_m)
        self.path.append((ne[0], ne[1], down))

    def _inside(self, ne: tuple[float, float]) -> bool:
        return math.hypot(*ne) <= REACH_M

    def _intersection(self) -> tuple[float, float] | None:
        lines = self.world.road_lines_m
        for n in lines:
            for e in lines:
                if math.dist((n, e), self.pose.ne) <= 3.0:
                    return (n, e)
        return None

    def _seen(self, ids: list[int]) -> bool:
        """Every one of ``ids`` covers MIN_PIXELS in at least two of the frames the UAV's camera took
        before this clause needs them: along the leg that brought it here (every 5 m, facing along
        it) and looking 45 degrees left and right where it is now (what the executor does first)."""
        n, e, d, yaw = *self.pose.ne, -self.pose.altitude_m, self.pose.heading_deg
        poses = (*self.looked, (n, e, d, yaw + 45.0), (n, e, d, yaw - 45.0))
        if poses not in self._seen_in:  # every candidate of a clause asks about the same frames
            counts = Counter[int]()
            for pn, pe, pd, pyaw in poses:
                frame = render(
                    self.world, Pose.from_euler_deg((pn, pe, pd), pyaw), _MOUNT, _VIEW, max_range_m=60.0, colour=False
                )
                got, px = np.unique(frame.instance[frame.depth_m <= SEEN_DEPTH_M], return_counts=True)
                counts.update(i for i, c in zip(got.tolist(), px.tolist(), strict=True) if c >= MIN_PIXELS)
            self._seen_in = {poses: counts}
        counts = self._seen_in[poses]
        return all(counts[i] >= 2 for i in ids)

    # ---------------------------------------------------------------- steps
    def add_turn(self) -> bool:
        angle = float(self.rng.choice([-90.0, 90.0, -90.0, 90.0, -45.0, 45.0, 180.0]))
        self.steps.append(Turn(angle))
        self.pose = _Pose(self.pose.ne, (self.pose.heading_deg + angle) % 360.0, self.pose.altitude_m)
        self.looked.append((*self.pose.ne, -self.pose.altitude_m, self.pose.heading_deg))
        return True

    def add_move(self, lo_m: float = 25.0, hi_m: float = 70.0) -> bool:
        d = float(self.rng.uniform(lo_m, hi_m))
        said = float(round(d / 5.0) * 5.0 if d <= 60 else round(d / 10.0) * 10.0)
        if abs(said - d) > 0.15 * d:
            return self._fail("distance not sayable")
        h = math.radians(self.pose.heading_deg)
        to = (self.pose.ne[0] + said * math.cos(h), self.pose.ne[1] + said * math.sin(h))
        if not self._inside(to):
            return self._fail("outside the reach")
        # The program carries the distance as said: that is what the instruction asks for.
        self.steps.append(Move(said))
        self._go(to, self.pose.heading_deg)
        return True

    def add_climb(self) -> bool:
        up = self.pose.altitude_m <= 20.0 if self.rng.random() < 0.8 else self.pose.altitude_m < 15.0
        delta = 10.0 if up else -float(self.rng.choice([5.0, 10.0]))
        alt = self.pose.altitude_m + delta
        if not 10.0 <= alt <= 30.0:
            return self._fail("altitude out of band")
        self.steps.append(Climb(delta))
        self.pose = _Pose(self.pose.ne, self.pose.heading_deg, alt)
        self.path.append((self.pose.ne[0], self.pose.ne[1], -alt))
        self.looked.append((*self.pose.ne, -alt, self.pose.heading_deg))
        return True

    def add_road(self, k_max: int = 2) -> bool:
        at = self._intersection()
        if at is None:
            return self._fail("road step not at an intersection")
        arms = [a for a in ARM_DEG if a != "behind" or self.rng.random() < 0.3]
        arm = str(self.rng.choice(arms))
        want = (self.pose.heading_deg + ARM_DEG[arm]) % 360.0
        axis = round(want / 90.0) * 90.0 % 360.0
        if abs((want - axis + 180.0) % 360.0 - 180.0) > 30.0:
            return self._fail("road arm ambiguous")
        k = int(self.rng.integers(1, k_max + 1))
        block = self.world.road_lines_m[1] - self.world.road_lines_m[0]
        h = math.radians(axis)
        to = (at[0] + k * block * round(math.cos(h)), at[1] + k * block * round(math.sin(h)))
        if not self._inside(to):
            return self._fail("outside the reach")
        self.steps.append(FollowRoad(arm, k))  # type: ignore[arg-type]
        self._go(to, axis)
        return True

    def add_goto(self, qualifier: str = "none", *, distractors: bool = False) -> bool:
        """``qualifier``: none | ordinal | side | relation. ``distractors``: with "none", demand at
        least one other object of the target's caption in view range (the nearest still wins)."""
        here, heading = self.pose.ne, self.pose.heading_deg
        options = []
        for o in self.objects:
            if o.instance_id in self.used:
                continue
            along, lateral = relative(here, heading, o.centre)
            dist = math.hypot(along, lateral)
            if 25.0 <= dist <= 130.0 and abs(math.degrees(math.atan2(lateral, along))) <= 60.0:
                options.append(o)
        self.rng.shuffle(options)
        for o in options[:12]:
            ref = self._describe(o, qualifier, distractors)
            if ref is None:
                continue
            to = approach_point(o, here, STANDOFF_M)
            if not self._inside(to):
                continue
            needed = [o.instance_id]
            if ref.ordinal is not None:
                needed = [c.key for _, c in ranked(ref, self.candidates, here, heading)[: ref.ordinal]]
            if ref.anchor is not None:
                anchors = [self.candidate[a.instance_id] for a in self.objects if names(ref.anchor, a.caption)]
                needed.append(min(anchors, key=lambda a: a.distance_m(o.centre)).key)
            if qualifier != "none":  # the nearer distractor is in sight: reading "the nearest" goes wrong
                needed.append(min(self._rivals(o), key=lambda c: math.dist(c.centre, here)).instance_id)
            if not self._seen(needed):
                continue
            same = [
                c.instance_id for c in self.objects if names(o.caption, c.caption) and c.instance_id != o.instance_id
            ]
            self.distractors += [i for i in same if math.dist(self.by_id[i].centre, here) <= DISTRACTOR_M]
            self.steps.append(GoTo(ref))
            self.used.append(o.instance_id)
            self._go(to)
            return True
        return self._fail(f"no followable {qualifier} referent ahead")

    def add_pass(self) -> bool:
        """Add "fly past the <caption> on your left": a plain referent ahead (its words alone single
        it out), passed on the side it already stands on, beside and beyond it inside the reach."""
        here, heading = self.pose.ne, self.pose.heading_deg
        options = []
        for o in self.objects:
            along, lateral = relative(here, heading, o.centre)
            if o.instance_id not in self.used and 35.0 <= along <= 110.0 and abs(lateral) <= 0.6 * along:
                options.append(o)
        self.rng.shuffle(options)
        for o in options[:12]:
            ref = self._describe(o, "none", False)
            if ref is None or not self._seen([o.instance_id]):
                continue
            if any(
                names(o.caption, c.caption) and c is not o and _gap_m(c, o) < PASS_SEPARATION_M for c in self.objects
            ):
                continue  # mapped, the two could join into one blob, and "past it" would end past both
            lateral = relative(here, heading, o.centre)[1]
            on_left = lateral < 0 if abs(lateral) > 3.0 else self.rng.random() < 0.5
            side: Side = "left" if on_left else "right"
            beside, beyond = pass_points(here, self._footprint(o), side)
            if not (self._inside(beside) and self._inside(beyond)):
                continue
            self.steps.append(Pass(ref, side))
            self.used.append(o.instance_id)
            self._go(beside)
            self._go(beyond)
            return True
        return self._fail("no followable referent to pass ahead")

    def _footprint(self, o: SceneObject) -> list[tuple[float, float]]:
        """Points of ``o``'s footprint (NE, m): a building's corners; a ground region's raster cells
        (a pond is round: its box's corners stand off it)."""
        if o.class_id not in (CLASS_IDS["parking lot"], CLASS_IDS["water"]):
            return [(n, e) for n in o.north for e in o.east]
        rows, cols = np.nonzero(self.world.ground_instance == o.instance_id)
        half = self.world.half_size_m
        return [
            (float(r) + 0.5 - half, float(c) + 0.5 - half) for r, c in zip(rows.tolist(), cols.tolist(), strict=True)
        ]

    def _describe(self, o: SceneObject, qualifier: str, distractors: bool) -> Referent | None:
        here, heading = self.pose.ne, self.pose.heading_deg
        if self.used and names(o.caption, self.by_id[self.used[-1]].caption):
            return None  # "the X" said standing at an X means that one: not a new place to go
        if any(names(o.caption, c.caption) and c is not o and _gap_m(c, o) < SEPARATION_M for c in self.objects):
            return None
        rivals = self._rivals(o)
        nearer = [c for c in rivals if math.dist(c.centre, here) < math.dist(o.centre, here)]
        if qualifier == "none":
            ref = Referent(o.caption)
            if distractors and not rivals:
                return None
        else:
            if not 1 <= len(rivals) <= 3 or not nearer:
                return None
            same = [relative(here, heading, c.centre) for c in self.objects if names(o.caption, c.caption)]
            if qualifier == "ordinal":
                if any(abs(along) < CLEAR_M for along, _ in same):
                    return None  # one of them is neither clearly ahead nor clearly behind
                ahead = ranked(Referent(o.caption, ordinal=1), self.candidates, here, heading)
                order = [c.key for _, c in ahead]
                if o.instance_id not in order or order.index(o.instance_id) >= 3:
                    return None
                counted = [self.by_id[k] for k in order[: order.index(o.instance_id) + 1]]
                if any(
                    _gap_m(a, b) < SEPARATION_M
                    for a in counted
                    for b in self.objects
                    if names(a.caption, b.caption) and b is not a
                ):
                    return None  # each counted one stands apart, or the count is ambiguous
                ref = Referent(o.caption, ordinal=len(counted))
            elif qualifier == "side":
                if any(abs(lat) < CLEAR_M and math.hypot(a, lat) <= DISTRACTOR_M for a, lat in same):
                    return None  # one of them is neither clearly left nor clearly right
                lateral = relative(here, heading, o.centre)[1]
                ref = Referent(o.caption, side="right" if lateral > 0 else "left")
            else:
                anchors = sorted(
                    {
                        c.caption
                        for c in self.objects
                        if not names(c.caption, o.caption)
                        and not names(o.caption, c.caption)
                        and self.candidate[c.instance_id].distance_m(o.centre) < RELATION_MAX_M
                    }
                )
                self.rng.shuffle(anchors)
                for anchor in anchors:  # the first anchor that singles the target out
                    ref = Referent(o.caption, anchor=anchor)
                    if self._picks(ref, o):
                        return ref
                return None
        return ref if self._picks(ref, o) else None

    def _rivals(self, o: SceneObject) -> list[SceneObject]:
        """The other objects of ``o``'s caption near enough to the UAV to be confused with it."""
        here = self.pose.ne
        return [
            c
            for c in self.objects
            if names(o.caption, c.caption) and c is not o and math.dist(c.centre, here) <= DISTRACTOR_M
        ]

    def _picks(self, ref: Referent, o: SceneObject) -> bool:
        """``ref`` resolves to ``o`` with the margin; a reference by distance (plain or side) also
        by the distance to the nearest point of each footprint, which is what a UAV that maps
        only the faces it sees can measure."""
        here, heading = self.pose.ne, self.pose.heading_deg
        hit = resolve(ref, self.candidates, here, heading)
        if hit is None or hit.key != o.instance_id or margin_m(ref, self.candidates, here, heading) < MARGIN_M:
            return False
        if ref.ordinal is not None or ref.anchor is not None:
            return True
        near = math.dist(approach_point(o, here, 0.0), here)
        keys = {c.key for _, c in ranked(ref, self.candidates, here, heading)} - {o.instance_id}
        return all(math.dist(approach_point(self.by_id[k], here, 0.0), here) >= near + MARGIN_M for k in keys)

    def add_stop(self) -> bool:
        self.steps.append(Stop("land" if self.rng.random() < 0.5 else "hover"))
        return True

    def path_length_m(self) -> float:
        return sum(math.dist(a[:2], b[:2]) for a, b in itertools.pairwise(self.path[1:]))


#: Each split: a recipe (the builder's calls, drawn per episode), path length range (m) and clause
#: count range. The recipes are what the split tests; see the module docstring for the rules.
Recipe = Callable[[_Builder, np.random.Generator, int], bool]


def _simple(b: _Builder, rng: np.random.Generator, index: int) -> bool:
    """By the index, in turn: a landmark (no distractor asked for), a landmark with distractors
    (any qualifier), a road to the next intersection, a turn and a distance; half end with a stop.
    The kind is fixed by the index so that the easy kinds do not crowd out the landmarks."""
    kind = index % 4
    if kind < 2:
        qual = "none" if kind == 0 else str(rng.choice(["none", "ordinal", "side", "relation"]))
        return b.add_goto(qual, distractors=kind == 1) and (rng.random() < 0.5 or b.add_stop())
    if kind == 2:
        return b.add_road(k_max=1) and b.add_stop()
    return b.add_turn() and b.add_move(40.0, 90.0)


def _directional(b: _Builder, rng: np.random.Generator, index: int) -> bool:
    clauses = int(rng.integers(2, 4))
    first = rng.random()
    ok = b.add_road() if first < 0.45 else (b.add_turn() and b.add_move(30.0, 70.0))
    for _ in range(clauses - 1):
        r = rng.random()
        if not ok:
            return False
        if r < 0.25:
            ok = b.add_climb()
        elif r < 0.45 and b._intersection() is not None:
            ok = b.add_road()
        elif r < 0.75:
            ok = b.add_turn() and b.add_move(25.0, 60.0)
        else:
            ok = b.add_move(25.0, 60.0)
    return ok and b.add_stop()


def _referential(b: _Builder, rng: np.random.Generator, index: int) -> bool:
    """One qualified referent, then stop; every fourth episode a referent passed on one side
    instead. The qualifier tried first turns with the index (ordinal, side, relation), then the
    others. In a fifth of the episodes a plain referent comes first, and then only a relation
    follows: "the second" and "on your left" count from the way the UAV faces, which after
    arriving at a landmark depends on the side it came from."""
    if rng.random() < 0.2:
        return b.add_goto("none") and b.add_goto("relation") and b.add_stop()
    if index % 4 == 3:  # only in its turn: a pass is followable in nearly every world
        return b.add_pass() and b.add_stop()
    quals = ["ordinal", "side", "relation"]
    for k in range(3):
        if b.add_goto(quals[(index + k) % 3]):
            return b.add_stop()
    return False


def _complex(b: _Builder, rng: np.random.Generator, index: int) -> bool:
    """4-6 clauses of every kind. Neither a turn nor an ordinal or side follows a referent: where a
    UAV stands and faces after "fly to the parking lot" depends on which side it came from, so
    "then turn right" or "the second house" from there is not one thing (people say "turn right at
    the parking lot" from a road)."""
    ok = b.add_road() if rng.random() < 0.5 else b.add_goto("none")
    n = int(rng.integers(3, 5))
    for _ in range(n):
        if not ok:
            return False
        r = rng.random()
        after_referent = isinstance(b.steps[-1], GoTo)
        if r < 0.25:
            quals = ["none", "relation"] if after_referent else ["none", "ordinal", "side", "relation"]
            ok = b.add_goto(str(rng.choice(quals)))
        elif r < 0.35 and not after_referent:
            ok = b.add_pass()
        elif r < 0.5 and b._intersection() is not None:
            ok = b.add_road()
        elif r < 0.8 and not after_referent:
            ok = b.add_turn() and b.add_move(30.0, 80.0)
        else:
            ok = b.add_climb()
    return ok and b.add_stop()


@dataclass(frozen=True)
class SplitSpec:
    recipe: Recipe
    length_m: tuple[float, float]
    words: tuple[int, int] = (0, 10_000)


SPLITS: dict[str, SplitSpec] = {
    "simple": SplitSpec(_simple, (40.0, 130.0)),
    "directional": SplitSpec(_directional, (60.0, 200.0)),
    "referential": SplitSpec(_referential, (50.0, 200.0)),
    "complex": SplitSpec(_complex, (200.0, 450.0), (50, 90)),
}
#: The paraphrase split: the test programs of these splits, said with the held-out templates.
PARAPHRASE_OF = ("directional", "referential")
#: World seeds: dev episodes come from seeds below TEST_FIRST_SEED, test episodes from above it.
TEST_FIRST_SEED = 100_000
ATTEMPTS_PER_WORLD = 8  # draws (start heading, program) per world before the next world


def start_position(world: World, rng: np.random.Generator) -> tuple[float, float]:
    """Where an episode starts (local NED, m): in half the episodes an intersection, else a point
    along a road, within ``START_WITHIN_M`` of the origin (the fence's centre)."""
    lines = [float(v) for v in world.road_lines_m if abs(v) <= START_WITHIN_M]
    if rng.random() < 0.5:
        crossings = [(n, e) for n in lines for e in lines if math.hypot(n, e) <= START_WITHIN_M]
        n, e = crossings[int(rng.integers(len(crossings)))]
        return n, e
    road = lines[int(rng.integers(len(lines)))]
    half = math.sqrt(START_WITHIN_M**2 - road**2)
    along = round(float(rng.uniform(-half, half)), 1)
    return (road, along) if rng.random() < 0.5 else (along, road)


def build_episode(
    split: str,
    seed: int,
    index: int,
    *,
    attempt: int = 0,
    world: World | None = None,
    templates: str = "dev",
    altitude_m: float = 20.0,
) -> Scenario | str:
    """Episode ``index`` of ``split`` in world ``seed`` (``world``, when the caller has it), its
    ``attempt``-th draw, or the reason it is not followable."""
    spec = SPLITS[split]
    rng = np.random.default_rng([seed, index, list(SPLITS).index(split), attempt])
    start_yaw = float(rng.uniform(0.0, 360.0))
    world = world if world is not None else generate_world(seed)
    start = start_position(world, rng)
    b = _Builder(world, rng, start_yaw, altitude_m, start)
    if not spec.recipe(b, rng, index):
        return b.reason or "recipe"
    length = b.path_length_m()
    if not spec.length_m[0] <= length <= spec.length_m[1]:
        return "path length out of range"
    goal = b.path[-1]
    if math.dist(goal[:2], start) < 40.0:
        return "goal within 40 m of the start"
    text = Phraser(templates, np.random.default_rng([seed, index, 7])).instruction(b.steps)
    if not spec.words[0] <= len(text.split()) <= spec.words[1]:
        return "instruction length out of range"
    stop = next((s.how for s in b.steps if isinstance(s, Stop)), "")
    return Scenario(
        name=f"{split}-{index:04d}",
        seed=seed,
        instruction=text,
        altitude_m=altitude_m,
        start_ned_m=(*start, 0.0),
        start_yaw_deg=round(start_yaw, 1),
        reference_path_ned_m=tuple(b.path),
        goal_ned_m=goal,
        landmark_ids=tuple(b.used),
        program=tuple(step_to_dict(s) for s in b.steps),
        tags=program_tags(b.steps, start_yaw),
        distractor_ids=tuple(dict.fromkeys(b.distractors)),
        stop=stop,
    )


def generate_split(split: str, episodes: int, *, test: bool = True, altitude_m: float = 20.0) -> Generated:
    """``episodes`` followable episodes of ``split`` (or of the paraphrase split) from consecutive
    world seeds of the test (or dev) range, each world tried once per episode index."""
    if split == "paraphrase":
        return _paraphrase(episodes, test=test, altitude_m=altitude_m)
    if split not in SPLITS:
        raise ValueError(f"split must be one of {(*SPLITS, 'paraphrase')}, got {split!r}")
    out = Generated([])
    seed = TEST_FIRST_SEED if test else 0
    while len(out.episodes) < episodes:
        world = generate_world(seed)
        for attempt in range(ATTEMPTS_PER_WORLD):
            got = build_episode(split, seed, len(out.episodes), attempt=attempt, world=world, altitude_m=altitude_m)
            if isinstance(got, str):
                out.dropped[got] += 1
            else:
                out.episodes.append(got)
                break
        seed += 1
        if seed - (TEST_FIRST_SEED if test else 0) > 60 * episodes + 50:
            raise ValueError(f"could not build {episodes} {split} episodes ({dict(out.dropped)})")
    return out


def _paraphrase(episodes: int, *, test: bool, altitude_m: float) -> Generated:
    """Episode k is episode k // 2 of ``PARAPHRASE_OF[k % 2]`` said with the held-out templates (so
    the first n of a longer suite are the suite of n)."""
    out = Generated([])
    sources = [generate_split(split, math.ceil((episodes - k) / len(PARAPHRASE_OF)), test=test, altitude_m=altitude_m)
               for k, split in enumerate(PARAPHRASE_OF)]  # fmt: skip
    for src in sources:
        out.dropped.update(src.dropped)
    for k in range(episodes):
        e = sources[k % len(sources)].episodes[k // len(sources)]
        steps = [step_from_dict(d) for d in e.program]
        text = Phraser("heldout", np.random.default_rng([e.seed, 11])).instruction(steps)
        out.episodes.append(replace(e, name=f"paraphrase-{k:04d}", instruction=text))
    return out
