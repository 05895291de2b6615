"""JSON Schemas of the recording's ``flight_app.*`` channels (JSON message encoding): what each topic's
payload holds, with units in the field names. The recorder registers them with the channels, so a
reader (Foxglove, ``mcap``, a script) sees the structure; a test validates every message of a
simulated flight against them. The Foxglove channels use Foxglove's own protobuf schemas instead.

The schemas keep to the subset that Foxglove's and Lichtblick's JSON-Schema channel parser turns into
message definitions (:func:`viewer_problems` states the rules; a channel outside it is dropped with
"Error in topic"): every property has one ``type``, an object lists its ``properties`` (a map has an
empty list), an array's items are not arrays, and a value that may be missing is left out of the
message instead of being ``null`` (the recorder drops None values).
"""

from __future__ import annotations

from typing import Any

from flight_app.mapping.instances import InstanceParams

NUM: dict[str, Any] = {"type": "number"}
INT: dict[str, Any] = {"type": "integer"}
STR: dict[str, Any] = {"type": "string"}
BOOL: dict[str, Any] = {"type": "boolean"}


class _Optional(dict):  # type: ignore[type-arg]
    """A property that may be absent (the value was None when recorded)."""


def _opt(schema: dict[str, Any]) -> dict[str, Any]:
    return _Optional(schema)


def _map(value: dict[str, Any], description: str = "") -> dict[str, Any]:
    """An object keyed by data (label ids, ...): no fixed properties."""
    out: dict[str, Any] = {"type": "object", "properties": {}, "additionalProperties": value}
    return {**out, "description": description} if description else out


def _vec(n: int, item: dict[str, Any] = NUM) -> dict[str, Any]:
    return {"type": "array", "items": item, "minItems": n, "maxItems": n}


def _obj(title: str | None = None, *, extra: bool = False, **props: Any) -> dict[str, Any]:
    """An object with exactly these properties, required unless :func:`_opt` (``extra``: more may appear)."""
    required = sorted(k for k, v in props.items() if not isinstance(v, _Optional))
    props = {k: dict(v) for k, v in props.items()}
    out: dict[str, Any] = {"type": "object", "properties": props, "required": required}
    if not extra:
        out["additionalProperties"] = False
    if title:
        out = {"title": title, **out}
    return out


NED = _vec(3)
_HISTORY = _obj(step=INT, action=STR, verdict=STR, reason=STR, position_ned_m=_opt(NED), heading_deg=_opt(NUM))
_INSTANCES: dict[str, Any] = {
    "title": "how the landmark instances are built and judged (flight_app.mapping.instances.InstanceParams)",
    "type": "object",
    "properties": {name: NUM for name in InstanceParams.__dataclass_fields__},
    "required": sorted(InstanceParams.__dataclass_fields__),
    "additionalProperties": False,
}
_MAPPING: dict[str, Any] = {
    "voxel_m": NUM,
    "min_range_m": NUM,
    "max_range_m": NUM,
    "decimation": NUM,
    "instances": _opt(_INSTANCES),
}

#: topic -> (schema name, JSON Schema)
SCHEMAS: dict[str, tuple[str, dict[str, Any]]] = {
    "/mission": (
        "flight_app.Mission",
        _obj(
            "the instruction, its sub-goals, the planner and the mapping parameters (once, at the start)",
            instruction=STR,
            subgoals={"type": "array", "items": _obj(description=STR, landmarks={"type": "array", "items": STR})},
            label_names=_map(STR, "label id -> landmark"),
            planner=STR,
            bounds=_obj(max_step_m=NUM, max_vertical_step_m=NUM, max_turn_deg=NUM),
            **_MAPPING,
        ),
    ),
    "/mission/state": (
        "flight_app.MissionState",
        _obj("a state change (planning, flying, declared done, done, ...)", extra=True, state=STR),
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
            "the landmarks found in one frame (masks: /perception/labels, /perception/detections)",
            seq=INT,
            instances={
                "type": "array",
                "items": _obj(label=INT, phrase=STR, score=NUM, box_xyxy_px=_vec(4), pixels=INT, caption=STR),
            },
            note=STR,
            detection_labels=_opt(
                {"type": "array", "items": INT, "description": "the label of each /perception/detections index"}
            ),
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
            orientation={"type": "string", "enum": ["north-up", "heading-up"]},
            priority_labels={"type": "array", "items": INT},
            matrix_rows={
                "type": "array",
                "items": STR,
                "description": "the label matrix, one string of space-separated label ids per row, top row first",
            },
            tentative_rows=_opt(
                {
                    "type": "array",
                    "items": STR,
                    "description": "the labels of landmarks not yet confirmed, as matrix_rows (0: none)",
                }
            ),
            text=STR,
            legend=_map(STR, "label id -> landmark"),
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
            action=_opt(STR),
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
            target=_opt(_vec(4)),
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
            target_ned_m=_opt(NED),
            reached_ned_m=_opt(NED),
            final_error_m=_opt(NUM),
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
            position_ned_m=_opt(NED),
            velocity_ned_mps=_opt(NED),
            yaw_deg=_opt(NUM),
            attitude_q_wxyz=_opt(_vec(4)),
            global_latlon_alt=_opt(_vec(3)),
            flight_mode=STR,
            armed=BOOL,
            in_air=BOOL,
            battery_pct=_opt(NUM),
            gps_fix_type=INT,
            gps_satellites=INT,
            connected=BOOL,
        ),
    ),
}


def viewer_problems(schema: dict[str, Any], path: str = "") -> list[str]:
    """Why Foxglove's / Lichtblick's JSON-Schema channel parser would refuse ``schema`` (empty: it
    takes it). Its rules, as its parser applies them to every property: an object has
    ``"type": "object"`` and ``properties``; each property has exactly one ``type`` among boolean,
    string (no contentEncoding but base64), number, integer, object and array (or a ``oneOf`` of
    numeric constants); an array's items are boolean, string, number, integer or object."""
    problems: list[str] = []
    if schema.get("type") != "object":
        return [f"{path or 'the root'}: type {schema.get('type')!r}, not 'object'"]
    if not isinstance(schema.get("properties"), dict):
        return [f"{path or 'the root'}: an object without 'properties'"]
    scalar = ("boolean", "string", "number", "integer")
    for name, prop in schema["properties"].items():
        where = f"{path}.{name}" if path else name
        kind = prop.get("type")
        if "oneOf" in prop:
            if not all(isinstance(alt.get("const"), (int, float)) for alt in prop["oneOf"]):
                problems.append(f"{where}: oneOf alternatives must be numeric constants")
        elif not isinstance(kind, str):
            problems.append(f"{where}: needs one 'type', has {kind!r}" + (" (anyOf)" if "anyOf" in prop else ""))
        elif kind == "string" and prop.get("contentEncoding") not in (None, "base64"):
            problems.append(f"{where}: contentEncoding {prop['contentEncoding']!r}")
        elif kind == "object":
            problems += viewer_problems(prop, where)
        elif kind == "array":
            item = prop.get("items", {})
            if item.get("type") == "object":
                problems += viewer_problems(item, f"{where}[]")
            elif item.get("type") not in scalar or item.get("contentEncoding") is not None:
                problems.append(f"{where}: array items of type {item.get('type')!r}")
        elif kind not in scalar:
            problems.append(f"{where}: type {kind!r}")
    return problems
