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
    assert seen[L.TOPIC_GT_ACTION][0]["encoding"] == "32FC3"
    k = seen[L.TOPIC_CALIBRATION][0]["K"]
    assert k[0] == pytest.approx(camera()[0]["fx"]) and k[2] == pytest.approx(camera()[0]["cx"])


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
