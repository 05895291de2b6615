"""The simulated camera: renders the built-in world from the vehicle's pose, as a FrameSource.

Rendering runs in a worker thread (never on the event loop). Each frame carries the pose it was
rendered from and the simulator's ground truth (instance ids and their captions) for the
ground-truth perceptor.
"""

from __future__ import annotations

import asyncio
import functools
from collections.abc import Callable

import numpy as np
import numpy.typing as npt

from flight_app.clock import Clock, RealClock
from flight_app.mapping.geometry import CameraMount, Intrinsics, Pose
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


class SimCamera:
    """Renders ``world`` at ``fps`` from ``pose_now()`` (None while the pose is unknown); frames are
    stamped and paced with ``clock``. Without ``colour`` (nothing reads it: the ground-truth
    perceptor works on instances, and no recording) the colour stream is off, as a RealSense's can
    be: frames carry one flat grey image and the renderer skips the colour pass."""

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
    ) -> None:
        self.clock = clock or RealClock()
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
        return Frame(self._seq, t, rgb, depth, self.intrinsics, pose, out.instance, self.world.captions)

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
