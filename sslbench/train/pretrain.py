"""Offline dense pretraining (paper, Technical Details, "Offline training").

On offline-scene data with approximate ground truth per pixel (``gt_q`` (H, W), ``gt_action`` (H, W, 3) =
the Euler angles that meet the surface along its negative normal):

    L_critic = mean_pixels BCE(Q(s, A_gt), Q_gt)          (encoder + critic head; from the critic's logits)
    L_actor  = mean_pixels || pi(s) - clip(A_gt) ||^2      (actor head; embedding detached)

``pi(s)`` is the deterministic (mean) action; ``A_gt`` is clipped into the network's Euler bounds. No
augmentation. The checkpoint (format in :mod:`sslbench.model.checkpoint`) is what
``collect --policy model:PATH`` and ``train --init`` start from.
"""

from __future__ import annotations

import copy
import math
import time
from pathlib import Path

import torch
from pydantic import Field

from sslbench.config import StrictModel
from sslbench.errors import UserError
from sslbench.train.config import NetworkConfig, OptimConfig


class PretrainConfig(StrictModel):
    data: str = Field(..., description="dataset store with gt_q / gt_action")
    out: str = Field(..., description="checkpoint path to write")
    split: str | None = Field(None, description="a stored split to train on; None = every attempt")
    epochs: int = Field(100, ge=1)
    seed: int = 0
    device: str = "cpu"
    threads: int | None = Field(None, ge=1)
    network: NetworkConfig = Field(default_factory=NetworkConfig)
    optim: OptimConfig = Field(default_factory=OptimConfig)


def load_dense(cfg: PretrainConfig) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
    """(states (N,7,H,W), gt_q (N,H,W), gt_action (N,3,H,W)) of the split, or of every attempt."""
    from sslbench.dataset import DatasetStore, load_split

    store = DatasetStore.open(cfg.data)
    if not store.has_gt:
        raise UserError(f"{cfg.data} has no gt_q/gt_action; pretraining needs offline data collected with ground truth")
    if cfg.split is not None:
        t = load_split(store, cfg.split)
        return t.states, t.gt_q, t.gt_action
    from sslbench.model.checkpoint import state_from_arrays

    n = store.num_attempts
    if n == 0:
        raise UserError(f"{cfg.data} holds no attempts")
    states, gq, ga = [], [], []
    for i in range(n):
        a = store.attempt(i)
        states.append(state_from_arrays(a.color, a.height, a.normals)[0])
        gq.append(torch.from_numpy(a.gt_q.astype("float32")))
        ga.append(torch.from_numpy(a.gt_action.astype("float32")).permute(2, 0, 1))
    return torch.stack(states), torch.stack(gq), torch.stack(ga)


def dense_critic_loss(logit: torch.Tensor, gt_q: torch.Tensor) -> torch.Tensor:
    """Pixel-wise BCE between Q(s, A_gt) and the ground-truth Q map, mean over pixels and batch; ``logit`` is
    the critic's logit map (Q = sigmoid(logit)), so a saturated pixel keeps a finite gradient."""
    from sslbench.train.losses import bce_with_logits

    return bce_with_logits(logit, gt_q.clamp(0.0, 1.0)).mean()


def dense_actor_loss(action: torch.Tensor, gt_action: torch.Tensor) -> torch.Tensor:
    """Mean squared error between the deterministic action map and the ground-truth action map."""
    return (action - gt_action).pow(2).mean()


def pretrain(cfg: PretrainConfig, progress: bool = True) -> dict:
    """Dense pretraining; writes the checkpoint atomically to ``cfg.out`` and returns a summary."""
    from rich.progress import BarColumn, MofNCompleteColumn, Progress, TextColumn, TimeElapsedColumn, TimeRemainingColumn

    from sslbench.atomic import write_bytes
    from sslbench.model.checkpoint import model_payload
    from sslbench.model.convsac import ConvSAC
    from sslbench.train.loop import _save_bytes, epoch_seed, resolve_device
    from sslbench.train.step import update_ema

    device = resolve_device(cfg.device)
    if cfg.threads is not None:
        torch.set_num_threads(cfg.threads)
    states, gt_q, gt_action = load_dense(cfg)
    torch.manual_seed(cfg.seed)
    net = ConvSAC(cfg.network).to(device).train()
    ema = copy.deepcopy(net).requires_grad_(False).eval()
    low = torch.tensor(cfg.network.euler_low).view(1, 3, 1, 1)
    high = torch.tensor(cfg.network.euler_high).view(1, 3, 1, 1)
    gt_action = torch.maximum(torch.minimum(torch.nan_to_num(gt_action), high), low)
    states, gt_q, gt_action = states.to(device), torch.nan_to_num(gt_q).to(device), gt_action.to(device)
    o = cfg.optim
    adam = dict(lr=o.lr, betas=tuple(o.betas), weight_decay=o.weight_decay)
    critic_opt = torch.optim.Adam(net.critic_parameters(), **adam)
    actor_opt = torch.optim.Adam(net.actor_parameters(), **adam)
    n, bsz = states.shape[0], o.batch_size
    steps = math.ceil(n / bsz)
    history = []
    t0 = time.perf_counter()
    columns = [TextColumn("[bold]pretrain[/] {task.description}"), BarColumn(), MofNCompleteColumn(),
               TimeElapsedColumn(), TimeRemainingColumn()]
    with Progress(*columns, disable=not progress) as bar:
        task = bar.add_task("", total=cfg.epochs)
        for epoch in range(cfg.epochs):
            perm = torch.randperm(n, generator=torch.Generator().manual_seed(epoch_seed(cfg.seed, epoch, 0))).to(device)
            sums = torch.zeros(2, device=device)
            for i in range(steps):
                idx = perm[i * bsz:(i + 1) * bsz]
                emb = net.encode(states[idx])
                critic_loss = dense_critic_loss(net.critic_logits(emb, gt_action[idx]), gt_q[idx])
                actor_loss = dense_actor_loss(net.deterministic(emb.detach()), gt_action[idx])
                critic_opt.zero_grad(set_to_none=True)
                actor_opt.zero_grad(set_to_none=True)
                actor_loss.backward(inputs=net.actor_parameters())
                critic_loss.backward(inputs=net.critic_parameters())
                critic_opt.step()
                actor_opt.step()
                update_ema(ema, net, o.ema_momentum)
                sums += torch.stack([critic_loss.detach(), actor_loss.detach()])
            c, a = (sums / steps).tolist()  # one sync per epoch
            if not (math.isfinite(c) and math.isfinite(a)):
                raise UserError(f"pretraining diverged in epoch {epoch + 1} (non-finite loss); lower optim.lr")
            history.append({"epoch": epoch + 1, "critic_loss": c, "actor_loss": a})
            bar.update(task, advance=1, description=f"critic {c:.4f} actor {a:.4f}")
    summary = {"epochs": cfg.epochs, "attempts": n, "critic_loss": history[-1]["critic_loss"],
               "actor_loss": history[-1]["actor_loss"], "wall_time_s": time.perf_counter() - t0, "device": str(device)}
    payload = model_payload(net, ema, pretrain={"config": cfg.model_dump(mode="json"), "history": history,
                                                "summary": summary})
    write_bytes(Path(cfg.out), _save_bytes(payload))
    return summary
