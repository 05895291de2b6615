"""The approved PX4 parameter profile: what the pre-flight check (flight/preflight.py) insists on
and ``safety-check --apply-profile`` writes, and the floors a config may not weaken. Pure data; the
config's ``px4_profile`` section validates against it."""

from __future__ import annotations

#: The approved PX4 parameter profile: what the pre-flight check insists on and ``--apply-profile``
#: writes. Integers are INT32 parameters, floats FLOAT (PX4 refuses the wrong type).
DEFAULT_PX4_PROFILE: dict[str, int | float] = {
    "COM_OF_LOSS_T": 1.0,  # offboard stream lost for 1 s -> COM_OBL_RC_ACT
    "COM_OBL_RC_ACT": 5,  # ... -> Hold (not Position, impossible without RC)
    "NAV_DLL_ACT": 2,  # data link lost -> Return
    "NAV_RCL_ACT": 2,  # RC lost -> Return
    "COM_LOW_BAT_ACT": 3,  # return at critical, land at emergency battery
    "GF_ACTION": 3,  # PX4 fence breach -> Return
    # PX4's cylinder is around home, which PX4 moves to each landing spot: 250 m holds the app's
    # 100 m fence (around the fixed local origin) plus its margin from anywhere inside that fence.
    "GF_MAX_HOR_DIST": 250.0,
    "GF_MAX_VER_DIST": 40.0,
    "MPC_XY_VEL_MAX": 5.0,
    "MPC_Z_VEL_MAX_UP": 2.0,
    "MPC_Z_VEL_MAX_DN": 1.5,
    "RTL_RETURN_ALT": 25.0,  # PX4's return climbs here: below the app's 30 m ceiling with room for overshoot
}


#: PX4's failsafe parameters and what the app lets a config choose for each (like the HARD_*
#: ceilings): enumerations list the allowed values with their meaning; floats give (low, high]. A
#: config may make a failsafe stricter, never switch it off.
PX4_FAILSAFE_FLOORS: dict[str, dict[int, str] | tuple[float, float]] = {
    "COM_OF_LOSS_T": (0.0, 2.0),  # offboard loss noticed within 2 s at most
    "COM_OBL_RC_ACT": {3: "Return", 4: "Land", 5: "Hold"},  # not Position / Altitude / Manual (need RC)
    "NAV_DLL_ACT": {1: "Hold", 2: "Return", 3: "Land"},  # not 0 (disabled)
    "NAV_RCL_ACT": {1: "Hold", 2: "Return", 3: "Land"},  # not 0 (disabled)
    "COM_LOW_BAT_ACT": {1: "Return", 2: "Land", 3: "Return at critical, land at emergency"},  # not 0 (warning)
    "GF_ACTION": {2: "Hold", 3: "Return", 5: "Land"},  # not 0 (none) or 1 (warning)
    "GF_MAX_HOR_DIST": (0.0, 10_000.0),  # 0 switches PX4's cylinder off
    "GF_MAX_VER_DIST": (0.0, 10_000.0),
}


def px4_value_meaning(name: str, value: float) -> str:
    """``GF_ACTION 3 (Return)`` for the enumerated failsafe parameters, else the value alone."""
    allowed = PX4_FAILSAFE_FLOORS.get(name)
    shown = f"{value:g}" if isinstance(value, float) else str(value)
    if isinstance(allowed, dict):
        meaning = allowed.get(int(value)) if float(value).is_integer() else None
        return f"{shown} ({meaning or 'not allowed'})"
    return shown
