"""A recipe's warm start: the pretrained checkpoint its runs start from (and its dataset may be collected
with), made when missing by collecting offline scenes with ground truth and pretraining on them.

Both recipe kinds use it: an online recipe's runs learn online from it (``pretrain:`` is required there),
and a Table I recipe may name it (``pretrain:``) so that its dataset is collected by the warm start's
policy (``dataset.collect.policy: model:CHECKPOINT``, as the paper collects its evaluation data) and its
runs start from it (``train.init: CHECKPOINT``, or per block). Making it is resumable (the collection is)
and locked (two processes: one makes it, the other is told to wait). The checkpoint's SHA-256 joins the
runs' identity: a new warm start means new runs.
"""

from __future__ import annotations

import hashlib
from pathlib import Path
from typing import Any, Callable

from pydantic import Field

from sslbench.config import StrictModel, validate
from sslbench.errors import UserError


class PretrainSpec(StrictModel):
    checkpoint: str = Field(..., description="the warm-start checkpoint; made when missing")
    collect: dict[str, Any] | None = Field(None, description="sslbench.sim.CollectConfig of the offline data (with out)")
    train: dict[str, Any] = Field(default_factory=dict, description="sslbench.train.pretrain.PretrainConfig without data/out")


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
                log(f"warm start: pretraining {pcfg.epochs} epochs -> {ckpt}")
                pretrain(pcfg, progress=progress)
    return file_sha256(ckpt)


def file_sha256(path: Path) -> str:
    h = hashlib.sha256()
    with open(path, "rb") as f:
        for chunk in iter(lambda: f.read(1 << 20), b""):
            h.update(chunk)
    return h.hexdigest()[:16]
