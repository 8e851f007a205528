"""One training step of ConvSAC and SSL-ConvSAC, for every variant (paper Eq. 1, Eq. 2, joint losses).

Read top to bottom:
1. weak view w(s) (or the original state with ``augment.labeled_view = "none"``): labeled losses at the
   logged pixel and action (Eq. 1);
2. only for SSL variants: pseudo-labels Q_hat = [Q(w(s), pi(w(s))) > 0.5] without gradient, matched
   weak -> original frame, thresholded by the PseudoLabeler (curriculum update + mask), matched
   original -> strong view, weighted (validity, top-k, soft) to lambda; the unlabeled losses on the
   strong view s_hat = Omega(s) (Eq. 2);
3. joint losses L = L^l + w_u * L^u (+ w_a * L^a, the optional warm-start anchor); the critic loss
   updates the encoder and critic head, the actor loss the actor head (its Q term does not move the
   critic); optional alpha tuning; EMA update. At an actor learning rate of 0 the actor's backward pass and
   step are skipped (Adam would leave it as it is; the critic's update is the same to the bit).

Choices (where the paper leaves room):
- The encoder is shared; it is trained by the critic losses. The actor head sees the embedding detached, and
  its losses flow through the critic head without updating it (``backward(inputs=...)`` per parameter group).
- In Eq. 2 both losses score Q(s_hat, pi(s_hat)) at one reparameterized sample A ~ pi(.|s_hat) of the
  actor, from a single critic forward (``unlabeled_losses``): the critic loss sees A as a constant (it
  updates only the encoder and critic head), the actor loss moves A through the critic without updating
  it. The pseudo-labels score the weak view's deterministic action (the network's best guess).
- The critic losses take the critic's logits (``ConvSAC.critic_logits``; BCE with logits, finite where the
  sigmoid saturates); the actor losses take Q = sigmoid(logits) of the same forward.
- Weak -> original matching of Q is bilinear; a map of ones is warped with it and Q is divided by that
  support, and only pixels with support >= ``FULL_SUPPORT`` (under 0.1% of the bilinear weight on the
  padding outside the weak view) are candidates, so Q does not fade towards the zero padding at the edge of the weak view's coverage.
- A labeled pixel that leaves the weak view drops out of the labeled losses (weight 0 for that sample).
- The warm-start anchor (``optim.anchor_weight``, off by default; not in the paper) keeps the critic's Q map near
  the frozen --init network's where no attempt labels it: on the labeled view, at the anchor's own action, every
  pixel but the labeled one (``anchor_critic_loss``). A sparse fine-tune otherwise lets the dense map of the warm
  start drift away from the labels (docs/learning.md, section 4).
- With ``alpha = "auto"`` the temperature is tuned on the labeled pixels' log pi, with the labeled losses'
  sample weights (a sample whose labeled pixel left the weak view does not count).

No host-device syncs: every statistic is returned as a detached tensor.
"""

from __future__ import annotations

import copy
from dataclasses import dataclass, field
from typing import Any

import torch
from torch import Tensor

from sslbench.model.convsac import ConvSAC, at_pixels
from sslbench.train import losses
from sslbench.train.config import TrainConfig

#: weak -> original matching keeps a pixel when this much of its bilinear weight lies inside the weak view
FULL_SUPPORT = 0.999


@dataclass
class Batch:
    """A minibatch in the original (un-augmented) frame; ``index`` is each sample's row in the train split."""

    states: Tensor  # (B, 7, H, W)
    pixels: Tensor  # (B, 2) long (row, col)
    actions: Tensor  # (B, 3)
    rewards: Tensor  # (B,)
    index: Tensor  # (B,) long


@dataclass
class Learner:
    """Everything a training step updates: networks, optimizers, temperature, pseudo-labeler."""

    cfg: TrainConfig
    net: ConvSAC
    ema: ConvSAC
    critic_opt: torch.optim.Optimizer
    actor_opt: torch.optim.Optimizer
    log_alpha: Tensor
    alpha_opt: torch.optim.Optimizer | None
    labeler: Any | None = None  # sslbench.ssl.PseudoLabeler for SSL variants
    target_entropy: float = field(default=-3.0)
    anchor: ConvSAC | None = None  # the frozen --init network, where optim.anchor_weight > 0

    @classmethod
    def create(cls, cfg: TrainConfig, net: ConvSAC, image_shape: tuple[int, int], num_samples: int) -> "Learner":
        device = next(net.parameters()).device
        o = cfg.optim
        adam = dict(lr=o.lr, betas=tuple(o.betas), weight_decay=o.weight_decay)
        critic_opt = torch.optim.Adam(net.critic_parameters(), **adam)
        actor_opt = torch.optim.Adam(net.actor_parameters(), **{**adam, "lr": o.lr if o.actor_lr is None else o.actor_lr})
        auto = o.alpha == "auto"
        init_alpha = o.alpha_init if auto else float(o.alpha)
        log_alpha = torch.tensor(init_alpha, device=device).log().requires_grad_(auto)
        alpha_opt = torch.optim.Adam([log_alpha], lr=o.alpha_lr, betas=tuple(o.betas)) if auto else None
        ema = copy.deepcopy(net).requires_grad_(False).eval()
        labeler = None
        if cfg.ssl.variant != "on":
            from sslbench.ssl import PseudoLabeler

            labeler = PseudoLabeler(cfg.ssl, image_shape, num_samples, device,
                                    flexmatch_warmup=cfg.ssl.flexmatch_warmup,
                                    soft_normalization=cfg.ssl.soft_normalization)
        target = o.target_entropy if o.target_entropy is not None else -3.0
        anchor = copy.deepcopy(net).requires_grad_(False).eval() if o.anchor_weight > 0 else None
        return cls(cfg, net, ema, critic_opt, actor_opt, log_alpha, alpha_opt, labeler, target, anchor)

    def state_dict(self) -> dict:
        out = {
            "model": self.net.state_dict(),
            "ema": self.ema.state_dict(),
            "critic_opt": self.critic_opt.state_dict(),
            "actor_opt": self.actor_opt.state_dict(),
            "log_alpha": self.log_alpha.detach().clone(),
        }
        if self.alpha_opt is not None:
            out["alpha_opt"] = self.alpha_opt.state_dict()
        if self.labeler is not None:
            out["labeler"] = self.labeler.state_dict()
        if self.anchor is not None:
            out["anchor"] = self.anchor.state_dict()
        return out

    def load_state_dict(self, sd: dict) -> None:
        self.net.load_state_dict(sd["model"])
        self.ema.load_state_dict(sd["ema"])
        self.critic_opt.load_state_dict(sd["critic_opt"])
        self.actor_opt.load_state_dict(sd["actor_opt"])
        with torch.no_grad():
            self.log_alpha.copy_(sd["log_alpha"])
        if self.alpha_opt is not None:
            self.alpha_opt.load_state_dict(sd["alpha_opt"])
        if self.labeler is not None:
            self.labeler.load_state_dict(sd["labeler"])
        if self.anchor is not None:
            if "anchor" not in sd:
                raise ValueError("the checkpoint has no anchor network (it was made with optim.anchor_weight 0)")
            self.anchor.load_state_dict(sd["anchor"])


def one_hot_pixels(pixels: Tensor, shape: tuple[int, int], inside: Tensor | None = None) -> Tensor:
    """(B, H, W) bool map that is True at each sample's pixel (only where ``inside``)."""
    b, (h, w) = pixels.shape[0], shape
    rows = pixels[:, 0].clamp(0, h - 1)
    cols = pixels[:, 1].clamp(0, w - 1)
    flat = torch.zeros(b, h * w, dtype=torch.bool, device=pixels.device)
    flat[torch.arange(b, device=pixels.device), rows * w + cols] = True if inside is None else inside
    return flat.view(b, h, w)


@torch.no_grad()
def update_ema(ema: ConvSAC, net: ConvSAC, momentum: float) -> None:
    """ema <- momentum * ema + (1 - momentum) * net, parameters and buffers."""
    ema_p, net_p = list(ema.parameters()), list(net.parameters())
    torch._foreach_lerp_(ema_p, net_p, 1.0 - momentum)
    for be, bn in zip(ema.buffers(), net.buffers()):
        be.copy_(bn)


def labeled_losses(net: ConvSAC, emb: Tensor, pixels: Tensor, actions: Tensor, rewards: Tensor,
                   weight: Tensor, alpha: Tensor, gen: torch.Generator | None,
                   noise: Tensor | None = None) -> tuple[Tensor, Tensor, Tensor]:
    """Eq. 1 at the labeled pixel. Returns (critic loss, actor loss, log pi of the actor's sample).
    ``noise`` (B, 3, 1, 1): the actor sample's standard-normal draw, instead of drawing it from ``gen``."""
    emb_px = at_pixels(emb, pixels)  # (B, E, 1, 1)
    logit = net.critic_logits(emb_px, actions[:, :, None, None]).flatten()
    critic = losses.labeled_critic_loss(logit, rewards, weight)
    emb_px_d = emb_px.detach()  # the actor loss trains the actor head only
    a, logp = net.sample(emb_px_d, gen, noise)
    q_a = net.critic(emb_px_d, a).flatten()
    actor = losses.labeled_actor_loss(alpha, logp.flatten(), q_a, weight)
    return critic, actor, logp.flatten()


def unlabeled_losses(net: ConvSAC, emb_s: Tensor, lam: Tensor, target: Tensor, alpha: Tensor,
                     gen: torch.Generator | None, noise: Tensor | None = None) -> tuple[Tensor, Tensor, Tensor]:
    """Eq. 2 on the strong view's embedding ``emb_s``, with one critic forward for both losses.

    ``Q(s_hat, pi(s_hat))`` is evaluated once, at a reparameterized sample ``A ~ pi(.|s_hat)`` of the actor
    (which sees the embedding detached); the same map is the critic loss's prediction and the actor loss's
    Q term (the critic loss takes its logits, the actor loss Q = sigmoid(logits)). The caller
    backpropagates the critic loss into the critic parameters only (encoder + critic head: the action
    then acts as a constant) and the actor loss into the actor parameters only (the
    critic head passes the gradient to the action without being updated). Returns (critic loss, actor
    loss, log pi (B, H, W)). ``noise`` (B, 3, H, W): the sample's standard-normal draw, instead of drawing it
    from ``gen``.
    """
    a_s, logp_s = net.sample(emb_s.detach(), gen, noise)
    logit_s = net.critic_logits(emb_s, a_s)
    critic = losses.unlabeled_critic_loss(lam, target, logit_s)
    actor = losses.unlabeled_actor_loss(lam, logp_s, torch.sigmoid(logit_s), alpha)
    return critic, actor, logp_s


def actor_trains(actor_opt: torch.optim.Optimizer) -> bool:
    """Whether the actor's optimizer moves it: at a learning rate of 0 (``optim.actor_lr``) Adam leaves every
    parameter as it is, so the step skips the actor's backward pass and update (the same numbers, while the
    gradients are finite: a non-finite one would have made the parameters NaN)."""
    return actor_opt.param_groups[0]["lr"] > 0


def anchor_critic_loss(net: ConvSAC, anchor: ConvSAC, states: Tensor, emb: Tensor, labeled: Tensor) -> Tensor:
    """The warm-start anchor L^a on ``states`` (the labeled view, ``emb`` its embedding): the critic's Q map at the
    anchor's own deterministic action against the anchor's Q map, on the pixels that are not ``labeled`` (B, H, W)."""
    with torch.no_grad():
        emb_0 = anchor.encode(states)
        a_0 = anchor.deterministic(emb_0)
        q_0 = anchor.critic(emb_0, a_0)
    return losses.anchor_loss(net.critic_logits(emb, a_0), q_0, ~labeled)


def labeled_inputs(batch: Batch, weak, labeled_view: str) -> tuple[Tensor, Tensor, Tensor, Tensor]:
    """What Eq. 1 sees: (states, pixels clamped into the frame, actions, per-sample weight) of the weak view
    (weight 0 where the labeled pixel left it) or, with ``labeled_view = "none"``, of the original state."""
    if labeled_view == "weak":
        states, pixels, actions = weak.states, weak.pixels, weak.actions
        weight = weak.inside.to(batch.rewards.dtype)
    else:
        states, pixels, actions = batch.states, batch.pixels, batch.actions
        weight = torch.ones_like(batch.rewards)
    h, w = states.shape[-2:]
    pixels = torch.stack([pixels[:, 0].clamp(0, h - 1), pixels[:, 1].clamp(0, w - 1)], 1)
    return states, pixels, actions, weight


@torch.no_grad()
def weak_to_original(q_w: Tensor, weak_tf) -> tuple[Tensor, Tensor]:
    """The weak view's Q (B, H, W) in the original frame, normalized by its bilinear support inside the weak
    view, and the pixels that support fully covers: ``(q_o, valid_o)`` (module docstring)."""
    from sslbench import augment

    maps_o, valid_o = augment.warp_map(torch.stack([q_w, torch.ones_like(q_w)], 1), weak_tf, None, "bilinear")
    support = maps_o[:, 1]
    valid_o = valid_o & (support >= FULL_SUPPORT)
    q_o = (maps_o[:, 0] / support.clamp_min(FULL_SUPPORT)).clamp(0.0, 1.0) * valid_o
    return q_o, valid_o


@torch.no_grad()
def original_to_strong(mask_o: Tensor, q_o: Tensor, strong) -> tuple[Tensor, Tensor, Tensor, Tensor]:
    """The mask and Q of the original frame in the strong view (nearest): ``(mask_s, q_hat_s, valid_s,
    labeled_s)``, ``labeled_s`` the labeled pixel where it is still inside the strong view."""
    from sslbench import augment

    maps, valid_s = augment.warp_map(torch.stack([mask_o.to(q_o.dtype), q_o], 1), None, strong.tf, "nearest")
    mask_s, q_hat_s = maps[:, 0] > 0.5, maps[:, 1]
    labeled_s = one_hot_pixels(strong.pixels, tuple(q_o.shape[-2:]), strong.inside)
    return mask_s, q_hat_s, valid_s, labeled_s


def train_step(learner: Learner, batch: Batch, gen: torch.Generator) -> dict[str, Tensor]:
    """One joint update; returns detached scalar tensors (no host sync). ``threshold_above_lb`` (the
    fraction of candidate pixels whose adaptive threshold exceeds tau_lb) only where a lower bound applies,
    ``anchor_loss`` (L^a, before its weight) only with the warm-start anchor."""
    from sslbench import augment
    from sslbench.ssl import confidence, pseudo_labels

    cfg, net = learner.cfg, learner.net
    shape = tuple(batch.states.shape[-2:])
    alpha = learner.log_alpha.exp().detach()
    use_ssl = learner.labeler is not None
    zero = batch.rewards.new_zeros(())

    # 1. the weak view and the labeled losses (Eq. 1)
    need_weak = use_ssl or cfg.augment.labeled_view == "weak"
    weak = augment.weak(batch.states, batch.pixels, batch.actions, gen, cfg.augment) if need_weak else None
    lab_states, lab_pixels, lab_actions, lab_weight = labeled_inputs(batch, weak, cfg.augment.labeled_view)
    emb = net.encode(lab_states)
    critic_l, actor_l, logp_l = labeled_losses(net, emb, lab_pixels, lab_actions, batch.rewards,
                                               lab_weight, alpha, gen)

    critic_a = zero
    if learner.anchor is not None:
        labeled = one_hot_pixels(lab_pixels, shape, lab_weight > 0)
        critic_a = anchor_critic_loss(net, learner.anchor, lab_states, emb, labeled)

    critic_u = actor_u = fraction = zero
    above_lb = None
    if use_ssl:
        # 2a. pseudo-labels from the weak view, without gradient
        with torch.no_grad():
            if cfg.ssl.pseudo_label_net == "train" and cfg.augment.labeled_view == "weak":
                emb_w = emb.detach()
                q_w = net.critic(emb_w, net.deterministic(emb_w))
            else:
                pl_net = net if cfg.ssl.pseudo_label_net == "train" else learner.ema
                q_w = pl_net(weak.states)[0]
            # 2b. weak -> original frame (Q normalized by the bilinear support inside the weak view, only
            # fully supported pixels kept); select (curriculum update + threshold)
            q_o, valid_o = weak_to_original(q_w, weak.tf)
            candidates = valid_o & ~one_hot_pixels(batch.pixels, shape)
            mask_o = learner.labeler.select(q_o, candidates, batch.index)
            fraction = (mask_o & candidates).sum() / candidates.sum().clamp_min(1)
            above_lb = learner.labeler.above_lower_bound(q_o, candidates)
        # 2c. original -> strong view; weights lambda
        strong = augment.strong(batch.states, batch.pixels, batch.actions, gen, cfg.augment)
        with torch.no_grad():
            mask_s, q_hat_s, valid_s, labeled_s = original_to_strong(mask_o, q_o, strong)
            lam = learner.labeler.weights(mask_s & valid_s, confidence(q_hat_s), valid_s & ~labeled_s)
            target_s = pseudo_labels(q_hat_s)
        # 2d. unlabeled losses on the strong view (Eq. 2)
        critic_u, actor_u, _ = unlabeled_losses(net, net.encode(strong.states), lam, target_s, alpha, gen)

    # 3. joint losses and the updates
    w_u = cfg.ssl.unlabeled_weight
    critic_loss = critic_l + w_u * critic_u + cfg.optim.anchor_weight * critic_a
    actor_loss = actor_l + w_u * actor_u
    # at an actor learning rate of 0 (optim.actor_lr) Adam would leave the actor as it is: skip its pass
    train_actor = actor_trains(learner.actor_opt)
    learner.critic_opt.zero_grad(set_to_none=True)
    if train_actor:
        learner.actor_opt.zero_grad(set_to_none=True)
        # the two losses share the strong view's critic forward: keep the graph for the second backward
        actor_loss.backward(inputs=net.actor_parameters(), retain_graph=use_ssl)
    critic_loss.backward(inputs=net.critic_parameters())
    learner.critic_opt.step()
    if train_actor:
        learner.actor_opt.step()
    if learner.alpha_opt is not None:
        learner.alpha_opt.zero_grad(set_to_none=True)
        losses.alpha_loss(learner.log_alpha, logp_l, learner.target_entropy, lab_weight).backward()
        learner.alpha_opt.step()
    update_ema(learner.ema, net, cfg.optim.ema_momentum)

    finite = torch.isfinite(critic_loss) & torch.isfinite(actor_loss)
    out = {} if above_lb is None else {"threshold_above_lb": above_lb.detach().to(critic_l.dtype)}
    if learner.anchor is not None:
        out["anchor_loss"] = critic_a.detach()
    return {**out,
        "critic_loss": critic_l.detach(), "actor_loss": actor_l.detach(),
        "critic_loss_u": critic_u.detach(), "actor_loss_u": actor_u.detach(),
        "pseudo_label_fraction": fraction.detach().to(critic_l.dtype), "alpha": alpha,
        "nonfinite": ~finite,
    }
