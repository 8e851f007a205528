"""Benchmarks of ingest: ``ingest.normal_error_deg`` (normals of noisy depth) and ``ingest.attempts_per_s``.

``ingest.normal_error_deg``: the median angle between the normals ingest makes from a noisy depth
frame of a tilted plane and the plane's normal, with the robot default (bilateral smoothing), at
1 mm depth noise; the detail gives 2 mm and the figures without smoothing.

``ingest.attempts_per_s``: GraspLogger log of synthetic 320x240 frames -> store at 128x128.

The log holds boxes in a bin seen by a top-down camera, with 1 mm depth noise so that every frame is
different (as a real camera's are). The figure is the whole ``ingest_logs`` call (hash, sequential
read, decode, projection, normals, store append) after the imports are warm. The detail also gives
the CPU time per attempt (so a figure taken on a loaded machine can be judged) and the rate of
reading + projection alone in one thread, so the store's share is visible.
"""

from __future__ import annotations

import tempfile
import time
from pathlib import Path

import numpy as np

from sslbench.benchmarks import Figure

TARGET = 200.0
BOUNDS = np.array([[0.0, 0.32], [0.0, 0.32], [0.0, 0.3]])
RESOLUTION = 128


def write_bench_log(path: Path, episodes: int, attempts: int, seed: int = 0) -> int:
    """A GraspLogger log of ``episodes`` x ``attempts`` synthetic 320x240 frames; returns the attempt count."""
    from sslbench.ingest.synthetic import look_down_camera, random_boxes, render
    from sslbench.logger import CameraInfo, GraspLogger

    rng = np.random.default_rng(seed)
    intr, ext = look_down_camera(320, 240, 60.0, (0.16, 0.16, 0.6))
    scenes = [render(intr, ext, random_boxes(rng, 6, BOUNDS)) for _ in range(4)]
    empty = render(intr, ext, [])
    with GraspLogger(path, camera=CameraInfo(**intr, extrinsics=ext), cell="bench", source={"kind": "simulation"},
                     bounds=BOUNDS, pixel_size=0.32 / RESOLUTION) as log:
        for e in range(episodes):
            log.begin_episode(*empty, scene_seed=e)
            for k in range(attempts):
                color, depth = scenes[(e + k) % len(scenes)]
                noisy = (depth + rng.normal(0, 1e-3, depth.shape)).astype(np.float32)
                log.attempt(color, noisy, [rng.uniform(0.02, 0.3), rng.uniform(0.02, 0.3), 0.02],
                            rng.uniform(-0.3, 0.3, 3), bool(rng.random() < 0.5))
            log.end_episode()
    return episodes * attempts


def read_and_project_rate(path: Path) -> float:
    """Attempts per second of the sequential read and projection alone (no store)."""
    from sslbench.ingest.heightmap import normals_from_height, project
    from sslbench.ingest.reader import SslbenchLog

    t0 = time.perf_counter()
    log = SslbenchLog(path)
    n = 0
    ps = 0.32 / RESOLUTION
    for ep in log.episodes():
        for a in ep.attempts:
            _, h = project(a.frame.color, a.frame.depth, log.camera.intrinsics, log.camera.extrinsics, BOUNDS, ps)
            normals_from_height(h, ps)
            n += 1
    return n / (time.perf_counter() - t0)


#: The normal-error scene: a plane tilted by 20 degrees about y, 0.1 m above the floor at the centre,
#: seen by a 640x480 camera (65 degrees across, as a RealSense D415) 0.7 m above the floor, projected
#: into a 128x128 heightmap of a 0.4 m square bin.
PLANE_TILT_DEG = 20.0
PLANE_BOUNDS = np.array([[-0.2, 0.2], [-0.2, 0.2], [0.0, 0.3]])
NORMAL_TARGET_DEG = 3.0


def plane_frame(noise_m: float, seed: int = 0):
    """``(intrinsics, extrinsics, depth, true normal)`` of the tilted plane with Gaussian depth noise."""
    from sslbench.ingest.synthetic import look_down_camera

    intr, ext = look_down_camera(640, 480, 65.0, (0.0, 0.0, 0.7))
    tilt = np.deg2rad(PLANE_TILT_DEG)
    n = np.array([np.sin(tilt), 0.0, np.cos(tilt)])
    u, v = np.meshgrid(np.arange(640, dtype=np.float64), np.arange(480, dtype=np.float64))
    rays = np.stack([(u - intr["cx"]) / intr["fx"], (v - intr["cy"]) / intr["fy"], np.ones_like(u)], -1) @ ext[:3, :3].T
    depth = (np.array([0.0, 0.0, 0.1]) - ext[:3, 3]) @ n / (rays @ n)  # z_cam = 1 rays: the parameter is depth
    depth = depth + np.random.default_rng(seed).normal(0.0, noise_m, depth.shape)
    return intr, ext, depth.astype(np.float32), n


def normal_errors(noise_m: float, smoothing: str, seed: int = 0) -> np.ndarray:
    """Angles (degrees) between the ingest's normals and the plane's, over the heightmap less a 4-cell
    border, with ``smoothing`` "none" or "bilateral" (the defaults of ``ProjectionMeta``)."""
    from sslbench.dataset.schema import ProjectionMeta
    from sslbench.ingest.heightmap import normals_from_height, project

    intr, ext, depth, n = plane_frame(noise_m, seed)
    ps = float(PLANE_BOUNDS[0, 1] - PLANE_BOUNDS[0, 0]) / RESOLUTION
    _, height = project(np.zeros(depth.shape + (3,), np.uint8), depth, intr, ext, PLANE_BOUNDS, ps)
    normals = normals_from_height(height, ps, ProjectionMeta(normal_smoothing=smoothing))
    return np.degrees(np.arccos(np.clip(normals @ n, -1.0, 1.0)))[4:-4, 4:-4]


def normal_figure() -> Figure:
    table = {(mm, how): normal_errors(mm * 1e-3, how) for mm in (1, 2) for how in ("bilateral", "none")}
    med = {k: float(np.median(v)) for k, v in table.items()}
    p90 = {k: float(np.percentile(v, 90)) for k, v in table.items()}
    value = med[(1, "bilateral")]
    return Figure("ingest.normal_error_deg", value, "deg", f"<= {NORMAL_TARGET_DEG:g} median at 1 mm depth noise",
                  value <= NORMAL_TARGET_DEG,
                  f"plane tilted {PLANE_TILT_DEG:g} deg, 640x480 camera at 0.7 m, {RESOLUTION}x{RESOLUTION} heightmap; "
                  f"median (p90) bilateral 5x5: 1 mm {med[(1, 'bilateral')]:.1f} ({p90[(1, 'bilateral')]:.1f}), "
                  f"2 mm {med[(2, 'bilateral')]:.1f} ({p90[(2, 'bilateral')]:.1f}); without smoothing: "
                  f"1 mm {med[(1, 'none')]:.1f} ({p90[(1, 'none')]:.1f}), 2 mm {med[(2, 'none')]:.1f} "
                  f"({p90[(2, 'none')]:.1f})")


def frame_pair_bytes(image_format: str, pairs: int = 3, seed: int = 0) -> tuple[float, float]:
    """(message bytes, log bytes after MCAP's zstd) per 1280x720 colour + depth frame pair of boxes with
    camera-like noise (colour sigma 2 levels, depth 1 mm), as GraspLogger writes them in ``image_format``."""
    from sslbench.ingest.synthetic import look_down_camera, random_boxes, render
    from sslbench.logger import CameraInfo, GraspLogger, encode_compressed_image, encode_raw_image

    rng = np.random.default_rng(seed)
    intr, ext = look_down_camera(1280, 720, 65.0, (0.16, 0.16, 0.7))
    frames = []
    for _ in range(pairs):
        color, depth = render(intr, ext, random_boxes(rng, 8, BOUNDS))
        color = np.clip(color + rng.normal(0, 2, color.shape), 0, 255).astype(np.uint8)
        frames.append((color, (depth + rng.normal(0, 1e-3, depth.shape)).astype(np.float32)))
    if image_format == "raw":
        sizes = [len(encode_raw_image(c, "rgb8", 0)) + len(encode_raw_image(d, "32FC1", 0)) for c, d in frames]
    else:
        sizes = [len(encode_compressed_image(c, image_format, 0)) + len(encode_compressed_image(d, "png", 0))
                 for c, d in frames]
    with tempfile.TemporaryDirectory(prefix="sslbench-frame-bytes-") as tmp:
        path = Path(tmp) / "f.mcap"
        with GraspLogger(path, camera=CameraInfo(**intr, extrinsics=ext), bounds=BOUNDS, pixel_size=0.32 / RESOLUTION,
                         image_format=image_format) as log:
            log.begin_episode(*frames[0])
            for c, d in frames[1:]:
                log.attempt(c, d, [0.1, 0.1, 0.0], [0.0, 0.0, 0.0], True)
            log.end_episode()
        log_bytes = path.stat().st_size / pairs
    return float(np.mean(sizes)), float(log_bytes)


def frame_bytes_figure() -> Figure:
    got = {fmt: frame_pair_bytes(fmt) for fmt in ("raw", "png", "jpeg")}
    mb = {fmt: (m / 1e6, f / 1e6) for fmt, (m, f) in got.items()}
    return Figure("logger.frame_pair_mb", mb["png"][1], "MB", "reported (720p colour + depth, image_format png)", None,
                  "per 1280x720 frame pair with camera-like noise, message / in the log after zstd: "
                  + "; ".join(f"{fmt} {m:.2f} / {f:.2f}" for fmt, (m, f) in mb.items()))


def run(quick: bool) -> list[Figure]:
    import zarr  # noqa: F401  (warm imports: the store's first use imports zarr and torch)

    import sslbench.dataset  # noqa: F401
    from sslbench.ingest import ingest_logs

    episodes, attempts = (10, 20) if quick else (20, 20)  # fewer would time mostly the store's creation
    with tempfile.TemporaryDirectory(prefix="sslbench-ingest-bench-") as tmp:
        log = Path(tmp) / "bench.mcap"
        n = write_bench_log(log, episodes, attempts)
        t0, c0 = time.perf_counter(), time.process_time()
        report = ingest_logs([log], Path(tmp) / "data", resolution=RESOLUTION)
        rate = report.attempts_added / (time.perf_counter() - t0)
        cpu_ms = (time.process_time() - c0) * 1e3 / max(report.attempts_added, 1)
        alone = read_and_project_rate(log)
        size_mb = log.stat().st_size / 1e6
    ok = report.attempts_added == n and rate >= TARGET
    return [normal_figure(), frame_bytes_figure(), Figure("ingest.attempts_per_s", rate, "attempts/s", f">= {TARGET:g} at {RESOLUTION}x{RESOLUTION}", ok,
                   f"{n} attempts of 320x240 frames in {episodes} episodes ({size_mb:.1f} MB log); "
                   f"{cpu_ms:.1f} ms CPU per attempt (all threads: read, project and store run in three); "
                   f"read+project alone (one thread) {alone:.0f}/s")]
