"""Runner figures: parallel scaling and the runner's own overhead, on a grid of small real runs."""

from __future__ import annotations

import tempfile
import time
from pathlib import Path

import yaml

from sslbench.benchmarks import Figure


def _recipe(root: Path, runs: int, epochs: int, resolution: int) -> Path:
    data = {
        "dataset": {"path": str(root / "ds"), "train_size": 24, "eval_size": 8, "negatives_per_image": 2},
        "train": {"epochs": epochs, "network": {"widths": [4, 8], "embed_dim": 8, "head_hidden": 8}},
        # identical runs (one variant, several seeds): the figure measures the runner's parallelism,
        # not how well a mix of short and long runs packs onto the workers
        "grid": {"axes": {"variant": ["fixmatch"], "seed": list(range(runs)), "train_size": [24]}},
    }
    path = root / "bench.yaml"
    path.write_text(yaml.safe_dump(data))
    return path


def _grid(recipe_path: Path, runs_dir: Path, workers: int, threads: int) -> tuple[float, float, int]:
    """Wall time of the grid, the summed time inside train(), and the number of runs."""
    from sslbench.runner.ablate import execute, plan_grid, prepare_dataset
    from sslbench.runner.engines import EngineOptions
    from sslbench.runner.recipe import load_recipe
    from sslbench.runner.store import read_json

    recipe = load_recipe(recipe_path)
    fingerprint = prepare_dataset(recipe, 24, progress=False)
    plan = plan_grid(recipe, recipe_path, runs_dir, fingerprint)
    t0 = time.perf_counter()
    summary = execute(plan, EngineOptions(workers=workers, threads=threads), runs_dir)
    wall = time.perf_counter() - t0
    if not summary.ok:
        raise RuntimeError(f"runner bench: a run failed: {summary.outcomes}")
    inside = sum(read_json(Path(r.run_dir) / "run.json")["compute_time_s"] for r in plan.runs)
    return wall, inside, len(plan.runs)


def run(quick: bool) -> list[Figure]:
    from sslbench.dataset import make_synthetic_dataset

    import sys

    from sslbench.runner.engines import start_context

    runs, epochs, resolution = (4, 8, 16) if quick else (8, 12, 32)
    t0 = time.perf_counter()
    if sys.platform.startswith("linux"):
        start_context("forkserver")  # once per ablate process: not a per-run cost
    boot = time.perf_counter() - t0
    with tempfile.TemporaryDirectory(prefix="sslbench-runner-bench-") as tmp:
        root = Path(tmp)
        make_synthetic_dataset(root / "ds", episodes=8, attempts_per_episode=5, resolution=resolution, seed=0)
        recipe = _recipe(root, runs, epochs, resolution)
        if not quick:
            _grid(recipe, root / "warmup", 2, 1)  # page cache and lazy imports warm for every measured grid
        # each layout measured `reps` times, alternating, best wall time kept (a shared machine is noisy)
        reps = 1 if quick else 2
        walls: dict[tuple[int, int], list[tuple[float, float]]] = {(1, 1): [], (2, 1): [], (1, 2): []}
        for rep in range(reps):
            for (w, t), seen in walls.items():
                wall, inside, n = _grid(recipe, root / f"w{w}t{t}-{rep}", w, t)
                seen.append((wall, inside))
        w11, in11 = min(walls[(1, 1)])
        w21, w12 = min(walls[(2, 1)])[0], min(walls[(1, 2)])[0]
    rate = {k: n / w * 3600 for k, w in (("1x1", w11), ("2x1", w21), ("1x2", w12))}
    detail = (f"{n} identical FixMatch runs of {epochs} epochs at {resolution}x{resolution}, best of {reps}; "
              "runs/hour ") + ", ".join(
        f"{k}: {v:.0f}" for k, v in rate.items())
    scaling = rate["2x1"] / rate["1x1"]
    versus = rate["2x1"] / rate["1x2"]
    overhead = (w11 - in11) / n
    return [
        Figure("runner.scaling_2w1t_vs_1w1t", scaling, "x", ">= 1.8", scaling >= 1.8, detail),
        Figure("runner.2w1t_vs_1w2t", versus, "x", "> 1.0", versus > 1.0, detail),
        Figure("runner.overhead_s_per_run", overhead, "s", "< 1", overhead < 1.0,
               "1 worker: grid wall time minus time inside train(), per run (process start, locks, run.json); "
               f"one-time forkserver start {boot:.1f} s"),
    ]
