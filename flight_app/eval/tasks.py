"""The evaluation task suites: seeded episodes in the procedural worlds, stored as versioned JSON.

Two generations, both shipped in ``flight_app/eval/suites``:

* **v2** (``flight-app-tasks/2``; ``simple``, ``directional``, ``referential``, ``complex``,
  ``paraphrase``): instructions as people give directions, generated from route programs over the
  world's geometry by :mod:`flight_app.eval.episodes` (which says what makes an episode
  followable) and rendered to English by :mod:`flight_app.eval.phrasing`. Each episode carries its
  program, its tags (``flight_app.route.TAGS``), its distractors and how it ends; it starts at the
  origin (an intersection) at a heading drawn over the full circle. ``<split>-mini`` is the first
  10 episodes of a split, for slow planners.
* **v1** (``flight-app-tasks/1``; ``simple-v1``, ``complex-v1``): chains of landmark captions from
  the origin facing north ("Head for the blue warehouse. Then fly over to the radio tower."), every
  target the nearest of its caption, 1-2 landmarks (paths ~40-130 m) or 4-5 (~160-440 m). Kept so
  that earlier results stay comparable; "fly to the nearest matching cell" wins them by
  construction.

File format::

    {"schema": "flight-app-tasks/2", "split": "simple", "generator": {...}, "dropped": {...},
     "episodes": [{"name": "simple-0000", "seed": 100000, "instruction": "...", "altitude_m": 20.0,
                   "start_ned_m": [0, 0, 0], "start_yaw_deg": 212.4,
                   "reference_path_ned_m": [[0, 0, 0], [0, 0, -20], ...], "goal_ned_m": [n, e, d],
                   "landmark_ids": [71], "program": [{"kind": "goto", "target": {...}}, ...],
                   "tags": ["ordinal", "stop"], "distractor_ids": [12, 40], "stop": "land"}, ...]}

Positions are local NED metres of the world (origin = take-off point). A v1 file has no program,
tags, distractors or stop. Pure apart from reading and writing the file.
"""

from __future__ import annotations

import json
from importlib import resources
from pathlib import Path
from typing import Any

import numpy as np

from flight_app.sim.scenario import Scenario, landmark_chain, scenario_from_chain
from flight_app.sim.world import generate_world

SCHEMA = "flight-app-tasks/2"
SCHEMA_V1 = "flight-app-tasks/1"
V1_SPLITS = ("simple", "complex")  # the v1 landmark-chain generator's splits
V2_SPLITS = ("simple", "directional", "referential", "complex", "paraphrase")
MINI_EPISODES = 10
_FIRST = ("Fly to the {}", "Head for the {}", "Go to the {}", "Take off and fly toward the {}", "Find the {}")
_NEXT = (
    ", then go to the {}",
    ". Then fly over to the {}",
    ", after that head to the {}",
    ". Next, continue to the {}",
)
_LAST = (
    ", finally stop by the {}",
    ". Finally, fly to the {} and hover there",
    ", then end at the {}",
    ". After that, stop at the {}",
)


def _legs(split: str, rng: np.random.Generator) -> list[tuple[float, float]]:
    if split == "simple":
        return [(40.0, 90.0)] + ([(25.0, 70.0)] if rng.random() < 0.6 else [])
    n = 4 if rng.random() < 0.5 else 5
    return [(40.0, 90.0)] + [(70.0, 150.0)] * (n - 1)


def _instruction(captions: list[str], rng: np.random.Generator) -> str:
    parts = [_FIRST[int(rng.integers(len(_FIRST)))].format(captions[0])]
    for k, cap in enumerate(captions[1:], start=1):
        pool = _LAST if k == len(captions) - 1 and k > 1 else _NEXT
        parts.append(pool[int(rng.integers(len(pool)))].format(cap))
    return "".join(parts) + "."


def generate_suite(split: str, episodes: int, *, first_world_seed: int = 0, altitude_m: float = 20.0) -> list[Scenario]:
    """``episodes`` episodes of ``split`` from consecutive world seeds (worlds without a valid route
    are skipped). The same arguments always give the same suite."""
    if split not in V1_SPLITS:
        raise ValueError(f"split must be one of {V1_SPLITS}, got {split!r}")
    out: list[Scenario] = []
    seed = first_world_seed
    while len(out) < episodes:
        rng = np.random.default_rng([seed, V1_SPLITS.index(split)])
        world = generate_world(seed)
        try:
            chain = landmark_chain(world, _legs(split, rng), rng=rng)
        except ValueError:
            seed += 1
            continue
        text = _instruction([o.caption for o in chain[0]], rng)
        out.append(scenario_from_chain(f"{split}-{len(out):04d}", seed, text, chain, altitude_m))
        seed += 1
        if seed > first_world_seed + 20 * episodes + 100:
            raise ValueError(f"could not find {episodes} {split} episodes")
    return out


def _round(v: Any) -> Any:
    if isinstance(v, float):
        return round(v, 3)
    if isinstance(v, (list, tuple)):
        return [_round(x) for x in v]
    if isinstance(v, dict):
        return {k: _round(x) for k, x in v.items()}
    return v


def suite_document(
    split: str, episodes: list[Scenario], dropped: dict[str, int] | None = None, **generator: Any
) -> dict[str, Any]:
    return {
        "schema": SCHEMA,
        "split": split,
        "generator": generator,
        "dropped": dict(sorted((dropped or {}).items())),
        "episodes": [{k: _round(v) for k, v in e.as_dict().items()} for e in episodes],
    }


def save_suite(
    path: Path, split: str, episodes: list[Scenario], dropped: dict[str, int] | None = None, **generator: Any
) -> None:
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(json.dumps(suite_document(split, episodes, dropped, **generator), indent=1) + "\n")


_FIELDS: dict[str, tuple[type, ...]] = {
    "name": (str,),
    "seed": (int,),
    "instruction": (str,),
    "altitude_m": (int, float),
    "start_ned_m": (list,),
    "start_yaw_deg": (int, float),
    "reference_path_ned_m": (list,),
    "goal_ned_m": (list,),
    "landmark_ids": (list,),
}
_V2_FIELDS: dict[str, tuple[type, ...]] = {
    "program": (list,),
    "tags": (list,),
    "distractor_ids": (list,),
    "stop": (str,),
}


def _point(v: Any, field: str) -> tuple[float, ...]:
    if not isinstance(v, list) or len(v) != 3 or not all(isinstance(c, (int, float)) for c in v):
        raise ValueError(f"{field} must be [north, east, down] metres, got {v!r:.60}")
    return tuple(float(c) for c in v)


def _episode(e: Any, index: int, v2: bool) -> Scenario:
    where = f"episode {index}" + (f" ({e['name']})" if isinstance(e, dict) and isinstance(e.get("name"), str) else "")
    if not isinstance(e, dict):
        raise ValueError(f"{where}: not an object")
    fields = {**_FIELDS, **(_V2_FIELDS if v2 else {})}
    for field, types in fields.items():
        if field not in e:
            raise ValueError(f"{where}: missing field {field!r}")
        if not isinstance(e[field], types) or isinstance(e[field], bool):
            raise ValueError(f"{where}: field {field!r} has the wrong type ({type(e[field]).__name__})")
    try:
        path = tuple(_point(p, "reference_path_ned_m") for p in e["reference_path_ned_m"])
        if len(path) < 2:
            raise ValueError("reference_path_ned_m needs at least two points")
        extra: dict[str, Any] = {}
        if v2:
            from flight_app.route import TAGS, step_from_dict

            for step in e["program"]:
                step_from_dict(step)
            unknown = set(e["tags"]) - set(TAGS)
            if unknown:
                raise ValueError(f"tags: unknown {sorted(unknown)}")
            if e["stop"] not in ("", "land", "hover"):
                raise ValueError(f"stop must be land, hover or empty, got {e['stop']!r}")
            extra = {
                "program": tuple(e["program"]),
                "tags": tuple(e["tags"]),
                "distractor_ids": tuple(int(i) for i in e["distractor_ids"]),
                "stop": e["stop"],
            }
        return Scenario(
            name=e["name"],
            seed=e["seed"],
            instruction=e["instruction"],
            altitude_m=float(e["altitude_m"]),
            start_ned_m=_point(e["start_ned_m"], "start_ned_m"),  # type: ignore[arg-type]
            start_yaw_deg=float(e["start_yaw_deg"]),
            reference_path_ned_m=path,  # type: ignore[arg-type]
            goal_ned_m=_point(e["goal_ned_m"], "goal_ned_m"),  # type: ignore[arg-type]
            landmark_ids=tuple(int(i) for i in e["landmark_ids"]),
            **extra,
        )
    except (ValueError, TypeError) as exc:
        raise ValueError(f"{where}: {exc}") from None


def parse_suite(doc: Any) -> tuple[str, list[Scenario]]:
    """A suite document (v1 or v2); ValueError naming the episode and the field that is wrong."""
    schema = doc.get("schema") if isinstance(doc, dict) else None
    if schema not in (SCHEMA, SCHEMA_V1):
        raise ValueError(f"not a {SCHEMA} (or {SCHEMA_V1}) task file")
    episodes = doc.get("episodes", [])
    if not isinstance(episodes, list):
        raise ValueError("episodes must be a list")
    return str(doc.get("split")), [_episode(e, i, schema == SCHEMA) for i, e in enumerate(episodes)]


def load_suite(name_or_path: str) -> tuple[str, list[Scenario]]:
    """A shipped suite by name (a split of ``V2_SPLITS``: ``simple`` is
    ``flight_app/eval/suites/simple-v2.json``, ``simple-mini`` its first 10 episodes, ``simple-v1``
    the landmark chains) or a file path."""
    mini = name_or_path.endswith("-mini") and name_or_path[: -len("-mini")] in V2_SPLITS
    base = name_or_path[: -len("-mini")] if mini else name_or_path
    if base in V2_SPLITS:
        text = resources.files("flight_app.eval").joinpath(f"suites/{base}-v2.json").read_text()
    elif base in (f"{s}-v1" for s in V1_SPLITS):
        text = resources.files("flight_app.eval").joinpath(f"suites/{base}.json").read_text()
    else:
        text = Path(name_or_path).read_text()
    split, episodes = parse_suite(json.loads(text))
    return (f"{split}-mini", episodes[:MINI_EPISODES]) if mini else (split, episodes)
