"""Logging: JSON lines off a terminal, console on one, flight id on every record, secrets masked."""

import io
import json

from pydantic import SecretStr

from flight_app.logs import configure_logging, get_logger, register_secret


class _Tty(io.StringIO):
    def isatty(self) -> bool:
        return True


def test_json_lines_with_flight_id_and_secrets_masked():
    buf = io.StringIO()
    fid = configure_logging(stream=buf, flight_id="F-1")
    assert fid == "F-1"
    register_secret("sk-live-123456")
    log = get_logger("test")
    log.info("llm.request", api_key="sk-live-123456", url="https://x/?key=sk-live-123456", key2=SecretStr("zz"))
    log.debug("hidden")  # below the default level
    lines = buf.getvalue().splitlines()
    assert len(lines) == 1
    rec = json.loads(lines[0])
    assert rec["flight_id"] == "F-1" and rec["event"] == "llm.request" and rec["level"] == "info"
    assert rec["component"] == "test" and "timestamp" in rec
    assert "sk-live-123456" not in lines[0]
    assert rec["api_key"] == "***" and rec["key2"] == "***"


def test_console_on_a_terminal_and_new_flight_ids():
    buf = _Tty()
    a = configure_logging(stream=buf)
    get_logger("t").warning("camera.stale", age_s=1.5)
    assert "camera.stale" in buf.getvalue() and not buf.getvalue().lstrip().startswith("{")
    assert a in buf.getvalue()
    assert configure_logging(stream=io.StringIO()) != a


def test_loggers_made_before_configuration_follow_it():
    early = get_logger("early")  # as modules do at import time
    buf = io.StringIO()
    configure_logging(stream=buf, flight_id="F-2")
    early.info("late.event")
    assert json.loads(buf.getvalue())["flight_id"] == "F-2"


def test_ground_station_text_is_one_ascii_line_cut_at_a_word():
    from flight_app.vehicle.base import STATUS_TEXT_MAX_CHARS, gcs_text

    assert gcs_text("flight-app:  fly to the\n café") == "flight-app: fly to the cafe"
    long = "rejected forward 20: the end point is 3.2 m outside the geofence " * 4
    cut = gcs_text(long)
    assert len(cut) <= STATUS_TEXT_MAX_CHARS and cut.endswith("...") and long.startswith(cut[:-3])
    assert not cut[:-3].endswith(" ") and cut[:-3].split()[-1] in long.split()  # a whole word


def test_under_systemd_each_line_carries_its_journal_priority():
    import json

    buf = io.StringIO()
    configure_logging(stream=buf, fmt="json", journal=True)
    log = get_logger("t")
    log.info("hello")
    log.warning("careful")
    log.error("broken")
    lines = buf.getvalue().splitlines()
    assert [ln[:3] for ln in lines] == ["<6>", "<4>", "<3>"]
    assert json.loads(lines[1][3:])["event"] == "careful"
    buf = io.StringIO()
    configure_logging(stream=buf, fmt="json", journal=False)
    get_logger("t").warning("plain")
    assert buf.getvalue().startswith("{")
