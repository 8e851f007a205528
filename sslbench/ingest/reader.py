"""Read an sslbench MCAP log (written by :class:`sslbench.logger.GraspLogger`) into raw episodes.

The log is read sequentially (see :mod:`sslbench.ingest.mcapscan`), so a truncated or partly corrupt
log yields every episode that is complete and undamaged; the others are reported as dropped, with
the reason. Input the ingest cannot understand (an unknown schema, a frame whose size disagrees with
the intrinsics, an unsupported image encoding, an attempt without a frame) raises one
:class:`UserError` line naming the file, topic and message time.
"""

from __future__ import annotations

import binascii
import json
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Iterator

import numpy as np

from sslbench import logger as L
from sslbench.errors import UserError
from sslbench.ingest.mcapscan import McapScan, ScannedMessage

#: Colour encodings: channels and whether the channel order is BGR.
COLOR_ENCODINGS = {"rgb8": (3, False), "bgr8": (3, True), "rgba8": (4, False), "bgra8": (4, True)}
#: Depth encodings: dtype and the scale to metres (16UC1 and mono16 are millimetres, as ROS cameras write).
DEPTH_ENCODINGS = {"32FC1": (np.float32, 1.0), "16UC1": (np.uint16, 1e-3), "mono16": (np.uint16, 1e-3)}
MAP_ENCODINGS = {"32FC1": 1, "32FC3": 3}
KNOWN_SCHEMAS = ("foxglove.RawImage", "foxglove.CompressedImage", "foxglove.CameraCalibration",
                 "foxglove.FrameTransform", "foxglove.ImageAnnotations", "sslbench.Attempt", "sslbench.EpisodeMarker")
#: topics of heightmap-space maps (gt_action: one 32FC3 map in format version 1, three 32FC1 in 2)
MAP_TOPICS = (L.TOPIC_GT_Q, L.TOPIC_GT_ACTION) + L.TOPICS_GT_ACTION


@dataclass
class Frame:
    """One camera frame: colour uint8 (h, w, 3) RGB and depth float32 metres (h, w)."""

    color: np.ndarray
    depth: np.ndarray


@dataclass
class RawAttempt:
    """One grasp as logged, before projection."""

    frame: Frame
    grasp_point: np.ndarray  # (3,) world metres
    orientation: np.ndarray  # (3,) Euler radians
    success: bool
    pixel: tuple[int, int] | None
    time_ns: int
    gt_q: np.ndarray | None = None
    gt_action: np.ndarray | None = None
    extras: dict = field(default_factory=dict)


@dataclass
class RawEpisode:
    episode_id: str
    scene_seed: int | None
    background: Frame
    attempts: list[RawAttempt]
    time_ns: int
    records: int = 0  # attempt records read, with or without their frames (what a damaged episode lost)


@dataclass
class Dropped:
    """Attempts that could not be recovered, and why."""

    episode_id: str | None
    attempts: int
    reason: str


def where(path, topic: str, ns: int) -> str:
    """``file: topic at t=... s``: the place an error message names."""
    return f"{path}: {topic} at t={ns / 1e9:.6f} s"


def image_from_buffer(buf: bytes, width: int, height: int, step: int, encoding: str, kind: str,
                      at: str, bigendian: bool = False) -> np.ndarray:
    """Decode raw image bytes; ``kind`` is "color" (-> uint8 RGB), "depth" (-> float32 metres) or "map"."""
    table = {"color": COLOR_ENCODINGS, "depth": DEPTH_ENCODINGS, "map": MAP_ENCODINGS}[kind]
    if encoding not in table:
        raise UserError(f"{at}: unsupported {kind} image encoding {encoding!r} (supported: {', '.join(table)})")
    if kind == "color":
        channels, bgr = table[encoding]
        dtype = np.dtype(np.uint8)
    elif kind == "depth":
        dtype, channels = np.dtype(table[encoding][0]), 1
    else:
        dtype, channels = np.dtype(np.float32), table[encoding]
    if bigendian:
        dtype = dtype.newbyteorder(">")
    row = width * channels * dtype.itemsize
    if step < row or len(buf) < step * height:
        raise UserError(f"{at}: image data of {len(buf)} bytes (step {step}) too short for "
                        f"{width}x{height} {encoding}")
    arr = np.frombuffer(buf, dtype=np.uint8, count=step * height).reshape(height, step)[:, :row]
    arr = arr.view(dtype).reshape(height, width, channels) if row else arr
    if kind == "color":
        arr = arr[..., :3]
        return np.ascontiguousarray(arr[..., ::-1] if bgr else arr)
    if kind == "depth":
        d = arr[..., 0].astype(np.float32)
        return d * np.float32(table[encoding][1]) if table[encoding][1] != 1.0 else d
    return arr.astype(np.float32)[..., 0] if channels == 1 else arr.astype(np.float32)


def decode_compressed(buf: bytes, fmt: str, at: str) -> np.ndarray:
    """Decode a PNG/JPEG/WebP colour image to uint8 RGB."""
    import cv2

    if fmt.lower() not in ("png", "jpeg", "jpg", "webp"):
        raise UserError(f"{at}: unsupported compressed image format {fmt!r} (supported: png, jpeg, webp)")
    img = cv2.imdecode(np.frombuffer(buf, np.uint8), cv2.IMREAD_COLOR)
    if img is None:
        raise UserError(f"{at}: compressed image does not decode as {fmt}")
    return np.ascontiguousarray(img[..., ::-1])


def decode_depth_png(buf, at: str) -> np.ndarray:
    """A 16-bit single-channel PNG of depth in millimetres (0: no reading) as float32 metres."""
    import cv2

    img = cv2.imdecode(np.frombuffer(buf, np.uint8), cv2.IMREAD_UNCHANGED)
    if img is None or img.dtype != np.uint16 or img.ndim != 2:
        raise UserError(f"{at}: depth PNG does not decode as a single-channel 16-bit image (millimetres)")
    return img.astype(np.float32) * np.float32(1e-3)


def _json(msg: ScannedMessage, at: str) -> dict:
    if msg.message_encoding != "json":
        raise UserError(f"{at}: message encoding {msg.message_encoding!r} is not json")
    try:
        obj = json.loads(msg.data)
    except ValueError:
        raise UserError(f"{at}: message is not valid JSON") from None
    if not isinstance(obj, dict):
        raise UserError(f"{at}: message is not a JSON object")
    return obj


_DATA_KEY = b'"data"'


def _image_json(msg: ScannedMessage, at: str) -> tuple[dict, Any]:
    """An image message's JSON object and its base64 ``data`` field (bytes-like, or None if absent).

    The ``data`` string holds nearly all of the message's bytes; when it is a plain string (one
    ``"data"`` key, no escape inside) it is cut out and the rest parsed alone, which saves JSON's
    scan over it. Anything else is parsed in full, as :func:`_json` does.
    """
    buf = msg.data
    if msg.message_encoding == "json" and isinstance(buf, (bytes, bytearray)):
        key = buf.find(_DATA_KEY)
        if key >= 0:
            i = key + len(_DATA_KEY)
            while i < len(buf) and buf[i] in b" \t\r\n":
                i += 1
            if i < len(buf) and buf[i] == 0x3A:  # ':'
                i += 1
                while i < len(buf) and buf[i] in b" \t\r\n":
                    i += 1
                end = buf.find(b'"', i + 1) if i < len(buf) and buf[i] == 0x22 else -1
                # the string holds no quote, so another "data" key can only be after it
                if end > i and buf.find(b"\\", i + 1, end) < 0 and buf.find(_DATA_KEY, end) < 0:
                    try:
                        obj = json.loads(bytes(buf[:i]) + b'""' + bytes(buf[end + 1:]))
                    except ValueError:
                        obj = None
                    if isinstance(obj, dict) and obj.get("data") == "":
                        return obj, memoryview(buf)[i + 1:end]
    obj = _json(msg, at)
    return obj, obj.get("data")


_B64_ALPHABET = b"ABCDEFGHIJKLMNOPQRSTUVWXYZabcdefghijklmnopqrstuvwxyz0123456789+/"
_B64_VALUES = np.full(256, 255, dtype=np.uint8)
_B64_VALUES[np.frombuffer(_B64_ALPHABET, np.uint8)] = np.arange(64, dtype=np.uint8)


def _b64_numpy(value) -> bytes | np.ndarray | None:
    """Base64 of plain alphabet characters (padding only at the end) decoded with numpy, about twice
    as fast as :mod:`binascii` for a camera frame; None for anything else (the caller falls back)."""
    import cv2

    chars = np.frombuffer(value, dtype=np.uint8)
    n = chars.size
    if n < 4096 or n % 4:
        return None
    body = n - 4  # the last quad (which may hold padding) goes through binascii
    six = cv2.LUT(chars[:body], _B64_VALUES).reshape(-1, 4)
    if int(six.max()) == 255:
        return None
    tail = binascii.a2b_base64(bytes(chars[body:]), strict_mode=True)
    out = np.empty(body // 4 * 3 + len(tail), dtype=np.uint8)
    quads = out[:body // 4 * 3].reshape(-1, 3)
    a, b, c, d = six[:, 0], six[:, 1], six[:, 2], six[:, 3]
    np.bitwise_or(a << 2, b >> 4, out=quads[:, 0])
    np.bitwise_or(b << 4, c >> 2, out=quads[:, 1])
    np.bitwise_or(c << 6, d, out=quads[:, 2])
    out[body // 4 * 3:] = np.frombuffer(tail, dtype=np.uint8)
    return out


def _b64(value: Any, at: str) -> bytes | np.ndarray:
    """Base64 decode (as :func:`base64.b64decode`: characters outside the alphabet are discarded)."""
    if value is None:
        raise UserError(f"{at}: message lacks field 'data'")
    try:
        data = value.encode("ascii") if isinstance(value, str) else value
        try:
            fast = _b64_numpy(data)
        except binascii.Error:
            fast = None
        return fast if fast is not None else binascii.a2b_base64(data)
    except (binascii.Error, UnicodeEncodeError, TypeError, ValueError) as exc:
        raise UserError(f"{at}: image data is not valid base64 ({exc})") from None


def _field(obj: dict, key: str, at: str) -> Any:
    if key not in obj:
        raise UserError(f"{at}: message lacks field {key!r}")
    return obj[key]


class SslbenchLog:
    """One sslbench log: ``meta`` (the metadata record) and :meth:`episodes`; then ``dropped``."""

    def __init__(self, path):
        self.path = Path(path)
        self.scan = McapScan(self.path)
        record = self.scan.read_metadata().get(L.METADATA_NAME)
        if record is None or "meta" not in record:
            raise UserError(f"{self.path}: not an sslbench log (no '{L.METADATA_NAME}' metadata record); "
                            "for a ROS 2 bag use --ros2 --topics color=...,depth=...,info=...,grasp=...")
        try:
            self.meta = json.loads(record["meta"])
        except ValueError:
            raise UserError(f"{self.path}: the '{L.METADATA_NAME}' metadata record is not valid JSON") from None
        version = int(record.get("format_version", 0))
        if version > L.LOG_FORMAT_VERSION:
            raise UserError(f"{self.path}: log format version {version} is newer than this sslbench reads "
                            f"({L.LOG_FORMAT_VERSION}); upgrade sslbench")
        try:
            self.camera = L.CameraInfo.from_dict(self.meta["camera"])
            from sslbench.ingest.heightmap import heightmap_shape

            self.log_shape = heightmap_shape(self.meta["bounds"], self.meta["pixel_size"])
        except (KeyError, TypeError) as exc:
            raise UserError(f"{self.path}: metadata record lacks {exc}") from None
        self.dropped: list[Dropped] = []

    def expected_attempts(self) -> int | None:
        """The number of attempt records from the MCAP summary (None when the summary is missing)."""
        try:
            from mcap.reader import make_reader

            with open(self.path, "rb") as f:
                summary = make_reader(f).get_summary()
            if summary is None or summary.statistics is None:
                return None
            ids = [c.id for c in summary.channels.values() if c.topic == L.TOPIC_ATTEMPT]
            return sum(summary.statistics.channel_message_counts.get(i, 0) for i in ids)
        except Exception:  # a truncated file has no readable summary: progress is then indeterminate
            return None

    # -- decoding one message -------------------------------------------------------------------
    def _image(self, msg: ScannedMessage, at: str) -> np.ndarray:
        obj, data = _image_json(msg, at)
        role = {L.TOPIC_COLOR: "color", L.TOPIC_DEPTH: "depth"}.get(msg.topic, "map")
        want = ((self.camera.width, self.camera.height) if role != "map"
                else (self.log_shape[1], self.log_shape[0]))
        if msg.schema_name == "foxglove.CompressedImage":
            fmt = str(_field(obj, "format", at))
            if role == "color":
                arr = decode_compressed(_b64(data, at), fmt, at)
            elif role == "depth" and fmt.lower() == "png":
                arr = decode_depth_png(_b64(data, at), at)
            else:
                raise UserError(f"{at}: CompressedImage on {msg.topic} must be a 16-bit PNG (depth in millimetres), "
                                f"got format {fmt!r}")
            w, h = arr.shape[1], arr.shape[0]
        else:
            w, h = int(_field(obj, "width", at)), int(_field(obj, "height", at))
            arr = None
        if (w, h) != want:
            what = "intrinsics" if role != "map" else "heightmap of the log's bounds and pixel size"
            raise UserError(f"{at}: frame size {w}x{h} disagrees with the {what} ({want[0]}x{want[1]})")
        if arr is None:
            arr = image_from_buffer(_b64(data, at), w, h, int(_field(obj, "step", at)),
                                    str(_field(obj, "encoding", at)), role, at)
        return arr

    def _check_calibration(self, msg: ScannedMessage, at: str) -> None:
        obj = _json(msg, at)
        size = (obj.get("width"), obj.get("height"))
        if size != (self.camera.width, self.camera.height):
            raise UserError(f"{at}: camera calibration {size[0]}x{size[1]} disagrees with the metadata's "
                            f"intrinsics ({self.camera.width}x{self.camera.height})")

    # -- the episode state machine --------------------------------------------------------------
    def episodes(self) -> Iterator[RawEpisode]:
        """Complete, undamaged episodes in log order; the others are appended to ``self.dropped``.

        An episode is complete when its begin marker, empty-bin frame, every attempt with its frame and
        its end marker (whose attempt count matches) were all read, with no damaged chunk in between.
        """
        state = _EpisodeState(self)
        for msg in self.scan.messages():
            at = where(self.path, msg.topic, msg.log_time)
            if msg.schema_name not in KNOWN_SCHEMAS:
                raise UserError(f"{at}: unknown schema {msg.schema_name!r} (known: {', '.join(KNOWN_SCHEMAS)})")
            if msg.topic in (L.TOPIC_COLOR, L.TOPIC_DEPTH) + MAP_TOPICS:
                state.frames.setdefault(msg.log_time, {})[msg.topic] = self._image(msg, at)
            elif msg.topic == L.TOPIC_CALIBRATION:
                self._check_calibration(msg, at)
            elif msg.topic == L.TOPIC_EPISODE:
                done = state.marker(_json(msg, at), msg.log_time, at)
                if done is not None:
                    yield done
            elif msg.topic == L.TOPIC_ATTEMPT:
                state.attempt(_json(msg, at), at)
        state.finish()


class _EpisodeState:
    """The reader's state between messages: frames waiting for their record, the open episode."""

    def __init__(self, log: SslbenchLog):
        self.log = log
        self.frames: dict[int, dict[str, np.ndarray]] = {}
        self.current: RawEpisode | None = None
        self.damage_mark = 0  # len(scan.damage) when the open episode began
        self.orphans = 0  # attempts read while no episode was open after damage

    def damaged(self) -> bool:
        return len(self.log.scan.lost_data) > self.damage_mark

    def damage_reason(self) -> str:
        return "; ".join(d.reason for d in self.log.scan.lost_data[self.damage_mark:]) or "log damaged"

    def drop(self, episode_id: str | None, attempts: int, reason: str) -> None:
        self.log.dropped.append(Dropped(episode_id, attempts, reason))

    def frame_at(self, ns: int, at: str, need_gt: bool = False) -> tuple[Frame, dict] | None:
        """The colour/depth frame (and gt maps) logged at ``ns``; None when lost to damage."""
        got = self.frames.pop(ns, {})
        action = [L.TOPIC_GT_ACTION] if L.TOPIC_GT_ACTION in got else list(L.TOPICS_GT_ACTION)
        need = [L.TOPIC_COLOR, L.TOPIC_DEPTH] + ([L.TOPIC_GT_Q] + action if need_gt else [])
        missing = [t for t in need if t not in got]
        if not missing:
            if need_gt and L.TOPIC_GT_ACTION not in got:  # format 2: roll, pitch, yaw maps
                got[L.TOPIC_GT_ACTION] = np.stack([got[t] for t in L.TOPICS_GT_ACTION], axis=-1)
            return Frame(got[L.TOPIC_COLOR], got[L.TOPIC_DEPTH]), got
        if self.damaged():
            return None
        raise UserError(f"{at}: no frame on {', '.join(missing)} at the record's frame_time_ns {ns}")

    def marker(self, obj: dict, log_time: int, at: str) -> RawEpisode | None:
        event = _field(obj, "event", at)
        eid = str(_field(obj, "episode_id", at))
        if event == "begin":
            if self.current is not None:
                self.drop(self.current.episode_id, self.current.records,
                          "episode has no end marker (a later episode begins)")
            elif self.damaged():  # data lost since the last episode: a whole episode may have gone with it
                self.drop(None, self.orphans, f"data lost between episodes: {self.damage_reason()}")
            got = self.frame_at(int(_field(obj, "frame_time_ns", at)), at)  # None if lost to earlier damage
            self.damage_mark = len(self.log.scan.lost_data)
            self.orphans = 0
            seed = obj.get("scene_seed")
            self.current = RawEpisode(eid, None if seed is None else int(seed), got and got[0], [], log_time)
            return None
        if event != "end":
            raise UserError(f"{at}: unknown episode event {event!r} (begin or end)")
        logged = obj.get("attempts")
        ep, self.current = self.current, None
        self.frames.clear()
        if ep is None or ep.episode_id != eid:
            if not self.damaged():
                raise UserError(f"{at}: end marker of episode {eid!r} without its begin marker")
            if ep is not None:
                self.drop(ep.episode_id, ep.records, f"episode end lost: {self.damage_reason()}")
            self.drop(eid, max(int(logged or 0), self.orphans), f"episode begin lost: {self.damage_reason()}")
            self.damage_mark, self.orphans = len(self.log.scan.lost_data), 0
            return None
        if self.damaged() or ep.background is None or (logged is not None and int(logged) != len(ep.attempts)):
            self.drop(eid, max(int(logged or 0), ep.records), f"episode damaged: {self.damage_reason()}")
            self.damage_mark = len(self.log.scan.lost_data)
            return None
        return ep

    def attempt(self, obj: dict, at: str) -> None:
        ep = self.current
        if ep is None or str(obj.get("episode_id")) != ep.episode_id:
            if self.damaged():
                self.orphans += 1
                return
            raise UserError(f"{at}: attempt outside an open episode (episode_id {obj.get('episode_id')!r})")
        ep.records += 1
        ns = int(_field(obj, "frame_time_ns", at))
        got = self.frame_at(ns, at, need_gt=bool(obj.get("has_gt")))
        if got is None:
            return  # lost to damage: the episode is dropped at its end marker
        frame, maps = got
        pixel = obj.get("pixel")
        try:
            point = np.asarray(_field(obj, "grasp_point", at), dtype=np.float64).reshape(3)
            euler = np.asarray(_field(obj, "orientation", at), dtype=np.float64).reshape(3)
            pixel = None if pixel is None else (int(pixel[0]), int(pixel[1]))
        except (ValueError, TypeError, IndexError):
            raise UserError(f"{at}: grasp_point/orientation must be 3 numbers and pixel (row, col)") from None
        ep.attempts.append(RawAttempt(frame, point, euler, bool(_field(obj, "success", at)), pixel, ns,
                                      maps.get(L.TOPIC_GT_Q), maps.get(L.TOPIC_GT_ACTION),
                                      dict(obj.get("extras") or {})))

    def finish(self) -> None:
        """Drop the episode left open; a chunk cut off by the end of the file adds the attempt records
        (and episodes) its readable first part still shows."""
        ep = self.current
        extra, later = self._cut_records(ep)
        if ep is not None:
            why = (f"log ends mid-episode: {self.damage_reason()}" if self.damaged()
                   else "log ends mid-episode (no end marker)")
            self.drop(ep.episode_id, ep.records + extra, why)
        elif self.damaged() and (self.orphans or not later):  # data lost after the last complete episode
            self.drop(None, self.orphans + extra, f"data lost after the last complete episode: {self.damage_reason()}")
        for eid, n in later.items():
            self.drop(eid, n, f"episode begins in the cut-off part of the file: {self.damage_reason()}")

    def _cut_records(self, ep: RawEpisode | None) -> tuple[int, dict[str, int]]:
        """From the messages of a cut-off last chunk: attempt records of the open episode (or of no
        episode), and ``{episode id: attempt records}`` of the episodes that begin there."""
        damage = self.log.scan.damage
        if not damage or not damage[-1].partial:
            return 0, {}
        extra, later, open_id = 0, {}, None if ep is None else ep.episode_id
        for msg in damage[-1].partial:
            if msg.topic not in (L.TOPIC_ATTEMPT, L.TOPIC_EPISODE):
                continue
            try:
                obj = json.loads(msg.data)
            except ValueError:
                continue
            eid = str(obj.get("episode_id"))
            if msg.topic == L.TOPIC_EPISODE:
                if obj.get("event") == "begin":
                    later.setdefault(eid, 0)
            elif eid in later:
                later[eid] += 1
            elif eid == open_id or open_id is None:
                extra += 1
        return extra, later
