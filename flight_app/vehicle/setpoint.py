"""The one kind of setpoint that reaches the autopilot: a local NED position + yaw that passed the
safety gate. It lives at the vehicle boundary (the adapters accept nothing else); only the gate can
make one, because only the gate holds the minting key (claimed once, by ``safety.gate`` at import).
"""

from __future__ import annotations

import math

_KEY = object()
_claimed = False


def claim_minting_key() -> object:
    """The key :class:`ApprovedSetpoint` checks. The safety gate claims it at import; a second
    claim is refused, so nothing else can mint setpoints."""
    global _claimed  # noqa: PLW0603  (a one-shot latch is module state by nature)
    if _claimed:
        raise RuntimeError("the setpoint minting key is held by the safety gate")
    _claimed = True
    return _KEY


class ApprovedSetpoint:
    """A local NED position (metres) + yaw (degrees) setpoint that passed the gate. Immutable."""

    __slots__ = ("down_m", "east_m", "north_m", "yaw_deg")

    def __init__(self, token: object, north_m: float, east_m: float, down_m: float, yaw_deg: float) -> None:
        if token is not _KEY:
            raise TypeError("ApprovedSetpoint is created only by the safety gate")
        values = (north_m, east_m, down_m, yaw_deg)
        if not all(math.isfinite(v) for v in values):
            raise ValueError(f"non-finite setpoint {values}")
        self.north_m, self.east_m, self.down_m = float(north_m), float(east_m), float(down_m)
        self.yaw_deg = float(yaw_deg) % 360.0

    def __setattr__(self, name: str, value: object) -> None:
        if hasattr(self, "yaw_deg"):
            raise AttributeError("ApprovedSetpoint is immutable")
        object.__setattr__(self, name, value)

    @property
    def position(self) -> tuple[float, float, float]:
        return (self.north_m, self.east_m, self.down_m)

    def __repr__(self) -> str:
        return (
            f"ApprovedSetpoint(n={self.north_m:.2f}, e={self.east_m:.2f}, d={self.down_m:.2f}, yaw={self.yaw_deg:.1f})"
        )
