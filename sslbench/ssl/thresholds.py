"""Per-class confidence thresholds of FixMatch, FlexMatch and FreeMatch (paper, Eqs. 3-10).

Every thresholder works on the two-class view ``q2 = (1 - Q, Q)`` of a success-probability map
``q`` of shape (B, H, W) and keeps its curriculum state with a class axis of size 2 and two pixel
axes: (1, 1, 2) for the global curriculum, (H, W, 2) for the contextual one. The two versions are
one implementation: the reductions over the batch either also sum the pixel axes (global, kept as
size-1 axes) or keep them (contextual).

Interface of a thresholder::

    update(q, valid, sample_index)  # fold one batch into the curriculum state (no host sync)
    forget(sample_index)            # the samples' own state starts empty again (a reused replay slot)
    class_thresholds() -> (Hs, Ws, 2) float tensor, tau(c) before the lower bound
    state_dict() / load_state_dict(state)  # tensors only
"""

from __future__ import annotations

import torch
from torch import Tensor


# -- two-class view ------------------------------------------------------------------------------


def pseudo_labels(q: Tensor) -> Tensor:
    """Hard pseudo-label ``Q_hat = [q > 0.5]`` (paper, Eq. 2); the argmax of ``(1 - q, q)``."""
    return q > 0.5


def confidence(q: Tensor) -> Tensor:
    """Confidence ``max(q, 1 - q)`` = the max over the class axis of ``(1 - q, q)``."""
    return torch.maximum(q, 1.0 - q)


def two_class(q: Tensor) -> Tensor:
    """The class probabilities ``(1 - q, q)`` on a new last axis."""
    return torch.stack((1.0 - q, q), dim=-1)


def flex_map(x: Tensor) -> Tensor:
    """FlexMatch's convex mapping ``M(x) = x / (2 - x)``: M(0) = 0, M(1) = 1."""
    return x / (2.0 - x)


def _pixel_dims(contextual: bool) -> tuple[int, ...]:
    """Axes of a (B, H, W) tensor that the curriculum reduces over (keepdim for the pixel axes)."""
    return (0,) if contextual else (0, 1, 2)


def _state_shape(contextual: bool, image_shape: tuple[int, int]) -> tuple[int, int]:
    return tuple(image_shape) if contextual else (1, 1)


def _check_state(state: dict, name: str, like: Tensor) -> Tensor:
    if name not in state:
        raise KeyError(f"pseudo-labeler state lacks {name!r}")
    value = state[name]
    if not isinstance(value, Tensor) or tuple(value.shape) != tuple(like.shape):
        got = tuple(value.shape) if isinstance(value, Tensor) else type(value).__name__
        raise ValueError(f"pseudo-labeler state {name!r}: expected shape {tuple(like.shape)}, got {got}")
    return value.to(device=like.device, dtype=like.dtype)


# -- FixMatch ------------------------------------------------------------------------------------


class FixedThreshold:
    """FixMatch (Eq. 3): the same constant ``tau`` for both classes; no state."""

    def __init__(self, tau: float, device: torch.device | str = "cpu"):
        self._tau = torch.full((1, 1, 2), float(tau), device=device)

    def update(self, q: Tensor, valid: Tensor, sample_index: Tensor) -> None:
        return None

    def forget(self, sample_index: Tensor) -> None:
        return None

    def class_thresholds(self) -> Tensor:
        return self._tau

    def state_dict(self) -> dict[str, Tensor]:
        return {}

    def load_state_dict(self, state: dict[str, Tensor]) -> None:
        return None


# -- FlexMatch -----------------------------------------------------------------------------------


class FlexMatchThreshold:
    """FlexMatch (Eqs. 5-6; contextual: Eq. 10, first line).

    ``memory`` (num_samples, H, W) int8 holds, per attempt of the training split and pixel, the
    class last predicted with confidence >= tau there, or -1 while none was (USB's
    ``selected_label``, here per sample and pixel). ``counts`` (H, W, 3) int64 is its histogram
    per pixel over the attempts, in the order (unused, class 0, class 1); it is kept up to date
    incrementally and rebuilt from ``memory`` on load. The learning effect sigma(c) is
    ``counts[..., 1 + c]``, summed over the pixels for the global curriculum.

    beta(c) = sigma(c) / max(sigma(0), sigma(1), n_unused) with warm-up (the not-yet-counted
    entries take part in the normalizer, as USB's ``thresh_warmup``), or / max_c sigma(c) without;
    tau(c) = M(beta(c)) * tau with M(x) = x / (2 - x).
    """

    def __init__(self, tau: float, image_shape: tuple[int, int], num_samples: int, contextual: bool,
                 warmup: bool = True, device: torch.device | str = "cpu"):
        h, w = image_shape
        self.tau = float(tau)
        self.contextual = contextual
        self.warmup = warmup
        self.memory = torch.full((num_samples, h, w), -1, dtype=torch.int8, device=device)
        self.counts = torch.zeros((h, w, 3), dtype=torch.int64, device=device)
        self.counts[..., 0] = num_samples

    def update(self, q: Tensor, valid: Tensor, sample_index: Tensor) -> None:
        idx = sample_index.to(self.memory.device).long()
        old = self.memory[idx]  # (B, H, W) int8, read before any write
        confident = valid & (confidence(q) >= self.tau)
        # Rows are applied in batch order, as one step per row would: at each pixel the last row of
        # the same sample that was confident there wins. All rows of a sample get the same result.
        order = torch.arange(idx.shape[0], device=idx.device)
        same = idx[:, None] == idx[None, :]  # (B, B)
        confident_row = torch.where(confident, order[:, None, None], -1)  # (B, H, W)
        winner = torch.where(same[:, :, None, None], confident_row[None], -1).amax(dim=1)  # (B, H, W)
        labels = pseudo_labels(q).to(torch.int8).gather(0, winner.clamp_min(0))
        new = torch.where(winner >= 0, labels, old)
        once = (torch.where(same, order[None, :], -1).amax(dim=1) == order).to(torch.int64)  # count once
        self.memory[idx] = new  # duplicate rows write identical values
        self.counts += _histogram(new, once) - _histogram(old, once)

    def forget(self, sample_index: Tensor) -> None:
        """Empty the memory of these samples (-1 at every pixel, counted as unused again): a new attempt
        that takes over a sample's row (a reused online replay slot) starts without the old one's classes."""
        idx = torch.as_tensor(sample_index, device=self.memory.device).long().reshape(-1)
        old = self.memory[idx]
        order = torch.arange(idx.shape[0], device=idx.device)
        once = (torch.where(idx[:, None] == idx[None, :], order[None, :], -1).amax(dim=1) == order).to(torch.int64)
        blank = torch.full_like(old, -1)
        self.memory[idx] = blank
        self.counts += _histogram(blank, once) - _histogram(old, once)

    def sigma(self) -> Tensor:
        """Counts (Hs, Ws, 3) in the order (unused, class 0, class 1), summed over pixels if global."""
        if self.contextual:
            return self.counts
        return self.counts.sum(dim=(0, 1), keepdim=True)

    def class_thresholds(self) -> Tensor:
        counts = self.sigma().to(torch.float32)
        sigma = counts[..., 1:]
        norm_from = counts if self.warmup else sigma
        beta = sigma / norm_from.amax(dim=-1, keepdim=True).clamp_min(1.0)
        return flex_map(beta) * self.tau

    def state_dict(self) -> dict[str, Tensor]:
        return {"flexmatch_memory": self.memory.clone()}

    def load_state_dict(self, state: dict[str, Tensor]) -> None:
        self.memory = _check_state(state, "flexmatch_memory", self.memory).clone()
        weight = torch.ones(self.memory.shape[0], dtype=torch.int64, device=self.memory.device)
        self.counts = _histogram(self.memory, weight)


def _histogram(labels: Tensor, weight: Tensor) -> Tensor:
    """Per-pixel histogram (H, W, 3) of int labels in {-1, 0, 1} over rows, each row weighted."""
    values = torch.arange(-1, 2, device=labels.device, dtype=labels.dtype)
    hits = (labels[..., None] == values).to(torch.int64)  # (B, H, W, 3)
    return (hits * weight[:, None, None, None]).sum(dim=0)


# -- FreeMatch -----------------------------------------------------------------------------------


class FreeMatchThreshold:
    """FreeMatch self-adaptive thresholds (Eqs. 7-9; contextual: Eq. 10, second and third lines).

    tau_t = m * tau_t + (1 - m) * mean(max_c q2),   p_t(c) = m * p_t(c) + (1 - m) * mean(q2(c)),
    both starting at 1/2, the means over the valid pixels of the batch (global) or over the batch
    per pixel (contextual; a pixel with no valid sample in the batch keeps its state);
    tau(c) = p_t(c) / max_c p_t * tau_t. Updated before masking, on the same batch, as in USB.
    """

    def __init__(self, momentum: float, image_shape: tuple[int, int], contextual: bool,
                 device: torch.device | str = "cpu"):
        shape = _state_shape(contextual, image_shape)
        self.momentum = float(momentum)
        self.contextual = contextual
        self.tau_t = torch.full(shape, 0.5, device=device)
        self.p_t = torch.full((*shape, 2), 0.5, device=device)

    def update(self, q: Tensor, valid: Tensor, sample_index: Tensor) -> None:
        dims = _pixel_dims(self.contextual)
        weight = valid.to(self.tau_t.dtype)
        count = weight.sum(dim=dims)  # () or (H, W)
        seen = count > 0
        denom = count.clamp_min(1.0)
        mean_conf = (confidence(q) * weight).sum(dim=dims) / denom
        mean_p = (two_class(q) * weight[..., None]).sum(dim=dims) / denom[..., None]
        shape = self.tau_t.shape
        m = self.momentum
        self.tau_t = torch.where(seen.reshape(shape), m * self.tau_t + (1 - m) * mean_conf.reshape(shape),
                                 self.tau_t)
        self.p_t = torch.where(seen.reshape(*shape, 1), m * self.p_t + (1 - m) * mean_p.reshape(*shape, 2),
                               self.p_t)

    def forget(self, sample_index: Tensor) -> None:
        """Nothing to forget: FreeMatch's state is an average over batches, not kept per sample."""
        return None

    def class_thresholds(self) -> Tensor:
        return self.p_t / self.p_t.amax(dim=-1, keepdim=True) * self.tau_t[..., None]

    def state_dict(self) -> dict[str, Tensor]:
        return {"freematch_tau_t": self.tau_t.clone(), "freematch_p_t": self.p_t.clone()}

    def load_state_dict(self, state: dict[str, Tensor]) -> None:
        self.tau_t = _check_state(state, "freematch_tau_t", self.tau_t).clone()
        self.p_t = _check_state(state, "freematch_p_t", self.p_t).clone()


# -- composition ---------------------------------------------------------------------------------


def lower_bound(thresholds: Tensor, tau_lb: float | None) -> Tensor:
    """``tau(c) = max(tau(c), tau_lb)`` (paper, Contextual Curriculum: lower-bounded threshold)."""
    return thresholds if tau_lb is None else thresholds.clamp_min(float(tau_lb))


def pixel_thresholds(class_thr: Tensor, q: Tensor) -> Tensor:
    """The threshold of each pixel's predicted class: ``tau(argmax q2)`` (B, H, W), Eq. 4."""
    return torch.where(pseudo_labels(q), class_thr[..., 1], class_thr[..., 0])
