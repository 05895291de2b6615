"""The failsafe policy: every cause gives its configured action, with its deadline."""

import pytest

from flight_app.config import FailsafeConfig, GeofenceConfig
from flight_app.outcomes import FailsafeAction, FailsafeCause
from flight_app.safety.geofence import AppFence
from flight_app.safety.monitor import Monitor, MoveProgress
from flight_app.vehicle.state import VehicleState

NOW = 500.0
FENCE = AppFence.from_config(GeofenceConfig(), (0.0, 0.0, 0.0))


def _ok_state(t=NOW, **changes):
    """A healthy flying state whose streams all arrived at time ``t``."""
    base = VehicleState(
        connected=True,
        position_ned_m=(0.0, 0.0, -10.0),
        position_t_s=t,
        yaw_deg=0.0,
        attitude_t_s=t,
        flight_mode="OFFBOARD",
        mode_t_s=t,
        armed=True,
        in_air=True,
        battery_pct=80.0,
        battery_t_s=t,
        gps_fix_type=3,
        gps_satellites=12,
        gps_t_s=t,
    )
    return base.with_(**changes)


def _monitor(**cfg):
    return Monitor(FailsafeConfig(**cfg), FENCE, telemetry_max_age_s=0.5, camera_required=True)


def test_healthy_flight_has_no_failsafe():
    m = _monitor()
    m.start(NOW)
    assert m.evaluate(NOW, _ok_state(), expecting_offboard=True) is None


def test_link_lost_observes_and_latches():
    m = _monitor()
    f = m.evaluate(NOW, _ok_state(connected=False), expecting_offboard=True)
    assert f.action == FailsafeAction.OBSERVE and f.cause == FailsafeCause.LINK_LOST
    assert m.evaluate(NOW + 1, _ok_state(NOW + 1), expecting_offboard=True) == f  # no automatic resume
    later = m.evaluate(NOW + 60, _ok_state(NOW + 60), expecting_offboard=True)
    assert later == f and m.latched == f  # latched for the rest of the flight: the next flight has its own monitor


def test_pilot_takeover_latches_observe():
    m = _monitor()
    f = m.evaluate(NOW, _ok_state(flight_mode="POSCTL"), expecting_offboard=True)
    assert f.action == FailsafeAction.OBSERVE and f.cause == FailsafeCause.PILOT_OVERRIDE and "POSCTL" in f.reason
    assert m.evaluate(NOW, _ok_state(flight_mode="POSCTL"), expecting_offboard=False) == f
    assert _monitor().evaluate(NOW, _ok_state(flight_mode="HOLD"), expecting_offboard=False) is None


def test_telemetry_stale_hovers_then_lands():
    m = _monitor(telemetry_stale_land_after_s=5.0)

    def stale(t):
        return _ok_state(t, position_t_s=NOW - 1.0)

    assert m.evaluate(NOW, stale(NOW), expecting_offboard=True).action == FailsafeAction.HOVER
    assert m.evaluate(NOW + 4.9, stale(NOW + 4.9), expecting_offboard=True).action == FailsafeAction.HOVER
    f = m.evaluate(NOW + 5.0, stale(NOW + 5.0), expecting_offboard=True)
    assert f.action == FailsafeAction.LAND and f.cause == FailsafeCause.TELEMETRY
    assert m.evaluate(NOW + 5.1, _ok_state(NOW + 5.1), expecting_offboard=True) is None


@pytest.mark.parametrize(("pct", "action"), [(29.0, "return"), (14.0, "land"), (31.0, None)])
def test_battery_thresholds(pct, action):
    f = _monitor().evaluate(NOW, _ok_state(battery_pct=pct), expecting_offboard=True)
    assert (f.action if f else None) == action


@pytest.mark.parametrize(
    ("changes", "cfg", "action"),
    [
        ({"gps_fix_type": 2}, {}, "land"),
        ({"gps_satellites": 5}, {"gps_degraded_action": "hover"}, "hover"),
        ({"gps_t_s": NOW - 10}, {}, "land"),
    ],
)
def test_gps_degraded(changes, cfg, action):
    f = _monitor(**cfg).evaluate(NOW, _ok_state(**changes), expecting_offboard=True)
    assert f.cause == FailsafeCause.GPS and f.action == action


def test_camera_stale_hovers_then_lands():
    m = _monitor(camera_stale_s=1.0, camera_stale_land_after_s=10.0)
    m.camera_frame(NOW)
    assert m.evaluate(NOW + 0.5, _ok_state(NOW + 0.5), expecting_offboard=True) is None
    assert m.evaluate(NOW + 2.0, _ok_state(NOW + 2.0), expecting_offboard=True).action == FailsafeAction.HOVER
    f = m.evaluate(NOW + 12.0, _ok_state(NOW + 12.0), expecting_offboard=True)
    assert f.action == FailsafeAction.LAND and f.cause == FailsafeCause.CAMERA


def test_planner_failures_hover_then_escalate_by_count_or_time_at_answers():
    m = _monitor(planner_escalate_after_n=3, planner_escalate_after_s=60.0, planner_escalate_action="land")
    m.planner_failed(NOW)
    assert m.evaluate(NOW, _ok_state(), expecting_offboard=True).action == FailsafeAction.HOVER
    m.planner_failed(NOW + 1)
    m.planner_failed(NOW + 2)
    assert m.evaluate(NOW + 2, _ok_state(NOW + 2), expecting_offboard=True).action == FailsafeAction.LAND
    m.planner_ok()
    assert m.evaluate(NOW + 3, _ok_state(NOW + 3), expecting_offboard=True) is None
    m.planner_failed(NOW + 10)
    # A slow model: the next answer takes 130 s. Mid-call nothing escalates (wall time is not an answer).
    assert m.evaluate(NOW + 100, _ok_state(NOW + 100), expecting_offboard=True).action == FailsafeAction.HOVER
    m.planner_failed(NOW + 140)  # the second failed answer, 130 s after the first: over the 60 s window
    f = m.evaluate(NOW + 141, _ok_state(NOW + 141), expecting_offboard=True)
    assert f.action == FailsafeAction.LAND and "2 times over 130 s" in f.reason


def test_geofence_breach_returns():
    f = _monitor().evaluate(NOW, _ok_state(position_ned_m=(0.0, 103.0, -10.0)), expecting_offboard=True)
    assert f.action == FailsafeAction.RETURN and f.cause == FailsafeCause.GEOFENCE and "3.0 m outside" in f.reason
    above = _monitor().evaluate(NOW, _ok_state(position_ned_m=(0.0, 0.0, -32.0)), expecting_offboard=True)
    assert (
        above.cause == FailsafeCause.GEOFENCE and "2.0 m above" in above.reason
    )  # the same breach as the mission counts


def test_progress_timeout_and_tracking_error_hover():
    m = _monitor(progress_timeout_s=10.0, tracking_error_m=5.0)
    move = MoveProgress(NOW - 30, 5.0, (0.0, 0.0, -10.0), (10.0, 0.0, -10.0))
    assert m.evaluate(NOW, _ok_state(), expecting_offboard=True, move=move).cause == FailsafeCause.PROGRESS
    lagging = MoveProgress(NOW, 5.0, (-20.0, 0.0, -10.0), (20.0, 0.0, -10.0))  # far behind, but on the track
    assert m.evaluate(NOW, _ok_state(NOW), expecting_offboard=True, move=lagging) is None
    off_track = MoveProgress(NOW, 5.0, (0.0, 8.0, -10.0), (20.0, 8.0, -10.0))
    f = m.evaluate(NOW, _ok_state(), expecting_offboard=True, move=off_track)
    assert f.action == FailsafeAction.HOVER and f.cause == FailsafeCause.TRACKING


def test_most_severe_wins():
    f = _monitor().evaluate(NOW, _ok_state(battery_pct=10.0, flight_mode="POSCTL"), expecting_offboard=True)
    assert f.action == FailsafeAction.OBSERVE


def test_all_telemetry_frozen_is_the_telemetry_rule_not_a_gps_fault():
    """Position and GPS stopped together (a frozen link): hover, then land, for *telemetry*; a
    fresh GPS report of a bad fix stays a GPS fault."""
    m = _monitor(telemetry_stale_land_after_s=5.0)
    frozen = _ok_state(t=NOW - 6.0)  # every stream 6 s old (GPS beyond its 5 s too)
    f = m.evaluate(NOW, frozen, expecting_offboard=False)
    assert (f.cause, f.action) == ("telemetry", "hover")
    f = m.evaluate(NOW + 5.0, frozen, expecting_offboard=False)
    assert (f.cause, f.action) == ("telemetry", "land")
    no_fix = _ok_state(gps_fix_type=0, gps_satellites=0)
    f = _monitor().evaluate(NOW, no_fix, expecting_offboard=True)
    assert (f.cause, f.action) == ("gps", "land")
    gps_only_stale = _ok_state(gps_t_s=NOW - 6.0)  # position fresh, GPS stream gone
    f = _monitor().evaluate(NOW, gps_only_stale, expecting_offboard=True)
    assert (f.cause, f.action) == ("gps", "land")


def test_consecutive_rejections_escalate_like_planner_failures():
    m = _monitor(planner_escalate_after_rejections=3, planner_escalate_action="return")
    state = _ok_state()
    m.action_rejected()
    m.action_rejected()
    assert m.evaluate(NOW, state, expecting_offboard=True) is None  # the vehicle holds meanwhile
    m.action_accepted()  # an accepted action resets the count
    for _ in range(2):
        m.action_rejected()
    assert m.evaluate(NOW, state, expecting_offboard=True) is None
    m.action_rejected()
    f = m.evaluate(NOW, state, expecting_offboard=True)
    assert (f.cause, f.action) == ("rejections", "return") and "3 actions in a row" in f.reason
