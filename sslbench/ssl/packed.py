"""The pseudo-labelers of a pack of runs (``sslbench.train.packed``), batched over the runs.

``PackedPseudoLabeler(labelers, image_shape, device)`` takes each run's own :class:`PseudoLabeler` (None for
variant ``on``) and computes what their ``select`` / ``above_lower_bound`` / ``weights`` compute, for every run
at once, on tensors with a leading run axis: ``q``, ``valid`` (P, B, H, W), ``sample_index`` (P, B).

- The curriculum state of the runs of one kind (FlexMatch with the same ``contextual`` and warm-up, FreeMatch
  with the same ``contextual``) is stacked; the thresholders' own ``update`` and ``class_thresholds`` run on it
  under ``torch.func.vmap`` (the single-run code, so a change there shows up here). Each run's thresholder
  object keeps views of its rows of the stacked state, so ``labeler.state_dict()`` of a run (its checkpoint)
  is always current.
- Per-run options are tensors over the run axis: the lower bound (``-inf`` for none), the thresholds
  (``+inf`` for an ON run in the pack: it selects nothing), FixMatch's tau. Top-k and soft weighting apply
  :func:`sslbench.ssl.weighting.topk_keep` / :func:`~sslbench.ssl.weighting.soft_weights` to the rows of each
  distinct ``k`` / normalization (per image, as in a single run; ``torch.topk`` picks its own ties, so rows with
  different ``k`` are not merged into one call).

No host-device synchronization (the row sets are index tensors made once).
"""

from __future__ import annotations

import torch
from torch import Tensor
from torch.func import vmap

from sslbench.ssl.labeler import PseudoLabeler
from sslbench.ssl.thresholds import (
    FixedThreshold,
    FlexMatchThreshold,
    FreeMatchThreshold,
    confidence,
    pixel_thresholds,
)
from sslbench.ssl.weighting import soft_weights, topk_keep


def _instance(cls, **attributes):
    """A thresholder of class ``cls`` around the given state (inside vmap: one run's slice of the stack)."""
    obj = cls.__new__(cls)
    obj.__dict__.update(attributes)
    return obj


def _flex_step(memory: Tensor, counts: Tensor, q: Tensor, valid: Tensor, index: Tensor, tau: Tensor, *,
               contextual: bool, warmup: bool) -> Tensor:
    """One run's FlexMatch update (in place on ``memory`` and ``counts``), then its class thresholds."""
    t = _instance(FlexMatchThreshold, memory=memory, counts=counts, tau=tau, contextual=contextual, warmup=warmup)
    t.update(q, valid, index)
    return t.class_thresholds()


def _free_step(tau_t: Tensor, p_t: Tensor, q: Tensor, valid: Tensor, *, momentum: float,
               contextual: bool) -> tuple[Tensor, Tensor, Tensor]:
    """One run's FreeMatch update, then its class thresholds: ``(thresholds, tau_t, p_t)``."""
    t = _instance(FreeMatchThreshold, tau_t=tau_t, p_t=p_t, momentum=momentum, contextual=contextual)
    t.update(q, valid, None)
    return t.class_thresholds(), t.tau_t, t.p_t


class _Group:
    """The runs of one thresholder kind: their rows in the pack and their stacked state."""

    def __init__(self, kind: str, rows: list[int], thresholders: list, device: torch.device, **flags):
        self.kind, self.rows, self.flags = kind, rows, flags
        self.index = torch.tensor(rows, dtype=torch.long, device=device)
        self.thresholders = thresholders
        if kind == "fixmatch":
            self.tau = torch.stack([t.class_thresholds() for t in thresholders])  # (F, 1, 1, 2)
        elif kind == "flexmatch":
            n_max = max(t.memory.shape[0] for t in thresholders)
            h, w = thresholders[0].memory.shape[1:]
            self.memory = torch.full((len(rows), n_max, h, w), -1, dtype=torch.int8, device=device)
            self.counts = torch.stack([t.counts for t in thresholders]).to(device)
            self.tau = torch.tensor([t.tau for t in thresholders], device=device)
            for f, t in enumerate(thresholders):
                n = t.memory.shape[0]
                self.memory[f, :n] = t.memory
                t.memory, t.counts = self.memory[f, :n], self.counts[f]  # views: the run's state_dict stays current
        else:  # freematch
            self.tau_t = torch.stack([t.tau_t for t in thresholders]).to(device)
            self.p_t = torch.stack([t.p_t for t in thresholders]).to(device)
            for f, t in enumerate(thresholders):
                t.tau_t, t.p_t = self.tau_t[f], self.p_t[f]

    def step(self, q: Tensor, valid: Tensor, index: Tensor) -> Tensor:
        """Update the group's state with its rows of the batch; its class thresholds (F, Hs, Ws, 2)."""
        if self.kind == "fixmatch":
            return self.tau
        q, valid, index = q[self.index], valid[self.index], index[self.index]
        if self.kind == "flexmatch":
            return vmap(lambda *a: _flex_step(*a, **self.flags))(self.memory, self.counts, q, valid, index, self.tau)
        thr, tau_t, p_t = vmap(lambda *a: _free_step(*a, **self.flags))(self.tau_t, self.p_t, q, valid)
        self.tau_t.copy_(tau_t)  # in place: the runs' thresholders hold views of these
        self.p_t.copy_(p_t)
        return thr


class PackedPseudoLabeler:
    """What each run's :class:`PseudoLabeler` computes, for the P runs of a pack at once (module docstring).

    ``labelers[r]`` is run r's labeler (None for an ON run); they keep working as the runs' state (their
    ``state_dict()`` is what a run's checkpoint stores) and must not be updated on their own meanwhile."""

    def __init__(self, labelers: list[PseudoLabeler | None], image_shape: tuple[int, int],
                 device: torch.device | str):
        self.device = torch.device(device)
        self.labelers = labelers
        self.image_shape = (int(image_shape[0]), int(image_shape[1]))
        self.num_runs = p = len(labelers)
        ssl = [lab is not None for lab in labelers]
        self.ssl = torch.tensor(ssl, device=self.device)
        lbs = [lab.cfg.tau_lb if lab is not None and lab.cfg.tau_lb is not None else None for lab in labelers]
        self.lower = torch.tensor([float("-inf") if v is None else float(v) for v in lbs],
                                  device=self.device).view(p, 1, 1, 1)
        #: the runs whose threshold-above-tau_lb figure applies (PseudoLabeler.above_lower_bound's rule)
        self.has_lower_bound = [lab is not None and lb is not None and lab.cfg.variant != "fixmatch"
                                for lab, lb in zip(labelers, lbs)]
        kinds: dict[tuple, list[int]] = {}
        for r, lab in enumerate(labelers):
            if lab is None:
                continue
            t = lab.thresholder
            if isinstance(t, FixedThreshold):
                key = ("fixmatch",)
            elif isinstance(t, FlexMatchThreshold):
                key = ("flexmatch", ("contextual", t.contextual), ("warmup", t.warmup))
            elif isinstance(t, FreeMatchThreshold):
                key = ("freematch", ("contextual", t.contextual), ("momentum", t.momentum))
            else:
                raise TypeError(f"packed pseudo-labeler: no batched form of {type(t).__name__}")
            kinds.setdefault(key, []).append(r)
        self.groups = [_Group(key[0], rows, [labelers[r].thresholder for r in rows], self.device, **dict(key[1:]))
                       for key, rows in kinds.items()]
        self.topk = self._row_sets([lab.cfg.topk if lab is not None else None for lab in labelers])
        self.soft = self._row_sets([lab.soft_normalization if lab is not None and lab.cfg.soft else None
                                    for lab in labelers])

    def _row_sets(self, values: list) -> list[tuple[object, Tensor | None]]:
        """``(value, rows)`` per distinct value other than None; rows None when every run has it."""
        out = []
        for v in dict.fromkeys(x for x in values if x is not None):
            rows = [r for r, x in enumerate(values) if x == v]
            out.append((v, None if len(rows) == self.num_runs else torch.tensor(rows, device=self.device)))
        return out

    @torch.no_grad()
    def _class_thresholds(self, q: Tensor, valid: Tensor, sample_index: Tensor) -> Tensor:
        """Update every run's curriculum; the class thresholds before the lower bound, (P, H, W, 2)."""
        h, w = self.image_shape
        thr = torch.full((self.num_runs, h, w, 2), float("inf"), device=self.device, dtype=q.dtype)
        for g in self.groups:
            thr[g.index] = g.step(q, valid, sample_index).to(q.dtype).expand(len(g.rows), h, w, 2)
        return thr

    @torch.no_grad()
    def select(self, q: Tensor, valid: Tensor, sample_index: Tensor) -> tuple[Tensor, Tensor]:
        """``PseudoLabeler.select`` of every run: update the curriculum with the batch, then threshold. Returns
        the mask (P, B, H, W) bool (nothing for an ON run) and the fraction of ``valid`` pixels whose threshold
        before the lower bound exceeds tau_lb (P,) (``above_lower_bound``; meaningful where
        :attr:`has_lower_bound`)."""
        q = q.detach()
        valid = valid.bool()
        raw = self._class_thresholds(q, valid, sample_index)[:, None]  # (P, 1, H, W, 2)
        thr = pixel_thresholds(torch.maximum(raw, self.lower[..., None]), q)  # lower_bound, per run
        mask = valid & (confidence(q) >= thr)
        above = (pixel_thresholds(raw, q) > self.lower) & valid
        fraction_above = above.sum(dim=(1, 2, 3)) / valid.sum(dim=(1, 2, 3)).clamp_min(1)
        return mask, fraction_above

    @torch.no_grad()
    def weights(self, mask: Tensor, conf: Tensor, valid: Tensor) -> Tensor:
        """``PseudoLabeler.weights`` of every run: lambda (P, B, H, W)."""
        selected = mask.bool() & valid.bool()
        conf = conf.detach()
        kept = selected
        for k, rows in self.topk:
            kept = _on_rows(lambda s, c, k=k: topk_keep(s, c, k), kept, conf, rows, base=kept)
        lam = kept.to(conf.dtype)
        for normalization, rows in self.soft:
            lam = _on_rows(lambda s, c, n=normalization: soft_weights(s, c, n), kept, conf, rows, base=lam)
        return lam


def _on_rows(fn, selected: Tensor, conf: Tensor, rows: Tensor | None, base: Tensor) -> Tensor:
    """``base`` with its ``rows`` (all when None) replaced by ``fn`` of those runs' images, one image per
    (run, sample): ``fn`` takes and returns (N, H, W)."""
    if rows is None:
        return fn(selected.flatten(0, 1), conf.flatten(0, 1)).view(base.shape)
    out = base.clone()
    sub = fn(selected[rows].flatten(0, 1), conf[rows].flatten(0, 1))
    out[rows] = sub.view(rows.shape[0], *base.shape[1:]).to(base.dtype)
    return out
