"""ROS 2 bags (``ros2 bag record`` in MCAP) as ingest input, decoded with mcap-ros2-support (no ROS needed).

Topic mapping (``--topics color=...,depth=...,info=...,grasp=...``):

* ``color``: ``sensor_msgs/msg/Image`` (rgb8, bgr8, rgba8, bgra8) or ``sensor_msgs/msg/CompressedImage``
  (image_transport's ``compressed``: JPEG, PNG or WebP);
* ``depth``: ``sensor_msgs/msg/Image`` (16UC1 in millimetres, 32FC1 in metres) or
  ``sensor_msgs/msg/CompressedImage`` from image_transport's ``compressedDepth`` (format
  ``"16UC1; compressedDepth png"``: the PNG holds millimetres; ``"32FC1; compressedDepth png"``: the
  PNG holds quantized inverse depth, ``depth = a / (v - b)`` with ``(a, b)`` from the 12-byte header
  before the PNG, ``v = 0`` missing) or a lossless 16-bit PNG in millimetres; aligned to colour.
  Lossy depth (JPEG) and RVL-coded compressedDepth are refused with a one-line error;
* ``info``: ``sensor_msgs/msg/CameraInfo``: the first message gives the camera (:func:`camera_model`):
  rectified frames use ``P``; raw frames with distortion are undistorted with OpenCV into ``P``;
* ``tf`` (optional): ``tf2_msgs/msg/TFMessage``, usually ``/tf_static``: the camera's extrinsics
  when no marker message gives ``camera_extrinsics``. The camera frame is the CameraInfo's
  ``header.frame_id`` (an optical frame: x right, y down, z forward, as OpenCV); the world frame is
  the marker's ``world_frame``, else the root of the camera's tree (the frame the grasp points are
  in). The camera must be fixed: a transform that changes within the bag is an error. When both
  are given, they must agree (5 mm, 1 degree);
* ``grasp``: ``std_msgs/msg/String`` whose ``data`` is one JSON object (datasets/logs.md):
  ``{"event": "empty_bin"}`` begins an episode (its frame is the empty-bin background),
  ``{"event": "grasp", "grasp_point": [x,y,z], "orientation": [r,p,y], "success": true, ...}`` is one
  attempt, ``{"event": "episode_end"}`` ends the episode. ``empty_bin`` (or a ``{"event": "meta"}``
  message) carries ``camera_extrinsics`` (4x4 camera-to-world) and may carry ``bounds``, ``cell``,
  ``object_set``.

Frames are matched to a grasp by time: the colour and depth frames whose ``header.stamp`` is nearest
to the grasp's ``stamp`` (the time of the image it was planned on), within ``tolerance_s``; a grasp
without ``stamp`` takes the last frames received before it. The bag is read twice: once for the
grasp topic and the camera info, once for the frames, keeping only the best frame per grasp.
"""

from __future__ import annotations

import hashlib
import json
import struct
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Iterator

import numpy as np

from sslbench.errors import UserError
from sslbench.ingest.bagfiles import open_bag
from sslbench.ingest.mcapscan import ScannedMessage
from sslbench.ingest.reader import (Dropped, Frame, RawAttempt, RawEpisode, decode_compressed, image_from_buffer,
                                     where)
from sslbench.logger import CameraInfo

ROLES = ("color", "depth", "info", "grasp")
OPTIONAL_ROLES = ("tf",)
IMAGE, COMPRESSED = "sensor_msgs/msg/Image", "sensor_msgs/msg/CompressedImage"
SCHEMAS = {"color": (IMAGE, COMPRESSED), "depth": (IMAGE, COMPRESSED),
           "info": ("sensor_msgs/msg/CameraInfo",), "grasp": ("std_msgs/msg/String",),
           "tf": ("tf2_msgs/msg/TFMessage",)}
#: a transform that moves by more than this within a bag means the camera is not fixed (metres, radians)
TF_STILL = (1e-3, np.deg2rad(0.1))
#: a marker's camera_extrinsics and the tf tree must agree this well (metres, radians)
TF_AGREE = (5e-3, np.deg2rad(1.0))
#: compressedDepth's ConfigHeader before the image: int32 format, float32 depthParam[2] (little-endian)
DEPTH_HEADER = struct.Struct("<iff")
PNG_SIGNATURE = b"\x89PNG\r\n\x1a\n"
DEFAULT_TOLERANCE_S = 0.05

_SEP = "=" * 80
_TIME = "MSG: builtin_interfaces/Time\nint32 sec\nuint32 nanosec\n"
_HEADER = "MSG: std_msgs/Header\nbuiltin_interfaces/Time stamp\nstring frame_id\n"
#: The ros2msg schema texts ``ros2 bag record`` writes (message, then each dependency), for writing test bags.
IMAGE_MSGDEF = (
    "std_msgs/Header header\nuint32 height\nuint32 width\nstring encoding\nuint8 is_bigendian\n"
    f"uint32 step\nuint8[] data\n{_SEP}\n{_HEADER}{_SEP}\n{_TIME}")
COMPRESSED_IMAGE_MSGDEF = f"std_msgs/Header header\nstring format\nuint8[] data\n{_SEP}\n{_HEADER}{_SEP}\n{_TIME}"
CAMERA_INFO_MSGDEF = (
    "std_msgs/Header header\nuint32 height\nuint32 width\nstring distortion_model\nfloat64[] d\n"
    "float64[9] k\nfloat64[9] r\nfloat64[12] p\nuint32 binning_x\nuint32 binning_y\n"
    f"sensor_msgs/RegionOfInterest roi\n{_SEP}\n{_HEADER}{_SEP}\n{_TIME}{_SEP}\n"
    "MSG: sensor_msgs/RegionOfInterest\nuint32 x_offset\nuint32 y_offset\nuint32 height\nuint32 width\n"
    "bool do_rectify\n")
STRING_MSGDEF = "string data\n"
TF_MESSAGE_MSGDEF = (
    f"geometry_msgs/TransformStamped[] transforms\n{_SEP}\nMSG: geometry_msgs/TransformStamped\n"
    f"std_msgs/Header header\nstring child_frame_id\ngeometry_msgs/Transform transform\n{_SEP}\n"
    "MSG: geometry_msgs/Transform\ngeometry_msgs/Vector3 translation\ngeometry_msgs/Quaternion rotation\n"
    f"{_SEP}\nMSG: geometry_msgs/Quaternion\nfloat64 x 0\nfloat64 y 0\nfloat64 z 0\nfloat64 w 1\n{_SEP}\n"
    f"MSG: geometry_msgs/Vector3\nfloat64 x\nfloat64 y\nfloat64 z\n{_SEP}\n{_HEADER}{_SEP}\n{_TIME}")


def parse_topics(text: str | dict) -> dict[str, str]:
    """``"color=/a,depth=/b,info=/c,grasp=/d[,tf=/e]"`` -> ``{"color": "/a", ...}`` (four roles required,
    ``tf`` optional)."""
    if isinstance(text, dict):
        pairs = dict(text)
    else:
        pairs = {}
        for part in filter(None, (p.strip() for p in str(text).split(","))):
            if "=" not in part:
                raise UserError(f"--topics: {part!r} is not role=topic (roles: {', '.join(ROLES + OPTIONAL_ROLES)})")
            role, topic = (s.strip() for s in part.split("=", 1))
            pairs[role] = topic
    unknown = sorted(set(pairs) - set(ROLES) - set(OPTIONAL_ROLES))
    missing = [r for r in ROLES if r not in pairs]
    if unknown or missing:
        raise UserError(f"--topics needs {', '.join(ROLES)} (and optionally {', '.join(OPTIONAL_ROLES)}); "
                        + (f"unknown {', '.join(unknown)}" if unknown else f"missing {', '.join(missing)}"))
    return pairs


def decode_ros_compressed(buf: bytes, fmt: str, role: str, at: str) -> np.ndarray:
    """A ``sensor_msgs/CompressedImage`` as colour (uint8 RGB) or depth (float32 metres, NaN missing).

    ``fmt`` is image_transport's format string, e.g. ``"bgr8; jpeg compressed bgr8"``, ``"png"`` or
    ``"16UC1; compressedDepth png"`` (see the module docstring for depth)."""
    import cv2

    low = fmt.lower()
    if role == "color":
        codec = next((c for c in ("png", "jpeg", "jpg", "webp") if c in low), fmt)
        return decode_compressed(buf, codec, at)
    if "rvl" in low:
        raise UserError(f"{at}: compressedDepth format {fmt!r} (RVL) is not supported; record depth as "
                        f"compressedDepth png or raw sensor_msgs/Image")
    if "compresseddepth" in low:
        start = buf.find(PNG_SIGNATURE, 0, DEPTH_HEADER.size + len(PNG_SIGNATURE))
        if start < 0:
            raise UserError(f"{at}: compressedDepth data ({fmt!r}) holds no PNG after its header")
        encoding = low.split(";")[0].strip()
        if encoding not in ("16uc1", "32fc1", "mono16"):
            raise UserError(f"{at}: compressedDepth of {fmt.split(';')[0].strip()!r} is not supported "
                            f"(16UC1 or 32FC1)")
        if encoding == "32fc1" and start < DEPTH_HEADER.size:
            raise UserError(f"{at}: 32FC1 compressedDepth needs its 12-byte header (quantization a, b)")
        _, quant_a, quant_b = DEPTH_HEADER.unpack_from(buf) if encoding == "32fc1" else (0, 0.0, 0.0)
        buf = buf[start:]
    elif "png" in low:
        encoding = "16uc1"  # a plain PNG on a depth topic: 16-bit millimetres
    else:
        raise UserError(f"{at}: compressed depth format {fmt!r} is not accepted (lossy or unknown); "
                        f"use compressedDepth png or raw sensor_msgs/Image")
    img = cv2.imdecode(np.frombuffer(buf, np.uint8), cv2.IMREAD_UNCHANGED)
    if img is None or img.dtype != np.uint16 or img.ndim != 2:
        raise UserError(f"{at}: compressed depth ({fmt!r}) does not decode as a single-channel 16-bit PNG")
    if encoding == "32fc1":
        v = img.astype(np.float32)
        with np.errstate(divide="ignore", invalid="ignore"):
            return np.where(img > 0, np.float32(quant_a) / (v - np.float32(quant_b)), np.float32(np.nan))
    return img.astype(np.float32) * np.float32(1e-3)


#: CameraInfo distortion models that can be undistorted (OpenCV's pinhole and fisheye models).
DISTORTION_MODELS = ("plumb_bob", "rational_polynomial", "equidistant")
RECTIFIED_CHOICES = ("auto", "yes", "no")


@dataclass
class CameraModel:
    """The pinhole camera of the frames sslbench projects, from a ``sensor_msgs/CameraInfo``.

    ROS (and Foxglove) define ``P`` as the camera matrix of the *rectified* image and ``K``, ``D``
    as the model of the raw one. Rectified frames are used as they are, with ``fx, fy, cx, cy`` from
    ``P``; raw frames with distortion are undistorted with OpenCV into that same rectified image
    (``maps``: colour bilinear, depth nearest so that no depth is made up between an object and the
    floor). The rectified camera is the CameraInfo frame turned by ``R`` (identity for one camera):
    ``rotation`` is ``R`` transposed, applied to the extrinsics.
    """

    width: int
    height: int
    fx: float
    fy: float
    cx: float
    cy: float
    rotation: np.ndarray
    maps: tuple | None = None  # (map_x, map_y) float32 of cv2.remap, or None: frames used as they are
    how: str = ""

    def extrinsics(self, camera_to_world: np.ndarray) -> np.ndarray:
        """Camera-to-world of the rectified camera, from that of the CameraInfo frame."""
        rot = np.eye(4)
        rot[:3, :3] = self.rotation
        return np.asarray(camera_to_world, dtype=np.float64) @ rot

    def frame(self, color: np.ndarray, depth: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        if self.maps is None:
            return color, depth
        import cv2

        mx, my = self.maps
        return (cv2.remap(color, mx, my, cv2.INTER_LINEAR, borderMode=cv2.BORDER_CONSTANT),
                cv2.remap(depth, mx, my, cv2.INTER_NEAREST, borderMode=cv2.BORDER_CONSTANT))


def camera_model(info, image_topic: str, rectified: str, at: str) -> CameraModel:
    """The :class:`CameraModel` of a decoded CameraInfo for frames on ``image_topic``.

    ``rectified``: "yes" (the frames are rectified: use ``P``), "no" (raw frames: undistort with
    ``K``, ``D``), "auto": rectified when ``D`` is all zero or the topic's name says ``rect`` (as
    image_proc's ``image_rect`` topics do), else raw.
    """
    import cv2

    if rectified not in RECTIFIED_CHOICES:
        raise UserError(f"--rectified {rectified!r}: choose {', '.join(RECTIFIED_CHOICES)}")
    w, h = int(info.width), int(info.height)
    k = np.asarray([float(v) for v in info.k], dtype=np.float64).reshape(3, 3)
    d = np.asarray([float(v) for v in info.d], dtype=np.float64)
    r = np.asarray([float(v) for v in info.r], dtype=np.float64).reshape(3, 3)
    p = np.asarray([float(v) for v in info.p], dtype=np.float64).reshape(3, 4)
    if not np.any(r):
        r = np.eye(3)  # an unset R (all zeros) means no rectification
    if max(int(info.binning_x), int(info.binning_y)) > 1 or int(info.roi.width) or int(info.roi.height):
        raise UserError(f"{at}: CameraInfo with binning ({info.binning_x}x{info.binning_y}) or a region of interest "
                        "is not supported; record full-resolution frames")
    if not np.any(p[:, :3]):
        if not np.any(k):
            raise UserError(f"{at}: CameraInfo has neither P nor K (an uncalibrated camera)")
        p = np.hstack([k, np.zeros((3, 1))])  # no P: the camera matrix is K
    if abs(p[0, 3]) > 1e-9 or abs(p[1, 3]) > 1e-9:
        raise UserError(f"{at}: CameraInfo's P has a stereo baseline (Tx={p[0, 3]:g}, Ty={p[1, 3]:g}); use the "
                        "left (or a single) camera's frames")
    new = p[:, :3]
    distorted = bool(np.any(d != 0))
    is_rect = rectified == "yes" or (rectified == "auto" and (not distorted or "rect" in image_topic.lower()))
    maps, how = None, "rectified frames, camera matrix from P"
    if not is_rect and distorted:
        model = str(info.distortion_model)
        if model not in DISTORTION_MODELS:
            raise UserError(f"{at}: distortion model {model!r} cannot be undistorted (supported: "
                            f"{', '.join(DISTORTION_MODELS)}); record rectified frames (image_proc's image_rect)")
        if model == "equidistant":
            if d.size < 4:
                raise UserError(f"{at}: equidistant distortion needs 4 coefficients, got {d.size}")
            maps = cv2.fisheye.initUndistortRectifyMap(k, d[:4], r, new, (w, h), cv2.CV_32FC1)
        else:
            maps = cv2.initUndistortRectifyMap(k, d, r, new, (w, h), cv2.CV_32FC1)
        how = f"raw frames undistorted ({model}, K and D) into the rectified camera P"
    elif not is_rect:
        how = "raw frames without distortion, camera matrix from P"
    return CameraModel(w, h, float(new[0, 0]), float(new[1, 1]), float(new[0, 2]), float(new[1, 2]), r.T.copy(),
                       maps, how)


def _transform(t) -> np.ndarray:
    """A geometry_msgs/Transform as a 4x4 matrix (the child frame's pose in the parent frame)."""
    from sslbench.geometry import quaternion_to_matrix

    m = np.eye(4)
    r = t.rotation
    m[:3, :3] = quaternion_to_matrix([r.x, r.y, r.z, r.w])
    m[:3, 3] = [t.translation.x, t.translation.y, t.translation.z]
    return m


def _pose_difference(a: np.ndarray, b: np.ndarray) -> tuple[float, float]:
    """(metres, radians) between two 4x4 poses."""
    cos = (np.trace(a[:3, :3].T @ b[:3, :3]) - 1.0) / 2.0
    return float(np.linalg.norm(a[:3, 3] - b[:3, 3])), float(np.arccos(np.clip(cos, -1.0, 1.0)))


class TfTree:
    """Static transforms read from TFMessages: ``parent -> child`` edges, each a 4x4 child pose in parent."""

    def __init__(self):
        self.edges: dict[str, tuple[str, np.ndarray]] = {}  # child -> (parent, pose of child in parent)

    def add(self, msg, at: str) -> None:
        for ts in msg.transforms:
            parent, child = str(ts.header.frame_id).lstrip("/"), str(ts.child_frame_id).lstrip("/")
            pose = _transform(ts.transform)
            if child in self.edges:
                old_parent, old = self.edges[child]
                moved = _pose_difference(old, pose)
                if old_parent != parent or moved[0] > TF_STILL[0] or moved[1] > TF_STILL[1]:
                    raise UserError(f"{at}: transform {parent} -> {child} changes within the bag (by "
                                    f"{moved[0] * 1e3:.1f} mm, {np.rad2deg(moved[1]):.2f} deg); sslbench needs a "
                                    f"fixed camera")
                continue
            self.edges[child] = (parent, pose)

    def _to_root(self, frame: str) -> tuple[str, np.ndarray]:
        """(root frame, pose of ``frame`` in the root)."""
        pose, seen = np.eye(4), {frame}
        while frame in self.edges:
            frame, up = self.edges[frame][0], self.edges[frame][1]
            pose = up @ pose
            if frame in seen:
                raise UserError(f"tf: the transforms form a loop through {frame!r}")
            seen.add(frame)
        return frame, pose

    def camera_to_world(self, camera: str, world: str | None, where: str) -> np.ndarray:
        """The camera frame's pose in ``world`` (default: the root of the camera's tree)."""
        if camera not in self.edges:
            have = ", ".join(sorted(self.edges)) or "none"
            raise UserError(f"{where}: no transform to the camera frame {camera!r} (child frames: {have})")
        root, cam = self._to_root(camera)
        if world is None or world == root:
            return cam
        world_root, w = self._to_root(world)
        if world_root != root:
            raise UserError(f"{where}: no transform between world frame {world!r} and camera frame {camera!r}")
        return np.linalg.inv(w) @ cam


def _ns(stamp) -> int:
    """Nanoseconds of a ROS time (``header.stamp``) or of a JSON stamp (seconds, or {sec, nanosec})."""
    if isinstance(stamp, dict):
        return int(stamp.get("sec", 0)) * 1_000_000_000 + int(stamp.get("nanosec", stamp.get("nsec", 0)))
    if isinstance(stamp, (int, float)):
        return int(round(float(stamp) * 1e9))
    return int(stamp.sec) * 1_000_000_000 + int(stamp.nanosec)


@dataclass
class _Event:
    """One grasp-topic message: its JSON, log time, and the frame it needs."""

    obj: dict
    log_time: int
    at: str
    target_ns: int | None  # header stamp to match; None: the last frames before log_time
    lost_before: int  # len(scan.lost_data) when it was read


@dataclass
class _Best:
    """The best frame found so far for one event, per role."""

    diff: int
    msg: Any
    at: str


class Ros2Bag:
    """A ROS 2 bag read through a topic mapping; same interface as :class:`SslbenchLog`."""

    def __init__(self, path, topics: dict[str, str] | str, bounds=None, tolerance_s: float = DEFAULT_TOLERANCE_S,
                 rectified: str = "auto"):
        from mcap.records import Schema
        from mcap_ros2.decoder import DecoderFactory

        self.path = Path(path)
        self.topics = parse_topics(topics)
        self.tolerance_ns = int(round(float(tolerance_s) * 1e9))
        if rectified not in RECTIFIED_CHOICES:
            raise UserError(f"--rectified {rectified!r}: choose {', '.join(RECTIFIED_CHOICES)}")
        self.rectified = rectified
        self.scan = open_bag(self.path)
        present = self.scan.topics()
        for role, topic in self.topics.items():
            if topic not in present and self.scan.lost_data:
                raise UserError(f"{self.path}: truncated or damaged before any message on {topic} ({role}): "
                                f"{'; '.join(d.reason for d in self.scan.lost_data)}")
            if topic not in present:
                have = ", ".join(f"{t} ({s})" for t, s in sorted(present.items())) or "none"
                raise UserError(f"{self.path}: {role} topic {topic!r} is not in the bag; the bag has: {have}")
            if present[topic] not in SCHEMAS[role]:
                raise UserError(f"{self.path}: {role} topic {topic!r} has schema {present[topic]!r}, "
                                f"expected {' or '.join(SCHEMAS[role])}")
        self._factory = DecoderFactory()
        self._decoders: dict[str, Any] = {}
        self._schema_cls = Schema
        self.dropped: list[Dropped] = []
        self._read_grasps(bounds)

    # -- decoding -------------------------------------------------------------------------------
    def _decode(self, msg: ScannedMessage, at: str):
        dec = msg.decode or self._decoders.get(msg.topic)
        if dec is None:
            if msg.schema_encoding != "ros2msg" or msg.message_encoding != "cdr":
                raise UserError(f"{at}: schema encoding {msg.schema_encoding!r} / message encoding "
                                f"{msg.message_encoding!r} not supported (ros2msg + cdr only; ros2idl is not)")
            schema = self._schema_cls(id=len(self._decoders) + 1, name=msg.schema_name,
                                      encoding=msg.schema_encoding, data=msg.schema_data)
            try:
                dec = self._factory.decoder_for(msg.message_encoding, schema)
            except Exception as exc:
                raise UserError(f"{at}: cannot parse the {msg.schema_name} schema ({exc})") from None
            self._decoders[msg.topic] = dec
        try:
            return dec(msg.data)
        except Exception as exc:
            raise UserError(f"{at}: message does not decode as {msg.schema_name} ({type(exc).__name__})") from None

    def _frame_array(self, decoded, role: str, at: str) -> np.ndarray:
        if hasattr(decoded, "format"):  # sensor_msgs/CompressedImage: the size is known once decoded
            arr = decode_ros_compressed(bytes(decoded.data), str(decoded.format), role, at)
            self._check_size(arr.shape[1], arr.shape[0], at)
            return arr
        w, h = int(decoded.width), int(decoded.height)
        self._check_size(w, h, at)
        return image_from_buffer(bytes(decoded.data), w, h, int(decoded.step), str(decoded.encoding), role, at,
                                 bigendian=bool(decoded.is_bigendian))

    def _check_size(self, w: int, h: int, at: str) -> None:
        if (w, h) != (self.camera.width, self.camera.height):
            raise UserError(f"{at}: frame size {w}x{h} disagrees with the intrinsics "
                            f"({self.camera.width}x{self.camera.height})")

    # -- pass 1: camera info and the grasp topic ------------------------------------------------
    def _read_grasps(self, bounds) -> None:
        info = None
        self.events: list[_Event] = []
        digest = hashlib.sha256()
        meta: dict[str, Any] = {}
        tree = TfTree()
        want = {self.topics["info"], self.topics["grasp"], self.topics.get("tf")}
        for msg in self.scan.messages():
            if msg.topic not in want:
                continue
            at = where(self.path, msg.topic, msg.log_time)
            decoded = self._decode(msg, at)
            if msg.topic == self.topics.get("tf"):
                tree.add(decoded, at)
                continue
            if msg.topic == self.topics["info"]:
                info = info or (decoded, at)
                continue
            digest.update(msg.data)
            try:
                obj = json.loads(decoded.data)
            except ValueError:
                raise UserError(f"{at}: grasp message is not JSON") from None
            if not isinstance(obj, dict) or obj.get("event", "grasp") not in ("grasp", "empty_bin", "episode_end", "meta"):
                raise UserError(f"{at}: grasp message needs an event of grasp, empty_bin, episode_end or meta")
            for key in ("camera_extrinsics", "bounds", "cell", "object_set", "pixel_size", "world_frame"):
                if key in obj:
                    meta[key] = obj[key]
            if obj.get("event", "grasp") == "meta":
                continue
            target = _ns(obj["stamp"]) if obj.get("stamp") is not None else None
            self.events.append(_Event(obj, msg.log_time, at, target, len(self.scan.lost_data)))
        if info is None:
            raise UserError(f"{self.path}: no sensor_msgs/CameraInfo message on {self.topics['info']}")
        extrinsics = self._extrinsics(meta, tree, str(info[0].header.frame_id).lstrip("/"))
        bounds = bounds if bounds is not None else meta.get("bounds")
        if bounds is None:
            raise UserError(f"{self.path}: the bag gives no workspace bounds; pass --bounds x0,x1,y0,y1,z0,z1")
        dec, at = info
        self.model = camera_model(dec, self.topics["color"], self.rectified, at)
        m = self.model
        self.camera = CameraInfo(m.width, m.height, m.fx, m.fy, m.cx, m.cy, extrinsics=m.extrinsics(extrinsics))
        b = np.asarray(bounds, dtype=np.float64)
        ps = float(meta.get("pixel_size") or max(b[0, 1] - b[0, 0], b[1, 1] - b[1, 0]) / 128)
        self.meta = {"camera": self.camera.to_dict(), "cell": meta.get("cell"), "bounds": b.tolist(),
                     "pixel_size": ps, "object_set": list(meta.get("object_set") or []), "noise": None,
                     "source": {"kind": "robot", "generator": None, "cell": meta.get("cell")}}
        self.id_prefix = f"ros2-{digest.hexdigest()[:12]}"
        self.trust_pixels = "pixel_size" in meta  # a grasp's pixel means something only at a known pixel size
        self.pass1_damage = list(self.scan.damage)
        self.cut_events = self._cut_events()

    def _cut_events(self) -> list[str]:
        """The events of the grasp messages in a chunk cut off by the end of the bag (what it lost)."""
        if not self.scan.damage or not self.scan.damage[-1].partial:
            return []
        events = []
        for msg in self.scan.damage[-1].partial:
            if msg.topic != self.topics["grasp"]:
                continue
            try:
                obj = json.loads(self._decode(msg, "cut-off chunk").data)
                events.append(str(obj.get("event", "grasp")) if isinstance(obj, dict) else "")
            except (UserError, ValueError):
                continue
        return events

    def _extrinsics(self, meta: dict, tree: TfTree, camera_frame: str) -> np.ndarray:
        """Camera-to-world from the marker's camera_extrinsics or the tf topic (both: they must agree)."""
        marker = None
        if "camera_extrinsics" in meta:
            marker = np.asarray(meta["camera_extrinsics"], dtype=np.float64)
            if marker.shape != (4, 4) or not np.all(np.isfinite(marker)):
                raise UserError(f"{self.path}: camera_extrinsics must be a 4x4 matrix of numbers")
        if "tf" not in self.topics:
            if marker is None:
                raise UserError(f"{self.path}: no camera_extrinsics (4x4 camera-to-world) in an empty_bin or meta "
                                f"message on {self.topics['grasp']}, and no tf topic mapped (see datasets/logs.md)")
            return marker
        from_tf = tree.camera_to_world(camera_frame, meta.get("world_frame"), f"{self.path}: {self.topics['tf']}")
        if marker is not None:
            dist, angle = _pose_difference(marker, from_tf)
            if dist > TF_AGREE[0] or angle > TF_AGREE[1]:
                raise UserError(f"{self.path}: camera_extrinsics and {self.topics['tf']} disagree by "
                                f"{dist * 1e3:.1f} mm, {np.rad2deg(angle):.1f} deg; give one of them")
        return marker if marker is not None else from_tf

    def expected_attempts(self) -> int | None:
        return sum(1 for e in self.events if e.obj.get("event", "grasp") == "grasp")

    # -- pass 2: the frames ---------------------------------------------------------------------
    def _match_frames(self) -> dict[tuple[int, str], _Best]:
        """For each event index and role (color, depth) the decoded image message nearest in time."""
        best: dict[tuple[int, str], _Best] = {}
        timed = sorted((e.target_ns, i) for i, e in enumerate(self.events) if e.target_ns is not None)
        stamps = np.array([t for t, _ in timed], dtype=np.int64)
        ids = [i for _, i in timed]
        before = sorted((e.log_time, i) for i, e in enumerate(self.events) if e.target_ns is None)
        last: dict[str, _Best] = {}
        pointer = 0
        roles = {self.topics["color"]: "color", self.topics["depth"]: "depth"}
        for msg in self.scan.messages():
            while pointer < len(before) and before[pointer][0] < msg.log_time:
                for role, b in last.items():
                    best[(before[pointer][1], role)] = b
                pointer += 1
            role = roles.get(msg.topic)
            if role is None:
                continue
            at = where(self.path, msg.topic, msg.log_time)
            decoded = self._decode(msg, at)
            last[role] = _Best(0, decoded, at)
            if not len(stamps):
                continue
            t = _ns(decoded.header.stamp)
            lo, hi = np.searchsorted(stamps, [t - self.tolerance_ns, t + self.tolerance_ns + 1])
            for j in range(lo, hi):
                diff = abs(int(stamps[j]) - t)
                key = (ids[j], role)
                if key not in best or diff < best[key].diff:
                    best[key] = _Best(diff, decoded, at)
        for p in range(pointer, len(before)):
            for role, b in last.items():
                best[(before[p][1], role)] = b
        return best

    def _frame(self, best, i: int, event: _Event) -> Frame | None:
        """The event's colour/depth frame; None when it is missing and the bag lost data (damage)."""
        got = {role: best.get((i, role)) for role in ("color", "depth")}
        missing = [self.topics[r] for r, b in got.items() if b is None]
        if missing and any(d.lost for d in self.pass1_damage):
            return None
        if missing:
            how = (f"within {self.tolerance_ns / 1e9:g} s of stamp {event.target_ns / 1e9:.6f} s"
                   if event.target_ns is not None else "before it")
            raise UserError(f"{event.at}: no frame on {', '.join(missing)} {how}")
        return Frame(*self.model.frame(self._frame_array(got["color"].msg, "color", got["color"].at),
                                       self._frame_array(got["depth"].msg, "depth", got["depth"].at)))

    def episodes(self) -> Iterator[RawEpisode]:
        best = self._match_frames()
        current: RawEpisode | None = None
        lost_at_begin = 0
        frames_lost = False
        index = 0
        for i, ev in enumerate(self.events):
            kind = ev.obj.get("event", "grasp")
            if kind in ("empty_bin", "episode_end") and current is not None:
                if ev.lost_before > lost_at_begin or frames_lost:
                    self._drop_damaged(current)
                else:
                    yield current
                current = None
            if kind == "empty_bin":
                eid = str(ev.obj.get("episode_id") or f"{self.id_prefix}-{index:05d}")
                seed = ev.obj.get("scene_seed")
                background = self._frame(best, i, ev)
                current = RawEpisode(eid, None if seed is None else int(seed), background, [], ev.log_time)
                lost_at_begin, frames_lost = ev.lost_before, background is None
                index += 1
            elif kind == "grasp":
                if current is None:
                    self.dropped.append(Dropped(None, 1, f"{ev.at}: grasp before any empty_bin marker"))
                    continue
                attempt = self._attempt(best, i, ev)
                frames_lost = frames_lost or attempt is None
                current.records += 1
                if attempt is not None:
                    current.attempts.append(attempt)
        later = self.cut_events
        damaged = any(d.lost for d in self.pass1_damage)
        if current is None and damaged and (not later or later[0] != "empty_bin"):
            first = later.index("empty_bin") if "empty_bin" in later else len(later)
            self.dropped.append(Dropped(None, later[:first].count("grasp"),
                                        f"data lost after the last complete episode: {self._damage_reason()}"))
        if current is not None:
            why = (f"bag ends mid-episode: {self._damage_reason()}" if damaged
                   else "bag ends without an episode_end marker")
            first = later.index("empty_bin") if "empty_bin" in later else len(later)
            self.dropped.append(Dropped(current.episode_id, current.records + later[:first].count("grasp"), why))
        starts = [k for k, e in enumerate(later) if e == "empty_bin"]
        for a, b in zip(starts, starts[1:] + [len(later)]):
            self.dropped.append(Dropped(None, later[a:b].count("grasp"),
                                        f"episode begins in the cut-off part of the bag: {self._damage_reason()}"))

    def _damage_reason(self) -> str:
        return "; ".join(d.reason for d in self.pass1_damage if d.lost) or "bag damaged"

    def _drop_damaged(self, ep: RawEpisode) -> None:
        self.dropped.append(Dropped(ep.episode_id, ep.records, f"episode damaged: {self._damage_reason()}"))

    def _attempt(self, best, i: int, ev: _Event) -> RawAttempt | None:
        o = ev.obj
        try:
            point = np.asarray(o["grasp_point"], dtype=np.float64).reshape(3)
            euler = np.asarray(o["orientation"], dtype=np.float64).reshape(3)
            success = o["success"]
            pixel = (None if o.get("pixel") is None or not self.trust_pixels
                     else (int(o["pixel"][0]), int(o["pixel"][1])))
        except (KeyError, ValueError, TypeError, IndexError) as exc:
            raise UserError(f"{ev.at}: grasp message needs grasp_point [x,y,z], orientation [roll,pitch,yaw] "
                            f"and success ({type(exc).__name__}: {exc})") from None
        if not isinstance(success, bool):
            raise UserError(f"{ev.at}: success must be true or false, got {success!r}")
        extras = dict(o.get("extras") or {})
        frame = self._frame(best, i, ev)
        if frame is None:
            return None
        return RawAttempt(frame, point, euler, success, pixel,
                          ev.target_ns if ev.target_ns is not None else ev.log_time, extras=extras)
