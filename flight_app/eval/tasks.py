"""The evaluation task suites: seeded episodes in the procedural worlds, stored as versioned JSON.

Every episode is one world (its seed) with the UAV starting at the origin (a road intersection)
facing north, an instruction, the reference path and the goal, like an AerialVLN episode:

* ``simple`` (like the paper's simple set): 1-2 landmarks, the first 40-90 m ahead, the second
  25-70 m from it: paths of ~40-130 m.
* ``complex`` (like AerialVLN-S): 4-5 landmarks, each 70-150 m from the previous one, paths of
  ~160-440 m (mean ~280 m), with longer instructions.

Instructions come from templates with varied wording ("Head for the blue warehouse. Then fly over
to the radio tower."), naming each landmark by its caption ("the tall white building"); every
clause ends at a sentence end or "then / after that / next / finally", so the rule-based sub-goal
splitter and an LLM see the same structure. Landmarks are picked at random among the candidates
(seeded), so path lengths vary.

File format (``schema = "flight-app-tasks/1"``)::

    {"schema": "flight-app-tasks/1", "split": "simple", "generator": {"first_world_seed": 0, ...},
     "episodes": [{"name": "simple-0000", "seed": 12, "instruction": "...", "altitude_m": 20.0,
                   "start_ned_m": [0, 0, 0], "start_yaw_deg": 0.0,
                   "reference_path_ned_m": [[0, 0, 0], [0, 0, -20], ...], "goal_ned_m": [n, e, d],
                   "landmark_ids": [71, 98]}, ...]}

Positions are local NED metres of the world (origin = take-off point). Pure apart from reading and
writing the file.
"""

from __future__ import annotations

import json
from importlib import resources
from pathlib import Path
from typing import Any

import numpy as np

from flight_app.sim.scenario import Scenario, landmark_chain, scenario_from_chain
from flight_app.sim.world import generate_world

SCHEMA = "flight-app-tasks/1"
SPLITS = ("simple", "complex")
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
    if split not in SPLITS:
        raise ValueError(f"split must be one of {SPLITS}, got {split!r}")
    out: list[Scenario] = []
    seed = first_world_seed
    while len(out) < episodes:
        rng = np.random.default_rng([seed, SPLITS.index(split)])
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
    return v


def suite_document(split: str, episodes: list[Scenario], **generator: Any) -> dict[str, Any]:
    return {
        "schema": SCHEMA,
        "split": split,
        "generator": generator,
        "episodes": [{k: _round(v) for k, v in e.as_dict().items()} for e in episodes],
    }


def save_suite(path: Path, split: str, episodes: list[Scenario], **generator: Any) -> None:
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(json.dumps(suite_document(split, episodes, **generator), indent=1) + "\n")


def parse_suite(doc: Any) -> tuple[str, list[Scenario]]:
    if not isinstance(doc, dict) or doc.get("schema") != SCHEMA:
        raise ValueError(f"not a {SCHEMA} task file")
    split = str(doc.get("split"))
    eps = []
    for e in doc.get("episodes", []):
        eps.append(
            Scenario(
                name=str(e["name"]),
                seed=int(e["seed"]),
                instruction=str(e["instruction"]),
                altitude_m=float(e["altitude_m"]),
                start_ned_m=tuple(e["start_ned_m"]),
                start_yaw_deg=float(e["start_yaw_deg"]),
                reference_path_ned_m=tuple(tuple(p) for p in e["reference_path_ned_m"]),
                goal_ned_m=tuple(e["goal_ned_m"]),
                landmark_ids=tuple(int(i) for i in e["landmark_ids"]),
            )
        )
    return split, eps


def load_suite(split_or_path: str) -> tuple[str, list[Scenario]]:
    """A shipped suite by split name (``flight_app/eval/suites/<split>-v1.json``) or a file path."""
    if split_or_path in SPLITS:
        text = resources.files("flight_app.eval").joinpath(f"suites/{split_or_path}-v1.json").read_text()
    else:
        text = Path(split_or_path).read_text()
    return parse_suite(json.loads(text))
