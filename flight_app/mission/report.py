"""The mission report: a PNG (matplotlib) and a Markdown page.

The PNG has two panels at a fixed size: the top-down map (axes in metres, east right, north up, a
scale bar and a legend) with the semantic map, the flown path with step numbers, the reference path,
the goal and its success radius, the app geofence and the STMR windows of a few steps; and the
altitude over time. The Markdown page names the flight (id, recording, planner, version, date,
duration) and lists the result and every step's decision (thought, action, safety verdict).
Matplotlib's object-oriented API with the Agg canvas (no pyplot state, safe in a worker thread).
"""

from __future__ import annotations

import math
from pathlib import Path
from typing import Any

import numpy as np

from flight_app.logs import redact
from flight_app.mapping.semantic_map import SemanticMap
from flight_app.mission.runtime import MissionResult, StepRecord
from flight_app.safety.geofence import AppFence
from flight_app.sim.scenario import Scenario

MARGIN_M = 20.0
FIGURE_PX = (1400, 800)  # every report the same size
#: Landmark colours that clash with none of the fixed ones (fence red, reference green, goal gold,
#: STMR windows cyan, flown path black).
LANDMARK_COLOURS = ("#1f77b4", "#9467bd", "#ff7f0e", "#8c564b", "#e377c2", "#7f7f7f")
_FENCE, _REFERENCE, _GOAL, _WINDOW, _FLOWN = "#d62728", "#2ca02c", "#e6b800", "#17becf", "#000000"


def _bounds(points: list[tuple[float, float]]) -> tuple[float, float, float, float]:
    ns = [p[0] for p in points]
    es = [p[1] for p in points]
    return min(ns) - MARGIN_M, max(ns) + MARGIN_M, min(es) - MARGIN_M, max(es) + MARGIN_M


def report_figure(
    semantic_map: SemanticMap | None,
    *,
    flown: list[tuple[float, float, float]],
    flown_t_s: list[float] = (),  # type: ignore[assignment]
    steps: list[tuple[int, tuple[float, float, float]]] = (),  # type: ignore[assignment]
    reference: tuple[tuple[float, float, float], ...] = (),
    goal: tuple[float, float, float] | None = None,
    fence: AppFence | None = None,
    windows: list[tuple[int, float, float]] = (),  # type: ignore[assignment]
    window_m: float = 100.0,
    success_radius_m: float = 20.0,
    label_names: dict[int, str] | None = None,
    title: str = "",
) -> Any:
    """The report's figure (a matplotlib Figure on an Agg canvas). ``flown``: NED positions (m) with
    their times ``flown_t_s`` (s); ``steps``: (step, NED) where each decision was taken; ``windows``:
    (step, north, east) of the STMR windows to outline."""
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure

    fig = Figure(figsize=(FIGURE_PX[0] / 100, FIGURE_PX[1] / 100), dpi=100)
    FigureCanvasAgg(fig)
    grid = fig.add_gridspec(1, 2, width_ratios=(1.6, 1.0))
    ax = fig.add_subplot(grid[0, 0])
    prof = fig.add_subplot(grid[0, 1])
    pts = [(p[0], p[1]) for p in (*flown, *reference)] + ([(goal[0], goal[1])] if goal else []) or [(0.0, 0.0)]
    if fence is not None:
        reach = min(fence.max_extent_m(), 400.0)
        hn, he = fence.home_ned_m[0], fence.home_ned_m[1]
        pts += [(hn - reach, he - reach), (hn + reach, he + reach)]
    bounds = _bounds(pts)
    handles = _draw_map(ax, semantic_map, bounds, label_names) if semantic_map is not None else []
    _draw_paths(ax, fence, windows, window_m, reference, flown, steps)
    if goal is not None:
        from matplotlib.patches import Circle

        ax.add_patch(Circle((goal[1], goal[0]), success_radius_m, fill=False, ec=_GOAL, lw=2,
                            label=f"goal, {success_radius_m:g} m success radius"))  # fmt: skip
        ax.plot(goal[1], goal[0], "*", color=_GOAL, ms=14)
    _finish_map_axes(ax, bounds, handles)
    _draw_profile(prof, flown, flown_t_s)
    if title:
        fig.suptitle(title, fontsize=10)
    fig.tight_layout()
    return fig


def _draw_map(
    ax: Any, semantic_map: SemanticMap, bounds: tuple[float, float, float, float], label_names: dict[int, str] | None
) -> list[Any]:
    """The semantic map's top-down raster (grey by height, a colour per landmark); its legend handles."""
    from matplotlib.patches import Patch

    if not semantic_map.voxel_count:
        return []
    n0, n1, e0, e1 = bounds
    v = semantic_map.voxel_m
    i0, i1 = math.floor(n0 / v), math.ceil(n1 / v)
    j0, j1 = math.floor(e0 / v), math.ceil(e1 / v)
    td = semantic_map.topdown((i0, i1), (j0, j1))
    seen = ~np.isnan(td.height_m)
    shade = np.clip(0.25 + np.nan_to_num(td.height_m) / 40.0, 0.25, 0.85)
    raster = np.ones((*td.label.shape, 3))
    raster[seen] = np.stack([shade[seen]] * 3, axis=-1)
    handles: list[Any] = []
    for k, lab in enumerate(np.unique(td.label[td.label > 0]).tolist()):
        colour = LANDMARK_COLOURS[k % len(LANDMARK_COLOURS)]
        raster[td.label == lab] = [int(colour[i : i + 2], 16) / 255 for i in (1, 3, 5)]
        name = (label_names or {}).get(lab, f"landmark {lab}")
        handles.append(Patch(color=colour, label=f"landmark: {name}"))
    # rows are north (i), columns east (j): origin lower = north up
    ax.imshow(raster, origin="lower", extent=(j0 * v, j1 * v, i0 * v, i1 * v), interpolation="nearest")
    handles.append(Patch(color="0.55", label="seen (darker = lower)"))
    return handles


def _draw_paths(
    ax: Any,
    fence: AppFence | None,
    windows: list[tuple[int, float, float]],
    window_m: float,
    reference: tuple[tuple[float, float, float], ...],
    flown: list[tuple[float, float, float]],
    steps: list[tuple[int, tuple[float, float, float]]],
) -> None:
    """The fence, the STMR windows, the reference and flown paths with the decision points."""
    from matplotlib.patches import Rectangle

    if fence is not None:
        ring = fence.boundary_samples(3.0)
        ring = [*ring, ring[0]]
        ax.plot([p[1] for p in ring], [p[0] for p in ring], color=_FENCE, lw=2, label="app geofence")
    for k, (step, cn, ce) in enumerate(windows):
        half = window_m / 2
        ax.add_patch(
            Rectangle((ce - half, cn - half), window_m, window_m, fill=False, ec=_WINDOW, lw=1.2, ls="--",
                      label="STMR window" if k == 0 else None)
        )  # fmt: skip
        ax.annotate(f"STMR {step}", (ce - half, cn + half), color=_WINDOW, fontsize=8, va="bottom")
    if len(reference) > 1:
        ax.plot([p[1] for p in reference], [p[0] for p in reference], color=_REFERENCE, lw=2, ls="--",
                label="reference path")  # fmt: skip
    if flown:
        ax.plot([p[1] for p in flown], [p[0] for p in flown], color=_FLOWN, lw=1.8, label="flown path")
        ax.plot(flown[0][1], flown[0][0], "o", color=_FLOWN, ms=7, label="start")
    for step, pos in steps:
        ax.annotate(str(step), (pos[1], pos[0]), fontsize=7, color=_FLOWN, xytext=(3, 3), textcoords="offset points")


def _finish_map_axes(ax: Any, bounds: tuple[float, float, float, float], handles: list[Any]) -> None:
    """Limits, labels, a scale bar and the legend of the top-down map."""
    from mpl_toolkits.axes_grid1.anchored_artists import AnchoredSizeBar

    n0, n1, e0, e1 = bounds
    ax.set_xlim(e0, e1)
    ax.set_ylim(n0, n1)
    ax.set_aspect("equal")
    ax.set_xlabel("east (m)")
    ax.set_ylabel("north (m)")
    ax.set_title("top-down map (north up)")
    ax.grid(True, alpha=0.3)
    span = max(1.0, (e1 - e0) / 4)  # a bar about a quarter of the width, of 1, 2 or 5 x 10^k m
    decade = 10 ** math.floor(math.log10(span))
    bar_m = max(k * decade for k in (1, 2, 5) if k * decade <= span)
    ax.add_artist(AnchoredSizeBar(ax.transData, bar_m, f"{bar_m:g} m", "lower right", frameon=True, size_vertical=0))
    ax.legend(handles=[*ax.get_legend_handles_labels()[0], *handles], loc="upper left", fontsize=8, framealpha=0.85)


def _draw_profile(prof: Any, flown: list[tuple[float, float, float]], flown_t_s: list[float]) -> None:
    if flown and len(flown_t_s) == len(flown):
        t0 = flown_t_s[0]
        prof.plot([t - t0 for t in flown_t_s], [-p[2] for p in flown], color=_FLOWN, lw=1.5, label="altitude")
    prof.set_xlabel("time since take-off (s)")
    prof.set_ylabel("altitude above the origin (m)")
    prof.set_title("altitude profile")
    prof.grid(True, alpha=0.3)
    if prof.get_lines():
        prof.legend(loc="lower right", fontsize=8)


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
    about: dict[str, str] | None = None,
    judged: tuple[str, str] | None = None,
) -> tuple[Path, Path]:
    """Write ``<name>.png`` and ``<name>.md`` into ``out_dir``; returns their paths. ``about``: what
    names the flight (flight id, recording, planner, version, date, duration), shown in both;
    ``judged``: the outcome and detail against a known goal (sim, eval), shown instead of the
    mission's own."""
    out_dir.mkdir(parents=True, exist_ok=True)
    png, md = out_dir / f"{name}.png", out_dir / f"{name}.md"
    about = about or {}
    outcome, detail = judged or (result.outcome, result.detail)
    shown = [s for s in result.steps if s.stmr_text]
    windows = [(s.step, s.position_ned_m[0], s.position_ned_m[1]) for s in shown[:4] if s.position_ned_m]
    fig = report_figure(
        semantic_map,
        flown=result.path_ned_m,
        flown_t_s=result.path_t_s,
        steps=[(s.step, s.position_ned_m) for s in result.steps if s.position_ned_m],
        reference=scenario.reference_path_ned_m if scenario else (),
        goal=scenario.goal_ned_m if scenario else None,
        fence=fence,
        windows=windows,
        label_names=semantic_map.label_names if semantic_map is not None else None,
        title=redact(" | ".join(f"{k} {v}" for k, v in about.items())),
    )
    fig.savefig(png)
    lines = _markdown(scenario, result, metrics, about, outcome, detail, png.name, shown[:4])
    md.write_text(redact("\n".join(lines) + "\n"))
    return md, png


def _markdown(
    scenario: Scenario | None,
    result: MissionResult,
    metrics: dict[str, Any],
    about: dict[str, str],
    outcome: str,
    detail: str,
    png_name: str,
    shown: list[StepRecord],
) -> list[str]:
    """The report's Markdown lines: what flew, the scores, the sub-goals, every step, the failsafes
    and the STMR of the ``shown`` steps."""
    lines = [
        f"# Mission report: {scenario.name if scenario else 'flight'}",
        "",
        *[f"- {k}: {v}" for k, v in about.items()],
        "",
        f"Instruction: *{result.instruction}*",
        "",
        f"Outcome: **{outcome}**" + (f" ({detail})" if detail else ""),
        "",
        "| NE (m) | SR | OSR | nDTW | SDTW | steps | fence violations | failsafes |",
        "|---|---|---|---|---|---|---|---|",
        f"| {metrics.get('ne_m', '-')} | {metrics.get('sr', '-')} | {metrics.get('osr', '-')} "
        f"| {metrics.get('ndtw', '-')} | {metrics.get('sdtw', '-')} | {len(result.steps)} "
        f"| {result.fence_violations} | {len(result.flight.failsafes)} |",
        "",
        f"![top-down map]({png_name})",
        "",
        "Left: the top-down map (axes in metres, legend in the picture; numbers along the flown path are"
        " the decision steps, dashed cyan squares the STMR windows of the steps shown below). Right:"
        " the altitude over time.",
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
    for s in shown:
        lines += ["", f"## STMR at step {s.step}", "", "```", s.stmr_text, "```"]
    return lines
