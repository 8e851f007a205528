"""Recipes: a typed YAML schema for a dataset, training defaults and a grid of runs.

A recipe has three parts::

    dataset:   # where the data is, its split, and how to collect it when it is missing
      path: datasets/quick          # relative paths are taken from the current directory
      eval_size: 40
      collect: {attempts: 300, policy: heuristic, resolution: 32}   # sslbench.sim.CollectConfig
    train:     # a partial TrainConfig: the defaults of every run
      epochs: 3
      network: {widths: [8, 16]}
    grid:
      axes: {seed: [0, 1, 2], train_size: [500]}    # shared by every block, a block overrides
      blocks:
        - {name: on, axes: {variant: ["on"], train_size: [500, 3000]}}
        - {name: fixmatch, axes: {variant: [fixmatch], tau: [0.95], topk: [full]}}
      exclude: [{variant: [freematch], tau_lb: [0.5]}]  # drop points matching every key given

Each block is the cartesian product of its axes; ``include`` adds further products, ``exclude``
removes matching points (in a block or for the whole grid). Axes map onto :class:`TrainConfig`:
variant, tau, tau_lb, soft, contextual, topk ('full' -> None) go to ``ssl``; seed and train_size
to the top level.
"""

from __future__ import annotations

import difflib
import hashlib
import itertools
import json
from pathlib import Path
from typing import Any, Literal

from pydantic import Field, ValidationError, field_validator

from sslbench.config import StrictModel, _fields_at, read_yaml_mapping, validate
from sslbench.errors import UserError
from sslbench.runner.warmstart import PretrainSpec
from sslbench.train.config import TrainConfig

#: The grid axes in the order they appear in run names and plans.
AXES = ("variant", "tau", "tau_lb", "soft", "contextual", "topk", "train_size", "seed")

Variant = Literal["on", "fixmatch", "flexmatch", "freematch"]
TopK = int | Literal["full"]


def _as_list(value: Any) -> Any:
    return value if isinstance(value, list) else [value]


class Axes(StrictModel):
    """Values of each axis (a single value is a list of one). An axis left out is not varied."""

    variant: list[Variant] | None = None
    tau: list[float] | None = None
    tau_lb: list[float | None] | None = None
    soft: list[bool] | None = None
    contextual: list[bool] | None = None
    topk: list[TopK] | None = None
    train_size: list[int] | None = None
    seed: list[int] | None = None

    @field_validator("*", mode="before")
    @classmethod
    def _listify(cls, value: Any, info) -> Any:
        if value is None:
            return None
        values = _as_list(value)
        if info.field_name == "variant":
            # YAML 1.1 reads a bare `on` as true: accept it as the variant "on".
            values = ["on" if v is True else v for v in values]
        return values

    def given(self) -> dict[str, list]:
        return {k: v for k, v in self.model_dump().items() if v is not None}


class Block(StrictModel):
    """A named product of axes (on top of the grid's shared axes), optionally with training settings of its
    own (``train``: a partial TrainConfig merged over the recipe's ``train``, e.g. another learning rate or
    ``init``); a block with its own settings names its runs ``<block>-...``."""

    name: str
    axes: Axes = Field(default_factory=Axes)
    train: dict[str, Any] = Field(default_factory=dict, description="partial TrainConfig over the recipe's train")
    exclude: list[Axes] = Field(default_factory=list, description="points of this block to drop")


class Grid(StrictModel):
    axes: Axes = Field(default_factory=Axes, description="shared by every block; a block overrides an axis")
    blocks: list[Block] = Field(default_factory=list, description="named products; none = one block of the axes")
    include: list[Axes] = Field(default_factory=list, description="further products, block name 'include'")
    exclude: list[Axes] = Field(default_factory=list, description="points to drop from every block")


class DatasetSpec(StrictModel):
    path: str = Field(..., description="dataset store; relative to the current directory")
    train_size: int | None = Field(None, ge=1, description="train split size; default: the grid's largest train_size")
    eval_size: int = Field(..., ge=1)
    val_size: int = Field(0, ge=0, description="a validation split carved from the training side (0: none); runs "
                          "then log val_mse per epoch (set train.evaluation.val_split: val)")
    split_seed: int = 0
    negatives_per_image: int = Field(4, ge=0)
    collect: dict[str, Any] | None = Field(None, description="sslbench.sim.CollectConfig used when the path is missing")


class Recipe(StrictModel):
    description: str = ""
    pretrain: PretrainSpec | None = Field(None, description="a warm start made when missing (sslbench.runner.warmstart): "
                                          "dataset.collect.policy model:CHECKPOINT and train.init CHECKPOINT use it")
    dataset: DatasetSpec
    train: dict[str, Any] = Field(default_factory=dict, description="partial TrainConfig: defaults of every run")
    grid: Grid = Field(default_factory=Grid)


class Point(StrictModel):
    """One grid point: the block it came from and a value for each axis it sets."""

    block: str
    values: dict[str, Any]


def load_recipe(path: str | Path) -> Recipe:
    """Read and validate a recipe file; every problem is a one-line :class:`UserError`."""
    path = Path(path)
    data = read_yaml_mapping(path, "recipe", "a mapping with dataset, train and grid")
    recipe = _validate_recipe(data, where=f"recipe {path}")
    if recipe.dataset.collect is not None:  # what prepare_dataset collects with: its typos fail now, not mid-run
        from sslbench.sim.collect import CollectConfig

        validate(CollectConfig, {"out": recipe.dataset.path, **recipe.dataset.collect},
                 where=f"recipe {path} dataset.collect")
    if "data" in recipe.train:
        raise UserError(f"recipe {path}: train.data is set from dataset.path; remove it")
    base_config(recipe, where=f"recipe {path}")  # unknown train keys fail now, not mid-grid
    for b in recipe.grid.blocks:
        if "data" in b.train:
            raise UserError(f"recipe {path}: grid block {b.name!r}: train.data is set from dataset.path; remove it")
        block_config(recipe, b.name, where=f"recipe {path} grid block {b.name!r}")
    if recipe.pretrain is not None:
        from sslbench.runner.warmstart import check_spec

        check_spec(recipe.pretrain, f"recipe {path}")
    return recipe


def _validate_recipe(data: Any, where: str) -> Recipe:
    """Like :func:`sslbench.config.validate`, but also names the nearest key inside lists of blocks."""
    try:
        return Recipe.model_validate(data)
    except ValidationError as exc:
        err = exc.errors()[0]
        loc = tuple(err.get("loc", ()))
        if err.get("type") == "extra_forbidden" and any(isinstance(p, int) for p in loc):
            near = difflib.get_close_matches(str(loc[-1]), _fields_at(Recipe, loc), n=1, cutoff=0.5)
            key = ".".join(map(str, loc))
            hint = f"; did you mean {'.'.join([*map(str, loc[:-1]), near[0]])!r}?" if near else ""
            raise UserError(f"{where}: unknown key {key!r}{hint}") from None
        return validate(Recipe, data, where=where)


def recipe_hash(recipe: Recipe) -> str:
    """A short hash of the validated recipe (its meaning, not its formatting)."""
    text = json.dumps(recipe.model_dump(mode="json"), sort_keys=True)
    return hashlib.sha256(text.encode()).hexdigest()[:12]


def _data_path(recipe: Recipe, where: str) -> str:
    """The recipe's dataset path, absolute (``~`` expanded; an unknown ``~user`` is a one-line error)."""
    try:
        return str(Path(recipe.dataset.path).expanduser().absolute())
    except RuntimeError as exc:  # Path.expanduser: no such user's home
        raise UserError(f"{where}: dataset.path {recipe.dataset.path!r}: {exc}") from None


def base_config(recipe: Recipe, where: str = "recipe") -> TrainConfig:
    data = dict(recipe.train, data=_data_path(recipe, where))
    return validate(TrainConfig, data, where=f"{where} train")


def deep_merge(base: dict, over: dict) -> dict:
    """``base`` with ``over``'s keys set, nested mappings merged key by key."""
    out = dict(base)
    for k, v in over.items():
        out[k] = deep_merge(out[k], v) if isinstance(v, dict) and isinstance(out.get(k), dict) else v
    return out


def block_train(recipe: Recipe, block: str) -> dict:
    """The training settings a block adds over the recipe's (empty for most blocks)."""
    return next((b.train for b in recipe.grid.blocks if b.name == block), {})


def block_config(recipe: Recipe, block: str, where: str = "recipe") -> TrainConfig:
    """The defaults of a block's runs: the recipe's train with the block's own settings merged over it."""
    data = deep_merge(dict(recipe.train), block_train(recipe, block))
    data["data"] = _data_path(recipe, where)
    return validate(TrainConfig, data, where=f"{where} train")


def _matches(values: dict[str, Any], rule: Axes) -> bool:
    return all(values.get(k, _MISSING) in allowed for k, allowed in rule.given().items())


_MISSING = object()


def expand(recipe: Recipe) -> list[Point]:
    """The grid's points, without duplicates, in recipe order."""
    grid = recipe.grid
    blocks = list(grid.blocks) or [Block(name="grid")]
    products = [(b.name, {**grid.axes.given(), **b.axes.given()}, b.exclude, b.train) for b in blocks]
    products += [("include", {**grid.axes.given(), **inc.given()}, [], {}) for inc in grid.include]
    points: list[Point] = []
    seen: set[str] = set()
    for name, axes, block_exclude, train in products:
        keys = [k for k in AXES if k in axes]
        for combo in itertools.product(*(axes[k] for k in keys)):
            values = dict(zip(keys, combo))
            if any(_matches(values, rule) for rule in [*block_exclude, *grid.exclude]):
                continue
            key = json.dumps([values, train] if train else values, sort_keys=True)
            if key not in seen:
                seen.add(key)
                points.append(Point(block=name, values=values))
    return points


def apply_point(base: TrainConfig, values: dict[str, Any]) -> TrainConfig:
    """The TrainConfig of one point: the recipe's defaults with the point's axes set."""
    data = base.model_dump()
    ssl = data["ssl"]
    for key in ("variant", "tau", "tau_lb", "soft", "contextual"):
        if key in values:
            ssl[key] = values[key]
    if "topk" in values:
        ssl["topk"] = None if values["topk"] == "full" else values["topk"]
    for key in ("seed", "train_size"):
        if key in values:
            data[key] = values[key]
    return validate(TrainConfig, data, where=f"grid point {describe_values(values)}")


def axes_of(cfg: TrainConfig) -> dict[str, Any]:
    """Every axis' value in a resolved config (what run.json records)."""
    s = cfg.ssl
    return {
        "variant": s.variant, "tau": s.tau, "tau_lb": s.tau_lb, "soft": s.soft, "contextual": s.contextual,
        "topk": "full" if s.topk is None else s.topk, "train_size": cfg.train_size, "seed": cfg.seed,
    }


def describe_values(values: dict[str, Any]) -> str:
    return ",".join(f"{k}={_fmt(v)}" for k, v in values.items())


def _fmt(v: Any) -> str:
    if isinstance(v, bool):
        return "yes" if v else "no"
    return "none" if v is None else str(v)


def run_words(values: dict[str, Any]) -> str:
    """The run directory's readable part: variant, options and seed in words."""
    words = []
    for key in AXES:
        if key not in values:
            continue
        v = values[key]
        if key == "variant":
            words.append(str(v))
        elif key == "tau":
            words.append(f"tau{v:g}")
        elif key == "tau_lb":
            words.append("nolb" if v is None else f"lb{v:g}")
        elif key == "soft":
            words.append("soft" if v else "hard")
        elif key == "contextual":
            words.append("ctx" if v else "global")
        elif key == "topk":
            words.append("full" if v == "full" else f"top{v}")
        elif key == "train_size":
            words.append(f"n{v}")
        elif key == "seed":
            words.append(f"seed{v}")
    return "-".join(words) or "run"


def split_train_size(recipe: Recipe, configs: list[TrainConfig]) -> int:
    """The train split's size: given, or the largest train_size any run asks for."""
    if recipe.dataset.train_size is not None:
        return recipe.dataset.train_size
    sizes = [c.train_size for c in configs if c.train_size is not None]
    if not sizes:
        raise UserError("recipe: set dataset.train_size or a train_size axis (the train split's size)")
    return max(sizes)
