"""The report's figure, checked without looking at pixels: axes in metres, a legend naming every layer,
a scale bar, the altitude profile, step numbers, the same size every run; and the Markdown names the
flight."""

from __future__ import annotations

import cv2
import numpy as np

from flight_app.config import GeofenceConfig
from flight_app.mapping import SemanticMap
from flight_app.mission.report import FIGURE_PX, LANDMARK_COLOURS, report_figure, write_report
from flight_app.mission.runtime import MissionResult, StepRecord
from flight_app.safety.geofence import AppFence


def _map() -> SemanticMap:
    m = SemanticMap(label_names={1: "red building"})
    pts = np.array([[30.0 + i * 0.5, 10.0 + j * 0.5, -5.0] for i in range(10) for j in range(10)], np.float32)
    for k in range(3):  # three frames from three places: a confirmed landmark
        m.integrate(pts, np.ones(len(pts), np.int32), camera_ned_m=(0.0, 4.0 * k, -10.0))
    return m


FLOWN = [(0.0, 0.0, -2.0), (0.0, 0.0, -10.0), (15.0, 5.0, -10.0), (30.0, 12.0, -10.0)]


def _figure(**kw):
    return report_figure(
        _map(),
        flown=FLOWN,
        flown_t_s=[0.0, 8.0, 15.0, 22.0],
        steps=[(0, FLOWN[1]), (1, FLOWN[2])],
        reference=((0.0, 0.0, -10.0), (32.0, 12.0, -10.0)),
        goal=(32.0, 12.0, -10.0),
        fence=AppFence.from_config(GeofenceConfig(), (0.0, 0.0, 0.0)),
        windows=[(0, 0.0, 0.0)],
        label_names={1: "red building"},
        **kw,
    )


def test_the_map_has_axes_in_metres_a_legend_and_a_scale_bar():
    fig = _figure(title="flight F-1 | planner heuristic")
    ax, prof = fig.axes
    assert ax.get_xlabel() == "east (m)" and ax.get_ylabel() == "north (m)"
    legend = [t.get_text() for t in ax.get_legend().get_texts()]
    for name in ("app geofence", "reference path", "flown path", "start", "STMR window", "landmark: red building"):
        assert name in legend, legend
    assert any(t.startswith("goal, 20 m") for t in legend)
    bars = [a for a in ax.artists if type(a).__name__ == "AnchoredSizeBar"]
    assert len(bars) == 1
    assert [t.get_text() for t in ax.texts] == ["STMR 0", "0", "1"]  # window label, then step numbers
    assert prof.get_xlabel() == "time since take-off (s)" and "altitude" in prof.get_ylabel()
    (line,) = prof.get_lines()
    assert list(line.get_ydata()) == [2.0, 10.0, 10.0, 10.0]
    assert fig._suptitle.get_text() == "flight F-1 | planner heuristic"


def test_landmark_colours_stay_clear_of_the_fixed_layers():
    assert not {"#d62728", "#2ca02c", "#e6b800", "#17becf", "#000000"} & set(LANDMARK_COLOURS)


def test_report_files_have_the_same_size_and_name_the_flight(tmp_path):
    step = StepRecord(0, "heuristic", "forward 20", "accepted", "", position_ned_m=FLOWN[1])
    result = MissionResult(instruction="fly to the red building", outcome="declared done", steps=[step])
    about = {"flight": "F-1", "recording": "F-1.mcap", "planner": "heuristic", "version": "0.1.0",
             "date": "2026-12-16 18:00 UTC", "duration": "88 s"}  # fmt: skip
    sizes = set()
    for name, flown in (("a", FLOWN), ("b", FLOWN[:2])):
        result.path_ned_m, result.path_t_s = flown, [0.0, 8.0, 15.0, 22.0][: len(flown)]
        md, png = write_report(tmp_path, scenario=None, result=result, metrics={}, semantic_map=_map(),
                               fence=None, name=name, about=about)  # fmt: skip
        sizes.add(cv2.imread(str(png)).shape)
        text = md.read_text()
        assert "- flight: F-1" in text and "- recording: F-1.mcap" in text and "- duration: 88 s" in text
    assert sizes == {(FIGURE_PX[1], FIGURE_PX[0], 3)}
