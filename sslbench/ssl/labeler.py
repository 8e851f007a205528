"""``PseudoLabeler``: which pixels get a pseudo-label, and with what weight (paper, Methodology)."""

from __future__ import annotations

import torch
from torch import Tensor

from sslbench.ssl.thresholds import (
    FixedThreshold,
    FlexMatchThreshold,
    FreeMatchThreshold,
    confidence,
    lower_bound,
    pixel_thresholds,
)
from sslbench.ssl.weighting import SoftNormalization, soft_weights, topk_keep
from sslbench.train.config import SSLConfig


def make_thresholder(cfg: SSLConfig, image_shape: tuple[int, int], num_samples: int,
                     device: torch.device | str, flexmatch_warmup: bool = True):
    """The thresholder object of ``cfg.variant`` (see :mod:`sslbench.ssl.thresholds`)."""
    if cfg.variant == "fixmatch":
        return FixedThreshold(cfg.tau, device=device)
    if cfg.variant == "flexmatch":
        return FlexMatchThreshold(cfg.tau, image_shape, num_samples, cfg.contextual,
                                  warmup=flexmatch_warmup, device=device)
    if cfg.variant == "freematch":
        return FreeMatchThreshold(cfg.freematch_momentum, image_shape, cfg.contextual, device=device)
    raise ValueError(f"variant {cfg.variant!r} has no pseudo-labeler; use build_pseudo_labeler, which "
                     "returns None for 'on'")


class PseudoLabeler:
    """The SSL weighting lambda of one run, with its curriculum state.

    ``select(q, valid, sample_index)`` runs in the original image frame on the weak view's success
    probability; ``weights(mask, conf, valid)`` runs in the strong view on the mapped mask and
    confidence. Everything stays on ``device``; there is no host-device synchronization.
    """

    def __init__(self, cfg: SSLConfig, image_shape: tuple[int, int], num_samples: int,
                 device: torch.device | str = "cpu", *, flexmatch_warmup: bool = True,
                 soft_normalization: SoftNormalization = "mean"):
        self.cfg = cfg
        self.image_shape = (int(image_shape[0]), int(image_shape[1]))
        self.num_samples = int(num_samples)
        self.device = torch.device(device)
        self.soft_normalization = soft_normalization
        self.thresholder = make_thresholder(cfg, self.image_shape, self.num_samples, self.device,
                                            flexmatch_warmup=flexmatch_warmup)

    @torch.no_grad()
    def select(self, q: Tensor, valid: Tensor, sample_index: Tensor) -> Tensor:
        """Update the curriculum with this batch, then threshold: mask (B, H, W) bool (Eqs. 3-4)."""
        q = q.detach()
        valid = valid.bool()
        self.thresholder.update(q, valid, sample_index)
        thr = pixel_thresholds(self.thresholds(raw=True), q)
        return valid & (confidence(q) >= thr)

    @torch.no_grad()
    def above_lower_bound(self, q: Tensor, valid: Tensor) -> Tensor | None:
        """The fraction of ``valid`` pixels whose adaptive threshold (for their predicted class, before the
        lower bound) exceeds ``tau_lb`` now: a 0-d tensor, or None where no lower bound applies (no
        ``tau_lb``, or FixMatch's constant threshold). Where it stays 0 the curriculum never acts: the run
        thresholds at ``tau_lb`` alone (and FlexMatch and FreeMatch with the same ``tau_lb`` coincide)."""
        if self.cfg.tau_lb is None or self.cfg.variant == "fixmatch":
            return None
        valid = valid.bool()
        above = pixel_thresholds(self.thresholder.class_thresholds(), q.detach()) > float(self.cfg.tau_lb)
        return (above & valid).sum() / valid.sum().clamp_min(1)

    @torch.no_grad()
    def weights(self, mask: Tensor, conf: Tensor, valid: Tensor) -> Tensor:
        """lambda (B, H, W): 0 outside ``valid``; top-k per image; hard 1 or soft weights."""
        selected = (mask > 0.5 if mask.is_floating_point() else mask.bool()) & valid.bool()
        conf = conf.detach()
        selected = topk_keep(selected, conf, self.cfg.topk)
        if self.cfg.soft:
            return soft_weights(selected, conf, self.soft_normalization)
        return selected.to(conf.dtype)

    @torch.no_grad()
    def forget(self, sample_index) -> None:
        """Reset the per-sample curriculum state of ``sample_index`` (ints or a long tensor) to that of a sample
        never seen (FlexMatch: no class remembered at any pixel; FixMatch and FreeMatch keep nothing per
        sample). Called when a new attempt replaces a sample, e.g. in a reused online replay slot."""
        self.thresholder.forget(torch.as_tensor(sample_index, dtype=torch.long, device=self.device))

    def thresholds(self, raw: bool = False) -> Tensor:
        """Current class thresholds after the lower bound: (2,) global, (H, W, 2) contextual.

        ``raw=True`` keeps the size-1 pixel axes of the global state: (1, 1, 2).
        """
        thr = lower_bound(self.thresholder.class_thresholds(), self.cfg.tau_lb)
        if raw or self.cfg.contextual and self.cfg.variant != "fixmatch":
            return thr
        return thr.reshape(2)

    def state_dict(self) -> dict[str, Tensor]:
        """Tensors only (loadable with ``torch.load(weights_only=True)``)."""
        return self.thresholder.state_dict()

    def load_state_dict(self, state: dict[str, Tensor]) -> None:
        self.thresholder.load_state_dict(state)


def build_pseudo_labeler(cfg: SSLConfig, image_shape: tuple[int, int], num_samples: int,
                         device: torch.device | str = "cpu", **options) -> PseudoLabeler | None:
    """The run's :class:`PseudoLabeler`, or None for ``variant='on'`` (no SSL)."""
    if cfg.variant == "on":
        return None
    return PseudoLabeler(cfg, image_shape, num_samples, device, **options)
