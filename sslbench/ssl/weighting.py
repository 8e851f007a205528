"""The pixel weight lambda of the unlabeled losses (paper, Eq. 2): validity, top-k, soft weighting.

All functions take (B, H, W) tensors in the strong view and work per image without host syncs.
"""

from __future__ import annotations

from typing import Literal

import torch
from torch import Tensor

SoftNormalization = Literal["mean", "max"]


def topk_keep(selected: Tensor, conf: Tensor, k: int | None) -> Tensor:
    """Per image, keep only the ``k`` most confident selected pixels (None = all of them).

    Ties are broken by ``torch.topk``; an image with fewer than ``k`` selected pixels keeps them all.
    """
    if k is None:
        return selected
    b = selected.shape[0]
    flat_sel = selected.reshape(b, -1)
    k = min(int(k), flat_sel.shape[1])
    scores = torch.where(flat_sel, conf.reshape(b, -1), float("-inf"))
    top = scores.topk(k, dim=1).indices
    keep = torch.zeros_like(flat_sel).scatter_(1, top, True)
    return (keep & flat_sel).reshape(selected.shape)


def soft_weights(selected: Tensor, conf: Tensor, normalization: SoftNormalization = "mean") -> Tensor:
    """Softmax of the selected pixels' confidences per image (paper: lambda ∝ exp(Q_hat[I])).

    ``"mean"``: softmax * number of selected pixels, so the mean weight over the selected pixels of
    an image is 1 and the unlabeled loss keeps the scale of hard weighting; since the confidences
    lie in [0.5, 1], every weight lies in (e^-0.5, e^0.5) = (0.61, 1.65), so lambda can exceed 1.
    ``"max"``: divided by the image's largest weight instead, so lambda is in (0, 1] (the paper's
    stated range) with the most confident pixel at 1; the loss shrinks by at most e^-0.5.
    Unselected pixels get 0; an image without selected pixels gets all zeros.
    """
    b = selected.shape[0]
    flat_sel = selected.reshape(b, -1)
    e = torch.where(flat_sel, torch.exp(conf.reshape(b, -1)), 0.0)  # conf <= 1: no overflow
    if normalization == "mean":
        scale = flat_sel.sum(dim=1, keepdim=True).to(e.dtype) / e.sum(dim=1, keepdim=True).clamp_min(1e-30)
    elif normalization == "max":
        scale = 1.0 / e.amax(dim=1, keepdim=True).clamp_min(1e-30)
    else:
        raise ValueError(f"soft normalization must be 'mean' or 'max', got {normalization!r}")
    return (e * scale).reshape(selected.shape)
