"""Flight recorder and replay: bit-exact round trip, damaged files, back-pressure, disk guard, and a
simulated flight that replay reproduces."""

from __future__ import annotations

import json
import subprocess
import sys

import numpy as np
import pytest
from foxglove_schemas_protobuf.CameraCalibration_pb2 import CameraCalibration
from foxglove_schemas_protobuf.PoseInFrame_pb2 import PoseInFrame
from foxglove_schemas_protobuf.RawImage_pb2 import RawImage

from flight_app.mapping.geometry import CameraMount, Intrinsics, Pose
from flight_app.mapping.pipeline import MappingParams, MappingPipeline
from flight_app.recording.reader import decode_image, read_messages
from flight_app.recording.replay import replay
from flight_app.recording.writer import IMAGE_TOPICS, FlightRecorder, stmr_payload
from flight_app.sim.camera import SimCamera, d435_like_intrinsics
from flight_app.sim.world import generate_world
from flight_app.sources.frames import depth_to_mm

INTR = Intrinsics(32, 24, 25.0, 25.0, 16.0, 12.0)


def _frame(k):
    rng = np.random.default_rng(k)
    rgb = rng.integers(0, 255, (24, 32, 3), dtype=np.uint8)
    depth = rng.uniform(0.5, 30.0, (24, 32)).astype(np.float32)
    return rgb, depth


def test_depth_and_decisions_come_back_bit_exact(tmp_path):
    path = tmp_path / "f.mcap"
    decision = {"action": "forward 10", "verdict": "rejected", "reason": "geofence", "value": 0.1 + 0.2}
    with FlightRecorder(path, image_format="png") as rec:
        for k in range(3):
            rgb, depth = _frame(k)
            rec.record_frame(
                k, 100.0 + k, rgb, depth, INTR, Pose.from_euler_deg((k, 0, -10), 30.0), labels=np.full((24, 32), 2)
            )
        rec.record("/safety/decision", 103.0, decision)
        rec.record_log(103.5, "warning", "camera stale")
    msgs = list(read_messages(path))
    depths = [decode_image(m.data) for m in msgs if m.topic == "/camera/depth"]
    colors = [decode_image(m.data) for m in msgs if m.topic == "/camera/color"]
    for k in range(3):
        rgb, depth = _frame(k)
        np.testing.assert_array_equal(depths[k], depth_to_mm(depth))
        np.testing.assert_array_equal(colors[k], rgb)  # PNG colour is lossless too
    assert [m.data for m in msgs if m.topic == "/safety/decision"] == [decision]
    log = next(m.data for m in msgs if m.topic == "/log")
    assert log["level"] == 3 and log["message"] == "camera stale"
    pose = next(m.data for m in msgs if m.topic == "/camera/pose")
    assert pose["frame_id"] == "ned" and pose["pose"]["position"]["z"] == -10.0
    assert rec.report.messages == len(msgs) and not rec.report.dropped


def test_a_truncated_file_replays_up_to_the_cut(tmp_path):
    path = tmp_path / "f.mcap"
    with FlightRecorder(path, image_format="png", chunk_size=4096) as rec:
        for k in range(40):
            rgb, depth = _frame(k)
            rec.record_frame(k, float(k), rgb, depth, INTR, Pose.from_euler_deg((k, 0, -10), 0.0))
    data = path.read_bytes()
    cut = tmp_path / "cut.mcap"
    cut.write_bytes(data[: len(data) // 2])
    errors = []
    got = [m for m in read_messages(cut, errors) if m.topic == "/camera/depth"]
    assert 5 < len(got) < 40
    assert len(errors) == 1 and "byte offset" in str(errors[0]) and 0 < errors[0].offset <= len(data) // 2
    report = replay(cut)
    assert report.frames >= len(got) - 1 and report.error is not None and report.error_offset is not None
    with pytest.raises(Exception, match="byte offset"):
        list(read_messages(cut))


def test_a_full_queue_drops_and_counts_instead_of_blocking(tmp_path):
    rec = FlightRecorder(tmp_path / "f.mcap", queue_size=8)
    for k in range(50):  # not started: nothing drains the queue
        rec.record("/actions", float(k), {"k": k})
    rec.start()
    report = rec.stop()
    assert report.dropped == {"/actions": 42} and report.messages >= 8


def test_low_disk_stops_images_but_keeps_decisions(tmp_path):
    with FlightRecorder(tmp_path / "f.mcap", min_free_disk_mb=10**9) as rec:
        rgb, depth = _frame(0)
        rec.record_frame(0, 1.0, rgb, depth, INTR, Pose.from_euler_deg((0, 0, -10), 0.0))
        rec.record("/actions", 2.0, {"a": 1})
    topics = [m.topic for m in read_messages(tmp_path / "f.mcap")]
    assert "/actions" in topics and "/camera/pose" in topics and "/camera/depth" not in topics
    assert rec.report.disk_low_dropped == 3


def _simulated_flight(path, steps=8):
    """Camera frames along a path over the generated town, ground-truth labels for two landmark
    captions, the mapping pipeline, and an STMR per step: what the mission runtime records."""
    world = generate_world(2)
    label_of = {"asphalt road": 1, "green tree": 2}
    lut = np.zeros(max(world.captions) + 1, np.uint8)
    for inst, cap in world.captions.items():
        lut[inst] = label_of.get(cap, 0)
    pose = {"p": Pose.from_euler_deg((-30.0, -40.0, -12.0), yaw_deg=0.0)}
    cam = SimCamera(
        world, lambda: pose["p"], intrinsics=d435_like_intrinsics(160, 120), mount=CameraMount(pitch_deg=-40.0)
    )
    params = MappingParams(voxel_m=1.0, max_range_m=25.0, decimation=2)
    pipeline = MappingPipeline(params, cam.mount, {1: "asphalt road", 2: "green tree"})
    with FlightRecorder(path, image_format="jpeg") as rec:
        rec.record("/mission", 0.0, {**params.as_dict(), "label_names": {"1": "asphalt road", "2": "green tree"}})
        rec.record_mount(0.0, cam.mount)
        for step in range(steps):
            pose["p"] = Pose.from_euler_deg((-30.0 + 6 * step, -40.0 + 2 * step, -12.0), yaw_deg=20.0 * step)
            frame = cam.render_now(pose["p"])
            labels = lut[frame.instance]
            pipeline.add_frame(frame.depth_m, frame.intrinsics, frame.pose, labels)
            rec.record_frame(frame.seq, frame.t_s, frame.rgb, frame.depth_m, frame.intrinsics, frame.pose, labels)
            s = pipeline.map.stmr(frame.pose.position_ned_m, heading_deg=frame.pose.yaw_deg, priority_labels=(2,))
            rec.record("/stmr", frame.t_s, stmr_payload(s, step=step, priority_labels=(2,)))
    return pipeline


def test_a_simulated_flight_is_reproduced_by_replay(tmp_path):
    path = tmp_path / "flight.mcap"
    pipeline = _simulated_flight(path)
    assert pipeline.map.voxel_count > 500
    report = replay(path)
    assert report.frames == 8 and report.stmr_compared == 8
    assert report.reproduced, report.differences
    assert (
        np.asarray(json.loads(json.dumps(pipeline.map.stmr((0.0, 0.0, -12.0), heading_deg=0.0).matrix.tolist()))) != 0
    ).any()
    out = subprocess.run(
        [sys.executable, "-m", "flight_app", "replay", str(path), "--json"], capture_output=True, text=True, check=False
    )
    assert out.returncode == 0, out.stderr[-2000:]
    assert json.loads(out.stdout)["stmr_identical"] == 8


def test_replay_of_a_missing_file_is_a_usage_error(tmp_path):
    out = subprocess.run(
        [sys.executable, "-m", "flight_app", "replay", str(tmp_path / "none.mcap")],
        capture_output=True,
        text=True,
        check=False,
    )
    assert out.returncode == 2 and "no recording" in out.stderr


def test_replay_runs_perception_again_with_another_model(tmp_path):
    """Recorded with nothing labelled; replayed through the (tiny) ONNX detector, whose box lands in
    the map, so the STMR differs from what was flown, and the report says so."""
    from flight_app.perception.onnx_models import OnnxPerceptor
    from flight_app.testing.models import write_tiny_models

    intr = Intrinsics(64, 48, 40.0, 40.0, 32.0, 24.0)
    path = tmp_path / "f.mcap"
    pipe = MappingPipeline(MappingParams(), CameraMount(pitch_deg=-45.0), {1: "radio tower"})
    pose = Pose.from_euler_deg((0.0, 0.0, -10.0), 0.0)
    depth = np.full((48, 64), 12.0, np.float32)
    with FlightRecorder(path, image_format="png") as rec:
        rec.record("/mission", 99.0, {"label_names": {"1": "radio tower"}, **pipe.params.as_dict()})
        rec.record_mount(99.0, pipe.mount)
        rec.record_frame(1, 100.0, np.zeros((48, 64, 3), np.uint8), depth, intr, pose, np.zeros((48, 64), np.uint8))
        pipe.add_frame(depth, intr, pose, np.zeros((48, 64), np.uint8))
        s = pipe.map.stmr((0.0, 0.0, -10.0), heading_deg=0.0, priority_labels=(1,))
        rec.record("/stmr", 101.0, stmr_payload(s, step=0, priority_labels=(1,)))
    assert replay(path).reproduced  # the recorded labels give the recorded STMR
    again = replay(path, OnnxPerceptor(write_tiny_models(tmp_path / "m"), providers=("cpu",)))
    assert again.frames_perceived == 1 and again.stmr_compared == 1
    assert not again.reproduced and again.differences[0]["cells_differing"] > 0


def _rewrite(src, dst, change):
    """Copy an MCAP message by message; ``change(topic, data_bytes, k)`` returns new bytes (or the same)."""
    from mcap.reader import make_reader
    from mcap.writer import Writer

    counts: dict[str, int] = {}
    with open(src, "rb") as fin, open(dst, "wb") as fout:
        w = Writer(fout)
        w.start()
        ids: dict[str, int] = {}
        for schema, channel, message in make_reader(fin).iter_messages():
            if channel.topic not in ids:
                sid = w.register_schema(schema.name, schema.encoding, schema.data)
                ids[channel.topic] = w.register_channel(channel.topic, channel.message_encoding, sid)
            k = counts[channel.topic] = counts.get(channel.topic, -1) + 1
            data = change(channel.topic, message.data, k)
            w.add_message(ids[channel.topic], message.log_time, data, message.publish_time)
        w.finish()


def _on(topic, k, new):
    return lambda t, data, i: new(data) if (t == topic and i == k) else data


def _json_edit(edit):
    def change(data):
        d = json.loads(data)
        edit(d)
        return json.dumps(d).encode()

    return change


def _proto_edit(cls, edit):
    """Decode a Foxglove protobuf message, change it, encode it again."""

    def change(data):
        msg = cls.FromString(data)
        edit(msg)
        return msg.SerializeToString()

    return change


def _set(**fields):
    def edit(msg):
        for k, v in fields.items():
            setattr(msg, k, v)

    return edit


def _zero_quaternion(msg):
    o = msg.pose.orientation
    o.w = o.x = o.y = o.z = 0.0


HOSTILE_RECORDINGS = {
    "bit-flipped depth image": _on("/camera/depth", 2, _proto_edit(RawImage, lambda m: _set(data=m.data[40:])(m))),
    "labels undecodable": _on("/perception/labels", 3, _proto_edit(RawImage, _set(encoding="bayer_rggb8"))),
    "depth not protobuf": _on("/camera/depth", 4, lambda data: b"\xff" * 40),
    "stmr matrix rows not numbers": _on("/stmr", 4, _json_edit(lambda d: d.update(matrix_rows=["lots"]))),
    "stmr old matrix is text": _on("/stmr", 4, _json_edit(lambda d: (d.pop("matrix_rows"), d.update(matrix="lots")))),
    "stmr cells negative": _on("/stmr", 1, _json_edit(lambda d: d.update(cells=-5))),
    "mission label names a list": _on("/mission", 0, _json_edit(lambda d: d.update(label_names=["a", "b"]))),
    "mission voxel a string": _on("/mission", 0, _json_edit(lambda d: d.update(voxel_m="big"))),
    "calibration without K": _on("/camera/calibration", 2, _proto_edit(CameraCalibration, lambda m: m.ClearField("K"))),
    "pose with a zero quaternion": _on("/camera/pose", 5, _proto_edit(PoseInFrame, _zero_quaternion)),
    "mount with nulls": _on("/camera/mount", 0, _json_edit(lambda d: d.update(pitch_deg=None))),
    "payload is a list": _on("/stmr", 2, lambda data: b"[1, 2, 3]"),
    "payload is not JSON": _on("/camera/frame", 3, lambda data: b"\xff\xfe not json"),
    "payload nested 100000 deep": _on("/stmr", 3, lambda data: b"[" * 100_000 + b"]" * 100_000),
}


@pytest.mark.parametrize("name", sorted(HOSTILE_RECORDINGS))
def test_hostile_recordings_are_reported_and_replayed_where_possible(tmp_path, name):
    """A recording is untrusted input: every bad message is reported with its channel and offset,
    never a traceback, and the rest of the file is still replayed."""
    good = tmp_path / "good.mcap"
    _simulated_flight(good)
    bad = tmp_path / "bad.mcap"
    _rewrite(good, bad, HOSTILE_RECORDINGS[name])
    report = replay(bad)
    assert report.damage and report.error is not None and not report.reproduced
    assert all(d["offset"] >= 0 for d in report.damage) and all(": " in d["error"] for d in report.damage)
    assert report.stmr_compared >= 4  # it went on past the damage


def test_the_replay_command_names_the_damage_instead_of_a_traceback(tmp_path):
    good = tmp_path / "good.mcap"
    _simulated_flight(good)
    bad = tmp_path / "bad.mcap"
    _rewrite(good, bad, HOSTILE_RECORDINGS["bit-flipped depth image"])
    out = subprocess.run(
        [sys.executable, "-m", "flight_app", "replay", str(bad)], capture_output=True, text=True, check=False
    )
    assert out.returncode == 1 and "Traceback" not in out.stderr
    assert "/camera/depth: ValueError: undecodable image" in out.stdout
    bad_url = subprocess.run(
        [sys.executable, "-m", "flight_app", "replay", str(good), "--planner", "llm", "--llm-url", "ftp://x"],
        capture_output=True,
        text=True,
        check=False,
    )
    assert bad_url.returncode == 2 and "Traceback" not in bad_url.stderr and "http://" in bad_url.stderr


def test_log_carries_the_apps_warnings_and_errors_while_recording(tmp_path):
    import io

    from flight_app.logs import configure_logging, get_logger

    configure_logging(stream=io.StringIO())
    path = tmp_path / "f.mcap"
    log = get_logger("camera")
    with FlightRecorder(path):
        log.info("camera.started")  # info stays out of /log
        log.warning("camera.no_frame", error="timeout", failures=2)
        log.error("planner.crashed")
    log.warning("after.the.flight")  # the recorder is closed: not recorded, not an error
    logs = [m.data for m in read_messages(path) if m.topic == "/log"]
    assert [(entry["level"], entry["name"]) for entry in logs] == [(3, "camera"), (4, "camera")]
    assert logs[0]["message"] == "camera.no_frame error=timeout failures=2"


def test_camera_every_n_keeps_the_decisions_and_every_nth_image(tmp_path):
    path = tmp_path / "f.mcap"
    with FlightRecorder(path, image_format="png", camera_every_n=3) as rec:
        for k in range(7):
            rgb, depth = _frame(k)
            rec.record_frame(k, 100.0 + k, rgb, depth, INTR, Pose.from_euler_deg((k, 0, -10), 0.0))
    msgs = list(read_messages(path))
    assert sum(m.topic == "/camera/frame" for m in msgs) == 7 and sum(m.topic == "/camera/pose" for m in msgs) == 7
    assert sum(m.topic == "/camera/depth" for m in msgs) == 3  # frames 0, 3, 6


def test_depth_every_n_keeps_colour_and_labels_of_every_recorded_frame_and_every_nth_depth(tmp_path):
    path = tmp_path / "f.mcap"
    with FlightRecorder(path, image_format="png", camera_every_n=2, depth_every_n=2) as rec:
        for k in range(8):
            rgb, depth = _frame(k)
            labels = np.full(depth.shape, k, np.uint8)
            rec.record_frame(k, 100.0 + k, rgb, depth, INTR, Pose.from_euler_deg((k, 0, -10), 0.0), labels)
    msgs = list(read_messages(path))
    stamps = {topic: [m.log_time_ns for m in msgs if m.topic == topic] for topic in IMAGE_TOPICS}
    assert len(stamps["/camera/color"]) == len(stamps["/perception/labels"]) == 4  # frames 0, 2, 4, 6
    assert len(stamps["/camera/depth"]) == 2  # frames 0, 4
    assert stamps["/camera/depth"] == [stamps["/camera/color"][0], stamps["/camera/color"][2]]
    report = replay(path)
    assert report.error is None and report.frames == 2  # only frames with depth are mapped


def test_every_app_schema_is_one_the_viewers_parser_takes():
    """Foxglove's / Lichtblick's JSON-Schema channel parser drops a channel whose schema has a
    property without one type (anyOf with null, an enum alone), nested arrays or an object without
    properties: none of ours does, and the rules catch each of those."""
    from flight_app.recording.schemas import SCHEMAS, viewer_problems

    assert {topic: viewer_problems(schema) for topic, (_, schema) in SCHEMAS.items()} == {
        topic: [] for topic in SCHEMAS
    }
    bad = {
        "type": "object",
        "properties": {
            "maybe": {"anyOf": [{"type": "number"}, {"type": "null"}]},
            "orientation": {"enum": ["north-up"]},
            "matrix": {"type": "array", "items": {"type": "array", "items": {"type": "integer"}}},
            "names": {"type": "object", "additionalProperties": {"type": "string"}},
            "blob": {"type": "string", "contentEncoding": "gzip"},
            "fine": {"type": "array", "items": {"type": "object", "properties": {"x": {"type": "number"}}}},
        },
    }
    assert viewer_problems(bad) == [
        "maybe: needs one 'type', has None (anyOf)",
        "orientation: needs one 'type', has None",
        "matrix: array items of type 'array'",
        "names: an object without 'properties'",
        "blob: contentEncoding 'gzip'",
    ]


def test_missing_values_are_left_out_and_old_matrices_still_read():
    from flight_app.config import drop_none
    from flight_app.recording.writer import stmr_matrix

    assert drop_none({"a": None, "b": [{"c": None, "d": 1}], "e": {"f": None}}) == {"b": [{"d": 1}], "e": {}}
    new = {"matrix_rows": ["0 1 2", "3 0 0"]}
    old = {"matrix": [[0, 1, 2], [3, 0, 0]]}
    assert stmr_matrix(new).tolist() == stmr_matrix(old).tolist() == [[0, 1, 2], [3, 0, 0]]
    assert stmr_matrix(old, "tentative") is None  # recorded before the unconfirmed landmarks were
