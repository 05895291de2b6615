"""The Vehicle boundary: what the flight layer needs from an autopilot, whatever carries it.

Implementations: :mod:`flight_app.vehicle.mavsdk_vehicle` (PX4 over MAVLink via MAVSDK: a real
vehicle, PX4 SITL or ``flight-app sim-px4``) and :mod:`flight_app.sim.kinematic` (in process, for
simulation and evaluation in virtual time); :func:`flight_app.testing.vehicle.check_vehicle` is the
contract both are checked against. Commands return a :class:`CommandResult` instead of
raising for the expected failures (denied, timed out): a timed-out command may still have happened,
so callers reconcile with ``state()``.
"""

from __future__ import annotations

import unicodedata
from dataclasses import dataclass
from typing import Protocol

from flight_app.errors import FlightAppError
from flight_app.vehicle.setpoint import ApprovedSetpoint
from flight_app.vehicle.state import VehicleState

#: The longest ground-station message: three 50-character STATUSTEXT chunks, which MAVSDK sends with
#: MAVLink's ``id`` / ``chunk_seq`` and QGroundControl shows as one line.
STATUS_TEXT_MAX_CHARS = 150


def gcs_text(text: str, max_chars: int = STATUS_TEXT_MAX_CHARS) -> str:
    """``text`` as a ground station shows it well: one line of ASCII (accents dropped: a chunk
    boundary must not split a UTF-8 character), at most ``max_chars``, cut at a word with "..."."""
    plain = unicodedata.normalize("NFKD", text).encode("ascii", "ignore").decode()
    line = " ".join(plain.split())
    if len(line) <= max_chars:
        return line
    cut = line[: max_chars - 3]
    space = cut.rfind(" ")
    if space > max_chars // 2:
        cut = cut[:space]
    return cut.rstrip(" ,;:.") + "..."


class VehicleError(FlightAppError):
    """The vehicle cannot be used at all (no link, not a PX4, ...)."""


@dataclass(frozen=True)
class CommandResult:
    ok: bool
    command: str
    detail: str = ""
    timed_out: bool = False

    def __str__(self) -> str:
        return f"{self.command}: {'ok' if self.ok else 'FAILED'}{' - ' + self.detail if self.detail else ''}"


@dataclass(frozen=True)
class FenceCircle:
    lat_deg: float
    lon_deg: float
    radius_m: float


@dataclass(frozen=True)
class Px4Fence:
    """Inclusion fences as PX4 stores them (the mission protocol's fence plan)."""

    polygons: tuple[tuple[tuple[float, float], ...], ...] = ()  # each: (lat, lon) vertices
    circles: tuple[FenceCircle, ...] = ()

    def same_as(self, other: Px4Fence, tol_deg: float = 1e-7, tol_m: float = 0.01) -> bool:
        if len(self.polygons) != len(other.polygons) or len(self.circles) != len(other.circles):
            return False
        for a, b in zip(self.polygons, other.polygons, strict=True):
            if len(a) != len(b) or any(
                abs(p[0] - q[0]) > tol_deg or abs(p[1] - q[1]) > tol_deg for p, q in zip(a, b, strict=True)
            ):
                return False
        return all(
            abs(a.lat_deg - b.lat_deg) <= tol_deg
            and abs(a.lon_deg - b.lon_deg) <= tol_deg
            and abs(a.radius_m - b.radius_m) <= tol_m
            for a, b in zip(self.circles, other.circles, strict=True)
        )


class Vehicle(Protocol):
    """An autopilot. ``state()`` never awaits; every other call has a deadline."""

    def state(self) -> VehicleState: ...

    async def arm(self) -> CommandResult:
        """Arm; a refusal carries PX4's own reasons."""
        ...

    async def arming_check(self) -> tuple[bool | None, list[str]]:
        """PX4's health and arming check for the current mode: (can arm, problems in PX4's words);
        (None, []) when the autopilot gives no report."""
        ...

    async def disarm(self) -> CommandResult: ...

    async def takeoff(self, altitude_m: float) -> CommandResult: ...

    async def land(self) -> CommandResult: ...

    async def return_to_launch(self) -> CommandResult: ...

    async def hold(self) -> CommandResult: ...

    async def start_offboard(self, hold: ApprovedSetpoint) -> CommandResult:
        """Stream ``hold`` for >= 1 s, switch to offboard and confirm the mode from telemetry."""
        ...

    async def send(self, setpoint: ApprovedSetpoint) -> None:
        """Send one offboard position setpoint (only gate-approved setpoints are accepted)."""
        ...

    async def get_param(self, name: str, kind: type[int] | type[float]) -> int | float: ...

    async def set_param(self, name: str, value: int | float) -> CommandResult: ...

    async def upload_geofence(self, fence: Px4Fence) -> CommandResult: ...

    async def download_geofence(self) -> Px4Fence: ...

    async def status_text(self, text: str, severity: str = "info") -> None:
        """Tell the ground station (STATUSTEXT); never raises."""
        ...
