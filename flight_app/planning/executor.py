"""Fly a route program on the map: the executor behind the ``rules`` and ``oracle`` planners.

The executor keeps what the STMR windows showed it (a 5 m grid of labels in local NED, so things
stay known after they leave the 100 m window) and runs the program one step at a time, answering
one action per planner call, always inside the action bounds the gate enforces:

* turn / move / climb: executed relative to the pose the step started from; a move ends facing
  the way it went;
* road: turn by the arm's angle, take the road's direction from the road cells ahead (their mean
  bearing within 40 degrees), count intersections as the places where road cells reach 14-30 m to
  the side of the road more than 20 m on, stop over the k-th one facing along the road;
* go to a referent: look left and right first (45 degrees each way), then rank the mapped objects
  (connected groups of cells of one label) as the words say with :func:`flight_app.route.ranked`;
  for a relation, first fly over the anchor (or to ``ANCHOR_VIEW_M`` of a tall one) and round it
  while the best candidate is not near it or its surroundings are not yet seen; re-rank an ordinal
  every step; while nothing is resolved, fly ahead along the step's heading, up to ``search_m``;
  stop ``standoff_m`` outside the target's mapped cell nearest to where the step began;
* stop: land, or hover and declare the instruction done.

A step that cannot go on (nothing found after the search, a move the gate keeps refusing) is a
planner failure with the reason, never a guess. Pure apart from holding state between calls.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass, field

import numpy as np

from flight_app.mapping.instances import InstanceParams, Landmark
from flight_app.outcomes import MissionOutcome, Verdict
from flight_app.planning.rules import ClauseError, ParsedClause, parse_instruction
from flight_app.planning.types import MissionPlan, PlanRequest, PlanResult, Subgoal
from flight_app.route import (
    ARM_DEG,
    RELATION_MAX_M,
    Candidate,
    Climb,
    Face,
    FollowRoad,
    GoTo,
    Move,
    Pass,
    Referent,
    Step,
    Stop,
    Turn,
    pass_points,
    ranked,
    relative,
)
from flight_app.safety.actions import Action

GRID_M = 5.0
ROAD = "road"
#: Following a road: how far off its centre line the UAV may drift before it steers back, the
#: step along it, and the half-width of the strip its line is fitted to (the road is 8 m wide).
ROAD_KEEP_M = 3.0
ROAD_STEP_M = 15.0
ROAD_FIT_M = 7.0
ROAD_FIT_MAX_DEG = 10.0
#: How close the executor goes to an anchor ("nearest to the pond") before it chooses, where it
#: cannot fly over it, and the height margin that lets it fly over.
ANCHOR_VIEW_M = 25.0
OVERFLY_CLEARANCE_M = 8.0
#: The ground the simulated D435 (69 degrees wide, pitched 30 degrees down) sees at 20 m, and how
#: much of the ground round an anchor must have been in that view before a relation is decided.
VIEW_MIN_M, VIEW_MAX_M, VIEW_HALF_ANGLE_DEG = 10.0, 55.0, 34.0
SURVEYED_SHARE = 0.75
_VERSION = "route-executor-1"


def _wrap(deg: float) -> float:
    return (deg + 180.0) % 360.0 - 180.0


def _bearing(frm: tuple[float, float], to: tuple[float, float]) -> float:
    return math.degrees(math.atan2(to[1] - frm[1], to[0] - frm[0])) % 360.0


def _turn(delta_deg: float, max_turn_deg: float) -> Action:
    v = float(round(min(abs(delta_deg), max_turn_deg), 1))
    return Action(kind="turn_right" if delta_deg > 0 else "turn_left", value=max(v, 1.0))


class MapMemory:
    """What the executor knows of the map: the landmark instances of the latest request (only
    confirmed ones are referable), the highest obstacle tops the STMR windows showed on a fixed 5 m
    grid (local NED, so they stay known after they leave the 100 m window) and the ground the
    camera has looked at."""

    def __init__(self) -> None:
        self.landmarks: tuple[Landmark, ...] = ()
        self.cell_m = InstanceParams.cell_m  # the landmarks' footprint cells
        self.tops_m: dict[tuple[int, int], float] = {}  # highest obstacle top seen, m above the origin
        self.viewed: set[tuple[int, int]] = set()  # cells the camera has looked at (VIEW_* sector)

    def update(self, request: PlanRequest) -> None:
        self.landmarks = request.landmarks
        if self.landmarks:
            self.cell_m = self.landmarks[0].cell_m
        s = request.stmr
        rows, cols = np.nonzero(~np.isnan(s.heights_m))
        for r, c in zip(rows.tolist(), cols.tolist(), strict=True):
            n, e = s.cell_center_ned(r, c)
            key = (round(n / GRID_M), round(e / GRID_M))
            self.tops_m[key] = max(float(s.heights_m[r, c]), self.tops_m.get(key, -math.inf))
        self._look(request.position_ned_m[:2], request.heading_deg)

    def _look(self, here: tuple[float, float], heading_deg: float) -> None:
        """The cells of the ground the camera sees from here: ``VIEW_MIN_M``-``VIEW_MAX_M`` ahead,
        within ``VIEW_HALF_ANGLE_DEG`` of the heading (the map has no "seen, nothing there")."""
        reach = int(VIEW_MAX_M // GRID_M) + 1
        i0, j0 = round(here[0] / GRID_M), round(here[1] / GRID_M)
        for i in range(i0 - reach, i0 + reach + 1):
            for j in range(j0 - reach, j0 + reach + 1):
                c = (i * GRID_M, j * GRID_M)
                d = math.dist(c, here)
                if VIEW_MIN_M <= d <= VIEW_MAX_M and abs(_wrap(_bearing(here, c) - heading_deg)) <= VIEW_HALF_ANGLE_DEG:
                    self.viewed.add((i, j))

    def viewed_share(self, cells: Sequence[tuple[float, float]], within_m: float) -> float:
        """The share of the ground within ``within_m`` of these cell centres that has been looked at."""
        reach = int(within_m // GRID_M)
        keys = {(round(n / GRID_M), round(e / GRID_M)) for n, e in cells}
        ring = {
            (i + a, j + b)
            for i, j in keys
            for a in range(-reach, reach + 1)
            for b in range(-reach, reach + 1)
            if math.hypot(a, b) * GRID_M <= within_m
        }
        return len(ring & self.viewed) / len(ring) if ring else 1.0

    def top_m(self, points: Sequence[tuple[float, float]]) -> float:
        """The highest obstacle top seen over these cell centres (-inf where none was)."""
        keys = [(round(n / GRID_M), round(e / GRID_M)) for n, e in points]
        return max((self.tops_m.get(k, -math.inf) for k in keys), default=-math.inf)

    def of(self, label: int) -> list[tuple[float, float]]:
        """The 5 m grid points covered by confirmed landmarks of ``label`` (a road network)."""
        keys: set[tuple[int, int]] = set()
        for lm in self.landmarks:
            if lm.confirmed and lm.label == label:
                grid = np.round(lm.cells_ne_m / GRID_M).astype(np.int64)
                keys.update(zip(grid[:, 0].tolist(), grid[:, 1].tolist(), strict=True))
        return [(i * GRID_M, j * GRID_M) for i, j in keys]

    def objects(
        self, label: int, caption: str, *, confirmed: bool = True
    ) -> dict[int, tuple[Candidate, list[tuple[float, float]]]]:
        """The confirmed (or, with ``confirmed`` False, the tentative ones at least
        ``VERIFY_MIN_EXISTENCE`` likely) landmarks of ``label`` as candidates (key: the landmark's
        id) with the centres of their footprint cells."""
        floor = 0.0 if confirmed else VERIFY_MIN_EXISTENCE
        out: dict[int, tuple[Candidate, list[tuple[float, float]]]] = {}
        for lm in self.landmarks:
            if lm.confirmed == confirmed and lm.label == label and lm.cells_ne_m.shape[0] and lm.existence >= floor:
                cells = [(float(n), float(e)) for n, e in lm.cells_ne_m.tolist()]
                out[lm.id] = (Candidate(lm.id, caption, lm.centre_ne_m, lm.boxes()), cells)
        return out


@dataclass
class _Progress:
    """Where the current step started and how far it got."""

    index: int = 0
    started: bool = False
    start_ne: tuple[float, float] = (0.0, 0.0)
    start_heading_deg: float = 0.0
    start_altitude_m: float = 0.0
    phase: int = 0
    heading_deg: float = 0.0  # a road's direction, once known
    searched_m: float = 0.0
    target_ne: tuple[float, float] | None = None
    route: list[tuple[float, float]] = field(default_factory=list)  # the points to fly to the target
    leg: int = 0  # the one of them it flies to now
    scan: list[float] = field(default_factory=list)
    look: list[tuple[float, float]] | None = None  # the points round an anchor still to visit
    checked: dict[int, int] = field(default_factory=dict)  # tentative landmark id -> actions spent on it


#: How far a pass turns to look at its target when beside it.
PASS_LOOK_DEG = 75.0
#: Confirming a referent the map is not sure of: the UAV flies toward the tentative landmark in
#: steps of ``VERIFY_STEP_M`` until ``VERIFY_NEAR_M`` from it, then sidesteps (a new viewpoint each
#: action), spending at most ``VERIFY_ACTIONS`` actions on one landmark and giving up on at most
#: ``VERIFY_CANDIDATES`` of them for one referent.
VERIFY_STEP_M = 10.0
VERIFY_NEAR_M = 20.0
VERIFY_ACTIONS = 4
VERIFY_CANDIDATES = 2
#: A tentative landmark less likely than this to exist is not worth a look.
VERIFY_MIN_EXISTENCE = 0.5


class RouteExecutor:
    """Runs ``steps``; ``labels`` maps each phrase the steps name (and "road") to its map label."""

    def __init__(
        self, steps: Sequence[Step], labels: dict[str, int], *, standoff_m: float = 5.0, search_m: float = 150.0
    ) -> None:
        self.steps = list(steps)
        self.labels = labels
        self.standoff_m = standoff_m
        self.search_m = search_m
        self.memory = MapMemory()
        self.p = _Progress()
        self.not_found: str | None = None  # why the route ended without its landmark

    @property
    def index(self) -> int:
        return self.p.index

    def act(self, req: PlanRequest) -> tuple[Action | None, str, bool]:
        """(action, reason, stop). ``action`` None: the step cannot go on (``reason`` says why)."""
        self.memory.update(req)
        while self.p.index < len(self.steps):
            step = self.steps[self.p.index]
            if not self.p.started:
                self.p = _Progress(
                    self.p.index,
                    True,
                    req.position_ned_m[:2],
                    req.heading_deg,
                    req.altitude_m,
                    scan=[45.0, -90.0, 45.0],
                )
            out = self._step(step, req)
            if out is not None:
                return out
            self.p = _Progress(self.p.index + 1)
        return Action(kind="hover"), "route finished", True

    # ---------------------------------------------------------------- one step
    def _step(self, step: Step, req: PlanRequest) -> tuple[Action | None, str, bool] | None:
        """The next action of ``step``, or None when it is done."""
        if isinstance(step, Turn):
            return self._face((self.p.start_heading_deg + step.angle_deg) % 360.0, req, "turn")
        if isinstance(step, Face):
            return self._face(step.heading_deg % 360.0, req, f"face {step.heading_deg:g} degrees")
        if isinstance(step, Move):
            h = math.radians(self.p.start_heading_deg)
            n0, e0 = self.p.start_ne
            to = (n0 + step.distance_m * math.cos(h), e0 + step.distance_m * math.sin(h))
            moved = self._fly_to(to, req, 1.5, f"move {step.distance_m:g} m")
            # Arrived: face the way the move went (the last correction may have turned the UAV),
            # since the next relative turn counts from there.
            return moved if moved is not None else self._face(self.p.start_heading_deg, req, "face ahead")
        if isinstance(step, Climb):
            diff = self.p.start_altitude_m + step.delta_m - req.altitude_m
            if abs(diff) < 0.7:
                return None
            v = float(round(min(abs(diff), req.bounds.max_vertical_step_m), 1))
            return Action(kind="up" if diff > 0 else "down", value=v), f"climb {step.delta_m:+g} m", False
        if isinstance(step, FollowRoad):
            return self._road(step, req)
        if isinstance(step, (GoTo, Pass)):
            return self._goto(step, req)
        if isinstance(step, Stop):
            if step.how == "land":
                return Action(kind="land"), "land as the instruction says", False
            return Action(kind="hover"), "stop as the instruction says", True
        raise TypeError(f"unknown step {step!r}")

    def _face(self, heading_deg: float, req: PlanRequest, why: str) -> tuple[Action | None, str, bool] | None:
        delta = _wrap(heading_deg - req.heading_deg)
        if abs(delta) < 3.0:
            return None
        return _turn(delta, req.bounds.max_turn_deg), why, False

    def _fly_to(
        self, to: tuple[float, float], req: PlanRequest, tolerance_m: float, why: str
    ) -> tuple[Action | None, str, bool] | None:
        here = req.position_ned_m[:2]
        dist = math.dist(here, to)
        if dist <= tolerance_m:
            return None
        if self._refused(req):
            return None, f"{why}: the gate refused the last move ({req.history[-1].reason})", False
        off = _wrap(_bearing(here, to) - req.heading_deg)
        if dist > 3.0 and abs(off) > 8.0:  # face it first; within 3 m, step sideways instead
            return _turn(off, req.bounds.max_turn_deg), why, False
        step = float(round(min(req.bounds.max_step_m, dist), 1))
        along, lateral = relative(here, req.heading_deg, to)
        if dist <= 3.0 and abs(lateral) > abs(along):
            return Action(kind="right" if lateral > 0 else "left", value=max(0.1, round(abs(lateral), 1))), why, False
        return Action(kind="forward" if along >= 0 else "back", value=max(0.1, step)), why, False

    @staticmethod
    def _refused(req: PlanRequest) -> bool:
        """The gate refused the last two moves: asking a third time will not help."""
        h = req.history[-2:]
        return len(h) == 2 and all(e.verdict == Verdict.REJECTED and not e.action.startswith("turn") for e in h)

    def _road(self, step: FollowRoad, req: PlanRequest) -> tuple[Action | None, str, bool] | None:
        p = self.p
        road = self.labels.get(ROAD)
        if road is None:
            return None, "no road label to follow", False
        if p.phase == 0:  # turn onto the arm
            turned = self._face(
                (p.start_heading_deg + ARM_DEG[step.arm]) % 360.0, req, f"turn onto the road {step.arm}"
            )
            if turned is not None:
                return turned
            p.phase, p.heading_deg = 1, req.heading_deg
        here = req.position_ned_m[:2]
        if p.phase == 1:  # take the road's direction from what is ahead
            ahead = [
                c
                for c in self.memory.of(road)
                if 12.0 <= math.dist(c, here) <= 50.0 and abs(_wrap(_bearing(here, c) - req.heading_deg)) <= 40.0
            ]
            if len(ahead) < 3:
                p.searched_m += 5.0
                if p.searched_m > 20.0:
                    return None, f"no road {step.arm} in view", False
                return Action(kind="forward", value=5.0), "look for the road", False
            angles = np.radians([_bearing(here, c) for c in ahead])
            p.heading_deg = math.degrees(math.atan2(np.sin(angles).sum(), np.cos(angles).sum())) % 360.0
            p.start_ne, p.phase = here, 2
        self._refine_road(road, here)
        crossings = self._intersections(p.start_ne, p.heading_deg, road)
        if len(crossings) >= step.intersections:
            to = self._on_road(crossings[step.intersections - 1])
            there = self._fly_to(to, req, 2.5, f"to intersection {step.intersections}")
            return there if there is not None else self._face(p.heading_deg, req, "face along the road")
        along, lateral = relative(p.start_ne, p.heading_deg, here)
        if along > 400.0:
            return None, f"no intersection {step.intersections} within 400 m", False
        if abs(lateral) > ROAD_KEEP_M:  # drifted off the road's centre line: back onto it, ahead
            return self._fly_to(self._on_road(along + ROAD_STEP_M), req, 2.0, "back onto the road")
        turned = self._face(p.heading_deg, req, "along the road")
        if turned is not None:
            return turned
        return Action(kind="forward", value=float(min(ROAD_STEP_M, req.bounds.max_step_m))), "follow the road", False

    def _on_road(self, along_m: float) -> tuple[float, float]:
        """The point ``along_m`` along the road's line from where following it began."""
        h = math.radians(self.p.heading_deg)
        return (self.p.start_ne[0] + along_m * math.cos(h), self.p.start_ne[1] + along_m * math.sin(h))

    def _refine_road(self, road: int, here: tuple[float, float]) -> None:
        """Fit the road's line again to the road cells near it (``ROAD_FIT_M`` of it, from a little
        behind to well ahead of the UAV): the direction taken at the start is a few degrees off
        (the map is as good as the heading estimate), and over hundreds of metres that is metres
        off the road. A fit that would turn the line by more than ``ROAD_FIT_MAX_DEG`` is ignored
        (a crossing road, not this one)."""
        p = self.p
        here_along = relative(p.start_ne, p.heading_deg, here)[0]
        pts = [relative(p.start_ne, p.heading_deg, c) for c in self.memory.of(road)]
        near = [(a, lat) for a, lat in pts if -20.0 <= a - here_along <= 60.0 and abs(lat) <= ROAD_FIT_M]
        if len(near) < 6:
            return
        al = np.array([a for a, _ in near])
        lat = np.array([v for _, v in near])
        if al.max() - al.min() < 20.0:
            return
        slope, offset = np.polyfit(al, lat, 1)
        turn = math.degrees(math.atan(slope))
        if abs(turn) > ROAD_FIT_MAX_DEG:
            return
        # The fitted line through its point beside the UAV, along-distances kept.
        base = self._on_road(here_along)
        h = math.radians(p.heading_deg)
        right = (-math.sin(h), math.cos(h))
        shift = slope * here_along + offset
        beside = (base[0] + right[0] * shift, base[1] + right[1] * shift)
        p.heading_deg = (p.heading_deg + turn) % 360.0
        h = math.radians(p.heading_deg)
        p.start_ne = (beside[0] - here_along * math.cos(h), beside[1] - here_along * math.sin(h))

    def _intersections(self, origin: tuple[float, float], heading_deg: float, road: int) -> list[float]:
        """Along-road distances (m) of the intersections ahead of ``origin``: clusters of road cells
        14-30 m to either side of the road (the road itself, 8 m wide, maps up to about 10 m out),
        more than 20 m on (the crossing the UAV stands at maps as far as that)."""
        side = sorted(
            a
            for a, lat in (relative(origin, heading_deg, c) for c in self.memory.of(road))
            if a > 20.0 and 14.0 <= abs(lat) <= 30.0
        )
        clusters: list[list[float]] = []
        for a in side:
            if clusters and a - clusters[-1][-1] <= 10.0:
                clusters[-1].append(a)
            else:
                clusters.append([a])
        return [float(np.mean(c)) for c in clusters if len(c) >= 2]

    def _toward_anchor(self, anchor: str, req: PlanRequest) -> tuple[Action | None, str, bool] | None:
        """Before choosing "the X nearest to the pond", look at the pond's surroundings: the right X
        may stand beyond what is in view from here, even on the pond's far side. Flies over the
        middle of the nearest mapped anchor where nothing on it reaches within
        ``OVERFLY_CLEARANCE_M`` of the flight altitude (a pond, a parking lot), else to within
        ``ANCHOR_VIEW_M`` of its nearest part; to a tentative anchor while none is confirmed (going
        there is how it gets confirmed, or not). None once there, or when the anchor is not mapped."""
        objects = self._mapped(anchor) or self._mapped(anchor, confirmed=False)
        if not objects:
            return None
        here = req.position_ned_m[:2]
        cand, cells = min(objects, key=lambda o: o[0].distance_m(here))
        if self.memory.top_m(cells) < req.altitude_m - OVERFLY_CLEARANCE_M:
            return self._fly_to(cand.centre_ne_m, req, 3.0, f"over the {anchor}")
        near = min(cells, key=lambda c: math.dist(c, here))
        d = math.dist(near, here)
        if d <= ANCHOR_VIEW_M + 3.0:
            return None
        k = (d - ANCHOR_VIEW_M) / d
        return self._fly_to(
            (here[0] + (near[0] - here[0]) * k, here[1] + (near[1] - here[1]) * k), req, 3.0, f"toward the {anchor}"
        )

    def _mapped(self, phrase: str, *, confirmed: bool = True) -> list[tuple[Candidate, list[tuple[float, float]]]]:
        """The confirmed (or tentative) landmarks a phrase's label has (none when it has no label)."""
        label = self.labels.get(phrase)
        return list(self.memory.objects(label, phrase, confirmed=confirmed).values()) if label is not None else []

    def _anchor_surveyed(self, anchor: str, order: list[tuple[float, Candidate]], k: int) -> bool:
        """Whether a relation can be decided: the best candidate stands near enough to the anchor
        and most of the ground around the anchor has been looked at (``SURVEYED_SHARE``)."""
        if len(order) <= k or order[k][0] > RELATION_MAX_M:
            return False
        cells = [c for _, group in self._mapped(anchor) for c in group]
        return self.memory.viewed_share(cells, RELATION_MAX_M) >= SURVEYED_SHARE

    def _around_anchor(self, anchor: str, req: PlanRequest) -> tuple[Action | None, str, bool] | None:
        """Fly round the nearest mapped anchor through three points ``ANCHOR_VIEW_M`` outside it
        (a quarter turn apart, starting beside where the UAV is), so that the map gets what stands
        on its other sides. None once all are visited (or with no anchor mapped)."""
        p = self.p
        objects = self._mapped(anchor)
        here = req.position_ned_m[:2]
        if p.look is None:
            if not objects:
                return None
            cand, cells = min(objects, key=lambda o: o[0].distance_m(here))
            cn, ce = cand.centre_ne_m
            radius = max(math.dist(c, cand.centre_ne_m) for c in cells) + ANCHOR_VIEW_M
            start = math.atan2(here[1] - ce, here[0] - cn)
            p.look = [
                (cn + radius * math.cos(start + q * math.pi / 2), ce + radius * math.sin(start + q * math.pi / 2))
                for q in (1, 2, 3)
            ]
        while p.look:
            out = self._fly_to(p.look[0], req, 4.0, f"round the {anchor}")
            if out is not None and out[0] is not None:
                return out
            p.look.pop(0)  # there, or the gate refuses the way (the fence): the next one
        return None

    def _goto(self, step: GoTo | Pass, req: PlanRequest) -> tuple[Action | None, str, bool] | None:
        """Find the target (looking round, round an anchor, searching ahead) and fly to it: to the
        stand-off point of a GoTo, beside and then beyond the target of a Pass."""
        p = self.p
        ref = step.target
        label = self.labels.get(ref.caption)
        if label is None:
            return None, f"no map label for {ref.caption!r}", False
        if p.scan:  # look left and right before deciding
            return _turn(p.scan.pop(0), req.bounds.max_turn_deg), f"look around for the {ref.caption}", False
        if ref.anchor is not None and p.phase == 0:
            approach = self._toward_anchor(ref.anchor, req)
            if approach is not None:
                return approach
            p.phase = 1
            if math.dist(p.start_ne, req.position_ned_m[:2]) > 5.0:  # moved: look around again there
                p.scan = [45.0, -90.0, 45.0]
                return self._goto(step, req)
        objects = self.memory.objects(label, ref.caption)
        candidates = [c for c, _ in objects.values()]
        anchors: dict[int, tuple[Candidate, list[tuple[float, float]]]] = {}
        if ref.anchor is not None and ref.anchor in self.labels:
            anchors = self.memory.objects(self.labels[ref.anchor], ref.anchor)
            candidates += [c for key, (c, _) in anchors.items() if key not in objects]
        here = req.position_ned_m[:2]
        order = ranked(ref, candidates, p.start_ne, p.start_heading_deg)
        k = (ref.ordinal or 1) - 1
        hit = order[k][1] if len(order) > k else None
        if ref.anchor is not None and p.target_ne is None and not self._anchor_surveyed(ref.anchor, order, k):
            around = self._around_anchor(ref.anchor, req)
            if around is not None:
                return around
        commit_m = 0.0 if ref.ordinal is not None else 25.0
        if p.target_ne is None or math.dist(p.target_ne, here) >= commit_m:
            doubt = self._doubt(ref, label, candidates, k)
            if doubt is not None:
                return self._verify(doubt, req, ref.caption)
        # Committed once close enough that the answer will not change; an ordinal never, since
        # the object that comes first may show up late (beyond the map window) and reorder them.
        committed = p.target_ne is not None and (hit is None or math.dist(p.target_ne, here) < commit_m)
        # A pass follows the newest map of its target all the way (its far end shows up late).
        if hit is not None and (isinstance(step, Pass) or not committed):
            p.route = self._arrival(step, objects[hit.key][1])
            p.target_ne = p.route[0]
        elif not committed:
            if p.searched_m >= self.search_m:
                self.not_found = f"the {ref.caption} was not found within {self.search_m:g} m"
                return Action(kind="hover"), self.not_found, True
            turned = self._face(p.start_heading_deg, req, f"search for the {ref.caption}")
            if turned is not None:
                return turned
            p.searched_m += 10.0
            return Action(kind="forward", value=10.0), f"search ahead for the {ref.caption}", False
        while p.leg < len(p.route):
            why = f"past the {ref.caption}" if isinstance(step, Pass) else f"to the {ref.caption}"
            flying = self._fly_to(p.route[p.leg], req, 2.0, why)
            if flying is not None:
                return flying
            p.leg += 1
            if isinstance(step, Pass) and p.leg == 1 and hit is not None:
                # Beside it: look at it (its far end and far side were out of view), then on.
                look = _wrap(_bearing(req.position_ned_m[:2], hit.centre_ne_m) - req.heading_deg)
                look = max(-PASS_LOOK_DEG, min(PASS_LOOK_DEG, look))
                p.scan = [look, -look]
                return self._goto(step, req)
        if isinstance(step, GoTo) and p.route and math.dist(p.start_ne, p.route[-1]) > 5.0:
            # Arrived: face the way from where the clause began, as a person who headed there
            # would, whatever detours looking and confirming took (the next turn counts from it).
            return self._face(_bearing(p.start_ne, p.route[-1]), req, f"face on from the {ref.caption}")
        return None

    def _doubt(
        self, ref: Referent, label: int, candidates: list[Candidate], k: int
    ) -> tuple[Candidate, list[tuple[float, float]]] | None:
        """A tentative landmark that could be the referent: one that ranks at or before the
        answer when the tentative landmarks count too (and still has actions to spend on it)."""
        p = self.p
        given_up = sum(n >= VERIFY_ACTIONS for n in p.checked.values())
        if given_up >= VERIFY_CANDIDATES:
            return None
        tentative = {
            key: v
            for key, v in self.memory.objects(label, ref.caption, confirmed=False).items()
            if p.checked.get(key, 0) < VERIFY_ACTIONS
        }
        if not tentative:
            return None
        order = ranked(ref, candidates + [c for c, _ in tentative.values()], p.start_ne, p.start_heading_deg)
        for _, c in order[: k + 1]:
            if c.key in tentative:
                return tentative[c.key]
        return None

    def _verify(
        self, doubt: tuple[Candidate, list[tuple[float, float]]], req: PlanRequest, caption: str
    ) -> tuple[Action | None, str, bool]:
        """One action toward confirming a tentative landmark: face it, fly nearer at
        ``VERIFY_STEP_M`` (slower than the gate allows), and once near, sidestep for another view."""
        cand, cells = doubt
        self.p.checked[cand.key] = self.p.checked.get(cand.key, 0) + 1
        here = req.position_ned_m[:2]
        near = min(cells, key=lambda c: math.dist(c, here))
        why = f"confirm the {caption} (seen too little to be sure)"
        off = _wrap(_bearing(here, cand.centre_ne_m) - req.heading_deg)
        if abs(off) > 15.0:
            return _turn(off, req.bounds.max_turn_deg), why, False
        d = math.dist(near, here)
        if d > VERIFY_NEAR_M:
            step = float(round(min(VERIFY_STEP_M, d - VERIFY_NEAR_M + 2.0, req.bounds.max_step_m), 1))
            return Action(kind="forward", value=max(1.0, step)), why, False
        step_m = min(5.0, req.bounds.max_step_m)
        return Action(kind="right" if self.p.checked[cand.key] % 2 else "left", value=step_m), why, False

    def _arrival(self, step: GoTo | Pass, cells: list[tuple[float, float]]) -> list[tuple[float, float]]:
        """The points to fly to the mapped ``cells`` of the target: for a GoTo the stand-off point
        on the side facing where the clause began (the way a person heading there would arrive,
        wherever looking round took the UAV since); for a Pass the two of :func:`pass_points`."""
        frm = self.p.start_ne
        if isinstance(step, Pass):  # the footprint's extent: its cells' corners, not their centres
            h = self.memory.cell_m / 2
            corners = [(n + a, e + b) for n, e in cells for a in (-h, h) for b in (-h, h)]
            return list(pass_points(frm, corners, step.side))
        near = min(cells, key=lambda c: math.dist(c, frm))
        d = math.dist(near, frm)
        f = max(0.0, d - self.standoff_m - self.memory.cell_m / 2) / max(d, 1e-6)
        return [(frm[0] + (near[0] - frm[0]) * f, frm[1] + (near[1] - frm[1]) * f)]


# ---------------------------------------------------------------- the planners
def plan_of(instruction: str, parsed: Sequence[ParsedClause]) -> tuple[MissionPlan, list[Step]]:
    """The mission plan (one sub-goal a step, described by its clause) and the steps."""
    subgoals: list[Subgoal] = []
    steps: list[Step] = []
    for clause in parsed:
        for s in clause.steps:
            words: tuple[str, ...] = ()
            if isinstance(s, (GoTo, Pass)):
                words = tuple(w for w in (s.target.caption, s.target.anchor) if w)
            elif isinstance(s, FollowRoad):
                words = (ROAD,)
            desc = clause.text if len(clause.steps) == 1 else f"{clause.text} ({s.kind})"
            subgoals.append(Subgoal(desc, words))
            steps.append(s)
    return MissionPlan(" ".join(instruction.split()), tuple(subgoals)), steps


class _ProgramPlanner:
    """What the rules and oracle planners share: ``next_action`` flies the program that their
    ``subgoals`` set up (``_start``) with :class:`RouteExecutor`; sub-goal statuses follow it."""

    name = "program"

    def __init__(self) -> None:
        self._executor: RouteExecutor | None = None
        self._error = ""

    def _start(self, plan: MissionPlan, steps: list[Step]) -> MissionPlan:
        labels = {phrase: plan.label_of(phrase) for phrase in plan.vocabulary}
        self._executor = RouteExecutor(steps, labels)
        return plan

    async def next_action(self, request: PlanRequest) -> PlanResult:
        plan = request.plan
        if self._executor is None:
            return PlanResult(None, self._error or "no route", plan=plan, prompt_version=_VERSION)
        action, reason, stop = self._executor.act(request)
        if self._executor.not_found is not None:
            outcome = MissionOutcome.LANDMARK_NOT_FOUND
            return PlanResult(action, reason, plan=plan, stop=True, prompt_version=_VERSION, outcome=outcome)
        done = min(self._executor.index, len(plan.subgoals))
        for i in range(done):
            if plan.subgoals[i].status != "completed":
                plan = plan.with_status(i, "completed")
        if done < len(plan.subgoals) and plan.subgoals[done].status == "todo":
            plan = plan.with_status(done, "in process")
        if stop:
            for i, sg in enumerate(plan.subgoals):
                if sg.status != "completed":
                    plan = plan.with_status(i, "completed")
        return PlanResult(action, reason, plan=plan, stop=stop, prompt_version=_VERSION)


class RulesPlanner(_ProgramPlanner):
    """Parses the instruction with :mod:`flight_app.planning.rules` and flies it. An instruction it
    cannot read gives a one-sub-goal plan and no action at all: the planner-failure path (hover, then
    the configured escalation) with the clause named."""

    name = "rules"

    async def subgoals(self, instruction: str) -> MissionPlan:
        try:
            parsed = parse_instruction(instruction)
        except (ClauseError, ValueError) as exc:
            self._error = f"rules planner: {exc}"
            return MissionPlan(" ".join(instruction.split()) or "-", (Subgoal(instruction.strip() or "-", ()),))
        plan, steps = plan_of(instruction, parsed)
        return self._start(plan, steps)


class OraclePlanner(_ProgramPlanner):
    """Flies the episode's own program (the generator's truth) with the same executor: the upper
    bound that separates reading the words from finding things on the map."""

    name = "oracle"

    def __init__(self, steps: Sequence[Step]) -> None:
        super().__init__()
        self._steps = list(steps)

    async def subgoals(self, instruction: str) -> MissionPlan:
        parsed = [ParsedClause(s.kind, (s,)) for s in self._steps]
        plan, steps = plan_of(instruction, parsed)
        return self._start(plan, steps)
