"""The simulated camera: renders the built-in world from the vehicle's pose, as a FrameSource.

Rendering runs in a worker thread (never on the event loop). Each frame carries the pose it was
rendered from, or with a :class:`PoseError` that pose as a drifting state estimate reports it, and
the simulator's ground truth (instance ids and their captions) for the ground-truth perceptor.
"""

from __future__ import annotations

import asyncio
import functools
from collections.abc import Callable

import numpy as np
import numpy.typing as npt

from flight_app.clock import Clock, RealClock
from flight_app.mapping.geometry import CameraMount, Intrinsics, Pose, rotation_from_euler_deg
from flight_app.sim.world import DepthNoise, World, render
from flight_app.sources.frames import Frame, SourceTimeout, depth_from_mm, depth_to_mm
from flight_app.threads import run_sync


def d435_like_intrinsics(width_px: int = 640, height_px: int = 480) -> Intrinsics:
    """A pinhole with the D435 colour stream's field of view (69 x 42 degrees)."""
    fx = width_px / (2 * np.tan(np.radians(69.0) / 2))
    return Intrinsics(width_px, height_px, fx, fx, width_px / 2, height_px / 2)


@functools.lru_cache(maxsize=4)
def _grey(height_px: int, width_px: int) -> npt.NDArray[np.uint8]:
    """The image of a camera whose colour stream is off: flat grey, shared, read-only."""
    image = np.full((height_px, width_px, 3), 128, np.uint8)
    image.flags.writeable = False
    return image


class PoseError:
    """The error of a GPS-fed state estimate: a horizontal position offset (``position_sigma_m`` per
    axis) and a heading offset (``yaw_sigma_deg``), each a first-order Gauss-Markov process
    (exponentially correlated over ``*_tau_s``: it drifts slowly, as GNSS error does, rather than
    jumping frame to frame), started from its stationary distribution. ``apply`` gives the pose an
    estimator would report for the true one at ``t_s``."""

    def __init__(
        self,
        position_sigma_m: float,
        yaw_sigma_deg: float,
        *,
        position_tau_s: float = 120.0,
        yaw_tau_s: float = 60.0,
        seed: int = 0,
    ) -> None:
        self.sigma = np.array([position_sigma_m, position_sigma_m, yaw_sigma_deg])
        self.tau = np.array([position_tau_s, position_tau_s, yaw_tau_s])
        self._rng = np.random.default_rng(seed + 7919)
        self._state = self.sigma * self._rng.standard_normal(3)
        self._t: float | None = None

    def apply(self, pose: Pose, t_s: float) -> Pose:
        if self._t is not None and t_s > self._t:
            a = np.exp(-(t_s - self._t) / self.tau)
            self._state = a * self._state + self.sigma * np.sqrt(1.0 - a * a) * self._rng.standard_normal(3)
        self._t = t_s if self._t is None else max(self._t, t_s)
        dn, de, dyaw = (float(v) for v in self._state)
        n, e, d = pose.position_ned_m
        r = rotation_from_euler_deg(dyaw, 0.0, 0.0) @ pose.r_ned_from_body  # a turn about down
        return Pose((n + dn, e + de, d), r)

    @property
    def offset(self) -> tuple[float, float, float]:
        """The current (north m, east m, yaw degrees) error."""
        dn, de, dyaw = (float(v) for v in self._state)
        return (dn, de, dyaw)


class SimCamera:
    """Renders ``world`` at ``fps`` from ``pose_now()`` (None while the pose is unknown); frames are
    stamped and paced with ``clock``. Without ``colour`` (nothing reads it: the ground-truth
    perceptor works on instances, and no recording) the colour stream is off, as a RealSense's can
    be: frames carry one flat grey image and the renderer skips the colour pass. With
    ``pose_error`` a frame carries the pose as a drifting estimate reports it (the image is drawn
    from the true one)."""

    def __init__(
        self,
        world: World,
        pose_now: Callable[[], Pose | None],
        *,
        intrinsics: Intrinsics | None = None,
        mount: CameraMount | None = None,
        fps: float = 5.0,
        noise: DepthNoise | None = None,
        timeout_s: float = 1.0,
        seed: int = 0,
        clock: Clock | None = None,
        colour: bool = True,
        pose_error: PoseError | None = None,
    ) -> None:
        self.clock = clock or RealClock()
        self.pose_error = pose_error
        self.colour = colour
        self.world = world
        self.pose_now = pose_now
        self.intrinsics = intrinsics or d435_like_intrinsics()
        self.mount = mount or CameraMount(pitch_deg=-30.0)
        self.period_s = 1.0 / fps
        self.noise = noise
        self.timeout_s = timeout_s
        self._rng = np.random.default_rng(seed)
        self._seq = 0
        self._next_t = 0.0

    async def __aenter__(self) -> SimCamera:
        return self

    async def __aexit__(self, *exc: object) -> None:
        return None

    def render_now(self, pose: Pose) -> Frame:
        """One frame from ``pose`` (synchronous; the worker-thread body of ``read``), stamped when the
        render is done: the simulated camera delivers a frame the instant it is taken, and the time
        this machine needs to draw it is the simulator's, not a camera latency the app should see (a
        RealSense's own delivery latency is not simulated). The pose is the one it was drawn from."""
        out = render(self.world, pose, self.mount, self.intrinsics, noise=self.noise, rng=self._rng, colour=self.colour)
        t = self.clock.monotonic()
        self._seq += 1
        depth = depth_from_mm(depth_to_mm(out.depth_m))  # what a z16 stream delivers: whole millimetres
        rgb = out.rgb if out.rgb is not None else _grey(self.intrinsics.height, self.intrinsics.width)
        reported = pose if self.pose_error is None else self.pose_error.apply(pose, t)
        return Frame(self._seq, t, rgb, depth, self.intrinsics, reported, out.instance, self.world.captions)

    async def read(self) -> Frame:
        now = self.clock.monotonic()
        if self._next_t > now:
            await asyncio.sleep(self._next_t - now)
        self._next_t = max(now, self._next_t) + self.period_s
        deadline = self.clock.monotonic() + self.timeout_s
        pose = self.pose_now()
        while pose is None:
            if self.clock.monotonic() > deadline:
                raise SourceTimeout(f"no vehicle pose for {self.timeout_s:g} s: cannot render")
            await asyncio.sleep(0.02)
            pose = self.pose_now()
        return await run_sync(self.render_now, pose)
