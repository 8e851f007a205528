"""GraspLogger: record grasp attempts from a robot cell or the simulator as an MCAP log.

A log opens in Foxglove as it is, whole: frames use Foxglove's ``foxglove.RawImage`` (or, with
``image_format``, ``foxglove.CompressedImage``) and ``foxglove.CameraCalibration`` schemas (JSON
encoding, bytes base64 as Foxglove's JSON schemas say), the camera's pose is a
``foxglove.FrameTransform`` (world -> camera, and world -> heightmap for the heightmap-space maps),
each attempt's grasp is drawn on its colour frame (``foxglove.ImageAnnotations``); attempts and episode
markers use the JSON schemas ``sslbench.Attempt`` and ``sslbench.EpisodeMarker`` defined below. The
Foxglove schemas here are copies of the fields of Foxglove's published schemas (tests/test_logger.py
checks every message against the official definitions). The topics, schemas and the metadata record
are documented in datasets/logs.md.

Crash safety: the writer's chunk is closed, written and fsynced after every ``end_episode``, so a
process killed mid-episode leaves a file whose completed episodes all ingest (the MCAP summary is then
missing; the ingest reads the file sequentially and drops the unfinished episode).

Example::

    cam = CameraInfo(640, 480, fx, fy, cx, cy, extrinsics)       # 4x4 camera-to-world, OpenCV axes
    with GraspLogger("cell1.mcap", camera=cam, cell="cell-1", bounds=b, pixel_size=0.002) as log:
        log.begin_episode(empty_color, empty_depth)
        log.attempt(color, depth, grasp_point, orientation, success)
        log.end_episode()
"""

from __future__ import annotations

import base64
import datetime as _dt
import json
import os
import time
import uuid
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Sequence

import numpy as np

from sslbench.errors import UserError

LOG_FORMAT = "sslbench-log"
#: 2: gt_action as three 32FC1 maps, FrameTransform and ImageAnnotations topics, heightmap frame id,
#: optional CompressedImage frames. Version 1 logs (gt_action as one 32FC3 image) are still read.
LOG_FORMAT_VERSION = 2
METADATA_NAME = "sslbench"

TOPIC_CALIBRATION = "/camera/calibration"
TOPIC_COLOR = "/camera/color"
TOPIC_DEPTH = "/camera/depth"
TOPIC_EPISODE = "/sslbench/episode"
TOPIC_ATTEMPT = "/sslbench/attempt"
TOPIC_GT_Q = "/sslbench/gt_q"
TOPIC_GT_ACTION = "/sslbench/gt_action"  # format version 1: one 32FC3 map (still read)
#: format version 2: the ground-truth Euler map as three 32FC1 maps, which Foxglove can show
TOPICS_GT_ACTION = ("/sslbench/gt_action/roll", "/sslbench/gt_action/pitch", "/sslbench/gt_action/yaw")
TOPIC_TF = "/tf"
TOPIC_ANNOTATIONS = "/camera/color/annotations"
CAMERA_FRAME = "camera"
WORLD_FRAME = "world"
#: heightmap-space maps: x along columns, y along rows, origin at the bounds' lower corner (z0 = floor)
HEIGHTMAP_FRAME = "heightmap"
IMAGE_FORMATS = ("raw", "png", "jpeg")
JPEG_QUALITY = 90

_TIME = {
    "type": "object",
    "title": "time",
    "properties": {"sec": {"type": "integer", "minimum": 0},
                   "nsec": {"type": "integer", "minimum": 0, "maximum": 999999999}},
}

#: foxglove.RawImage, JSON schema (same fields as Foxglove's published schema).
RAW_IMAGE_SCHEMA: dict = {
    "title": "foxglove.RawImage",
    "description": "A raw image",
    "type": "object",
    "properties": {
        "timestamp": {**_TIME, "description": "Timestamp of image"},
        "frame_id": {"type": "string", "description": "Frame of reference for the image (OpenCV camera axes)"},
        "width": {"type": "integer", "minimum": 0, "description": "Image width"},
        "height": {"type": "integer", "minimum": 0, "description": "Image height"},
        "encoding": {"type": "string", "description": "Encoding of the raw image data (rgb8, 32FC1, 16UC1, ...)"},
        "step": {"type": "integer", "minimum": 0, "description": "Byte length of a single row"},
        "data": {"type": "string", "contentEncoding": "base64", "description": "Raw image data"},
    },
}

#: foxglove.CameraCalibration, JSON schema (same fields as Foxglove's published schema).
CAMERA_CALIBRATION_SCHEMA: dict = {
    "title": "foxglove.CameraCalibration",
    "description": "Camera calibration parameters",
    "type": "object",
    "properties": {
        "timestamp": {**_TIME, "description": "Timestamp of calibration data"},
        "frame_id": {"type": "string", "description": "Frame of reference for the camera"},
        "width": {"type": "integer", "minimum": 0, "description": "Image width"},
        "height": {"type": "integer", "minimum": 0, "description": "Image height"},
        "distortion_model": {"type": "string", "description": "Name of distortion model"},
        "D": {"type": "array", "items": {"type": "number"}, "description": "Distortion parameters"},
        "K": {"type": "array", "items": {"type": "number"}, "minItems": 9, "maxItems": 9,
              "description": "Intrinsic camera matrix (3x3 row-major matrix)"},
        "R": {"type": "array", "items": {"type": "number"}, "minItems": 9, "maxItems": 9,
              "description": "Rectification matrix (3x3 row-major matrix)"},
        "P": {"type": "array", "items": {"type": "number"}, "minItems": 12, "maxItems": 12,
              "description": "Projection/camera matrix (3x4 row-major matrix)"},
    },
}

#: foxglove.CompressedImage, JSON schema (same fields as Foxglove's published schema).
COMPRESSED_IMAGE_SCHEMA: dict = {
    "title": "foxglove.CompressedImage",
    "description": "A compressed image",
    "type": "object",
    "properties": {
        "timestamp": {**_TIME, "description": "Timestamp of image"},
        "frame_id": {"type": "string", "description": "Frame of reference for the image"},
        "data": {"type": "string", "contentEncoding": "base64", "description": "Compressed image data"},
        "format": {"type": "string", "description": "Image format (webp, jpeg, png)"},
    },
}

_XYZ = {"type": "object", "properties": {k: {"type": "number"} for k in "xyz"}}
_XYZW = {"type": "object", "properties": {k: {"type": "number"} for k in "xyzw"}}
_POINT2 = {"type": "object", "title": "foxglove.Point2", "properties": {"x": {"type": "number"}, "y": {"type": "number"}}}
_COLOR = {"type": "object", "title": "foxglove.Color",
          "properties": {k: {"type": "number", "minimum": 0, "maximum": 1} for k in "rgba"}}
_KEY_VALUES = {"type": "array", "items": {"type": "object", "title": "foxglove.KeyValuePair",
                                          "properties": {"key": {"type": "string"}, "value": {"type": "string"}}}}

#: foxglove.FrameTransform, JSON schema (same fields as Foxglove's published schema).
FRAME_TRANSFORM_SCHEMA: dict = {
    "title": "foxglove.FrameTransform",
    "description": "A transform between two reference frames in 3D space",
    "type": "object",
    "properties": {
        "timestamp": {**_TIME, "description": "Timestamp of transform"},
        "parent_frame_id": {"type": "string", "description": "Name of the parent frame"},
        "child_frame_id": {"type": "string", "description": "Name of the child frame"},
        "translation": {**_XYZ, "title": "foxglove.Vector3", "description": "Translation component of the transform"},
        "rotation": {**_XYZW, "title": "foxglove.Quaternion", "description": "Rotation component of the transform"},
    },
}

#: foxglove.ImageAnnotations, JSON schema (same fields as Foxglove's published schema).
IMAGE_ANNOTATIONS_SCHEMA: dict = {
    "title": "foxglove.ImageAnnotations",
    "description": "Array of annotations for a 2D image",
    "type": "object",
    "properties": {
        "timestamp": {**_TIME, "description": "Timestamp of the annotations (that of the image)"},
        "circles": {"type": "array", "items": {
            "type": "object", "title": "foxglove.CircleAnnotation", "properties": {
                "timestamp": _TIME, "position": _POINT2, "diameter": {"type": "number"},
                "thickness": {"type": "number"}, "fill_color": _COLOR, "outline_color": _COLOR,
                "metadata": _KEY_VALUES}}},
        "points": {"type": "array", "items": {
            "type": "object", "title": "foxglove.PointsAnnotation", "properties": {
                "timestamp": _TIME,
                "type": {"type": "integer", "description": "0 unknown, 1 points, 2 line loop, 3 line strip, 4 line list"},
                "points": {"type": "array", "items": _POINT2}, "outline_color": _COLOR,
                "outline_colors": {"type": "array", "items": _COLOR}, "fill_color": _COLOR,
                "thickness": {"type": "number"}, "metadata": _KEY_VALUES}}},
        "texts": {"type": "array", "items": {
            "type": "object", "title": "foxglove.TextAnnotation", "properties": {
                "timestamp": _TIME, "position": _POINT2, "text": {"type": "string"},
                "font_size": {"type": "number"}, "text_color": _COLOR, "background_color": _COLOR,
                "metadata": _KEY_VALUES}}},
        "metadata": _KEY_VALUES,
    },
}

_VEC3 = {"type": "array", "items": {"type": "number"}, "minItems": 3, "maxItems": 3}

#: sslbench.Attempt: one executed grasp. Its frames are the messages on /camera/color and /camera/depth
#: (and, when ``has_gt``, /sslbench/gt_q and /sslbench/gt_action) whose log time is ``frame_time_ns``.
ATTEMPT_SCHEMA: dict = {
    "title": "sslbench.Attempt",
    "description": "One executed suction grasp attempt, in world coordinates",
    "type": "object",
    "required": ["timestamp", "episode_id", "index", "frame_time_ns", "grasp_point", "orientation", "success"],
    "properties": {
        "timestamp": {**_TIME, "description": "Time of the attempt record"},
        "episode_id": {"type": "string", "description": "Episode this attempt belongs to"},
        "index": {"type": "integer", "minimum": 0, "description": "0-based attempt number in the episode"},
        "frame_time_ns": {"type": "integer", "minimum": 0,
                          "description": "Log time (ns) of the color/depth frame the grasp was chosen on"},
        "grasp_point": {**_VEC3, "description": "Suction contact point, world frame, metres"},
        "orientation": {**_VEC3, "description": "Approach Euler angles (roll, pitch, yaw), radians, "
                                                "extrinsic x-y-z; the cup travels along R @ (0,0,-1)"},
        "success": {"type": "boolean", "description": "Whether the object was lifted"},
        "pixel": {"type": ["array", "null"], "items": {"type": "integer"}, "minItems": 2, "maxItems": 2,
                  "description": "(row, col) heightmap pixel at the log's bounds and pixel size, if known"},
        "has_gt": {"type": "boolean", "description": "Ground-truth maps logged at frame_time_ns"},
        "extras": {"type": "object", "description": "Free JSON fields (object id, planner score, ...)"},
    },
}

#: sslbench.EpisodeMarker: begins (with the empty-bin frame at ``frame_time_ns``) and ends an episode.
EPISODE_MARKER_SCHEMA: dict = {
    "title": "sslbench.EpisodeMarker",
    "description": "Begin or end of one episode (one filled bin)",
    "type": "object",
    "required": ["timestamp", "event", "episode_id"],
    "properties": {
        "timestamp": {**_TIME, "description": "Time of the marker"},
        "event": {"type": "string", "enum": ["begin", "end"]},
        "episode_id": {"type": "string"},
        "scene_seed": {"type": ["integer", "null"], "description": "Seed of a simulated scene (begin only)"},
        "frame_time_ns": {"type": ["integer", "null"],
                          "description": "Log time (ns) of the empty-bin color/depth frame (begin only)"},
        "attempts": {"type": ["integer", "null"], "description": "Number of attempts logged (end only)"},
    },
}


@dataclass
class CameraInfo:
    """Pinhole camera (OpenCV axes: x right, y down, z forward) and its 4x4 camera-to-world extrinsics."""

    width: int
    height: int
    fx: float
    fy: float
    cx: float
    cy: float
    extrinsics: Any = field(default_factory=lambda: np.eye(4))

    def __post_init__(self) -> None:
        ext = np.asarray(self.extrinsics, dtype=np.float64)
        if ext.shape != (4, 4) or not np.isfinite(ext).all():
            raise UserError(f"camera extrinsics must be a finite 4x4 camera-to-world matrix, got shape {ext.shape}")
        if self.width < 1 or self.height < 1 or not (self.fx > 0 and self.fy > 0):
            raise UserError(f"camera intrinsics invalid: {self.intrinsics}")
        self.extrinsics = ext

    @property
    def intrinsics(self) -> dict:
        return {"width": int(self.width), "height": int(self.height), "fx": float(self.fx),
                "fy": float(self.fy), "cx": float(self.cx), "cy": float(self.cy)}

    def to_dict(self) -> dict:
        return {"intrinsics": self.intrinsics, "extrinsics": np.asarray(self.extrinsics).tolist()}

    @classmethod
    def from_dict(cls, d: dict) -> "CameraInfo":
        return cls(**d["intrinsics"], extrinsics=d["extrinsics"])


def stamp(ns: int) -> dict:
    """Foxglove time ``{sec, nsec}`` of nanoseconds."""
    return {"sec": int(ns) // 1_000_000_000, "nsec": int(ns) % 1_000_000_000}


def encode_raw_image(image: np.ndarray, encoding: str, ns: int, frame_id: str = CAMERA_FRAME) -> bytes:
    """JSON ``foxglove.RawImage`` message bytes of ``image`` (little-endian, rows contiguous)."""
    arr = np.ascontiguousarray(image)
    if arr.dtype.byteorder == ">":
        arr = arr.astype(arr.dtype.newbyteorder("<"))
    h, w = arr.shape[:2]
    msg = {"timestamp": stamp(ns), "frame_id": frame_id, "width": int(w), "height": int(h),
           "encoding": encoding, "step": int(arr.nbytes // max(h, 1)),
           "data": base64.b64encode(arr.tobytes()).decode("ascii")}
    return json.dumps(msg).encode()


def encode_compressed_image(image: np.ndarray, fmt: str, ns: int) -> bytes:
    """JSON ``foxglove.CompressedImage`` of an RGB uint8 image (png or jpeg) or of a depth map in
    metres (png: 16-bit millimetres, 0 where there is no reading)."""
    import cv2

    if image.ndim == 3:
        arr = np.ascontiguousarray(image[..., ::-1])  # OpenCV writes BGR
        params = [cv2.IMWRITE_JPEG_QUALITY, JPEG_QUALITY] if fmt == "jpeg" else []
    else:
        with np.errstate(invalid="ignore"):
            mm = np.where(np.isfinite(image) & (image > 0), np.round(image * 1000.0), 0.0)
        arr = np.clip(mm, 0, 65535).astype(np.uint16)
        params = []
    ok, buf = cv2.imencode("." + fmt, arr, params)
    if not ok:
        raise UserError(f"cannot encode a {arr.shape} image as {fmt}")
    msg = {"timestamp": stamp(ns), "frame_id": CAMERA_FRAME, "format": fmt,
           "data": base64.b64encode(buf.tobytes()).decode("ascii")}
    return json.dumps(msg).encode()


def matrix_to_quaternion(m) -> list[float]:
    """``[x, y, z, w]`` of a 3x3 rotation matrix (Shepperd's method: the largest of w, x, y, z first)."""
    m = np.asarray(m, dtype=np.float64)
    t = np.trace(m)
    if t > max(m[0, 0], m[1, 1], m[2, 2]):
        w = np.sqrt(1.0 + t) / 2.0
        q = [(m[2, 1] - m[1, 2]) / (4 * w), (m[0, 2] - m[2, 0]) / (4 * w), (m[1, 0] - m[0, 1]) / (4 * w), w]
    else:
        i = int(np.argmax([m[0, 0], m[1, 1], m[2, 2]]))
        j, k = (i + 1) % 3, (i + 2) % 3
        v = np.sqrt(max(0.0, 1.0 + m[i, i] - m[j, j] - m[k, k])) / 2.0
        q = [0.0, 0.0, 0.0, (m[k, j] - m[j, k]) / (4 * v)]
        q[i], q[j], q[k] = v, (m[j, i] + m[i, j]) / (4 * v), (m[k, i] + m[i, k]) / (4 * v)
    q = np.asarray(q) / np.linalg.norm(q)
    return [float(v) for v in (q if q[3] >= 0 else -q)]


def frame_transform(parent: str, child: str, pose, ns: int) -> dict:
    """A ``foxglove.FrameTransform``: the 4x4 ``pose`` of ``child`` in ``parent``."""
    pose = np.asarray(pose, dtype=np.float64)
    return {"timestamp": stamp(ns), "parent_frame_id": parent, "child_frame_id": child,
            "translation": dict(zip("xyz", map(float, pose[:3, 3]))),
            "rotation": dict(zip("xyzw", matrix_to_quaternion(pose[:3, :3])))}


def grasp_annotations(camera: "CameraInfo", grasp_point, orientation, success: bool, ns: int,
                      approach_m: float = 0.05) -> dict:
    """``foxglove.ImageAnnotations`` of one grasp on its colour frame: a circle at the suction point,
    a line from ``approach_m`` back along the approach to it, and the outcome as text (green for a
    success, red for a failure). Points behind the camera are left out."""
    from sslbench.geometry import approach_direction

    ext = np.asarray(camera.extrinsics, dtype=np.float64)
    p = np.asarray(grasp_point, dtype=np.float64)
    back = p - approach_m * approach_direction(np.asarray(orientation, dtype=np.float64))

    def pixel(x):
        c = ext[:3, :3].T @ (x - ext[:3, 3])
        return None if c[2] <= 1e-6 else {"x": float(camera.fx * c[0] / c[2] + camera.cx),
                                          "y": float(camera.fy * c[1] / c[2] + camera.cy)}

    colour = {"r": 0.1, "g": 0.85, "b": 0.2, "a": 1.0} if success else {"r": 0.95, "g": 0.15, "b": 0.1, "a": 1.0}
    at, start = pixel(p), pixel(back)
    msg: dict = {"timestamp": stamp(ns), "circles": [], "points": [], "texts": []}
    if at is not None:
        msg["circles"].append({"timestamp": stamp(ns), "position": at, "diameter": 12.0, "thickness": 2.0,
                               "fill_color": {"r": 0.0, "g": 0.0, "b": 0.0, "a": 0.0}, "outline_color": colour})
        msg["texts"].append({"timestamp": stamp(ns), "position": {"x": at["x"] + 8.0, "y": at["y"] - 8.0},
                             "text": "success" if success else "failure", "font_size": 12.0,
                             "text_color": colour, "background_color": {"r": 0.0, "g": 0.0, "b": 0.0, "a": 0.6}})
        if start is not None:
            msg["points"].append({"timestamp": stamp(ns), "type": 3, "points": [start, at], "outline_color": colour,
                                  "outline_colors": [], "fill_color": {"r": 0.0, "g": 0.0, "b": 0.0, "a": 0.0},
                                  "thickness": 2.0})
    return msg


def _json_bytes(obj: dict) -> bytes:
    return json.dumps(obj, separators=(",", ":")).encode()


def _vec(x, n: int, what: str) -> list[float]:
    a = np.asarray(x, dtype=np.float64).reshape(-1)
    if a.shape != (n,) or not np.isfinite(a).all():
        raise UserError(f"{what} must be {n} finite numbers, got {np.asarray(x).tolist()}")
    return [float(v) for v in a]


class GraspLogger:
    """Writes one MCAP log of grasp episodes; use as a context manager (or call :meth:`close`).

    ``source`` is ``{"kind": "robot"|"simulation", "generator": dict|None}``; ``bounds`` and
    ``pixel_size`` are the workspace the heightmaps are projected into (:mod:`sslbench.geometry`).
    ``image_format``: "raw" (RawImage rgb8 and 32FC1 metres, exact), "png" (CompressedImage: colour
    PNG, lossless; depth 16-bit PNG in millimetres) or "jpeg" (colour JPEG, depth as with "png").
    Refuses to overwrite an existing file unless ``overwrite=True``.
    """

    def __init__(self, path, camera: CameraInfo, cell: str | None = None, source: dict | None = None,
                 object_set: Sequence[str] = (), bounds=None, pixel_size: float | None = None,
                 noise: dict | None = None, overwrite: bool = False, chunk_size: int = 1 << 20,
                 image_format: str = "raw"):
        from mcap.writer import CompressionType, Writer

        from sslbench import __version__
        from sslbench.ingest.heightmap import heightmap_shape

        if bounds is None or pixel_size is None:
            raise UserError("GraspLogger needs the workspace bounds and pixel_size")
        if image_format not in IMAGE_FORMATS:
            raise UserError(f"image_format {image_format!r}: choose {', '.join(IMAGE_FORMATS)}")
        self.image_format = image_format
        self.bounds = np.asarray(bounds, dtype=np.float64)
        self.shape = heightmap_shape(bounds, pixel_size)
        source = dict(source or {"kind": "robot"})
        if source.get("kind") not in ("robot", "simulation"):
            raise UserError(f"source.kind must be 'robot' or 'simulation', got {source.get('kind')!r}")
        self.path = Path(path)
        if self.path.exists() and not overwrite:
            raise UserError(f"{self.path}: log file exists; pass overwrite=True or choose a new path")
        self.path.parent.mkdir(parents=True, exist_ok=True)
        self.camera = camera
        self.meta = {
            "format": LOG_FORMAT, "format_version": LOG_FORMAT_VERSION, "log_id": uuid.uuid4().hex,
            "camera": camera.to_dict(), "cell": cell,
            "source": {"kind": source["kind"], "generator": source.get("generator"), "cell": source.get("cell", cell)},
            "object_set": list(object_set), "bounds": np.asarray(bounds, dtype=float).tolist(),
            "pixel_size": float(pixel_size), "noise": noise, "tool_version": __version__,
            "created": _dt.datetime.now(_dt.timezone.utc).isoformat(timespec="seconds"),
        }
        _ = json.dumps(self.meta)  # JSON-able, or fail before the file is made
        self._file = open(self.path, "wb")
        self._writer = Writer(self._file, chunk_size=chunk_size, compression=CompressionType.ZSTD)
        self._writer.start(profile="", library=f"sslbench {__version__}")
        self._writer.add_metadata(METADATA_NAME, {"format": LOG_FORMAT, "format_version": str(LOG_FORMAT_VERSION),
                                                  "meta": json.dumps(self.meta)})
        self._channels = self._register_channels()
        self._last_ns = 0
        self._episode: str | None = None
        self._episode_index = 0
        self._attempts = 0
        self._closed = False
        ns = self._now()
        self._write_calibration(ns)
        self._write_transforms(ns)
        self._sync()

    # -- plumbing -------------------------------------------------------------------------------
    def _register_channels(self) -> dict[str, int]:
        w = self._writer
        schemas = {
            "raw": w.register_schema("foxglove.RawImage", "jsonschema", json.dumps(RAW_IMAGE_SCHEMA).encode()),
            "cmp": w.register_schema("foxglove.CompressedImage", "jsonschema",
                                     json.dumps(COMPRESSED_IMAGE_SCHEMA).encode()),
            "tf": w.register_schema("foxglove.FrameTransform", "jsonschema", json.dumps(FRAME_TRANSFORM_SCHEMA).encode()),
            "ann": w.register_schema("foxglove.ImageAnnotations", "jsonschema",
                                     json.dumps(IMAGE_ANNOTATIONS_SCHEMA).encode()),
            "cal": w.register_schema("foxglove.CameraCalibration", "jsonschema",
                                     json.dumps(CAMERA_CALIBRATION_SCHEMA).encode()),
            "att": w.register_schema("sslbench.Attempt", "jsonschema", json.dumps(ATTEMPT_SCHEMA).encode()),
            "epi": w.register_schema("sslbench.EpisodeMarker", "jsonschema",
                                     json.dumps(EPISODE_MARKER_SCHEMA).encode()),
        }
        frames = "raw" if self.image_format == "raw" else "cmp"
        topics = {TOPIC_CALIBRATION: "cal", TOPIC_TF: "tf", TOPIC_COLOR: frames, TOPIC_DEPTH: frames,
                  TOPIC_ANNOTATIONS: "ann", TOPIC_GT_Q: "raw", **{t: "raw" for t in TOPICS_GT_ACTION},
                  TOPIC_EPISODE: "epi", TOPIC_ATTEMPT: "att"}
        return {t: w.register_channel(t, "json", schemas[s]) for t, s in topics.items()}

    def _now(self, ns: int | None = None) -> int:
        """A strictly increasing log time (ns): the caller's capture time, else the wall clock."""
        ns = time.time_ns() if ns is None else int(ns)
        ns = max(ns, self._last_ns + 1)
        self._last_ns = ns
        return ns

    def _put(self, topic: str, data: bytes, ns: int) -> None:
        self._writer.add_message(self._channels[topic], log_time=ns, data=data, publish_time=ns)

    def _sync(self) -> None:
        """Close the chunk in progress and make everything written so far durable."""
        self._writer.flush()
        self._file.flush()
        os.fsync(self._file.fileno())

    def _write_calibration(self, ns: int) -> None:
        c = self.camera
        k = [c.fx, 0.0, c.cx, 0.0, c.fy, c.cy, 0.0, 0.0, 1.0]
        msg = {"timestamp": stamp(ns), "frame_id": CAMERA_FRAME, "width": c.width, "height": c.height,
               "distortion_model": "plumb_bob", "D": [0.0] * 5, "K": [float(v) for v in k],
               "R": [1.0, 0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 1.0],
               "P": [c.fx, 0.0, c.cx, 0.0, 0.0, c.fy, c.cy, 0.0, 0.0, 0.0, 1.0, 0.0]}
        self._put(TOPIC_CALIBRATION, _json_bytes(msg), ns)

    def _write_transforms(self, ns: int) -> None:
        """The camera's pose (its optical frame, OpenCV axes) and the heightmap frame, in the world."""
        corner = np.eye(4)
        corner[:3, 3] = self.bounds[:, 0]
        self._put(TOPIC_TF, _json_bytes(frame_transform(WORLD_FRAME, CAMERA_FRAME, self.camera.extrinsics, ns)), ns)
        self._put(TOPIC_TF, _json_bytes(frame_transform(WORLD_FRAME, HEIGHTMAP_FRAME, corner, ns)), ns)

    def _check_frame(self, color, depth) -> tuple[np.ndarray, np.ndarray]:
        color = np.asarray(color)
        depth = np.asarray(depth)
        want = (self.camera.height, self.camera.width)
        if color.shape != want + (3,) or color.dtype != np.uint8:
            raise UserError(f"color must be uint8 {want + (3,)} (camera size), got {color.dtype} {color.shape}")
        if depth.shape != want or depth.dtype.kind != "f":
            raise UserError(f"depth must be float metres {want} (camera size), got {depth.dtype} {depth.shape}")
        return color, depth.astype(np.float32, copy=False)

    def _write_frame(self, color, depth, ns: int) -> None:
        if self.image_format == "raw":
            self._put(TOPIC_COLOR, encode_raw_image(color, "rgb8", ns), ns)
            self._put(TOPIC_DEPTH, encode_raw_image(depth, "32FC1", ns), ns)
        else:
            self._put(TOPIC_COLOR, encode_compressed_image(color, self.image_format, ns), ns)
            self._put(TOPIC_DEPTH, encode_compressed_image(depth, "png", ns), ns)

    def _write_gt(self, q: np.ndarray, a: np.ndarray, ns: int) -> None:
        """The ground-truth maps in the heightmap's frame: Q, and roll, pitch, yaw as three maps."""
        self._put(TOPIC_GT_Q, encode_raw_image(q, "32FC1", ns, HEIGHTMAP_FRAME), ns)
        for k, topic in enumerate(TOPICS_GT_ACTION):
            self._put(topic, encode_raw_image(a[..., k], "32FC1", ns, HEIGHTMAP_FRAME), ns)

    def _check_open(self) -> None:
        if self._closed:
            raise UserError(f"{self.path}: logger is closed")

    # -- the API --------------------------------------------------------------------------------
    def begin_episode(self, empty_color, empty_depth, episode_id: str | None = None,
                      scene_seed: int | None = None, stamp_ns: int | None = None) -> str:
        """Start an episode with the empty-bin frame (the background); returns the episode id."""
        self._check_open()
        if self._episode is not None:
            raise UserError(f"episode {self._episode!r} is still open; call end_episode() first")
        color, depth = self._check_frame(empty_color, empty_depth)
        episode_id = episode_id or f"{self.meta['log_id'][:12]}-{self._episode_index:05d}"
        ns = self._now(stamp_ns)
        self._write_transforms(ns)  # again at each episode, so that Foxglove finds them wherever it seeks to
        self._write_frame(color, depth, ns)
        marker = {"timestamp": stamp(ns), "event": "begin", "episode_id": str(episode_id),
                  "scene_seed": None if scene_seed is None else int(scene_seed), "frame_time_ns": ns,
                  "attempts": None}
        self._put(TOPIC_EPISODE, _json_bytes(marker), ns)
        self._episode = str(episode_id)
        self._attempts = 0
        return self._episode

    def attempt(self, color, depth, grasp_point, orientation, success: bool, pixel=None,
                gt_q=None, gt_action=None, stamp_ns: int | None = None, **extras) -> None:
        """Log one executed grasp with the frame it was chosen on (see :data:`ATTEMPT_SCHEMA`)."""
        self._check_open()
        if self._episode is None:
            raise UserError("attempt() outside an episode; call begin_episode() first")
        color, depth = self._check_frame(color, depth)
        point = _vec(grasp_point, 3, "grasp_point")
        euler = _vec(orientation, 3, "orientation")
        if pixel is not None:
            pixel = [int(v) for v in np.asarray(pixel).reshape(-1)]
            if len(pixel) != 2:
                raise UserError(f"pixel must be (row, col), got {pixel}")
        if (gt_q is None) != (gt_action is None):
            raise UserError("gt_q and gt_action come together (both or neither)")
        try:
            json.dumps(extras)
        except (TypeError, ValueError) as exc:
            raise UserError(f"attempt extras must be JSON-able: {exc}") from None
        ns = self._now(stamp_ns)
        self._write_frame(color, depth, ns)
        if gt_q is not None:
            q = np.asarray(gt_q, dtype=np.float32)
            a = np.asarray(gt_action, dtype=np.float32)
            if q.shape != self.shape or a.shape != self.shape + (3,):
                raise UserError(f"gt_q/gt_action must be {self.shape} / {self.shape + (3,)}, got {q.shape} / {a.shape}")
            self._write_gt(q, a, ns)
        self._put(TOPIC_ANNOTATIONS, _json_bytes(grasp_annotations(self.camera, point, euler, bool(success), ns)), ns)
        record = {"timestamp": stamp(ns), "episode_id": self._episode, "index": self._attempts,
                  "frame_time_ns": ns, "grasp_point": point, "orientation": euler, "success": bool(success),
                  "pixel": pixel, "has_gt": gt_q is not None, "extras": extras}
        self._put(TOPIC_ATTEMPT, _json_bytes(record), ns)
        self._attempts += 1

    def end_episode(self, stamp_ns: int | None = None) -> None:
        """Close the episode and make it durable (it survives a crash from here on)."""
        self._check_open()
        if self._episode is None:
            raise UserError("end_episode() without begin_episode()")
        ns = self._now(stamp_ns)
        marker = {"timestamp": stamp(ns), "event": "end", "episode_id": self._episode, "scene_seed": None,
                  "frame_time_ns": None, "attempts": self._attempts}
        self._put(TOPIC_EPISODE, _json_bytes(marker), ns)
        self._sync()
        self._episode = None
        self._episode_index += 1

    def close(self) -> None:
        """Finish the file (summary and index). An episode still open is left out of the ingest."""
        if self._closed:
            return
        self._closed = True
        self._writer.finish()
        self._file.flush()
        os.fsync(self._file.fileno())
        self._file.close()

    def __enter__(self) -> "GraspLogger":
        return self

    def __exit__(self, *exc) -> None:
        self.close()
