"""One frame's way into the map, shared by the live pipeline and replay so both do exactly the same:
decimate, back-project with the frame's pose and the camera mount, keep each point's detection,
reduce and integrate (voxels and landmark instances); the UAV's position is marked as visited.
Pure numpy."""

from __future__ import annotations

from dataclasses import asdict, dataclass, field
from typing import Any

import numpy as np
import numpy.typing as npt

from flight_app.mapping.geometry import CameraMount, Intrinsics, Pose, depth_to_ned
from flight_app.mapping.instances import InstanceParams
from flight_app.mapping.semantic_map import FrameVoxels, IntegrateStats, SemanticMap, reduce_points


@dataclass(frozen=True)
class MappingParams:
    voxel_m: float = 1.0
    min_range_m: float = 0.3
    max_range_m: float = 20.0
    decimation: int = 1
    instances: InstanceParams = field(default_factory=InstanceParams)

    def as_dict(self) -> dict[str, Any]:
        return {
            "voxel_m": self.voxel_m,
            "min_range_m": self.min_range_m,
            "max_range_m": self.max_range_m,
            "decimation": self.decimation,
            "instances": asdict(self.instances),
        }

    @staticmethod
    def from_dict(d: dict[str, Any]) -> MappingParams:
        """The inverse of :meth:`as_dict`; keys it does not hold take the defaults (older records)."""
        base = MappingParams()
        inst = d.get("instances")
        return MappingParams(
            float(d.get("voxel_m", base.voxel_m)),
            float(d.get("min_range_m", base.min_range_m)),
            float(d.get("max_range_m", base.max_range_m)),
            int(d.get("decimation", base.decimation)),
            InstanceParams(**inst) if isinstance(inst, dict) else base.instances,
        )


class MappingPipeline:
    def __init__(self, params: MappingParams, mount: CameraMount, label_names: dict[int, str] | None = None) -> None:
        self.params = params
        self.mount = mount
        self.map = SemanticMap(voxel_m=params.voxel_m, label_names=label_names, instances=params.instances)

    def add_frame(
        self,
        depth_m: npt.NDArray[np.floating],
        intrinsics: Intrinsics,
        pose: Pose,
        labels: npt.NDArray[np.integer] | None = None,
        t_s: float = 0.0,
        detection_labels: npt.NDArray[np.int64] | None = None,
    ) -> IntegrateStats:
        """Integrate one frame taken at ``t_s``; ``labels`` (HxW, 0 = unlabelled) are the perception
        result: labels, or with ``detection_labels`` detection indices (see :func:`prepare_frame`)."""
        return self.commit(self.prepare(depth_m, intrinsics, labels, pose, detection_labels), pose, t_s)

    def commit(self, frame: FrameVoxels, pose: Pose, t_s: float = 0.0) -> IntegrateStats:
        """Merge a :meth:`prepare` result into the map (the only part that writes it)."""
        stats = self.map.merge(frame, camera_ned_m=pose.position_ned_m, t_s=t_s)
        self.map.mark_visited(pose.position_ned_m)
        return stats

    def prepare(
        self,
        depth_m: npt.NDArray[np.floating],
        intrinsics: Intrinsics,
        labels: npt.NDArray[np.integer] | None,
        pose: Pose,
        detection_labels: npt.NDArray[np.int64] | None = None,
    ) -> FrameVoxels:
        """Back-project and reduce one frame to voxels without touching the map (no lock needed)."""
        return prepare_frame(self.params, self.mount, depth_m, intrinsics, labels, pose, detection_labels)


def prepare_frame(
    params: MappingParams,
    mount: CameraMount,
    depth_m: npt.NDArray[np.floating],
    intrinsics: Intrinsics,
    labels: npt.NDArray[np.integer] | None,
    pose: Pose,
    detection_labels: npt.NDArray[np.int64] | None = None,
) -> FrameVoxels:
    """:meth:`MappingPipeline.prepare` as a pure function of its inputs (it can run in a child
    process, :class:`~flight_app.compute.ComputeProcess`). ``labels``: HxW, a label per pixel
    (each label one detection), or with ``detection_labels`` a detection index per pixel (0 =
    none), ``detection_labels[d]`` the label of detection d (one object each, as a detector
    gives them)."""
    s = params.decimation
    depth = depth_m[::s, ::s]
    intr = intrinsics.scaled(s)
    pts, pix = depth_to_ned(depth, intr, pose, mount, min_range_m=params.min_range_m, max_range_m=params.max_range_m)
    if labels is None:
        lab = np.zeros(pix.size, np.int64)
    else:
        lab = np.take(np.asarray(labels)[::s, ::s].reshape(-1), pix).astype(np.int64)
    return reduce_points(pts, lab, params.voxel_m, params.instances.cell_m, detection_labels)
