"""Navigation metrics against hand-computed cases and a brute-force DTW."""

import math
from functools import cache

import numpy as np
import pytest

from flight_app.metrics import aggregate, dtw, ndtw, path_length_m, resample_path, score_episode


def test_dtw_hand_computed():
    q = [(0, 0), (1, 0), (2, 0)]
    r = [(0, 0), (2, 0)]
    # Costs: q0-r0 0, q1 to either 1, q2-r1 0 -> DTW 1.
    assert dtw(q, r) == pytest.approx(1.0)
    assert ndtw(q, r) == pytest.approx(math.exp(-1.0 / (2 * 20.0)))
    assert dtw(r, r) == 0.0 and ndtw(r, r) == 1.0
    # Parallel paths 3 m apart, 3 points each: 3 matches of 3 m.
    assert dtw([(0, 0), (5, 0), (10, 0)], [(0, 3), (5, 3), (10, 3)]) == pytest.approx(9.0)


def _dtw_brute(q, r):
    @cache
    def d(i, j):
        c = float(np.linalg.norm(np.subtract(q[i], r[j])))
        if i == 0 and j == 0:
            return c
        best = min(
            d(i - 1, j) if i else math.inf,
            d(i, j - 1) if j else math.inf,
            d(i - 1, j - 1) if i and j else math.inf,
        )
        return c + best

    return d(len(q) - 1, len(r) - 1)


@pytest.mark.parametrize("seed", range(8))
def test_dtw_is_exact(seed):
    rng = np.random.default_rng(seed)
    q = [tuple(p) for p in rng.uniform(-50, 50, (int(rng.integers(1, 12)), 3))]
    r = [tuple(p) for p in rng.uniform(-50, 50, (int(rng.integers(1, 12)), 3))]
    assert dtw(q, r) == pytest.approx(_dtw_brute(q, r))


def test_success_radius_is_inclusive_and_horizontal():
    ref = [(0, 0, -10), (100, 0, -10)]
    at_20 = score_episode([(0, 0, -10), (80, 0, -10)], ref, (100, 0, -10), steps=5)
    assert at_20.ne_m == pytest.approx(20.0) and at_20.success
    beyond = score_episode([(0, 0, -10), (79.9, 0, -10)], ref, (100, 0, -10), steps=5)
    assert not beyond.success and beyond.sdtw == 0.0
    # 30 m above the goal: horizontal NE is 0 (success); 3-D NE is 30 (failure).
    above = [(0, 0, -10), (100, 0, -40)]
    assert score_episode(above, ref, (100, 0, -10), steps=2).success
    assert not score_episode(above, ref, (100, 0, -10), steps=2, horizontal=False).success


def test_oracle_success_and_sdtw():
    ref = [(0, 0, 0), (50, 0, 0), (100, 0, 0)]
    traj = [(0, 0, 0), (50, 0, 0), (95, 0, 0), (70, 30, 0)]  # passes the goal, ends 42 m away
    s = score_episode(traj, ref, (100, 0, 0), steps=3)
    assert s.oracle_success and not s.success and s.sdtw == 0.0
    assert s.ne_m == pytest.approx(math.hypot(30, 30))
    assert s.path_length_m == pytest.approx(50 + 45 + math.hypot(25, 30))
    good = score_episode(ref, ref, (100, 0, 0), steps=2)
    assert good.success and good.ndtw == 1.0 and good.sdtw == 1.0


def test_step_cap_episode_is_scored_at_its_final_position():
    ref = [(0, 0, 0), (10, 0, 0)]
    s = score_episode([(0, 0, 0), (9, 0, 0)], ref, (10, 0, 0), steps=500, step_cap=500)
    assert s.hit_step_cap and s.success
    assert not score_episode([(0, 0, 0)], ref, (10, 0, 0), steps=3, step_cap=500).hit_step_cap


def test_bad_inputs():
    with pytest.raises(ValueError, match="non-empty"):
        score_episode(np.empty((0, 3)), [(0, 0, 0)], (0, 0, 0), steps=0)
    with pytest.raises(ValueError, match="NaN"):
        dtw([(0, np.nan)], [(0, 0)])
    with pytest.raises(ValueError, match="dimensions"):
        dtw([(0, 0)], [(0, 0, 0)])
    with pytest.raises(ValueError, match="steps"):
        score_episode([(0, 0, 0)], [(0, 0, 0)], (0, 0, 0), steps=-1)


def test_resample_and_path_length():
    pts = resample_path([(0, 0), (10, 0), (10, 5)], spacing_m=5.0)
    np.testing.assert_allclose(pts, [(0, 0), (5, 0), (10, 0), (10, 5)])
    assert path_length_m(pts) == pytest.approx(15.0)
    np.testing.assert_allclose(resample_path([(1, 1), (1, 1)], 5.0), [(1, 1)])


def test_aggregate():
    ref = [(0, 0, 0), (10, 0, 0)]
    a = score_episode(ref, ref, (10, 0, 0), steps=2)
    b = score_episode([(0, 0, 0), (0, 100, 0)], ref, (10, 0, 0), steps=4)
    agg = aggregate([a, b])
    assert agg["sr"] == 0.5 and agg["episodes"] == 2 and agg["steps"] == 3
    assert agg["ne_m"] == pytest.approx((0 + math.hypot(10, 100)) / 2)
    assert aggregate([]) == {"episodes": 0.0}
