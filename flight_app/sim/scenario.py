"""Missions in the simulated world: an instruction, where the UAV starts, the reference path, the goal.

:func:`builtin_scenario` picks, from a seeded world, a landmark (a building or the tower) 40-90 m
ahead of the start (north, +-45 degrees) and a second one with a different caption 25-100 m from it,
each the nearest of its caption (by 5 m) from where the UAV is when it looks for it, and writes "fly
to the <first>, then go to the <second>". Each landmark is approached at its footprint's point
nearest to where the UAV comes from, ``standoff_m`` outside it; the reference path is take-off at
the start, then approach 1 -> approach 2 at the flight altitude; the goal is approach 2. Pure.
"""

from __future__ import annotations

import math
from dataclasses import asdict, dataclass
from typing import Any

from flight_app.sim.world import CLASS_IDS, SceneObject, World, generate_world

Ned = tuple[float, float, float]
_LANDMARK_CLASSES = (CLASS_IDS["building"], CLASS_IDS["tower"])


@dataclass(frozen=True)
class Scenario:
    name: str
    seed: int
    instruction: str
    altitude_m: float
    start_ned_m: Ned
    start_yaw_deg: float
    reference_path_ned_m: tuple[Ned, ...]
    goal_ned_m: Ned
    landmark_ids: tuple[int, ...]

    def as_dict(self) -> dict[str, Any]:
        return asdict(self)


def approach_point(obj: SceneObject, frm: tuple[float, float], standoff_m: float) -> tuple[float, float]:
    """The point ``standoff_m`` outside ``obj``'s footprint on the way from ``frm`` (north, east)."""
    n = min(max(frm[0], obj.north[0]), obj.north[1])
    e = min(max(frm[1], obj.east[0]), obj.east[1])
    dn, de = frm[0] - n, frm[1] - e
    d = math.hypot(dn, de)
    if d < 1e-6:
        return float(n), float(e)
    k = min(standoff_m, d) / d
    return float(n + dn * k), float(e + de * k)


def _distinct(world: World, obj: SceneObject, within_m: float) -> bool:
    """No other object with the same caption within ``within_m`` (the instruction is unambiguous)."""
    return not any(
        o.instance_id != obj.instance_id and o.caption == obj.caption and math.dist(o.centre, obj.centre) < within_m
        for o in world.objects
    )


def _nearest_of_its_kind(world: World, obj: SceneObject, frm: tuple[float, float], ahead_only: bool = False) -> bool:
    """Seen from ``frm``, "the <caption>" means ``obj``: no object with its caption is nearer (by
    5 m); with ``ahead_only``, only objects north of ``frm`` count (what the camera sees first)."""
    d = math.dist(approach_point(obj, frm, 0.0), frm)
    return all(
        math.dist(approach_point(o, frm, 0.0), frm) > d + 5.0
        for o in world.objects
        if o.caption == obj.caption and o.instance_id != obj.instance_id and (not ahead_only or o.north[1] > frm[0])
    )


def builtin_scenario(seed: int = 0, *, altitude_m: float = 20.0, standoff_m: float = 5.0) -> Scenario:
    world = generate_world(seed)
    return scenario_in(world, seed, altitude_m=altitude_m, standoff_m=standoff_m)


def scenario_in(world: World, seed: int, *, altitude_m: float = 20.0, standoff_m: float = 5.0) -> Scenario:
    candidates = [o for o in world.objects if o.class_id in _LANDMARK_CLASSES]

    def bearing(p: tuple[float, float]) -> float:
        return math.degrees(math.atan2(p[1], p[0]))

    first = [
        o
        for o in candidates
        if 40.0 <= math.hypot(*o.centre) <= 90.0
        and abs(bearing(o.centre)) <= 45.0
        and _nearest_of_its_kind(world, o, (0.0, 0.0), ahead_only=True)
    ]
    if not first:
        raise ValueError(f"world {seed} has no distinctive landmark 40-90 m ahead of the start")
    a = min(first, key=lambda o: math.hypot(*o.centre))
    p1 = approach_point(a, (0.0, 0.0), standoff_m)
    second = [
        o
        for o in candidates
        if o.caption != a.caption
        and 25.0 <= math.dist(o.centre, a.centre) <= 100.0
        and math.dist(approach_point(o, p1, standoff_m), p1) >= 20.0
        and _nearest_of_its_kind(world, o, p1)
    ]
    if not second:
        raise ValueError(f"world {seed} has no second landmark 25-100 m from the {a.caption}")
    b = min(second, key=lambda o: math.dist(o.centre, a.centre))
    p2 = approach_point(b, p1, standoff_m)
    down = -altitude_m
    return Scenario(
        name=f"builtin-{seed}",
        seed=seed,
        instruction=f"Fly to the {a.caption}, then go to the {b.caption}.",
        altitude_m=altitude_m,
        start_ned_m=(0.0, 0.0, 0.0),
        start_yaw_deg=0.0,
        reference_path_ned_m=((0.0, 0.0, 0.0), (0.0, 0.0, down), (p1[0], p1[1], down), (p2[0], p2[1], down)),
        goal_ned_m=(p2[0], p2[1], down),
        landmark_ids=(a.instance_id, b.instance_id),
    )
