"""Evaluation (paper, Large-Scale Evaluation Setup): MSE between Q at the labeled pixel and the reward.

The critic of the (EMA) network scores the logged action at the logged pixel on the un-augmented
state of every eval attempt, and each background negative ``(neg_image, neg_pixels, neg_actions)``
with reward 0. Reported: MSE over attempts + negatives, on attempts only, on negatives only, and BCE
over all. Images are encoded once per batch; every query of an image reuses its embedding.
"""

from __future__ import annotations

import torch
from torch import Tensor

from sslbench.model.convsac import ConvSAC
from sslbench.train.losses import bce


@torch.no_grad()
def critic_at(net: ConvSAC, states: Tensor, image: Tensor, pixels: Tensor, actions: Tensor,
              batch_size: int = 16) -> Tensor:
    """Q of ``actions`` (K, 3) at ``pixels`` (K, 2) of images ``states[image]`` (K,), batched over images."""
    out = torch.empty(image.shape[0], device=states.device)
    for start in range(0, states.shape[0], batch_size):
        stop = min(start + batch_size, states.shape[0])
        sel = (image >= start) & (image < stop)
        if not bool(sel.any()):
            continue
        emb = net.encode(states[start:stop])
        px = pixels[sel]
        emb_px = emb[image[sel] - start, :, px[:, 0], px[:, 1]][:, :, None, None]
        out[sel] = net.critic(emb_px, actions[sel][:, :, None, None]).flatten()
    return out


@torch.no_grad()
def evaluate(net: ConvSAC, split, device: str | torch.device, batch_size: int = 16) -> dict[str, float | None]:
    """``eval_mse``, ``eval_mse_attempts``, ``eval_mse_negatives`` (None when there are none), ``eval_bce``."""
    was_training = net.training
    net.eval()
    states = split.states.to(device)
    n = states.shape[0]
    image = torch.cat([torch.arange(n), split.neg_image.long().cpu()]).to(device)
    pixels = torch.cat([split.pixels.long().cpu(), split.neg_pixels.long().cpu()]).to(device)
    actions = torch.cat([split.actions.float().cpu(), split.neg_actions.float().cpu()]).to(device)
    targets = torch.cat([split.rewards.float().cpu(), torch.zeros(split.neg_image.shape[0])]).to(device)
    q = critic_at(net, states, image, pixels, actions, batch_size)
    net.train(was_training)
    err = (q - targets) ** 2
    m = err.shape[0] - n
    return {
        "eval_mse": float(err.mean()),
        "eval_mse_attempts": float(err[:n].mean()),
        "eval_mse_negatives": float(err[n:].mean()) if m > 0 else None,
        "eval_bce": float(bce(q, targets).mean()),
    }


def constant_predictor_mse(train_rewards: Tensor, split) -> tuple[float, float]:
    """Eval MSE of two constant predictors: the training success rate everywhere (what a model that learned
    nothing about the state would predict), and, in hindsight, the mean eval target (the best constant)."""
    targets = torch.cat([split.rewards.float().cpu(), torch.zeros(split.neg_image.shape[0])])
    c = float(train_rewards.float().mean())
    best = float(targets.mean())
    return float(((targets - c) ** 2).mean()), float(((targets - best) ** 2).mean())
