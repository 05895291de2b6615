"""The PX4 behaviour model on its own (no transport, no clock but the numbers passed in): the
behaviour table (each fault x each parameter setting -> the mode PX4 goes to), arming and its
reasons, auto-disarm, home handling, and both motion laws.

Where the table's modes come from: PX4 1.18's failsafe tables (``failsafe.cpp``:
``fromOffboardLossActParam``, ``fromNavDllOrRclActParam``, ``fromGfActParam``,
``fromBatteryWarningActParam``); the rows the app's approved profile uses are also flown on PX4 SITL
(tests/px4: offboard loss with COM_OBL_RC_ACT 5 holds; NAV_DLL_ACT 2 refuses to arm without a ground
station; the GF_MAX_HOR_DIST cylinder moves with home)."""

from __future__ import annotations

import math

import pytest

from flight_app.sim.px4_model import (
    PX4_PARAMS,
    FenceShapes,
    LandedState,
    Motion,
    Px4Command,
    Px4Mode,
    Px4Model,
    typed_params,
)

STEP_S = 0.05


class Flight:
    """A model and its time: ``run(s)`` advances it, streaming setpoints while ``streaming``."""

    def __init__(self, motion: Motion = Motion.IDEAL, **params: float) -> None:
        self.t = 0.0
        self.model = Px4Model(self.t, params=params, motion=motion)
        self.model.heartbeat_from_gcs(self.t)
        self.streaming = False
        self.gcs = True

    def run(self, seconds: float) -> None:
        end = self.t + seconds
        while self.t < end - 1e-9:
            self.t = min(end, self.t + STEP_S)
            if self.gcs:
                self.model.heartbeat_from_gcs(self.t)
            if self.streaming:
                sp = self.model.setpoint_ned or (*self.model.hold_pos_ned_m, None)
                self.model.setpoint(self.t, *sp)
            self.model.advance(self.t)

    def hover_in_offboard(self, altitude_m: float = 10.0) -> Flight:
        m = self.model
        m.set_param("MIS_TAKEOFF_ALT", altitude_m)
        assert m.arm(self.t) is None and m.takeoff(self.t) is None
        self.run(altitude_m / m.p("MPC_TKO_SPEED") + 2.0)
        assert m.mode is Px4Mode.HOLD and not m.landed
        self.streaming = True
        self.model.setpoint(self.t, *m.pos_ned_m, None)
        self.run(1.2)
        assert m.set_mode(self.t, Px4Mode.OFFBOARD) is None
        return self


# ----------------------------------------------------------------------------- the behaviour table

OFFBOARD_LOSS = [
    # COM_OBL_RC_ACT, RC present, NAV_RCL_ACT -> mode
    (0, True, 2, Px4Mode.POSCTL),
    (1, True, 2, Px4Mode.ALTCTL),
    (2, True, 2, Px4Mode.MANUAL),
    (0, False, 2, Px4Mode.RETURN),  # Position needs RC: the RC-loss action instead
    (0, False, 3, Px4Mode.LAND),
    (0, False, 1, Px4Mode.HOLD),
    (0, False, 0, Px4Mode.RETURN),  # RC loss disabled: PX4's last fallback is Return
    (3, False, 2, Px4Mode.RETURN),
    (4, False, 2, Px4Mode.LAND),
    (5, False, 2, Px4Mode.HOLD),  # the approved profile; seen on PX4 SITL
]


@pytest.mark.parametrize(("action", "rc", "rcl", "expected"), OFFBOARD_LOSS)
def test_offboard_loss_follows_com_obl_rc_act(action: int, rc: bool, rcl: int, expected: Px4Mode):
    f = Flight(COM_OBL_RC_ACT=action, NAV_RCL_ACT=rcl).hover_in_offboard()
    f.model.rc_present = rc
    f.streaming = False
    f.run(0.9)
    assert f.model.mode is Px4Mode.OFFBOARD  # COM_OF_LOSS_T 1 s not over yet
    f.run(0.3)
    assert f.model.mode is expected
    assert "Failsafe activated: offboard signal lost" in f.model.status_log


@pytest.mark.parametrize(
    ("action", "expected"), [(0, Px4Mode.OFFBOARD), (1, Px4Mode.HOLD), (2, Px4Mode.RETURN), (3, Px4Mode.LAND)]
)
def test_ground_station_loss_follows_nav_dll_act(action: int, expected: Px4Mode):
    f = Flight(NAV_DLL_ACT=action).hover_in_offboard()
    f.gcs = False
    f.run(f.model.p("COM_DL_LOSS_T") - 1.0)
    assert f.model.mode is Px4Mode.OFFBOARD
    f.run(1.5)
    assert f.model.mode is expected
    if action:
        f.gcs = True
        f.run(0.5)
        assert "Data link regained" in f.model.status_log


def test_ground_station_loss_does_not_interrupt_a_landing():
    f = Flight(NAV_DLL_ACT=2).hover_in_offboard()
    assert f.model.land(f.t) is None
    f.gcs = False
    f.run(f.model.p("COM_DL_LOSS_T") + 1.0)
    assert f.model.mode is Px4Mode.LAND


@pytest.mark.parametrize(
    ("action", "expected"),
    [(0, Px4Mode.OFFBOARD), (1, Px4Mode.OFFBOARD), (2, Px4Mode.HOLD), (3, Px4Mode.RETURN), (5, Px4Mode.LAND)],
)
def test_the_fence_cylinder_holds_five_seconds_then_follows_gf_action(action: int, expected: Px4Mode):
    f = Flight(GF_ACTION=action, GF_MAX_HOR_DIST=30.0).hover_in_offboard()
    f.model.setpoint(f.t, 40.0, 0.0, -10.0, None)
    for _ in range(200):
        f.run(STEP_S)
        if f.model.fence_breached:
            break
    warned = "Geofence: approaching or outside geofence" in f.model.status_log
    assert warned and f.model.fence_breached
    assert f.model.mode is (Px4Mode.HOLD if action in (2, 3, 5) else Px4Mode.OFFBOARD)
    f.streaming = action in (0, 1)  # the warning-only actions keep flying offboard
    f.run(4.5)
    assert f.model.mode is (Px4Mode.HOLD if action in (2, 3, 5) else Px4Mode.OFFBOARD)
    f.run(0.6)
    assert f.model.mode is expected


def test_an_uploaded_inclusion_fence_counts_and_must_contain_home():
    f = Flight(GF_ACTION=2)
    square = ((-20.0, -20.0), (-20.0, 20.0), (20.0, 20.0), (20.0, -20.0))
    assert f.model.set_fence(FenceShapes(polygons=(tuple((n + 100.0, e) for n, e in square),))) is not None
    assert f.model.set_fence(FenceShapes(polygons=(square,))) is None
    f.hover_in_offboard()
    f.model.setpoint(f.t, 25.0, 0.0, -10.0, None)
    f.run(4.0)
    assert f.model.fence_breached and f.model.mode is Px4Mode.HOLD


@pytest.mark.parametrize(
    ("action", "critical", "emergency"),
    [
        (0, Px4Mode.OFFBOARD, Px4Mode.OFFBOARD),
        (1, Px4Mode.RETURN, Px4Mode.RETURN),
        (2, Px4Mode.LAND, Px4Mode.LAND),
        (3, Px4Mode.RETURN, Px4Mode.LAND),
    ],
)
def test_battery_follows_com_low_bat_act(action: int, critical: Px4Mode, emergency: Px4Mode):
    f = Flight(COM_LOW_BAT_ACT=action).hover_in_offboard()
    f.model.battery_pct = 6.0  # below BAT_CRIT_THR 7 %
    f.run(0.1)
    assert f.model.mode is critical
    f.model.battery_pct = 4.0  # below BAT_EMERGEN_THR 5 %
    f.run(0.1)
    assert f.model.mode is emergency


def test_critical_battery_returns_from_hold_too():
    """PX4's failsafe framework checks the battery in every mode, Hold included."""
    f = Flight().hover_in_offboard()
    assert f.model.set_mode(f.t, Px4Mode.HOLD) is None
    f.model.battery_pct = 6.0
    f.run(0.1)
    assert f.model.mode is Px4Mode.RETURN


# ----------------------------------------------------------------------------- arming and the ground


@pytest.mark.parametrize(
    ("fault", "reason"),
    [
        ("gps", "GPS fix too low"),
        ("battery", "Battery unhealthy"),
        ("gcs", "No connection to the GCS"),
        ("offboard", "Resolve system health failures first"),
    ],
)
def test_arming_is_refused_with_px4s_reason(fault: str, reason: str):
    f = Flight(NAV_DLL_ACT=2)
    m = f.model
    if fault == "gps":
        m.gps_ok = False
    elif fault == "battery":
        m.battery_pct = 9.0
    elif fault == "gcs":
        f.gcs = False
        f.run(m.p("COM_DL_LOSS_T") + 0.5)
    else:
        m.mode = Px4Mode.OFFBOARD
    assert not m.can_arm(f.t) and m.arming_denial(f.t) == reason
    assert m.arm(f.t) == reason and not m.armed
    assert m.arm(f.t, force=True) is None and m.armed  # PX4's force-arm magic skips the checks


def test_auto_disarm_before_take_off_and_after_landing():
    f = Flight()
    m = f.model
    assert m.arm(f.t) is None
    f.run(m.p("COM_DISARM_PRFLT") - 0.5)
    assert m.armed
    f.run(1.0)
    assert not m.armed and "Disarmed (auto preflight disarming)" in m.status_log
    # After a flight, COM_DISARM_LAND counts from the touch-down, in whatever mode it landed.
    f.hover_in_offboard(altitude_m=3.0)
    f.model.setpoint(f.t, 0.0, 0.0, 0.0, None)
    f.run(2.5)
    assert m.landed and m.armed and m.landed_state is LandedState.ON_GROUND
    f.streaming = False
    f.run(m.p("COM_DISARM_LAND") + 0.2)
    assert not m.armed and "Disarmed (landed)" in m.status_log


def test_home_is_set_at_arming_and_moves_to_where_it_lands():
    f = Flight().hover_in_offboard(altitude_m=5.0)
    m = f.model
    assert m.home_ned_m == (0.0, 0.0, 0.0)
    m.setpoint(f.t, 20.0, 10.0, -5.0, None)
    f.run(5.0)
    f.streaming = False
    assert m.land(f.t) is None
    f.run(5.0 / m.p("MPC_LAND_SPEED") + 3.0)
    assert m.landed and not m.armed
    assert m.home_ned_m == pytest.approx((20.0, 10.0, 0.0), abs=0.1)
    # Disarmed after an offboard flight's land command: back to OFFBOARD, where the next arm is refused.
    assert m.mode is Px4Mode.OFFBOARD and m.arm(f.t) == "Resolve system health failures first"


def test_return_climbs_flies_home_and_lands():
    f = Flight(RTL_RETURN_ALT=15.0).hover_in_offboard(altitude_m=5.0)
    m = f.model
    m.setpoint(f.t, 30.0, 0.0, -5.0, None)
    f.run(4.0)
    f.streaming = False
    assert m.return_to_launch(f.t) is None
    top = 0.0
    for _ in range(200):
        f.run(0.5)
        top = max(top, -m.pos_ned_m[2])
        if m.landed:
            break
    assert top == pytest.approx(15.0, abs=0.5) and m.landed
    assert math.hypot(m.pos_ned_m[0], m.pos_ned_m[1]) < 0.6


def test_offboard_needs_a_second_of_stream_and_a_denied_command_is_refused():
    f = Flight()
    m = f.model
    assert m.arm(f.t) is None and m.takeoff(f.t) is None
    f.run(3.0)
    assert m.set_mode(f.t, Px4Mode.OFFBOARD) == "no setpoint stream for 1 s"
    f.streaming = True
    m.setpoint(f.t, *m.pos_ned_m, None)
    f.run(0.5)
    assert m.set_mode(f.t, Px4Mode.OFFBOARD) is not None  # only half a second
    m.denied_commands.add(Px4Command.SET_MODE)
    f.run(1.0)
    assert m.set_mode(f.t, Px4Mode.OFFBOARD) == "denied"
    m.denied_commands.clear()
    assert m.set_mode(f.t, Px4Mode.OFFBOARD) is None


# ----------------------------------------------------------------------------- motion and parameters


@pytest.mark.parametrize("motion", list(Motion))
def test_both_motion_laws_reach_the_setpoint_within_the_speed_limit(motion: Motion):
    f = Flight(motion).hover_in_offboard()
    m = f.model
    m.setpoint(f.t, 50.0, 0.0, -10.0, 90.0)
    fastest = 0.0
    for _ in range(400):
        f.run(STEP_S)
        fastest = max(fastest, math.hypot(m.vel_ned_mps[0], m.vel_ned_mps[1]))
    assert m.pos_ned_m[0] == pytest.approx(50.0, abs=0.2) and m.yaw_deg == pytest.approx(90.0, abs=0.5)
    assert fastest <= m.p("MPC_XY_VEL_MAX") + 1e-6


def test_parameters_keep_px4s_types_and_unknown_names_are_refused():
    params = typed_params({"GF_ACTION": 3.0, "MPC_XY_VEL_MAX": 5})
    assert params["GF_ACTION"] == 3 and isinstance(params["GF_ACTION"], int)
    assert isinstance(params["MPC_XY_VEL_MAX"], float)
    assert set(params) == set(PX4_PARAMS)
    with pytest.raises(ValueError, match="unknown PX4 parameter 'NOPE'"):
        typed_params({"NOPE": 1})
    assert not Px4Model(0.0).set_param("NOPE", 1)
