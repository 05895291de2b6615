"""The mapping core: frames and back-projection, the semantic voxel map, and STMR encoding. Pure numpy."""

from flight_app.mapping.geometry import CameraMount, Intrinsics, Pose, backproject, depth_to_ned
from flight_app.mapping.semantic_map import IntegrateStats, SemanticMap
from flight_app.mapping.stmr import Stmr, TopDown, estimate_tokens

__all__ = [
    "CameraMount",
    "IntegrateStats",
    "Intrinsics",
    "Pose",
    "SemanticMap",
    "Stmr",
    "TopDown",
    "backproject",
    "depth_to_ned",
    "estimate_tokens",
]
