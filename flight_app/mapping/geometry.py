"""Frames and back-projection: depth pixels -> camera optical -> body FRD -> local NED. Pure numpy.

The frames, written down once for the whole app:

* **camera optical**: x right, y down, z forward (out of the lens), metres. RealSense and OpenCV use it.
* **body FRD**: x forward, y right, z down, metres, origin at the vehicle's reference point (PX4's).
* **local NED**: x north, y east, z down, metres, origin at PX4's local origin (home, usually).
  Height above that origin is ``-down``.

Rotations are 3x3 matrices named ``r_<to>_from_<from>``: ``p_to = r_to_from_from @ p_from``.
Euler angles are the aerospace ZYX convention (yaw about down, then pitch about the new right axis,
then roll about the new forward axis), in degrees at the API and radians nowhere outside this module:
yaw 0 = north, +90 = east; pitch > 0 = nose up; roll > 0 = right side down. A camera "pitched down 30
degrees" therefore has ``pitch_deg = -30``.

Nothing here does I/O or keeps state beyond a small cache of per-pixel rays.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass, field
from functools import lru_cache
from typing import Literal

import numpy as np
import numpy.typing as npt

FloatArray = npt.NDArray[np.float64]

DistortionModel = Literal["none", "brown_conrady", "inverse_brown_conrady"]
SUPPORTED_DISTORTION: tuple[str, ...] = ("none", "brown_conrady", "inverse_brown_conrady")

#: camera optical (x right, y down, z forward) -> body FRD (x forward, y right, z down) for a camera
#: looking straight ahead with no mount rotation: optical z -> body x, optical x -> body y, optical y ->
#: body z.
R_BODY_FROM_OPTICAL_LEVEL = np.array([[0.0, 0.0, 1.0], [1.0, 0.0, 0.0], [0.0, 1.0, 0.0]])


@dataclass(frozen=True)
class Intrinsics:
    """Pinhole intrinsics of one image stream, in pixels (RealSense ``rs2_intrinsics`` semantics).

    ``coeffs`` are (k1, k2, p1, p2, k3) for the Brown-Conrady models. RealSense colour streams report
    "inverse_brown_conrady" (deprojection applies the polynomial directly) and depth streams often
    "brown_conrady" (deprojection must invert it iteratively); zero coefficients mean no distortion.
    """

    width: int
    height: int
    fx: float
    fy: float
    cx: float
    cy: float
    model: str = "none"
    coeffs: tuple[float, float, float, float, float] = field(default=(0.0, 0.0, 0.0, 0.0, 0.0))

    def __post_init__(self) -> None:
        if self.width <= 0 or self.height <= 0:
            raise ValueError(f"image size must be positive, got {self.width}x{self.height}")
        for name in ("fx", "fy", "cx", "cy"):
            value = getattr(self, name)
            if not math.isfinite(value):
                raise ValueError(f"intrinsic {name} must be finite, got {value}")
        if self.fx <= 0 or self.fy <= 0:
            raise ValueError(f"focal lengths must be positive, got fx={self.fx}, fy={self.fy}")
        if self.model not in SUPPORTED_DISTORTION:
            raise ValueError(
                f"distortion model {self.model!r} is not supported; use one of {SUPPORTED_DISTORTION} "
                "(RealSense D4xx streams report these)"
            )
        if len(self.coeffs) != 5 or not all(math.isfinite(c) for c in self.coeffs):
            raise ValueError(f"coeffs must be 5 finite numbers (k1, k2, p1, p2, k3), got {self.coeffs}")

    def scaled(self, stride: int) -> Intrinsics:
        """Intrinsics of the image decimated by taking every ``stride``-th pixel (``img[::s, ::s]``)."""
        if stride < 1:
            raise ValueError(f"stride must be >= 1, got {stride}")
        if stride == 1:
            return self
        # Pixel (u', v') of the decimated image is pixel (s u', s v') of the original.
        return Intrinsics(
            width=-(-self.width // stride),
            height=-(-self.height // stride),
            fx=self.fx / stride,
            fy=self.fy / stride,
            cx=self.cx / stride,
            cy=self.cy / stride,
            model=self.model,
            coeffs=self.coeffs,
        )


@lru_cache(maxsize=16)
def pixel_rays(intr: Intrinsics) -> npt.NDArray[np.float32]:
    """Per-pixel rays in camera optical with z = 1: array (3, H*W) float32 (rows x, y, z), pixels in
    row-major order. Multiplying by the depth in metres gives the point. Cached per intrinsics, so a
    stream pays the distortion inversion once; read-only.
    """
    u, v = np.meshgrid(np.arange(intr.width, dtype=np.float64), np.arange(intr.height, dtype=np.float64), indexing="xy")
    x = (u - intr.cx) / intr.fx
    y = (v - intr.cy) / intr.fy
    k1, k2, p1, p2, k3 = intr.coeffs
    if intr.model != "none" and any(intr.coeffs):
        if intr.model == "inverse_brown_conrady":
            x, y = _brown_conrady(x, y, k1, k2, p1, p2, k3)
        else:  # brown_conrady: invert the forward model by fixed-point iteration (librealsense does 10)
            x0, y0 = x, y
            for _ in range(10):
                r2 = x * x + y * y
                icdist = 1.0 / (1.0 + ((k3 * r2 + k2) * r2 + k1) * r2)
                dx = 2 * p1 * x * y + p2 * (r2 + 2 * x * x)
                dy = 2 * p2 * x * y + p1 * (r2 + 2 * y * y)
                x = (x0 - dx) * icdist
                y = (y0 - dy) * icdist
    rays = np.empty((3, intr.height * intr.width), dtype=np.float32)
    rays[0] = x.ravel()
    rays[1] = y.ravel()
    rays[2] = 1.0
    rays.setflags(write=False)
    return rays


def _brown_conrady(
    x: FloatArray, y: FloatArray, k1: float, k2: float, p1: float, p2: float, k3: float
) -> tuple[FloatArray, FloatArray]:
    r2 = x * x + y * y
    f = 1 + k1 * r2 + k2 * r2 * r2 + k3 * r2 * r2 * r2
    xd = x * f + 2 * p1 * x * y + p2 * (r2 + 2 * x * x)
    yd = y * f + 2 * p2 * x * y + p1 * (r2 + 2 * y * y)
    return xd, yd


def _valid_pixels(
    depth_m: npt.NDArray[np.floating], intr: Intrinsics, min_range_m: float, max_range_m: float
) -> tuple[npt.NDArray[np.intp], npt.NDArray[np.float32]]:
    if depth_m.shape != (intr.height, intr.width):
        raise ValueError(f"depth image is {depth_m.shape}, intrinsics say {(intr.height, intr.width)}")
    if not 0 <= min_range_m < max_range_m:
        raise ValueError(f"need 0 <= min_range_m < max_range_m, got {min_range_m}, {max_range_m}")
    d = depth_m.reshape(-1)
    # NaN compares False, so it is dropped with the out-of-range values; +inf fails the upper bound.
    keep = np.flatnonzero((d >= min_range_m) & (d <= max_range_m))
    return keep, np.take(d, keep).astype(np.float32, copy=False)


def backproject(
    depth_m: npt.NDArray[np.floating],
    intr: Intrinsics,
    *,
    min_range_m: float = 0.1,
    max_range_m: float = 20.0,
) -> tuple[npt.NDArray[np.float32], npt.NDArray[np.intp]]:
    """Depth image (metres along the optical axis, HxW float) -> points in camera optical.

    Returns ``(points, pixel_index)``: points (N, 3) float32 metres and the flat pixel index (row-major)
    of each, so per-pixel labels can be gathered with ``labels.ravel()[pixel_index]``. Pixels whose depth
    is zero, NaN, inf or outside ``[min_range_m, max_range_m]`` are dropped.
    """
    keep, z = _valid_pixels(depth_m, intr, min_range_m, max_range_m)
    rays = pixel_rays(intr)
    out = np.empty((3, keep.size), np.float32)
    np.multiply(rays[0, keep], z, out=out[0])
    np.multiply(rays[1, keep], z, out=out[1])
    out[2] = z
    return out.T, keep


def rotation_from_euler_deg(yaw_deg: float, pitch_deg: float, roll_deg: float) -> FloatArray:
    """ZYX Euler angles (degrees) -> rotation matrix from the rotated frame to the reference frame.

    For a vehicle attitude this is ``r_ned_from_body``; for a camera mount ``r_body_from_mount``.
    """
    for name, value in (("yaw_deg", yaw_deg), ("pitch_deg", pitch_deg), ("roll_deg", roll_deg)):
        if not math.isfinite(value):
            raise ValueError(f"{name} must be finite, got {value}")
    y, p, r = math.radians(yaw_deg), math.radians(pitch_deg), math.radians(roll_deg)
    cy, sy, cp, sp, cr, sr = math.cos(y), math.sin(y), math.cos(p), math.sin(p), math.cos(r), math.sin(r)
    rz = np.array([[cy, -sy, 0.0], [sy, cy, 0.0], [0.0, 0.0, 1.0]])
    ry = np.array([[cp, 0.0, sp], [0.0, 1.0, 0.0], [-sp, 0.0, cp]])
    rx = np.array([[1.0, 0.0, 0.0], [0.0, cr, -sr], [0.0, sr, cr]])
    out: FloatArray = rz @ ry @ rx
    return out


def rotation_from_quaternion(q_wxyz: Sequence[float] | npt.NDArray[np.float64]) -> FloatArray:
    """Unit quaternion (w, x, y, z) rotating body FRD to NED (PX4 / MAVLink ATTITUDE_QUATERNION order)
    -> ``r_ned_from_body``. The quaternion is normalised; a zero or non-finite one is a ValueError."""
    q = np.asarray(q_wxyz, dtype=np.float64)
    if q.shape != (4,) or not np.all(np.isfinite(q)):
        raise ValueError(f"quaternion must be 4 finite numbers (w, x, y, z), got {q_wxyz!r}")
    n = float(np.linalg.norm(q))
    if n < 1e-9:
        raise ValueError("quaternion has zero norm")
    w, x, y, z = q / n
    return np.array(
        [
            [1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)],
            [2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)],
            [2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)],
        ]
    )


def yaw_deg_from_rotation(r_ned_from_body: FloatArray) -> float:
    """Heading of the body x axis in degrees, 0 = north, 90 = east, in [0, 360)."""
    return math.degrees(math.atan2(r_ned_from_body[1, 0], r_ned_from_body[0, 0])) % 360.0


@dataclass(frozen=True)
class CameraMount:
    """Where the camera sits on the airframe: offset of the optical centre in body FRD (metres) and the
    mount's ZYX rotation relative to the body (degrees; ``pitch_deg = -30`` looks 30 degrees down)."""

    offset_frd_m: tuple[float, float, float] = (0.0, 0.0, 0.0)
    yaw_deg: float = 0.0
    pitch_deg: float = 0.0
    roll_deg: float = 0.0

    def r_body_from_optical(self) -> FloatArray:
        """The mount's rotation camera optical -> body FRD (3x3, read-only: shared per angles)."""
        return _r_body_from_optical(self.yaw_deg, self.pitch_deg, self.roll_deg)


@lru_cache(maxsize=16)
def _r_body_from_optical(yaw_deg: float, pitch_deg: float, roll_deg: float) -> FloatArray:
    r: FloatArray = rotation_from_euler_deg(yaw_deg, pitch_deg, roll_deg) @ R_BODY_FROM_OPTICAL_LEVEL
    r.setflags(write=False)
    return r


@dataclass(frozen=True)
class Pose:
    """Vehicle pose in local NED: position (metres) and ``r_ned_from_body`` (3x3)."""

    position_ned_m: tuple[float, float, float]
    r_ned_from_body: FloatArray

    @classmethod
    def from_euler_deg(
        cls,
        position_ned_m: Sequence[float] | npt.NDArray[np.float64],
        yaw_deg: float,
        pitch_deg: float = 0.0,
        roll_deg: float = 0.0,
    ) -> Pose:
        n, e, d = (float(v) for v in position_ned_m)
        return cls((n, e, d), rotation_from_euler_deg(yaw_deg, pitch_deg, roll_deg))

    @classmethod
    def from_quaternion(
        cls,
        position_ned_m: Sequence[float] | npt.NDArray[np.float64],
        q_wxyz: Sequence[float] | npt.NDArray[np.float64],
    ) -> Pose:
        n, e, d = (float(v) for v in position_ned_m)
        return cls((n, e, d), rotation_from_quaternion(q_wxyz))

    @property
    def yaw_deg(self) -> float:
        return yaw_deg_from_rotation(self.r_ned_from_body)


def camera_to_ned(pose: Pose, mount: CameraMount) -> tuple[FloatArray, FloatArray]:
    """The rigid transform camera optical -> local NED for this pose: ``(r_ned_from_optical, t_ned_m)``
    with ``p_ned = r @ p_optical + t``."""
    position = np.asarray(pose.position_ned_m, dtype=np.float64)
    if not np.all(np.isfinite(position)):
        raise ValueError(f"vehicle position must be finite, got {pose.position_ned_m}")
    r = pose.r_ned_from_body @ mount.r_body_from_optical()
    t = position + pose.r_ned_from_body @ np.asarray(mount.offset_frd_m, dtype=np.float64)
    return r, t


def depth_to_ned(
    depth_m: npt.NDArray[np.floating],
    intr: Intrinsics,
    pose: Pose,
    mount: CameraMount,
    *,
    min_range_m: float = 0.1,
    max_range_m: float = 20.0,
) -> tuple[FloatArray, npt.NDArray[np.intp]]:
    """Depth image -> (N, 3) float64 local NED points and their flat pixel indices (see
    :func:`backproject`). The points are column-major in memory (a transposed (3, N) array), which is
    what :meth:`SemanticMap.integrate` reads fastest; the transform is fused per axis."""
    keep, z = _valid_pixels(depth_m, intr, min_range_m, max_range_m)
    r, t = camera_to_ned(pose, mount)
    rays = pixel_rays(intr)
    x = np.take(rays[0], keep) * z  # np.take: the fast gather (indexing takes numpy's general path)
    y = np.take(rays[1], keep) * z
    out = np.empty((3, keep.size), np.float64)
    for row in range(3):
        # float32 products (ample for < 100 m camera ranges), float64 once the position is added.
        np.add(x * np.float32(r[row, 0]) + y * np.float32(r[row, 1]) + z * np.float32(r[row, 2]), t[row], out=out[row])
    return out.T, keep
