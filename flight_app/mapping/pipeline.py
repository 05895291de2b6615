"""One frame's way into the map, shared by the live pipeline and replay so both do exactly the same:
decimate, back-project with the frame's pose and the camera mount, keep the labelled points, and
integrate; the UAV's position is marked as visited. Pure numpy."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import numpy.typing as npt

from flight_app.mapping.geometry import CameraMount, Intrinsics, Pose, depth_to_ned
from flight_app.mapping.semantic_map import FrameVoxels, IntegrateStats, SemanticMap, reduce_points


@dataclass(frozen=True)
class MappingParams:
    voxel_m: float = 1.0
    min_range_m: float = 0.3
    max_range_m: float = 20.0
    decimation: int = 1

    def as_dict(self) -> dict[str, float]:
        return {
            "voxel_m": self.voxel_m,
            "min_range_m": self.min_range_m,
            "max_range_m": self.max_range_m,
            "decimation": self.decimation,
        }


class MappingPipeline:
    def __init__(self, params: MappingParams, mount: CameraMount, label_names: dict[int, str] | None = None) -> None:
        self.params = params
        self.mount = mount
        self.map = SemanticMap(voxel_m=params.voxel_m, label_names=label_names)

    def add_frame(
        self,
        depth_m: npt.NDArray[np.floating],
        intrinsics: Intrinsics,
        pose: Pose,
        labels: npt.NDArray[np.integer] | None = None,
    ) -> IntegrateStats:
        """Integrate one frame; ``labels`` (HxW, 0 = unlabelled) are the perception result."""
        return self.commit(self.prepare(depth_m, intrinsics, labels, pose), pose)

    def commit(self, frame: FrameVoxels, pose: Pose) -> IntegrateStats:
        """Merge a :meth:`prepare` result into the map (the only part that writes it)."""
        stats = self.map.merge(frame)
        self.map.mark_visited(pose.position_ned_m)
        return stats

    def prepare(
        self,
        depth_m: npt.NDArray[np.floating],
        intrinsics: Intrinsics,
        labels: npt.NDArray[np.integer] | None,
        pose: Pose,
    ) -> FrameVoxels:
        """Back-project and reduce one frame to voxels without touching the map (no lock needed)."""
        return prepare_frame(self.params, self.mount, depth_m, intrinsics, labels, pose)


def prepare_frame(
    params: MappingParams,
    mount: CameraMount,
    depth_m: npt.NDArray[np.floating],
    intrinsics: Intrinsics,
    labels: npt.NDArray[np.integer] | None,
    pose: Pose,
) -> FrameVoxels:
    """:meth:`MappingPipeline.prepare` as a pure function of its inputs (it can run in a child
    process, :class:`~flight_app.compute.ComputeProcess`)."""
    s = params.decimation
    depth = depth_m[::s, ::s]
    intr = intrinsics.scaled(s)
    pts, pix = depth_to_ned(depth, intr, pose, mount, min_range_m=params.min_range_m, max_range_m=params.max_range_m)
    if labels is None:
        lab = np.zeros(pix.size, np.int64)
    else:
        lab = np.take(np.asarray(labels)[::s, ::s].reshape(-1), pix).astype(np.int64)
    return reduce_points(pts, lab, params.voxel_m)
