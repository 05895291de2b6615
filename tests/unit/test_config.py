"""Configuration: defaults, the shipped example, env overrides, hard ceilings, clear errors."""

from pathlib import Path

import pydantic
import pytest

from flight_app.config import (
    HARD_MAX_STEP_M,
    AppConfig,
    ConfigError,
    config_to_toml_dict,
    find_config_file,
    load_config,
    unknown_env_variables,
)
from flight_app.px4_profile import px4_value_meaning

EXAMPLE = Path(__file__).resolve().parents[2] / "config" / "flight-app.example.toml"


def _write(tmp_path: Path, text: str) -> Path:
    p = tmp_path / "c.toml"
    p.write_text(text)
    return p


def _error(path: Path) -> str:
    with pytest.raises(ConfigError) as exc:
        load_config(path)
    return str(exc.value)


def test_defaults_connect_to_sitl_with_the_default_fence():
    c = load_config(None)
    assert c.vehicle.url == "udpin://0.0.0.0:14540"
    assert c.safety.geofence.max_distance_from_home_m == 100.0
    assert c.safety.geofence.ceiling_m == 30.0
    assert c.mapping.stmr_cells == 20 and c.mapping.stmr_cell_m == 5.0
    assert c.perception.match_threshold == 0.8


def test_shipped_example_is_valid_and_sets_values():
    c = load_config(EXAMPLE)
    assert c.camera.source == "realsense" and c.camera.decimation is None  # the automatic choice
    assert c.planner.kind == "llm"
    assert c.px4_profile.params["GF_ACTION"] == 3 and isinstance(c.px4_profile.params["GF_ACTION"], int)
    assert isinstance(c.px4_profile.params["COM_OF_LOSS_T"], float)


def test_config_is_frozen():
    c = load_config(None)
    with pytest.raises(pydantic.ValidationError):
        c.safety.limits.max_step_m = 40.0  # type: ignore[misc]


def test_unknown_key_is_named(tmp_path):
    p = _write(tmp_path, "[safety.limits]\nmax_stepp_m = 5\n")
    with pytest.raises(ConfigError) as exc:
        load_config(p)
    assert "safety.limits.max_stepp_m: unknown key" in str(exc.value)


def test_bad_value_names_key_value_and_what_is_allowed(tmp_path):
    p = _write(tmp_path, '[camera]\nsource = "webcam"\n[safety.limits]\nmax_horizontal_speed_mps = -1\n')
    msg = _error(p)
    assert "camera.source" in msg and "'webcam'" in msg and "'realsense'" in msg
    assert "safety.limits.max_horizontal_speed_mps" in msg and "greater than 0" in msg and "-1" in msg


def test_hard_ceilings_cannot_be_loosened(tmp_path):
    p = _write(tmp_path, f"[safety.limits]\nmax_step_m = {HARD_MAX_STEP_M + 1}\n")
    assert "less than or equal to 50" in _error(p)
    p = _write(tmp_path, "[safety.geofence]\nceiling_m = 500\n")
    assert "ceiling_m" in _error(p)
    # Tightening is fine.
    p = _write(tmp_path, "[safety.limits]\nmax_step_m = 5\n")
    assert load_config(p).safety.limits.max_step_m == 5


@pytest.mark.parametrize(
    ("text", "match"),
    [
        ("[safety.geofence]\nfloor_m = 40\nceiling_m = 30\n", "floor_m"),
        ("[safety.geofence]\npolygon_ned_m = [[0.0, 0.0], [1.0, 1.0]]\n", "at least 3 vertices"),
        ("[camera]\ndepth_min_m = 5\ndepth_max_m = 2\n", "depth_min_m"),
        ("[failsafe]\nbattery_land_pct = 40\n", "battery_land_pct"),
        ('[vehicle]\nurl = "udp://:14540"\n', "udp:// is deprecated"),
        ('[perception]\nbackend = "remote"\n', "remote_url"),
        ("[px4_profile.params]\ngf_action = 3\n", "not a PX4 parameter name"),
        ("[camera]\nwidth_px = nan\n", "width_px"),
        # Take-off above the ceiling (it flew to 37.9 m under a 30 m ceiling) or below the floor.
        ("[vehicle]\ntakeoff_altitude_m = 40\n", "takeoff_altitude_m .* inside the altitude band"),
        ("[vehicle]\ntakeoff_altitude_m = 1.5\n", "takeoff_altitude_m .* inside the altitude band"),
        # Fences that are "valid" only on paper.
        ("[safety.geofence]\npolygon_ned_m = [[0, 0], [10, 10], [0, 10], [10, 0]]\n", "crosses itself"),
        ("[safety.geofence]\npolygon_ned_m = [[-50, -50], [1e308, 0], [50, 50]]\n", "reaches"),
        ("[safety.geofence]\npolygon_ned_m = [[-50, -50], [-50, -50], [50, 50], [50, -50]]\n", "same point"),
        ("[safety.geofence]\npolygon_ned_m = [[-50, -50], [0, 0], [50, 50], [50, -50]]\n", "on the line"),
        ("[safety.geofence]\npolygon_ned_m = [[-50, 0], [0, 0], [50, 0]]\n", "on the line"),
        ("[safety.geofence]\npolygon_latlon_deg = [[47.0, 8.0], [47.0, 8.0], [47.001, 8.001]]\n", "same point"),
        ("[safety.geofence]\npolygon_latlon_deg = [[47.0, 8.0], [47.5, 8.0], [47.5, 8.5]]\n", "reaches"),
        ('[camera]\nsource = "realsense"\n', "ground_truth' works only with the simulated camera"),
        ("[safety.geofence]\nmax_distance_from_home_m = 245\n", "beyond the profile's GF_MAX_HOR_DIST"),
        # A fence that leaves out where PX4 starts (and home is, before the first flight).
        ("[safety.geofence]\npolygon_ned_m = [[10, 10], [10, 60], [60, 60], [60, 10]]\n", "local origin"),
    ],
)
def test_cross_field_checks(tmp_path, text, match):
    with pytest.raises(ConfigError, match=match):
        load_config(_write(tmp_path, text))


@pytest.mark.parametrize(
    ("text", "line"),
    [
        ("[safety.limits]\nmax_step_m = true\n", "safety.limits.max_step_m: must be a number, got True (a boolean)"),
        ('[safety.limits]\nmax_step_m = "20"\n', "safety.limits.max_step_m: must be a number, got '20' (a string)"),
        ("[recorder]\nenabled = 1\n", "recorder.enabled: must be a boolean, got 1 (a number)"),
        ('[recorder]\nenabled = "yes"\n', "recorder.enabled: must be a boolean, got 'yes' (a string)"),
        ("[recorder]\ndirectory = 5\n", "recorder.directory: must be a string (a path), got 5 (a number)"),
        ("[planner.llm]\nmodel = 7\n", "planner.llm.model: must be a string, got 7 (a number)"),
        ("[camera]\nfps = 30.0\n", "camera.fps: must be an integer, got 30.0 (a number)"),
        (
            "[safety.geofence]\npolygon_ned_m = [[-5, -5], [-5, true], [5, 5]]\n",
            "safety.geofence.polygon_ned_m[1][1]: must be a number, got True (a boolean)",
        ),
        (
            "[px4_profile.params]\nGF_ACTION = true\n",
            "px4_profile.params.GF_ACTION: must be an integer, got True (a boolean)",
        ),
    ],
)
def test_values_are_not_coerced_between_booleans_strings_and_numbers(tmp_path, text, line):
    with pytest.raises(ConfigError) as info:
        load_config(_write(tmp_path, text))
    assert str(info.value).splitlines()[1:] == [f"  {line}"]


def test_numbers_may_be_written_as_integers_and_the_environment_is_text(tmp_path, monkeypatch):
    config = load_config(_write(tmp_path, "[safety.limits]\nmax_step_m = 15\n"))
    assert config.safety.limits.max_step_m == 15.0
    monkeypatch.setenv("FLIGHT_APP_RECORDER__ENABLED", "false")
    assert load_config(_write(tmp_path, "")).recorder.enabled is False


def test_environment_overrides_the_file(tmp_path, monkeypatch):
    p = _write(tmp_path, '[planner.llm]\nmodel = "from-file"\n[safety.limits]\nmax_step_m = 10\n')
    monkeypatch.setenv("FLIGHT_APP_PLANNER__LLM__MODEL", "from-env")
    monkeypatch.setenv("FLIGHT_APP_SAFETY__GEOFENCE__CEILING_M", "25")
    c = load_config(p)
    assert c.planner.llm.model == "from-env"
    assert c.safety.geofence.ceiling_m == 25.0
    assert c.safety.limits.max_step_m == 10.0
    monkeypatch.setenv("FLIGHT_APP_SAFETY__LIMITS__MAX_STEP_M", "999")
    with pytest.raises(ConfigError, match="max_step_m"):
        load_config(p)


def test_secrets_are_masked_in_dumps_and_errors(tmp_path, monkeypatch):
    monkeypatch.setenv("FLIGHT_APP_PLANNER__LLM__API_KEY", "sk-very-secret")
    c = load_config(None)
    assert c.planner.llm.api_key is not None and c.planner.llm.api_key.get_secret_value() == "sk-very-secret"
    assert "sk-very-secret" not in str(config_to_toml_dict(c))
    assert "sk-very-secret" not in repr(c)
    p = _write(tmp_path, "[planner.llm]\napi_key = 12345\n")
    monkeypatch.delenv("FLIGHT_APP_PLANNER__LLM__API_KEY")
    msg = _error(p)
    assert "planner.llm.api_key" in msg and "12345" not in msg


def test_unreadable_and_invalid_files(tmp_path):
    with pytest.raises(ConfigError, match="cannot read"):
        load_config(tmp_path / "missing.toml")
    with pytest.raises(ConfigError, match="not valid TOML"):
        load_config(_write(tmp_path, "[camera\n"))


def test_defaults_round_trip_through_toml(tmp_path):
    import tomli_w

    data = config_to_toml_dict(AppConfig())
    p = _write(tmp_path, tomli_w.dumps(data))
    assert config_to_toml_dict(load_config(p)) == data
    assert data["recorder"]["directory"] == str(Path.cwd() / "recordings")  # what the default means here


def test_relative_paths_in_the_file_resolve_next_to_it(tmp_path, monkeypatch):
    monkeypatch.chdir("/")
    p = _write(tmp_path, '[perception]\nmanifest = "models/manifest.toml"\n[recorder]\ndirectory = "/data/rec"\n')
    config = load_config(p)
    assert config.perception.manifest == tmp_path / "models/manifest.toml"
    assert config.recorder.directory == Path("/data/rec")  # absolute stays
    assert load_config(None).perception.manifest == Path("models/manifest.toml")  # a default: the cwd's


def test_the_config_file_is_found_by_env_then_system_then_user_path(tmp_path):
    system = tmp_path / "etc/flight-app.toml"
    user = tmp_path / "xdg/flight-app/flight-app.toml"
    env = {"XDG_CONFIG_HOME": str(tmp_path / "xdg"), "HOME": str(tmp_path)}
    assert find_config_file(env, system) is None
    user.parent.mkdir(parents=True)
    user.write_text("")
    assert find_config_file(env, system) == user
    system.parent.mkdir(parents=True)
    system.write_text("")
    assert find_config_file(env, system) == system
    named = _write(tmp_path, "")
    assert find_config_file({**env, "FLIGHT_APP_CONFIG": str(named)}, system) == named
    with pytest.raises(ConfigError, match=r"FLIGHT_APP_CONFIG=.*no such file"):
        find_config_file({**env, "FLIGHT_APP_CONFIG": str(tmp_path / "missing.toml")}, system)


@pytest.mark.parametrize(
    ("params", "match"),
    [
        ("GF_ACTION = 0", "GF_ACTION = 0 weakens a PX4 failsafe"),
        ("GF_ACTION = 1", "weakens"),
        ("NAV_DLL_ACT = 0", "NAV_DLL_ACT = 0 weakens"),
        ("COM_OBL_RC_ACT = 0", "COM_OBL_RC_ACT = 0 weakens"),
        ("NAV_RCL_ACT = 0", "weakens"),
        ("COM_LOW_BAT_ACT = 0", "weakens"),
        ("GF_MAX_HOR_DIST = 0.0", "GF_MAX_HOR_DIST = 0 weakens"),
        ("COM_OF_LOSS_T = 30.0", "COM_OF_LOSS_T = 30 weakens"),
        ("NAV_DLL_ACT = 2.0", "INT32 parameter"),
        ("GF_MAX_HOR_DIST = 120", "FLOAT parameter"),
    ],
)
def test_the_profile_may_not_switch_a_px4_failsafe_off(tmp_path, params, match):
    with pytest.raises(ConfigError, match=match):
        load_config(_write(tmp_path, f"[px4_profile.params]\n{params}\n"))


def test_the_profile_merges_over_the_approved_one_and_may_be_stricter(tmp_path):
    # An empty table used to replace the profile and check nothing.
    empty = load_config(_write(tmp_path, "[px4_profile]\nparams = {}\n"))
    assert empty.px4_profile.params == AppConfig().px4_profile.params
    stricter = load_config(_write(tmp_path, "[px4_profile.params]\nNAV_DLL_ACT = 3\nCOM_OF_LOSS_T = 0.5\n"))
    assert stricter.px4_profile.params["NAV_DLL_ACT"] == 3 and stricter.px4_profile.params["GF_ACTION"] == 3


def test_environment_typos_and_bad_json_are_errors(tmp_path, monkeypatch):
    monkeypatch.setenv("FLIGHT_APP_SAFETY_GEOFENCE__CEILING_M", "500")  # one "_" short: used to be ignored
    monkeypatch.setenv("FLIGHT_APP_FOO", "1")
    msg = _error(None)
    assert "FLIGHT_APP_SAFETY_GEOFENCE__CEILING_M: unknown FLIGHT_APP_ variable" in msg and "FLIGHT_APP_FOO" in msg
    monkeypatch.delenv("FLIGHT_APP_SAFETY_GEOFENCE__CEILING_M")
    monkeypatch.delenv("FLIGHT_APP_FOO")
    monkeypatch.setenv("FLIGHT_APP_SAFETY", "{not json")
    assert "environment" in _error(None)
    monkeypatch.delenv("FLIGHT_APP_SAFETY")
    monkeypatch.setenv("FLIGHT_APP_PX4_PROFILE__PARAMS__GF_ACTION", "3")  # a dict key: allowed
    monkeypatch.setenv("FLIGHT_APP_CONFIG", "/etc/flight-app/flight-app.toml")  # not a config key
    monkeypatch.setenv("FLIGHT_APP_HOME", "/opt/flight-app")  # field-launch.sh's, inherited by its commands
    monkeypatch.setenv("FLIGHT_APP_STATE", "/var/lib/flight-app")
    assert unknown_env_variables() == []


def test_px4_values_are_shown_with_their_meaning():
    assert px4_value_meaning("GF_ACTION", 3) == "3 (Return)"
    assert px4_value_meaning("NAV_DLL_ACT", 0) == "0 (not allowed)"
    assert px4_value_meaning("MPC_XY_VEL_MAX", 5.0) == "5"


def test_mapping_decimation_is_2_only_where_frames_are_dense():
    from flight_app.mission.app import mapping_decimation

    assert mapping_decimation(AppConfig(camera={"width_px": 640, "height_px": 480})) == 2
    assert mapping_decimation(AppConfig(camera={"width_px": 320, "height_px": 240})) == 1  # the simulator's
    assert mapping_decimation(AppConfig(mapping={"voxel_m": 0.25})) == 1
    assert mapping_decimation(AppConfig(camera={"decimation": 3})) == 3
