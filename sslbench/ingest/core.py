"""``ingest_logs``: sslbench MCAP logs (or ROS 2 bags) into the dataset store, episodes in batches.

For every complete episode: project its empty-bin frame and each attempt's frame into orthographic
heightmaps (:mod:`sslbench.ingest.heightmap`), compute normals from the height, map the grasp to its
pixel (the logged pixel when the log's geometry equals the store's, else ``world_to_pixel`` of the
grasp point) and its Euler angles, and append the episode to the store.

Idempotent: the store's user attribute ``ingest`` records each log's SHA-256 and the episode ids it
gave; a log already ingested in full is skipped, and episodes already in the store are never added
twice. A damaged log gives every complete episode; the lost attempts are reported with the reason.
Exit code (``IngestReport.exit_code``): 0 when nothing was dropped (or ``allow_partial``), else 1;
bad input raises :class:`UserError` (the CLI exits 2) before the failing episode is written.
"""

from __future__ import annotations

import concurrent.futures as cf
import hashlib
import os
import queue
import threading
from contextlib import closing
from dataclasses import dataclass, field
from pathlib import Path
from typing import Iterable, Iterator, Sequence

import numpy as np

from sslbench.errors import UserError
from sslbench.geometry import world_to_pixel
from sslbench.ingest.heightmap import (SMOOTHING_METHODS, camera_rays, heightmap_shape, normals_from_height,
                                       project)
from sslbench.ingest.reader import Dropped, RawEpisode, SslbenchLog

ATTR_KEY = "ingest"
#: Blosc/zstd level of the stores ingest creates: for camera data (sensor noise) level 1 is about
#: twice as fast to write as level 3 and no bigger (128x128 frames with 1 mm depth noise: 50 KB per
#: attempt at level 1, 53 KB at level 3).
ZSTD_LEVEL = 1


@dataclass
class LogResult:
    """What one log gave: episodes/attempts added, skipped (already in the store), dropped and why."""

    path: str
    sha256: str
    episodes_added: int = 0
    attempts_added: int = 0
    episodes_skipped: int = 0
    already_ingested: bool = False
    dropped: list[Dropped] = field(default_factory=list)
    notes: list[str] = field(default_factory=list)

    @property
    def attempts_dropped(self) -> int:
        return sum(d.attempts for d in self.dropped)


@dataclass
class IngestReport:
    """The result of :func:`ingest_logs`, one :class:`LogResult` per log."""

    out: Path
    logs: list[LogResult]
    allow_partial: bool = False

    @property
    def episodes_added(self) -> int:
        return sum(r.episodes_added for r in self.logs)

    @property
    def attempts_added(self) -> int:
        return sum(r.attempts_added for r in self.logs)

    @property
    def attempts_dropped(self) -> int:
        return sum(r.attempts_dropped for r in self.logs)

    @property
    def dropped(self) -> list[Dropped]:
        return [d for r in self.logs for d in r.dropped]

    @property
    def complete(self) -> bool:
        """True when no attempt and no episode was lost."""
        return not self.dropped

    @property
    def exit_code(self) -> int:
        return 0 if self.complete or self.allow_partial else 1


@dataclass(frozen=True)
class Geometry:
    """The store's heightmap geometry: bounds, pixel size and shape ``(H, W)``."""

    bounds: np.ndarray
    pixel_size: float
    shape: tuple[int, int]

    @classmethod
    def of(cls, bounds, resolution: int | None, log_pixel_size: float) -> "Geometry":
        b = np.asarray(bounds, dtype=np.float64)
        if resolution is None:
            ps = float(log_pixel_size)
        else:
            if int(resolution) < 2:
                raise UserError(f"--resolution must be at least 2, got {resolution}")
            ps = float(max(b[0, 1] - b[0, 0], b[1, 1] - b[1, 0]) / int(resolution))
        return cls(b, ps, heightmap_shape(b, ps))

    def same_as(self, bounds, pixel_size: float) -> bool:
        return bool(np.allclose(self.bounds, np.asarray(bounds, dtype=np.float64), atol=1e-9)
                    and abs(self.pixel_size - float(pixel_size)) <= 1e-9 * self.pixel_size)


def parse_bounds(text: str) -> list[list[float]]:
    """``"x0,x1,y0,y1,z0,z1"`` -> ``[[x0,x1],[y0,y1],[z0,z1]]`` (metres)."""
    try:
        v = [float(s) for s in text.split(",")]
    except ValueError:
        raise UserError(f"--bounds must be six numbers x0,x1,y0,y1,z0,z1 (metres), got {text!r}") from None
    if len(v) != 6 or not (v[0] < v[1] and v[2] < v[3] and v[4] < v[5]):
        raise UserError(f"--bounds must be six numbers x0,x1,y0,y1,z0,z1 with x0<x1, y0<y1, z0<z1, got {text!r}")
    return [v[0:2], v[2:4], v[4:6]]


def file_sha256(path: Path) -> str:
    h = hashlib.sha256()
    with open(path, "rb") as f:
        for block in iter(lambda: f.read(1 << 22), b""):
            h.update(block)
    return h.hexdigest()


def project_frame(frame, camera, geo: Geometry, rays=None) -> tuple[np.ndarray, np.ndarray]:
    return project(frame.color, frame.depth, camera.intrinsics, camera.extrinsics, geo.bounds, geo.pixel_size,
                   rays=rays)


def resample_map(values: np.ndarray, src_bounds, src_pixel_size: float, geo: Geometry) -> np.ndarray:
    """A heightmap-space map of the log's geometry, resampled (nearest cell) to the store's geometry.

    Each store cell takes the log cell under its centre; centres outside the log's map take the
    nearest edge cell.
    """
    from sslbench.geometry import pixel_to_world

    h, w = geo.shape
    rows = np.stack([np.arange(h), np.zeros(h, np.int64)], axis=-1)
    cols = np.stack([np.zeros(w, np.int64), np.arange(w)], axis=-1)
    src_r = world_to_pixel(pixel_to_world(rows, geo.bounds, geo.pixel_size), src_bounds, src_pixel_size)[:, 0]
    src_c = world_to_pixel(pixel_to_world(cols, geo.bounds, geo.pixel_size), src_bounds, src_pixel_size)[:, 1]
    src_r = np.clip(src_r, 0, values.shape[0] - 1)
    src_c = np.clip(src_c, 0, values.shape[1] - 1)
    return np.ascontiguousarray(values[src_r[:, None], src_c[None, :]])


def to_episode(raw: RawEpisode, log, geo: Geometry, source_log: str, result: LogResult, projection=None):
    """The store :class:`~sslbench.dataset.Episode` of a raw episode; attempts outside the bounds are dropped.

    ``projection`` (the store's ``meta.projection``, None for none) says how normals are smoothed."""
    from sslbench.dataset import Attempt, Episode

    rays = camera_rays(log.camera.intrinsics, log.camera.extrinsics[:3, :3])
    bg_color, bg_height = project_frame(raw.background, log.camera, geo, rays)
    log_geo_same = geo.same_as(log.meta["bounds"], log.meta["pixel_size"])
    h, w = geo.shape
    attempts = []
    outside = 0
    for k, ra in enumerate(raw.attempts):
        color, height = project_frame(ra.frame, log.camera, geo, rays)
        if ra.pixel is not None and log_geo_same:
            row, col = ra.pixel
        else:
            row, col = (int(v) for v in world_to_pixel(ra.grasp_point[:2], geo.bounds, geo.pixel_size))
        if not (0 <= row < h and 0 <= col < w):
            outside += 1
            continue
        gt_q = gt_action = None
        if ra.gt_q is not None and log_geo_same:
            gt_q, gt_action = ra.gt_q, ra.gt_action
        elif ra.gt_q is not None:
            gt_q, gt_action = (resample_map(m, log.meta["bounds"], log.meta["pixel_size"], geo)
                               for m in (ra.gt_q, ra.gt_action))
        extras = dict(ra.extras)
        extras.setdefault("grasp_point", [float(v) for v in ra.grasp_point])
        extras.setdefault("time_ns", int(ra.time_ns))
        attempts.append(Attempt(color=color, height=height, normals=normals_from_height(height, geo.pixel_size, projection),
                                pixel=(int(row), int(col)), euler=ra.orientation.astype(np.float32),
                                reward=int(bool(ra.success)), gt_q=gt_q, gt_action=gt_action, extras=extras))
    if outside:
        result.dropped.append(Dropped(raw.episode_id, outside, "grasp point outside the heightmap bounds"))
    seed = -1 if raw.scene_seed is None else int(raw.scene_seed)
    return Episode(episode_id=raw.episode_id, scene_seed=seed, background_color=bg_color,
                   background_height=bg_height, attempts=attempts, source_log=source_log)


def dataset_meta(log, geo: Geometry, projection=None):
    """The store's :class:`~sslbench.dataset.DatasetMeta` made from a log's metadata."""
    from sslbench.config import validate
    from sslbench.dataset import DatasetMeta

    m = log.meta
    source = dict(m.get("source") or {"kind": "robot"})
    source.setdefault("cell", m.get("cell"))
    data = {"resolution": list(geo.shape), "bounds": geo.bounds.tolist(), "pixel_size": geo.pixel_size,
            "camera": log.camera.to_dict(), "source": {k: source.get(k) for k in ("kind", "generator", "cell")},
            "object_set": list(m.get("object_set") or []), "noise": m.get("noise"),
            "storage": {"zstd_level": ZSTD_LEVEL}}
    if projection is not None:
        data["projection"] = projection.model_dump(mode="json")
    return validate(DatasetMeta, data, where=f"{log.path}: metadata")


class _Store:
    """Opens (or, at the first episode, creates) the store and checks its geometry."""

    def __init__(self, out: Path):
        self.out = out
        self.store = None
        if out.exists() and (out.is_file() or any(out.iterdir())):
            from sslbench.dataset import DatasetStore

            self.store = DatasetStore.open(out, mode="a")

    def geometry_for(self, log, resolution: int | None, bounds) -> Geometry:
        if self.store is not None:
            meta = self.store.meta
            geo = Geometry(np.asarray(meta.bounds, dtype=np.float64), float(meta.pixel_size), meta.shape)
            want = Geometry.of(bounds if bounds is not None else log.meta["bounds"], resolution,
                               log.meta["pixel_size"])
            if not (want.same_as(geo.bounds, geo.pixel_size) and want.shape == geo.shape):
                raise UserError(f"{self.out}: dataset has bounds {geo.bounds.tolist()} at {geo.pixel_size} m "
                                f"({geo.shape[0]}x{geo.shape[1]}); {log.path} would give {want.bounds.tolist()} "
                                f"at {want.pixel_size} m ({want.shape[0]}x{want.shape[1]}): pass matching "
                                "--bounds/--resolution or ingest into a new dataset")
            return geo
        return Geometry.of(bounds if bounds is not None else log.meta["bounds"], resolution, log.meta["pixel_size"])

    def projection_for(self, log, requested: str):
        """The normal smoothing for ``log`` (a ``ProjectionMeta``, or None for none): the store's when it
        exists (``requested`` must agree unless "auto"); else ``requested``, where "auto" is bilateral
        for a robot source and none for a simulated one (whose datasets stay as they were)."""
        from sslbench.dataset.schema import ProjectionMeta

        if self.store is not None:
            have = self.store.meta.projection
            method = "none" if have is None else have.normal_smoothing
            if requested not in ("auto", method):
                raise UserError(f"{self.out}: dataset's normals were made with smoothing {method!r}; "
                                f"--normal-smoothing {requested} would mix two kinds: ingest into a new dataset")
            return have
        if requested == "auto":
            kind = (log.meta.get("source") or {}).get("kind", "robot")
            requested = "bilateral" if kind == "robot" else "none"
        return None if requested == "none" else ProjectionMeta(normal_smoothing=requested)

    def ensure(self, log, geo: Geometry, projection=None):
        if self.store is None:
            from sslbench.dataset import DatasetStore

            self.store = DatasetStore.create(self.out, dataset_meta(log, geo, projection))
        return self.store


def _records(store, result: LogResult, episode_ids: list[str], complete: bool, attempts_dropped: int) -> dict:
    """The store's ``ingest`` attribute with this log's entry brought up to date."""
    logs = dict(store.get_attr(ATTR_KEY, {}) or {})
    entry = dict(logs.get(result.sha256, {}))
    entry.update({"path": result.path, "episodes": list(episode_ids), "complete": complete,
                  "attempts_dropped": attempts_dropped})
    logs[result.sha256] = entry
    return logs


def _record(store, result: LogResult, episode_ids: list[str], complete: bool) -> None:
    store.set_attr(ATTR_KEY, _records(store, result, episode_ids, complete, result.attempts_dropped))


def open_log(path: Path, ros2_topics: dict[str, str] | None, bounds, tolerance_s: float, rectified: str = "auto"):
    if ros2_topics is not None:
        from sslbench.ingest.ros2 import Ros2Bag

        return Ros2Bag(path, ros2_topics, bounds=bounds, tolerance_s=tolerance_s, rectified=rectified)
    return SslbenchLog(path)


def expand_paths(paths: Sequence[str | os.PathLike], ros2: bool = False) -> list[Path]:
    """Log files in the order given; a directory stands for its ``*.mcap`` files in natural order
    (``_2`` before ``_10``). With ``ros2`` a directory is one bag (its split files read as one)."""
    from sslbench.ingest.bagfiles import natural_key

    out: list[Path] = []
    for p in map(Path, paths):
        if p.is_dir() and ros2:
            out.append(p)
        elif p.is_dir():
            found = sorted(p.glob("*.mcap"), key=natural_key)
            if not found:
                raise UserError(f"{p}: directory has no *.mcap logs")
            out.extend(found)
        elif p.is_file():
            out.append(p)
        else:
            raise UserError(f"{p}: no such log file")
    if not out:
        raise UserError("no log given")
    return out


def ingest_logs(paths: Sequence[str | os.PathLike] | str | os.PathLike, out: str | os.PathLike,
                resolution: int | None = 128, bounds=None, allow_partial: bool = False,
                ros2_topics: dict[str, str] | str | None = None, progress: bool = False,
                tolerance_s: float = 0.05, normal_smoothing: str = "auto", rectified: str = "auto") -> IngestReport:
    """Ingest MCAP logs (``ros2_topics``: ROS 2 bags with that topic mapping) into the store ``out``.

    ``resolution`` is the number of heightmap cells along the longer side of ``bounds`` (None: the
    log's own pixel size); ``bounds`` (``[[x0,x1],[y0,y1],[z0,z1]]`` or ``"x0,x1,y0,y1,z0,z1"``)
    overrides the log's. ``tolerance_s``: how far (seconds) a ROS 2 frame's stamp may be from its grasp's.
    ``normal_smoothing``: "auto" (bilateral for robot logs, none for simulated ones; an existing
    store's setting wins), "bilateral" or "none" (see :class:`~sslbench.dataset.schema.ProjectionMeta`).
    ``rectified`` (ROS 2): "auto", "yes" or "no": whether the image topics carry rectified frames
    (:func:`sslbench.ingest.ros2.camera_model`).
    Returns an :class:`IngestReport`; raises :class:`UserError` on bad input.
    """
    if isinstance(paths, (str, os.PathLike)):
        paths = [paths]
    if normal_smoothing not in ("auto",) + SMOOTHING_METHODS:
        raise UserError(f"--normal-smoothing {normal_smoothing!r}: choose auto, {', '.join(SMOOTHING_METHODS)}")
    paths = expand_paths(paths, ros2=ros2_topics is not None)
    if isinstance(bounds, str):
        bounds = parse_bounds(bounds)
    if isinstance(ros2_topics, str):
        from sslbench.ingest.ros2 import parse_topics

        ros2_topics = parse_topics(ros2_topics)
    out = Path(out)
    target = _Store(out)
    if target.store is not None:
        target.projection_for(None, normal_smoothing)  # a setting that disagrees with the store's: refused first
    report = IngestReport(out, [], allow_partial)
    bar = _Bar(progress)
    with bar:
        for path in paths:
            report.logs.append(_ingest_one(path, target, resolution, bounds, ros2_topics, tolerance_s, bar,
                                           normal_smoothing, rectified))
    return report


def _ingest_one(path: Path, target: _Store, resolution, bounds, ros2_topics, tolerance_s, bar,
                normal_smoothing: str = "auto", rectified: str = "auto") -> LogResult:
    if path.is_dir():
        from sslbench.ingest.bagfiles import bag_sha256

        digest = bag_sha256(path)
    else:
        digest = file_sha256(path)
    result = LogResult(str(path), digest)
    if target.store is not None:
        known = (target.store.get_attr(ATTR_KEY, {}) or {}).get(digest)
        if known and known.get("complete"):
            result.already_ingested = True
            result.episodes_skipped = len(known.get("episodes", []))
            return result
    log = open_log(path, ros2_topics, bounds, tolerance_s, rectified)
    geo = target.geometry_for(log, resolution, bounds)
    projection = target.projection_for(log, normal_smoothing)
    task = bar.add(path.name, getattr(log, "expected_attempts", lambda: None)())

    def projected() -> Iterator[tuple[RawEpisode, object, list[Dropped]]]:
        """Each episode of the log with its store episode (None when it is not to be added).

        Three stages in three threads: reading and decoding the log, projecting, writing the store.
        """
        with closing(read_ahead(log.episodes())) as raws:
            for raw in raws:
                ep, drops = None, LogResult(result.path, result.sha256)
                if raw.attempts and not (target.store is not None and target.store.has_episode(raw.episode_id)):
                    ep = to_episode(raw, log, geo, str(path), drops, projection)
                yield raw, ep, drops.dropped

    batch = _Batch(target, log, geo, projection, result)
    try:
        with closing(read_ahead(projected())) as episodes:
            for raw, ep, drops in episodes:
                bar.advance(task, len(raw.attempts))
                if batch.has(raw.episode_id):
                    batch.skip(raw.episode_id)
                    continue
                if not raw.attempts:
                    result.notes.append(f"episode {raw.episode_id!r} has no attempts; skipped")
                    continue
                if ep is None:  # (an episode id the log repeats): project it now
                    ep = to_episode(raw, log, geo, str(path), result, projection)
                result.dropped.extend(drops)
                if not ep.attempts:
                    continue
                batch.add(ep)
    except BaseException as exc:  # the episodes before the error go in, as they would one at a time
        # a store's refusal of an earlier episode is the error to report (one at a time it would have come
        # first), but not in place of Ctrl-C
        batch.finish(raise_errors=isinstance(exc, Exception))
        raise
    batch.finish()
    result.dropped.extend(log.dropped)
    result.notes.extend(d.reason for d in log.scan.damage if not d.lost)
    if target.store is not None:
        _record(target.store, result, batch.ids, complete=True)
    return result


#: Projected episodes wait in memory until they hold this many bytes (or the log ends), then go into
#: the store in one append: the store's cost is per write (each of its ~16 arrays is grown and written),
#: not per attempt; one write per episode ingested about 125 attempts/s at 128x128 where batches give ~185.
BATCH_BYTES = 32 << 20


def _episode_bytes(ep) -> int:
    return sum(np.asarray(v).nbytes for a in ep.attempts
               for v in (a.color, a.height, a.normals, a.gt_q, a.gt_action) if v is not None)


class _Batch:
    """The episodes of one log waiting to be appended to the store, with the log's record.

    A full batch is appended in a writer thread (zarr compresses and writes without the GIL) while the
    next one is read and projected; one append at a time, in order. A crash loses at most the episodes
    waiting (the log is not yet recorded complete, so ingesting it again adds them); a bad episode is
    refused (at the next :meth:`add` or at :meth:`finish`) with the episodes before it appended, as
    one at a time, and none after it.
    """

    def __init__(self, target: _Store, log, geo: Geometry, projection, result: LogResult):
        self.target, self.log, self.geo, self.projection = target, log, geo, projection
        self.result = result
        self.ids: list[str] = []  # the log's episodes in the store or going in, in the log's order (its record)
        self.episodes: list = []
        self.waiting: set[str] = set()  # ids of the episodes not appended yet (the writer removes them)
        self.bytes = 0
        self.writer = cf.ThreadPoolExecutor(max_workers=1, thread_name_prefix="sslbench-ingest-write")
        self.writing: cf.Future | None = None
        self.refused = False  # an append failed: nothing after it goes in

    def has(self, episode_id: str) -> bool:
        """Whether the episode is in the store or waiting to go in."""
        store = self.target.store
        return episode_id in self.waiting or (store is not None and store.has_episode(episode_id))

    def skip(self, episode_id: str) -> None:
        """An episode of the log that is in the store already (or waiting to go in): recorded and counted skipped."""
        self.ids.append(episode_id)
        self.result.episodes_skipped += 1

    def add(self, ep) -> None:
        self.episodes.append(ep)
        self.ids.append(ep.episode_id)
        self.waiting.add(ep.episode_id)
        self.bytes += _episode_bytes(ep)
        if self.bytes >= BATCH_BYTES:
            self._flush()

    def finish(self, raise_errors: bool = True) -> None:
        """Append what is waiting and wait for it: raises a refused episode's :class:`UserError` (or the
        store's creation error), unless ``raise_errors`` is False (another error is on its way)."""
        try:
            self._flush()
            self._wait()
        except Exception:
            if raise_errors:
                raise
        finally:
            self.writer.shutdown(wait=True)

    def _wait(self) -> None:
        if self.writing is not None:
            writing, self.writing = self.writing, None
            try:
                writing.result()
            except BaseException:
                self.refused = True
                raise

    def _flush(self) -> None:
        self._wait()
        if self.refused or not self.episodes:
            return
        try:
            store = self.target.ensure(self.log, self.geo, self.projection)
        except BaseException:
            self.refused = True  # not tried again by finish(): its error is the one to report
            raise
        episodes = self.episodes
        self.episodes, self.bytes = [], 0
        # the record as of now, made here: the main thread goes on adding to both
        ids, dropped = list(self.ids), self.result.attempts_dropped
        self.writing = self.writer.submit(self._append_all, store, episodes, ids, dropped)

    def _append_all(self, store, episodes: list, ids: list[str], dropped: int) -> None:
        try:
            self._append(store, episodes, ids, dropped)
        except UserError:
            if len(episodes) == 1:
                raise
            # the store refused the batch before committing any of it (all or none): append the good ones
            # before the bad one, one at a time
            for ep in episodes:
                self._append(store, [ep], ids, dropped)
        finally:
            self.waiting.difference_update(ep.episode_id for ep in episodes)

    def _append(self, store, episodes: list, ids: list[str], dropped: int) -> None:
        # the log's record (its episodes up to the last of these, in the log's order) goes in the same atomic
        # write as the episodes' committed counts; an added episode's first place in ``ids`` is where it was added
        upto = ids[:ids.index(episodes[-1].episode_id) + 1]
        store.append_episodes(episodes, user_attrs={ATTR_KEY: _records(store, self.result, upto, False, dropped)})
        self.result.episodes_added += len(episodes)
        self.result.attempts_added += sum(len(ep.attempts) for ep in episodes)


def read_ahead(items: Iterator, depth: int = 2) -> Iterator:
    """``items``, made in a worker thread up to ``depth`` ahead of the consumer, in order.

    Ingest reads and projects the next episodes (zstd, base64, numpy and OpenCV work that mostly
    runs without the GIL) while the store writes the current one. An exception in the worker is
    raised to the consumer where the item it failed to make would have come, so the episodes before
    it are appended as they would be without the thread. Closing the iterator stops the worker.
    """
    q: queue.Queue = queue.Queue(maxsize=depth)
    stop = threading.Event()
    done = object()

    def put(item) -> bool:
        while not stop.is_set():
            try:
                q.put(item, timeout=0.1)
                return True
            except queue.Full:
                continue
        return False

    def work() -> None:
        try:
            for item in items:
                if not put((item, None)):
                    return
            put((done, None))
        except BaseException as exc:  # noqa: BLE001 - handed to the consumer
            put((None, exc))

    worker = threading.Thread(target=work, name="sslbench-ingest-read", daemon=True)
    worker.start()
    try:
        while True:
            item, exc = q.get()
            if exc is not None:
                raise exc
            if item is done:
                return
            yield item
    finally:
        stop.set()
        worker.join(timeout=30)


class _Bar:
    """A rich progress bar over attempts, started at the first log (silent when ``enabled`` is False)."""

    def __init__(self, enabled: bool):
        self.enabled = enabled
        self.progress = None

    def __enter__(self) -> "_Bar":
        return self

    def __exit__(self, *exc) -> None:
        if self.progress is not None:
            self.progress.__exit__(*exc)

    def add(self, name: str, total: int | None):
        if not self.enabled:
            return None
        if self.progress is None:
            from rich.progress import BarColumn, MofNCompleteColumn, TimeElapsedColumn

            from sslbench.progress import progress

            self.progress = progress("{task.description}", BarColumn(), MofNCompleteColumn(), "attempts",
                                     TimeElapsedColumn())
            self.progress.__enter__()
        return self.progress.add_task(f"ingest {name}", total=total)

    def advance(self, task, n: int) -> None:
        if self.progress is not None:
            self.progress.advance(task, n)


def summary_rows(report: IngestReport) -> Iterable[tuple[str, ...]]:
    """Rows of the CLI's result table: log, added episodes/attempts, skipped, dropped."""
    for r in report.logs:
        state = "already ingested" if r.already_ingested else ("partial" if r.dropped else "ok")
        yield (Path(r.path).name, str(r.episodes_added), str(r.attempts_added), str(r.episodes_skipped),
               str(r.attempts_dropped), state)
