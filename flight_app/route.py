"""Route programs: the structured meaning of a navigation instruction, and what its words pick out.

A program is a list of steps a pilot would recognise ("turn left", "fly about 40 m", "follow the
road to the second intersection", "go to the second red building on your right", "land"). The
evaluation's generator writes programs over a world and renders them into English; the rules
planner parses English back into a program; one executor flies a program on the map. The geometry
of what a reference means lives here, once, so that the generator (over the world's objects) and
the executor (over the objects it has mapped) resolve "the second red building" the same way.

Conventions: positions are local NED ``(north_m, east_m)``; headings are degrees clockwise from
north; relative angles are positive to the right. A referent is resolved from the pose the UAV has
when the clause starts. Pure; no I/O.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import asdict, dataclass, field
from typing import Any, Literal

Side = Literal["left", "right"]
RoadArm = Literal["ahead", "left", "right", "behind"]
StopKind = Literal["land", "hover"]
#: The road arms' angles from the heading, degrees (positive right).
ARM_DEG: dict[str, float] = {"ahead": 0.0, "right": 90.0, "behind": 180.0, "left": -90.0}
#: The eight compass points, every 45 degrees clockwise from north.
COMPASS_POINTS = ("north", "northeast", "east", "southeast", "south", "southwest", "west", "northwest")
#: Tags an episode can carry: which kinds of language its instruction uses.
TAGS = (
    "direction", "distance", "road", "count", "ordinal", "side", "relation", "pass", "heading", "stop", "altitude",
)  # fmt: skip


@dataclass(frozen=True)
class Referent:
    """A description of one object: its caption and what singles it out among objects of that caption.

    * ``ordinal`` k (1-based): the k-th one ahead, counted by distance along the heading.
    * ``side``: only those on that side of the heading (lateral offset beyond 2 m).
    * ``anchor``: the one nearest to any object captioned ``anchor`` ("the house next to the pond").
    * none of these: the nearest one.
    """

    caption: str
    ordinal: int | None = None
    side: Side | None = None
    anchor: str | None = None


@dataclass(frozen=True)
class Turn:
    """Turn in place by ``angle_deg`` (positive right): 45, 90 or 180 degrees."""

    angle_deg: float
    kind: str = field(default="turn", init=False)


@dataclass(frozen=True)
class Face:
    """Turn in place to the compass heading ``heading_deg`` (clockwise from north): "head north"."""

    heading_deg: float
    kind: str = field(default="face", init=False)


@dataclass(frozen=True)
class Move:
    """Fly ``distance_m`` straight ahead at the current heading."""

    distance_m: float
    kind: str = field(default="move", init=False)


@dataclass(frozen=True)
class Climb:
    """Change altitude by ``delta_m`` (positive up)."""

    delta_m: float
    kind: str = field(default="climb", init=False)


@dataclass(frozen=True)
class FollowRoad:
    """Turn onto the road ``arm`` of the intersection the UAV is at and follow it until the
    ``intersections``-th intersection after this one, stopping over its centre."""

    arm: RoadArm
    intersections: int
    kind: str = field(default="road", init=False)


@dataclass(frozen=True)
class GoTo:
    """Fly to ``target`` and stop ``standoff_m`` outside it, on the side the UAV comes from."""

    target: Referent
    kind: str = field(default="goto", init=False)


@dataclass(frozen=True)
class Pass:
    """Fly past ``target`` with it on your ``side`` ("pass the pond on your left"): beside it
    (``PASS_CLEAR_M`` clear of its footprint), then on to ``PASS_BEYOND_M`` beyond its far edge,
    along the line from where the clause starts to the target (:func:`pass_points`)."""

    target: Referent
    side: Side
    kind: str = field(default="pass", init=False)


@dataclass(frozen=True)
class Stop:
    """End the mission: land or hover where the UAV is."""

    how: StopKind
    kind: str = field(default="stop", init=False)


Step = Turn | Face | Move | Climb | FollowRoad | GoTo | Pass | Stop


def step_tags(step: Step) -> set[str]:
    """The language tags one step uses."""
    if isinstance(step, (Turn, Face)):
        return {"direction"}
    if isinstance(step, Move):
        return {"distance"}
    if isinstance(step, Climb):
        return {"altitude"}
    if isinstance(step, FollowRoad):
        return {"road", "direction"} | ({"count"} if step.intersections > 1 else set())
    if isinstance(step, Stop):
        return {"stop"}
    if isinstance(step, Pass):
        return {"pass"}
    t = step.target
    return {k for k, on in (("ordinal", t.ordinal), ("side", t.side), ("relation", t.anchor)) if on}


def program_tags(steps: Sequence[Step], start_yaw_deg: float) -> tuple[str, ...]:
    """All tags of a program, in :data:`TAGS` order; ``heading`` when the start heading is not north
    and the first step depends on it (a turn, a distance, a road arm or a side)."""
    tags: set[str] = set()
    for s in steps:
        tags |= step_tags(s)
    first = steps[0] if steps else None
    relative = isinstance(first, (Turn, Move, FollowRoad, Pass)) or (isinstance(first, GoTo) and first.target.side)
    if relative and abs((start_yaw_deg + 180.0) % 360.0 - 180.0) > 10.0:
        tags.add("heading")
    return tuple(t for t in TAGS if t in tags)


# ---------------------------------------------------------------- (de)serialisation
_KINDS: dict[str, type[Any]] = {
    "turn": Turn,
    "face": Face,
    "move": Move,
    "climb": Climb,
    "road": FollowRoad,
    "goto": GoTo,
    "pass": Pass,
    "stop": Stop,
}


def step_to_dict(step: Step) -> dict[str, Any]:
    return asdict(step)


def step_from_dict(d: Any) -> Step:
    """One step from its JSON form; ValueError naming the field that is wrong."""
    if not isinstance(d, dict) or d.get("kind") not in _KINDS:
        raise ValueError(f"step kind must be one of {sorted(_KINDS)}, got {d!r:.60}")
    args = {k: v for k, v in d.items() if k != "kind"}
    if d["kind"] in ("goto", "pass"):
        target = args.get("target")
        if not isinstance(target, dict) or not isinstance(target.get("caption"), str):
            raise ValueError(f"{d['kind']}.target must be an object with a caption")
        args["target"] = Referent(**target)
    try:
        step: Step = _KINDS[d["kind"]](**args)
    except TypeError as exc:
        raise ValueError(f"{d['kind']}: {exc}") from None
    return step


# ---------------------------------------------------------------- geometry of a reference
@dataclass(frozen=True)
class Candidate:
    """Something a referent can pick out: an id, a caption, a footprint centre (north, east) and the
    footprint as boxes ``(north_min, north_max, east_min, east_max)`` in metres (a world object's
    box, or the 5 m cells a map has of it; none: the centre alone)."""

    key: int
    caption: str
    centre_ne_m: tuple[float, float]
    boxes: tuple[tuple[float, float, float, float], ...] = ()

    def distance_m(self, point_ne_m: tuple[float, float]) -> float:
        """From ``point_ne_m`` to the nearest part of the footprint (0 inside it)."""
        if not self.boxes:
            return math.dist(point_ne_m, self.centre_ne_m)
        n, e = point_ne_m
        return min(math.hypot(max(n0 - n, 0.0, n - n1), max(e0 - e, 0.0, e - e1)) for n0, n1, e0, e1 in self.boxes)


def relative(frm: tuple[float, float], heading_deg: float, to: tuple[float, float]) -> tuple[float, float]:
    """(along_m, lateral_m) of ``to`` seen from ``frm`` facing ``heading_deg`` (lateral positive right)."""
    dn, de = to[0] - frm[0], to[1] - frm[1]
    h = math.radians(heading_deg)
    return (dn * math.cos(h) + de * math.sin(h), -dn * math.sin(h) + de * math.cos(h))


#: What "on your left / right" needs: at least this far to the side of the heading.
SIDE_MIN_M = 2.0
#: A relation's target ("the warehouse next to the pond") stands within this of its anchor's
#: footprint: the generator chooses anchors that near, and the executor keeps looking round the
#: anchor while what it has mapped is farther.
RELATION_MAX_M = 45.0


#: How far clear of a passed object's footprint the UAV flies beside it, and how far beyond its far
#: edge a "pass" ends.
PASS_CLEAR_M = 8.0
PASS_BEYOND_M = 10.0


def pass_points(
    frm: tuple[float, float], footprint_ne_m: Sequence[tuple[float, float]], side: Side
) -> tuple[tuple[float, float], tuple[float, float]]:
    """Where "pass it on your ``side``" goes from ``frm``: the point beside the footprint (its
    points, NE metres) and the point beyond it, both on the far side from ``side`` of the line
    from ``frm`` to the footprint's centre, facing along that line."""
    cn = sum(p[0] for p in footprint_ne_m) / len(footprint_ne_m)
    ce = sum(p[1] for p in footprint_ne_m) / len(footprint_ne_m)
    heading = math.degrees(math.atan2(ce - frm[1], cn - frm[0]))
    offsets = [relative((cn, ce), heading, p) for p in footprint_ne_m]
    lateral = (
        max(lat for _, lat in offsets) + PASS_CLEAR_M
        if side == "left"
        else min(lat for _, lat in offsets) - PASS_CLEAR_M
    )
    beyond = max(a for a, _ in offsets) + PASS_BEYOND_M
    h = math.radians(heading)
    fwd, right = (math.cos(h), math.sin(h)), (-math.sin(h), math.cos(h))
    beside = (cn + right[0] * lateral, ce + right[1] * lateral)
    return beside, (beside[0] + fwd[0] * beyond, beside[1] + fwd[1] * beyond)


def names(words: str, caption: str) -> bool:
    """Whether ``words`` name an object captioned ``caption``: every word of them is in it ("white
    building" names a "tall white building" too, as the content-word matcher labels it)."""
    return set(words.split()) <= set(caption.split())


def ranked(
    ref: Referent, candidates: Sequence[Candidate], frm: tuple[float, float], heading_deg: float
) -> list[tuple[float, Candidate]]:
    """Candidates ``ref``'s caption names (:func:`names`) that its other words allow, best first,
    with the score that ranks them (smaller is better: distance, along-track distance, or the
    distance from the candidate's centre to the nearest part of the anchor: "the warehouse nearest
    to the pond" is judged from the pond's shore, which is also the part of it seen first). An
    ordinal counts only candidates ahead; its k-th entry is the answer (see :func:`resolve`)."""
    same = [c for c in candidates if names(ref.caption, c.caption)]
    if ref.side is not None:
        sign = 1.0 if ref.side == "right" else -1.0
        same = [c for c in same if sign * relative(frm, heading_deg, c.centre_ne_m)[1] > SIDE_MIN_M]
    if ref.ordinal is not None:
        ahead = [(relative(frm, heading_deg, c.centre_ne_m)[0], c) for c in same]
        return sorted(((a, c) for a, c in ahead if a > 0.0), key=lambda t: t[0])
    if ref.anchor is not None:
        anchors = [a for a in candidates if names(ref.anchor, a.caption)]
        if not anchors:
            return []
        return sorted(((min(a.distance_m(c.centre_ne_m) for a in anchors), c) for c in same), key=lambda t: t[0])
    return sorted(((math.dist(c.centre_ne_m, frm), c) for c in same), key=lambda t: t[0])


def resolve(
    ref: Referent, candidates: Sequence[Candidate], frm: tuple[float, float], heading_deg: float
) -> Candidate | None:
    """The candidate ``ref`` picks out from the pose (``frm``, ``heading_deg``), or None."""
    order = ranked(ref, candidates, frm, heading_deg)
    k = (ref.ordinal or 1) - 1
    return order[k][1] if len(order) > k else None


def margin_m(ref: Referent, candidates: Sequence[Candidate], frm: tuple[float, float], heading_deg: float) -> float:
    """How clearly ``ref`` picks its answer: the score gap to the nearest rival in the ranking
    (infinite when it has none). The generator keeps only references with a clear margin."""
    order = ranked(ref, candidates, frm, heading_deg)
    k = (ref.ordinal or 1) - 1
    if len(order) <= k:
        return 0.0
    gaps = [abs(order[k][0] - order[j][0]) for j in (k - 1, k + 1) if 0 <= j < len(order)]
    return min(gaps) if gaps else math.inf
