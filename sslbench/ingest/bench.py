"""Benchmark ``ingest.attempts_per_s``: GraspLogger log of synthetic 320x240 frames -> store at 128x128.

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


def run(quick: bool) -> list[Figure]:
    import zarr  # noqa: F401  (warm imports: the store's first use imports zarr and torch)

    import sslbench.dataset  # noqa: F401
    from sslbench.ingest import ingest_logs

    episodes, attempts = (2, 12) if quick else (10, 20)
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
    return [Figure("ingest.attempts_per_s", rate, "attempts/s", f">= {TARGET:g} at {RESOLUTION}x{RESOLUTION}", ok,
                   f"{n} attempts of 320x240 frames in {episodes} episodes ({size_mb:.1f} MB log); "
                   f"{cpu_ms:.1f} ms CPU per attempt (all threads: read, project and store run in three); "
                   f"read+project alone (one thread) {alone:.0f}/s")]
