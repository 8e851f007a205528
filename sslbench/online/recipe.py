"""Online recipes: how to make the warm-start checkpoint, the online settings, and a grid of variants x seeds.

A recipe has four parts::

    pretrain:   # the warm start: made when `checkpoint` is missing (collect offline scenes, then pretrain)
      checkpoint: runs/online-pretrain/pretrain.pt
      collect: {out: datasets/online-pretrain, attempts: 300, scene_set: offline, objects: "4", ...}
      train: {epochs: 100, network: {widths: [8, 16]}}       # sslbench.train.pretrain.PretrainConfig
    online:     # a partial OnlineConfig: the defaults of every run (init is pretrain.checkpoint)
      bins: 40
      sim: {resolution: 32}
    grid:       # the runner's grid (sslbench.runner.recipe): axes variant tau tau_lb soft contextual topk seed
      axes: {seed: [0, 1]}
      blocks:
        - {name: "on", axes: {variant: ["on"]}}

Relative paths are taken from the current directory. Runs are planned, named and identified with the
runner's functions (``expand``, ``run_words``, ``run_id`` over the resolved OnlineConfig and the
checkpoint's SHA-256) and executed by its engines (``sslbench.runner.ablate.execute``): each planned
run carries its resolved OnlineConfig (``config_model`` names the class the worker validates it with),
and :func:`run_task` is the worker's train function.
"""

from __future__ import annotations

import hashlib
from pathlib import Path
from typing import Any

from pydantic import Field

from sslbench.config import StrictModel, read_yaml_mapping, validate
from sslbench.errors import UserError
from sslbench.online.config import OnlineConfig
from sslbench.runner.recipe import Grid
from sslbench.runner.warmstart import PretrainSpec, check_spec, checkpoint_fingerprint, prepare_checkpoint as _prepare

TRAIN_FN = "sslbench.online.recipe:run_task"
CONFIG_MODEL = "sslbench.online.config:OnlineConfig"


class OnlineRecipe(StrictModel):
    description: str = ""
    pretrain: PretrainSpec
    online: dict[str, Any] = Field(default_factory=dict, description="partial OnlineConfig: defaults of every run")
    grid: Grid = Field(default_factory=Grid)


def load_online_recipe(path: str | Path) -> OnlineRecipe:
    """Read and validate an online recipe; every problem is a one-line :class:`UserError`."""
    from sslbench.runner.recipe import Axes, Block

    path = Path(path)
    data = read_yaml_mapping(path, "recipe", "a mapping with pretrain, online and grid")
    where = f"recipe {path}"
    grid = data.get("grid")
    if isinstance(grid, dict):  # entries of lists first, so a misspelt key there gets its nearest valid key
        for i, b in enumerate(grid.get("blocks") or []):
            validate(Block, b, where=f"{where} grid.blocks[{i}]")
        for part in ("include", "exclude"):
            for i, a in enumerate(grid.get(part) or []):
                validate(Axes, a, where=f"{where} grid.{part}[{i}]")
    recipe = validate(OnlineRecipe, data, where=where)
    if "init" in recipe.online:
        raise UserError(f"{where}: online.init is set from pretrain.checkpoint; remove it")
    check_spec(recipe.pretrain, where)
    base_config(recipe, where=where)
    for b in recipe.grid.blocks:
        base_config(recipe, where=f"{where} grid block {b.name!r}", block=b.name)
    from sslbench.runner.recipe import expand

    for p in expand(recipe):  # type: ignore[arg-type]  (expand reads only .grid)
        if "train_size" in p.values:
            raise UserError(f"{where}: grid axis train_size does not apply to online runs; remove it")
    return recipe


def recipe_hash(recipe: OnlineRecipe) -> str:
    import json

    text = json.dumps(recipe.model_dump(mode="json"), sort_keys=True)
    return hashlib.sha256(text.encode()).hexdigest()[:12]


def checkpoint_path(recipe: OnlineRecipe) -> Path:
    from sslbench.runner.warmstart import checkpoint_path as path_of

    return path_of(recipe.pretrain)


def base_config(recipe: OnlineRecipe, where: str = "recipe", device: str | None = None,
                block: str | None = None) -> OnlineConfig:
    """The defaults of the recipe's runs, or of one block's: a block's ``train:`` is a partial OnlineConfig
    merged over the recipe's ``online:`` (e.g. another learning rate)."""
    from sslbench.runner.recipe import block_train, deep_merge

    over = block_train(recipe, block) if block is not None else {}  # type: ignore[arg-type]
    if "init" in over:
        raise UserError(f"{where} grid block {block!r}: init is set from pretrain.checkpoint; remove it")
    data = dict(deep_merge(dict(recipe.online), over), init=str(checkpoint_path(recipe)))
    if device:
        data["device"] = device
    return validate(OnlineConfig, data, where=f"{where} online")


def apply_online_point(base: OnlineConfig, values: dict[str, Any]) -> OnlineConfig:
    """The OnlineConfig of one grid point, through the runner's own axis mapping (``apply_point``)."""
    from sslbench.runner.recipe import apply_point

    tc = apply_point(base.train_config(), values)
    data = base.model_dump()
    data.update(ssl=tc.ssl.model_dump(), seed=tc.seed)
    return validate(OnlineConfig, data, where="grid point")


def prepare_checkpoint(recipe: OnlineRecipe, progress: bool = True, log=print) -> str:
    """Make the warm-start checkpoint when missing (:func:`sslbench.runner.warmstart.prepare_checkpoint`)."""
    return _prepare(recipe.pretrain, progress=progress, log=log)


# ---------------------------------------------------------------- plan

def plan_online(recipe: OnlineRecipe, recipe_path: str | Path, runs_dir: str | Path, fingerprint: str | None,
                only: str | None = None, device: str | None = None):
    """Every run (``--only`` applied) as the runner's PlannedRun, seed-major, and within a seed the longest
    first (:func:`relative_cost`): a pool of workers then ends its last seed at about the same time on
    every worker, where the grid's order would leave a worker idle behind the last SSL run.

    Returns (runs, {run_id: OnlineConfig}, points in the grid)."""
    from sslbench.runner.only import parse_only
    from sslbench.runner.recipe import axes_of, block_train, expand, run_words
    from sslbench.runner.store import PlannedRun, run_id
    from sslbench.runner.worker import git_commit

    keep = parse_only(only)
    points = expand(recipe)  # type: ignore[arg-type]
    bases = {b: base_config(recipe, where=f"recipe {recipe_path}", device=device, block=b)
             for b in dict.fromkeys(p.block for p in points)}
    meta = {"recipe": str(recipe_path), "recipe_hash": recipe_hash(recipe), "dataset_fingerprint": fingerprint,
            "warm_start": str(checkpoint_path(recipe)), "git_commit": git_commit(), "kind": "online"}
    runs, specs = [], {}
    for point in points:
        cfg = apply_online_point(bases[point.block], point.values)
        axes = axes_of(cfg.train_config())
        axes.pop("train_size", None)
        if not keep(axes):
            continue
        rid = run_id(cfg.model_copy(update={"init": "warm-start"}), fingerprint or "pending")
        if rid in specs:
            continue
        specs[rid] = cfg
        prefix = f"{point.block}-" if block_train(recipe, point.block) else ""  # type: ignore[arg-type]
        name = f"online-{prefix}{run_words(point.values)}-{rid}"
        run_dir = Path(runs_dir) / name
        runs.append(PlannedRun(run_id=rid, name=name, block=point.block, axes=axes,
                               config=cfg.model_dump(mode="json"), run_dir=str(run_dir), meta=meta,
                               config_model=CONFIG_MODEL))
    seeds = sorted({r.axes["seed"] for r in runs})
    runs.sort(key=lambda r: (seeds.index(r.axes["seed"]), -relative_cost(specs[r.run_id])))
    return runs, specs, len(points)


def relative_cost(cfg: OnlineConfig) -> float:
    """A run's rough cost in simulated grasps, for ordering only: each attempt one grasp plus its training
    steps, an ON step about a grasp's time and an SSL step (two views, pseudo-labels) about twice that
    (at 64x64 on one core, 2026-12-24: ~0.07-0.12 s a grasp, ~0.10-0.15 s an ON step, ~0.19-0.27 s a FixMatch
    step; docs/learning.md, "The budget")."""
    step = 1.0 if cfg.ssl.variant == "on" else 2.0
    return cfg.bins * cfg.max_attempts_per_bin * (1.0 + step * cfg.train_steps_per_attempt)


def run_task(cfg: OnlineConfig, run_dir: str | Path, progress: bool = False) -> dict:
    """The worker's train function: one online run (``cfg`` already validated, threads and device set); the
    held-out baselines of ``evaluation.sim`` are cached beside the runs (``RUNS_DIR/.cache``), since every
    run of a grid is scored on the same bins."""
    from sslbench.online.loop import run_online

    return run_online(cfg, run_dir, progress=progress, cache_dir=Path(run_dir).parent / ".cache")
