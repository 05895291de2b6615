"""STMR encoding: the top-down map around the UAV pooled into a small integer matrix plus its prompt text.

The Semantic-Topo-Metric Representation of Gao et al. (arXiv 2410.08500): a ``cells x cells`` window of
``cell_m`` metre cells centred on the UAV. Cell values: the most frequent non-zero landmark label
among the top-down columns inside the cell, the labels being confirmed landmark instances'
footprints (ties: the current sub-goal's labels first, then the lower id); if none, -1 where the
UAV's past trajectory crossed the cell; else 0. Beside it, ``tentative`` pools the footprints of
instances not yet confirmed the same way; the text shows such a cell as ``n?`` where the matrix
has no label.

Orientation:

* ``north-up`` (the paper's): row 0 is the north edge, column 0 the west edge. Cell (r, c) has its
  centre at ``north + (cells//2 - r) * cell_m``, ``east + (c - cells//2) * cell_m``.
* ``heading-up``: row 0 is straight ahead, column 0 is to the left; the same formula in the UAV's
  yawed frame (forward, right).

The UAV is always in row ``cells // 2``, column ``cells // 2`` (0-based). Pure numpy; no I/O.
"""

from __future__ import annotations

import math
import re
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from functools import lru_cache
from typing import Any, Literal, Protocol

import numpy as np
import numpy.typing as npt

Orientation = Literal["north-up", "heading-up"]
ORIENTATIONS: tuple[str, ...] = ("north-up", "heading-up")
VISITED = -1
_MAX_SUB = 16  # samples per cell and axis at most
_COMPASS = (
    "north",
    "north-east",
    "east",
    "south-east",
    "south",
    "south-west",
    "west",
    "north-west",
)


@dataclass(frozen=True)
class TopDown:
    """A top-down raster of the map over voxel columns ``i0 .. i0+H-1`` (north) x ``j0 .. j0+W-1``
    (east). ``label``: winning label per column (0 = none); ``height_m``: top of the highest occupied
    voxel above the NED origin (NaN where nothing was seen); ``visited``: the UAV flew over it;
    ``tentative``: the label of a landmark instance not yet confirmed (None: the source has none)."""

    i0: int
    j0: int
    voxel_m: float
    label: npt.NDArray[np.int16]
    height_m: npt.NDArray[np.float32]
    visited: npt.NDArray[np.bool_]
    tentative: npt.NDArray[np.int16] | None = None


class TopDownSource(Protocol):
    """What the encoder needs from a map (``SemanticMap`` provides it)."""

    voxel_m: float

    def topdown(
        self, i_range: tuple[int, int], j_range: tuple[int, int], priority_labels: Sequence[int] = ()
    ) -> TopDown: ...


@dataclass(frozen=True)
class Stmr:
    """One STMR window.

    ``matrix``: int16 (cells, cells) of 0 / -1 / label id (confirmed landmarks); ``heights_m``:
    float32 (cells, cells), the highest obstacle top in metres above the NED origin seen in each cell
    (NaN where nothing was seen); ``legend``: label id -> phrase for every named landmark and every
    id in the matrix; ``text``: the prompt rendering; ``tentative``: int16 (cells, cells), the label
    of landmarks not yet confirmed in each cell (0: none).
    """

    matrix: npt.NDArray[np.int16]
    heights_m: npt.NDArray[np.float32]
    legend: dict[int, str]
    center_ned: tuple[float, float, float]
    heading_deg: float
    cells: int
    cell_m: float
    orientation: str
    text: str
    tentative: npt.NDArray[np.int16]

    @property
    def uav_cell(self) -> tuple[int, int]:
        """(row, column), 0-based."""
        return (self.cells // 2, self.cells // 2)

    @property
    def chars(self) -> int:
        return len(self.text)

    @property
    def approx_tokens(self) -> int:
        return estimate_tokens(self.text)

    def cell_center_ned(self, row: int, col: int) -> tuple[float, float]:
        """(north, east) metres of the centre of cell (row, col)."""
        return cell_center_ned(self.center_ned, self.heading_deg, self.cells, self.cell_m, self.orientation, row, col)


def cell_center_ned(
    center_ned: Sequence[float], heading_deg: float, cells: int, cell_m: float, orientation: str, row: int, col: int
) -> tuple[float, float]:
    """(north, east) metres of the centre of cell (row, col) of a window centred at ``center_ned``."""
    fwd = (cells // 2 - row) * cell_m
    right = (col - cells // 2) * cell_m
    dn, de = _rotate(fwd, right, heading_deg if orientation == "heading-up" else 0.0)
    return (center_ned[0] + dn, center_ned[1] + de)


_TOKEN_RE = re.compile(r" ?[A-Za-z]+| ?\d{1,3}| ?[^\sA-Za-z\d]+|\s+")


def estimate_tokens(text: str) -> int:
    """A tokenizer-free estimate of BPE tokens (cl100k-like): a word, a run of up to three digits, a
    run of punctuation, each with its leading space, or a run of white space counts one. It overcounts
    long rare words a little; use it to compare formats, not to bill."""
    return len(_TOKEN_RE.findall(text))


def heading_words(heading_deg: float) -> str:
    """Eight-point compass word for a heading (0 = north, 90 = east)."""
    return _COMPASS[round((heading_deg % 360.0) / 45.0) % 8]


def _rotate(fwd: Any, right: Any, heading_deg: float) -> tuple[Any, Any]:
    """Body-yawed (forward, right) offsets -> (north, east) offsets for the given heading."""
    h = math.radians(heading_deg)
    c, s = math.cos(h), math.sin(h)
    return fwd * c - right * s, fwd * s + right * c


def encode(
    source: TopDownSource,
    center_ned: Sequence[float] | npt.ArrayLike,
    *,
    heading_deg: float = 0.0,
    cells: int = 20,
    cell_m: float = 5.0,
    orientation: str = "north-up",
    priority_labels: Sequence[int] = (),
    label_names: Mapping[int, str] | None = None,
    height_layer: bool = False,
) -> Stmr:
    """Pool the map's top-down projection into the STMR window around ``center_ned``.

    Each cell is sampled on a grid of ``round(cell_m / voxel_m)``^2 points (at least 1, at most 16
    per axis), each reading the top-down column it falls in; this handles any ratio of cell to voxel size and the
    rotated window of ``heading-up`` the same way.
    """
    center = np.asarray(center_ned, dtype=np.float64)
    if center.shape != (3,) or not np.all(np.isfinite(center)):
        raise ValueError(f"center_ned must be 3 finite numbers, got {center_ned!r}")
    if not math.isfinite(heading_deg):
        raise ValueError(f"heading_deg must be finite, got {heading_deg}")
    if not isinstance(cells, int) or not 3 <= cells <= 101:
        raise ValueError(f"cells must be an integer in 3..101, got {cells!r}")
    if not (math.isfinite(cell_m) and 0.1 <= cell_m <= 1000.0):
        raise ValueError(f"cell_m must be within [0.1, 1000] m, got {cell_m}")
    if orientation not in ORIENTATIONS:
        raise ValueError(f"orientation must be one of {ORIENTATIONS}, got {orientation!r}")
    prio = tuple(int(p) for p in priority_labels)
    voxel = source.voxel_m
    f_grid, r_grid = _sample_offsets(cells, cell_m, min(_MAX_SUB, max(1, round(cell_m / voxel))))
    sub = f_grid.shape[0] // cells
    rot = heading_deg if orientation == "heading-up" else 0.0
    dn, de = _rotate(f_grid, r_grid, rot)
    i = np.floor((center[0] + dn) / voxel).astype(np.int64)
    j = np.floor((center[1] + de) / voxel).astype(np.int64)
    td = source.topdown((int(i.min()), int(i.max()) + 1), (int(j.min()), int(j.max()) + 1), prio)
    ri, rj = i - td.i0, j - td.j0
    # Regroup samples to (cell, samples): sample grid index (row*sub + a, col*sub + b).
    shape = (cells, sub, cells, sub)
    per_cell = (cells * cells, sub * sub)
    lab = td.label[ri, rj].reshape(shape).transpose(0, 2, 1, 3).reshape(per_cell).astype(np.int64)
    vis = td.visited[ri, rj].reshape(shape).transpose(0, 2, 1, 3).reshape(per_cell)
    hgt = td.height_m[ri, rj].reshape(shape).transpose(0, 2, 1, 3).reshape(per_cell)

    pooled = _pool_labels(lab, prio)
    pooled = np.where((pooled == 0) & vis.any(axis=1), VISITED, pooled)
    matrix: npt.NDArray[np.int16] = pooled.reshape(cells, cells).astype(np.int16)
    tentative = np.zeros((cells, cells), np.int16)
    if td.tentative is not None and td.tentative.any():
        tent = td.tentative[ri, rj].reshape(shape).transpose(0, 2, 1, 3).reshape(per_cell).astype(np.int64)
        tentative = _pool_labels(tent, prio).reshape(cells, cells).astype(np.int16)
    top = np.where(np.isnan(hgt), -np.inf, hgt).max(axis=1)
    heights = np.where(np.isfinite(top), top, np.nan).reshape(cells, cells).astype(np.float32)

    legend = dict(sorted((label_names or {}).items()))
    for v in np.unique(np.concatenate((matrix[matrix > 0], tentative[tentative > 0]))).tolist():
        legend.setdefault(int(v), f"landmark {v}")
    centre = (float(center[0]), float(center[1]), float(center[2]))
    text = render_text(
        matrix, heights if height_layer else None, legend, heading_deg, cell_m, orientation, tentative=tentative
    )
    return Stmr(matrix, heights, legend, centre, heading_deg % 360.0, cells, cell_m, orientation, text, tentative)


@lru_cache(maxsize=8)
def _sample_offsets(cells: int, cell_m: float, sub: int) -> tuple[npt.NDArray[np.float64], npt.NDArray[np.float64]]:
    """(forward, right) metre offsets of the ``sub`` x ``sub`` samples of every cell, as two
    (cells*sub, cells*sub) grids indexed [row*sub + a, col*sub + b]. Cached: the same every step."""
    half = cells // 2
    within = (np.arange(sub) + 0.5) * (cell_m / sub) - cell_m / 2  # centred, e.g. -2..2 for sub=5
    idx = np.arange(cells)
    fwd = ((half - idx)[:, None] * cell_m - within[None, :]).reshape(-1)
    right = ((idx - half)[:, None] * cell_m + within[None, :]).reshape(-1)
    f_grid, r_grid = np.meshgrid(fwd, right, indexing="ij")
    f_grid.setflags(write=False)
    r_grid.setflags(write=False)
    return f_grid, r_grid


def _pool_labels(lab: npt.NDArray[np.int64], prio: tuple[int, ...]) -> npt.NDArray[np.int64]:
    """Per row of samples: the most frequent non-zero label; ties -> priority labels, then lower id."""
    n_cells = lab.shape[0]
    n_labels = int(lab.max()) + 1 if lab.size else 1
    if n_labels <= 1:
        return np.zeros(n_cells, np.int64)
    counts = np.bincount(
        (np.arange(n_cells)[:, None] * n_labels + lab).reshape(-1), minlength=n_cells * n_labels
    ).reshape(n_cells, n_labels)
    counts[:, 0] = 0
    ids = np.arange(n_labels)
    is_prio = np.isin(ids, np.asarray(prio, dtype=np.int64))
    # Lexicographic key in one integer: count, then priority, then lower id.
    key = counts * (2 * n_labels) + is_prio * n_labels + (n_labels - 1 - ids)
    best = key.argmax(axis=1)
    return np.where(counts[np.arange(n_cells), best] > 0, best, 0)


def render_text(
    matrix: npt.NDArray[np.integer],
    heights_m: npt.NDArray[np.floating] | None,
    legend: Mapping[int, str],
    heading_deg: float,
    cell_m: float,
    orientation: str,
    *,
    tentative: npt.NDArray[np.integer] | None = None,
) -> str:
    """The matrix as prompt text: a header stating size, scale, orientation, UAV cell, heading and
    legend, then aligned rows with row / column numbers; the UAV's cell is shown as ``U`` (its value is
    stated in the header), a cell with only an unconfirmed landmark ``n`` as ``n?``."""
    cells = matrix.shape[0]
    half = cells // 2
    span = cells * cell_m
    heading = heading_deg % 360.0
    if orientation == "north-up":
        axes = "north-up: row 0 is the north edge, column 0 the west edge"
    else:
        axes = f"heading-up: row 0 is straight ahead ({heading_words(heading)}), column 0 is to the left"
    tokens = cell_tokens(matrix, tentative)
    present = {int(v) for v in np.unique(matrix) if v > 0}
    unsure = {int(v) for v in np.unique(tentative) if v > 0} - present if tentative is not None else set()
    legend_parts = [
        f"{k} = {v}" + ("" if k in present else " (unconfirmed)" if k in unsure else " (not in view)")
        for k, v in legend.items()
    ]
    lines = [
        f"Map: {cells}x{cells} cells of {cell_m:g} m ({span:g} m x {span:g} m), {axes}.",
        f"UAV: row {half}, column {half} (marked U; its cell holds {tokens[half][half]}), "
        f"facing {heading_words(heading)} ({heading:.0f} deg).",
        "Cells: 0 = nothing seen, -1 = flown over, n = landmark n, n? = landmark n not yet confirmed.",
        "Legend: " + ("; ".join(legend_parts) if legend_parts else "no landmarks yet") + ".",
    ]
    lines += _grid_lines(tokens, half)
    if heights_m is not None:
        lines.append("Obstacle top per cell, metres above take-off (. = nothing seen):")
        hm = [["." if math.isnan(h) else str(round(h)) for h in row] for row in heights_m.tolist()]
        lines += _grid_lines(hm, half)
    return "\n".join(lines)


def cell_tokens(matrix: npt.NDArray[np.integer], tentative: npt.NDArray[np.integer] | None) -> list[list[str]]:
    """Each cell as the prompt writes it: its value, or ``n?`` where only a landmark not yet
    confirmed is there."""
    rows = [[str(v) for v in row] for row in matrix.astype(np.int64).tolist()]
    if tentative is not None:
        for r, c in zip(*np.nonzero((tentative > 0) & (matrix <= 0)), strict=True):
            rows[r][c] = f"{int(tentative[r, c])}?"
    return rows


def sparse_text(stmr: Stmr) -> str:
    """The same window as :func:`render_text` with the same header, the grid written as runs of equal
    non-zero cells per row (``r3: 4-6=2, 9=-1``): lossless (every cell not listed is 0) and, with most
    of a window unseen, a fraction of the dense grid's tokens. Where the dense text has the height
    layer, the heights are listed for the cells that have one."""
    header = stmr.text.split("\n")[:4]
    half = stmr.cells // 2
    lines = [*header, "Non-zero cells as row: columns=value (every cell not listed is 0; U is the UAV):"]
    for r, row in enumerate(cell_tokens(stmr.matrix, stmr.tentative)):
        runs = _runs(row)
        if r == half:
            runs.append(f"{half}=U")
        if runs:
            lines.append(f"r{r}: " + ", ".join(runs))
    tops = [
        f"({r},{c})={round(float(stmr.heights_m[r, c]))}"
        for r, c in zip(*np.nonzero(~np.isnan(stmr.heights_m)), strict=True)
    ]
    if tops and "Obstacle top per cell" in stmr.text:  # the dense text's height layer is optional too
        lines.append("Obstacle top, metres above take-off, (row,column)=height: " + " ".join(tops))
    return "\n".join(lines)


def _runs(row: list[str]) -> list[str]:
    out, c = [], 0
    while c < len(row):
        end = c
        while end + 1 < len(row) and row[end + 1] == row[c]:
            end += 1
        if row[c] != "0":
            out.append(f"{c}={row[c]}" if end == c else f"{c}-{end}={row[c]}")
        c = end + 1
    return out


def _grid_lines(rows: list[list[str]], half: int) -> list[str]:
    tokens = [list(row) for row in rows]
    tokens[half][half] = "U"
    width = max(*(len(t) for row in tokens for t in row), len(str(len(rows[0]) - 1)))
    label_w = len(str(len(rows) - 1))
    out = [" " * label_w + "".join(f" {c:>{width}}" for c in range(len(rows[0])))]
    for r, row in enumerate(tokens):
        out.append(f"{r:>{label_w}}" + "".join(f" {t:>{width}}" for t in row))
    return out
