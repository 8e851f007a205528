"""A ROS 2 bag written with mcap-ros2-support's writer (full ros2msg schemas, as ``ros2 bag record``
writes them) ingests: frames matched by stamp, bgr8 / 16UC1 mm / 32FC1 m decoded, markers honoured."""

import contextlib
import json
import struct

import cv2
import numpy as np
import pytest
from mcap_ros2.writer import Writer

from sslbench.dataset import DatasetStore
from sslbench.errors import UserError
from sslbench.geometry import world_to_pixel
from sslbench.ingest import ingest_logs
from sslbench.ingest.heightmap import project
from sslbench.ingest.ros2 import TF_MESSAGE_MSGDEF, Ros2Bag
from sslbench.ingest.synthetic import look_down_camera, random_boxes, render

SEP = "=" * 80
TIME = "MSG: builtin_interfaces/Time\nint32 sec\nuint32 nanosec\n"
HEADER = "MSG: std_msgs/Header\nbuiltin_interfaces/Time stamp\nstring frame_id\n"
IMAGE = ("std_msgs/Header header\nuint32 height\nuint32 width\nstring encoding\nuint8 is_bigendian\n"
         f"uint32 step\nuint8[] data\n{SEP}\n{HEADER}{SEP}\n{TIME}")
CAMERA_INFO = ("std_msgs/Header header\nuint32 height\nuint32 width\nstring distortion_model\nfloat64[] d\n"
               "float64[9] k\nfloat64[9] r\nfloat64[12] p\nuint32 binning_x\nuint32 binning_y\n"
               f"sensor_msgs/RegionOfInterest roi\n{SEP}\n{HEADER}{SEP}\n{TIME}{SEP}\n"
               "MSG: sensor_msgs/RegionOfInterest\nuint32 x_offset\nuint32 y_offset\nuint32 height\n"
               "uint32 width\nbool do_rectify\n")
STRING = "string data\n"
COMPRESSED = f"std_msgs/Header header\nstring format\nuint8[] data\n{SEP}\n{HEADER}{SEP}\n{TIME}"
#: compressedDepth's inverse-depth quantization for 32FC1 (image_transport's defaults: 100, max 10 m)
QUANT_A = 100.0 * 101.0
QUANT_B = 1.0 - QUANT_A / 10.0


def compressed_depth(depth, encoding):
    """What image_transport's compressedDepth publisher sends for a depth map in metres."""
    if encoding == "16UC1":
        raw, a, b = np.round(depth * 1000).astype(np.uint16), 0.0, 0.0
    else:
        raw, a, b = np.round(QUANT_A / depth + QUANT_B).astype(np.uint16), QUANT_A, QUANT_B
    ok, png = cv2.imencode(".png", raw)
    assert ok
    return struct.pack("<iff", 0, a, b) + png.tobytes(), f"{encoding}; compressedDepth png"
BOUNDS = np.array([[0.0, 0.32], [0.0, 0.32], [0.0, 0.3]])
RES = 32
TOPICS = "color=/cam/color,depth=/cam/depth,info=/cam/info,grasp=/grasp/result"


def header(ns):
    return {"stamp": {"sec": ns // 10**9, "nanosec": ns % 10**9}, "frame_id": "camera_color_optical_frame"}


def transform_stamped(ns, parent, child, xyz, q):
    return {"header": {**header(ns), "frame_id": parent}, "child_frame_id": child,
            "transform": {"translation": dict(zip("xyz", map(float, xyz))), "rotation": dict(zip("xyzw", map(float, q)))}}


def write_bag(path, depth_encoding="16UC1", grasps=3, stamp_offset_s=0.01, end=True, episodes=1, compressed=None,
              tf=None, marker=None, camera=None, scene=None, info_patch=None, grasp_point=None, writer=None):
    """``compressed``: None (raw Image topics) or the colour codec ("png", "jpeg") of CompressedImage
    topics, with depth as compressedDepth png. ``tf``: TFMessages (lists of (parent, child, xyz, xyzw))
    written on /tf_static; ``marker``: what the empty_bin marker carries instead of camera_extrinsics.
    ``camera``: (intrinsics, extrinsics) instead of a 64x48 camera looking down; ``scene(rng)``: an
    attempt's (color, depth) instead of random boxes; ``info_patch``: fields replacing CameraInfo's;
    ``grasp_point``: every grasp's point instead of a random one; ``writer``: what to write with
    instead of an mcap_ros2 Writer on ``path`` (a :class:`SplitWriter`)."""
    intr, ext = camera or look_down_camera(64, 48, 60.0, (0.16, 0.16, 0.6))
    wd, ht = intr["width"], intr["height"]
    rng = np.random.default_rng(1)
    expected = []
    with (open(path, "wb") if writer is None else contextlib.nullcontext()) as f:
        w = writer or Writer(f, chunk_size=4096)
        s_jpg = w.register_msgdef("sensor_msgs/msg/CompressedImage", COMPRESSED) if compressed else None
        s_img, s_info, s_str = (w.register_msgdef("sensor_msgs/msg/Image", IMAGE),
                                w.register_msgdef("sensor_msgs/msg/CameraInfo", CAMERA_INFO),
                                w.register_msgdef("std_msgs/msg/String", STRING))
        t = 1_700_000_000 * 10**9

        def frame(color, depth, ns):
            bgr = np.ascontiguousarray(color[..., ::-1])
            if compressed:
                data = cv2.imencode("." + compressed, bgr)[1].tobytes()
                w.write_message("/cam/color", s_jpg, {"header": header(ns), "format": f"bgr8; {compressed} compressed bgr8",
                                                      "data": data}, log_time=ns, publish_time=ns)
                data, fmt = compressed_depth(depth, depth_encoding)
                w.write_message("/cam/depth", s_jpg, {"header": header(ns + 1000), "format": fmt, "data": data},
                                log_time=ns + 1000, publish_time=ns + 1000)
                return
            w.write_message("/cam/color", s_img, {"header": header(ns), "height": ht, "width": wd,
                                                  "encoding": "bgr8", "is_bigendian": 0, "step": wd * 3,
                                                  "data": bgr.tobytes()}, log_time=ns, publish_time=ns)
            if depth_encoding == "16UC1":
                raw, step = np.round(depth * 1000).astype("<u2"), wd * 2
            else:
                raw, step = depth.astype("<f4"), wd * 4
            w.write_message("/cam/depth", s_img, {"header": header(ns + 1000), "height": ht, "width": wd,
                                                  "encoding": depth_encoding, "is_bigendian": 0, "step": step,
                                                  "data": raw.tobytes()}, log_time=ns + 1000, publish_time=ns + 1000)

        def grasp(obj, ns):
            w.write_message("/grasp/result", s_str, {"data": json.dumps(obj)}, log_time=ns, publish_time=ns)

        info = {"header": header(t), "height": ht, "width": wd, "distortion_model": "plumb_bob", "d": [0.0] * 5,
                "k": [intr["fx"], 0, intr["cx"], 0, intr["fy"], intr["cy"], 0, 0, 1],
                "r": [1, 0, 0, 0, 1, 0, 0, 0, 1], "p": [intr["fx"], 0, intr["cx"], 0, 0, intr["fy"], intr["cy"], 0, 0, 0, 1, 0],
                "binning_x": 0, "binning_y": 0,
                "roi": {"x_offset": 0, "y_offset": 0, "height": 0, "width": 0, "do_rectify": False}, **(info_patch or {})}
        w.write_message("/cam/info", s_info, info, log_time=t, publish_time=t)
        if tf is not None:
            s_tf = w.register_msgdef("tf2_msgs/msg/TFMessage", TF_MESSAGE_MSGDEF)
            for k, transforms in enumerate(tf):
                w.write_message("/tf_static", s_tf, {"transforms": [transform_stamped(t, *e) for e in transforms]},
                                log_time=t + k, publish_time=t + k)
        bg = render(intr, ext, [])
        for e in range(episodes):
            t0 = t + e * 100 * 10**9
            frame(*bg, t0 + 10**8)
            pose = {"camera_extrinsics": ext.tolist()} if marker is None else marker
            grasp({"event": "empty_bin", "stamp": (t0 + 10**8) / 1e9 + stamp_offset_s, **pose,
                   "bounds": BOUNDS.tolist(), "cell": "ros-cell"}, t0 + 2 * 10**8)
            for k in range(grasps):
                ns = t0 + (k + 1) * 10**9
                color, depth = scene(rng) if scene else render(intr, ext, random_boxes(rng, 3, BOUNDS))
                frame(color, depth, ns)
                frame(*bg, ns + 3 * 10**7)  # a later frame (during the grasp) that must not be matched
                point = [float(rng.uniform(0.02, 0.3)), float(rng.uniform(0.02, 0.3)), 0.01]
                point = point if grasp_point is None else [float(v) for v in grasp_point]
                euler = [float(v) for v in rng.uniform(-0.4, 0.4, 3)]
                grasp({"event": "grasp", "stamp": {"sec": ns // 10**9, "nanosec": ns % 10**9 + int(stamp_offset_s * 1e9)},
                       "grasp_point": point, "orientation": euler, "success": k % 2 == 0, "extras": {"k": k}},
                      ns + 5 * 10**8)
                expected.append(dict(color=color, depth=depth, point=point, euler=euler, success=k % 2 == 0))
            if end:
                grasp({"event": "episode_end"}, t0 + (grasps + 1) * 10**9)
        w.finish()
    return expected, intr, ext


@pytest.mark.parametrize("depth_encoding", ["16UC1", "32FC1"])
def test_ros2_bag_ingests(tmp_path, depth_encoding):
    bag = tmp_path / "run.mcap"
    expected, intr, ext = write_bag(bag, depth_encoding)
    report = ingest_logs([bag], tmp_path / "data", resolution=RES, ros2_topics=TOPICS)
    assert report.complete and report.attempts_added == 3 and report.episodes_added == 1
    store = DatasetStore.open(tmp_path / "data")
    assert store.meta.source.cell == "ros-cell" and store.meta.camera.intrinsics.width == 64
    ps = store.meta.pixel_size
    for i, exp in enumerate(expected):
        att = store.attempt(i)
        assert att.pixel == tuple(int(v) for v in world_to_pixel(np.array(exp["point"][:2]), BOUNDS, ps))
        assert np.array_equal(att.euler, np.asarray(exp["euler"], np.float32))
        assert att.reward == int(exp["success"]) and att.extras["k"] == i
        color_hm, height_hm = project(exp["color"], exp["depth"], intr, ext, BOUNDS, ps)
        tol = 2e-3 if depth_encoding == "16UC1" else 1e-4  # millimetre depth
        assert height_hm.max() > 0.015 and np.mean(np.abs(att.height - height_hm) < tol) > 0.99
        assert np.mean(np.all(att.color == color_hm, axis=-1)) > 0.98
    again = ingest_logs([bag], tmp_path / "data", resolution=RES, ros2_topics=TOPICS)
    assert again.attempts_added == 0


@pytest.mark.parametrize("codec,depth_encoding", [("png", "16UC1"), ("png", "32FC1"), ("jpeg", "16UC1")])
def test_ros2_compressed_topics_ingest(tmp_path, codec, depth_encoding):
    """CompressedImage colour (png exact, jpeg close) and compressedDepth png depth: 16UC1 to the
    millimetre, 32FC1's quantized inverse depth within 0.05 mm at 0.6 m; the heightmaps are those of
    the decoded frames."""
    from sslbench.ingest.ros2 import decode_ros_compressed

    bag = tmp_path / "run.mcap"
    expected, intr, ext = write_bag(bag, depth_encoding, compressed=codec)
    report = ingest_logs([bag], tmp_path / "data", resolution=RES, ros2_topics=TOPICS)
    assert report.complete and report.attempts_added == 3
    store = DatasetStore.open(tmp_path / "data")
    for i, exp in enumerate(expected):
        data, fmt = compressed_depth(exp["depth"], depth_encoding)
        depth = decode_ros_compressed(data, fmt, "depth", "test")
        assert np.abs(depth - exp["depth"]).max() < (5e-4 if depth_encoding == "16UC1" else 5e-5)
        att = store.attempt(i)
        color_hm, height_hm = project(exp["color"], depth, intr, ext, BOUNDS, store.meta.pixel_size)
        assert height_hm.max() > 0.015 and np.abs(att.height - height_hm).max() < 1e-4
        diff = np.abs(att.color.astype(int) - color_hm.astype(int))
        if codec == "png":
            assert np.mean(np.all(diff == 0, axis=-1)) > 0.98
        else:
            assert np.mean(diff) < 6.0


@pytest.mark.parametrize("fmt,data,message", [
    ("16UC1; compressedDepth rvl", b"\0" * 32, "RVL"),
    ("bgr8; jpeg compressed bgr8", b"\0" * 32, "lossy or unknown"),
    ("16UC1; compressedDepth png", b"\0" * 32, "holds no PNG"),
    ("8UC1; compressedDepth png", b"\0" * 12 + b"\x89PNG\r\n\x1a\n", "'8UC1' is not supported"),
])
def test_ros2_compressed_depth_errors_are_one_line(fmt, data, message):
    from sslbench.ingest.ros2 import decode_ros_compressed

    with pytest.raises(UserError, match=message) as info:
        decode_ros_compressed(data, fmt, "depth", "bag.mcap: /cam/depth at t=1.0 s")
    assert "\n" not in str(info.value) and str(info.value).startswith("bag.mcap: /cam/depth")


#: ROS's camera_link -> optical frame rotation (x right, y down, z forward in a body-axes link)
OPTICAL = (-0.5, 0.5, -0.5, 0.5)


def matrix_to_quaternion(r):
    """(x, y, z, w) of a rotation matrix (the test's own conversion, for a matrix with w well above 0)."""
    w = np.sqrt(max(0.0, 1.0 + np.trace(r))) / 2.0
    if w > 1e-3:
        return ((r[2, 1] - r[1, 2]) / (4 * w), (r[0, 2] - r[2, 0]) / (4 * w), (r[1, 0] - r[0, 1]) / (4 * w), w)
    x = np.sqrt(max(0.0, 1.0 + r[0, 0] - r[1, 1] - r[2, 2])) / 2.0
    return (x, (r[0, 1] + r[1, 0]) / (4 * x), (r[0, 2] + r[2, 0]) / (4 * x), (r[2, 1] - r[1, 2]) / (4 * x))


def camera_tf(ext, base_offset=(0.0, 0.0, 0.0)):
    """/tf_static edges world -> base_link -> camera_link -> camera_color_optical_frame giving ``ext``."""
    from sslbench.geometry import quaternion_to_matrix

    r_link_opt = quaternion_to_matrix(OPTICAL)
    assert np.allclose(r_link_opt, [[0, 0, 1], [-1, 0, 0], [0, -1, 0]])  # the ROS convention, checked
    r_base_link = ext[:3, :3] @ r_link_opt.T
    link_xyz = ext[:3, 3] - np.asarray(base_offset)
    return [("world", "base_link", base_offset, (0, 0, 0, 1)),
            ("base_link", "camera_link", link_xyz, matrix_to_quaternion(r_base_link)),
            ("camera_link", "camera_color_optical_frame", (0, 0, 0), OPTICAL)]


def test_ros2_extrinsics_from_tf_static(tmp_path):
    """Without camera_extrinsics in the marker, /tf_static gives the same camera and the same dataset;
    a world_frame in the marker moves the world; a marker and a tf that disagree are refused."""
    plain = tmp_path / "plain.mcap"
    _, _, ext = write_bag(plain)
    tf_bag = tmp_path / "tf.mcap"
    # the edges in two messages, as several static publishers write them
    edges = camera_tf(ext, base_offset=(0.05, 0.0, 0.0))
    write_bag(tf_bag, tf=[edges[:1], edges[1:]], marker={})
    bag = Ros2Bag(tf_bag, TOPICS + ",tf=/tf_static")
    assert np.allclose(bag.camera.extrinsics, ext, atol=1e-9)
    a = ingest_logs([plain], tmp_path / "a", resolution=RES, ros2_topics=TOPICS)
    b = ingest_logs([tf_bag], tmp_path / "b", resolution=RES, ros2_topics=TOPICS + ",tf=/tf_static")
    assert a.attempts_added == b.attempts_added == 3
    sa, sb = DatasetStore.open(tmp_path / "a"), DatasetStore.open(tmp_path / "b")
    for i in range(3):
        assert np.allclose(sa.attempt(i).height, sb.attempt(i).height, atol=1e-4)
        assert sa.attempt(i).pixel == sb.attempt(i).pixel

    base = tmp_path / "base.mcap"
    write_bag(base, tf=[edges], marker={"world_frame": "base_link"})
    shifted = ext.copy()
    shifted[0, 3] -= 0.05
    assert np.allclose(Ros2Bag(base, TOPICS + ",tf=/tf_static").camera.extrinsics, shifted, atol=1e-9)

    both = tmp_path / "both.mcap"
    write_bag(both, tf=[camera_tf(ext, base_offset=(0.02, 0.0, 0.0))[:1] + edges[1:]])
    with pytest.raises(UserError, match=r"camera_extrinsics and /tf_static disagree by 30.0 mm"):
        Ros2Bag(both, TOPICS + ",tf=/tf_static")


@pytest.mark.parametrize("tf,message", [
    ("moves", r"transform world -> base_link changes within the bag \(by 5.0 mm.*fixed camera"),
    ("unknown_camera", r"no transform to the camera frame 'camera_color_optical_frame' \(child frames: base_link"),
    ("no_tf", r"no camera_extrinsics .* and no tf topic mapped"),
])
def test_ros2_tf_errors_are_one_line(tmp_path, tf, message):
    _, _, ext = write_bag(tmp_path / "ref.mcap", grasps=1)
    edges = camera_tf(ext)
    messages = {"moves": [edges, [("world", "base_link", (0.005, 0.0, 0.0), (0, 0, 0, 1))]],
                "unknown_camera": [edges[:2]], "no_tf": [edges]}[tf]
    bag = tmp_path / "bad.mcap"
    write_bag(bag, grasps=1, tf=messages, marker={})
    topics = TOPICS if tf == "no_tf" else TOPICS + ",tf=/tf_static"
    with pytest.raises(UserError, match=message) as info:
        Ros2Bag(bag, topics)
    assert "\n" not in str(info.value)


def test_ros2_missing_topic_lists_the_bag_topics(tmp_path):
    bag = tmp_path / "run.mcap"
    write_bag(bag, grasps=1)
    with pytest.raises(UserError, match=r"'/camera/color' is not in the bag; the bag has: /cam/color "
                                        r"\(sensor_msgs/msg/Image\), /cam/depth"):
        ingest_logs([bag], tmp_path / "d", ros2_topics=TOPICS.replace("/cam/color", "/camera/color"))
    with pytest.raises(UserError, match="missing info"):
        ingest_logs([bag], tmp_path / "d", ros2_topics="color=/cam/color,depth=/cam/depth,grasp=/grasp/result")


def test_ros2_frame_outside_tolerance_and_missing_end(tmp_path):
    bag = tmp_path / "late.mcap"
    write_bag(bag, grasps=1, stamp_offset_s=0.2)
    with pytest.raises(UserError, match=r"/grasp/result at t=.*no frame on /cam/color, /cam/depth within 0.05 s"):
        ingest_logs([bag], tmp_path / "d", resolution=RES, ros2_topics=TOPICS)
    assert not (tmp_path / "d").exists()
    ok = ingest_logs([bag], tmp_path / "d", resolution=RES, ros2_topics=TOPICS, tolerance_s=0.25)
    assert ok.attempts_added == 1
    open_bag = tmp_path / "open.mcap"
    write_bag(open_bag, grasps=2, end=False)
    report = ingest_logs([open_bag], tmp_path / "d2", resolution=RES, ros2_topics=TOPICS)
    assert report.attempts_dropped == 2 and "episode_end" in report.dropped[0].reason and report.exit_code == 1


def test_ros2_truncated_bag_keeps_complete_episodes(tmp_path):
    full = tmp_path / "full.mcap"
    write_bag(full, grasps=2, episodes=2)
    data = full.read_bytes()
    bag = tmp_path / "cut.mcap"
    bag.write_bytes(data[: int(len(data) * 0.5)])  # the data section ends at about 65 %
    report = ingest_logs([bag], tmp_path / "d", resolution=RES, ros2_topics=TOPICS)
    assert report.episodes_added == 1 and report.attempts_added == 2
    assert report.dropped and report.exit_code == 1


def test_ros2_robot_bag_smooths_normals_by_default(tmp_path):
    """Noisy depth of a tilted plane (1 mm) from a robot bag: the dataset says bilateral smoothing in its
    projection metadata and its normals are within 3 degrees (median); --normal-smoothing none gives the
    noisy normals, and an existing dataset refuses a second kind."""
    from sslbench.ingest.bench import NORMAL_TARGET_DEG, PLANE_BOUNDS, plane_frame

    intr, ext, _, n = plane_frame(0.0)
    frames = iter([plane_frame(1e-3, seed=k)[2] for k in range(2)])
    bag = tmp_path / "plane.mcap"
    write_bag(bag, depth_encoding="32FC1", grasps=1, camera=(intr, ext),
              scene=lambda rng: (np.full((480, 640, 3), 128, np.uint8), next(frames)),
              marker={"camera_extrinsics": ext.tolist(), "bounds": PLANE_BOUNDS.tolist()}, grasp_point=(0.0, 0.0, 0.1))
    errors = {}
    for how in ("auto", "none"):
        out = tmp_path / how
        report = ingest_logs([bag], out, resolution=128, bounds=PLANE_BOUNDS.tolist(), ros2_topics=TOPICS,
                             normal_smoothing=how)
        assert report.attempts_added == 1
        store = DatasetStore.open(out)
        normals = store.attempt(0).normals[4:-4, 4:-4]
        errors[how] = float(np.median(np.degrees(np.arccos(np.clip(normals @ n, -1, 1)))))
        assert (store.meta.projection is None) == (how == "none")
    assert DatasetStore.open(tmp_path / "auto").meta.projection.normal_smoothing == "bilateral"
    assert errors["auto"] <= NORMAL_TARGET_DEG < 6.0 < errors["none"]
    with pytest.raises(UserError, match="smoothing 'bilateral'; --normal-smoothing none would mix"):
        ingest_logs([bag], tmp_path / "auto", resolution=128, bounds=PLANE_BOUNDS.tolist(), ros2_topics=TOPICS,
                    normal_smoothing="none")


def distorted_camera():
    """A 160x120 camera with plumb_bob distortion: its raw K, D and the rectified camera P (a different
    focal length, as cameras calibrate), and each raw pixel's normalized ray."""
    intr_p, ext = look_down_camera(160, 120, 60.0, (0.16, 0.16, 0.6))
    k = np.array([[intr_p["fx"] * 1.08, 0, 81.0], [0, intr_p["fx"] * 1.08, 58.5], [0, 0, 1]])
    d = np.array([-0.28, 0.09, 0.001, -0.0015, 0.0])
    u, v = np.meshgrid(np.arange(160, dtype=np.float64), np.arange(120, dtype=np.float64))
    rays = cv2.undistortPoints(np.stack([u, v], -1).reshape(-1, 1, 2), k, d).reshape(120, 160, 2)
    p = [intr_p["fx"], 0, intr_p["cx"], 0, 0, intr_p["fy"], intr_p["cy"], 0, 0, 0, 1, 0]
    info = {"distortion_model": "plumb_bob", "d": d.tolist(), "k": k.ravel().tolist(), "p": p}
    return intr_p, ext, rays, info


def test_ros2_camera_from_p_and_raw_frames_undistorted(tmp_path):
    """Raw frames of a lens with distortion (rendered through K, D) are undistorted into the camera P:
    the heightmaps are those of a pinhole camera P seeing the same boxes; read as if they were
    rectified (--rectified yes) they are not. Rectified frames with P != K take fx from P."""
    intr_p, ext, rays, info = distorted_camera()
    boxes = []

    def raw_scene(rng):
        boxes.append(random_boxes(rng, 3, BOUNDS))
        return render(intr_p, ext, boxes[-1], pixel_rays=rays)

    bag = tmp_path / "raw.mcap"
    write_bag(bag, grasps=2, camera=(intr_p, ext), scene=raw_scene, info_patch=info, depth_encoding="32FC1")
    errors = {}
    for how in ("auto", "yes"):
        raw = Ros2Bag(bag, TOPICS, rectified=how)
        assert raw.camera.fx == pytest.approx(intr_p["fx"])  # P either way
        report = ingest_logs([bag], tmp_path / how, resolution=64, ros2_topics=TOPICS, rectified=how)
        store = DatasetStore.open(tmp_path / how)
        assert report.attempts_added == 2
        ps = store.meta.pixel_size
        errors[how] = []
        for i, bx in enumerate(boxes[:2]):
            _, want = project(*render(intr_p, ext, bx), intr_p, ext, BOUNDS, ps)
            errors[how].append(np.mean(np.abs(store.attempt(i).height - want) > 3e-3))
    assert max(errors["auto"]) < 0.02 and min(errors["yes"]) > 3 * max(errors["auto"]), errors

    rect = tmp_path / "rect.mcap"
    write_bag(rect, grasps=1, camera=(intr_p, ext), info_patch={"k": info["k"], "p": info["p"]})
    assert Ros2Bag(rect, TOPICS).camera.fx == pytest.approx(intr_p["fx"])  # not K's 8 % longer focal length


@pytest.mark.parametrize("patch,message", [
    ({"distortion_model": "fancy_lens", "d": [0.1, 0, 0, 0, 0]}, "distortion model 'fancy_lens' cannot be undistorted"),
    ({"p": [100.0, 0, 32, -5.0, 0, 100.0, 24, 0, 0, 0, 1, 0]}, "stereo baseline"),
    ({"binning_x": 2}, "binning"),
])
def test_ros2_camera_info_refusals_are_one_line(tmp_path, patch, message):
    bag = tmp_path / "bad.mcap"
    write_bag(bag, grasps=1, info_patch=patch)
    with pytest.raises(UserError, match=message) as info:
        Ros2Bag(bag, TOPICS)
    assert "\n" not in str(info.value) and "/cam/info at t=" in str(info.value)


class SplitWriter:
    """What ``ros2 bag record --max-bag-size`` writes: a new MCAP file (schemas registered again)
    every ``every`` messages, ``rosbag2_0.mcap``, ``rosbag2_1.mcap``, ..., each by mcap_ros2's Writer."""

    def __init__(self, directory, every):
        self.dir, self.every, self.defs, self.names = directory, every, {}, []
        directory.mkdir(parents=True, exist_ok=True)
        self._open()

    def _open(self):
        self.names.append(f"rosbag2_{len(self.names)}.mcap")
        self.file = open(self.dir / self.names[-1], "wb")
        self.w = Writer(self.file, chunk_size=4096)
        self.ids = {n: self.w.register_msgdef(n, t) for n, t in self.defs.items()}
        self.count = 0

    def register_msgdef(self, name, text):
        self.defs[name] = text
        self.ids[name] = self.w.register_msgdef(name, text)
        return name

    def write_message(self, topic, schema, msg, log_time, publish_time):
        if self.count >= self.every:
            self.w.finish()
            self.file.close()
            self._open()
        self.w.write_message(topic, self.ids[schema], msg, log_time=log_time, publish_time=publish_time)
        self.count += 1

    def finish(self):
        self.w.finish()
        self.file.close()

    def metadata_yaml(self):
        import yaml

        info = {"rosbag2_bagfile_information": {"version": 5, "storage_identifier": "mcap",
                                                "relative_file_paths": self.names}}
        (self.dir / "metadata.yaml").write_text(yaml.safe_dump(info))


def test_split_bag_directory_reads_as_one_bag(tmp_path):
    """A bag split into 14 files (/tf_static and the camera info only in the first, episodes running
    across splits) gives the dataset of the same bag in one file, with and without metadata.yaml."""
    from sslbench.ingest.bagfiles import bag_files

    whole = tmp_path / "whole.mcap"
    _, _, ext = write_bag(whole, grasps=3, episodes=2, tf=[camera_tf(ext_of_write_bag())], marker={})
    split = SplitWriter(tmp_path / "split", every=3)
    write_bag(None, grasps=3, episodes=2, tf=[camera_tf(ext)], marker={}, writer=split)
    assert len(split.names) == 14
    files, storage = bag_files(tmp_path / "split")
    assert [f.name for f in files] == split.names and storage == "mcap"  # rosbag2_2 before rosbag2_10
    assert sorted(split.names) != split.names
    topics = TOPICS + ",tf=/tf_static"
    ref = ingest_logs([whole], tmp_path / "ref", resolution=RES, ros2_topics=topics)
    assert ref.complete and ref.attempts_added == 6
    for variant in ("natural order", "metadata.yaml"):
        if variant == "metadata.yaml":
            split.metadata_yaml()
        out = tmp_path / variant.replace(" ", "_")
        report = ingest_logs([tmp_path / "split"], out, resolution=RES, ros2_topics=topics)
        assert report.complete and report.attempts_added == 6 and report.episodes_added == 2, variant
        a, b = DatasetStore.open(tmp_path / "ref"), DatasetStore.open(out)
        for i in range(6):
            assert np.array_equal(a.attempt(i).height, b.attempt(i).height)
            assert a.attempt(i).pixel == b.attempt(i).pixel
        assert ingest_logs([tmp_path / "split"], out, resolution=RES, ros2_topics=topics).attempts_added == 0
    (tmp_path / "split" / "rosbag2_5.mcap").unlink()
    with pytest.raises(UserError, match="lists rosbag2_5.mcap, which the directory lacks"):
        ingest_logs([tmp_path / "split"], tmp_path / "x", resolution=RES, ros2_topics=topics)


def ext_of_write_bag():
    return look_down_camera(64, 48, 60.0, (0.16, 0.16, 0.6))[1]


def mcap_to_db3(src, dst):
    """``ros2 bag convert`` to SQLite, done by rosbags: every message of the MCAP bag, as raw CDR,
    into a rosbag2 SQLite bag (directory with metadata.yaml) written by rosbags' Writer."""
    from mcap.reader import make_reader
    from rosbags.rosbag2 import Writer as RosbagsWriter
    from rosbags.typesys import Stores, get_typestore

    store = get_typestore(Stores.ROS2_HUMBLE)
    with open(src, "rb") as f, RosbagsWriter(dst, version=8) as out:
        conns = {}
        for schema, channel, message in make_reader(f).iter_messages():
            if channel.topic not in conns:
                conns[channel.topic] = out.add_connection(channel.topic, schema.name, typestore=store)
            out.write(conns[channel.topic], message.log_time, message.data)


def test_db3_bag_written_by_rosbags_ingests(tmp_path):
    """A SQLite bag (rosbags' writer) ingests through rosbags to the dataset of the same MCAP bag; the
    bare .db3 file too."""
    pytest.importorskip("rosbags")
    src = tmp_path / "src.mcap"
    write_bag(src, grasps=2, depth_encoding="32FC1")
    mcap_to_db3(src, tmp_path / "bag")
    assert list((tmp_path / "bag").glob("*.db3")) and (tmp_path / "bag" / "metadata.yaml").is_file()
    ref = ingest_logs([src], tmp_path / "ref", resolution=RES, ros2_topics=TOPICS)
    for target in (tmp_path / "bag", next((tmp_path / "bag").glob("*.db3"))):
        out = tmp_path / f"from_{target.name}"
        report = ingest_logs([target], out, resolution=RES, ros2_topics=TOPICS)
        assert report.complete and report.attempts_added == ref.attempts_added == 2
        a, b = DatasetStore.open(tmp_path / "ref"), DatasetStore.open(out)
        for i in range(2):
            assert np.array_equal(a.attempt(i).height, b.attempt(i).height)
            assert np.array_equal(a.attempt(i).color, b.attempt(i).color)


def test_db3_without_rosbags_names_the_conversion(tmp_path, monkeypatch):
    import sys

    pytest.importorskip("rosbags")
    src = tmp_path / "src.mcap"
    write_bag(src, grasps=1)
    mcap_to_db3(src, tmp_path / "bag")
    db3 = next((tmp_path / "bag").glob("*.db3"))
    monkeypatch.setitem(sys.modules, "rosbags.rosbag2", None)
    with pytest.raises(UserError, match=r"needs the rosbags library: install the reader with pip install "
                                        r"'sslbench\[rosbags\]', or convert the bag to MCAP: ros2 bag convert") as info:
        ingest_logs([tmp_path / "bag"], tmp_path / "d", resolution=RES, ros2_topics=TOPICS)
    assert "\n" not in str(info.value)
    with pytest.raises(UserError, match=r"a ROS 2 SQLite bag \(.db3\), not MCAP: ingest it with --ros2"):
        ingest_logs([db3], tmp_path / "d")  # without --ros2


def test_ros2_truncation_says_truncated_and_counts_grasps_seen(tmp_path):
    """Cut inside the first chunk: the error says the bag is truncated (not that a topic is missing).
    Cut anywhere else: every grasp message read counts (added or lost, with or without its frames):
    at least what mcap's own reader gets from the cut file, at most what was recorded, growing with the cut."""
    from mcap.records import Channel, Message
    from mcap.stream_reader import StreamReader
    from mcap.reader import make_reader
    from mcap_ros2.decoder import DecoderFactory

    full = tmp_path / "full.mcap"
    write_bag(full, grasps=5, episodes=2)
    data = full.read_bytes()
    first = tmp_path / "first.mcap"
    first.write_bytes(data[:200])
    with pytest.raises(UserError, match=r"truncated or damaged before any message on /cam/color \(color\): "
                                        r"file ends inside a chunk at byte \d+ \(truncated\)"):
        ingest_logs([first], tmp_path / "d0", resolution=RES, ros2_topics=TOPICS)
    with open(full, "rb") as f:
        reader = make_reader(f, decoder_factories=[DecoderFactory()])
        grasps = {m.log_time for _, _, m, msg in reader.iter_decoded_messages(topics=["/grasp/result"])
                  if json.loads(msg.data).get("event") == "grasp"}

    def read_by_mcap(path):
        n, topics = 0, {}
        try:
            with open(path, "rb") as f:
                for r in StreamReader(f).records:
                    if isinstance(r, Channel):
                        topics[r.id] = r.topic
                    elif isinstance(r, Message) and topics.get(r.channel_id) == "/grasp/result":
                        n += r.log_time in grasps
        except Exception:  # the cut
            pass
        return n

    totals = []
    for frac in (0.2, 0.3, 0.4, 0.5, 0.6):  # the data section ends at about 65 %
        cut = tmp_path / f"cut{frac}.mcap"
        cut.write_bytes(data[: int(len(data) * frac)])
        report = ingest_logs([cut], tmp_path / f"d{frac}", resolution=RES, ros2_topics=TOPICS)
        total = report.attempts_added + report.attempts_dropped
        assert report.exit_code == 1 and all("truncated" in d.reason for d in report.dropped)
        assert read_by_mcap(cut) <= total <= len(grasps) == 10
        totals.append(total)
    assert totals == sorted(totals) and totals[0] >= 2, totals
