"""The growing 3-D semantic voxel map and its top-down projection. Pure numpy, no I/O, no clock.

Two layers. The voxels hold occupancy and height: the (north, east) plane is cut into square tiles
of ``TILE`` x ``TILE`` voxel columns; a dict holds only the tiles that have been seen. Inside a tile
the occupied voxels are kept as sorted arrays (a packed int64 key per voxel: column within the tile,
then the vertical index) with a hit count. Integrating a frame touches only the few tiles it sees,
so its cost does not grow with the size of the map, and there is no fixed world size. The labels
go to the landmark instances (:mod:`flight_app.mapping.instances`): a label in the top-down
projection and the STMR is a confirmed instance's footprint, never a single frame's box.

Indices: ``i = floor(north / voxel_m)``, ``j = floor(east / voxel_m)``, ``u = floor(-down / voxel_m)``
(u grows upwards, so "highest voxel" is "largest u"). Each index must lie in ``[-2**20, 2**20)``;
beyond that a coordinate is rejected with a ValueError rather than overflowing a packed key.
"""

from __future__ import annotations

import math
from collections.abc import Iterable, Mapping, Sequence
from dataclasses import dataclass, replace
from typing import Any

import numpy as np
import numpy.typing as npt

from flight_app.mapping import stmr as stmr_mod
from flight_app.mapping.instances import InstanceMap, InstanceParams, InstanceStats, Sightings, sightings_of
from flight_app.mapping.stmr import TopDown

TILE_BITS = 5
TILE = 1 << TILE_BITS  # voxel columns per tile side
COLS_PER_TILE = TILE * TILE
INDEX_LIMIT = 1 << 20  # |voxel index| per axis
U_BITS = 21
U_MASK = (1 << U_BITS) - 1
LABEL_BITS = 8
MAX_LABEL = (1 << LABEL_BITS) - 1  # labels are 0..255; 0 = unlabelled (occupancy and height only)
_EMPTY_U = np.iinfo(np.int32).min
# Per-frame reductions use a dense bincount over the frame's bounding box when it is this small (a
# D435 frustum at 20 m is ~10^4 voxels), else a sort (np.unique); both give the same result.
_DENSE_LIMIT = 1 << 21
_TILE_OFFSET = 1 << 15  # tile indices are within +-2**15, packed into one int64 per tile for grouping
_MAX_CONNECT_M = 100.0  # mark_visited joins consecutive positions closer than this with a line


@dataclass(frozen=True)
class FrameVoxels:
    """One frame reduced to voxels (:meth:`SemanticMap.reduce`), ready to :meth:`SemanticMap.merge`.
    ``voxels`` (M, 3) unique indices sorted by (north, east, up), ``hits`` (M,) point counts, None
    when no point survived; ``sightings``: what the frame saw per ground cell and its detections,
    for the instance layer."""

    voxels: npt.NDArray[np.int64] | None
    hits: npt.NDArray[np.int64] | None
    sightings: Sightings
    points_in: int
    dropped: int


@dataclass(frozen=True)
class IntegrateStats:
    """What one :meth:`SemanticMap.integrate` call did (for logs and the recorder)."""

    points_in: int
    points_dropped_nonfinite: int
    voxels_touched: int
    voxels_new: int
    tiles_touched: int
    instances: InstanceStats | None = None


class _Tile:
    """The voxels of one TILE x TILE block of columns. Arrays are replaced, never resized in place."""

    __slots__ = ("dirty", "hits", "keys", "top_u", "visited")

    def __init__(self) -> None:
        self.keys = np.empty(0, np.int64)  # (col << U_BITS) | (u + INDEX_LIMIT), sorted, unique
        self.hits = np.empty(0, np.uint32)
        self.visited: npt.NDArray[np.bool_] | None = None
        self.dirty = True
        self.top_u = np.full(COLS_PER_TILE, _EMPTY_U, np.int32)

    def nbytes(self) -> int:
        total = self.keys.nbytes + self.hits.nbytes + self.top_u.nbytes
        return total + (self.visited.nbytes if self.visited is not None else 0)

    def add_hits(self, keys: npt.NDArray[np.int64], hits: npt.NDArray[np.int64]) -> int:
        """Merge sorted unique voxel keys with their hit counts; returns how many voxels are new."""
        pos = np.searchsorted(self.keys, keys)
        found = _found(self.keys, pos, keys)
        self.hits[pos[found]] += hits[found].astype(np.uint32)
        new = ~found
        n_new = int(new.sum())
        if n_new:
            old_at, new_at = _merge_positions(self.keys.size, pos[new])
            self.keys = _merged(self.keys, old_at, keys[new], new_at)
            self.hits = _merged(self.hits, old_at, hits[new].astype(np.uint32), new_at)
            self.dirty = True
        return n_new

    def refresh_topdown(self) -> None:
        """Recompute the per-column top voxel after changes."""
        if not self.dirty:
            return
        col = self.keys >> U_BITS
        u = (self.keys & U_MASK) - INDEX_LIMIT
        # Keys are sorted by column then u: the last voxel of each column run is the highest.
        last = np.flatnonzero(np.concatenate((col[1:] != col[:-1], [True]))) if col.size else col
        self.top_u = np.full(COLS_PER_TILE, _EMPTY_U, np.int32)
        self.top_u[col[last]] = u[last]
        self.dirty = False


def reduce_points(
    points_ned: npt.ArrayLike,
    labels: npt.ArrayLike,
    voxel_m: float,
    cell_m: float = InstanceParams.cell_m,
    detection_labels: npt.NDArray[np.int64] | None = None,
) -> FrameVoxels:
    """:meth:`SemanticMap.reduce` for a map of ``voxel_m`` whose instances have ``cell_m`` cells:
    pure, so it can run in a child process. With ``detection_labels``, ``labels`` are detection
    indices (0 = none) and ``detection_labels[d]`` the label of detection d (see
    :func:`~flight_app.mapping.instances.sightings_of`)."""
    r = reduce_voxels(points_ned, labels, voxel_m)
    sightings = sightings_of(r.voxels, r.hits, r.pairs, voxel_m, cell_m, detection_labels)
    return FrameVoxels(r.voxels, r.hits, sightings, r.points_in, r.dropped)


@dataclass(frozen=True)
class ReducedPoints:
    """:func:`reduce_voxels`' result: the unique voxels (M, 3) sorted by (north, east, up) with
    their hit counts, and the labelled points' (voxel, label, count) pairs sorted by (voxel,
    label) (None where nothing is labelled); voxels and hits are None when no point survived."""

    voxels: npt.NDArray[np.int64] | None
    hits: npt.NDArray[np.int64] | None
    pairs: tuple[npt.NDArray[np.int64], npt.NDArray[np.int64], npt.NDArray[np.int64]] | None
    points_in: int
    dropped: int


def reduce_voxels(points_ned: npt.ArrayLike, labels: npt.ArrayLike, voxel_m: float) -> ReducedPoints:
    """Points (N, 3) with integer labels (N,) counted per voxel and per (voxel, label): the voxel
    half of :func:`reduce_points`."""
    pts = np.asarray(points_ned, dtype=np.float64)
    lab = np.asarray(labels)
    if pts.ndim != 2 or pts.shape[1] != 3:
        raise ValueError(f"points_ned must be an (N, 3) array, got shape {pts.shape}")
    if lab.shape != (pts.shape[0],):
        raise ValueError(f"labels must have shape ({pts.shape[0]},), got {lab.shape}")
    n_in = pts.shape[0]
    if n_in == 0:
        return ReducedPoints(None, None, None, 0, 0)
    if lab.dtype == np.bool_ or not np.issubdtype(lab.dtype, np.integer):
        raise ValueError(f"labels must be integers 0..{MAX_LABEL}, got dtype {lab.dtype}")
    lo, hi = int(lab.min()), int(lab.max())
    if lo < 0 or hi > MAX_LABEL:
        raise ValueError(f"label {lo if lo < 0 else hi} out of range 0..{MAX_LABEL}")
    n_bad = 0
    scaled, lo_f, hi_f = _scaled(pts, voxel_m)
    if not (np.isfinite(lo_f).all() and np.isfinite(hi_f).all()):  # a NaN or inf among the points
        finite = np.isfinite(pts).all(axis=1)
        n_bad = n_in - int(np.count_nonzero(finite))
        if n_bad:
            pts, lab = pts[finite], lab[finite]
            if pts.shape[0] == 0:
                return ReducedPoints(None, None, None, n_in, n_bad)
            scaled, lo_f, hi_f = _scaled(pts, voxel_m)
    for axis, name in enumerate(("north", "east", "down")):
        if lo_f[axis] < -INDEX_LIMIT or hi_f[axis] >= INDEX_LIMIT:
            col = pts[:, axis]
            worst = float(col[np.argmax(np.abs(col))])
            raise ValueError(
                f"{name} coordinate {worst:g} m is beyond the map's representable range "
                f"(+-{INDEX_LIMIT * voxel_m:g} m at voxel_m={voxel_m:g})"
            )
    base = lo_f.astype(np.int64)
    span = hi_f.astype(np.int64) - base + 1
    idx = scaled.astype(np.int64)
    idx -= base[:, None]
    voxels, hits, pairs = _reduce_frame(idx, base, span, lab.astype(np.int64, copy=False), hi)
    return ReducedPoints(voxels, hits, pairs, n_in, n_bad)


def _scaled(
    pts: npt.NDArray[np.float64], voxel_m: float
) -> tuple[npt.NDArray[np.float64], npt.NDArray[np.float64], npt.NDArray[np.float64]]:
    """Points (N, 3) -> their voxel indices as floats, one (3, N) array (north, east, up: each axis
    a contiguous row, in three whole-array passes), and each axis' lowest and highest; a NaN or an
    inf among the points shows in those six."""
    inv = 1.0 / voxel_m
    scaled = np.multiply(pts.T, np.array([[inv], [inv], [-inv]]))
    np.floor(scaled, out=scaled)
    return scaled, scaled.min(axis=1), scaled.max(axis=1)


class SemanticMap:
    """A growing voxel map in local NED with its landmark instances.

    ``integrate`` adds labelled points (one frame), ``mark_visited`` the UAV's path, ``topdown`` and
    ``stmr`` read it, ``instances`` holds the landmark instances. Labels are small integers: 0 means
    "unlabelled" (still occupancy and height), 1..255 are landmark ids, usually 1-based positions in
    the mission's vocabulary; ``label_names`` gives them their phrases for the STMR legend.
    """

    def __init__(
        self,
        voxel_m: float = 1.0,
        label_names: Mapping[int, str] | None = None,
        instances: InstanceParams | None = None,
    ) -> None:
        if not (math.isfinite(voxel_m) and 0.01 <= voxel_m <= 100.0):
            raise ValueError(f"voxel_m must be within [0.01, 100] m, got {voxel_m}")
        self.voxel_m = float(voxel_m)
        self._tiles: dict[tuple[int, int], _Tile] = {}
        self._last_visited: tuple[float, float] | None = None
        self.instances = InstanceMap(instances)
        self.label_names: dict[int, str] = {}
        if label_names:
            self.set_label_names(label_names)

    # ----------------------------------------------------------------------------------- writing
    def set_label_names(self, label_names: Mapping[int, str]) -> None:
        """Name the landmark ids (1..255) for the STMR legend; replaces earlier names."""
        names: dict[int, str] = {}
        for label, name in label_names.items():
            if not 1 <= int(label) <= MAX_LABEL:
                raise ValueError(f"label id {label} out of range 1..{MAX_LABEL}")
            names[int(label)] = str(name)
        self.label_names = names
        self.instances.set_label_names(names)

    def integrate(
        self,
        points_ned: npt.ArrayLike,
        labels: npt.ArrayLike,
        *,
        camera_ned_m: Sequence[float] | None = None,
        t_s: float = 0.0,
    ) -> IntegrateStats:
        """Add one frame's points (N, 3) in local NED metres with integer labels (N,) (0 =
        unlabelled), seen from ``camera_ned_m`` (None: unknown, a viewpoint of its own) at ``t_s``.

        Points with a NaN or inf coordinate are dropped and counted. A label outside 0..255, a
        non-integer label array, mismatched shapes or a coordinate beyond the representable range
        (``2**20`` voxels from the origin on any axis) raise ValueError naming the offending value;
        nothing is written then. The same as ``merge(reduce(points, labels), ...)``.
        """
        return self.merge(self.reduce(points_ned, labels), camera_ned_m=camera_ned_m, t_s=t_s)

    def reduce(self, points_ned: npt.ArrayLike, labels: npt.ArrayLike) -> FrameVoxels:
        """The frame's points counted per voxel and its sightings, without touching the map: the
        expensive part of :meth:`integrate`, which a caller can run outside the lock that guards
        the map (or in another process: :func:`reduce_points`) and then :meth:`merge` under it (the
        STMR waits only for the merge)."""
        return reduce_points(points_ned, labels, self.voxel_m, self.instances.params.cell_m)

    def merge(
        self, frame: FrameVoxels, *, camera_ned_m: Sequence[float] | None = None, t_s: float = 0.0
    ) -> IntegrateStats:
        """Add a :meth:`reduce` result to the map (of this map's voxel size): the voxels' hits, and
        the sightings to the instances (seen from ``camera_ned_m`` at ``t_s``)."""
        camera_ne = None if camera_ned_m is None else (float(camera_ned_m[0]), float(camera_ned_m[1]))
        instances = self.instances.observe(frame.sightings, camera_ne, t_s)
        return replace(self.merge_voxels(frame), instances=instances)

    def merge_voxels(self, frame: FrameVoxels) -> IntegrateStats:
        """The voxel half of :meth:`merge`: the frame's hits, without its sightings."""
        voxels, hits, n_in, n_bad = frame.voxels, frame.hits, frame.points_in, frame.dropped
        if voxels is None or hits is None:
            return IntegrateStats(n_in, n_bad, 0, 0, 0)
        n_new = 0
        tiles_touched = 0
        # The frame's rows are sorted by (north, east, up) index, so each tile's share, taken in
        # order, is already sorted by its local keys (column, then height), as the tiles keep them.
        keys = _local_keys(voxels)
        for (ti, tj), sel in _group_by_tile(voxels):
            tile = self._tiles.get((ti, tj))
            if tile is None:
                tile = self._tiles[(ti, tj)] = _Tile()
            n_new += tile.add_hits(keys[sel], hits[sel])
            tiles_touched += 1
        return IntegrateStats(n_in, n_bad, int(voxels.shape[0]), n_new, tiles_touched)

    def mark_visited(self, position_ned: Sequence[float] | npt.ArrayLike, *, connect: bool = True) -> None:
        """Remember that the UAV flew over ``position_ned`` (3,) NED metres.

        With ``connect`` the straight segment from the previous position is marked too (when it is
        shorter than 100 m; a longer jump is a new start, not a path across the map)."""
        p = np.asarray(position_ned, dtype=np.float64)
        if p.shape != (3,) or not np.all(np.isfinite(p)):
            raise ValueError(f"position_ned must be 3 finite numbers, got {position_ned!r}")
        n, e = float(p[0]), float(p[1])
        if max(abs(n), abs(e)) >= INDEX_LIMIT * self.voxel_m:
            raise ValueError(f"position {n:g}, {e:g} m is beyond the map's representable range")
        prev = self._last_visited
        if connect and prev is not None and math.hypot(n - prev[0], e - prev[1]) <= _MAX_CONNECT_M:
            steps = max(1, math.ceil(math.hypot(n - prev[0], e - prev[1]) / (0.5 * self.voxel_m)))
            t = np.linspace(0.0, 1.0, steps + 1)
            ns, es = prev[0] + t * (n - prev[0]), prev[1] + t * (e - prev[1])
        else:
            ns, es = np.array([n]), np.array([e])
        i = np.floor(ns / self.voxel_m).astype(np.int64)
        j = np.floor(es / self.voxel_m).astype(np.int64)
        for ti, tj in set(zip((i >> TILE_BITS).tolist(), (j >> TILE_BITS).tolist(), strict=True)):
            tile = self._tiles.get((ti, tj))
            if tile is None:
                tile = self._tiles[(ti, tj)] = _Tile()
            if tile.visited is None:
                tile.visited = np.zeros(COLS_PER_TILE, np.bool_)
            sel = ((i >> TILE_BITS) == ti) & ((j >> TILE_BITS) == tj)
            tile.visited[(i[sel] & (TILE - 1)) * TILE + (j[sel] & (TILE - 1))] = True
        self._last_visited = (n, e)

    # ----------------------------------------------------------------------------------- reading
    @property
    def voxel_count(self) -> int:
        return sum(t.keys.size for t in self._tiles.values())

    @property
    def tile_count(self) -> int:
        return len(self._tiles)

    def nbytes(self) -> int:
        """Bytes held by the map's arrays (the dict and Python objects add ~200 B per tile)."""
        return sum(t.nbytes() for t in self._tiles.values())

    def topdown(
        self, i_range: tuple[int, int], j_range: tuple[int, int], priority_labels: Iterable[int] = ()
    ) -> TopDown:
        """Top-down raster over voxel columns ``i_range[0] <= i < i_range[1]`` (north) and
        ``j_range[0] <= j < j_range[1]`` (east).

        Per column: the label of the confirmed landmark instance whose footprint covers it (where
        several do, one in ``priority_labels``, the current sub-goal's, wins) and of a tentative one;
        the height of the top of the highest voxel; and whether the UAV flew over.
        """
        i0, i1 = i_range
        j0, j1 = j_range
        if i1 <= i0 or j1 <= j0:
            raise ValueError(f"empty range {i_range} x {j_range}")
        h, w = i1 - i0, j1 - j0
        top_u = np.full((h, w), _EMPTY_U, np.int32)
        visited = np.zeros((h, w), np.bool_)
        for ti in range(i0 >> TILE_BITS, ((i1 - 1) >> TILE_BITS) + 1):
            for tj in range(j0 >> TILE_BITS, ((j1 - 1) >> TILE_BITS) + 1):
                tile = self._tiles.get((ti, tj))
                if tile is None:
                    continue
                tile.refresh_topdown()
                # Overlap of this tile with the requested range, in tile-local and raster indices.
                a0, a1 = max(i0, ti * TILE), min(i1, (ti + 1) * TILE)
                b0, b1 = max(j0, tj * TILE), min(j1, (tj + 1) * TILE)
                la = slice(a0 - ti * TILE, a1 - ti * TILE)
                lb = slice(b0 - tj * TILE, b1 - tj * TILE)
                ra, rb = slice(a0 - i0, a1 - i0), slice(b0 - j0, b1 - j0)
                top_u[ra, rb] = tile.top_u.reshape(TILE, TILE)[la, lb]
                if tile.visited is not None:
                    visited[ra, rb] = tile.visited.reshape(TILE, TILE)[la, lb]
        label, tentative = self.instances.raster(i_range, j_range, self.voxel_m, priority_labels)
        height = np.where(top_u == _EMPTY_U, np.nan, (top_u.astype(np.float64) + 1.0) * self.voxel_m)
        return TopDown(i0, j0, self.voxel_m, label, height.astype(np.float32), visited, tentative)

    def seen_share(self, box_ne_m: tuple[float, float, float, float]) -> float:
        """The share of the voxel columns inside (north min, north max, east min, east max) metres
        that hold any voxel: how much of that ground the camera has seen."""
        n0, n1, e0, e1 = box_ne_m
        v = self.voxel_m
        i = (math.floor(n0 / v), max(math.floor(n0 / v) + 1, math.ceil(n1 / v)))
        j = (math.floor(e0 / v), max(math.floor(e0 / v) + 1, math.ceil(e1 / v)))
        return float(np.mean(~np.isnan(self.topdown(i, j).height_m)))

    def stmr(
        self,
        center_ned: Sequence[float] | npt.ArrayLike,
        heading_deg: float = 0.0,
        cells: int = 20,
        cell_m: float = 5.0,
        orientation: str = "north-up",
        priority_labels: Iterable[int] = (),
        *,
        label_names: Mapping[int, str] | None = None,
        height_layer: bool = False,
    ) -> stmr_mod.Stmr:
        """The STMR window around ``center_ned`` (see :func:`flight_app.mapping.stmr.encode`)."""
        return stmr_mod.encode(
            self,
            center_ned,
            heading_deg=heading_deg,
            cells=cells,
            cell_m=cell_m,
            orientation=orientation,
            priority_labels=tuple(priority_labels),
            label_names=self.label_names if label_names is None else dict(label_names),
            height_layer=height_layer,
        )


def _reduce_frame(
    idx: npt.NDArray[np.int64],
    base: npt.NDArray[np.int64],
    span: npt.NDArray[np.int64],
    labels: npt.NDArray[np.int64],
    max_label: int,
) -> tuple[
    npt.NDArray[np.int64],
    npt.NDArray[np.int64],
    tuple[npt.NDArray[np.int64], npt.NDArray[np.int64], npt.NDArray[np.int64]] | None,
]:
    """Points' voxel indices relative to ``base`` ((3, N) within ``span``) -> unique voxels (M, 3)
    with hit counts, and for the labelled points the unique (voxel, label) pairs with counts.

    One counting pass over (voxel, label): a voxel's hits are the sum of its pairs' counts. The
    labels present are renumbered 0..K-1 first (label 0 stays 0), so the count spans voxels x K
    rather than voxels x every label id. Linear indices are taken over the points' bounding box (at most 2**21
    per axis, so a voxel's index fits in int64); a box so large that (voxel, label) would not fit
    either is counted by a two-key sort instead."""
    vol = int(span[0]) * int(span[1]) * int(span[2])
    lin = idx[0] * span[1]
    lin += idx[1]
    lin *= span[2]
    lin += idx[2]
    if max_label == 0:  # nothing labelled: occupancy only
        occ, hits = _count(lin, vol)
        return _decode(occ, base, span), hits, None
    # Renumber the labels present (usually two or three of the mission's) to keep the count small.
    present = np.flatnonzero(np.bincount(labels) > 0)
    if present[0] != 0:
        present = np.concatenate(([0], present))
    compact = np.zeros(max_label + 1, np.int64)
    compact[present] = np.arange(present.size)
    labels = compact[labels]
    n_labels = present.size
    if vol * n_labels < 1 << 63:
        lin *= n_labels
        lin += labels
        keys, counts = _count(lin, vol * n_labels)
        voxel_lin, label_ix = np.divmod(keys, n_labels)
    else:  # points spread over most of the representable range: sort by voxel, then label
        order = np.lexsort((labels, lin))
        lin, labels = lin[order], labels[order]
        first = np.flatnonzero(np.concatenate(([True], (lin[1:] != lin[:-1]) | (labels[1:] != labels[:-1]))))
        voxel_lin, label_ix = lin[first], labels[first]
        counts = np.diff(np.append(first, lin.size))
    # Keys are sorted, so each voxel's pairs are one run.
    starts = np.flatnonzero(np.concatenate(([True], voxel_lin[1:] != voxel_lin[:-1])))
    hits = np.add.reduceat(counts, starts)
    voxels = _decode(voxel_lin[starts], base, span)
    labelled = label_ix > 0
    if not labelled.any():
        return voxels, hits, None
    pairs = (_decode(voxel_lin[labelled], base, span), present[label_ix[labelled]], counts[labelled])
    return voxels, hits, pairs


def _found(
    table: npt.NDArray[np.int64], pos: npt.NDArray[np.intp], keys: npt.NDArray[np.int64]
) -> npt.NDArray[np.bool_]:
    """Which ``keys`` the sorted ``table`` holds, given ``pos = np.searchsorted(table, keys)``. A key
    past the end is compared with the last entry, which is smaller, so it is not found either."""
    if not table.size:
        return np.zeros(keys.size, np.bool_)
    found: npt.NDArray[np.bool_] = np.take(table, pos, mode="clip") == keys
    return found


def _merge_positions(
    n_old: int, insert_before: npt.NDArray[np.intp]
) -> tuple[npt.NDArray[np.bool_], npt.NDArray[np.intp]]:
    """Where the old and the new entries go when new ones are inserted before the old indices
    ``insert_before`` (sorted, as ``np.searchsorted`` gives them): what ``np.insert`` does, worked
    out once for the several arrays of a tile (``np.insert`` re-checks and re-sorts per call)."""
    new_at = insert_before + np.arange(insert_before.size)
    old_at = np.ones(n_old + insert_before.size, np.bool_)
    old_at[new_at] = False
    return old_at, new_at


def _merged(
    old: npt.NDArray[Any], old_at: npt.NDArray[np.bool_], new: npt.NDArray[Any], new_at: npt.NDArray[np.intp]
) -> npt.NDArray[Any]:
    out = np.empty(old.size + new.size, old.dtype)
    out[old_at] = old
    out[new_at] = new
    return out


def _count(lin: npt.NDArray[np.int64], size: int) -> tuple[npt.NDArray[np.int64], npt.NDArray[np.int64]]:
    """Unique values of ``lin`` (all in ``[0, size)``) with their counts, sorted."""
    if size <= _DENSE_LIMIT:
        counts = np.bincount(lin, minlength=size)
        present = np.flatnonzero(counts > 0)  # a bool scan: several times faster than one over int64
        return present.astype(np.int64), counts[present].astype(np.int64)
    values, counts = np.unique(lin, return_counts=True)
    return values.astype(np.int64), counts.astype(np.int64)


def _decode(
    lin: npt.NDArray[np.int64], base: npt.NDArray[np.int64], span: npt.NDArray[np.int64]
) -> npt.NDArray[np.int64]:
    out = np.empty((lin.size, 3), np.int64)
    rest, out[:, 2] = np.divmod(lin, span[2])
    out[:, 0], out[:, 1] = np.divmod(rest, span[1])
    out += base
    return out


def _local_keys(voxels: npt.NDArray[np.int64]) -> npt.NDArray[np.int64]:
    """Voxel indices (M, 3) of one tile -> packed tile-local keys (column, then height)."""
    col = (voxels[:, 0] & (TILE - 1)) * TILE + (voxels[:, 1] & (TILE - 1))
    keys: npt.NDArray[np.int64] = (col << U_BITS) | (voxels[:, 2] + INDEX_LIMIT)
    return keys


def _group_by_tile(voxels: npt.NDArray[np.int64]) -> list[tuple[tuple[int, int], slice | npt.NDArray[np.intp]]]:
    """Split voxel rows by the tile they fall in: [((ti, tj), rows), ...], each tile's rows in
    their order in ``voxels`` (a slice of all of them when they share one tile)."""
    ti = voxels[:, 0] >> TILE_BITS  # arithmetic shift: floor division, right for negative indices too
    tj = voxels[:, 1] >> TILE_BITS
    code = ((ti + _TILE_OFFSET) << 16) | (tj + _TILE_OFFSET)
    first = code[0]
    if code.size and bool(np.all(code == first)):  # the common case: a frame inside one tile
        return [((int(ti[0]), int(tj[0])), slice(None))]
    order = np.argsort(code, kind="stable")
    sorted_code = code[order]
    cuts = np.flatnonzero(sorted_code[1:] != sorted_code[:-1]) + 1
    groups: list[tuple[tuple[int, int], slice | npt.NDArray[np.intp]]] = []
    for sel in np.split(order, cuts):
        k = int(sel[0])
        groups.append(((int(ti[k]), int(tj[k])), sel))
    return groups
