"""A simulated PX4 multicopter that speaks real MAVLink 2 over UDP (pymavlink), for tests and laptops.

What PX4 does is :class:`~flight_app.sim.px4_model.Px4Model`'s (the same model as the in-process
kinematic vehicle, here with acceleration limits and wind); this module is its MAVLink transport:
the heartbeat, telemetry streams, commands and their acks, parameters (PX4's types, bytewise), the
fence plan (mission protocol), STATUSTEXT both ways, all that MAVSDK 4.x needs to accept it as PX4.
Faults are injected through :class:`SimPx4` methods and attributes.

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
from dataclasses import dataclass
from typing import Any

from pymavlink.dialects.v20 import common as mavlink

from flight_app.geo import latlon_to_ne, ne_to_latlon
from flight_app.sim.px4_model import (
    FenceShapes,
    LandedState,
    Motion,
    OfTheModel,
    Px4Command,
    Px4Mode,
    Px4Model,
    Severity,
)

# PX4 custom modes: main << 16 | sub << 24.
MAIN_MANUAL, MAIN_ALTCTL, MAIN_POSCTL, MAIN_AUTO, MAIN_ACRO, MAIN_OFFBOARD = 1, 2, 3, 4, 5, 6
SUB_READY, SUB_TAKEOFF, SUB_LOITER, SUB_MISSION, SUB_RTL, SUB_LAND = 1, 2, 3, 4, 5, 6
MODES: dict[tuple[int, int], Px4Mode] = {
    (MAIN_MANUAL, 0): Px4Mode.MANUAL,
    (MAIN_ALTCTL, 0): Px4Mode.ALTCTL,
    (MAIN_POSCTL, 0): Px4Mode.POSCTL,
    (MAIN_OFFBOARD, 0): Px4Mode.OFFBOARD,
    (MAIN_AUTO, SUB_READY): Px4Mode.READY,
    (MAIN_AUTO, SUB_TAKEOFF): Px4Mode.TAKEOFF,
    (MAIN_AUTO, SUB_LOITER): Px4Mode.HOLD,
    (MAIN_AUTO, SUB_MISSION): Px4Mode.MISSION,
    (MAIN_AUTO, SUB_RTL): Px4Mode.RETURN,
    (MAIN_AUTO, SUB_LAND): Px4Mode.LAND,
}
CUSTOM_MODES = {mode: key for key, mode in MODES.items()}
COMMANDS = {
    mavlink.MAV_CMD_COMPONENT_ARM_DISARM: Px4Command.ARM,
    mavlink.MAV_CMD_NAV_TAKEOFF: Px4Command.TAKEOFF,
    mavlink.MAV_CMD_NAV_LAND: Px4Command.LAND,
    mavlink.MAV_CMD_NAV_RETURN_TO_LAUNCH: Px4Command.RETURN,
    mavlink.MAV_CMD_DO_SET_MODE: Px4Command.SET_MODE,
}
LANDED_STATES = {
    LandedState.ON_GROUND: mavlink.MAV_LANDED_STATE_ON_GROUND,
    LandedState.TAKING_OFF: mavlink.MAV_LANDED_STATE_TAKEOFF,
    LandedState.LANDING: mavlink.MAV_LANDED_STATE_LANDING,
    LandedState.IN_AIR: mavlink.MAV_LANDED_STATE_IN_AIR,
}


def _param_type(value: int | float) -> int:
    return int(mavlink.MAV_PARAM_TYPE_INT32 if isinstance(value, int) else mavlink.MAV_PARAM_TYPE_REAL32)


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


class SimPx4:
    """The simulated autopilot. Use as a context manager or call :meth:`start` / :meth:`stop`.

    ``target`` is where MAVLink goes: ``udpout://HOST:PORT`` (like PX4 SITL, the default, sends to
    the app listening on ``udpin://0.0.0.0:14540``) or ``udpin://HOST:PORT`` (listen; reply to the
    first sender). ``params`` overrides PX4's defaults (values keep PX4's types). ``yaw_deg`` and
    ``start_ne_m``: the heading (0 = north) and local position it stands at when it starts. The model is ``self.model``,
    run by the autopilot's thread: the fault methods below change it under the thread's lock.
    """

    # Faults and observations that are the model's (plain attribute reads and writes).
    refuse_offboard = OfTheModel()
    rc_present = OfTheModel()
    wind_ne_mps = OfTheModel()
    denied_commands = OfTheModel()
    status_log = OfTheModel()
    max_distance_m = OfTheModel()
    max_altitude_m = OfTheModel()
    times_armed = OfTheModel()
    setpoints_received = OfTheModel()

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
        start_ne_m: tuple[float, float] = (0.0, 0.0),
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
        # where it lands), kept by the model as a local NED point.
        self.origin = (home_lat_deg, home_lon_deg, home_alt_m)
        self._t0 = time.monotonic()
        self.model = Px4Model(
            self._t0,
            params=params,
            yaw_deg=yaw_deg,
            start_ne_m=start_ne_m,
            battery_drain_pct_s=battery_drain_pct_s,
            motion=Motion.ACCELERATED,
            refill_battery_on_disarm=True,  # PX4 SITL's battery simulator starts full again
            on_status=self._say,
        )
        self._lock = threading.RLock()
        self._thread: threading.Thread | None = None
        self._running = False
        self._next: dict[str, float] = {}
        self._fence: list[FenceItem] = []
        self._fence_upload: tuple[int, list[FenceItem], tuple[int, int]] | None = None
        self._said_denial: str | None = None  # the arming denial last reported as STATUSTEXT
        # Faults of the link (PX4 itself flies on)
        self.freeze_telemetry = False
        self.link_down = False
        # Observations for tests
        self.received_status_text: list[str] = []
        self._status_parts: dict[int, list[str]] = {}  # STATUSTEXT chunks by id, until the last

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
            self.model.battery_pct = pct

    def set_gps(self, ok: bool) -> None:
        with self._lock:
            self.model.gps_ok = ok

    def pilot_switch_mode(self, name: str = "POSCTL") -> None:
        """What a pilot's RC mode switch does: RC present, the mode changes, the app is overridden."""
        with self._lock:
            self.model.pilot_switch_mode(time.monotonic(), Px4Mode(name))

    def start_in_air(self, altitude_m: float = 5.0) -> None:
        """As if the app restarted mid-flight: armed, hovering in Hold at ``altitude_m``."""
        with self._lock:
            self.model.start_in_air(time.monotonic(), altitude_m)

    # ------------------------------------------------------------------ observations (thread-safe)
    def snapshot(self) -> dict[str, Any]:
        with self._lock:
            m = self.model
            return {
                "armed": m.armed,
                "mode": m.mode.value,
                "landed": m.landed,
                "position_ned": tuple(m.pos_ned_m),
                "yaw_deg": m.yaw_deg,
                "altitude_m": -m.pos_ned_m[2],
                "battery_pct": m.battery_pct,
                "fence_breached": m.fence_breached,
                "setpoint_ned": m.setpoint_ned[:3] if m.setpoint_ned is not None else None,
            }

    @property
    def mode_name(self) -> str:
        return self.model.mode.value

    @property
    def fence(self) -> list[FenceItem]:
        with self._lock:
            return list(self._fence)

    @property
    def home(self) -> tuple[float, float, float]:
        """Home as lat, lon (deg) and altitude AMSL (m)."""
        hn, he, hd = self.model.home_ned_m
        lat, lon = ne_to_latlon(hn, he, self.origin[0], self.origin[1])
        return (lat, lon, self.origin[2] - hd)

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
                    self.model.advance(now)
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
                        self.model.status_log.append(f"dropped {msg.get_type()}: {exc}")

    def _due(self, name: str, now: float, rate_hz: float) -> bool:
        if now >= self._next.get(name, 0.0):
            self._next[name] = now + 1.0 / rate_hz
            return True
        return False

    def _boot_ms(self, now: float) -> int:
        return int((now - self._t0) * 1000) & 0xFFFFFFFF

    def _say(self, text: str, severity: Severity) -> None:
        self._send(self._mav.statustext_encode(int(severity), text.encode()[:50]))

    # ------------------------------------------------------------------ outgoing streams
    def _stream(self, now: float) -> None:
        """Every telemetry stream that is due, at PX4's rates; only the heartbeat while frozen."""
        if self._due("heartbeat", now, 1.0):
            self._send_heartbeat()
        if self.freeze_telemetry:
            return
        if self._due("sys_status", now, 2.0):
            self._send_sys_status(now)
        if self._due("ext", now, 5.0):
            landed_state = LANDED_STATES[self.model.landed_state]
            self._send(self._mav.extended_sys_state_encode(mavlink.MAV_VTOL_STATE_MC, landed_state))
        if self._due("pos", now, 30.0) and self.model.gps_ok:
            self._send_position(now)
        if self._due("att", now, 30.0):
            t, y = self._boot_ms(now), math.radians(self.model.yaw_deg)
            self._send(self._mav.attitude_encode(t, 0.0, 0.0, math.atan2(math.sin(y), math.cos(y)), 0.0, 0.0, 0.0))
            self._send(
                self._mav.attitude_quaternion_encode(t, math.cos(y / 2), 0.0, 0.0, math.sin(y / 2), 0.0, 0.0, 0.0)
            )
        if self._due("gps", now, 2.0):
            self._send_gps(now)
        if self._due("battery", now, 1.0):
            pct = self.model.battery_pct
            volts = [int((3.5 + 0.7 * pct / 100.0) * 1000)] * 4 + [65535] * 6
            self._send(self._mav.battery_status_encode(0, 0, 0, 2500, volts, 1000, -1, -1, int(pct)))
        if self._due("home", now, 0.5):
            self._send_home()
        if self.rc_present and self._due("rc", now, 2.0):
            self._send(self._mav.rc_channels_encode(self._boot_ms(now), 8, *([1500] * 8), *([0] * 10), 200))

    def _send_heartbeat(self) -> None:
        s = self.model
        base = mavlink.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED | (mavlink.MAV_MODE_FLAG_SAFETY_ARMED if s.armed else 0)
        main, sub = CUSTOM_MODES[s.mode]
        status = mavlink.MAV_STATE_ACTIVE if s.armed else mavlink.MAV_STATE_STANDBY
        self._send(
            self._mav.heartbeat_encode(
                mavlink.MAV_TYPE_QUADROTOR, mavlink.MAV_AUTOPILOT_PX4, base, (main << 16) | (sub << 24), status
            )
        )

    def _send_sys_status(self, now: float) -> None:
        s = self.model
        present = _SENSORS | (mavlink.MAV_SYS_STATUS_SENSOR_RC_RECEIVER if self.rc_present else 0)
        health = present if s.gps_ok else present & ~mavlink.MAV_SYS_STATUS_SENSOR_GPS
        # PX4 clears the pre-arm bit whenever it would deny arming, and says why (once).
        denial = s.arming_denial(now) if s.landed and not s.armed else None
        if denial is not None:
            health &= ~mavlink.MAV_SYS_STATUS_PREARM_CHECK
            if denial != self._said_denial:
                s.say(f"Preflight Fail: {denial}", Severity.CRITICAL)
        self._said_denial = denial
        volt = int((14.0 + 2.8 * s.battery_pct / 100.0) * 1000)
        self._send(
            self._mav.sys_status_encode(present, present, health, 300, volt, 1000, int(s.battery_pct), 0, 0, 0, 0, 0, 0)
        )

    def _send_position(self, now: float) -> None:
        s = self.model
        t = self._boot_ms(now)
        (n, e, d), (vn, ve, vd) = s.pos_ned_m, s.vel_ned_mps
        self._send(self._mav.local_position_ned_encode(t, n, e, d, vn, ve, vd))
        lat, lon = ne_to_latlon(n, e, self.origin[0], self.origin[1])
        amsl_mm, rel_mm = int((self.origin[2] - d) * 1000), int(-d * 1000)
        velocity_cm_s = (int(vn * 100), int(ve * 100), int(vd * 100))
        hdg = int(s.yaw_deg % 360.0 * 100)
        self._send(
            self._mav.global_position_int_encode(
                t, int(lat * 1e7), int(lon * 1e7), amsl_mm, rel_mm, *velocity_cm_s, hdg
            )
        )

    def _send_gps(self, now: float) -> None:
        s = self.model
        lat, lon = ne_to_latlon(s.pos_ned_m[0], s.pos_ned_m[1], self.origin[0], self.origin[1])
        fix, sats = (3, 14) if s.gps_ok else (0, 0)
        amsl_mm = int((self.origin[2] - s.pos_ned_m[2]) * 1000)
        self._send(
            self._mav.gps_raw_int_encode(
                int(now * 1e6), fix, int(lat * 1e7), int(lon * 1e7), amsl_mm, 80, 120, 0, 0, sats
            )
        )

    def _send_home(self) -> None:
        lat, lon, alt = self.home
        hn, he, hd = self.model.home_ned_m
        self._send(
            self._mav.home_position_encode(
                int(lat * 1e7), int(lon * 1e7), int(alt * 1000), hn, he, hd, [1.0, 0.0, 0.0, 0.0], 0.0, 0.0, 0.0
            )
        )

    # ------------------------------------------------------------------ incoming
    def _handle(self, msg: Any, now: float) -> None:
        kind = msg.get_type()
        src = (msg.get_srcSystem(), msg.get_srcComponent())
        if kind == "HEARTBEAT":
            if msg.type == mavlink.MAV_TYPE_GCS:  # a companion computer's heartbeat does not count
                self.model.heartbeat_from_gcs(now)
        elif kind in ("COMMAND_LONG", "COMMAND_INT"):
            self._command(msg, src, now)
        elif kind == "SET_POSITION_TARGET_LOCAL_NED":
            self._setpoint(msg, now)
        elif kind == "PARAM_REQUEST_READ":
            name = msg.param_id if msg.param_index < 0 else list(self.model.params)[msg.param_index]
            self._send_param(name)
        elif kind == "PARAM_REQUEST_LIST":
            for name in self.model.params:
                self._send_param(name)
        elif kind == "PARAM_SET":
            name = msg.param_id
            if name in self.model.params:
                is_int = isinstance(self.model.params[name], int)
                self.model.set_param(name, _float_as_int(msg.param_value) if is_int else float(msg.param_value))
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
        params = self.model.params
        if name not in params:
            return  # PX4 stays silent for unknown names; the client times out
        value = params[name]
        wire = _int_as_float(value) if isinstance(value, int) else float(value)
        index = list(params).index(name)
        self._send(self._mav.param_value_encode(name.encode(), wire, _param_type(value), len(params), index))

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
        if self.model.set_fence(self._shapes(items)) is not None:  # PX4 refuses one without home
            result = mavlink.MAV_MISSION_ERROR
        else:
            self._fence = items
            result = mavlink.MAV_MISSION_ACCEPTED
        self._send(self._mav.mission_ack_encode(*src, result, mavlink.MAV_MISSION_TYPE_FENCE))

    def _shapes(self, items: list[FenceItem]) -> FenceShapes:
        """The fence plan's inclusion polygons and circles in the model's local NED frame."""
        polygons, circles = [], []
        k = 0
        while k < len(items):
            it = items[k]
            if it.command == mavlink.MAV_CMD_NAV_FENCE_POLYGON_VERTEX_INCLUSION:
                count = max(1, int(it.param1))
                vertices = items[k : k + count]
                polygons.append(tuple(latlon_to_ne(v.lat_deg, v.lon_deg, *self.origin[:2]) for v in vertices))
                k += count
                continue
            if it.command == mavlink.MAV_CMD_NAV_FENCE_CIRCLE_INCLUSION:
                circles.append((*latlon_to_ne(it.lat_deg, it.lon_deg, *self.origin[:2]), float(it.param1)))
            k += 1
        return FenceShapes(tuple(polygons), tuple(circles))

    def _ack(self, command: int, result: int, src: tuple[int, int]) -> None:
        self._send(self._mav.command_ack_encode(command, result, 0, 0, src[0], src[1]))

    def _command(self, msg: Any, src: tuple[int, int], now: float) -> None:
        cmd = msg.command
        m = self.model
        command = COMMANDS.get(cmd)
        if command is not None:
            refused = self._model_command(command, msg, now)
            if refused is not None:
                m.status_log.append(f"command {command.value} denied: {refused}")
            self._ack(cmd, mavlink.MAV_RESULT_ACCEPTED if refused is None else mavlink.MAV_RESULT_DENIED, src)
        elif cmd in (mavlink.MAV_CMD_SET_MESSAGE_INTERVAL, mavlink.MAV_CMD_REQUEST_MESSAGE):
            self._ack(cmd, mavlink.MAV_RESULT_ACCEPTED, src)
            if cmd == mavlink.MAV_CMD_REQUEST_MESSAGE:
                self._send_requested(int(msg.param1))
        elif cmd == mavlink.MAV_CMD_REQUEST_AUTOPILOT_CAPABILITIES:
            self._ack(cmd, mavlink.MAV_RESULT_ACCEPTED, src)
            self._send_requested(mavlink.MAVLINK_MSG_ID_AUTOPILOT_VERSION)
        else:
            self._ack(cmd, mavlink.MAV_RESULT_UNSUPPORTED, src)

    def _model_command(self, command: Px4Command, msg: Any, now: float) -> str | None:
        """Pass one command to the model: the reason it refused, or None."""
        m = self.model
        if command is Px4Command.ARM:
            force = math.isfinite(msg.param2) and round(msg.param2) == _FORCE_MAGIC
            return m.arm(now, force=force) if msg.param1 >= 0.5 else m.disarm(now, force=force)
        if command is Px4Command.TAKEOFF:
            return m.takeoff(now)
        if command is Px4Command.LAND:
            return m.land(now)
        if command is Px4Command.RETURN:
            return m.return_to_launch(now)
        if not (math.isfinite(msg.param2) and math.isfinite(msg.param3)):
            return "not a mode"
        main, sub = int(msg.param2), int(msg.param3)
        mode = MODES.get((main, sub if main == MAIN_AUTO else 0))
        return "unknown mode" if mode is None else m.set_mode(now, mode)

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
        if msg.coordinate_frame == mavlink.MAV_FRAME_LOCAL_NED and not (msg.type_mask & 0x7):
            yaw_deg = math.degrees(msg.yaw) if math.isfinite(msg.yaw) else None
            self.model.setpoint(now, msg.x, msg.y, msg.z, yaw_deg)
        else:
            self.model.stream_tick(now)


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
