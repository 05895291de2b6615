"""Navigation metrics of AerialVLN / VLN: NE, SR, OSR, nDTW, SDTW, path length, steps. Pure numpy.

Choices (they move SR by whole points, so they are fixed here and tested):

* **Goal distance is horizontal (2-D north/east) by default**, as AerialVLN reports NE / SR / OSR;
  ``horizontal=False`` uses 3-D distance.
* **Success is ``distance <= radius``** (Ilharco et al. 2019: "within d_th"), radius 20 m.
* **An episode that hits the step cap is scored like any other**, at its final position: the cap ends
  the episode, it does not fail it (``EpisodeScore.hit_step_cap`` says it happened, so a report can
  count or exclude those). An episode with an empty trajectory is an error, not a zero.
* **DTW is exact** (full dynamic programme, O(|Q| |R|)) over the points as given, with Euclidean
  distance over all the coordinates given (pass (N, 2) arrays for horizontal DTW). nDTW =
  exp(-DTW / (|R| * radius)), SDTW = SR * nDTW (Ilharco et al.). DTW depends on how densely both
  paths are sampled: :func:`resample_path` makes that explicit.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
import numpy.typing as npt

SUCCESS_RADIUS_M = 20.0


def _as_path(name: str, path: npt.ArrayLike) -> npt.NDArray[np.float64]:
    arr = np.asarray(path, dtype=np.float64)
    if arr.ndim != 2 or arr.shape[0] == 0 or arr.shape[1] not in (2, 3):
        raise ValueError(f"{name} must be a non-empty (N, 2) or (N, 3) array of points, got {arr.shape}")
    if not np.all(np.isfinite(arr)):
        raise ValueError(f"{name} has NaN or inf coordinates")
    return arr


def goal_distance_m(position: npt.ArrayLike, goal: npt.ArrayLike, *, horizontal: bool = True) -> float:
    p = np.asarray(position, dtype=np.float64)
    g = np.asarray(goal, dtype=np.float64)
    dims = 2 if horizontal else min(p.shape[-1], g.shape[-1])
    return float(np.linalg.norm(p[..., :dims] - g[..., :dims]))


def path_length_m(path: npt.ArrayLike) -> float:
    """Sum of segment lengths over all the coordinates given."""
    arr = _as_path("path", path)
    return float(np.linalg.norm(np.diff(arr, axis=0), axis=1).sum())


def dtw(query: npt.ArrayLike, reference: npt.ArrayLike) -> float:
    """Exact dynamic time warping distance (sum of matched Euclidean distances) between two paths.

    Steps are (1, 0), (0, 1) and (1, 1); both paths' first and last points are matched. The
    programme runs along anti-diagonals so that each step is one vectorised numpy operation.
    """
    q = _as_path("query", query)
    r = _as_path("reference", reference)
    if q.shape[1] != r.shape[1]:
        raise ValueError(f"paths have different dimensions: {q.shape[1]} and {r.shape[1]}")
    n, m = q.shape[0], r.shape[0]
    cost = np.linalg.norm(q[:, None, :] - r[None, :, :], axis=2)
    big = np.inf
    acc = np.full((n + 1, m + 1), big)
    acc[0, 0] = 0.0
    for d in range(2, n + m + 1):  # d = i + j with 1-based i, j
        i = np.arange(max(1, d - m), min(n, d - 1) + 1)
        j = d - i
        best = np.minimum(np.minimum(acc[i - 1, j], acc[i, j - 1]), acc[i - 1, j - 1])
        acc[i, j] = cost[i - 1, j - 1] + best
    return float(acc[n, m])


def ndtw(query: npt.ArrayLike, reference: npt.ArrayLike, radius_m: float = SUCCESS_RADIUS_M) -> float:
    """Normalised DTW in (0, 1]: exp(-DTW / (|R| * radius))."""
    r = _as_path("reference", reference)
    return math.exp(-dtw(query, r) / (r.shape[0] * radius_m))


def resample_path(path: npt.ArrayLike, spacing_m: float) -> npt.NDArray[np.float64]:
    """Points every ``spacing_m`` metres along the polyline (first and last point kept)."""
    arr = _as_path("path", path)
    if not spacing_m > 0:
        raise ValueError(f"spacing_m must be positive, got {spacing_m}")
    seg = np.linalg.norm(np.diff(arr, axis=0), axis=1)
    dist = np.concatenate(([0.0], np.cumsum(seg)))
    total = float(dist[-1])
    if total == 0.0:
        return np.array(arr[:1])
    at = np.append(np.arange(0.0, total, spacing_m), total)
    return np.stack([np.interp(at, dist, arr[:, k]) for k in range(arr.shape[1])], axis=1)


@dataclass(frozen=True)
class EpisodeScore:
    """The metrics of one episode; distances in metres."""

    ne_m: float
    success: bool
    oracle_success: bool
    ndtw: float
    sdtw: float
    path_length_m: float
    steps: int
    hit_step_cap: bool

    def as_dict(self) -> dict[str, float | int | bool]:
        return {
            "ne_m": self.ne_m,
            "sr": float(self.success),
            "osr": float(self.oracle_success),
            "ndtw": self.ndtw,
            "sdtw": self.sdtw,
            "path_length_m": self.path_length_m,
            "steps": self.steps,
            "hit_step_cap": self.hit_step_cap,
        }


def score_episode(
    trajectory: npt.ArrayLike,
    reference: npt.ArrayLike,
    goal: npt.ArrayLike,
    *,
    steps: int,
    step_cap: int | None = None,
    radius_m: float = SUCCESS_RADIUS_M,
    horizontal: bool = True,
) -> EpisodeScore:
    """Score one episode from the flown ``trajectory`` (N, 3) NED, the ``reference`` path (M, 3) and
    the ``goal`` (3,). nDTW uses all three coordinates; goal distances follow ``horizontal``. See the
    module docstring for the conventions."""
    traj = _as_path("trajectory", trajectory)
    ref = _as_path("reference", reference)
    if steps < 0:
        raise ValueError(f"steps must be >= 0, got {steps}")
    ne = goal_distance_m(traj[-1], goal, horizontal=horizontal)
    closest = min(goal_distance_m(p, goal, horizontal=horizontal) for p in traj)
    success = ne <= radius_m
    n = ndtw(traj, ref, radius_m)
    return EpisodeScore(
        ne_m=ne,
        success=success,
        oracle_success=closest <= radius_m,
        ndtw=n,
        sdtw=n if success else 0.0,
        path_length_m=path_length_m(traj),
        steps=steps,
        hit_step_cap=step_cap is not None and steps >= step_cap,
    )


def aggregate(scores: list[EpisodeScore]) -> dict[str, float]:
    """Means over episodes (SR, OSR as fractions), plus the episode count."""
    if not scores:
        return {"episodes": 0.0}
    rows = [s.as_dict() for s in scores]
    keys = ("ne_m", "sr", "osr", "ndtw", "sdtw", "path_length_m", "steps")
    out = {k: float(np.mean([float(r[k]) for r in rows])) for k in keys}
    out["hit_step_cap"] = float(np.mean([float(r["hit_step_cap"]) for r in rows]))
    out["episodes"] = float(len(scores))
    return out


def wilson_interval(successes: int, n: int, z: float = 1.96) -> tuple[float, float]:
    """The Wilson score interval of a rate (95 % with the default ``z``); (0, 1) with no episodes.
    Unlike the normal approximation it stays inside [0, 1] and is honest at 0 / n and n / n."""
    if n <= 0:
        return (0.0, 1.0)
    if not 0 <= successes <= n:
        raise ValueError(f"successes must be within 0..{n}, got {successes}")
    p = successes / n
    denom = 1.0 + z * z / n
    centre = (p + z * z / (2 * n)) / denom
    half = z * math.sqrt(p * (1 - p) / n + z * z / (4 * n * n)) / denom
    return (max(0.0, centre - half), min(1.0, centre + half))


def mcnemar_p(only_a: int, only_b: int) -> float:
    """Two-sided exact McNemar p-value for paired successes: under the null each discordant episode
    is a fair coin, so the p-value is the binomial tail of the smaller count, doubled (at most 1)."""
    n = only_a + only_b
    if n == 0:
        return 1.0
    k = min(only_a, only_b)
    tail = sum(math.comb(n, i) for i in range(k + 1)) / 2.0**n
    return min(1.0, 2.0 * tail)
