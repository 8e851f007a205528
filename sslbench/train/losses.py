"""The losses of SSL-ConvSAC, one function per equation (paper Eq. 1 and Eq. 2).

The critic losses take the critic's logits z (Q = sigmoid(z)) and compute BCE(sigmoid(z), y) in the
stable log-sigmoid form of ``F.binary_cross_entropy_with_logits``: finite, with finite gradients, at any
finite logit (the probability form's log(1 - q) is -inf once sigmoid rounds to 1.0 in float32, logit > ~16.6,
and its backward then gives 0 * inf = NaN even at a pixel of weight 0). The actor losses take Q itself.

Labeled (Eq. 1), at the one labeled pixel of each sample, averaged over the batch:
    L^l_critic = BCE(Q(s, a), r)
    L^l_actor  = alpha * log pi(a~|s) - Q(s, a~)        a~ ~ pi(.|s), reparameterized
Unlabeled (Eq. 2), pixel-wise with no reduction before the weighting, per image divided by
N_u = H*W - 1 (the unlabeled pixels of an image), averaged over the batch:
    L^u_critic = 1/N_u sum_p lam_p * BCE(Q_hat_p, Q(s_hat, pi(s_hat))_p)
    L^u_actor  = 1/N_u sum_p lam_p * (alpha * log pi(A|s_hat)_p - Q(s_hat, A)_p)
Warm-start anchor (optional, not in the paper; ``optim.anchor_weight``), on the labeled view's unlabeled
pixels, per image divided by N_u, averaged over the batch, with Q_0 the frozen --init network:
    L^a_critic = 1/N_u sum_p BCE(Q_0(s, pi_0(s))_p, Q(s, pi_0(s))_p)
Entropy temperature (SAC, optional): L_alpha = -log_alpha * (log pi + target_entropy), detached log pi.

``weight`` (B,) arguments let a sample drop out of the labeled losses and of the temperature loss (a
labeled pixel that left the augmented view); the mean is then over the samples with weight > 0.
"""

from __future__ import annotations

import torch
import torch.nn.functional as F
from torch import Tensor


def _weighted_mean(x: Tensor, weight: Tensor | None) -> Tensor:
    if weight is None:
        return x.mean()
    return (x * weight).sum() / weight.sum().clamp_min(1.0)


def bce(q: Tensor, target: Tensor) -> Tensor:
    """Element-wise binary cross-entropy of probabilities ``q`` against targets, logs clamped at -100 as in
    ``F.binary_cross_entropy`` (written out so that a NaN propagates into the divergence check instead of
    tripping that function's range check, a device-side assert on CUDA). For reporting (evaluation); the
    training losses use :func:`bce_with_logits`. At q = 0 or 1 the log is replaced by -100 before it is
    taken, so the backward stays finite there too (no 0 * inf)."""
    y = target.to(q.dtype)
    at0, at1 = q == 0.0, q == 1.0  # False for NaN: a NaN still propagates
    log_q = torch.where(at0, -100.0, torch.log(torch.where(at0, 1.0, q)))
    log_1mq = torch.where(at1, -100.0, torch.log1p(-torch.where(at1, 0.0, q)))
    return -(y * log_q.clamp_min(-100.0) + (1.0 - y) * log_1mq.clamp_min(-100.0))


def bce_with_logits(logit: Tensor, target: Tensor) -> Tensor:
    """Element-wise BCE(sigmoid(logit), target) from the logit, in the stable form
    ``max(z, 0) - z * y + log(1 + exp(-|z|))`` (``F.binary_cross_entropy_with_logits``): finite with finite
    gradients at every finite logit; a NaN or infinite logit still gives a non-finite loss."""
    return F.binary_cross_entropy_with_logits(logit, target.to(logit.dtype), reduction="none")


def labeled_critic_loss(logit: Tensor, reward: Tensor, weight: Tensor | None = None) -> Tensor:
    """BCE(Q(s, a), r): ``logit`` (B,) the critic's logit at the labeled pixel with the logged action
    (Q = sigmoid(logit)), ``reward`` (B,)."""
    return _weighted_mean(bce_with_logits(logit, reward), weight)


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


def unlabeled_critic_loss(lam: Tensor, pseudo: Tensor, logit_strong: Tensor) -> Tensor:
    """1/N_u sum lam * BCE(Q_hat, Q(s_hat, pi(s_hat))): ``lam``, ``pseudo`` (0/1) and ``logit_strong``, the
    critic's logits on the strong view (Q = sigmoid(logit)), all (B, H, W)."""
    return _per_image_unlabeled_mean(lam * bce_with_logits(logit_strong, pseudo))


def unlabeled_actor_loss(lam: Tensor, logp_strong: Tensor, q_strong: Tensor, alpha: Tensor | float) -> Tensor:
    """1/N_u sum lam * (alpha * log pi(A|s_hat) - Q(s_hat, A)): all maps (B, H, W)."""
    return _per_image_unlabeled_mean(lam * (alpha * logp_strong - q_strong))


def anchor_loss(logit: Tensor, q_anchor: Tensor, unlabeled: Tensor) -> Tensor:
    """1/N_u sum over ``unlabeled`` pixels of BCE(Q_0, Q): ``logit`` the critic's logits (B, H, W), ``q_anchor``
    the frozen anchor network's Q (soft targets in [0, 1]) at the same pixels and actions, ``unlabeled`` (B, H, W)
    bool (the labeled pixel excluded)."""
    return _per_image_unlabeled_mean(unlabeled * bce_with_logits(logit, q_anchor))


def alpha_loss(log_alpha: Tensor, logp: Tensor, target_entropy: float, weight: Tensor | None = None) -> Tensor:
    """SAC temperature loss: -log_alpha * (log pi + target_entropy), with log pi detached; ``weight`` (B,)
    as in the labeled losses (a sample of weight 0 does not count)."""
    return -_weighted_mean(log_alpha * (logp.detach() + target_entropy), weight)
