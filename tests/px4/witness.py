"""An independent witness of a PX4 flight: a pymavlink listener on PX4's GCS link (what
QGroundControl sees) that records the truth the assertions are made from, never the app's own
report: the largest horizontal distance from the latest HOME_POSITION, the highest altitude above
it, modes, arming and PX4's STATUSTEXT. It also plays the ground station: a 1 Hz MAV_TYPE_GCS
heartbeat (sysid 255) to PX4's payload link, which PX4's "connection to the GCS" checks need once
NAV_DLL_ACT is set, without touching the API link the app uses.
"""

from __future__ import annotations

import math
import threading
import time
from dataclasses import dataclass, field

from pymavlink import mavutil
from pymavlink.dialects.v20 import common as mavlink

from tests.px4.sitl import GCS_PORT, PAYLOAD_PORT

# PX4 custom mode -> name (main << 16 | sub << 24), as the app names them.
_MAIN = {1: "MANUAL", 2: "ALTCTL", 3: "POSCTL", 5: "ACRO", 6: "OFFBOARD", 7: "STABILIZED"}
_AUTO = {1: "READY", 2: "TAKEOFF", 3: "HOLD", 4: "MISSION", 5: "RETURN", 6: "LAND"}


def mode_name(custom_mode: int) -> str:
    main, sub = (custom_mode >> 16) & 0xFF, (custom_mode >> 24) & 0xFF
    return _AUTO.get(sub, "AUTO") if main == 4 else _MAIN.get(main, f"MODE{main}")


@dataclass
class Observed:
    max_distance_from_home_m: float = 0.0
    max_altitude_m: float = -math.inf  # above the home position at the time
    position_ned_m: tuple[float, float, float] | None = None
    home_ned_m: tuple[float, float, float] | None = None
    armed: bool = False
    mode: str = ""
    modes: list[str] = field(default_factory=list)  # every change, in order
    arm_changes: list[bool] = field(default_factory=list)
    status_texts: list[str] = field(default_factory=list)
    setpoint_sources: set[int] = field(default_factory=set)


class Witness:
    """``with Witness() as w: ... w.seen.max_distance_from_home_m``; ``gcs=False`` for no heartbeat."""

    def __init__(self, *, gcs: bool = True) -> None:
        self.seen = Observed()
        self._lock = threading.Lock()
        self._conn = mavutil.mavlink_connection(
            f"udpin:127.0.0.1:{GCS_PORT}", source_system=255, source_component=190, dialect="common"
        )
        self._hb = mavutil.mavlink_connection(
            f"udpout:127.0.0.1:{PAYLOAD_PORT}", source_system=255, source_component=190, dialect="common"
        )
        self._gcs = gcs
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, name="px4-witness", daemon=True)

    def __enter__(self) -> Witness:
        self._thread.start()
        return self

    def __exit__(self, *exc: object) -> None:
        self._stop.set()
        self._thread.join(timeout=3.0)
        self._conn.close()
        self._hb.close()

    def snapshot(self) -> Observed:
        with self._lock:
            return Observed(**{k: (list(v) if isinstance(v, list) else v) for k, v in vars(self.seen).items()})

    def reset_extremes(self) -> None:
        with self._lock:
            self.seen.max_distance_from_home_m = 0.0
            self.seen.max_altitude_m = -math.inf

    def wait_for(self, predicate, timeout_s: float) -> bool:
        deadline = time.monotonic() + timeout_s
        while time.monotonic() < deadline:
            if predicate(self.snapshot()):
                return True
            time.sleep(0.1)
        return False

    def _run(self) -> None:
        next_hb = 0.0
        while not self._stop.is_set():
            now = time.monotonic()
            if self._gcs and now >= next_hb:
                self._hb.mav.heartbeat_send(mavlink.MAV_TYPE_GCS, mavlink.MAV_AUTOPILOT_INVALID, 0, 0, 0)
                next_hb = now + 1.0
            msg = self._conn.recv_match(blocking=True, timeout=0.2)
            if msg is not None:
                with self._lock:
                    self._on(msg)

    def _on(self, msg) -> None:
        s = self.seen
        kind = msg.get_type()
        if kind == "HEARTBEAT" and msg.get_srcComponent() == 1 and msg.type != mavlink.MAV_TYPE_GCS:
            armed = bool(msg.base_mode & mavlink.MAV_MODE_FLAG_SAFETY_ARMED)
            if armed != s.armed or not s.arm_changes:
                s.arm_changes.append(armed)
            s.armed = armed
            name = mode_name(msg.custom_mode)
            if name != s.mode:
                s.modes.append(name)
            s.mode = name
        elif kind == "HOME_POSITION":
            s.home_ned_m = (msg.x, msg.y, msg.z)
        elif kind == "LOCAL_POSITION_NED":
            s.position_ned_m = (msg.x, msg.y, msg.z)
            hx, hy, hz = s.home_ned_m or (0.0, 0.0, 0.0)
            s.max_distance_from_home_m = max(s.max_distance_from_home_m, math.hypot(msg.x - hx, msg.y - hy))
            s.max_altitude_m = max(s.max_altitude_m, hz - msg.z)
        elif kind == "STATUSTEXT":
            s.status_texts.append(msg.text)
