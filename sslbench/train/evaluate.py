"""Evaluation (paper, Large-Scale Evaluation Setup): MSE between Q at the labeled pixel and the reward,
and, where the data has them, the dense ground-truth maps.

Sparse (:func:`evaluate`): the critic of the (EMA) network scores the logged action at the logged pixel
on the un-augmented state of every eval attempt, and each background negative ``(neg_image, neg_pixels,
neg_actions)`` with reward 0. Reported: MSE over attempts + negatives, on attempts only, on negatives
only, and BCE over all. Images are encoded once per batch; every query of an image reuses its embedding.
:func:`constant_mse` gives the same three MSEs for a constant predictor (the training success rate
everywhere: what a model that learned nothing about the state predicts).

Dense (:func:`dense_gt_metrics`, simulated data with ``gt_q``/``gt_action``): the critic at the
ground-truth action, ``Q(s, a_gt)``, against ``gt_q`` over every pixel of every eval image, beside the
best constant (the eval maps' mean, in hindsight); and the same at the actions the policy really takes:
``Q(s, pi(s))`` against the ground truth *at pi(s)*, ``gt_q * [angle(pi(s), a_gt) < SEAL_CONE_DEG]``
(the seal test holds within the cup's cone around the true normal: checked against the simulator in
docs/learning.md), the actor's angle to ``a_gt`` on graspable pixels, and whether ``argmax Q(s, pi(s))``
lands on a pixel the ground truth calls graspable for the action taken there.
"""

from __future__ import annotations

import torch
import torch.nn.functional as F
from torch import Tensor

from sslbench.model.convsac import ConvSAC, approach_angle_deg, cup_axis
from sslbench.train.losses import bce

#: the suction cup's seal cone (sslbench.sim.suction.SuctionConfig.max_angle_deg): a grasp whose approach is
#: within it of the true surface normal seals where the head-on one does
SEAL_CONE_DEG = 25.0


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


def constant_mse(c: float, split) -> dict[str, float | None]:
    """The three eval MSEs of the constant predictor ``c`` (keys ``constant_mse``, ``constant_mse_attempts``,
    ``constant_mse_negatives``; the last None without negatives)."""
    att = split.rewards.float().cpu()
    neg = torch.zeros(split.neg_image.shape[0])
    both = torch.cat([att, neg])
    return {"constant_mse": float(((both - c) ** 2).mean()), "constant_mse_attempts": float(((att - c) ** 2).mean()),
            "constant_mse_negatives": float(((neg - c) ** 2).mean()) if neg.numel() else None}


@torch.no_grad()
def dense_gt_metrics(net: ConvSAC, split, device: str | torch.device, batch_size: int = 16,
                     cone_deg: float = SEAL_CONE_DEG) -> dict[str, float] | None:
    """Dense ground-truth figures of ``net`` on ``split`` (None when the split has no ``gt_q``):
    ``dense_gt_mse`` (Q(s, a_gt) vs gt_q, every pixel) and ``dense_gt_constant_mse`` (the maps' mean);
    ``dense_gt_mse_policy`` (Q(s, pi(s)) vs gt at pi(s)) and ``dense_gt_constant_mse_policy``;
    ``actor_angle_deg_median`` and ``actor_outside_cone`` (the actor's angle to a_gt on graspable pixels,
    the fraction beyond the cone), the same for the state's own normals channel (``input_normals_*``);
    ``argmax_graspable`` (fraction of images whose argmax Q(s, pi(s)) pixel is graspable for pi there);
    ``dense_gt_mse_interior`` and its constant ``dense_gt_interior_constant_mse``: Q(s, a_gt) away from the
    label boundary (pixels whose 3x3 neighbourhood holds one gt label), and ``dense_gt_boundary_share``, the
    share of the squared error at boundary pixels, whose label can hinge on sub-pixel geometry."""
    if split.gt_q is None or split.gt_action is None:
        return None
    was_training = net.training
    net.eval()
    low = torch.tensor(net.cfg.euler_low).view(1, 3, 1, 1)
    high = torch.tensor(net.cfg.euler_high).view(1, 3, 1, 1)
    sq = se = sqp = sep = 0.0
    sq_in = gt_in_sum = gt_in_sq = 0.0
    total_pix = n_in = 0
    n_pos = n_out = n_in_out = hits = 0
    ang_pos, in_ang_pos = [], []
    gt_sum = gtp_sum = 0.0
    gt_sq = gtp_sq = 0.0
    for start in range(0, split.states.shape[0], batch_size):
        s = split.states[start:start + batch_size].to(device)
        gq = torch.nan_to_num(split.gt_q[start:start + batch_size].to(device)).clamp(0.0, 1.0)
        ga = torch.nan_to_num(split.gt_action[start:start + batch_size].to(device))
        ga = torch.maximum(torch.minimum(ga, high.to(device)), low.to(device))
        emb = net.encode(s)
        pi = net.deterministic(emb)
        q_gt = net.critic(emb, ga)
        q_pi = net.critic(emb, pi)
        ang = approach_angle_deg(pi, ga)
        gq_pi = gq * (ang < cone_deg).to(gq.dtype)
        err = (q_gt - gq) ** 2
        sq += float(err.sum())
        # (B,H,W) pools as unbatched (C=B): each image alone, -inf padding at its border
        interior = F.max_pool2d(gq, 3, 1, 1) == -F.max_pool2d(-gq, 3, 1, 1)
        sq_in += float(err[interior].sum())
        gt_in_sum += float(gq[interior].sum())
        gt_in_sq += float((gq[interior] ** 2).sum())
        n_in += int(interior.sum())
        sqp += float(((q_pi - gq_pi) ** 2).sum())
        gt_sum += float(gq.sum())
        gt_sq += float((gq ** 2).sum())
        gtp_sum += float(gq_pi.sum())
        gtp_sq += float((gq_pi ** 2).sum())
        total_pix += gq.numel()
        pos = gq > 0.5
        ang_pos.append(ang[pos].cpu())
        normals = s[:, 3:6]
        in_ang = torch.rad2deg(torch.acos((normals / normals.norm(dim=1, keepdim=True).clamp_min(1e-6)
                                           * cup_axis(ga)).sum(1).clamp(-1.0, 1.0)))
        in_ang_pos.append(in_ang[pos].cpu())
        flat = q_pi.flatten(1).argmax(dim=1)
        hits += int(gq_pi.flatten(1).gather(1, flat[:, None]).gt(0.5).sum())
    net.train(was_training)
    n_img = split.states.shape[0]
    ang_pos_t, in_ang_t = torch.cat(ang_pos), torch.cat(in_ang_pos)
    mean_gt, mean_gtp = gt_sum / total_pix, gtp_sum / total_pix

    def median(x):
        return float(x.median()) if x.numel() else None

    def outside(x):
        return float((x > cone_deg).float().mean()) if x.numel() else None

    return {
        "dense_gt_mse": sq / total_pix, "dense_gt_constant_mse": gt_sq / total_pix - mean_gt ** 2,
        "dense_gt_mse_policy": sqp / total_pix, "dense_gt_constant_mse_policy": gtp_sq / total_pix - mean_gtp ** 2,
        "actor_angle_deg_median": median(ang_pos_t), "actor_outside_cone": outside(ang_pos_t),
        "input_normals_angle_deg_median": median(in_ang_t), "input_normals_outside_cone": outside(in_ang_t),
        "argmax_graspable": hits / n_img if n_img else None,
        "dense_gt_mse_interior": sq_in / n_in if n_in else None,
        "dense_gt_interior_constant_mse": gt_in_sq / n_in - (gt_in_sum / n_in) ** 2 if n_in else None,
        "dense_gt_boundary_share": (sq - sq_in) / sq if sq > 0 else None,
    }


def constant_predictor_mse(train_rewards: Tensor, split) -> tuple[float, float]:
    """Eval MSE of two constant predictors: the training success rate everywhere (what a model that learned
    nothing about the state would predict), and, in hindsight, the mean eval target (the best constant)."""
    targets = torch.cat([split.rewards.float().cpu(), torch.zeros(split.neg_image.shape[0])])
    c = float(train_rewards.float().mean())
    best = float(targets.mean())
    return float(((targets - c) ** 2).mean()), float(((targets - best) ** 2).mean())
