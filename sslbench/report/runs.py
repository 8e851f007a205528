"""Find and read run directories; the cell key of a run; what a recipe expects.

A run directory holds ``config.json`` and ``result.json`` (and ``metrics.jsonl``, and ``run.json`` + ``DONE``
when the runner made it). A directory with ``config.json`` or ``run.json`` but no result is *incomplete*:
it is counted, not reported. A lock alone does not make a run (the online warm start keeps its
checkpoint under a lock too, ``runs/online-pretrain/``), since every run writes one of the two before training.
"""

from __future__ import annotations

import hashlib
import json
import math
import os
from collections import Counter
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from sslbench.errors import UserError
from sslbench.runner.store import EXECUTION_FIELDS

#: ``control``: an online run without training steps (the warm start acting alone on the run's bins)
METHOD_ORDER = ("control", "on", "fixmatch", "freematch", "flexmatch")
METHOD_SHORT = {"control": "WS", "on": "ON", "fixmatch": "FI", "flexmatch": "FL", "freematch": "FR"}
METHOD_NAME = {"control": "warm start, no training", "on": "ON", "fixmatch": "FixMatch", "flexmatch": "FlexMatch",
               "freematch": "FreeMatch"}
CONTROL = "control"


@dataclass(frozen=True, order=True)
class CellKey:
    """One cell of Table I (or one variant of Table II): everything but the seed."""

    method: str
    tau: float | None
    tau_lb: float | None
    soft: bool
    contextual: bool
    topk: int | None  # None = full
    train_size: int | None

    @property
    def variant(self) -> "CellKey":
        """The same cell without the top-k choice (a row of Table I)."""
        return CellKey(self.method, self.tau, self.tau_lb, self.soft, self.contextual, None, self.train_size)


def _round(x: Any) -> float | None:
    return None if x is None else round(float(x), 6)


def cell_key(ssl: dict, train_size: int | None) -> CellKey:
    """The cell of a run from its config's ``ssl`` section, normalised so equal settings compare equal.

    ON ignores every SSL option; FixMatch has no lower bound; FreeMatch's threshold is self-adaptive (no tau).
    """
    method = str(ssl.get("variant", "on"))
    tau, tau_lb = _round(ssl.get("tau", 0.95)), _round(ssl.get("tau_lb"))
    soft, contextual = bool(ssl.get("soft", False)), bool(ssl.get("contextual", False))
    topk = ssl.get("topk")
    topk = None if topk is None else int(topk)
    if method == "on":
        return CellKey("on", None, None, False, False, None, train_size)
    if method == "fixmatch":
        tau_lb = None
    if method == "freematch":
        tau = None
    return CellKey(method, tau, tau_lb, soft, contextual, topk, train_size)


def _finite(x: Any) -> float | None:
    try:
        v = float(x)
    except (TypeError, ValueError):
        return None
    return v if math.isfinite(v) else None


@dataclass
class Run:
    path: Path
    run_id: str
    kind: str  # "offline" (a training run, Table I) or "online" (Table II)
    key: CellKey
    seed: int
    status: str
    config: dict
    result: dict
    run_info: dict  # run.json, {} when absent
    metrics: list[dict] = field(default_factory=list)

    @property
    def eval_mse(self) -> float | None:
        return _finite(self.result.get("eval_mse"))

    @property
    def compute_time_s(self) -> float | None:
        return _finite(self.run_info.get("compute_time_s", self.result.get("wall_time_s")))

    @property
    def device(self) -> str | None:
        return self.run_info.get("device") or self.result.get("device") or self.config.get("device")


@dataclass
class RunSet:
    runs_dir: Path
    runs: list[Run]
    incomplete: list[Path]
    unreadable: list[str]  # "path: why"

    @property
    def offline(self) -> list[Run]:
        return [r for r in self.runs if r.kind == "offline"]

    @property
    def online(self) -> list[Run]:
        return [r for r in self.runs if r.kind == "online"]


def _read_json(path: Path) -> Any:
    return json.loads(path.read_text(encoding="utf-8"))


def read_metrics(path: Path) -> list[dict]:
    """The lines of a ``metrics.jsonl``; a torn last line (a run killed mid-write) is skipped."""
    if not path.is_file():
        return []
    rows = []
    for line in path.read_text(encoding="utf-8").splitlines():
        line = line.strip()
        if not line:
            continue
        try:
            row = json.loads(line)
        except json.JSONDecodeError:
            continue
        if isinstance(row, dict):
            rows.append(row)
    return rows


def _started_run(filenames: list[str]) -> bool:
    """A run's directory once it started: ``train`` writes config.json, the runner run.json first."""
    return "config.json" in filenames or "run.json" in filenames


def _load_run(path: Path) -> Run:
    config, result = _read_json(path / "config.json"), _read_json(path / "result.json")
    if not isinstance(config, dict) or not isinstance(result, dict):
        raise ValueError("config.json and result.json must hold JSON objects")
    info = _read_json(path / "run.json") if (path / "run.json").is_file() else {}
    ssl = config.get("ssl") or {}
    kind = "online" if result.get("kind") == "online" else "offline"
    train_size = config.get("train_size") if config.get("train_size") is not None else result.get("train_size")
    key = cell_key(ssl, None if kind == "online" or train_size is None else int(train_size))
    if kind == "online" and config.get("train_steps_per_attempt") == 0:  # the warm start acting alone
        key = CellKey(CONTROL, None, None, False, False, None, None)
    return Run(
        path=path,
        run_id=str(info.get("run_id") or path.name),
        kind=kind,
        key=key,
        seed=int(config.get("seed", 0)),
        status=str(result.get("status", "ok")),
        config=config,
        result=result,
        run_info=info if isinstance(info, dict) else {},
        metrics=read_metrics(path / "metrics.jsonl"),
    )


def load_runs(runs_dir: str | os.PathLike) -> RunSet:
    """Every run under ``runs_dir`` (searched recursively); raises UserError when there is none."""
    root = Path(runs_dir)
    if not root.exists():
        raise UserError(f"runs directory {str(root)!r} does not exist")
    if not root.is_dir():
        raise UserError(f"{str(root)!r} is not a directory")
    runs, incomplete, unreadable = [], [], []
    for dirpath, dirnames, filenames in os.walk(root):
        dirnames[:] = sorted(d for d in dirnames if not d.startswith("."))
        here = Path(dirpath)
        if "result.json" in filenames and "config.json" in filenames:
            dirnames[:] = []
            try:
                runs.append(_load_run(here))
            except (ValueError, TypeError, KeyError, OSError) as exc:
                unreadable.append(f"{here}: {str(exc).splitlines()[0] if str(exc) else type(exc).__name__}")
        elif here != root and _started_run(filenames):
            dirnames[:] = []
            incomplete.append(here)
    if not runs:
        extra = f" ({len(incomplete)} incomplete, {len(unreadable)} unreadable)" if incomplete or unreadable else ""
        raise UserError(f"no finished runs in {str(root)!r}: expected directories with result.json and config.json{extra}")
    runs.sort(key=lambda r: (r.kind, sort_key(r.key), r.seed, str(r.path)))
    return RunSet(root, runs, incomplete, unreadable)


# What may differ between the runs of one cell: the seed, where or how fast a run ran (the fields the run id
# leaves out, ``EXECUTION_FIELDS``: the dataset's path among them) and the path of its warm start (a run
# directory made in another checkout is the same run; the recipe hash and the dataset fingerprint, by which
# the report groups runs first, say whether the contents are the same).
_PER_RUN = frozenset({"seed", "device", "init", *EXECUTION_FIELDS})
_IN_KEY = frozenset({"variant", "tau", "tau_lb", "soft", "contextual", "topk"})


def _setting(run: Run) -> dict[str, Any]:
    """A run's config flattened to dotted keys, less what may differ within a cell and what its key holds."""
    out: dict[str, Any] = {}

    def walk(obj: dict, prefix: str) -> None:
        for k, v in obj.items():
            if isinstance(v, dict):
                walk(v, f"{prefix}{k}.")
            else:
                out[f"{prefix}{k}"] = v

    config = {k: v for k, v in run.config.items() if k not in _PER_RUN and k != "ssl" and k != "train_size"}
    walk(config, "")
    if run.key.method != "on":  # ON ignores every SSL option
        walk({k: v for k, v in (run.config.get("ssl") or {}).items() if k not in _IN_KEY}, "ssl.")
    return out


def refuse_mixed_settings(runs: list[Run], root: Path) -> None:
    """One cell of a table is one setting over seeds: runs of one recipe and dataset (one group of the report)
    whose configs differ in more than the cell's key (two grid blocks that differ only in ``train:``, say)
    would be averaged as seeds of one cell, so the report refuses them, naming a key they differ in."""
    first: dict[tuple[str, CellKey], tuple[Run, dict]] = {}
    for run in runs:
        setting = _setting(run)
        seen = first.setdefault((run.kind, run.key), (run, setting))
        if seen[0] is run:
            continue
        other, other_setting = seen
        differ = sorted(k for k in set(setting) | set(other_setting) if setting.get(k) != other_setting.get(k))
        if differ:
            k = differ[0]
            more = f" (and {len(differ) - 1} more)" if len(differ) > 1 else ""
            raise UserError(
                f"runs under {str(root)!r} mix settings in one cell: {other.path.relative_to(root)} and "
                f"{run.path.relative_to(root)} differ in {k}{more} ({other_setting.get(k)!r} vs {setting.get(k)!r}); "
                "report each setting's runs from a directory of their own")


def sort_key(key: CellKey) -> tuple:
    """Paper order: ON, FixMatch, FreeMatch, FlexMatch; tau_lb high to low; S/C as N N, Y N, N Y, Y Y."""
    m = METHOD_ORDER.index(key.method) if key.method in METHOD_ORDER else len(METHOD_ORDER)
    return (
        m, key.method, -(key.tau or 0.0), -(key.tau_lb if key.tau_lb is not None else -1.0),
        key.contextual, key.soft, key.train_size or 0, key.topk is None, key.topk or 0,
    )



# ----------------------------------------------------------------------------------------------- recipes


@dataclass
class RecipeInfo:
    path: str
    sha256: str
    source: str  # "runner" (expanded by sslbench.runner.recipe) or "yaml (not a grid recipe: why)" (plain YAML)
    seeds: int | None  # seeds per cell the recipe names
    expected: dict[CellKey, int] | None  # seeds per cell, when the runner could expand the recipe
    expected_online: dict[CellKey, int] | None = None
    runner_hash: str | None = None  # the runner's hash of the validated recipe (what run.json records)


def _find_seeds(obj: Any) -> int | None:
    """The number of seeds a plain-YAML recipe names per cell (a ``seed``/``seeds`` list, or ``seeds: N``).

    Its ``grid`` is read first, and a ``pretrain`` section not at all: the seeds there are the warm start's
    (``pretrain.select.seeds``: the candidates it is chosen among), not the cells'."""
    if isinstance(obj, dict):
        obj = {k: v for k, v in obj.items() if k != "pretrain"}
        if "grid" in obj:
            obj = {"grid": obj.pop("grid"), **obj}
        for k, v in obj.items():
            if k in ("seed", "seeds"):
                if isinstance(v, list) and v:
                    return len(v)
                if isinstance(v, dict) and isinstance(v.get("values"), list):
                    return len(v["values"])
                if k == "seeds" and isinstance(v, int) and not isinstance(v, bool) and v > 0:
                    return v
        for v in obj.values():
            n = _find_seeds(v)
            if n:
                return n
    elif isinstance(obj, list):
        for v in obj:
            n = _find_seeds(v)
            if n:
                return n
    return None


def _expand_with_runner(path: Path) -> tuple[list[dict], str]:
    """The resolved configs of a grid recipe's runs and the runner's recipe hash (``sslbench.runner.recipe``);
    a UserError for a recipe that is not a grid recipe."""
    from sslbench.runner import recipe as mod  # noqa: PLC0415

    recipe = mod.load_recipe(path)
    base = mod.base_config(recipe)
    configs = [mod.apply_point(base, p.values) for p in mod.expand(recipe)]
    full = mod.split_train_size(recipe, configs) if configs else None
    dumps = []
    for c in configs:
        d = c.model_dump(mode="json")
        if d.get("train_size") is None:
            d["train_size"] = full  # a run without train_size trains on the whole train split
        dumps.append(d)
    return dumps, mod.recipe_hash(recipe)


def read_recipe(path: str | os.PathLike) -> RecipeInfo:
    """Hash a recipe and find how many seeds it asks per cell (per cell exactly when the runner can expand it)."""
    import yaml  # noqa: PLC0415

    p = Path(path)
    if not p.is_file():
        raise UserError(f"recipe {str(p)!r} does not exist")
    raw = p.read_bytes()
    try:
        data = yaml.safe_load(raw)
    except yaml.YAMLError as exc:
        raise UserError(f"recipe {str(p)!r} is not valid YAML: {str(exc).splitlines()[0]}") from None
    sha = hashlib.sha256(raw).hexdigest()
    try:
        configs, rhash = _expand_with_runner(p)
    except UserError as exc:  # not a grid recipe (an online recipe, say): still its hash and seeds
        return RecipeInfo(str(p), sha, f"yaml (not a grid recipe: {exc})", _find_seeds(data), None)
    offline: dict[CellKey, set] = {}
    online: dict[CellKey, set] = {}
    for cfg in configs:
        is_online = "online" in cfg or str(cfg.get("kind", "")) == "online"
        key = cell_key(cfg.get("ssl") or {}, None if is_online or cfg.get("train_size") is None else int(cfg["train_size"]))
        (online if is_online else offline).setdefault(key, set()).add(cfg.get("seed", 0))
    seeds = Counter(len(s) for s in [*offline.values(), *online.values()]).most_common(1)
    return RecipeInfo(
        str(p), sha, "runner", seeds[0][0] if seeds else None,
        {k: len(s) for k, s in offline.items()}, {k: len(s) for k, s in online.items()}, rhash,
    )


def expected_seeds(runs: list[Run], recipe: RecipeInfo | None, online: bool = False) -> tuple[dict[CellKey, int], str]:
    """Seeds expected per cell and a sentence saying where that number comes from."""
    observed: dict[CellKey, set] = {}
    for r in runs:
        observed.setdefault(r.key, set()).add(r.seed)
    per_cell = recipe.expected_online if (recipe and online) else (recipe.expected if recipe else None)
    if per_cell:
        out = dict(per_cell)
        for k, s in observed.items():
            out.setdefault(k, len(s))
        return out, f"expanded from the recipe {recipe.path}"
    if recipe and recipe.seeds:
        return {k: max(recipe.seeds, len(s)) for k, s in observed.items()}, (
            f"{recipe.seeds} seeds per cell named by the recipe (cells: those found)")
    most = max((len(s) for s in observed.values()), default=0)
    return {k: most for k in observed}, f"no recipe given: the most seeds any cell has ({most})"
