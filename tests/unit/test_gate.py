"""The safety gate: hand cases, hostile cases, and a property test over random fences and actions."""

import itertools
import math
import re

import pytest
from hypothesis import given, reject, settings
from hypothesis import strategies as st
from pydantic import ValidationError

from flight_app.config import AppConfig, GeofenceConfig
from flight_app.safety.actions import Action
from flight_app.safety.gate import GateLimits, SafetyGate, SetpointRamp
from flight_app.safety.geofence import AppFence
from flight_app.vehicle.setpoint import ApprovedSetpoint, claim_minting_key
from flight_app.vehicle.state import VehicleState

NOW = 100.0
LIMITS = GateLimits.from_config(AppConfig())  # margin = 3 + 3^2/(2*2) + 1 = 6.25 m


def _state(pos=(0.0, 0.0, -10.0), yaw=0.0, *, age=0.0, mode="OFFBOARD", armed=True, in_air=True, connected=True):
    t = NOW - age
    return VehicleState(
        connected=connected,
        position_ned_m=pos,
        position_t_s=t,
        yaw_deg=yaw,
        attitude_t_s=t,
        flight_mode=mode,
        mode_t_s=t,
        armed=armed,
        in_air=in_air,
        landed_state="IN_AIR" if in_air else "ON_GROUND",
    )


def _gate(**fence_kwargs):
    return SafetyGate(LIMITS, AppFence.from_config(GeofenceConfig(**fence_kwargs), (0.0, 0.0, 0.0)))


def test_margin_includes_stopping_distance_and_uncertainty():
    assert LIMITS.fence_margin_m == pytest.approx(3.0 + 9.0 / 4.0 + 1.0)


def test_body_relative_moves_follow_the_heading():
    g = _gate()
    d = g.evaluate(Action(kind="forward", value=10), _state(yaw=90.0), NOW)
    assert d.approved and d.ramp is not None
    assert d.ramp.target[:3] == pytest.approx((0.0, 10.0, -10.0))
    assert d.ramp.duration_s == pytest.approx(10 / 3.0)  # at the configured 3 m/s
    d = g.evaluate(Action(kind="left", value=5), _state(yaw=90.0), NOW)
    assert d.ramp.target[:3] == pytest.approx((5.0, 0.0, -10.0))
    d = g.evaluate(Action(kind="up", value=4), _state(), NOW)
    assert d.ramp.target[2] == pytest.approx(-14.0) and d.ramp.duration_s == pytest.approx(4.0)
    d = g.evaluate(Action(kind="turn_left", value=90), _state(yaw=45.0), NOW)
    assert d.ramp.final.yaw_deg == pytest.approx(315.0)
    assert d.ramp.at(NOW + d.ramp.duration_s / 2).yaw_deg == pytest.approx(0.0)  # turns the way it was told


def test_turn_right_180_turns_right():
    d = _gate().evaluate(Action(kind="turn_right", value=180), _state(yaw=0.0), NOW)
    assert d.ramp.at(NOW + d.ramp.duration_s / 4).yaw_deg == pytest.approx(45.0)


@pytest.mark.parametrize(
    ("action", "state", "match"),
    [
        (Action(kind="forward", value=5), _state(age=0.8), "telemetry stale: position"),
        (Action(kind="forward", value=5), _state(connected=False), "link lost"),
        (Action(kind="forward", value=5), _state(mode="POSCTL"), "POSCTL, not OFFBOARD"),
        (Action(kind="forward", value=5), _state(in_air=False), "not flying"),
        (Action(kind="forward", value=25), _state(), "max_step_m 20"),
        (Action(kind="up", value=6), _state(), "max_vertical_step_m 5"),
        (Action(kind="up", value=5), _state(pos=(0, 0, -27.0)), "outside the altitude band"),
        (Action(kind="down", value=5), _state(pos=(0, 0, -6.0)), "outside the altitude band"),
        (Action(kind="forward", value=20), _state(pos=(80.0, 0, -10)), "within .* of the geofence"),
        (Action(kind="forward", value=5), _state(pos=(120.0, 0, -10)), "outside the geofence"),
    ],
)
def test_rejections_name_their_reason(action, state, match):
    d = _gate().evaluate(action, state, NOW)
    assert not d.approved and d.kind == "rejected"
    assert d.ramp is None
    assert re.search(match, d.reason), d.reason


def test_hover_land_return_are_always_possible():
    g = _gate()
    stale = _state(age=5.0)
    assert g.evaluate(Action(kind="land"), stale, NOW).kind == "land"
    assert g.evaluate(Action(kind="return"), _state(connected=False), NOW).kind == "return"
    hover = g.evaluate(Action(kind="hover"), _state(pos=(95.0, 0, -10)), NOW)
    assert hover.approved and hover.ramp.duration_s == 0.0


def test_inward_moves_allowed_near_the_edge_outward_ones_not():
    g = _gate()
    near_edge = _state(pos=(96.0, 0.0, -10.0), yaw=0.0)  # 4 m from the edge, inside the 6.25 m margin
    assert not g.evaluate(Action(kind="forward", value=1), near_edge, NOW).approved
    assert not g.evaluate(Action(kind="right", value=5), near_edge, NOW).approved  # tangential: gets closer
    assert g.evaluate(Action(kind="back", value=10), near_edge, NOW).approved


def test_vertical_recovery_into_the_band_is_allowed():
    g = _gate()
    assert g.evaluate(Action(kind="down", value=5), _state(pos=(0, 0, -33.0)), NOW).approved
    assert not g.evaluate(Action(kind="forward", value=5), _state(pos=(0, 0, -33.0)), NOW).approved


def test_base_is_used_only_when_the_vehicle_is_on_it():
    g = _gate()
    base = (10.0, 0.0, -10.0, 0.0)
    d = g.evaluate(Action(kind="forward", value=5), _state(pos=(10.4, 0.3, -10.1)), NOW, base)
    assert d.ramp.target[:2] == pytest.approx((15.0, 0.0))
    d = g.evaluate(Action(kind="forward", value=5), _state(pos=(30.0, 0.0, -10.0)), NOW, base)
    assert d.ramp.target[:2] == pytest.approx((35.0, 0.0))


def test_approved_setpoints_cannot_be_forged():
    with pytest.raises(TypeError, match="only by the safety gate"):
        ApprovedSetpoint(object(), 0.0, 0.0, -10.0, 0.0)
    with pytest.raises(RuntimeError, match="held by the safety gate"):
        claim_minting_key()  # the gate claimed it at import: nobody else gets it
    with pytest.raises(TypeError, match="only by the safety gate"):
        SetpointRamp((0, 0, 0, 0), (500, 0, 0, 0), 0.0, 1.0)
    sp = _gate().hold(_state())
    with pytest.raises(AttributeError):
        sp.north_m = 500.0


# ------------------------------------------------------------------------------ property test
@st.composite
def _action(draw):
    kind = draw(st.sampled_from(["forward", "back", "left", "right", "up", "down", "turn_left", "turn_right", "hover"]))
    if kind == "hover":
        return Action(kind="hover")
    ceiling = {"up": 10.0, "down": 10.0, "turn_left": 180.0, "turn_right": 180.0}.get(kind, 50.0)
    floor = 1.0 if kind.startswith("turn") else 0.1
    return Action(kind=kind, value=draw(st.floats(min_value=floor, max_value=ceiling)))


@st.composite
def _fence(draw):
    radius = draw(st.floats(min_value=30.0, max_value=300.0))
    if draw(st.booleans()):
        return GeofenceConfig(max_distance_from_home_m=radius)
    # A star-shaped (possibly concave) polygon around home.
    k = draw(st.integers(min_value=3, max_value=9))
    radii = draw(st.lists(st.floats(min_value=20.0, max_value=200.0), min_size=k, max_size=k))
    poly = tuple((r * math.cos(2 * math.pi * i / k), r * math.sin(2 * math.pi * i / k)) for i, r in enumerate(radii))
    try:
        return GeofenceConfig(max_distance_from_home_m=radius, polygon_ned_m=poly)
    except ValidationError:
        reject()  # a degenerate polygon (a vertex on the line through its neighbours) the config refuses


@settings(max_examples=150, deadline=None)
@given(
    fence_cfg=_fence(),
    actions=st.lists(_action(), min_size=1, max_size=12),
    yaw=st.floats(min_value=0.0, max_value=359.9),
    alt=st.floats(min_value=2.0, max_value=30.0),
    drift=st.lists(st.tuples(st.floats(-3, 3), st.floats(-3, 3)), min_size=12, max_size=12),
)
def test_no_approved_setpoint_leaves_the_shrunk_fence_or_band_or_exceeds_limits(fence_cfg, actions, yaw, alt, drift):
    fence = AppFence.from_config(fence_cfg, (0.0, 0.0, 0.0))
    gate = SafetyGate(LIMITS, fence)
    pos = (0.0, 0.0, -alt)
    base = None
    for k, action in enumerate(actions):
        state = _state(pos=pos, yaw=yaw)
        d = gate.evaluate(action, state, NOW, base)
        if not d.approved:
            continue
        ramp = d.ramp
        start_clear = fence.point_clearance(ramp.start[:2])
        required = min(LIMITS.fence_margin_m, start_clear) - 1e-6
        step = math.dist(ramp.start[:3], ramp.target[:3])
        assert step <= max(LIMITS.max_step_m, LIMITS.max_vertical_step_m) + 1e-9
        samples = [ramp.at(NOW + ramp.duration_s * i / 20) for i in range(21)]
        for a, b in itertools.pairwise(samples):
            dt = ramp.duration_s / 20
            assert math.hypot(b.north_m - a.north_m, b.east_m - a.east_m) <= LIMITS.max_horizontal_speed_mps * dt + 1e-6
            assert abs(b.down_m - a.down_m) <= LIMITS.max_vertical_speed_mps * dt + 1e-6
            assert abs((b.yaw_deg - a.yaw_deg + 180) % 360 - 180) <= LIMITS.max_yaw_rate_deg_s * dt + 1e-6
        for sp in samples:
            assert fence.point_clearance((sp.north_m, sp.east_m)) >= required
            viol = fence.altitude_violation_m(sp.down_m)
            assert viol <= fence.altitude_violation_m(ramp.start[2]) + 1e-9
        # The band is never jumped: the end is inside it, or on the start's side and closer.
        end_alt, start_alt = fence.altitude_m(ramp.target[2]), fence.altitude_m(ramp.start[2])
        if fence.altitude_violation_m(ramp.target[2]) > 0 and ramp.target[2] != ramp.start[2]:
            assert (end_alt < fence.floor_m) == (start_alt < fence.floor_m)
        # The vehicle follows, with some drift; the next action starts from there.
        end = ramp.target
        pos = (end[0] + drift[k][0], end[1] + drift[k][1], end[2])
        yaw = end[3] % 360.0
        base = end


# ------------------------------------------------------------------------------ holes found by trying
def test_hover_is_approved_on_stale_telemetry_at_the_commanded_point():
    """Stopping never needs the gate's permission: with stale telemetry a hover holds the last
    commanded point (it was approved when it was sent), not wherever stale telemetry says."""
    g = _gate()
    commanded = (12.0, 3.0, -10.0, 90.0)
    d = g.evaluate(Action(kind="hover"), _state(pos=(8.0, 3.0, -10.0), age=5.0), NOW, commanded)
    assert d.approved and d.ramp is not None
    assert d.ramp.start == d.ramp.target == commanded and d.ramp.duration_s == 0.0
    assert "telemetry stale" in d.reason
    # Without a commanded point it holds the last measured pose, even if that is old.
    d = g.evaluate(Action(kind="hover"), _state(pos=(8.0, 3.0, -10.0), age=5.0), NOW)
    assert d.approved and d.ramp.target[:3] == (8.0, 3.0, -10.0)
    # Only with no position at all is there nothing to hold at (PX4 holds by itself then).
    empty = VehicleState(connected=True)
    assert not g.evaluate(Action(kind="hover"), empty, NOW).approved
    # Motion is still refused on stale telemetry.
    assert not g.evaluate(Action(kind="forward", value=1), _state(age=5.0), NOW, commanded).approved


def test_a_band_narrower_than_one_step_cannot_be_jumped():
    """Band 2..6 m; vertical targets keep the 1 m margin: 3..5 m."""
    g = _gate(floor_m=2.0, ceiling_m=6.0)
    above = _state(pos=(0, 0, -7.5))  # above the band
    d = g.evaluate(Action(kind="down", value=5.0), above, NOW)  # would end at 2.5 m: past the far edge
    assert not d.approved and "outside the altitude band" in d.reason
    assert g.evaluate(Action(kind="down", value=3.5), above, NOW).approved  # ends at 4.0 m, inside
    assert g.evaluate(Action(kind="down", value=1.0), above, NOW).approved  # 6.5 m: closer, same side
    below = _state(pos=(0, 0, -1.0))
    assert not g.evaluate(Action(kind="up", value=4.5), below, NOW).approved  # 5.5 m: jumps the inner band
    assert g.evaluate(Action(kind="up", value=2.5), below, NOW).approved  # 3.5 m: inside
    inside = _state(pos=(0, 0, -3.5))
    assert not g.evaluate(Action(kind="down", value=1.0), inside, NOW).approved  # 2.5 m: inside the margin


def test_vertical_targets_keep_a_margin_from_the_ceiling():
    """PX4 overshoots a climb by tens of centimetres: aiming at 30.0 m under a 30 m ceiling went to
    30.15 m on PX4 SITL. Targets stay vertical_margin_m (1 m) inside the band."""
    g = _gate(floor_m=2.0, ceiling_m=30.0)
    assert not g.evaluate(Action(kind="up", value=5), _state(pos=(0, 0, -25.0)), NOW).approved  # to 30.0
    assert g.evaluate(Action(kind="up", value=4), _state(pos=(0, 0, -25.0)), NOW).approved  # to 29.0
    assert not g.evaluate(Action(kind="down", value=2), _state(pos=(0, 0, -4.0)), NOW).approved  # to 2.0


def test_the_band_is_judged_from_the_measured_altitude_too():
    g = _gate(floor_m=2.0, ceiling_m=30.0)
    target_on_floor = (0.0, 0.0, -3.5, 0.0)  # the hold target is inside the band ...
    sunk = _state(pos=(0.0, 0.0, -1.0))  # ... the vehicle sank 1.5 m below it, under the floor
    assert not g.evaluate(Action(kind="forward", value=5), sunk, NOW, target_on_floor).approved


def test_containment_is_judged_from_the_measured_position_not_only_the_target():
    """The vehicle is within the tracking tolerance of a target inside the fence but is itself
    outside: moves are refused as 'outside the geofence', not approved from the target."""
    g = _gate(max_distance_from_home_m=100.0)
    target = (98.0, 0.0, -10.0, 0.0)  # 2 m inside
    blown_out = _state(pos=(102.0, 0.0, -10.0))  # 2 m outside, 4 m from the target (< 5 m tolerance)
    for action in (Action(kind="right", value=5), Action(kind="forward", value=1), Action(kind="back", value=5)):
        d = g.evaluate(action, blown_out, NOW, target)
        assert not d.approved and "outside the geofence" in d.reason, (action, d.reason)
    # Inside but near the edge: the path from where the vehicle really is must stay clear too.
    near = _state(pos=(0.0, 96.5, -10.0))  # 3.5 m from the edge
    target = (0.0, 92.0, -10.0, 0.0)  # 8 m from it, 4.5 m away from the vehicle
    d = g.evaluate(Action(kind="forward", value=20), near, NOW, target)  # along the edge, 3.5 m from it
    assert not d.approved and "of the geofence" in d.reason
