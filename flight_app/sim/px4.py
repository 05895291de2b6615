"""A simulated PX4 multicopter that speaks real MAVLink 2 over UDP (pymavlink), for tests and laptops.

It is what MAVSDK 4.x needs to accept it as PX4, with PX4-like behaviour:
arming only on the ground with a position, auto-disarm without take-off, take-off to
``MIS_TAKEOFF_ALT``, offboard only after > 1 s of setpoint stream, offboard loss after
``COM_OF_LOSS_T`` -> ``COM_OBL_RC_ACT``, geofence (uploaded polygons / circles and the ``GF_MAX_*``
cylinder) -> ``GF_ACTION``, return and land, battery drain, and position tracking with speed,
acceleration and yaw-rate limits. Faults are injected through :class:`SimPx4` methods.

It runs in its own thread at 50 Hz of wall-clock time (MAVSDK's timeouts are wall-clock) so the app's
event loop cannot starve it, and it is the only module that imports pymavlink.
"""

from __future__ import annotations

import contextlib
import math
import select
import socket
import struct
import threading
import time
from collections.abc import Mapping
from dataclasses import dataclass, field
from typing import Any

from pymavlink.dialects.v20 import common as mavlink

from flight_app.geo import latlon_to_ne, ne_to_latlon, point_in_polygon

# PX4 custom modes: main << 16 | sub << 24.
MAIN_MANUAL, MAIN_ALTCTL, MAIN_POSCTL, MAIN_AUTO, MAIN_ACRO, MAIN_OFFBOARD = 1, 2, 3, 4, 5, 6
SUB_READY, SUB_TAKEOFF, SUB_LOITER, SUB_MISSION, SUB_RTL, SUB_LAND = 1, 2, 3, 4, 5, 6
MODE_NAMES = {
    (MAIN_MANUAL, 0): "MANUAL",
    (MAIN_ALTCTL, 0): "ALTCTL",
    (MAIN_POSCTL, 0): "POSCTL",
    (MAIN_OFFBOARD, 0): "OFFBOARD",
    (MAIN_AUTO, SUB_READY): "READY",
    (MAIN_AUTO, SUB_TAKEOFF): "TAKEOFF",
    (MAIN_AUTO, SUB_LOITER): "HOLD",
    (MAIN_AUTO, SUB_MISSION): "MISSION",
    (MAIN_AUTO, SUB_RTL): "RETURN",
    (MAIN_AUTO, SUB_LAND): "LAND",
}

FLOAT = mavlink.MAV_PARAM_TYPE_REAL32
INT32 = mavlink.MAV_PARAM_TYPE_INT32

#: PX4's own defaults as PX4 1.18 SITL (SIH) starts with them, for every parameter the app reads or the
#: emulator uses (checked against a real PX4 1.18 SITL; its start-up script sets COM_LOW_BAT_ACT 3).
PX4_DEFAULT_PARAMS: dict[str, tuple[float, int]] = {
    "COM_OF_LOSS_T": (1.0, FLOAT),
    "COM_OBL_RC_ACT": (0, INT32),
    "NAV_DLL_ACT": (0, INT32),
    "COM_DL_LOSS_T": (10, INT32),
    "NAV_RCL_ACT": (2, INT32),
    "COM_LOW_BAT_ACT": (3, INT32),  # PX4 SITL's start-up script sets 3
    "COM_DISARM_PRFLT": (10.0, FLOAT),
    "COM_DISARM_LAND": (2.0, FLOAT),
    "GF_ACTION": (2, INT32),
    "GF_MAX_HOR_DIST": (0.0, FLOAT),
    "GF_MAX_VER_DIST": (0.0, FLOAT),
    "MPC_XY_VEL_MAX": (12.0, FLOAT),
    "MPC_XY_CRUISE": (5.0, FLOAT),
    "MPC_Z_VEL_MAX_UP": (3.0, FLOAT),
    "MPC_Z_VEL_MAX_DN": (1.5, FLOAT),
    "MPC_ACC_HOR": (3.0, FLOAT),
    "MPC_LAND_SPEED": (0.7, FLOAT),
    "MPC_YAWRAUTO_MAX": (60.0, FLOAT),
    "MPC_TKO_SPEED": (1.5, FLOAT),
    "MIS_TAKEOFF_ALT": (2.5, FLOAT),
    "RTL_RETURN_ALT": (30.0, FLOAT),
    "BAT_LOW_THR": (0.15, FLOAT),
    "BAT_CRIT_THR": (0.07, FLOAT),
    "BAT_EMERGEN_THR": (0.05, FLOAT),
}

_SENSORS = (
    mavlink.MAV_SYS_STATUS_SENSOR_3D_GYRO
    | mavlink.MAV_SYS_STATUS_SENSOR_3D_ACCEL
    | mavlink.MAV_SYS_STATUS_SENSOR_3D_MAG
    | mavlink.MAV_SYS_STATUS_SENSOR_ABSOLUTE_PRESSURE
    | mavlink.MAV_SYS_STATUS_SENSOR_GPS
    | mavlink.MAV_SYS_STATUS_PREARM_CHECK
)
_CAPABILITIES = (
    mavlink.MAV_PROTOCOL_CAPABILITY_MISSION_INT
    | mavlink.MAV_PROTOCOL_CAPABILITY_COMMAND_INT
    | mavlink.MAV_PROTOCOL_CAPABILITY_PARAM_ENCODE_BYTEWISE
    | mavlink.MAV_PROTOCOL_CAPABILITY_SET_POSITION_TARGET_LOCAL_NED
    | mavlink.MAV_PROTOCOL_CAPABILITY_MAVLINK2
    | mavlink.MAV_PROTOCOL_CAPABILITY_MISSION_FENCE
)
_FORCE_MAGIC = 21196
_TICK_S = 0.02


def _int_as_float(value: int) -> float:
    return float(struct.unpack("<f", struct.pack("<i", int(value)))[0])


def _float_as_int(value: float) -> int:
    return int(struct.unpack("<i", struct.pack("<f", float(value)))[0])


@dataclass
class FenceItem:
    """One mission item of the fence plan (mission_type 1), as uploaded."""

    command: int
    param1: float
    lat_deg: float
    lon_deg: float


@dataclass
class _State:
    armed: bool = False
    main: int = MAIN_AUTO
    sub: int = SUB_LOITER
    landed: bool = True
    landing: bool = False
    taking_off: bool = False
    pos: list[float] = field(default_factory=lambda: [0.0, 0.0, 0.0])  # NED m
    vel: list[float] = field(default_factory=lambda: [0.0, 0.0, 0.0])  # NED m/s
    yaw_rad: float = 0.0
    hold_pos: list[float] = field(default_factory=lambda: [0.0, 0.0, 0.0])
    armed_at: float = 0.0
    landed_at: float = 0.0
    battery_pct: float = 100.0
    gps_ok: bool = True
    sp_pos: tuple[float, float, float, float] | None = None  # n, e, d, yaw_rad
    sp_last: float = -math.inf
    sp_stream_start: float = math.inf
    rtl_phase: str = ""
    fence_breached: bool = False


class SimPx4:
    """The simulated autopilot. Use as a context manager or call :meth:`start` / :meth:`stop`.

    ``target`` is where MAVLink goes: ``udpout://HOST:PORT`` (like PX4 SITL, the default, sends to
    the app listening on ``udpin://0.0.0.0:14540``) or ``udpin://HOST:PORT`` (listen; reply to the
    first sender). ``params`` overrides PX4's defaults (values keep PX4's types). ``yaw_deg``: the
    heading it stands at on the ground when it starts (0 = north).
    """

    def __init__(
        self,
        target: str = "udpout://127.0.0.1:14540",
        *,
        home_lat_deg: float = 47.397742,
        home_lon_deg: float = 8.545594,
        home_alt_m: float = 488.0,
        params: Mapping[str, float] | None = None,
        battery_drain_pct_s: float = 0.02,
        sysid: int = 1,
        yaw_deg: float = 0.0,
    ) -> None:
        scheme, _, hostport = target.partition("://")
        host, _, port = hostport.rpartition(":")
        if scheme not in ("udpout", "udpin") or not port.isdigit():
            raise ValueError(f"target must be udpout://HOST:PORT or udpin://HOST:PORT, got {target!r}")
        self._listen = scheme == "udpin"
        self._addr: tuple[str, int] | None = None if self._listen else (host or "127.0.0.1", int(port))
        self._sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self._sock.bind((host or "0.0.0.0", int(port)) if self._listen else ("127.0.0.1", 0))
        self._sock.setblocking(False)
        self._mav = mavlink.MAVLink(None, srcSystem=sysid, srcComponent=mavlink.MAV_COMP_ID_AUTOPILOT1)
        self._mav.robust_parsing = True
        # The local frame's origin stays where PX4 started; home moves (PX4 re-sets it at arming and
        # where it lands), kept as a local NED point.
        self.origin = (home_lat_deg, home_lon_deg, home_alt_m)
        self.home_ned = [0.0, 0.0, 0.0]
        self.params: dict[str, tuple[float, int]] = dict(PX4_DEFAULT_PARAMS)
        for name, value in (params or {}).items():
            if name not in self.params:
                raise ValueError(f"unknown PX4 parameter {name!r}; the simulated PX4 has {', '.join(self.params)}")
            kind = self.params[name][1]
            self.params[name] = (float(value) if kind == FLOAT else int(value), kind)
        self._drain = battery_drain_pct_s
        self._s = _State(yaw_rad=math.radians(yaw_deg % 360.0))
        self._lock = threading.RLock()
        self._thread: threading.Thread | None = None
        self._running = False
        self._t0 = time.monotonic()
        self._next: dict[str, float] = {}
        self._fence: list[FenceItem] = []
        self._fence_upload: tuple[int, list[FenceItem], tuple[int, int]] | None = None
        self._gcs: tuple[int, int] = (0, 0)
        self._gcs_heartbeat_t = -math.inf  # the last HEARTBEAT of type GCS (QGroundControl), monotonic
        self._gcs_lost_reported = False
        self._said_denial: str | None = None  # the arming denial last reported as STATUSTEXT
        self._user_mode: tuple[int, int] = (MAIN_AUTO, SUB_LOITER)
        self._breach_hold_until: float | None = None  # PX4 holds 5 s at a fence breach, then acts
        # Faults
        self.freeze_telemetry = False
        self.link_down = False
        self.refuse_offboard = False
        self.rc_present = False
        self.wind_ne_mps = (0.0, 0.0)
        self.denied_commands: set[int] = set()
        # Observations for tests
        self.status_log: list[str] = []
        # The autopilot's own record (a witness that does not ask the app): farthest from the local
        # origin (m, horizontal), highest above it (m), how often it armed.
        self.max_distance_m = 0.0
        self.max_altitude_m = 0.0
        self.times_armed = 0
        self.received_status_text: list[str] = []
        self._status_parts: dict[int, list[str]] = {}  # STATUSTEXT chunks by id, until the last
        self.setpoints_received = 0

    # ------------------------------------------------------------------ lifecycle
    def start(self) -> SimPx4:
        self._running = True
        self._thread = threading.Thread(target=self._run, name="sim-px4", daemon=True)
        self._thread.start()
        return self

    def stop(self) -> None:
        self._running = False
        if self._thread is not None:
            self._thread.join(timeout=2.0)
        self._sock.close()

    def __enter__(self) -> SimPx4:
        return self.start()

    def __exit__(self, *exc: object) -> None:
        self.stop()

    @property
    def port(self) -> int:
        return int(self._sock.getsockname()[1])

    # ------------------------------------------------------------------ faults (thread-safe)
    def set_battery(self, pct: float) -> None:
        with self._lock:
            self._s.battery_pct = pct

    def set_gps(self, ok: bool) -> None:
        with self._lock:
            self._s.gps_ok = ok

    def pilot_switch_mode(self, name: str = "POSCTL") -> None:
        """What a pilot's RC mode switch does: RC present, the mode changes, the app is overridden."""
        main, sub = next(k for k, v in MODE_NAMES.items() if v == name)
        with self._lock:
            self.rc_present = True
            self._set_mode(main, sub, "pilot")
            self._user_mode = (main, sub)

    def start_in_air(self, altitude_m: float = 5.0) -> None:
        """As if the app restarted mid-flight: armed, hovering in Hold at ``altitude_m``."""
        with self._lock:
            s = self._s
            s.armed, s.landed, s.taking_off, s.armed_at = True, False, False, time.monotonic()
            s.pos = [0.0, 0.0, -altitude_m]
            s.main, s.sub, s.hold_pos = MAIN_AUTO, SUB_LOITER, list(s.pos)

    # ------------------------------------------------------------------ observations (thread-safe)
    def snapshot(self) -> dict[str, Any]:
        with self._lock:
            s = self._s
            return {
                "armed": s.armed,
                "mode": self.mode_name,
                "landed": s.landed,
                "position_ned": tuple(s.pos),
                "yaw_deg": math.degrees(s.yaw_rad) % 360.0,
                "altitude_m": -s.pos[2],
                "battery_pct": s.battery_pct,
                "fence_breached": s.fence_breached,
                "setpoint_ned": s.sp_pos[:3] if s.sp_pos is not None else None,
            }

    @property
    def mode_name(self) -> str:
        return MODE_NAMES.get((self._s.main, self._s.sub if self._s.main == MAIN_AUTO else 0), "UNKNOWN")

    @property
    def fence(self) -> list[FenceItem]:
        with self._lock:
            return list(self._fence)

    # ------------------------------------------------------------------ loop
    def _run(self) -> None:
        last = time.monotonic()
        while self._running:
            now = time.monotonic()
            try:
                ready, _, _ = select.select([self._sock], [], [], max(0.0, _TICK_S - (now - last)))
            except (OSError, ValueError):
                return
            if ready:
                self._receive()
            now = time.monotonic()
            if now - last >= _TICK_S:
                with self._lock:
                    self._step(now, now - last)
                    self._stream(now)
                last = now

    def _send(self, msg: Any) -> None:
        if self.link_down or self._addr is None:
            return
        with contextlib.suppress(OSError):
            self._sock.sendto(msg.pack(self._mav), self._addr)

    def _receive(self) -> None:
        while True:
            try:
                data, addr = self._sock.recvfrom(65535)
            except (BlockingIOError, OSError):
                return
            if self.link_down:
                continue
            if self._listen and self._addr is None:
                self._addr = addr
            try:
                msgs = self._mav.parse_buffer(data) or []
            except mavlink.MAVError:
                continue
            with self._lock:
                for msg in msgs:
                    try:
                        self._handle(msg, time.monotonic())
                    except (ValueError, TypeError, KeyError, IndexError, OverflowError) as exc:
                        # A malformed message must not stop the autopilot; note it like PX4's log would.
                        self.status_log.append(f"dropped {msg.get_type()}: {exc}")

    def _due(self, name: str, now: float, rate_hz: float) -> bool:
        if now >= self._next.get(name, 0.0):
            self._next[name] = now + 1.0 / rate_hz
            return True
        return False

    def _boot_ms(self, now: float) -> int:
        return int((now - self._t0) * 1000) & 0xFFFFFFFF

    # ------------------------------------------------------------------ outgoing streams
    def _stream(self, now: float) -> None:
        s = self._s
        if self._due("heartbeat", now, 1.0):
            base = mavlink.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED | (mavlink.MAV_MODE_FLAG_SAFETY_ARMED if s.armed else 0)
            custom = (s.main << 16) | ((s.sub if s.main == MAIN_AUTO else 0) << 24)
            status = mavlink.MAV_STATE_ACTIVE if s.armed else mavlink.MAV_STATE_STANDBY
            self._send(
                self._mav.heartbeat_encode(mavlink.MAV_TYPE_QUADROTOR, mavlink.MAV_AUTOPILOT_PX4, base, custom, status)
            )
        if self.freeze_telemetry:
            return
        if self._due("sys_status", now, 2.0):
            present = _SENSORS | (mavlink.MAV_SYS_STATUS_SENSOR_RC_RECEIVER if self.rc_present else 0)
            health = present if s.gps_ok else present & ~mavlink.MAV_SYS_STATUS_SENSOR_GPS
            # PX4 clears the pre-arm bit whenever it would deny arming, and says why (once).
            denial = self._arming_denial(now) if s.landed and not s.armed else None
            if denial is not None:
                health &= ~mavlink.MAV_SYS_STATUS_PREARM_CHECK
                if denial != self._said_denial:
                    self._status(f"Preflight Fail: {denial}", mavlink.MAV_SEVERITY_CRITICAL)
            self._said_denial = denial
            volt = int((14.0 + 2.8 * s.battery_pct / 100.0) * 1000)
            self._send(
                self._mav.sys_status_encode(
                    present, present, health, 300, volt, 1000, int(s.battery_pct), 0, 0, 0, 0, 0, 0
                )
            )
        if self._due("ext", now, 5.0):
            if s.landed:
                landed_state = mavlink.MAV_LANDED_STATE_ON_GROUND
            elif s.taking_off:
                landed_state = mavlink.MAV_LANDED_STATE_TAKEOFF
            elif s.landing:
                landed_state = mavlink.MAV_LANDED_STATE_LANDING
            else:
                landed_state = mavlink.MAV_LANDED_STATE_IN_AIR
            self._send(self._mav.extended_sys_state_encode(mavlink.MAV_VTOL_STATE_MC, landed_state))
        if self._due("pos", now, 30.0) and s.gps_ok:
            t = self._boot_ms(now)
            n, e, d = s.pos
            self._send(self._mav.local_position_ned_encode(t, n, e, d, *s.vel))
            lat, lon = ne_to_latlon(n, e, self.origin[0], self.origin[1])
            hdg = int(math.degrees(s.yaw_rad) % 360.0 * 100)
            self._send(
                self._mav.global_position_int_encode(
                    t,
                    int(lat * 1e7),
                    int(lon * 1e7),
                    int((self.origin[2] - d) * 1000),
                    int(-d * 1000),
                    int(s.vel[0] * 100),
                    int(s.vel[1] * 100),
                    int(s.vel[2] * 100),
                    hdg,
                )
            )
        if self._due("att", now, 30.0):
            t = self._boot_ms(now)
            y = s.yaw_rad
            self._send(self._mav.attitude_encode(t, 0.0, 0.0, math.atan2(math.sin(y), math.cos(y)), 0.0, 0.0, 0.0))
            self._send(
                self._mav.attitude_quaternion_encode(t, math.cos(y / 2), 0.0, 0.0, math.sin(y / 2), 0.0, 0.0, 0.0)
            )
        if self._due("gps", now, 2.0):
            lat, lon = ne_to_latlon(s.pos[0], s.pos[1], self.origin[0], self.origin[1])
            fix, sats = (3, 14) if s.gps_ok else (0, 0)
            self._send(
                self._mav.gps_raw_int_encode(
                    int(now * 1e6),
                    fix,
                    int(lat * 1e7),
                    int(lon * 1e7),
                    int((self.origin[2] - s.pos[2]) * 1000),
                    80,
                    120,
                    0,
                    0,
                    sats,
                )
            )
        if self._due("battery", now, 1.0):
            cell = int((3.5 + 0.7 * s.battery_pct / 100.0) * 1000)
            volts = [cell] * 4 + [65535] * 6
            self._send(self._mav.battery_status_encode(0, 0, 0, 2500, volts, 1000, -1, -1, int(s.battery_pct)))
        if self._due("home", now, 0.5):
            self._send_home()
        if self.rc_present and self._due("rc", now, 2.0):
            self._send(self._mav.rc_channels_encode(self._boot_ms(now), 8, *([1500] * 8), *([0] * 10), 200))

    @property
    def home(self) -> tuple[float, float, float]:
        """Home as lat, lon (deg) and altitude AMSL (m)."""
        hn, he, hd = self.home_ned
        lat, lon = ne_to_latlon(hn, he, self.origin[0], self.origin[1])
        return (lat, lon, self.origin[2] - hd)

    def _set_home_here(self) -> None:
        self.home_ned = [self._s.pos[0], self._s.pos[1], 0.0]

    def _send_home(self) -> None:
        lat, lon, alt = self.home
        hn, he, hd = self.home_ned
        self._send(
            self._mav.home_position_encode(
                int(lat * 1e7), int(lon * 1e7), int(alt * 1000), hn, he, hd, [1.0, 0.0, 0.0, 0.0], 0.0, 0.0, 0.0
            )
        )

    def _status(self, text: str, severity: int = mavlink.MAV_SEVERITY_INFO) -> None:
        self.status_log.append(text)
        self._send(self._mav.statustext_encode(severity, text.encode()[:50]))

    # ------------------------------------------------------------------ incoming
    def _handle(self, msg: Any, now: float) -> None:
        kind = msg.get_type()
        src = (msg.get_srcSystem(), msg.get_srcComponent())
        if kind == "HEARTBEAT":
            self._gcs = src
            if msg.type == mavlink.MAV_TYPE_GCS:  # a companion computer's heartbeat does not count
                self._gcs_heartbeat_t = now
        elif kind in ("COMMAND_LONG", "COMMAND_INT"):
            self._command(msg, src, now)
        elif kind == "SET_POSITION_TARGET_LOCAL_NED":
            self._setpoint(msg, now)
        elif kind == "PARAM_REQUEST_READ":
            name = msg.param_id if msg.param_index < 0 else list(self.params)[msg.param_index]
            self._send_param(name)
        elif kind == "PARAM_REQUEST_LIST":
            for name in self.params:
                self._send_param(name)
        elif kind == "PARAM_SET":
            name = msg.param_id
            if name in self.params:
                kind_ = self.params[name][1]
                value = _float_as_int(msg.param_value) if kind_ == INT32 else float(msg.param_value)
                self.params[name] = (value, kind_)
            self._send_param(name)
        elif kind == "MISSION_COUNT" and msg.mission_type == mavlink.MAV_MISSION_TYPE_FENCE:
            self._fence_upload = (msg.count, [], src)
            if msg.count == 0:
                self._finish_fence_upload(src)
            else:
                self._send(self._mav.mission_request_int_encode(*src, 0, mavlink.MAV_MISSION_TYPE_FENCE))
        elif kind == "MISSION_ITEM_INT" and msg.mission_type == mavlink.MAV_MISSION_TYPE_FENCE:
            self._fence_item(msg, src)
        elif kind == "MISSION_REQUEST_LIST" and msg.mission_type == mavlink.MAV_MISSION_TYPE_FENCE:
            self._send(self._mav.mission_count_encode(*src, len(self._fence), mavlink.MAV_MISSION_TYPE_FENCE))
        elif kind in ("MISSION_REQUEST_INT", "MISSION_REQUEST") and msg.mission_type == mavlink.MAV_MISSION_TYPE_FENCE:
            if 0 <= msg.seq < len(self._fence):
                item = self._fence[msg.seq]
                self._send(
                    self._mav.mission_item_int_encode(
                        *src,
                        msg.seq,
                        mavlink.MAV_FRAME_GLOBAL,
                        item.command,
                        0,
                        1,
                        item.param1,
                        0.0,
                        0.0,
                        0.0,
                        round(item.lat_deg * 1e7),
                        round(item.lon_deg * 1e7),
                        0.0,
                        mavlink.MAV_MISSION_TYPE_FENCE,
                    )
                )
        elif kind == "MISSION_CLEAR_ALL" and msg.mission_type == mavlink.MAV_MISSION_TYPE_FENCE:
            self._fence = []
            self._send(self._mav.mission_ack_encode(*src, mavlink.MAV_MISSION_ACCEPTED, mavlink.MAV_MISSION_TYPE_FENCE))
        elif kind == "STATUSTEXT":
            self._status_chunk(msg)

    def _status_chunk(self, msg: Any) -> None:
        """Join STATUSTEXT chunks as a ground station does: ``id`` 0 is a whole message; otherwise
        chunks with one ``id`` in ``chunk_seq`` order, ended by one shorter than 50 characters."""
        text, chunk_id = msg.text, getattr(msg, "id", 0)
        if not chunk_id:
            self.received_status_text.append(text)
            return
        parts = self._status_parts.setdefault(chunk_id, [])
        parts.append(text)
        if len(text.encode()) < 50:
            self.received_status_text.append("".join(self._status_parts.pop(chunk_id)))

    def _send_param(self, name: str) -> None:
        if name not in self.params:
            return  # PX4 stays silent for unknown names; the client times out
        value, kind = self.params[name]
        wire = _int_as_float(int(value)) if kind == INT32 else float(value)
        index = list(self.params).index(name)
        self._send(self._mav.param_value_encode(name.encode(), wire, kind, len(self.params), index))

    def _fence_item(self, msg: Any, src: tuple[int, int]) -> None:
        if self._fence_upload is None:
            return
        count, items, _ = self._fence_upload
        if msg.seq != len(items):
            return
        items.append(FenceItem(msg.command, msg.param1, msg.x / 1e7, msg.y / 1e7))
        if len(items) < count:
            self._send(self._mav.mission_request_int_encode(*src, len(items), mavlink.MAV_MISSION_TYPE_FENCE))
        else:
            self._finish_fence_upload(src)

    def _finish_fence_upload(self, src: tuple[int, int]) -> None:
        assert self._fence_upload is not None
        _, items, _ = self._fence_upload
        self._fence_upload = None
        # PX4 rejects a fence whose inclusion areas do not contain home.
        if items and not self._inside_fence_items(items, self.home_ned[0], self.home_ned[1]):
            self._status("Geofence invalid, doesn't contain Home position", mavlink.MAV_SEVERITY_WARNING)
            result = mavlink.MAV_MISSION_ERROR
        else:
            self._fence = items
            result = mavlink.MAV_MISSION_ACCEPTED
        self._send(self._mav.mission_ack_encode(*src, result, mavlink.MAV_MISSION_TYPE_FENCE))

    def _inside_fence_items(self, items: list[FenceItem], n: float, e: float) -> bool:
        inclusions = []
        k = 0
        while k < len(items):
            it = items[k]
            if it.command == mavlink.MAV_CMD_NAV_FENCE_POLYGON_VERTEX_INCLUSION:
                count = max(1, int(it.param1))
                poly = [latlon_to_ne(v.lat_deg, v.lon_deg, *self.origin[:2]) for v in items[k : k + count]]
                inclusions.append(point_in_polygon((n, e), poly))
                k += count
                continue
            if it.command == mavlink.MAV_CMD_NAV_FENCE_CIRCLE_INCLUSION:
                cn, ce = latlon_to_ne(it.lat_deg, it.lon_deg, *self.origin[:2])
                inclusions.append(math.hypot(n - cn, e - ce) <= it.param1)
            k += 1
        return not inclusions or any(inclusions)

    def _ack(self, command: int, result: int, src: tuple[int, int]) -> None:
        self._send(self._mav.command_ack_encode(command, result, 0, 0, src[0], src[1]))

    def _command(self, msg: Any, src: tuple[int, int], now: float) -> None:
        cmd = msg.command
        s = self._s
        if cmd in self.denied_commands:
            self._ack(cmd, mavlink.MAV_RESULT_DENIED, src)
            return
        ok, denied = mavlink.MAV_RESULT_ACCEPTED, mavlink.MAV_RESULT_DENIED
        if cmd == mavlink.MAV_CMD_COMPONENT_ARM_DISARM:
            force = math.isfinite(msg.param2) and round(msg.param2) == _FORCE_MAGIC
            if msg.param1 >= 0.5:
                denial = None if force else self._arming_denial(now)
                can = force or (s.landed and denial is None)
                if denial is not None:
                    self._status(
                        f"Arming denied: {denial}" if denial.startswith("Resolve") else f"Preflight Fail: {denial}",
                        mavlink.MAV_SEVERITY_CRITICAL,
                    )
                if can:
                    s.armed, s.armed_at = True, now
                    self.times_armed += 1
                    self._set_home_here()
                    self._status("Armed by external command")
                self._ack(cmd, ok if can else denied, src)
            else:
                can = force or s.landed
                if can:
                    self._disarm("external command")
                self._ack(cmd, ok if can else denied, src)
        elif cmd == mavlink.MAV_CMD_NAV_TAKEOFF:
            if not s.armed or not s.landed:
                self._ack(cmd, denied, src)
                return
            s.landed, s.taking_off = False, True
            self._set_mode(MAIN_AUTO, SUB_TAKEOFF, "command")
            self._ack(cmd, ok, src)
        elif cmd == mavlink.MAV_CMD_NAV_LAND:
            self._status("Landing at current position")
            self._set_mode(MAIN_AUTO, SUB_LAND, "command")
            self._ack(cmd, ok, src)
        elif cmd == mavlink.MAV_CMD_NAV_RETURN_TO_LAUNCH:
            self._set_mode(MAIN_AUTO, SUB_RTL, "command")
            self._ack(cmd, ok, src)
        elif cmd == mavlink.MAV_CMD_DO_SET_MODE:
            if not (math.isfinite(msg.param2) and math.isfinite(msg.param3)):
                self._ack(cmd, denied, src)
                return
            main, sub = int(msg.param2), int(msg.param3)
            if main == MAIN_OFFBOARD:
                streaming = now - s.sp_last < 0.5 and now - s.sp_stream_start > 1.0
                if self.refuse_offboard or not streaming:
                    self._ack(cmd, denied, src)
                    return
            if main == MAIN_AUTO and sub == SUB_TAKEOFF and (not s.armed or not s.landed):
                self._ack(cmd, denied, src)
                return
            if main == MAIN_AUTO and sub == SUB_TAKEOFF:
                s.landed, s.taking_off = False, True
            self._set_mode(main, sub if main == MAIN_AUTO else 0, "command")
            if main in (MAIN_OFFBOARD, MAIN_POSCTL, MAIN_ALTCTL, MAIN_MANUAL) or (main, sub) == (MAIN_AUTO, SUB_LOITER):
                self._user_mode = (main, sub if main == MAIN_AUTO else 0)
            self._ack(cmd, ok, src)
        elif cmd == mavlink.MAV_CMD_SET_MESSAGE_INTERVAL:
            self._ack(cmd, ok, src)
        elif cmd == mavlink.MAV_CMD_REQUEST_MESSAGE:
            self._ack(cmd, ok, src)
            self._send_requested(int(msg.param1))
        elif cmd == mavlink.MAV_CMD_REQUEST_AUTOPILOT_CAPABILITIES:
            self._ack(cmd, ok, src)
            self._send_requested(mavlink.MAVLINK_MSG_ID_AUTOPILOT_VERSION)
        else:
            self._ack(cmd, mavlink.MAV_RESULT_UNSUPPORTED, src)

    def _send_requested(self, msg_id: int) -> None:
        if msg_id == mavlink.MAVLINK_MSG_ID_AUTOPILOT_VERSION:
            version = (1 << 24) | (16 << 16) | (0 << 8) | 255  # v1.16.0 release
            self._send(
                self._mav.autopilot_version_encode(
                    _CAPABILITIES, version, 0, 0, 0, [0] * 8, [0] * 8, [0] * 8, 0, 0, 0x5150_0001
                )
            )
        elif msg_id == mavlink.MAVLINK_MSG_ID_HOME_POSITION:
            self._send_home()

    def _setpoint(self, msg: Any, now: float) -> None:
        s = self._s
        self.setpoints_received += 1
        if now - s.sp_last > 0.5:
            s.sp_stream_start = now
        s.sp_last = now
        if msg.coordinate_frame == mavlink.MAV_FRAME_LOCAL_NED and not (msg.type_mask & 0x7):
            s.sp_pos = (msg.x, msg.y, msg.z, msg.yaw)

    # ------------------------------------------------------------------ behaviour
    def _set_mode(self, main: int, sub: int, why: str) -> None:
        s = self._s
        if (s.main, s.sub) == (main, sub):
            return
        s.main, s.sub = main, sub
        s.hold_pos = list(s.pos)
        s.rtl_phase = "climb" if (main, sub) == (MAIN_AUTO, SUB_RTL) else ""
        s.landing = (main, sub) == (MAIN_AUTO, SUB_LAND)
        if (main, sub) != (MAIN_AUTO, SUB_TAKEOFF):
            s.taking_off = False  # a take-off interrupted by another mode (land, RTL) is over
        self._status(f"Mode {self.mode_name} ({why})")

    def _disarm(self, why: str) -> None:
        s = self._s
        s.armed = False
        s.vel = [0.0, 0.0, 0.0]
        s.taking_off = s.landing = False
        if s.main in (MAIN_AUTO,) and s.sub in (SUB_LAND, SUB_RTL, SUB_TAKEOFF):
            # Like PX4: back to the last mode a user (or the app) selected, e.g. OFFBOARD after an
            # offboard flight, where the next arm is refused until another mode is chosen.
            self._set_mode(*self._user_mode, "landed")
        self._status(f"Disarmed ({why})")
        if s.main == MAIN_OFFBOARD:  # what PX4 1.18 says there: it cannot run OFFBOARD without a signal
            self._status("Failsafe warning: no offboard signal", mavlink.MAV_SEVERITY_WARNING)
        s.battery_pct = 100.0  # PX4 SITL's battery simulator starts full again

    def _p(self, name: str) -> float:
        return float(self.params[name][0])

    def _step(self, now: float, dt: float) -> None:
        s = self._s
        if s.armed:
            s.battery_pct = max(0.0, s.battery_pct - self._drain * dt)
        if s.armed and s.landed and not s.taking_off:
            limit = self._p("COM_DISARM_PRFLT")
            if limit > 0 and now - max(s.armed_at, s.landed_at) > limit:
                self._disarm("auto preflight disarming")
        target: list[float] | None = None
        yaw_target: float | None = None
        speed_xy = self._p("MPC_XY_VEL_MAX")
        speed_up, speed_dn = self._p("MPC_Z_VEL_MAX_UP"), self._p("MPC_Z_VEL_MAX_DN")
        mode = (s.main, s.sub if s.main == MAIN_AUTO else 0)
        if not s.armed or s.landed:
            s.vel = [0.0, 0.0, 0.0]
        elif mode == (MAIN_AUTO, SUB_TAKEOFF):
            alt = self._p("MIS_TAKEOFF_ALT")
            target = [s.hold_pos[0], s.hold_pos[1], -alt]
            speed_up = min(speed_up, self._p("MPC_TKO_SPEED"))
            if -s.pos[2] >= alt - 0.1:
                s.taking_off = False
                self._set_mode(MAIN_AUTO, SUB_LOITER, "takeoff complete")
        elif mode == (MAIN_AUTO, SUB_LAND):
            target = [s.hold_pos[0], s.hold_pos[1], 1.0]
            speed_dn = self._p("MPC_LAND_SPEED")
        elif mode == (MAIN_AUTO, SUB_RTL):
            rtl_alt = self._p("RTL_RETURN_ALT")
            if s.rtl_phase == "climb":
                target = [s.hold_pos[0], s.hold_pos[1], min(s.pos[2], -rtl_alt)]
                if -s.pos[2] >= rtl_alt - 0.3 or s.pos[2] <= -rtl_alt:
                    s.rtl_phase, s.hold_pos = "return", list(s.pos)
            hn, he = self.home_ned[0], self.home_ned[1]
            if s.rtl_phase == "return":
                target = [hn, he, s.hold_pos[2]]
                speed_xy = min(speed_xy, self._p("MPC_XY_CRUISE"))
                if math.hypot(s.pos[0] - hn, s.pos[1] - he) < 0.5:
                    s.rtl_phase = "land"
            if s.rtl_phase == "land":
                s.landing = True
                target = [hn, he, 1.0]
                speed_dn = self._p("MPC_LAND_SPEED")
        elif mode == (MAIN_OFFBOARD, 0):
            if now - s.sp_last > self._p("COM_OF_LOSS_T"):
                self._offboard_lost()
            elif s.sp_pos is not None:
                target = [s.sp_pos[0], s.sp_pos[1], s.sp_pos[2]]
                yaw_target = s.sp_pos[3]
        else:  # HOLD, POSCTL and the rest: hold where the mode started
            target = list(s.hold_pos)
        if target is not None and s.armed and not s.landed:
            self._track(target, yaw_target, speed_xy, speed_up, speed_dn, dt)
        self.max_distance_m = max(self.max_distance_m, math.hypot(s.pos[0], s.pos[1]))
        self.max_altitude_m = max(self.max_altitude_m, -s.pos[2])
        if s.armed and not s.landed and s.pos[2] >= 0.0 and s.vel[2] >= 0.0 and not s.taking_off:
            s.pos[2] = 0.0
            s.landed, s.landing, s.landed_at = True, False, now
            s.vel = [0.0, 0.0, 0.0]
            self._set_home_here()  # PX4 moves home to where it landed
            self._status("Landing detected")
        landing_mode = mode in ((MAIN_AUTO, SUB_LAND), (MAIN_AUTO, SUB_RTL))
        if s.armed and s.landed and landing_mode and now - s.landed_at > self._p("COM_DISARM_LAND"):
            self._disarm("landed")
        self._check_fence()
        self._check_battery()
        self._check_data_link(now)

    def _track(
        self, target: list[float], yaw_target: float | None, v_xy: float, v_up: float, v_dn: float, dt: float
    ) -> None:
        s = self._s
        acc = self._p("MPC_ACC_HOR")
        err = [target[k] - s.pos[k] for k in range(3)]
        dist_xy = math.hypot(err[0], err[1])
        # Speed that still allows stopping at the target (v^2 = 2 a d), capped by the mode's limit.
        want_xy = min(v_xy, math.sqrt(2 * acc * dist_xy), 2.0 * dist_xy)
        want = [err[0] / dist_xy * want_xy if dist_xy > 1e-6 else 0.0, 0.0, 0.0]
        want[1] = err[1] / dist_xy * want_xy if dist_xy > 1e-6 else 0.0
        want[2] = max(-v_up, min(v_dn, 2.0 * err[2]))
        for k in range(2):
            dv = max(-acc * dt, min(acc * dt, want[k] - s.vel[k]))
            s.vel[k] += dv
        s.vel[2] += max(-2 * acc * dt, min(2 * acc * dt, want[2] - s.vel[2]))
        wind = self.wind_ne_mps
        s.pos[0] += (s.vel[0] + wind[0]) * dt
        s.pos[1] += (s.vel[1] + wind[1]) * dt
        s.pos[2] += s.vel[2] * dt
        if yaw_target is not None and math.isfinite(yaw_target):
            rate = math.radians(self._p("MPC_YAWRAUTO_MAX")) * dt
            diff = math.atan2(math.sin(yaw_target - s.yaw_rad), math.cos(yaw_target - s.yaw_rad))
            s.yaw_rad += max(-rate, min(rate, diff))

    def _arming_denial(self, now: float) -> str | None:
        """Why PX4 would refuse to arm now, in its words (None: it would arm). The arm command and
        the pre-arm health bit both ask here, so the health report never says armable when the
        command would be refused."""
        s = self._s
        if not s.gps_ok:
            return "GPS fix too low"
        if s.battery_pct <= 10.0:
            return "Battery unhealthy"
        if self._gcs_required_and_lost(now):
            return "No connection to the GCS"
        if s.main == MAIN_OFFBOARD:
            return "Resolve system health failures first"  # the mode left from the last landing
        return None

    def _gcs_required_and_lost(self, now: float) -> bool:
        """NAV_DLL_ACT > 0 needs a ground station: PX4 counts only MAV_TYPE_GCS heartbeats."""
        return int(self._p("NAV_DLL_ACT")) > 0 and now - self._gcs_heartbeat_t > self._p("COM_DL_LOSS_T")

    def _check_data_link(self, now: float) -> None:
        """PX4's GCS connection loss failsafe: NAV_DLL_ACT 1 Hold, 2 Return, 3 Land (0 disabled)."""
        s = self._s
        lost = self._gcs_required_and_lost(now) and math.isfinite(self._gcs_heartbeat_t)
        if not lost:
            if self._gcs_lost_reported and now - self._gcs_heartbeat_t < 1.5:
                self._gcs_lost_reported = False
                self._status("Data link regained")
            return
        if self._gcs_lost_reported or not s.armed or s.landed:
            return
        self._gcs_lost_reported = True
        self._status("Connection to ground station lost", mavlink.MAV_SEVERITY_CRITICAL)
        action = int(self._p("NAV_DLL_ACT"))
        if action == 1:
            self._set_mode(MAIN_AUTO, SUB_LOITER, "data link lost")
        elif action == 2:
            self._set_mode(MAIN_AUTO, SUB_RTL, "data link lost")
        elif action == 3:
            self._set_mode(MAIN_AUTO, SUB_LAND, "data link lost")

    def _offboard_lost(self) -> None:
        action = int(self._p("COM_OBL_RC_ACT"))
        self._status("Failsafe activated: offboard signal lost", mavlink.MAV_SEVERITY_CRITICAL)
        if action == 4:
            self._set_mode(MAIN_AUTO, SUB_LAND, "offboard lost")
        elif action == 5:
            self._set_mode(MAIN_AUTO, SUB_LOITER, "offboard lost")
        elif action == 3 or not self.rc_present:
            # Position / altitude / manual need RC: without it PX4 falls back to the RC-loss action.
            rcl = int(self._p("NAV_RCL_ACT"))
            if action != 3 and rcl == 3:
                self._set_mode(MAIN_AUTO, SUB_LAND, "offboard lost, no RC")
            elif action != 3 and rcl == 1:
                self._set_mode(MAIN_AUTO, SUB_LOITER, "offboard lost, no RC")
            else:
                self._set_mode(MAIN_AUTO, SUB_RTL, "offboard lost")
        else:
            self._set_mode(MAIN_POSCTL, 0, "offboard lost")

    def _check_fence(self) -> None:
        s = self._s
        if not s.armed or s.landed:
            return
        max_h, max_v = self._p("GF_MAX_HOR_DIST"), self._p("GF_MAX_VER_DIST")
        hn, he = self.home_ned[0], self.home_ned[1]
        outside = (max_h > 0 and math.hypot(s.pos[0] - hn, s.pos[1] - he) > max_h) or (max_v > 0 and -s.pos[2] > max_v)
        outside = outside or (bool(self._fence) and not self._inside_fence_items(self._fence, s.pos[0], s.pos[1]))
        action = int(self._p("GF_ACTION"))
        if outside and not s.fence_breached:
            s.fence_breached = True
            # PX4 1.18: the warning, Hold for 5 s, then the configured action.
            self._status("Geofence: approaching or outside geofence", mavlink.MAV_SEVERITY_CRITICAL)
            if action in (2, 3, 5):
                self._set_mode(MAIN_AUTO, SUB_LOITER, "geofence")
                self._breach_hold_until = time.monotonic() + 5.0
        elif not outside:
            s.fence_breached = False
        if self._breach_hold_until is not None and time.monotonic() >= self._breach_hold_until:
            self._breach_hold_until = None
            if (s.main, s.sub) == (MAIN_AUTO, SUB_LOITER):
                if action == 3:
                    self._set_mode(MAIN_AUTO, SUB_RTL, "geofence")
                elif action == 5:
                    self._set_mode(MAIN_AUTO, SUB_LAND, "geofence")

    def _check_battery(self) -> None:
        s = self._s
        action = int(self._p("COM_LOW_BAT_ACT"))
        if not s.armed or s.landed or action == 0:
            return
        pct = s.battery_pct / 100.0
        if pct <= self._p("BAT_EMERGEN_THR") and (s.main, s.sub) != (MAIN_AUTO, SUB_LAND):
            self._set_mode(MAIN_AUTO, SUB_LAND, "battery emergency")
        elif pct <= self._p("BAT_CRIT_THR") and s.main != MAIN_AUTO:
            self._set_mode(MAIN_AUTO, SUB_RTL, "battery critical")


class GcsHeartbeat:
    """A ground-station stand-in: HEARTBEAT type GCS (sysid 255, compid 190) at 1 Hz from its own UDP
    socket to ``port`` on loopback (the simulated PX4's port, or PX4 SITL's payload link 14280).
    What QGroundControl's heartbeat does for PX4's "connection to the GCS" checks, nothing more."""

    def __init__(self, port: int, host: str = "127.0.0.1", *, rate_hz: float = 1.0) -> None:
        self._addr = (host, port)
        self._period_s = 1.0 / rate_hz
        self._sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self._mav = mavlink.MAVLink(None, srcSystem=255, srcComponent=mavlink.MAV_COMP_ID_MISSIONPLANNER)
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, name="gcs-heartbeat", daemon=True)

    def _run(self) -> None:
        msg = self._mav.heartbeat_encode(mavlink.MAV_TYPE_GCS, mavlink.MAV_AUTOPILOT_INVALID, 0, 0, 0)
        while not self._stop.is_set():
            with contextlib.suppress(OSError):
                self._sock.sendto(msg.pack(self._mav), self._addr)
            self._stop.wait(self._period_s)

    def start(self) -> GcsHeartbeat:
        self._thread.start()
        return self

    def stop(self) -> None:
        self._stop.set()
        if self._thread.is_alive():
            self._thread.join(timeout=2.0)
        self._sock.close()

    def __enter__(self) -> GcsHeartbeat:
        return self.start()

    def __exit__(self, *exc: object) -> None:
        self.stop()
