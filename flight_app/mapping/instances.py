"""Landmark instances: detections associated across frames into objects the map can vouch for.

A detector's boxes are evidence, not facts. A false box on the grass, a building called by its
neighbour's name, a parking lot missed for three frames: a map that writes each box into its cells
for good believes all of them. This layer keeps, per landmark instance,

* a **footprint** of ground cells (``cell_m`` square, local NED) each with a clamped log-odds of
  belonging to the instance (OctoMap's occupancy update: hits raise it, a cell seen without the
  instance's label while the instance was detected lowers it, both clamped so that the map can
  change its mind);
* an **existence** log-odds, raised by each frame that detects it and lowered by each frame in which
  its footprint is in view, unoccluded (depth points land on it) and nothing compatible is detected
  there, weighted by how likely the detector was to see it at that size (a far object that is
  missed says little; a near one that is missed says much);
* a **label posterior** from the accumulated label evidence under a symmetric confusion model
  (Kimera-Semantics' Bayesian label fusion, per instance instead of per voxel): a building called
  "grey office building" once and "white building" nine times is a white building, with the
  posterior saying how sure;
* observation count, distinct viewpoints, first and last seen.

Detections are associated with instances ConceptGraphs-style, by the geometric overlap of their
footprints (dilated by one cell for pose error) gated by label compatibility: the same label, or a
label that shares its head noun ("white building" / "grey office building", the pairs a detector
confuses). A detection that matches nothing starts a new, tentative instance. An instance is
**confirmed** (referable by the planners) only after consistent evidence: ``confirm_observations``
frames, ``confirm_views`` viewpoints apart and an existence log-odds over ``confirm_logodds``; it
loses confirmation below ``keep_logodds`` and is deleted below ``delete_logodds`` or, tentative,
when not seen for ``stale_s``. A false box, seen once and then seen empty, never becomes one.

A frame enters as :class:`Sightings`, computed from the frame's voxel reduction by
:func:`sightings_of` (pure; it runs where the reduction runs): the cells the frame's depth points
landed in (what it saw, occlusion included: hidden cells get no points), and per label the
connected clusters of labelled cells (one detection each: two buildings of one label in a frame are
two clusters, and a mask that bled onto the ground far behind its object is a cluster of its own).
Memory is bounded: at most ``max_cells`` cells per instance and ``max_instances`` instances.

Cell keys pack (north index, east index) of ``cell_m`` cells into one int64. Pure numpy, no I/O.
"""

from __future__ import annotations

import math
from collections.abc import Iterable, Mapping, Sequence
from dataclasses import dataclass, field
from typing import Any

import numpy as np
import numpy.typing as npt

_OFF = 1 << 20  # cell indices are within +-2**20
_SHIFT = 21
_LOW = (1 << _SHIFT) - 1
_NEIGHBOURS = np.array([(di << _SHIFT) + dj for di in (-1, 0, 1) for dj in (-1, 0, 1)], np.int64)
_MAX_VIEWS = 8
#: A frame's detection: the share of a cell's points it needs there, the points a cluster of its
#: cells needs, and the share of the detection's points (see :func:`sightings_of`).
CELL_SHARE = 0.3
MIN_DETECTION_POINTS = 8
KEEP_SHARE = 0.25


def pack(ci: npt.NDArray[np.int64], cj: npt.NDArray[np.int64]) -> npt.NDArray[np.int64]:
    """Cell indices (north, east) -> keys."""
    out: npt.NDArray[np.int64] = ((ci + _OFF) << _SHIFT) | (cj + _OFF)
    return out


def unpack(keys: npt.NDArray[np.int64]) -> tuple[npt.NDArray[np.int64], npt.NDArray[np.int64]]:
    return (keys >> _SHIFT) - _OFF, (keys & _LOW) - _OFF


def head_noun(phrase: str) -> str:
    """The last word of a landmark phrase: what a detector confuses ("white building" / "grey
    office building")."""
    words = phrase.split()
    return words[-1] if words else ""


@dataclass(frozen=True)
class InstanceParams:
    """How instances are built and judged. Points are depth points at the mapped resolution (a
    320 x 240 frame, or 640 x 480 decimated by 2, gives about one point per pixel of 320 x 240)."""

    cell_m: float = 2.0
    #: A cell of a detection needs this many labelled points in a frame to count as a hit; a cell
    #: needs this many points of any kind to count as seen (for a miss).
    hit_points: int = 2
    seen_points: int = 4
    #: Association: overlap of the detection with the dilated footprint, over the smaller of the
    #: two, for the same label / a label with the same head noun.
    overlap_same: float = 0.2
    overlap_confusable: float = 0.4
    #: A detection counts as an observation of the instance (and adds the full ``hit_logodds``)
    #: when it covers at least this share of the instance's footprint in view (within a cell);
    #: less, and it only grows the footprint, with its share of the hit: false boxes scattered
    #: over a large surface chain by overlap, but none covers where the last ones were.
    consistent_share: float = 0.5
    #: Existence log-odds: a detecting frame adds ``hit_logodds``; a frame that sees the footprint
    #: and detects nothing there adds ``miss_weight`` * log(1 - p) (at most ``miss_logodds_max`` in
    #: magnitude), p = ``recall_max`` * n / (n + ``recall_half_points``), n the points on the
    #: footprint. The weight discounts misses for coming in runs (a detector that misses an object
    #: in one frame tends to miss it in the next: one run is not several independent misses).
    hit_logodds: float = 0.85
    miss_weight: float = 0.5
    miss_logodds_max: float = 0.4
    recall_max: float = 0.9
    recall_half_points: float = 150.0
    max_logodds: float = 3.5
    min_logodds: float = -2.0
    #: Footprint cells: their own clamped log-odds (hit / miss), deleted below ``cell_delete_logodds``.
    cell_hit_logodds: float = 0.85
    cell_miss_logodds: float = 0.4
    cell_max_logodds: float = 3.5
    cell_delete_logodds: float = -0.8
    #: The footprint planners and the STMR get: cells hit in more than one frame (log-odds at
    #: least this), so that a stray box's cells do not move a landmark's edge.
    cell_solid_logodds: float = 1.2
    #: A seen cell counts as detected when this share of its points carry a compatible label.
    labelled_share: float = 0.15
    #: Confirmation and its hysteresis.
    confirm_observations: int = 3
    confirm_views: int = 2
    confirm_logodds: float = 1.5
    keep_logodds: float = 0.0
    delete_logodds: float = -1.0
    view_separation_m: float = 3.0
    stale_s: float = 300.0
    #: The confusion model of the label posterior: p(label said = true label).
    label_correct_p: float = 0.85
    max_cells: int = 8192
    max_instances: int = 512

    def __post_init__(self) -> None:
        if not (math.isfinite(self.cell_m) and 0.1 <= self.cell_m <= 50.0):
            raise ValueError(f"cell_m must be within [0.1, 50] m, got {self.cell_m}")
        if not 0.5 < self.label_correct_p < 1.0:
            raise ValueError(f"label_correct_p must be in (0.5, 1), got {self.label_correct_p}")
        if self.confirm_observations < 1 or self.confirm_views < 1:
            raise ValueError("confirm_observations and confirm_views must be at least 1")


# --------------------------------------------------------------------------------- one frame
@dataclass(frozen=True)
class Detection:
    """One cluster of labelled cells in one frame: ``keys`` sorted, ``points`` per key."""

    label: int
    keys: npt.NDArray[np.int64]
    points: npt.NDArray[np.int64]

    @property
    def total_points(self) -> int:
        return int(self.points.sum())


@dataclass(frozen=True)
class Sightings:
    """What one frame saw, per ground cell: ``seen_keys`` (sorted) with their point counts, the
    labelled (cell, label) point counts sorted by cell then label, and the detections."""

    cell_m: float
    seen_keys: npt.NDArray[np.int64]
    seen_points: npt.NDArray[np.int64]
    lab_keys: npt.NDArray[np.int64]
    lab_labels: npt.NDArray[np.int64]
    lab_points: npt.NDArray[np.int64]
    detections: tuple[Detection, ...]

    @staticmethod
    def empty(cell_m: float) -> Sightings:
        e = np.empty(0, np.int64)
        return Sightings(cell_m, e, e, e, e, e, ())


def sightings_of(
    voxels: npt.NDArray[np.int64] | None,
    hits: npt.NDArray[np.int64] | None,
    pairs: tuple[npt.NDArray[np.int64], npt.NDArray[np.int64], npt.NDArray[np.int64]] | None,
    voxel_m: float,
    cell_m: float,
    detection_labels: npt.NDArray[np.int64] | None = None,
) -> Sightings:
    """A frame's voxel reduction (unique voxels with hit counts, (voxel, detection, count) pairs of
    the detected points; :class:`~flight_app.mapping.semantic_map.FrameVoxels`) -> its
    :class:`Sightings`. ``detection_labels[d]`` is detection d's label (None: each label is one
    detection, as a label image says).

    Per detection, its cells where at least ``CELL_SHARE`` of the frame's points carry it (a mask
    that spilled a few pixels onto another surface labels a sliver of that surface's cells, not
    the cells), grouped into 8-connected clusters; clusters with less than ``KEEP_SHARE`` of the
    detection's points are dropped, as ConceptGraphs keeps a mask's main cluster of points: a
    mask that bled onto the roof edge in front of its object, or the ground far behind it, leaves
    a small cluster there."""
    if voxels is None or hits is None or voxels.shape[0] == 0:
        return Sightings.empty(cell_m)
    seen_keys, seen_points = _sum_by_key(_cell_keys(voxels, voxel_m, cell_m), hits)
    if pairs is None:
        e = np.empty(0, np.int64)
        return Sightings(cell_m, seen_keys, seen_points, e, e, e, ())
    pvox, pdet, pcount = pairs
    pkeys = _cell_keys(pvox, voxel_m, cell_m)
    dkeys, dets, dpoints = _sum_by_pair(pkeys, pdet, pcount)
    strong = dpoints >= CELL_SHARE * seen_points[np.searchsorted(seen_keys, dkeys)]  # labelled cells are seen
    detections: list[Detection] = []
    for det in np.unique(dets[strong]).tolist():
        sel = strong & (dets == det)
        keys, pts = dkeys[sel], dpoints[sel]
        label = int(det if detection_labels is None else detection_labels[det])
        groups = _clusters(keys)
        total = int(pts.sum())
        for group in groups:
            found = Detection(label, keys[group], pts[group])
            if found.total_points >= max(MIN_DETECTION_POINTS, KEEP_SHARE * total):
                detections.append(found)
    labels = pdet if detection_labels is None else detection_labels[pdet]
    lab_keys, lab_labels, lab_points = _sum_by_pair(pkeys, labels, pcount)
    return Sightings(cell_m, seen_keys, seen_points, lab_keys, lab_labels, lab_points, tuple(detections))


def _sum_by_pair(
    keys: npt.NDArray[np.int64], second: npt.NDArray[np.int64], counts: npt.NDArray[np.int64]
) -> tuple[npt.NDArray[np.int64], npt.NDArray[np.int64], npt.NDArray[np.int64]]:
    """Unique (key, second) pairs sorted by key then second, with their summed counts."""
    order = np.lexsort((second, keys))
    keys, second, counts = keys[order], second[order], counts[order]
    first = np.flatnonzero(np.concatenate(([True], (keys[1:] != keys[:-1]) | (second[1:] != second[:-1]))))
    return keys[first], second[first], np.add.reduceat(counts, first)


def _cell_keys(voxels: npt.NDArray[np.int64], voxel_m: float, cell_m: float) -> npt.NDArray[np.int64]:
    """Voxel indices (M, 3) -> the keys of the ground cells their centres fall in."""
    ratio = voxel_m / cell_m
    ci = np.floor((voxels[:, 0] + 0.5) * ratio).astype(np.int64)
    cj = np.floor((voxels[:, 1] + 0.5) * ratio).astype(np.int64)
    return pack(ci, cj)


def _sum_by_key(
    keys: npt.NDArray[np.int64], values: npt.NDArray[np.int64]
) -> tuple[npt.NDArray[np.int64], npt.NDArray[np.int64]]:
    uniq, inverse = np.unique(keys, return_inverse=True)
    sums = np.bincount(inverse.reshape(-1), weights=values, minlength=uniq.size).astype(np.int64)
    return uniq, sums


def _clusters(keys: npt.NDArray[np.int64]) -> list[npt.NDArray[np.intp]]:
    """8-connected groups of the sorted cell ``keys``, as index arrays into them: labels spread
    over a raster of their bounding box (the larger neighbour's id wins, with pointer jumping)."""
    if keys.size == 1:
        return [np.zeros(1, np.intp)]
    ci, cj = unpack(keys)
    i0, j0 = int(ci.min()), int(cj.min())
    h, w = int(ci.max()) - i0 + 3, int(cj.max()) - j0 + 3  # a frame of empty cells round it
    flat = (ci - i0 + 1) * w + (cj - j0 + 1)
    ids = np.zeros(h * w, np.int64)
    ids[flat] = np.arange(1, keys.size + 1)
    occupied = ids > 0
    shifts = [(di, dj) for di in (-1, 0, 1) for dj in (-1, 0, 1) if di or dj]
    while True:
        grid = ids.reshape(h, w)
        best = grid.copy()
        inner = best[1:-1, 1:-1]
        for di, dj in shifts:
            np.maximum(inner, grid[1 + di : h - 1 + di, 1 + dj : w - 1 + dj], out=inner)
        new = np.where(occupied, best.reshape(-1), 0)
        # Pointer jumping: a cell takes the id its id's cell holds (ids are 1-based cell numbers).
        new[flat] = np.maximum(new[flat], new[flat[new[flat] - 1]])
        if np.array_equal(new, ids):
            break
        ids = new
    roots = ids[flat]
    order = np.argsort(roots, kind="stable")
    cuts = np.flatnonzero(np.diff(roots[order])) + 1
    return [np.sort(g) for g in np.split(order, cuts)]


# --------------------------------------------------------------------------------- instances
class _Instance:
    """One landmark instance (mutable, private to the map)."""

    __slots__ = (
        "bbox",
        "cell_lo",
        "confirmed",
        "evidence",
        "first_s",
        "id",
        "keys",
        "last_s",
        "lo",
        "n_obs",
        "views",
    )

    def __init__(self, ident: int, t_s: float) -> None:
        self.id = ident
        self.keys = np.empty(0, np.int64)  # footprint cells, sorted
        self.cell_lo = np.empty(0, np.float32)  # their log-odds
        self.evidence: dict[int, float] = {}  # label -> accumulated detections
        self.n_obs = 0
        self.views: list[tuple[float, float]] = []
        self.first_s = self.last_s = t_s
        self.lo = 0.0
        self.confirmed = False
        self.bbox = (0, -1, 0, -1)  # ci min, ci max, cj min, cj max

    @property
    def label(self) -> int:
        """The label with the most evidence (on a tie the lower id)."""
        return min(self.evidence, key=lambda k: (-self.evidence[k], k)) if self.evidence else 0

    def active(self) -> npt.NDArray[np.int64]:
        """The cells more likely in than out (what detections are associated with)."""
        keys: npt.NDArray[np.int64] = self.keys[self.cell_lo > 0.0]
        return keys

    def solid(self, threshold: float) -> npt.NDArray[np.int64]:
        """The footprint shown to planners: cells at ``threshold`` log-odds or more, or the active
        cells while none is (a young instance)."""
        keys: npt.NDArray[np.int64] = self.keys[self.cell_lo >= threshold]
        return keys if keys.size else self.active()

    def refresh_bbox(self) -> None:
        if self.keys.size == 0:
            self.bbox = (0, -1, 0, -1)
            return
        ci, cj = unpack(self.keys)
        self.bbox = (int(ci.min()), int(ci.max()), int(cj.min()), int(cj.max()))

    def add_cells(self, keys: npt.NDArray[np.int64], hit: float, max_lo: float) -> None:
        """Raise the log-odds of ``keys`` (sorted, unique), adding those not yet in the footprint."""
        pos = np.searchsorted(self.keys, keys)
        found = np.zeros(keys.size, np.bool_)
        if self.keys.size:
            found = np.take(self.keys, pos, mode="clip") == keys
        self.cell_lo[pos[found]] = np.minimum(self.cell_lo[pos[found]] + hit, max_lo)
        new = keys[~found]
        if new.size:
            merged = np.concatenate((self.keys, new))
            lo = np.concatenate((self.cell_lo, np.full(new.size, hit, np.float32)))
            order = np.argsort(merged, kind="stable")
            self.keys, self.cell_lo = merged[order], lo[order]
        self.refresh_bbox()


@dataclass(frozen=True)
class Landmark:
    """A read-only snapshot of one instance, what planners and reports get.

    ``cells_ne_m`` (N, 2): the centres of the footprint's cells (north, east metres), ``cell_m``
    their size; ``existence``: the probability that it is there; ``label_p``: the posterior of its
    label; ``observations``: frames that detected it; ``views``: distinct viewpoints among them."""

    id: int
    label: int
    phrase: str
    confirmed: bool
    existence: float
    label_p: float
    observations: int
    views: int
    first_seen_s: float
    last_seen_s: float
    cell_m: float
    cells_ne_m: npt.NDArray[np.float64] = field(repr=False, compare=False)

    @property
    def centre_ne_m(self) -> tuple[float, float]:
        c = self.cells_ne_m.mean(axis=0)
        return (float(c[0]), float(c[1]))

    def boxes(self) -> tuple[tuple[float, float, float, float], ...]:
        """The footprint as (north_min, north_max, east_min, east_max) boxes, one per run of
        adjacent cells in a row of cells."""
        if self.cells_ne_m.shape[0] == 0:
            return ()
        s = self.cell_m
        idx = np.floor(self.cells_ne_m / s).astype(np.int64)
        order = np.lexsort((idx[:, 1], idx[:, 0]))
        r, c = idx[order, 0], idx[order, 1]
        breaks = np.flatnonzero((r[1:] != r[:-1]) | (c[1:] != c[:-1] + 1)) + 1
        starts = np.concatenate(([0], breaks)).tolist()
        ends = (np.concatenate((breaks, [r.size])) - 1).tolist()
        rl, cl = r.tolist(), c.tolist()
        return tuple(
            (rl[a] * s, (rl[a] + 1) * s, cl[a] * s, (cl[b] + 1) * s) for a, b in zip(starts, ends, strict=True)
        )

    def as_dict(self) -> dict[str, Any]:
        """JSON-able (reports, evaluation results)."""
        c = self.centre_ne_m
        return {
            "id": self.id,
            "label": self.label,
            "phrase": self.phrase,
            "confirmed": self.confirmed,
            "existence": round(self.existence, 3),
            "label_p": round(self.label_p, 3),
            "observations": self.observations,
            "views": self.views,
            "first_seen_s": round(self.first_seen_s, 2),
            "last_seen_s": round(self.last_seen_s, 2),
            "centre_ne_m": [round(c[0], 1), round(c[1], 1)],
            "cells": int(self.cells_ne_m.shape[0]),
            "boxes": [[round(v, 1) for v in b] for b in self.boxes()],
        }


@dataclass(frozen=True)
class InstanceStats:
    """What one :meth:`InstanceMap.observe` did."""

    detections: int
    associated: int
    created: int
    missed: int
    deleted: int
    confirmed: int
    instances: int


class InstanceMap:
    """The landmark instances of one mission."""

    def __init__(self, params: InstanceParams | None = None, label_names: Mapping[int, str] | None = None) -> None:
        self.params = params or InstanceParams()
        self._instances: dict[int, _Instance] = {}
        self._next_id = 1
        self._names: dict[int, str] = {}
        self._heads: dict[int, str] = {}
        self.set_label_names(label_names or {})

    def set_label_names(self, label_names: Mapping[int, str]) -> None:
        self._names = {int(k): str(v) for k, v in label_names.items()}
        self._heads = {k: head_noun(v) for k, v in self._names.items()}

    def __len__(self) -> int:
        return len(self._instances)

    def nbytes(self) -> int:
        """Bytes held by the footprints' arrays (Python objects add about 1 kB per instance)."""
        return sum(i.keys.nbytes + i.cell_lo.nbytes for i in self._instances.values())

    def compatible(self, a: int, b: int) -> bool:
        """Whether a detector could say label ``a`` for a thing of label ``b``: the same label, or
        phrases with the same head noun."""
        return a == b or (a in self._heads and self._heads.get(a) == self._heads.get(b))

    # ----------------------------------------------------------------------------- writing
    def observe(self, s: Sightings, camera_ne_m: Sequence[float] | None = None, t_s: float = 0.0) -> InstanceStats:
        """One frame's sightings from the camera at ``camera_ne_m`` (north, east; None: unknown,
        counted as a viewpoint of its own) at ``t_s``."""
        p = self.params
        if s.cell_m != p.cell_m:
            raise ValueError(f"sightings in {s.cell_m:g} m cells for an instance map of {p.cell_m:g} m cells")
        cam = None if camera_ne_m is None else (float(camera_ne_m[0]), float(camera_ne_m[1]))
        hits: dict[int, list[Detection]] = {}
        agreement: dict[int, float] = {}
        created = 0
        for det in s.detections:
            found = self._associate(det, s)
            if found is None:
                inst, share = self._create(t_s), 1.0
                created += 1
            else:
                inst, share = found
            hits.setdefault(inst.id, []).append(det)
            agreement[inst.id] = max(agreement.get(inst.id, 0.0), share)
        missed = 0
        seen_box = _bbox(s.seen_keys)
        for inst in list(self._instances.values()):
            dets = hits.get(inst.id)
            if dets is not None:
                self._hit(inst, dets, s, cam, t_s, agreement[inst.id])
            elif _overlaps(inst.bbox, seen_box) and self._miss(inst, s):
                missed += 1
        deleted = self._prune(t_s)
        confirmed = sum(i.confirmed for i in self._instances.values())
        return InstanceStats(len(s.detections), len(hits) - created, created, missed, deleted, confirmed, len(self))

    def _associate(self, det: Detection, s: Sightings) -> tuple[_Instance, float] | None:
        """The instance this detection belongs to (merging those it bridges) with how much of the
        instance's footprint in view the detection covers (what makes it an observation of the
        instance rather than a box beside it), or None."""
        p = self.params
        dilated = np.unique((det.keys[:, None] + _NEIGHBOURS[None, :]).reshape(-1))
        box = _bbox(dilated)
        scored: list[tuple[float, _Instance]] = []
        for inst in self._instances.values():
            if not _overlaps(inst.bbox, box) or not self.compatible(det.label, inst.label):
                continue
            active = inst.active()
            if active.size == 0:
                continue
            inter = int(np.count_nonzero(_contains(active, dilated)))
            score = inter / min(det.keys.size, active.size)
            need = p.overlap_same if det.label == inst.label else p.overlap_confusable
            if score >= need:
                scored.append((score, inst))
        if not scored:
            return None
        scored.sort(key=lambda t: (-t[0], t[1].id))
        best = scored[0][1]
        for _, other in scored[1:]:
            if other.label == best.label:
                self._merge(best, other)
        active = best.active()
        in_view = active[self._seen_points(s, active) >= p.seen_points]
        covered = float(_contains(in_view, dilated).mean()) if in_view.size else 1.0
        return best, covered

    def _create(self, t_s: float) -> _Instance:
        inst = _Instance(self._next_id, t_s)
        self._next_id += 1
        self._instances[inst.id] = inst
        if len(self._instances) > self.params.max_instances:
            self._evict()
        return inst

    def _evict(self) -> None:
        """Over ``max_instances``: drop the weakest tentative instance (a confirmed one only when
        every instance is confirmed)."""
        pool = [i for i in self._instances.values() if not i.confirmed] or list(self._instances.values())
        weakest = min(pool, key=lambda i: (i.lo, i.last_s))
        del self._instances[weakest.id]

    def _merge(self, into: _Instance, other: _Instance) -> None:
        pos_keys = np.concatenate((into.keys, other.keys))
        lo = np.concatenate((into.cell_lo, other.cell_lo))
        order = np.lexsort((-lo, pos_keys))
        pos_keys, lo = pos_keys[order], lo[order]
        first = np.concatenate(([True], pos_keys[1:] != pos_keys[:-1])) if pos_keys.size else np.empty(0, np.bool_)
        into.keys, into.cell_lo = pos_keys[first], lo[first]
        for k, v in other.evidence.items():
            into.evidence[k] = into.evidence.get(k, 0.0) + v
        into.n_obs += other.n_obs
        for view in other.views:
            _add_view(into.views, view, self.params.view_separation_m)
        into.first_s, into.last_s = min(into.first_s, other.first_s), max(into.last_s, other.last_s)
        into.lo = max(into.lo, other.lo)
        into.confirmed = into.confirmed or other.confirmed
        into.refresh_bbox()
        del self._instances[other.id]

    def _compatible_points(self, inst: _Instance, s: Sightings, keys: npt.NDArray[np.int64]) -> npt.NDArray[np.int64]:
        """Per key, the frame's points carrying a label compatible with the instance's."""
        if s.lab_keys.size == 0:
            return np.zeros(keys.size, np.int64)
        label = inst.label
        ok = np.fromiter((self.compatible(int(v), label) for v in s.lab_labels.tolist()), np.bool_, s.lab_labels.size)
        lk, lp = s.lab_keys[ok], s.lab_points[ok]
        if lk.size == 0:
            return np.zeros(keys.size, np.int64)
        lk, lp = _sum_by_key(lk, lp)
        pos = np.searchsorted(lk, keys)
        found = np.take(lk, pos, mode="clip") == keys
        return np.where(found, np.take(lp, pos, mode="clip"), 0)

    def _seen_points(self, s: Sightings, keys: npt.NDArray[np.int64]) -> npt.NDArray[np.int64]:
        if s.seen_keys.size == 0:
            return np.zeros(keys.size, np.int64)
        pos = np.searchsorted(s.seen_keys, keys)
        found = np.take(s.seen_keys, pos, mode="clip") == keys
        return np.where(found, np.take(s.seen_points, pos, mode="clip"), 0)

    def _hit(
        self,
        inst: _Instance,
        dets: list[Detection],
        s: Sightings,
        cam: tuple[float, float] | None,
        t_s: float,
        share: float,
    ) -> None:
        """A frame detected the instance; ``share``: how much of the best detection fell on its
        footprint (1 for a new instance)."""
        p = self.params
        keys = np.unique(np.concatenate([d.keys[d.points >= p.hit_points] for d in dets]))
        total = sum(d.total_points for d in dets)
        for d in dets:
            inst.evidence[d.label] = inst.evidence.get(d.label, 0.0) + d.total_points / total
        # Footprint cells this frame saw without the label while it saw the instance: not part of it.
        if inst.keys.size:
            seen = self._seen_points(s, inst.keys)
            compat = self._compatible_points(inst, s, inst.keys)
            empty = (seen >= p.seen_points) & (compat < p.labelled_share * seen)
            inst.cell_lo[empty] -= p.cell_miss_logodds
        if keys.size:
            inst.add_cells(keys, p.cell_hit_logodds, p.cell_max_logodds)
        if inst.keys.size > p.max_cells:  # keep the most certain cells
            keep = np.sort(np.argsort(-inst.cell_lo, kind="stable")[: p.max_cells])
            inst.keys, inst.cell_lo = inst.keys[keep], inst.cell_lo[keep]
            inst.refresh_bbox()
        consistent = share >= p.consistent_share
        inst.lo = min(inst.lo + p.hit_logodds * (1.0 if consistent else share / p.consistent_share), p.max_logodds)
        inst.last_s = t_s
        if not consistent:
            return
        inst.n_obs += 1
        if cam is None:
            inst.views.append((math.nan, float(len(inst.views))))  # unknown: a viewpoint of its own
            del inst.views[:-_MAX_VIEWS]
        else:
            _add_view(inst.views, cam, p.view_separation_m)

    def _miss(self, inst: _Instance, s: Sightings) -> bool:
        """Negative evidence: the footprint was in view with points on it (so not occluded) and
        nothing compatible was detected there. Returns whether it counted."""
        p = self.params
        active = inst.active()
        seen = self._seen_points(s, active)
        n = int(seen[seen >= p.seen_points].sum())
        if n == 0:
            return False
        compat = int(self._compatible_points(inst, s, active).sum())
        if compat >= p.labelled_share * n:  # detected there, but associated elsewhere: no evidence
            return False
        recall = p.recall_max * n / (n + p.recall_half_points)
        inst.lo = max(inst.lo + max(p.miss_weight * math.log1p(-recall), -p.miss_logodds_max), p.min_logodds)
        return True

    def _prune(self, t_s: float) -> int:
        p = self.params
        dead: list[int] = []
        for inst in self._instances.values():
            low = inst.cell_lo < p.cell_delete_logodds
            if low.any():
                inst.keys, inst.cell_lo = inst.keys[~low], inst.cell_lo[~low]
                inst.refresh_bbox()
            if inst.confirmed and inst.lo < p.keep_logodds:
                inst.confirmed = False
            elif (
                not inst.confirmed
                and inst.lo >= p.confirm_logodds
                and inst.n_obs >= p.confirm_observations
                and len(inst.views) >= p.confirm_views
            ):
                inst.confirmed = True
            stale = not inst.confirmed and t_s - inst.last_s > p.stale_s
            if not inst.active().size or inst.lo < p.delete_logodds or stale:
                dead.append(inst.id)
        for k in dead:
            del self._instances[k]
        return len(dead)

    # ----------------------------------------------------------------------------- reading
    def label_p(self, inst: _Instance) -> float:
        """The posterior of the instance's label: evidence e_k for each label k said, under a
        detector that says the true label with ``label_correct_p`` and each of the K - 1 labels it
        confuses it with otherwise, P(k) is proportional to exp(gamma e_k),
        gamma = log(p (K - 1) / (1 - p)); K counts the compatible labels of the vocabulary."""
        if not inst.evidence:
            return 0.0
        label = inst.label
        group = {k for k in self._names if self.compatible(k, label)} | set(inst.evidence) | {label}
        k = max(2, len(group))
        pc = self.params.label_correct_p
        gamma = math.log(pc * (k - 1) / (1.0 - pc))
        e = np.array([inst.evidence.get(g, 0.0) for g in sorted(group)])
        w = np.exp(gamma * (e - e.max()))
        return float(w[sorted(group).index(label)] / w.sum())

    def landmarks(self, *, confirmed_only: bool = False) -> list[Landmark]:
        """Snapshots of the instances, confirmed first, then by id."""
        out = []
        half = self.params.cell_m / 2  # cell centres: (index + 1/2) cells
        for inst in sorted(self._instances.values(), key=lambda i: (not i.confirmed, i.id)):
            if confirmed_only and not inst.confirmed:
                continue
            ci, cj = unpack(inst.solid(self.params.cell_solid_logodds))
            cells = np.stack([ci * self.params.cell_m + half, cj * self.params.cell_m + half], axis=1).astype(
                np.float64
            )
            cells.setflags(write=False)
            label = inst.label
            out.append(
                Landmark(
                    inst.id,
                    label,
                    self._names.get(label, f"landmark {label}"),
                    inst.confirmed,
                    1.0 / (1.0 + math.exp(-inst.lo)),
                    self.label_p(inst),
                    inst.n_obs,
                    len(inst.views),
                    inst.first_s,
                    inst.last_s,
                    self.params.cell_m,
                    cells,
                )
            )
        return out

    def raster(
        self, i_range: tuple[int, int], j_range: tuple[int, int], voxel_m: float, priority_labels: Iterable[int] = ()
    ) -> tuple[npt.NDArray[np.int16], npt.NDArray[np.int16]]:
        """Labels of the confirmed and of the tentative instances' footprints over voxel columns
        ``i_range`` x ``j_range`` (of ``voxel_m``), two int16 rasters (0 = none). Where footprints
        overlap, a label in ``priority_labels`` wins, then the instance more certain to exist."""
        i0, i1 = i_range
        j0, j1 = j_range
        h, w = i1 - i0, j1 - j0
        ratio = voxel_m / self.params.cell_m
        ci = np.floor((np.arange(i0, i1) + 0.5) * ratio).astype(np.int64)
        cj = np.floor((np.arange(j0, j1) + 0.5) * ratio).astype(np.int64)
        box = (int(ci[0]), int(ci[-1]), int(cj[0]), int(cj[-1]))
        prio = {int(v) for v in priority_labels}
        tables: dict[bool, list[tuple[npt.NDArray[np.int64], int, float]]] = {True: [], False: []}
        for inst in self._instances.values():
            if _overlaps(inst.bbox, box):
                active = inst.solid(self.params.cell_solid_logodds)
                if active.size:
                    label = inst.label
                    tables[inst.confirmed].append((active, label, inst.lo + (100.0 if label in prio else 0.0)))
        keys = pack(np.repeat(ci, w), np.tile(cj, h))
        out = []
        for confirmed in (True, False):
            raster = np.zeros(h * w, np.int16)
            rows = tables[confirmed]
            if rows:
                k = np.concatenate([r[0] for r in rows])
                v = np.concatenate([np.full(r[0].size, r[1], np.int16) for r in rows])
                score = np.concatenate([np.full(r[0].size, r[2]) for r in rows])
                order = np.lexsort((score, k))
                k, v = k[order], v[order]
                last = np.concatenate((k[1:] != k[:-1], [True]))
                k, v = k[last], v[last]  # per key the highest score
                pos = np.searchsorted(k, keys)
                found = np.take(k, pos, mode="clip") == keys
                raster[found] = v[pos[found]]
            out.append(raster.reshape(h, w))
        return out[0], out[1]


def _add_view(views: list[tuple[float, float]], cam: tuple[float, float], separation_m: float) -> None:
    """Keep ``cam`` as a new viewpoint when it is ``separation_m`` from every one kept (at most
    ``_MAX_VIEWS``: enough to judge 'seen from several places')."""
    if len(views) >= _MAX_VIEWS:
        return
    if all(math.isnan(v[0]) or math.dist(v, cam) >= separation_m for v in views):
        views.append(cam)


def _bbox(keys: npt.NDArray[np.int64]) -> tuple[int, int, int, int]:
    if keys.size == 0:
        return (0, -1, 0, -1)
    ci, cj = unpack(keys)
    return (int(ci.min()), int(ci.max()), int(cj.min()), int(cj.max()))


def _overlaps(a: tuple[int, int, int, int], b: tuple[int, int, int, int]) -> bool:
    return a[0] <= b[1] and b[0] <= a[1] and a[2] <= b[3] and b[2] <= a[3]


def _contains(table: npt.NDArray[np.int64], keys: npt.NDArray[np.int64]) -> npt.NDArray[np.bool_]:
    """Which entries of ``table`` (any shape) are among the sorted ``keys``."""
    pos = np.searchsorted(keys, table)
    found: npt.NDArray[np.bool_] = np.take(keys, pos, mode="clip") == table
    return found
