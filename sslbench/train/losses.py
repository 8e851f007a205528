"""The losses of SSL-ConvSAC, one function per equation (paper Eq. 1 and Eq. 2).

Labeled (Eq. 1), at the one labeled pixel of each sample, averaged over the batch:
    L^l_critic = BCE(Q(s, a), r)
    L^l_actor  = alpha * log pi(a~|s) - Q(s, a~)        a~ ~ pi(.|s), reparameterized
Unlabeled (Eq. 2), pixel-wise with no reduction before the weighting, per image divided by
N_u = H*W - 1 (the unlabeled pixels of an image), averaged over the batch:
    L^u_critic = 1/N_u sum_p lam_p * BCE(Q_hat_p, Q(s_hat, pi(s_hat))_p)
    L^u_actor  = 1/N_u sum_p lam_p * (alpha * log pi(A|s_hat)_p - Q(s_hat, A)_p)
Entropy temperature (SAC, optional): L_alpha = -log_alpha * (log pi + target_entropy), detached log pi.

``weight`` (B,) arguments let a sample drop out of the labeled losses (a labeled pixel that left the
augmented view); the mean is then over the samples with weight > 0.
"""

from __future__ import annotations

import torch
from torch import Tensor


def _weighted_mean(x: Tensor, weight: Tensor | None) -> Tensor:
    if weight is None:
        return x.mean()
    return (x * weight).sum() / weight.sum().clamp_min(1.0)


def bce(q: Tensor, target: Tensor) -> Tensor:
    """Element-wise binary cross-entropy of probabilities ``q`` against targets, logs clamped at -100 as in
    ``F.binary_cross_entropy`` (written out so that a NaN propagates into the divergence check instead of
    tripping that function's range check, a device-side assert on CUDA)."""
    y = target.to(q.dtype)
    return -(y * torch.log(q).clamp_min(-100.0) + (1.0 - y) * torch.log1p(-q).clamp_min(-100.0))


def labeled_critic_loss(q: Tensor, reward: Tensor, weight: Tensor | None = None) -> Tensor:
    """BCE(Q(s, a), r): ``q`` (B,) critic output at the labeled pixel with the logged action, ``reward`` (B,)."""
    return _weighted_mean(bce(q, reward), weight)


def labeled_actor_loss(alpha: Tensor | float, logp: Tensor, q: Tensor, weight: Tensor | None = None) -> Tensor:
    """alpha * log pi(a~|s) - Q(s, a~) at the labeled pixel; ``logp``, ``q`` (B,) of a reparameterized sample.

    ``q`` must come from the critic with its parameters excluded from this loss's update (the caller
    backpropagates this loss into the actor's parameters only).
    """
    return _weighted_mean(alpha * logp - q, weight)


def _per_image_unlabeled_mean(x: Tensor) -> Tensor:
    """(B, H, W) pixel terms -> 1/N_u sum over pixels, N_u = H*W - 1, then the batch mean."""
    n_u = max(x.shape[-1] * x.shape[-2] - 1, 1)
    return (x.flatten(1).sum(dim=1) / n_u).mean()


def unlabeled_critic_loss(lam: Tensor, pseudo: Tensor, q_strong: Tensor) -> Tensor:
    """1/N_u sum lam * BCE(Q_hat, Q(s_hat, pi(s_hat))): ``lam``, ``pseudo`` (0/1), ``q_strong`` all (B, H, W)."""
    return _per_image_unlabeled_mean(lam * bce(q_strong, pseudo))


def unlabeled_actor_loss(lam: Tensor, logp_strong: Tensor, q_strong: Tensor, alpha: Tensor | float) -> Tensor:
    """1/N_u sum lam * (alpha * log pi(A|s_hat) - Q(s_hat, A)): all maps (B, H, W)."""
    return _per_image_unlabeled_mean(lam * (alpha * logp_strong - q_strong))


def alpha_loss(log_alpha: Tensor, logp: Tensor, target_entropy: float) -> Tensor:
    """SAC temperature loss: -log_alpha * (log pi + target_entropy), with log pi detached."""
    return -(log_alpha * (logp.detach() + target_entropy)).mean()
