"""The mission report: a PNG of the top-down semantic map with the flown and reference paths, the goal,
the fence and the STMR windows at a few steps, and a Markdown page with the result and every step's
decision (thought, action, safety verdict). Drawing with OpenCV; north is up, east is right.
"""

from __future__ import annotations

import math
from pathlib import Path
from typing import Any

import cv2
import numpy as np
import numpy.typing as npt

from flight_app.logs import redact
from flight_app.mapping.semantic_map import SemanticMap
from flight_app.mission.runtime import MissionResult
from flight_app.safety.geofence import AppFence
from flight_app.sim.scenario import Scenario

PX_PER_M = 2.0
MARGIN_M = 20.0
_PALETTE = [(230, 25, 75), (60, 180, 75), (255, 225, 25), (0, 130, 200), (245, 130, 48), (145, 30, 180)]


def _bounds(points: list[tuple[float, float]]) -> tuple[float, float, float, float]:
    ns = [p[0] for p in points]
    es = [p[1] for p in points]
    return min(ns) - MARGIN_M, max(ns) + MARGIN_M, min(es) - MARGIN_M, max(es) + MARGIN_M


def render_map_png(
    semantic_map: SemanticMap | None,
    *,
    flown: list[tuple[float, float, float]],
    reference: tuple[tuple[float, float, float], ...] = (),
    goal: tuple[float, float, float] | None = None,
    fence: AppFence | None = None,
    windows: list[tuple[float, float]] = (),  # type: ignore[assignment]
    window_m: float = 100.0,
    success_radius_m: float = 20.0,
) -> npt.NDArray[np.uint8]:
    """The picture as a BGR image (what cv2.imwrite wants)."""
    pts = [(p[0], p[1]) for p in (*flown, *reference)] + ([(goal[0], goal[1])] if goal else []) or [(0.0, 0.0)]
    if fence is not None:
        reach = min(fence.max_extent_m(), 400.0)
        hn, he = fence.home_ned_m[0], fence.home_ned_m[1]
        pts += [(hn - reach, he - reach), (hn + reach, he + reach)]
    n0, n1, e0, e1 = _bounds(pts)
    h, w = int((n1 - n0) * PX_PER_M), int((e1 - e0) * PX_PER_M)
    img = np.full((h, w, 3), 24, np.uint8)

    def px(n: float, e: float) -> tuple[int, int]:
        return int((e - e0) * PX_PER_M), int((n1 - n) * PX_PER_M)

    if semantic_map is not None and semantic_map.voxel_count:
        v = semantic_map.voxel_m
        i0, i1 = math.floor(n0 / v), math.ceil(n1 / v)
        j0, j1 = math.floor(e0 / v), math.ceil(e1 / v)
        td = semantic_map.topdown((i0, i1), (j0, j1))
        seen = ~np.isnan(td.height_m)
        shade = np.clip(60 + np.nan_to_num(td.height_m) * 6, 60, 220).astype(np.uint8)
        raster = np.zeros((*td.label.shape, 3), np.uint8)
        raster[seen] = np.stack([shade[seen]] * 3, axis=-1)
        for lab in np.unique(td.label[td.label > 0]).tolist():
            r, g, b = _PALETTE[(lab - 1) % len(_PALETTE)]
            raster[td.label == lab] = (b, g, r)
        raster = raster[::-1]  # row 0 = north
        big = cv2.resize(raster, (int((j1 - j0) * v * PX_PER_M), int((i1 - i0) * v * PX_PER_M)), interpolation=0)
        y_off, x_off = int((n1 - i1 * v) * PX_PER_M), int((j0 * v - e0) * PX_PER_M)
        ys, xs = slice(max(0, y_off), min(h, y_off + big.shape[0])), slice(max(0, x_off), min(w, x_off + big.shape[1]))
        img[ys, xs] = big[ys.start - y_off : ys.stop - y_off, xs.start - x_off : xs.stop - x_off]
    if fence is not None:
        ring = np.array([px(p[0], p[1]) for p in fence.boundary_samples(3.0)], np.int32)
        cv2.polylines(img, [ring], True, (0, 0, 255), 2)
    for cn, ce in windows:
        half = window_m / 2
        cv2.rectangle(img, px(cn + half, ce - half), px(cn - half, ce + half), (200, 200, 0), 1)
    if len(reference) > 1:
        cv2.polylines(img, [np.array([px(p[0], p[1]) for p in reference], np.int32)], False, (0, 200, 0), 2)
    if len(flown) > 1:
        cv2.polylines(img, [np.array([px(p[0], p[1]) for p in flown], np.int32)], False, (255, 255, 255), 2)
    if flown:
        cv2.circle(img, px(flown[0][0], flown[0][1]), 5, (255, 255, 255), -1)
    if goal is not None:
        cv2.circle(img, px(goal[0], goal[1]), int(success_radius_m * PX_PER_M), (0, 215, 255), 2)
        cv2.drawMarker(img, px(goal[0], goal[1]), (0, 215, 255), cv2.MARKER_STAR, 14, 2)
    cv2.putText(img, "N", (w - 22, 22), cv2.FONT_HERSHEY_SIMPLEX, 0.7, (255, 255, 255), 2)
    return img


def _md_escape(text: str) -> str:
    return text.replace("|", "\\|").replace("\n", " ")


def write_report(
    out_dir: Path,
    *,
    scenario: Scenario | None,
    result: MissionResult,
    metrics: dict[str, Any],
    semantic_map: SemanticMap | None,
    fence: AppFence | None,
    name: str = "report",
) -> tuple[Path, Path]:
    """Write ``<name>.png`` and ``<name>.md`` into ``out_dir``; returns their paths."""
    out_dir.mkdir(parents=True, exist_ok=True)
    png, md = out_dir / f"{name}.png", out_dir / f"{name}.md"
    shown = [s for s in result.steps if s.stmr_text]
    windows = [(s.position_ned_m[0], s.position_ned_m[1]) for s in shown[:4] if s.position_ned_m]
    img = render_map_png(
        semantic_map,
        flown=result.path_ned_m,
        reference=scenario.reference_path_ned_m if scenario else (),
        goal=scenario.goal_ned_m if scenario else None,
        fence=fence,
        windows=windows,
    )
    if not cv2.imwrite(str(png), img):
        raise OSError(f"cannot write {png}")
    lines = [
        f"# Mission report: {scenario.name if scenario else 'flight'}",
        "",
        f"Instruction: *{result.instruction}*",
        "",
        f"Outcome: **{result.outcome}**" + (f" ({result.detail})" if result.detail else ""),
        "",
        "| NE (m) | SR | OSR | nDTW | SDTW | steps | fence violations | failsafes |",
        "|---|---|---|---|---|---|---|---|",
        f"| {metrics.get('ne_m', '-')} | {metrics.get('sr', '-')} | {metrics.get('osr', '-')} "
        f"| {metrics.get('ndtw', '-')} | {metrics.get('sdtw', '-')} | {len(result.steps)} "
        f"| {result.fence_violations} | {len(result.flight.failsafes)} |",
        "",
        f"![top-down map]({png.name})",
        "",
        "Map: grey = seen (brighter = taller), colours = instruction landmarks, white = flown path, green ="
        " reference path, yellow circle = goal with the 20 m success radius, red = app geofence, cyan"
        " squares = the STMR windows of the steps shown below.",
        "",
        "## Sub-goals",
        "",
        *[f"{i + 1}. {sg['description']}: {sg['status']}" for i, sg in enumerate(result.plan)],
        "",
        "## Steps",
        "",
        "| step | position N, E, D (m) | heading | action | verdict | reason / thought |",
        "|---|---|---|---|---|---|",
    ]
    for s in result.steps:
        pos = ", ".join(f"{v:.1f}" for v in s.position_ned_m) if s.position_ned_m else "-"
        why = _md_escape(s.reason + (f" / {s.thought}" if s.thought else ""))
        lines.append(f"| {s.step} | {pos} | {s.heading_deg} | {s.action or '-'} | {s.verdict} | {why} |")
    if result.flight.failsafes:
        lines += ["", "## Failsafes", ""] + [f"- {f['action']}: {f['reason']}" for f in result.flight.failsafes]
    for s in shown[:4]:
        lines += ["", f"## STMR at step {s.step}", "", "```", s.stmr_text, "```"]
    md.write_text(redact("\n".join(lines) + "\n"))
    return md, png
