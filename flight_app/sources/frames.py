"""Frames and where they come from: one interface for the RealSense, recordings and the simulator.

A :class:`Frame` carries a sequence number, the host monotonic time of capture, RGB (uint8 HxWx3),
depth in metres (float32 HxW, 0 = no return), the intrinsics, and the vehicle pose at that time. The
pose comes from a :class:`PoseHistory` of telemetry samples: interpolated between samples (position
linearly, attitude by slerp) and refused (None) when no sample lies within ``max_age_s`` of the
frame's time; such a frame is dropped and counted, never mapped with a wrong pose.
"""

from __future__ import annotations

import bisect
import math
from collections import deque
from dataclasses import dataclass, field
from typing import Protocol

import numpy as np
import numpy.typing as npt

from flight_app.errors import FlightAppError
from flight_app.mapping.geometry import Intrinsics, Pose


def depth_to_mm(depth_m: npt.NDArray[np.floating]) -> npt.NDArray[np.uint16]:
    """Metres -> uint16 millimetres (a RealSense z16 image); NaN / out of range -> 0."""
    mm = np.asarray(depth_m, np.float64) * 1000.0
    mm[~np.isfinite(mm)] = 0.0  # one pass, where nan_to_num takes three
    np.rint(mm, out=mm)
    np.maximum(mm, 0.0, out=mm)
    np.minimum(mm, 65535.0, out=mm)
    return mm.astype(np.uint16)


def depth_from_mm(depth_mm: npt.NDArray[np.integer]) -> npt.NDArray[np.float32]:
    """uint16 millimetres -> float32 metres (the one conversion used live and in replay)."""
    out: npt.NDArray[np.float32] = np.asarray(depth_mm).astype(np.float32)
    out *= np.float32(0.001)
    return out


class EndOfStream(FlightAppError):
    """A recording has no more frames."""


class SourceTimeout(FlightAppError):
    """No frame arrived within the source's deadline (camera stalled or unplugged)."""


@dataclass(frozen=True)
class Frame:
    seq: int
    t_s: float  # host monotonic seconds at capture
    rgb: npt.NDArray[np.uint8]
    depth_m: npt.NDArray[np.float32]
    intrinsics: Intrinsics
    pose: Pose | None = None
    #: Ground truth from the simulator (instance id per pixel) and the captions of those instances.
    instance: npt.NDArray[np.int32] | None = None
    captions: dict[int, str] = field(default_factory=dict)

    def __post_init__(self) -> None:
        h, w = self.intrinsics.height, self.intrinsics.width
        if self.rgb.shape != (h, w, 3) or self.rgb.dtype != np.uint8:
            raise ValueError(f"rgb must be uint8 {h}x{w}x3, got {self.rgb.dtype} {self.rgb.shape}")
        if self.depth_m.shape != (h, w) or self.depth_m.dtype != np.float32:
            raise ValueError(f"depth_m must be float32 {h}x{w}, got {self.depth_m.dtype} {self.depth_m.shape}")


class FrameSource(Protocol):
    """``async with source: frame = await source.read()``. ``read`` raises EndOfStream at the end of a
    recording and SourceTimeout when the camera delivers nothing in time."""

    async def __aenter__(self) -> FrameSource: ...

    async def __aexit__(self, *exc: object) -> None: ...

    async def read(self) -> Frame: ...


def _slerp(q0: npt.NDArray[np.float64], q1: npt.NDArray[np.float64], t: float) -> npt.NDArray[np.float64]:
    dot = float(np.dot(q0, q1))
    if dot < 0.0:  # take the short way round
        q1, dot = -q1, -dot
    if dot > 0.9995:
        q: npt.NDArray[np.float64] = q0 + t * (q1 - q0)
        return q / float(np.linalg.norm(q))
    theta = math.acos(dot)
    s = math.sin(theta)
    out: npt.NDArray[np.float64] = (math.sin((1 - t) * theta) * q0 + math.sin(t * theta) * q1) / s
    return out


class PoseHistory:
    """Recent vehicle poses (host monotonic time, NED position, body->NED quaternion w, x, y, z).

    Poses are kept as given (telemetry adds one every 50 ms) and turned into arrays only for the
    two a frame's :meth:`pose_at` reads."""

    def __init__(self, max_age_s: float = 0.1, capacity: int = 2000) -> None:
        self.max_age_s = max_age_s
        self._t: deque[float] = deque(maxlen=capacity)
        self._p: deque[tuple[float, float, float]] = deque(maxlen=capacity)
        self._q: deque[tuple[float, float, float, float]] = deque(maxlen=capacity)
        self.dropped = 0

    def add(
        self, t_s: float, position_ned_m: tuple[float, float, float], q_wxyz: tuple[float, float, float, float]
    ) -> None:
        if self._t and t_s <= self._t[-1]:
            return  # out of order or duplicate: keep the history monotonic
        self._t.append(t_s)
        self._p.append(position_ned_m)
        self._q.append(q_wxyz)

    def _sample(self, k: int) -> tuple[npt.NDArray[np.float64], npt.NDArray[np.float64]]:
        q = np.asarray(self._q[k], np.float64)
        return np.asarray(self._p[k], np.float64), q / np.linalg.norm(q)

    def pose_at(self, t_s: float) -> Pose | None:
        """The pose at ``t_s``, or None (counted in ``dropped``) when it cannot be known well enough."""
        if not self._t:
            self.dropped += 1
            return None
        times = list(self._t)
        k = bisect.bisect_left(times, t_s)
        if k < len(times) and times[k] == t_s:
            return Pose.from_quaternion(*self._sample(k))
        if 0 < k < len(times):
            t0, t1 = times[k - 1], times[k]
            if min(t_s - t0, t1 - t_s) <= self.max_age_s:
                a = (t_s - t0) / (t1 - t0)
                (p0, q0), (p1, q1) = self._sample(k - 1), self._sample(k)
                return Pose.from_quaternion(p0 + a * (p1 - p0), _slerp(q0, q1, a))
        elif k == len(times) and t_s - times[-1] <= self.max_age_s:
            return Pose.from_quaternion(*self._sample(-1))  # newest sample, recent enough
        self.dropped += 1
        return None
