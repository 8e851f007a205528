"""Benchmark figures of the simulator: collection speed, the heuristic policy's success rate, and the
agreement of the approximate ground-truth maps with simulated attempts."""

from __future__ import annotations

import os
import tempfile
import time
from pathlib import Path

import numpy as np

from sslbench.benchmarks import Figure


def collection_speed(attempts: int, tmp: Path) -> dict:
    """Collect ``attempts`` online attempts at 128x128 on one core (heuristic policy, MCAP logging and
    ingest included), after a short warm-up collection that pays the imports."""
    from sslbench.sim.collect import CollectConfig, collect

    collect(CollectConfig(out=tmp / "warm", attempts=3, seed=99), progress=False)
    t0 = time.process_time()
    summary = collect(CollectConfig(out=tmp / "speed", attempts=attempts, seed=7), progress=False)
    summary["cpu_s"] = time.process_time() - t0
    return summary


def gt_agreement(scenes: int, samples: int, resolution: int = 64) -> tuple[float, int]:
    """Agreement of the ground-truth maps with simulated attempts on ``scenes`` offline 4-object scenes."""
    from sslbench.ingest.heightmap import project
    from sslbench.sim import camera as cam_mod
    from sslbench.sim import cell as cell_mod
    from sslbench.sim.groundtruth import agreement, ground_truth_maps
    from sslbench.sim.suction import SuctionConfig

    bounds, ps, cfg = cell_mod.bin_bounds(), cell_mod.pixel_size(resolution), SuctionConfig()
    cam = cam_mod.make_camera()
    agreed = checked = 0
    for k in range(scenes):
        rng = np.random.default_rng([2024, k])
        cell = cell_mod.make_cell()
        try:
            cell_mod.drop_objects(cell, cell_mod.sample_scene("offline", (4, 4), rng), rng)
            q, action = ground_truth_maps(cell, bounds, ps, (resolution, resolution), cfg)
            color, depth = cam_mod.render(cell.client, cam)
            _, height = project(color, depth, cam.intrinsics, cam.extrinsics, bounds, ps)
            ag = agreement(cell, q, action, height, bounds, ps, cfg, rng, samples=samples)
        finally:
            cell.close()
        agreed += ag.agreed
        checked += ag.checked
    return agreed / checked, checked


def run(quick: bool) -> list[Figure]:
    os.environ.setdefault("OMP_NUM_THREADS", "1")
    with tempfile.TemporaryDirectory(prefix="sslbench-sim-") as tmp:
        s = collection_speed(30 if quick else 300, Path(tmp))
    rate = s["new_attempts"] / s["wall_time_s"]
    cpu_rate = s["new_attempts"] / s["cpu_s"] if s["cpu_s"] > 0 else float("nan")
    agree, checked = gt_agreement(*((6, 10) if quick else (10, 20)))
    sr = s["success_rate"]
    return [
        Figure("sim.attempts_per_s_per_core", round(rate, 2), "attempts/s", ">= 5", rate >= 5.0,
               f"{s['new_attempts']} online attempts, 10-12 objects, 128x128, 1 worker, logging and ingest "
               f"included; {cpu_rate:.2f}/s per CPU-second of the main process"),
        Figure("sim.heuristic_success_rate", round(sr, 3), "fraction", "0.5-0.8 (paper's policy: 0.64)",
               0.5 <= sr <= 0.8, f"{s['attempts']} attempts, {s['episodes']} episodes, "
                                 f"{s['bins_cleared']} bins cleared"),
        Figure("sim.gt_agreement", round(agree, 3), "fraction", ">= 0.8", agree >= 0.8,
               f"{checked} simulated attempts with the ground-truth action on offline 4-object scenes, "
               "half on pixels the map calls graspable"),
    ]
