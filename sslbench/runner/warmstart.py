"""A recipe's warm start: the pretrained checkpoint its runs start from (and its dataset may be collected
with), made when missing by collecting offline scenes with ground truth and pretraining on them.

Both recipe kinds use it: an online recipe's runs learn online from it (``pretrain:`` is required there),
and a Table I recipe may name it (``pretrain:``) so that its dataset is collected by the warm start's
policy (``dataset.collect.policy: model:CHECKPOINT``, as the paper collects its evaluation data) and its
runs start from it (``train.init: CHECKPOINT``, or per block). Making it is resumable (the collection is)
and locked (two processes: one makes it, the other is told to wait). The checkpoint's fingerprint
(:func:`checkpoint_fingerprint`: its weights and settings, not when or where it was made) joins the runs'
identity: a new warm start means new runs, the same warm start made again from nothing the same runs.

With ``select:`` the warm start is the best of several pretraining seeds on validation bins: each seed's
checkpoint (``<checkpoint dir>/candidates/seed<S>.pt``) is played greedy on bins of a scene seed other than
the held-out one, and the one with the highest success is copied to ``checkpoint``; ``selection.json`` beside
it records every candidate's figure. (The seed-to-seed spread of a pretraining, several points of closed-loop
success, is larger than what the settings tried change: docs/learning.md, section 2.)
"""

from __future__ import annotations

import hashlib
from pathlib import Path
from typing import Any, Callable

from pydantic import Field, field_validator

from sslbench.config import StrictModel, validate
from sslbench.errors import UserError


class WarmStartSelection(StrictModel):
    seeds: list[int] = Field(..., min_length=2, description="pretraining seeds (train.seed is replaced by each)")
    sim: dict[str, Any] = Field(default_factory=lambda: {"attempts": 600, "seed": 777},
                                description="sslbench.sim.evaluate.SimEvalConfig of the validation bins (never the "
                                            "held-out scene seed)")

    @field_validator("seeds")
    @classmethod
    def _distinct(cls, seeds: list[int]) -> list[int]:
        repeated = sorted({s for s in seeds if seeds.count(s) > 1})
        if repeated:
            raise ValueError(f"names seed {', '.join(map(str, repeated))} more than once")
        return seeds


class PretrainSpec(StrictModel):
    checkpoint: str = Field(..., description="the warm-start checkpoint; made when missing")
    collect: dict[str, Any] | None = Field(None, description="sslbench.sim.CollectConfig of the offline data (with out)")
    train: dict[str, Any] = Field(default_factory=dict, description="sslbench.train.pretrain.PretrainConfig without data/out")
    select: WarmStartSelection | None = Field(None, description="keep the best of several pretraining seeds on "
                                                                "validation bins")


def check_spec(spec: PretrainSpec, where: str) -> None:
    """The spec's own consistency (one-line errors)."""
    for key in ("data", "out"):
        if key in spec.train:
            raise UserError(f"{where}: pretrain.train.{key} is set from pretrain.collect.out / checkpoint; remove it")
    if spec.collect is not None and "out" not in spec.collect:
        raise UserError(f"{where}: pretrain.collect needs out (the offline dataset's path)")
    if spec.collect is not None:
        from sslbench.sim.collect import CollectConfig

        validate(CollectConfig, spec.collect, where=f"{where} pretrain.collect")
    from sslbench.train.pretrain import PretrainConfig

    validate(PretrainConfig, {**spec.train, "data": "-", "out": "-"}, where=f"{where} pretrain.train")
    if spec.select is not None:
        validation_config(spec.select, where)


def validation_config(select: WarmStartSelection, where: str = "recipe"):
    """The SimEvalConfig of the validation bins; the held-out scene seed is refused (it scores the result)."""
    from sslbench.sim.evaluate import HELD_OUT_SEED, SimEvalConfig

    cfg = validate(SimEvalConfig, select.sim, where=f"{where} pretrain.select.sim")
    if cfg.seed == HELD_OUT_SEED:
        raise UserError(f"{where}: pretrain.select.sim.seed {HELD_OUT_SEED} is the held-out scene seed that scores "
                        "the warm start; validate on another")
    return cfg


def checkpoint_path(spec: PretrainSpec) -> Path:
    return Path(spec.checkpoint).expanduser().absolute()


def pretrain_configs(spec: PretrainSpec):
    """(CollectConfig or None, PretrainConfig) of the warm start."""
    from sslbench.sim.collect import CollectConfig
    from sslbench.train.pretrain import PretrainConfig

    ccfg = validate(CollectConfig, spec.collect, where="recipe pretrain.collect") if spec.collect else None
    data = str(ccfg.out) if ccfg else None
    if data is None:
        raise UserError(f"warm-start checkpoint {spec.checkpoint} is missing and the recipe has no pretrain.collect")
    pcfg = validate(PretrainConfig, {**spec.train, "data": data, "out": str(checkpoint_path(spec))},
                    where="recipe pretrain.train")
    return ccfg, pcfg


def prepare_checkpoint(spec: PretrainSpec, progress: bool = True, log: Callable = print) -> str:
    """Make the warm-start checkpoint when missing (collect, resumable; then pretrain); return its hash."""
    from sslbench.runner.store import RunLock

    ckpt = checkpoint_path(spec)
    if not ckpt.exists():
        ccfg, pcfg = pretrain_configs(spec)
        with RunLock(ckpt.parent) as lock:
            if not lock.acquire():
                raise UserError(f"another process is making the warm-start checkpoint {ckpt}; wait for it and rerun")
            if not ckpt.exists():
                from sslbench.sim.collect import collect
                from sslbench.train.pretrain import pretrain

                log(f"warm start: collecting {ccfg.attempts} offline attempts into {ccfg.out}")
                collect(ccfg, progress=progress)
                if spec.select is None:
                    log(f"warm start: pretraining {pcfg.epochs} epochs -> {ckpt}")
                    pretrain(pcfg, progress=progress)
                else:
                    select_best(spec.select, pcfg, ckpt, progress, log)
    return checkpoint_fingerprint(ckpt)


def select_best(select: WarmStartSelection, pcfg, ckpt: Path, progress: bool, log: Callable) -> dict:
    """Pretrain each of ``select.seeds`` (resumable: a candidate made is kept), play each greedy on the
    validation bins, copy the best (the lowest seed among equals) to ``ckpt``; returns the selection record."""
    import shutil

    from sslbench.atomic import write_json
    from sslbench.train.checkpoint_eval import evaluate_in_sim, load
    from sslbench.train.pretrain import pretrain

    vcfg = validation_config(select)
    folder = ckpt.parent / "candidates"
    folder.mkdir(parents=True, exist_ok=True)
    rates: dict[int, float] = {}
    for seed in select.seeds:
        cand = folder / f"seed{seed}.pt"
        if not cand.exists():
            log(f"warm start: pretraining seed {seed}, {pcfg.epochs} epochs -> {cand}")
            pretrain(pcfg.model_copy(update={"seed": seed, "out": str(cand)}), progress=progress)
        net, info = load(cand, "cpu")
        rates[seed] = evaluate_in_sim(net, info, vcfg, cache_dir=folder / "baselines")["success_rate"]
        log(f"warm start: seed {seed} succeeds on {rates[seed]:.1%} of {vcfg.attempts} validation attempts "
            f"(scene seed {vcfg.seed})")
    best = max(select.seeds, key=lambda s: (rates[s], -s))
    record = {"chosen_seed": best, "validation": {"scene_seed": vcfg.seed, "attempts": vcfg.attempts},
              "success_rate": {str(s): rates[s] for s in select.seeds}}
    write_json(ckpt.parent / "selection.json", record)
    tmp = ckpt.with_name(ckpt.name + ".tmp")
    shutil.copyfile(folder / f"seed{best}.pt", tmp)
    tmp.replace(ckpt)
    log(f"warm start: seed {best} kept -> {ckpt}")
    return record


# where and when a checkpoint was made: not part of what it is
VOLATILE = (("pretrain", "summary", "wall_time_s"), ("pretrain", "config", "out"), ("pretrain", "config", "data"))


def checkpoint_fingerprint(path: str | Path) -> str:
    """A short hash of what a checkpoint is: its weights (and EMA), network, settings and training history,
    without its pretraining's wall time and paths (:data:`VOLATILE`). The same warm start made again (another
    day, another checkout) has the same fingerprint, so its runs keep their ids; different weights never do."""
    from sslbench.model.checkpoint import read_checkpoint

    ckpt = read_checkpoint(path)  # loaded afresh: dropping its volatile entries changes nothing on disk
    for *parents, key in VOLATILE:
        node = ckpt
        for k in parents:
            node = node.get(k) if isinstance(node, dict) else None
        if isinstance(node, dict):
            node.pop(key, None)
    h = hashlib.sha256()
    _feed(h, ckpt)
    return h.hexdigest()[:16]


def _feed(h, obj: Any) -> None:
    """Feed ``obj`` to ``h`` canonically: dicts by sorted key, tensors by dtype, shape and bytes."""
    import json

    import torch

    if isinstance(obj, torch.Tensor):
        t = obj.detach().to("cpu").contiguous()
        h.update(f"T{t.dtype}{tuple(t.shape)}:".encode())
        h.update(t.reshape(-1).view(torch.uint8).numpy().tobytes())
    elif isinstance(obj, dict):
        h.update(f"D{len(obj)}:".encode())
        for k in sorted(obj, key=str):
            h.update(f"{k!r}=".encode())
            _feed(h, obj[k])
    elif isinstance(obj, (list, tuple)):
        h.update(f"L{len(obj)}:".encode())
        for x in obj:
            _feed(h, x)
    else:
        h.update(json.dumps(obj, sort_keys=True, default=str).encode())
