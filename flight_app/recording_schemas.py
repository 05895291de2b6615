"""JSON Schemas of the recording's ``flight_app.*`` channels (JSON message encoding): what each topic's
payload holds, with units in the field names. The recorder registers them with the channels, so a
reader (Foxglove, ``mcap``, a script) sees the structure; a test validates every message of a
simulated flight against them. The Foxglove channels use Foxglove's own protobuf schemas instead.
"""

from __future__ import annotations

from typing import Any

NUM: dict[str, Any] = {"type": "number"}
INT: dict[str, Any] = {"type": "integer"}
STR: dict[str, Any] = {"type": "string"}
BOOL: dict[str, Any] = {"type": "boolean"}


def _or_null(schema: dict[str, Any]) -> dict[str, Any]:
    return {"anyOf": [schema, {"type": "null"}]}


def _vec(n: int, item: dict[str, Any] = NUM) -> dict[str, Any]:
    return {"type": "array", "items": item, "minItems": n, "maxItems": n}


def _obj(title: str | None = None, *, extra: bool = False, **props: Any) -> dict[str, Any]:
    """An object with exactly these properties, all required (``extra``: more may appear)."""
    out: dict[str, Any] = {"type": "object", "properties": props, "required": sorted(props)}
    if not extra:
        out["additionalProperties"] = False
    if title:
        out = {"title": title, **out}
    return out


NED = _vec(3)
_HISTORY = _obj(step=INT, action=STR, verdict=STR, reason=STR, position_ned_m=_or_null(NED), heading_deg=_or_null(NUM))
_MAPPING: dict[str, Any] = {"voxel_m": NUM, "min_range_m": NUM, "max_range_m": NUM, "decimation": NUM}

#: topic -> (schema name, JSON Schema)
SCHEMAS: dict[str, tuple[str, dict[str, Any]]] = {
    "/mission": (
        "flight_app.Mission",
        _obj(
            "the instruction, its sub-goals, the planner and the mapping parameters (once, at the start)",
            instruction=STR,
            subgoals={"type": "array", "items": _obj(description=STR, landmarks={"type": "array", "items": STR})},
            label_names={"type": "object", "additionalProperties": STR, "description": "label id -> landmark"},
            planner=STR,
            bounds=_obj(max_step_m=NUM, max_vertical_step_m=NUM, max_turn_deg=NUM),
            **_MAPPING,
        ),
    ),
    "/mission/state": (
        "flight_app.MissionState",
        _obj("a state change (planning, flying, goal reached, done, ...)", extra=True, state=STR),
    ),
    "/mission/error": ("flight_app.MissionError", _obj("a stage that crashed", stage=STR, error=STR)),
    "/camera/frame": (
        "flight_app.CameraFrame",
        _obj(
            "one camera frame: what /camera/* at this time belong to",
            seq=INT,
            t_s=NUM,
            width=INT,
            height=INT,
            has_pose=BOOL,
            distortion_model={"type": "string", "description": "librealsense's name (none, brown_conrady, ...)"},
            distortion_coeffs={"type": "array", "items": NUM},
        ),
    ),
    "/camera/mount": (
        "flight_app.CameraMount",
        _obj("the camera on the airframe (body FRD)", offset_frd_m=NED, yaw_deg=NUM, pitch_deg=NUM, roll_deg=NUM),
    ),
    "/perception": (
        "flight_app.Perception",
        _obj(
            "the landmarks found in one frame (masks: /perception/labels)",
            seq=INT,
            instances={
                "type": "array",
                "items": _obj(label=INT, phrase=STR, score=NUM, box_xyxy_px=_vec(4), pixels=INT, caption=STR),
            },
            note=STR,
        ),
    ),
    "/stmr": (
        "flight_app.Stmr",
        _obj(
            "the STMR window the planner was given",
            step=INT,
            center_ned=_vec(3),
            heading_deg=NUM,
            cells=INT,
            cell_m=NUM,
            orientation={"enum": ["north-up", "heading-up"]},
            priority_labels={"type": "array", "items": INT},
            matrix={"type": "array", "items": {"type": "array", "items": INT}},
            text=STR,
            legend={"type": "object", "additionalProperties": STR},
        ),
    ),
    "/planner/reply": (
        "flight_app.PlannerReply",
        _obj(
            "one planner decision with its prompt and reply",
            step=INT,
            planner=STR,
            prompt_version=STR,
            prompt=STR,
            raw_reply=STR,
            action=_or_null(STR),
            reason=STR,
            thought=STR,
            latency_s=NUM,
            request=_obj(
                statuses={"type": "array", "items": STR},
                position_ned_m=NED,
                heading_deg=NUM,
                altitude_m=NUM,
                history={"type": "array", "items": _HISTORY},
            ),
        ),
    ),
    "/safety/decision": (
        "flight_app.SafetyDecision",
        _obj(
            "the gate's verdict on one action",
            action=STR,
            kind=STR,
            reason=STR,
            target=_or_null(_vec(4)),
        ),
    ),
    "/actions": (
        "flight_app.ActionOutcome",
        _obj(
            "how one action ended",
            step=INT,
            action=STR,
            verdict=STR,
            reason=STR,
            target_ned_m=_or_null(NED),
            reached_ned_m=_or_null(NED),
            final_error_m=_or_null(NUM),
            duration_s=NUM,
        ),
    ),
    "/setpoints": (
        "flight_app.Setpoint",
        _obj("one position setpoint (NED m, yaw deg)", n=NUM, e=NUM, d=NUM, yaw_deg=NUM),
    ),
    "/failsafe": ("flight_app.Failsafe", _obj("a failsafe decision", action=STR, cause=STR, reason=STR)),
    "/vehicle/telemetry": (
        "flight_app.Telemetry",
        _obj(
            "the vehicle as the app saw it (local NED)",
            position_ned_m=_or_null(NED),
            velocity_ned_mps=_or_null(NED),
            yaw_deg=_or_null(NUM),
            attitude_q_wxyz=_or_null(_vec(4)),
            global_latlon_alt=_or_null(_vec(3)),
            flight_mode=STR,
            armed=BOOL,
            in_air=BOOL,
            battery_pct=_or_null(NUM),
            gps_fix_type=INT,
            gps_satellites=INT,
            connected=BOOL,
        ),
    ),
}
