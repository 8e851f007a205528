"""``sslbench ablate``: prepare the recipe's dataset, plan the grid, run what is not done, report.

The plan is computed from the recipe alone (plus the dataset's fingerprint), so two processes,
or one restarted after a crash, agree on every run's id and directory.
"""

from __future__ import annotations

import fcntl
import os
import statistics
import time
from collections import deque
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any, Callable

from sslbench.errors import UserError
from sslbench.runner.engines import EngineOptions, make_engine
from sslbench.runner.only import parse_only
from sslbench.runner.recipe import (
    Recipe,
    apply_point,
    axes_of,
    block_config,
    block_train,
    expand,
    recipe_hash,
    run_words,
    split_train_size,
)
from sslbench.runner.store import PlannedRun, read_json, run_id
from sslbench.runner.worker import DEFAULT_TRAIN, git_commit

SPLIT_ATTR = "sslbench.runner.split"
#: Rough cost when no run is done yet: seconds per (training sample x epoch) at 32x32, per thread.
ROUGH_S_PER_SAMPLE_EPOCH = 0.004
#: Rough fixed cost of a run (process, data loading, evaluation) when no run is done yet.
ROUGH_S_PER_RUN = 3.0


# ---------------------------------------------------------------- dataset

def dataset_ready(recipe: Recipe) -> bool:
    path = Path(recipe.dataset.path)
    if not path.exists():
        return False
    from sslbench.dataset import DatasetStore

    return DatasetStore.open(path).get_attr(SPLIT_ATTR) is not None


def prepare_dataset(recipe: Recipe, train_size: int, progress: bool = True, log=print) -> str:
    """Make the recipe's warm start when it has one and it is missing, collect the dataset when it is missing
    (resumable), split it, and return the fingerprint the runs are identified by: the dataset's, with the warm
    start's checkpoint hash after a ``+`` when the recipe has one."""
    warm = ""
    if recipe.pretrain is not None:
        from sslbench.runner.warmstart import prepare_checkpoint

        warm = "+" + prepare_checkpoint(recipe.pretrain, progress=progress, log=log)
    return _prepare_data(recipe, train_size, progress) + warm


def _prepare_data(recipe: Recipe, train_size: int, progress: bool) -> str:
    spec = recipe.dataset
    path = Path(spec.path)
    if spec.collect is not None and not path.exists():  # bad settings are refused before the lock file is made
        import importlib

        from sslbench.config import validate

        sim = importlib.import_module("sslbench.sim.collect")
        validate(sim.CollectConfig, {"out": str(path), **spec.collect}, where="recipe dataset.collect")
    path.parent.mkdir(parents=True, exist_ok=True)
    with open(path.parent / f".{path.name}.lock", "w") as lock:  # two ablate processes: one prepares
        fcntl.flock(lock, fcntl.LOCK_EX)
        return _prepare(recipe, path, train_size, progress)


def _prepare(recipe: Recipe, path: Path, train_size: int, progress: bool) -> str:
    from sslbench.dataset import DatasetStore, make_split

    spec = recipe.dataset
    split = {"train": train_size, "eval": spec.eval_size, "seed": spec.split_seed,
             "negatives_per_image": spec.negatives_per_image}
    if spec.val_size:
        split["val"] = spec.val_size  # absent without val: the split record of earlier datasets is unchanged
    store = DatasetStore.open(path) if path.exists() else None
    if store is None or store.get_attr(SPLIT_ATTR) is None:
        if spec.collect is not None and (store is None or store.get_attr("sslbench.runner.collected") is None):
            import importlib

            from sslbench.config import validate

            sim = importlib.import_module("sslbench.sim.collect")  # the module, not the package's lazy names
            cfg = validate(sim.CollectConfig, {"out": str(path), **spec.collect}, where="recipe dataset.collect")
            sim.collect(cfg, progress=progress)
            DatasetStore.open(path, mode="a").set_attr("sslbench.runner.collected", True)
        elif store is None:
            raise UserError(f"dataset {str(path)!r} not found and the recipe has no dataset.collect settings")
        make_split(path, train=train_size, eval=spec.eval_size, seed=spec.split_seed,
                   negatives_per_image=spec.negatives_per_image, val=spec.val_size)
        DatasetStore.open(path, mode="a").set_attr(SPLIT_ATTR, split)
    elif store.get_attr(SPLIT_ATTR) != split:
        raise UserError(f"dataset {str(path)!r} was split as {store.get_attr(SPLIT_ATTR)}, the recipe asks for "
                        f"{split}; use another dataset.path (or delete the dataset) to split it anew")
    return DatasetStore.open(path).fingerprint()


# ---------------------------------------------------------------- plan

@dataclass
class Plan:
    runs: list[PlannedRun]
    total: int  # points in the grid before --only
    dataset_fingerprint: str | None
    recipe_hash: str
    train_size: int
    blocks: dict[str, int] = field(default_factory=dict)


def plan_grid(recipe: Recipe, recipe_path: str | Path, runs_dir: str | Path, fingerprint: str | None,
              only: str | None = None, device: str | None = None) -> Plan:
    """Every run of the grid (``--only`` applied), seed-major so a partial grid covers every cell."""
    keep = parse_only(only)
    bases = {b: block_config(recipe, b, where=f"recipe {recipe_path}") for b in {p.block for p in expand(recipe)}}
    if device:
        bases = {b: c.model_copy(update={"device": device}) for b, c in bases.items()}
    points = expand(recipe)
    configs = [apply_point(bases[p.block], p.values) for p in points]
    train_size = split_train_size(recipe, configs)
    too_big = [c.train_size for c in configs if c.train_size and c.train_size > train_size]
    if too_big:
        raise UserError(f"recipe: a run asks for train_size {max(too_big)} but dataset.train_size is {train_size}")
    rhash = recipe_hash(recipe)
    meta = {"recipe": str(recipe_path), "recipe_hash": rhash, "dataset_fingerprint": fingerprint,
            "git_commit": git_commit()}
    runs: list[PlannedRun] = []
    seen: set[str] = set()
    for point, cfg in zip(points, configs):
        axes = axes_of(cfg)
        if not keep(axes):
            continue
        rid = run_id(cfg, fingerprint or "pending")
        if rid in seen:
            continue
        seen.add(rid)
        prefix = f"{point.block}-" if block_train(recipe, point.block) else ""
        name = f"{prefix}{run_words(point.values)}-{rid}"
        runs.append(PlannedRun(run_id=rid, name=name, block=point.block, axes=axes,
                               config=cfg.model_dump(mode="json"), run_dir=str(Path(runs_dir) / name), meta=meta))
    seeds = sorted({r.axes["seed"] for r in runs})
    runs.sort(key=lambda r: seeds.index(r.axes["seed"]))  # stable: recipe order within a seed
    blocks: dict[str, int] = {}
    for r in runs:
        blocks[r.block] = blocks.get(r.block, 0) + 1
    return Plan(runs=runs, total=len(points), dataset_fingerprint=fingerprint, recipe_hash=rhash,
                train_size=train_size, blocks=blocks)


def _units(run: PlannedRun) -> float:
    cfg = run.config
    n = cfg.get("train_size") or 100
    return float(cfg["epochs"] * n * (2 if cfg["ssl"]["variant"] != "on" else 1))


def estimate_seconds(plan: Plan, runs_dir: str | Path, workers: int, resolution: int = 32) -> tuple[float, str]:
    """Estimated wall time of the runs not done: from done runs' compute_time_s, else a rough guess."""
    todo = [r for r in plan.runs if not r.done]
    rates = []
    for d in Path(runs_dir).glob("*/run.json") if Path(runs_dir).exists() else []:
        meta = read_json(d)
        cfg = read_json(d.parent / "config.json")
        if meta and cfg and meta.get("compute_time_s") and (d.parent / "DONE").exists():
            fake = PlannedRun(run_id="", name="", block="", axes={}, config=cfg, run_dir=str(d.parent))
            rates.append(meta["compute_time_s"] / _units(fake))
    if rates:
        rate, basis = statistics.median(rates), f"from {len(rates)} done runs"
    else:
        rate, basis = ROUGH_S_PER_SAMPLE_EPOCH * (resolution / 32) ** 2, "rough default"
    fixed = 0.0 if rates else ROUGH_S_PER_RUN
    total = sum(_units(r) * rate + fixed for r in todo)
    return total / max(1, workers), basis


# ---------------------------------------------------------------- execution

@dataclass
class GridSummary:
    outcomes: list[dict]
    elapsed_s: float
    planned: int
    skipped_done: int

    def count(self, *statuses: str) -> int:
        return sum(1 for o in self.outcomes if o["status"] in statuses)

    @property
    def failed(self) -> int:
        return self.count("failed")

    @property
    def ok(self) -> bool:
        return self.failed == 0


def task_of(run: PlannedRun, threads: int, train_fn: str | None) -> dict:
    return {**asdict(run), "threads": threads, "train_fn": train_fn or DEFAULT_TRAIN}


def execute(plan: Plan, opts: EngineOptions, runs_dir: str | Path, train_fn: str | None = None,
            on_update: Callable[[dict], None] | None = None) -> GridSummary:
    """Run every planned run that is not DONE through the engine; ``on_update`` sees the live state."""
    runs_dir = Path(runs_dir)
    todo = [r for r in plan.runs if not r.done]
    state: dict[str, Any] = {"total": len(plan.runs), "done_before": len(plan.runs) - len(todo), "finished": 0,
                             "failed": 0, "running": 0, "left": len(todo), "latest": deque(maxlen=8),
                             "start": time.monotonic()}
    outcomes: list[dict] = []
    if todo:
        engine = make_engine(opts, runs_dir)  # a missing extra fails here, before anything is written
        runs_dir.mkdir(parents=True, exist_ok=True)
        try:
            engine.start([task_of(r, opts.threads, train_fn) for r in todo])
            while engine.pending():
                for outcome in engine.poll(timeout=0.5):
                    outcomes.append(outcome)
                    state["finished"] += 1
                    state["failed"] += outcome["status"] == "failed"
                    state["latest"].appendleft(outcome)
                state["running"] = engine.running()
                state["left"] = engine.pending()
                if on_update:
                    on_update(state)
        finally:
            engine.close()
    if on_update:
        on_update(state)
    return GridSummary(outcomes=outcomes, elapsed_s=time.monotonic() - state["start"], planned=len(plan.runs),
                       skipped_done=state["done_before"])


def default_workers(threads: int, device: str) -> int:
    if device.startswith("cuda"):
        return 1
    return max(1, (os.cpu_count() or 1) // threads)
