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
from collections.abc import Sequence
from dataclasses import asdict, dataclass
from typing import Any

import numpy as np

from flight_app.metrics import resample_path, score_episode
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
    #: The route program the instruction says (``flight_app.route`` steps as dicts); empty for the
    #: landmark-chain episodes of the first suites.
    program: tuple[dict[str, Any], ...] = ()
    tags: tuple[str, ...] = ()  # ``flight_app.route.TAGS`` the instruction uses
    distractor_ids: tuple[int, ...] = ()  # objects of a referent's caption that it does not mean
    stop: str = ""  # how the instruction ends: "land", "hover" or "" (not said)

    def as_dict(self) -> dict[str, Any]:
        return asdict(self)

    def score(self, flown_ned_m: Sequence[Sequence[float]], *, steps: int, step_cap: int | None) -> dict[str, Any]:
        """NE / SR / OSR / nDTW / SDTW of a flown path (the start is prepended). DTW depends on
        sampling density, so both paths are resampled every 2 m first."""
        path = resample_path([self.start_ned_m, *flown_ned_m], 2.0)
        s = score_episode(
            path,
            resample_path(self.reference_path_ned_m, 2.0),
            self.goal_ned_m,
            steps=steps,
            step_cap=step_cap,
        )
        return {
            "ne_m": round(s.ne_m, 2),
            "sr": int(s.success),
            "osr": int(s.oracle_success),
            "ndtw": round(s.ndtw, 3),
            "sdtw": round(s.sdtw, 3),
            "path_length_m": round(s.path_length_m, 1),
            "hit_step_cap": s.hit_step_cap,
        }


def widen_fence(geofence: dict[str, Any], scenario: Scenario) -> None:
    """Grow a geofence config section (in place) so that it holds ``scenario`` with 60 m to spare
    and 10 m above its altitude; never shrinks it."""
    reach = max(math.hypot(p[0], p[1]) for p in scenario.reference_path_ned_m)
    top = max(scenario.altitude_m, *(-p[2] for p in scenario.reference_path_ned_m))
    geofence["max_distance_from_home_m"] = max(geofence["max_distance_from_home_m"], reach + 60.0)
    geofence["ceiling_m"] = max(geofence["ceiling_m"], top + 10.0)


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


def _nearest_of_its_kind(world: World, obj: SceneObject, frm: tuple[float, float], ahead_only: bool = False) -> bool:
    """Seen from ``frm``, "the <caption>" means ``obj``: no object with its caption is nearer (by
    5 m); with ``ahead_only``, only objects north of ``frm`` count (what the camera sees first)."""
    d = math.dist(approach_point(obj, frm, 0.0), frm)
    return all(
        math.dist(approach_point(o, frm, 0.0), frm) > d + 5.0
        for o in world.objects
        if o.caption == obj.caption and o.instance_id != obj.instance_id and (not ahead_only or o.north[1] > frm[0])
    )


def landmark_chain(
    world: World,
    legs: Sequence[tuple[float, float]],
    *,
    standoff_m: float = 5.0,
    rng: np.random.Generator | None = None,
) -> tuple[list[SceneObject], list[tuple[float, float]]]:
    """Landmarks for a route from the origin: the first 40-90 m ahead (``legs[0]`` from the
    origin, north +-45 degrees), each next one ``legs[k]`` from the previous one's centre, with a
    different caption, at least 20 m of flying away, and the nearest of its caption from where the
    UAV is then. The nearest candidate is taken, or a random one with ``rng``. Returns the objects
    and the approach points (origin first)."""
    candidates = [o for o in world.objects if o.class_id in _LANDMARK_CLASSES]
    chosen: list[SceneObject] = []
    points = [(0.0, 0.0)]
    centre = (0.0, 0.0)
    for k, (lo, hi) in enumerate(legs):
        here = points[-1]
        options = [
            o
            for o in candidates
            if o not in chosen
            and (not chosen or o.caption != chosen[-1].caption)
            and lo <= math.dist(o.centre, centre) <= hi
            and (k > 0 or abs(math.degrees(math.atan2(o.centre[1], o.centre[0]))) <= 45.0)
            and (k == 0 or math.dist(approach_point(o, here, standoff_m), here) >= 20.0)
            and _nearest_of_its_kind(world, o, here, ahead_only=k == 0)
        ]
        if not options:
            where = "ahead of the start" if k == 0 else f"from the {chosen[-1].caption}"
            raise ValueError(f"world {world.seed} has no landmark {k + 1} {lo:g}-{hi:g} m {where}")
        if rng is None:
            o = min(options, key=lambda c: math.dist(c.centre, centre))
        else:
            o = options[int(rng.integers(len(options)))]
        chosen.append(o)
        points.append(approach_point(o, here, standoff_m))
        centre = o.centre
    return chosen, points


def scenario_from_chain(
    name: str,
    seed: int,
    instruction: str,
    chain: tuple[list[SceneObject], list[tuple[float, float]]],
    altitude_m: float,
) -> Scenario:
    objs, points = chain
    down = -altitude_m
    path = ((0.0, 0.0, 0.0), *((n, e, down) for n, e in points))
    return Scenario(
        name=name,
        seed=seed,
        instruction=instruction,
        altitude_m=altitude_m,
        start_ned_m=(0.0, 0.0, 0.0),
        start_yaw_deg=0.0,
        reference_path_ned_m=path,
        goal_ned_m=path[-1],
        landmark_ids=tuple(o.instance_id for o in objs),
    )


def builtin_scenario(seed: int = 0, *, altitude_m: float = 20.0, standoff_m: float = 5.0) -> Scenario:
    """The simulator's default mission in world ``seed``: two landmarks, the nearest candidates."""
    world = generate_world(seed)
    chain = landmark_chain(world, [(40.0, 90.0), (25.0, 100.0)], standoff_m=standoff_m)
    a, b = chain[0]
    instruction = f"Fly to the {a.caption}, then go to the {b.caption}."
    return scenario_from_chain(f"builtin-{seed}", seed, instruction, chain, altitude_m)
