"""STMR encoding: orientation, UAV cell, pooling, trajectory, legend, text."""

import math

import numpy as np
import pytest

from flight_app.mapping import SemanticMap, estimate_tokens
from flight_app.mapping.stmr import sparse_text


def _block(n0: float, n1: float, e0: float, e1: float) -> np.ndarray:
    """Points every 0.5 m over north n0..n1, east e0..e1, 1.5 m up."""
    nn, ee = np.meshgrid(np.arange(n0 + 0.25, n1, 0.5), np.arange(e0 + 0.25, e1, 0.5), indexing="ij")
    return np.stack([nn.ravel(), ee.ravel(), np.full(nn.size, -1.5)], axis=1)


def _seen_thrice(m: SemanticMap, pts: np.ndarray, labels: np.ndarray) -> None:
    """The same detections in three frames from three places: confirmed landmarks."""
    for k in range(3):
        m.integrate(pts, labels, camera_ned_m=(-50.0, 10.0 * k, -20.0), t_s=float(k))


def _landmark(m: SemanticMap, n: float, e: float, label: int, size_m: float = 2.0) -> None:
    """A confirmed landmark: a small labelled block centred on (n, e)."""
    pts = _block(n - size_m / 2, n + size_m / 2, e - size_m / 2, e + size_m / 2)
    _seen_thrice(m, pts, np.full(len(pts), label))


def _where(matrix, value):
    return {tuple(int(x) for x in rc) for rc in np.argwhere(matrix == value)}


def test_north_up_cell_indices_and_uav_cell():
    m = SemanticMap(label_names={1: "red building", 2: "white car"})
    _landmark(m, 20.0, -10.0, 1)  # 4 cells north, 2 cells west
    _landmark(m, -30.0, 45.0, 2)  # 6 cells south, 9 cells east
    s = m.stmr([0.0, 0.0, -10.0], heading_deg=0.0)
    assert s.matrix.shape == (20, 20) and s.matrix.dtype == np.int16
    assert s.uav_cell == (10, 10)
    assert _where(s.matrix, 1) == {(6, 8)}
    assert _where(s.matrix, 2) == {(16, 19)}
    assert s.cell_center_ned(6, 8) == pytest.approx((20.0, -10.0))
    assert s.legend == {1: "red building", 2: "white car"}


def test_window_follows_the_uav_position():
    m = SemanticMap()
    _landmark(m, 120.0, 205.0, 3)
    s = m.stmr([100.0, 200.0, -10.0])
    assert _where(s.matrix, 3) == {(6, 11)}
    assert s.legend == {3: "landmark 3"}


def test_heading_up_rotates_the_window():
    m = SemanticMap()
    _landmark(m, 0.0, 20.0, 1)  # east of the UAV
    _landmark(m, 10.0, 0.0, 2)  # north of the UAV
    north_up = m.stmr([0.0, 0.0, -10.0], heading_deg=90.0)
    assert _where(north_up.matrix, 1) == {(10, 14)}  # heading does not rotate a north-up map
    s = m.stmr([0.0, 0.0, -10.0], heading_deg=90.0, orientation="heading-up")
    assert _where(s.matrix, 1) == {(6, 10)}  # facing east: east is straight ahead (up)
    assert _where(s.matrix, 2) == {(10, 8)}  # and north is to the left
    assert s.cell_center_ned(6, 10) == pytest.approx((0.0, 20.0), abs=1e-9)
    assert "heading-up" in s.text and "facing east (90 deg)" in s.text


def test_odd_size_and_other_cell_sizes():
    m = SemanticMap()
    _landmark(m, 30.0, 0.0, 1)
    s = m.stmr([0.0, 0.0, -10.0], cells=21, cell_m=10.0)
    assert s.uav_cell == (10, 10)
    assert _where(s.matrix, 1) == {(7, 10)}
    s = m.stmr([0.0, 0.0, -10.0], cells=9, cell_m=2.5)  # cells smaller than... still samples >= 1
    assert (s.matrix == 1).sum() == 0  # 30 m north is outside a 22.5 m window


def test_pooling_majority_ties_prefer_sub_goal_then_lower_id():
    # Cell (10, 11) spans north -2.5..2.5, east 2.5..7.5, sampled at columns north -2..2, east 3..7.
    m = SemanticMap()
    two, three = _block(-2.0, 2.0, 2.0, 6.0), _block(-2.0, 2.0, 6.0, 8.0)  # 3 columns of 5 : 2 of 5
    _seen_thrice(m, np.concatenate([two, three]), np.repeat([2, 3], [len(two), len(three)]))
    assert m.stmr([0.0, 0.0, -10.0]).matrix[10, 11] == 2
    m = SemanticMap()
    two, three = _block(-2.0, 0.0, 2.0, 8.0), _block(0.0, 2.0, 2.0, 8.0)  # 2 rows of 5 each: a tie
    _seen_thrice(m, np.concatenate([two, three]), np.repeat([2, 3], [len(two), len(three)]))
    assert m.stmr([0.0, 0.0, -10.0]).matrix[10, 11] == 2  # lower id
    assert m.stmr([0.0, 0.0, -10.0], priority_labels=(3,)).matrix[10, 11] == 3  # sub-goal first


def test_a_landmark_seen_once_is_shown_unconfirmed():
    m = SemanticMap(label_names={1: "red building", 2: "white car"})
    pts = _block(19.0, 21.0, -11.0, -9.0)
    m.integrate(pts, np.full(len(pts), 1), camera_ned_m=(0.0, 0.0, -20.0))
    s = m.stmr([0.0, 0.0, -10.0])
    assert not (s.matrix > 0).any()  # nothing confirmed yet
    assert _where(s.tentative, 1) == {(6, 8)}
    grid = s.text.splitlines()[-20:]
    assert grid[6].split()[9] == "1?"
    assert "n? = landmark n not yet confirmed" in s.text
    assert "1 = red building (unconfirmed)" in s.text and "2 = white car (not in view)" in s.text
    assert "r6: 8=1?" in sparse_text(s)
    _landmark(m, 20.0, -10.0, 1)  # seen from more places: confirmed
    s = m.stmr([0.0, 0.0, -10.0])
    assert _where(s.matrix, 1) == {(6, 8)} and not s.tentative.any()


def test_trajectory_is_minus_one_and_landmarks_win_over_it():
    m = SemanticMap()
    m.mark_visited([0.0, 0.0, -10.0])
    m.mark_visited([0.0, -30.0, -10.0])  # flew 30 m west
    _landmark(m, 0.0, -20.0, 5)
    s = m.stmr([0.0, -30.0, -10.0])
    row = s.matrix[10].tolist()
    # The UAV is now at column 10; home is 6 cells east (column 16); the landmark is 2 cells east.
    assert row[10:17] == [-1, -1, 5, -1, -1, -1, -1]
    assert row[17] == 0
    assert "its cell holds -1" in s.text


def test_heights_layer():
    m = SemanticMap()
    m.integrate(np.array([[20.0, 0.0, -14.5], [20.0, 1.0, -2.0]]), np.array([0, 1]))
    s = m.stmr([0.0, 0.0, -10.0], height_layer=True)
    assert s.heights_m[6, 10] == pytest.approx(15.0)
    assert math.isnan(s.heights_m[0, 0])
    assert "Obstacle top per cell" in s.text
    assert "Obstacle" not in m.stmr([0.0, 0.0, -10.0]).text


def test_text_is_aligned_and_states_everything_the_prompt_needs():
    m = SemanticMap(label_names={1: "red building", 2: "road"})
    _landmark(m, 20.0, -10.0, 1)
    s = m.stmr([0.0, 0.0, -10.0], heading_deg=135.0)
    lines = s.text.splitlines()
    assert "20x20 cells of 5 m (100 m x 100 m)" in lines[0]
    assert "row 0 is the north edge, column 0 the west edge" in lines[0]
    assert "row 10, column 10" in lines[1] and "south-east (135 deg)" in lines[1]
    assert "1 = red building" in s.text and "2 = road (not in view)" in s.text
    grid = lines[-20:]
    assert len({len(line) for line in grid}) == 1  # aligned rows
    assert grid[10].split()[11] == "U"  # row label, then columns 0..: column 10 is the 11th token after it
    assert grid[6].split()[9] == "1"
    assert s.chars == len(s.text) and 0 < s.approx_tokens < s.chars


def test_token_estimate_is_plausible():
    assert estimate_tokens("hello world") == 2
    assert estimate_tokens(" 0  0 -1") <= 6
    assert estimate_tokens("") == 0


@pytest.mark.parametrize(
    ("kwargs", "match"),
    [
        ({"cells": 2}, "cells"),
        ({"cells": 20.0}, "cells"),
        ({"cell_m": 0.0}, "cell_m"),
        ({"orientation": "south-up"}, "orientation"),
        ({"heading_deg": math.nan}, "heading_deg"),
    ],
)
def test_bad_arguments(kwargs, match):
    with pytest.raises(ValueError, match=match):
        SemanticMap().stmr([0.0, 0.0, 0.0], **kwargs)
    with pytest.raises(ValueError, match="center_ned"):
        SemanticMap().stmr([0.0, math.inf, 0.0])


def test_empty_map_is_all_zero():
    s = SemanticMap().stmr([0.0, 0.0, -10.0])
    assert not s.matrix.any()
    assert "no landmarks yet" in s.text
