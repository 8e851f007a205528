"""Offline dense pretraining (paper, Technical Details, "Offline training").

On offline-scene data with approximate ground truth per pixel (``gt_q`` (H, W), ``gt_action`` (H, W, 3) =
the Euler angles that meet the surface along its negative normal, clipped into the network's Euler bounds):

    L_critic = mean_pixels BCE(Q(s, A_gt), Q_gt)                         (encoder + critic head; logits)
             [+ the same at the actor's own action and at a perturbed one, labelled by the seal cone]
    L_actor  = Gaussian NLL of A_gt under pi(.|s), on upright object pixels    (actor head [+ encoder])

The choices (:class:`DenseLossConfig`; docs/learning.md measures each one):

- ``critic_actions: cone`` also scores the critic at the actor's deterministic action ``pi(s)`` and at a
  random tilt of ``A_gt`` (uniform up to ``perturb_max_deg``), each against the ground truth *at that
  action*, ``Q_gt * [angle(a, A_gt) < cone_deg]`` (:func:`cone_labels`): the seal holds within the cup's
  cone around the true normal (checked against the simulator in docs/learning.md). Scored only at
  ``A_gt`` (``ground_truth``) the critic never sees another action and reads ~1 wherever the ground truth
  is 1, whatever the actor proposes.
- ``actor_loss: nll`` fits the whole Gaussian (mean and log-std, in the pre-squash space) to ``A_gt``, so the
  warm start explores as much as its error is; ``mse`` (the deterministic mean alone) leaves the log-std
  at its initial value, std 1 (a ~45 degree tilt noise in every sample the sparse actor loss takes later).
- ``actor_pixels: upright_objects`` averages the actor loss over object pixels whose true normal is within
  the Euler bounds; ``all`` also over the floor (most of the image), which swamps the objects.
- ``actor_trains_encoder`` lets the actor loss reach the shared encoder (the sparse losses keep the actor on
  the detached embedding, as the paper's actor reads the critic's pixel embedding).
- ``soften_px`` grades the 0/1 ground truth by the distance to the nearest ungraspable pixel
  (:func:`soften`): a grasp whose executed point lands a pixel off still holds in the middle of a
  graspable region, not at its boundary. Off by default (0): at 64x64 with a 2 px radius it cut the
  `seal_broke` failures but made the critic rate the floor next to objects (Q up to 0.78 on online scenes),
  and closed-loop success fell (docs/learning.md).

Augmentation (:class:`PretrainAugmentConfig`, on by default): ``dihedral`` shows each sample under a random
one of the bin's symmetries (flips of the rows and of the columns, and a transpose where the maps are
square: 8 in all), exact on the pixel grid; the normal channels and the ground-truth approach move with
the image (:func:`dihedral`), so a mirrored scene keeps its true labels. ``colour`` permutes each sample's
RGB channels (:func:`permute_colour`), so that a colour cannot stand for an object type: the offline set
gives each type its own colour and the online objects have others. In pilots of the shared warm start
(3 pretraining seeds each, the same 200 held-out online attempts) mean closed-loop success went from 52.5%
without augmentation to 58.5% with the flips and 60.8% with both (docs/learning.md, section 2).

The checkpoint (format in :mod:`sslbench.model.checkpoint`) is what ``collect --policy model:PATH``,
``train --init`` and online learning start from; it records the heightmap size it was trained on.
"""

from __future__ import annotations

import copy
import math
import time
from pathlib import Path
from typing import Literal

import torch
from pydantic import Field

from sslbench.config import StrictModel
from sslbench.errors import UserError
from sslbench.train.config import NetworkConfig, OptimConfig


class DenseLossConfig(StrictModel):
    """How dense pretraining scores the actor and the critic (module docstring)."""

    critic_actions: Literal["ground_truth", "cone"] = "cone"
    cone_deg: float = Field(25.0, gt=0, le=90, description="the cup's seal cone (SuctionConfig.max_angle_deg)")
    perturb_max_deg: float = Field(40.0, gt=0, le=90, description="largest tilt of the perturbed action")
    actor_loss: Literal["nll", "mse"] = "nll"
    actor_pixels: Literal["upright_objects", "all"] = "upright_objects"
    actor_trains_encoder: bool = False
    soften_px: float = Field(0.0, ge=0, description="graded targets: Q_gt times min(1, d / soften_px), d the "
                             "distance in pixels to the nearest ungraspable pixel (0: the 0/1 maps as stored)")


class PretrainAugmentConfig(StrictModel):
    """Label-preserving augmentation of dense pretraining batches (module docstring)."""

    dihedral: bool = Field(True, description="random flips of each sample's rows and columns, and a transpose "
                           "where the maps are square")
    colour: bool = Field(True, description="random permutation of each sample's RGB channels")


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
    loss: DenseLossConfig = Field(default_factory=DenseLossConfig)
    augment: PretrainAugmentConfig = Field(default_factory=PretrainAugmentConfig)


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


def cone_labels(gt_q: torch.Tensor, action: torch.Tensor, gt_action: torch.Tensor, cone_deg: float) -> torch.Tensor:
    """The ground truth at ``action`` (B, 3, H, W): ``gt_q`` where its approach is within ``cone_deg`` of the
    ground-truth action's, 0 elsewhere."""
    from sslbench.model.convsac import approach_angle_deg

    return gt_q * (approach_angle_deg(action, gt_action) < cone_deg).to(gt_q.dtype)


def tilted(gt_action: torch.Tensor, max_deg: float, generator: torch.Generator) -> torch.Tensor:
    """``gt_action`` with roll and pitch moved by a random tilt: a uniform angle up to ``max_deg`` in a uniform
    direction, per pixel (the exact angle to ``gt_action`` is what :func:`cone_labels` measures)."""
    b, _, h, w = gt_action.shape
    kw = dict(generator=generator, device=gt_action.device, dtype=gt_action.dtype)
    angle = torch.rand(b, 1, h, w, **kw) * math.radians(max_deg)
    direction = torch.rand(b, 1, h, w, **kw) * (2 * math.pi)
    offset = torch.cat([angle * direction.cos(), angle * direction.sin(), torch.zeros_like(angle)], dim=1)
    return gt_action + offset


def soften(gt_q: torch.Tensor, radius_px: float) -> torch.Tensor:
    """``gt_q`` (N, H, W) times ``min(1, d / radius_px)``, with ``d`` the Euclidean distance in pixels from each
    graspable pixel (``gt_q > 0.5``) to the nearest ungraspable pixel or the image border (OpenCV's exact
    distance transform): 1/radius on the boundary of a graspable region, 1 from ``radius_px`` inwards."""
    import cv2
    import numpy as np

    if radius_px <= 0:
        return gt_q
    out = []
    for m in (gt_q > 0.5).cpu().numpy().astype(np.uint8):
        d = cv2.distanceTransform(np.pad(m, 1), cv2.DIST_L2, cv2.DIST_MASK_PRECISE)[1:-1, 1:-1]
        out.append(np.minimum(d / radius_px, 1.0) * m)
    return gt_q.clamp(0.0, 1.0) * torch.from_numpy(np.stack(out).astype(np.float32)).to(gt_q.device)


def masked_mean(x: torch.Tensor, mask: torch.Tensor) -> torch.Tensor:
    """Mean of ``x`` (B, H, W) over ``mask`` (B, H, W) (0 when the mask is empty)."""
    return (x * mask).sum() / mask.sum().clamp_min(1.0)


def dense_actor_loss(action: torch.Tensor, gt_action: torch.Tensor, mask: torch.Tensor) -> torch.Tensor:
    """Mean squared error between the deterministic action map and the ground-truth action map, over ``mask``."""
    return masked_mean((action - gt_action).pow(2).mean(dim=1), mask)


def dense_actor_nll(mean: torch.Tensor, log_std: torch.Tensor, gt_u: torch.Tensor, mask: torch.Tensor) -> torch.Tensor:
    """Gaussian negative log-likelihood of the ground-truth action in the pre-squash space ``gt_u`` under the
    actor's ``(mean, log_std)`` (all (B, 3, H, W)), per dimension, without its constant, over ``mask``."""
    nll = 0.5 * ((gt_u - mean) / log_std.exp()).pow(2) + log_std
    return masked_mean(nll.mean(dim=1), mask)


def unsquash(net, action: torch.Tensor, limit: float = 0.995) -> torch.Tensor:
    """The pre-squash value whose squash is ``action`` (inside the bounds by a margin: atanh(+-1) is infinite)."""
    return torch.atanh(((action - net.action_mid) / net.action_half).clamp(-limit, limit))


def actor_mask(states: torch.Tensor, gt_action: torch.Tensor, net, pixels: str) -> torch.Tensor:
    """(B, H, W) float: where the actor loss counts (``DenseLossConfig.actor_pixels``)."""
    if pixels == "all":
        return torch.ones_like(states[:, 6])
    from sslbench.sim.policies import FLOOR_THRESHOLD

    within = ((gt_action - net.action_mid).abs() <= net.action_half * 0.999).all(dim=1)
    return ((states[:, 6] > FLOOR_THRESHOLD) & within).to(states.dtype)


def axis_to_euler(axis: torch.Tensor) -> torch.Tensor:
    """Euler maps (B, 3, H, W), yaw 0, whose cup axis (:func:`sslbench.model.convsac.cup_axis`) is the unit
    ``axis`` (B, 3, H, W): the inverse of ``cup_axis`` at yaw 0, as :func:`sslbench.geometry.normal_to_euler`."""
    roll = -torch.asin(axis[:, 1].clamp(-1.0, 1.0))
    pitch = torch.atan2(axis[:, 0], axis[:, 2])
    return torch.stack([roll, pitch, torch.zeros_like(roll)], dim=1)


def _where(flag: torch.Tensor, a: torch.Tensor, b: torch.Tensor) -> torch.Tensor:
    return torch.where(flag.view(-1, *([1] * (a.dim() - 1))), a, b)


def dihedral(maps: torch.Tensor, vectors: tuple[slice, ...], flips: torch.Tensor) -> torch.Tensor:
    """``maps`` (B, C, H, W) under per-sample symmetries of the square grid. ``flips`` (B, 3) bool: flip the
    columns (world x -> -x), flip the rows (y -> -y), then transpose (x <-> y). Each slice in ``vectors``
    names three channels holding a world vector (x, y, z), whose components move with the pixels. Maps that
    are not square are never transposed."""
    square = maps.shape[-1] == maps.shape[-2]
    if not square:  # a transpose would change the shape: never
        flips = torch.stack([flips[:, 0], flips[:, 1], torch.zeros_like(flips[:, 2])], dim=1)
    out = maps.clone()
    for v in vectors:  # the vector components first, in the original pixel order
        x, y = maps[:, v][:, 0], maps[:, v][:, 1]
        x = _where(flips[:, 0], -x, x)
        y = _where(flips[:, 1], -y, y)
        x, y = _where(flips[:, 2], y, x), _where(flips[:, 2], x, y)
        out[:, v.start] = x
        out[:, v.start + 1] = y
    out = _where(flips[:, 0], out.flip(-1), out)
    out = _where(flips[:, 1], out.flip(-2), out)
    return _where(flips[:, 2], out.transpose(-1, -2), out) if square else out


def permute_colour(states: torch.Tensor, perms: torch.Tensor) -> torch.Tensor:
    """``states`` with each sample's RGB channels in the order ``perms[i]`` (``perms`` (B, 3) long)."""
    h, w = states.shape[-2:]
    rgb = states[:, :3].gather(1, perms[:, :, None, None].expand(-1, -1, h, w))
    return torch.cat([rgb, states[:, 3:]], dim=1)


def augment_batch(states: torch.Tensor, gt_q: torch.Tensor, gt_axis: torch.Tensor, aug: PretrainAugmentConfig,
                  generator: torch.Generator) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
    """One batch under :class:`PretrainAugmentConfig`: (states, gt_q, gt_axis), ``gt_axis`` the cup axis of the
    ground-truth action (B, 3, H, W). Draws nothing for an option that is off."""
    b = states.shape[0]
    if aug.dihedral:
        flips = torch.rand(b, 3, generator=generator, device=generator.device).to(states.device) < 0.5
        joined = dihedral(torch.cat([states, gt_q[:, None], gt_axis], dim=1), (slice(3, 6), slice(8, 11)), flips)
        states, gt_q, gt_axis = joined[:, :7], joined[:, 7], joined[:, 8:]
    if aug.colour:
        perms = torch.rand(b, 3, generator=generator, device=generator.device).argsort(dim=1)  # uniform per sample
        states = permute_colour(states, perms.to(states.device))
    return states, gt_q, gt_axis


def pretrain(cfg: PretrainConfig, progress: bool = True) -> dict:
    """Dense pretraining; writes the checkpoint atomically to ``cfg.out`` and returns a summary."""
    from rich.progress import BarColumn, MofNCompleteColumn, TimeElapsedColumn, TimeRemainingColumn

    from sslbench.progress import progress as progress_bar

    from sslbench.atomic import write_bytes
    from sslbench.model.checkpoint import model_payload
    from sslbench.model.convsac import ConvSAC
    from sslbench.train.loop import _save_bytes, epoch_seed, resolve_device
    from sslbench.train.step import update_ema

    device = resolve_device(cfg.device)
    if cfg.threads is not None:
        torch.set_num_threads(cfg.threads)
    states, gt_q, gt_action = load_dense(cfg)
    augmenting = cfg.augment.dihedral or cfg.augment.colour
    raw_action = torch.nan_to_num(gt_action)
    torch.manual_seed(cfg.seed)
    net = ConvSAC(cfg.network).to(device).train()
    ema = copy.deepcopy(net).requires_grad_(False).eval()
    low = torch.tensor(cfg.network.euler_low, device=device).view(1, 3, 1, 1)
    high = torch.tensor(cfg.network.euler_high, device=device).view(1, 3, 1, 1)
    loss = cfg.loss
    gt_q = soften(torch.nan_to_num(gt_q), loss.soften_px).to(device)
    states, raw_action = states.to(device), raw_action.to(device)
    if augmenting:  # batches are moved as cup axes and turned back into Euler angles after augmentation
        from sslbench.model.convsac import cup_axis

        gt_axis = cup_axis(raw_action)
    else:  # the actor loss counts where the true action is inside the bounds (before clipping), on objects
        gt_action = torch.clamp(raw_action, low, high)
        mask = actor_mask(states, raw_action, net, loss.actor_pixels)
    gen = torch.Generator(device=device).manual_seed(epoch_seed(cfg.seed, 0, 1))
    o = cfg.optim
    adam = dict(lr=o.lr, betas=tuple(o.betas), weight_decay=o.weight_decay)
    critic_opt = torch.optim.Adam(net.critic_parameters(), **adam)
    actor_opt = torch.optim.Adam(net.actor_parameters(), **adam)
    n, bsz = states.shape[0], o.batch_size
    steps = math.ceil(n / bsz)
    history = []
    t0 = time.perf_counter()
    columns = ["[bold]pretrain[/] {task.description}", BarColumn(), MofNCompleteColumn(),
               TimeElapsedColumn(), TimeRemainingColumn()]
    with progress_bar(*columns, enabled=progress) as bar:
        task = bar.add_task("", total=cfg.epochs)
        for epoch in range(cfg.epochs):
            perm = torch.randperm(n, generator=torch.Generator().manual_seed(epoch_seed(cfg.seed, epoch, 0))).to(device)
            sums = torch.zeros(2, device=device)
            for i in range(steps):
                idx = perm[i * bsz:(i + 1) * bsz]
                if augmenting:
                    s_b, q_gt, axis = augment_batch(states[idx], gt_q[idx], gt_axis[idx], cfg.augment, gen)
                    raw = axis_to_euler(axis)
                    a_gt = torch.clamp(raw, low, high)
                    m = actor_mask(s_b, raw, net, loss.actor_pixels)
                else:
                    s_b, a_gt, q_gt, m = states[idx], gt_action[idx], gt_q[idx], mask[idx]
                emb = net.encode(s_b)
                mean, log_std = net.actor(emb if loss.actor_trains_encoder else emb.detach())
                critic_loss = dense_critic_loss(net.critic_logits(emb, a_gt), q_gt)
                if loss.critic_actions == "cone":
                    for a in (net.squash(mean).detach(), tilted(a_gt, loss.perturb_max_deg, gen)):
                        critic_loss = critic_loss + dense_critic_loss(net.critic_logits(emb, a),
                                                                      cone_labels(q_gt, a, a_gt, loss.cone_deg))
                    critic_loss = critic_loss / 3
                if loss.actor_loss == "nll":
                    actor_loss = dense_actor_nll(mean, log_std, unsquash(net, a_gt), m)
                else:
                    actor_loss = dense_actor_loss(net.squash(mean), a_gt, m)
                critic_opt.zero_grad(set_to_none=True)
                actor_opt.zero_grad(set_to_none=True)
                actor_inputs = net.actor_parameters() + (list(net.encoder.parameters()) if loss.actor_trains_encoder else [])
                actor_loss.backward(inputs=actor_inputs, retain_graph=loss.actor_trains_encoder)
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
    payload = model_payload(net, ema, resolution=list(states.shape[-2:]),
                            pretrain={"config": cfg.model_dump(mode="json"), "history": history, "summary": summary})
    write_bytes(Path(cfg.out), _save_bytes(payload))
    return summary
