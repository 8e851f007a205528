"""``sslbench study``: a learning study, from nothing to one report row per setting.

A study recipe (``recipes/learning.yaml``) names datasets (collected when missing, split as given), the
evaluation every setting gets, and a list of settings; each setting is either a dense pretraining
(``pretrain:``, a partial :class:`~sslbench.train.pretrain.PretrainConfig`) or a training run
(``train:``, a partial :class:`~sslbench.train.config.TrainConfig`), run for each of its seeds::

    datasets:
      offline64: {path: datasets/learning/offline64, collect: {attempts: 900, scene_set: offline, ...}}
      online64: {path: ..., collect: {...}, split: {train: 2000, val: 100, eval: 250, negatives: 8}}
    evaluation:                  # what every setting is scored on
      data: online64             # its eval split: eval MSEs with constants, dense ground truth
      sim: {attempts: 200}       # closed loop (sslbench.sim.evaluate.SimEvalConfig), heuristic and random beside
    settings:
      - {name: warm-start, pretrain: {data: offline64, epochs: 20, network: {...}}}
      - {name: on-warm-n1000, seeds: [0, 1], train: {data: online64, init: warm-start, train_size: 1000}}

A training setting's ``init`` may name a pretraining setting of the study (its checkpoint, seed 0) or be a
checkpoint path. A study may have a warm start of its own (``pretrain:``, the
:class:`~sslbench.runner.warmstart.PretrainSpec` of the Table I and online recipes, made first when missing),
so that a study shares one warm start with those recipes; a ``checkpoint:`` setting evaluates a checkpoint as
it is (e.g. that warm start).
Every run goes to ``RUNS/<setting>/seed<k>/`` (a pretraining's ``checkpoint.pt`` and ``evaluation.json``;
a training run's usual run directory), so a rerun skips what is done and resumes the rest. The report
(:func:`study_rows`) is one row per setting: every figure as a mean with its 95% interval over the
seeds (t-interval; a single seed gives the value alone), beside its baseline (the constant predictor, the
heuristic and random policies on the same bins).
"""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any, Literal

from pydantic import Field, model_validator

from sslbench.config import StrictModel, read_yaml_mapping, validate
from sslbench.errors import UserError
from sslbench.runner.warmstart import PretrainSpec
from sslbench.sim.evaluate import SimEvalConfig


class SplitSpec(StrictModel):
    """``sslbench dataset split``'s settings."""

    train: int = Field(..., ge=1)
    eval: int = Field(0, ge=0)
    val: int = Field(0, ge=0)
    negatives: int = Field(8, ge=0)
    seed: int = 0
    by: Literal["episode", "attempt"] = "episode"


class SyntheticSpec(StrictModel):
    """``sslbench dataset synthetic``'s settings: box scenes whose reward is a known function of the state."""

    episodes: int = Field(..., ge=1)
    attempts: int = Field(10, ge=1, description="attempts per episode")
    resolution: int = Field(32, ge=8, le=512)
    seed: int = 0
    with_gt: bool = True


class DatasetEntry(StrictModel):
    path: str
    collect: dict[str, Any] | None = Field(None, description="sslbench.sim.CollectConfig (without out) when missing; "
                                           "policy model:@SETTING collects with a pretraining setting's checkpoint")
    synthetic: SyntheticSpec | None = Field(None, description="make it with the synthetic generator instead")
    split: SplitSpec | None = None


class StudyEvaluation(StrictModel):
    data: str = Field(..., description="the dataset whose eval split every setting is scored on")
    sim: SimEvalConfig | None = None


class Setting(StrictModel):
    name: str
    note: str = ""
    seeds: list[int] = Field(default_factory=lambda: [0], min_length=1)
    evaluation: StudyEvaluation | None = Field(None, description="this setting's own evaluation (e.g. on synthetic "
                                               "data, or at another resolution); default: the study's")
    pretrain: dict[str, Any] | None = None
    train: dict[str, Any] | None = None
    checkpoint: str | None = Field(None, description="evaluate this checkpoint as it is (no training)")

    @model_validator(mode="after")
    def _one_kind(self) -> "Setting":
        if sum(x is not None for x in (self.pretrain, self.train, self.checkpoint)) != 1:
            raise ValueError(f"setting {self.name!r} needs exactly one of pretrain:, train: or checkpoint:")
        return self

    @property
    def kind(self) -> Literal["pretrain", "train", "checkpoint"]:
        if self.checkpoint is not None:
            return "checkpoint"
        return "pretrain" if self.pretrain is not None else "train"


class Study(StrictModel):
    description: str = ""
    pretrain: PretrainSpec | None = Field(None, description="a warm start made first when missing (as in the Table I "
                                          "and online recipes); settings name it by its checkpoint path")
    datasets: dict[str, DatasetEntry]
    evaluation: StudyEvaluation
    settings: list[Setting]


def load_study(path: str | Path) -> Study:
    """Read and check a study recipe: unknown keys, datasets and settings that do not resolve are one line."""
    path = Path(path)
    study = validate(Study, read_yaml_mapping(path, "study", "a mapping with datasets, evaluation and settings"),
                     where=f"study {path}")
    names = [s.name for s in study.settings]
    dup = sorted({n for n in names if names.count(n) > 1})
    if dup:
        raise UserError(f"study {path}: setting names must be unique; repeated: {', '.join(dup)}")
    for name, entry in study.datasets.items():
        if entry.collect is not None:  # what prepare_dataset collects with (model:@SETTING passes as a model policy)
            from sslbench.sim.collect import CollectConfig

            validate(CollectConfig, {"out": entry.path, **entry.collect}, where=f"study {path} datasets.{name}.collect")
    for ev in [study.evaluation, *(x.evaluation for x in study.settings if x.evaluation is not None)]:
        if ev.data not in study.datasets:
            raise UserError(f"study {path}: evaluation data {ev.data!r} is not one of datasets")
    if study.pretrain is not None:
        from sslbench.runner.warmstart import check_spec

        check_spec(study.pretrain, f"study {path}")
    pretrains = {s.name for s in study.settings if s.kind == "pretrain"}
    for s in study.settings:
        if s.kind == "checkpoint":
            continue
        spec = s.pretrain if s.kind == "pretrain" else s.train
        if spec.get("data") not in study.datasets:
            raise UserError(f"study {path}: setting {s.name!r}: data {spec.get('data')!r} is not one of datasets")
        split = study.datasets[spec["data"]].split
        if s.kind == "train" and split is not None and split.eval == 0:
            raise UserError(f"study {path}: setting {s.name!r} trains on {spec['data']!r}, whose split has no eval "
                            "attempts (a training run scores itself on its data's eval split); give it split.eval > 0")
        init = spec.get("init") if s.kind == "train" else None
        if init is not None and init not in pretrains and not _is_path(init):
            raise UserError(f"study {path}: setting {s.name!r}: init {init!r} is not a pretrain setting "
                            "(or a checkpoint path ending in .pt)")
        config_of(study, s, s.seeds[0], Path("runs"))  # every typo now, not an hour in
    return study


def _is_path(init: str) -> bool:
    """A training setting's ``init`` that is a checkpoint path rather than a pretraining setting's name."""
    return init.endswith(".pt")


def dataset_path(study: Study, name: str) -> Path:
    return Path(study.datasets[name].path).expanduser().absolute()


def run_dir(runs: Path, setting: str, seed: int) -> Path:
    return runs / setting / f"seed{seed}"


def config_of(study: Study, s: Setting, seed: int, runs: Path):
    """The resolved PretrainConfig or TrainConfig of setting ``s`` for ``seed``."""
    from sslbench.train.config import TrainConfig
    from sslbench.train.pretrain import PretrainConfig

    where = f"study setting {s.name!r}"
    if s.kind == "pretrain":
        data = {**s.pretrain, "data": str(dataset_path(study, s.pretrain["data"])),
                "out": str(run_dir(runs, s.name, seed) / "checkpoint.pt"), "seed": seed}
        return validate(PretrainConfig, data, where=where)
    data = {**s.train, "data": str(dataset_path(study, s.train["data"])), "seed": seed}
    init = s.train.get("init")
    if init is not None:
        data["init"] = (str(Path(init).expanduser().absolute()) if _is_path(init) and init not in _pretrains(study)
                        else str(run_dir(runs, init, 0) / "checkpoint.pt"))
    ev = dict(data.get("evaluation") or {})
    ev.setdefault("val_split", None)
    data["evaluation"] = ev
    return validate(TrainConfig, data, where=where)


def _pretrains(study: Study) -> set[str]:
    return {s.name for s in study.settings if s.kind == "pretrain"}


def collect_settings(study: Study, name: str, runs: Path) -> dict:
    """The dataset's collect settings with ``policy: model:@SETTING`` resolved to that setting's checkpoint
    (seed 0): data collected by a warm start of the study, as the paper collects its evaluation data."""
    c = dict(study.datasets[name].collect or {})
    policy = str(c.get("policy", ""))
    if policy.startswith("model:@"):
        c["policy"] = "model:" + str(run_dir(runs, policy[len("model:@"):], 0) / "checkpoint.pt")
    return c


def dataset_needs(study: Study, name: str) -> str | None:
    """The pretraining setting whose checkpoint collects dataset ``name`` (``model:@SETTING``), if any."""
    policy = str((study.datasets[name].collect or {}).get("policy", ""))
    return policy[len("model:@"):] if policy.startswith("model:@") else None


def prepare_dataset(study: Study, name: str, runs: Path, progress: bool = True, log=print) -> None:
    """Collect dataset ``name`` when missing (resumable) and split it when it asks for a split."""
    import importlib

    from sslbench.dataset import DatasetStore, make_split

    sim = importlib.import_module("sslbench.sim.collect")
    entry, path = study.datasets[name], dataset_path(study, name)
    store = DatasetStore.open(path) if path.exists() else None
    if store is None and entry.synthetic is not None:
        from sslbench.dataset import make_synthetic_dataset

        sy = entry.synthetic
        log(f"dataset {name}: {sy.episodes} synthetic episodes into {path}")
        make_synthetic_dataset(path, sy.episodes, sy.attempts, sy.resolution, sy.seed, with_gt=sy.with_gt)
        store = DatasetStore.open(path)
    elif store is None or (entry.collect is not None and store.get_attr("sslbench.study.collected") is None):
        if entry.collect is None:
            raise UserError(f"study dataset {name}: {path} does not exist and has no collect settings")
        cfg = validate(sim.CollectConfig, {"out": str(path), **collect_settings(study, name, runs)},
                       where=f"study dataset {name} collect")
        log(f"dataset {name}: collecting {cfg.attempts} attempts into {path}")
        sim.collect(cfg, progress=progress)
        DatasetStore.open(path, mode="a").set_attr("sslbench.study.collected", True)
        store = DatasetStore.open(path)
    split = entry.split.model_dump() if entry.split is not None else None
    if split is not None and store.get_attr("sslbench.study.split") != split:
        sp = entry.split
        make_split(path, train=sp.train, eval=sp.eval, val=sp.val, negatives_per_image=sp.negatives, seed=sp.seed,
                   by=sp.by)
        DatasetStore.open(path, mode="a").set_attr("sslbench.study.split", split)


def evaluation_of(study: Study, s: Setting) -> StudyEvaluation:
    return s.evaluation if s.evaluation is not None else study.evaluation


def _needs(study: Study, s: Setting) -> set[str]:
    """The settings that must be done (seed 0) before ``s`` runs: its init, and whatever collects its data."""
    out = {d for d in (dataset_needs(study, evaluation_of(study, s).data),) if d}
    if s.kind == "checkpoint":
        return out
    spec = s.pretrain if s.kind == "pretrain" else s.train
    out |= {d for d in (dataset_needs(study, spec["data"]),) if d}
    if s.kind == "train" and spec.get("init") in _pretrains(study):
        out.add(spec["init"])
    return out


def run_study(study: Study, runs: str | Path, only: str | None = None, workers: int = 1, progress: bool = True,
              log=print) -> None:
    """Every setting x seed not done yet, in waves: a wave is what the finished settings allow (a training
    setting after its ``init``, a setting after the setting that collects its data); the datasets a wave
    reads are made first, then its items run ``workers`` at a time (one process each, one torch thread)."""
    runs = Path(runs)
    todo = [(s, seed) for s in study.settings if only is None or s.name == only for seed in s.seeds
            if not (run_dir(runs, s.name, seed) / "evaluation.json").is_file()]
    _check_devices(study, todo, runs)
    if todo and study.pretrain is not None:
        from sslbench.runner.warmstart import prepare_checkpoint

        prepare_checkpoint(study.pretrain, progress=progress, log=log)

    def done(name: str) -> bool:
        return (run_dir(runs, name, 0) / "evaluation.json").is_file()

    while todo:
        wave = [(s, seed) for s, seed in todo if all(done(n) for n in _needs(study, s))]
        if not wave:
            names = sorted({n for s, _ in todo for n in _needs(study, s) if not done(n)})
            raise UserError(f"study: settings {', '.join(names)} must be run first (try without --only)")
        for name in dict.fromkeys(d for s, _ in wave for d in (evaluation_of(study, s).data,
                                                                (s.pretrain or s.train or {}).get("data")) if d):
            prepare_dataset(study, name, runs, progress, log)
        for s, seed in wave:
            log(f"{s.name} seed {seed}")
        if workers <= 1 or len(wave) == 1:
            for s, seed in wave:
                run_setting(study, s, seed, runs, progress)
        else:
            errors = _run_in_processes(study, wave, runs, workers)
            failed = [(item, e) for item, e in zip(wave, errors) if e is not None]
            for (s, seed), e in failed[1:]:
                log(f"{s.name} seed {seed} failed too: {e}")
            if failed:
                raise failed[0][1]
        todo = [item for item in todo if item not in wave]


def _check_devices(study: Study, todo: list[tuple[Setting, int]], runs: Path) -> None:
    """Refuse a device this machine cannot train on before anything is collected or a run folder is made."""
    from sslbench.train.loop import resolve_device

    for s, seed in todo:
        if s.kind == "checkpoint":
            continue
        try:
            resolve_device(config_of(study, s, seed, runs).device)
        except UserError as exc:
            raise UserError(f"study setting {s.name!r}: {exc}") from None


def _run_in_processes(study: Study, wave: list[tuple[Setting, int]], runs: Path, workers: int) -> list:
    """Run ``wave``'s items ``workers`` at a time, each in a fresh spawned process
    (:class:`~sslbench.runner.processes.UnitProcesses`); returns each item's exception (None when it
    succeeded), in wave order. A failing item lets the others finish. On Ctrl-C (or any exception here) the
    processes in flight are stopped and no other is started."""
    import multiprocessing

    from sslbench.runner.engines import worker_init
    from sslbench.runner.processes import ProcessFailed, UnitProcesses

    units = UnitProcesses(multiprocessing.get_context("spawn"), workers, initializer=worker_init, name="sslbench-study")
    study_json = study.model_dump_json()
    for index, (s, seed) in enumerate(wave):
        units.submit(index, _setting_process, study_json, s.name, seed, str(runs))
    errors: list[BaseException | None] = [None] * len(wave)
    try:
        while units.running() or units.queued():
            for index, _, error in units.wait():
                s, seed = wave[index]
                if isinstance(error, ProcessFailed):
                    error = RuntimeError(f"study: {s.name} seed {seed}: {error}")
                errors[index] = error
    except BaseException:
        units.stop()
        raise
    return errors


def _setting_process(study_json: str, name: str, seed: int, runs: str) -> None:
    """One setting in its own process (one torch thread): Ctrl-C is left to the study process (it stops this
    one), SIGTERM exits cleanly, and the process exits by itself once the study process is gone (see
    :func:`~sslbench.runner.engines.worker_init`, its initializer)."""
    import torch

    torch.set_num_threads(1)
    study = Study.model_validate_json(study_json)
    run_setting(study, next(s for s in study.settings if s.name == name), seed, Path(runs), progress=False)


def run_setting(study: Study, s: Setting, seed: int, runs: Path, progress: bool = True) -> dict:
    """One setting and seed: train (or pretrain), then the study's evaluation -> ``evaluation.json``."""
    from sslbench.atomic import write_json
    from sslbench.train import checkpoint_eval as ce

    out = run_dir(runs, s.name, seed)
    if s.kind == "checkpoint":
        path = Path(s.checkpoint).expanduser().absolute()
        if not path.is_file():
            raise UserError(f"study setting {s.name!r}: checkpoint {s.checkpoint} does not exist")
        out.mkdir(parents=True, exist_ok=True)
        net, ckpt = ce.load(path)
        return _evaluate(study, s, out, net, ckpt, {"setting": s.name, "kind": s.kind, "seed": seed,
                                                     "config": {"checkpoint": str(path)}}, runs)
    out.mkdir(parents=True, exist_ok=True)
    cfg = config_of(study, s, seed, runs)
    info: dict[str, Any] = {"setting": s.name, "kind": s.kind, "seed": seed, "config": cfg.model_dump(mode="json")}
    if s.kind == "pretrain":
        from sslbench.train.pretrain import pretrain

        if not (out / "checkpoint.pt").is_file():
            info["pretrain"] = pretrain(cfg, progress=progress)
        else:
            info["pretrain"] = (json.loads((out / "pretrain.json").read_text()) if (out / "pretrain.json").is_file()
                                else None)
        write_json(out / "pretrain.json", info["pretrain"])
    else:
        from sslbench.train import train

        info["train"] = train(cfg, out, progress=progress, cache_dir=runs / ".cache")
        if info["train"]["status"] != "ok":
            write_json(out / "evaluation.json", {**info, "data": None, "sim": None})
            return info
    info["train_data"] = train_data_summary(cfg)
    net, ckpt = ce.load(out / "checkpoint.pt")
    return _evaluate(study, s, out, net, ckpt, info, runs)


def train_data_summary(cfg) -> dict:
    """``{attempts, success_rate}`` of the attempts a (pre)training config learns from: the first
    ``train_size`` of a training run's train split; a pretraining's split, or every attempt without one."""
    import numpy as np

    from sslbench.dataset import DatasetStore

    store = DatasetStore.open(cfg.data)
    split = cfg.train_split if hasattr(cfg, "train_split") else cfg.split
    if split is not None:
        indices = store.split_arrays(split)["indices"][:getattr(cfg, "train_size", None)]
    else:
        indices = np.arange(store.num_attempts)
    reward = store.column("reward")[indices]
    return {"attempts": int(len(indices)), "success_rate": float(reward.mean()) if len(indices) else None}


def _evaluate(study: Study, s: Setting, out: Path, net, ckpt, info: dict, runs: Path) -> dict:
    """The study's evaluation of one network -> ``out/evaluation.json``."""
    from sslbench.atomic import write_json
    from sslbench.train import checkpoint_eval as ce

    ev = evaluation_of(study, s)
    info["data"] = ce.evaluate_on_data(net, dataset_path(study, ev.data), "eval")
    info["sim"] = ce.evaluate_in_sim(net, ckpt, ev.sim, cache_dir=runs / ".cache") if ev.sim is not None else None
    write_json(out / "evaluation.json", info)
    return info


# ---------------------------------------------------------------- the report

#: (column, where in evaluation.json, its baseline's column and where) of each report row
FIGURES = (
    ("eval_mse_attempts", ("data", "eval_mse_attempts"), "constant_mse_attempts", ("data", "constant_mse_attempts")),
    ("eval_mse_negatives", ("data", "eval_mse_negatives"), "constant_mse_negatives", ("data", "constant_mse_negatives")),
    ("dense_gt_mse", ("data", "dense_gt_mse"), "dense_gt_constant_mse", ("data", "dense_gt_constant_mse")),
    ("dense_gt_mse_interior", ("data", "dense_gt_mse_interior"), "dense_gt_interior_constant_mse",
     ("data", "dense_gt_interior_constant_mse")),
    ("dense_gt_mse_policy", ("data", "dense_gt_mse_policy"), "dense_gt_constant_mse_policy",
     ("data", "dense_gt_constant_mse_policy")),
    ("actor_outside_cone", ("data", "actor_outside_cone"), "input_normals_outside_cone",
     ("data", "input_normals_outside_cone")),
    ("argmax_graspable", ("data", "argmax_graspable"), None, None),
    ("sim_success_rate", ("sim", "success_rate"), "sim_heuristic_success_rate", ("sim", "heuristic_success_rate")),
    ("sim_random_success_rate", ("sim", "random_success_rate"), None, None),
    ("train_data_success_rate", ("train_data", "success_rate"), None, None),
)


def _get(d: dict | None, path: tuple[str, str]):
    part = (d or {}).get(path[0])
    return part.get(path[1]) if isinstance(part, dict) else None


def study_rows(study: Study, runs: str | Path) -> list[dict]:
    """One row per setting: ``{setting, kind, note, seeds_done, <figure>: {mean, low, high, n}, ...}``."""
    from sslbench.report.stats import mean_ci

    runs = Path(runs)
    rows = []
    for s in study.settings:
        evals = []
        for seed in s.seeds:
            f = run_dir(runs, s.name, seed) / "evaluation.json"
            if f.is_file():
                evals.append(json.loads(f.read_text()))
        row: dict[str, Any] = {"setting": s.name, "kind": s.kind, "note": s.note, "seeds": s.seeds,
                               "seeds_done": [e["seed"] for e in evals],
                               "status": sorted({(e.get("train") or {}).get("status", "ok") for e in evals})}
        for name, where, base, base_where in FIGURES:
            for col, path in ((name, where), (base, base_where)):
                if col is None or col in row:
                    continue
                values = [v for v in (_get(e, path) for e in evals) if isinstance(v, (int, float))]
                if values:
                    iv = mean_ci(values)
                    row[col] = {"mean": iv.mean, "low": None if iv.n < 2 else iv.low,
                                "high": None if iv.n < 2 else iv.high, "n": iv.n}
                else:
                    row[col] = None
        rows.append(row)
    return rows


def _cell(v, scale: float = 1.0, digits: int = 3) -> str:
    if v is None:
        return "-"
    m = v["mean"] * scale
    if v.get("low") is None:
        return f"{m:.{digits}f}"
    return f"{m:.{digits}f} [{v['low'] * scale:.{digits}f}, {v['high'] * scale:.{digits}f}]"


def rows_markdown(rows: list[dict]) -> str:
    cols = [("setting", None), ("seeds", None), ("train data success", ("train_data_success_rate", None)),
            ("attempts MSE / const", ("eval_mse_attempts", "constant_mse_attempts")),
            ("dense GT MSE / const", ("dense_gt_mse", "dense_gt_constant_mse")),
            ("away from label edges / const", ("dense_gt_mse_interior", "dense_gt_interior_constant_mse")),
            ("dense at pi / const", ("dense_gt_mse_policy", "dense_gt_constant_mse_policy")),
            ("actor outside cone (input normals)", ("actor_outside_cone", "input_normals_outside_cone")),
            ("argmax graspable", ("argmax_graspable", None)),
            ("closed-loop success (heuristic)", ("sim_success_rate", "sim_heuristic_success_rate"))]
    lines = ["| " + " | ".join(c for c, _ in cols) + " |", "|" + "---|" * len(cols)]
    for r in rows:
        cells = [r["setting"], str(len(r["seeds_done"]))]
        for _, keys in cols[2:]:
            main, base = keys
            text = _cell(r.get(main), digits=3)
            if base is not None and r.get(base) is not None:
                text += f" ({_cell(r[base], digits=3)})"
            cells.append(text)
        lines.append("| " + " | ".join(cells) + " |")
    return "\n".join(lines) + "\n"


def write_study_report(study: Study, runs: str | Path, out: str | Path, recipe_path: str | Path) -> list[Path]:
    """``report.json`` (one row per setting, with provenance), ``report.md`` and ``report.csv``."""
    import csv
    import io

    from sslbench.atomic import write_json, write_text
    from sslbench.runner.worker import git_commit

    rows = study_rows(study, runs)
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    doc = {"study": str(recipe_path), "description": study.description, "runs": str(runs),
           "provenance": {"report_git_commit": git_commit()}, "rows": rows}
    write_json(out / "report.json", doc)
    md = f"# {study.description or 'Learning study'}\n\n" + rows_markdown(rows) + (
        "\nMean [95% t-interval] over the seeds done; in parentheses the baseline on the same data or bins: the "
        "constant predictor (training success rate; for dense ground truth the maps' mean), the state's own "
        "normals channel, the heuristic policy.\n")
    write_text(out / "report.md", md)
    buf = io.StringIO()
    w = csv.writer(buf)
    keys = [name for name, *_ in FIGURES] + [b for *_, b, _bw in FIGURES if b]
    w.writerow(["setting", "kind", "seeds_done", *[f"{k}_{p}" for k in keys for p in ("mean", "low", "high")]])
    for r in rows:
        w.writerow([r["setting"], r["kind"], len(r["seeds_done"]),
                    *[(r.get(k) or {}).get(p) for k in keys for p in ("mean", "low", "high")]])
    write_text(out / "report.csv", buf.getvalue())
    return [out / "report.json", out / "report.md", out / "report.csv"]
