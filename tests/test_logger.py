"""GraspLogger: a standard MCAP reader opens the log; schemas are Foxglove's and sslbench's; bad calls fail."""

import base64
import json

import jsonschema
import numpy as np
import pytest
from mcap.reader import make_reader

from sslbench import logger as L
from sslbench.errors import UserError
from sslbench.ingest.synthetic import look_down_camera, render

BOUNDS = np.array([[0.0, 0.32], [0.0, 0.32], [0.0, 0.3]])
PS = 0.01


def camera():
    intr, ext = look_down_camera(40, 30, 60.0, (0.16, 0.16, 0.6))
    return intr, ext, L.CameraInfo(**intr, extrinsics=ext)


def write_log(path, with_gt=False):
    intr, ext, cam = camera()
    color, depth = render(intr, ext, [])
    with L.GraspLogger(path, camera=cam, cell="cell-7", source={"kind": "robot"}, object_set=["box"],
                       bounds=BOUNDS, pixel_size=PS) as log:
        log.begin_episode(color, depth, episode_id="ep-0", scene_seed=3)
        gt = dict(gt_q=np.full((32, 32), 0.25, np.float32), gt_action=np.zeros((32, 32, 3), np.float32)) if with_gt else {}
        log.attempt(color, depth, [0.1, 0.2, 0.0], [0.0, 0.1, 0.2], True, pixel=(20, 10), note="x", **gt)
        log.end_episode()
    return color, depth


def test_log_opens_with_the_standard_reader_and_validates(tmp_path):
    path = tmp_path / "a.mcap"
    color, depth = write_log(path, with_gt=True)
    with open(path, "rb") as f:
        reader = make_reader(f)
        summary = reader.get_summary()
        schemas = {s.name: s for s in summary.schemas.values()}
        assert {"foxglove.RawImage", "foxglove.CameraCalibration", "sslbench.Attempt",
                "sslbench.EpisodeMarker"} <= set(schemas)
        assert all(s.encoding == "jsonschema" for s in schemas.values())
        meta = {m.name: m.metadata for m in reader.iter_metadata()}
        assert json.loads(meta["sslbench"]["meta"])["cell"] == "cell-7"
        seen = {}
        for schema, channel, message in reader.iter_messages():
            obj = json.loads(message.data)
            jsonschema.validate(obj, json.loads(schema.data))
            seen.setdefault(channel.topic, []).append(obj)
    assert [m["event"] for m in seen[L.TOPIC_EPISODE]] == ["begin", "end"]
    att = seen[L.TOPIC_ATTEMPT][0]
    assert att["pixel"] == [20, 10] and att["success"] is True and att["extras"] == {"note": "x"}
    d = seen[L.TOPIC_DEPTH][1]
    assert d["encoding"] == "32FC1" and d["step"] == 40 * 4
    back = np.frombuffer(base64.b64decode(d["data"]), "<f4").reshape(30, 40)
    assert np.array_equal(back, depth)
    c = seen[L.TOPIC_COLOR][0]
    assert c["encoding"] == "rgb8"
    assert np.array_equal(np.frombuffer(base64.b64decode(c["data"]), np.uint8).reshape(30, 40, 3), color)
    k = seen[L.TOPIC_CALIBRATION][0]["K"]
    assert k[0] == pytest.approx(camera()[0]["fx"]) and k[2] == pytest.approx(camera()[0]["cx"])
    # every RawImage has an encoding Foxglove shows; heightmap-space maps do not claim the camera frame
    raw = [m for t, ms in seen.items() for m in ms if "encoding" in m]
    assert {m["encoding"] for m in raw} <= FOXGLOVE_RAW_ENCODINGS
    for topic in (L.TOPIC_GT_Q,) + L.TOPICS_GT_ACTION:
        assert seen[topic][0]["frame_id"] == L.HEIGHTMAP_FRAME and seen[topic][0]["encoding"] == "32FC1"
    assert seen[L.TOPIC_COLOR][0]["frame_id"] == seen[L.TOPIC_CALIBRATION][0]["frame_id"] == L.CAMERA_FRAME
    # the camera's pose is a FrameTransform world -> camera equal to the extrinsics
    from sslbench.geometry import quaternion_to_matrix

    tf = {m["child_frame_id"]: m for m in seen[L.TOPIC_TF]}
    cam = tf[L.CAMERA_FRAME]
    assert cam["parent_frame_id"] == L.WORLD_FRAME
    r = quaternion_to_matrix([cam["rotation"][c] for c in "xyzw"])
    assert np.allclose(r, camera()[1][:3, :3], atol=1e-12)
    assert np.allclose([cam["translation"][c] for c in "xyz"], camera()[1][:3, 3])
    assert [tf[L.HEIGHTMAP_FRAME]["translation"][c] for c in "xyz"] == [0.0, 0.0, 0.0]  # the bounds' corner


#: RawImage encodings Foxglove shows (its RawImage schema's list); 32FC3 is not one of them.
FOXGLOVE_RAW_ENCODINGS = {"8UC1", "8UC3", "16UC1", "32FC1", "bayer_bggr8", "bayer_gbrg8", "bayer_grbg8",
                          "bayer_rggb8", "bgr8", "bgra8", "mono8", "mono16", "rgb8", "rgba8", "uyvy", "yuv422",
                          "yuyv", "yuv422_yuy2"}


def test_logger_refuses_bad_calls(tmp_path):
    intr, ext, cam = camera()
    color, depth = render(intr, ext, [])
    path = tmp_path / "b.mcap"
    with L.GraspLogger(path, camera=cam, bounds=BOUNDS, pixel_size=PS) as log:
        with pytest.raises(UserError, match="outside an episode"):
            log.attempt(color, depth, [0, 0, 0], [0, 0, 0], False)
        log.begin_episode(color, depth)
        with pytest.raises(UserError, match="camera size"):
            log.attempt(color[:10], depth, [0, 0, 0], [0, 0, 0], False)
        with pytest.raises(UserError, match="grasp_point"):
            log.attempt(color, depth, [0, 0], [0, 0, 0], False)
        with pytest.raises(UserError, match="JSON"):
            log.attempt(color, depth, [0, 0, 0], [0, 0, 0], False, bad=object())
        with pytest.raises(UserError, match="still open"):
            log.begin_episode(color, depth)
        log.end_episode()
    with pytest.raises(UserError, match="exists"):
        L.GraspLogger(path, camera=cam, bounds=BOUNDS, pixel_size=PS)
    with pytest.raises(UserError, match="4x4"):
        L.CameraInfo(**intr, extrinsics=np.eye(3))


def _official(name):
    """The official Foxglove message class of a schema name (foxglove-schemas-protobuf)."""
    pb = pytest.importorskip("foxglove_schemas_protobuf")
    short = name.split(".")[1]
    module = __import__(f"{pb.__name__}.{short}_pb2", fromlist=[short])
    return getattr(module, short)


def _as_protobuf_json(obj, descriptor):
    """Foxglove's JSON (time as {sec, nsec}) as protobuf's JSON mapping (time as RFC 3339)."""
    import datetime as dt

    out = {}
    for key, value in obj.items():
        field = descriptor.fields_by_name.get(key)
        if field is None or field.message_type is None:
            out[key] = value
        elif field.message_type.full_name == "google.protobuf.Timestamp":
            t = dt.datetime.fromtimestamp(value["sec"], dt.timezone.utc).strftime("%Y-%m-%dT%H:%M:%S")
            out[key] = f"{t}.{value['nsec']:09d}Z"
        elif isinstance(value, list):
            out[key] = [_as_protobuf_json(v, field.message_type) for v in value]
        else:
            out[key] = _as_protobuf_json(value, field.message_type)
    return out


def _schema_fields_match(schema, descriptor, where):
    """Our JSON schema names exactly the official message's fields, nested messages included."""
    props = schema.get("properties", {})
    assert set(props) == {f.name for f in descriptor.fields}, where
    for f in descriptor.fields:
        sub = props[f.name]
        if f.message_type is not None and f.message_type.full_name != "google.protobuf.Timestamp":
            _schema_fields_match(sub.get("items", sub), f.message_type, f"{where}.{f.name}")


@pytest.mark.parametrize("image_format", ["raw", "png"])
def test_foxglove_messages_parse_as_the_official_schemas(tmp_path, image_format):
    """Every foxglove.* message of a log parses (no unknown field, right types) as Foxglove's official
    definition (foxglove-schemas-protobuf), and each JSON schema record has the official field set."""
    from google.protobuf import json_format

    path = tmp_path / "a.mcap"
    intr, ext, cam = camera()
    color, depth = render(intr, ext, [])
    with L.GraspLogger(path, camera=cam, bounds=BOUNDS, pixel_size=PS, image_format=image_format) as log:
        log.begin_episode(color, depth)
        log.attempt(color, depth, [0.1, 0.2, 0.0], [0.2, 0.1, 0.3], False,
                    gt_q=np.zeros((32, 32), np.float32), gt_action=np.zeros((32, 32, 3), np.float32))
        log.end_episode()
    checked = set()
    with open(path, "rb") as f:
        for schema, channel, message in make_reader(f).iter_messages():
            if not schema.name.startswith("foxglove."):
                continue
            cls = _official(schema.name)
            if schema.name not in checked:
                _schema_fields_match(json.loads(schema.data), cls.DESCRIPTOR, schema.name)
                checked.add(schema.name)
            json_format.ParseDict(_as_protobuf_json(json.loads(message.data), cls.DESCRIPTOR), cls())
    want = {"foxglove.CameraCalibration", "foxglove.FrameTransform", "foxglove.ImageAnnotations", "foxglove.RawImage"}
    assert checked == want | ({"foxglove.CompressedImage"} if image_format == "png" else set())


def test_grasp_annotation_is_where_opencv_projects_the_grasp(tmp_path):
    import cv2

    from sslbench.geometry import approach_direction

    intr, ext, cam = camera()
    point, euler = np.array([0.12, 0.2, 0.03]), np.array([0.3, -0.2, 0.5])
    ann = L.grasp_annotations(cam, point, euler, True, 5)
    world_to_cam = np.linalg.inv(ext)
    rvec, _ = cv2.Rodrigues(world_to_cam[:3, :3])
    k = np.array([[intr["fx"], 0, intr["cx"]], [0, intr["fy"], intr["cy"]], [0, 0, 1]])
    back = point - 0.05 * approach_direction(euler)
    uv, _ = cv2.projectPoints(np.stack([point, back]), rvec, world_to_cam[:3, 3], k, None)
    circle, line = ann["circles"][0]["position"], ann["points"][0]["points"]
    assert [circle["x"], circle["y"]] == pytest.approx(uv[0, 0].tolist())
    assert [line[0]["x"], line[0]["y"]] == pytest.approx(uv[1, 0].tolist())
    assert ann["texts"][0]["text"] == "success" and ann["circles"][0]["outline_color"]["g"] > 0.5


@pytest.mark.parametrize("image_format", ["png", "jpeg"])
def test_compressed_frames_ingest_like_raw_ones(tmp_path, image_format):
    """Colour as CompressedImage (png exact, jpeg close) and depth as a 16-bit PNG in millimetres:
    the log is smaller and ingests to the raw log's heightmaps within the millimetre (but at edges)."""
    from sslbench.dataset import DatasetStore
    from sslbench.ingest import ingest_logs
    from sslbench.ingest.synthetic import random_boxes

    intr, ext, cam = camera()
    rng = np.random.default_rng(3)
    frames = []
    for _ in range(3):  # with sensor noise, as a camera's frames are (noise-free renders compress to nothing)
        color, depth = render(intr, ext, random_boxes(rng, 3, BOUNDS))
        color = np.clip(color + rng.normal(0, 2, color.shape), 0, 255).astype(np.uint8)
        frames.append((color, (depth + rng.normal(0, 1e-3, depth.shape)).astype(np.float32)))
    stores = {}
    for fmt in ("raw", image_format):
        path = tmp_path / f"{fmt}.mcap"
        with L.GraspLogger(path, camera=cam, bounds=BOUNDS, pixel_size=PS, image_format=fmt,
                           source={"kind": "simulation"}) as log:
            log.begin_episode(*render(intr, ext, []), episode_id="e")
            for color, depth in frames:
                log.attempt(color, depth, [0.1, 0.2, 0.0], [0.0, 0.0, 0.0], True)
            log.end_episode()
        assert ingest_logs([path], tmp_path / f"d-{fmt}", resolution=32).attempts_added == 3
        stores[fmt] = DatasetStore.open(tmp_path / f"d-{fmt}")
    for i in range(3):
        a, b = stores["raw"].attempt(i), stores[image_format].attempt(i)
        dh = np.abs(a.height - b.height)  # depth rounded to the millimetre; at an edge a point may change cells
        assert np.median(dh) <= 5e-4 and np.mean(dh < 1.5e-3) > 0.95
    from sslbench.ingest.reader import SslbenchLog

    logged = SslbenchLog(tmp_path / f"{image_format}.mcap")
    for (color, depth), got in zip(frames, next(iter(logged.episodes())).attempts):
        diff = np.abs(got.frame.color.astype(int) - color.astype(int))
        assert diff.max() == 0 if image_format == "png" else diff.mean() < 4
        assert np.abs(got.frame.depth - depth).max() <= 5e-4 + 1e-6
    assert (tmp_path / f"{image_format}.mcap").stat().st_size < 0.75 * (tmp_path / "raw.mcap").stat().st_size


class _Version1Logger(L.GraspLogger):
    """Writes gt_action as format version 1 did: one 32FC3 RawImage on /sslbench/gt_action."""

    def _register_channels(self):
        channels = super()._register_channels()
        schema = self._writer.register_schema("foxglove.RawImage", "jsonschema", json.dumps(L.RAW_IMAGE_SCHEMA).encode())
        channels[L.TOPIC_GT_ACTION] = self._writer.register_channel(L.TOPIC_GT_ACTION, "json", schema)
        return channels

    def _write_gt(self, q, a, ns):
        self._put(L.TOPIC_GT_Q, L.encode_raw_image(q, "32FC1", ns), ns)
        self._put(L.TOPIC_GT_ACTION, L.encode_raw_image(a, "32FC3", ns), ns)


def test_version_1_ground_truth_maps_still_ingest(tmp_path):
    from sslbench.dataset import DatasetStore
    from sslbench.ingest import ingest_logs

    intr, ext, cam = camera()
    color, depth = render(intr, ext, [])
    action = np.random.default_rng(0).uniform(-1, 1, (32, 32, 3)).astype(np.float32)
    for cls, name in ((_Version1Logger, "v1"), (L.GraspLogger, "v2")):
        with cls(tmp_path / f"{name}.mcap", camera=cam, bounds=BOUNDS, pixel_size=PS) as log:
            log.begin_episode(color, depth)
            log.attempt(color, depth, [0.1, 0.2, 0.0], [0.0, 0.0, 0.0], True,
                        gt_q=np.full((32, 32), 0.5, np.float32), gt_action=action)
            log.end_episode()
        assert ingest_logs([tmp_path / f"{name}.mcap"], tmp_path / name, resolution=32).attempts_added == 1
        assert np.array_equal(DatasetStore.open(tmp_path / name).attempt(0).gt_action, action)
