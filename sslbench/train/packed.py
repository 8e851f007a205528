"""Many runs in one process: a pack of runs trained as one batched model (``sslbench ablate --engine packed``).

Runs that share the network, the batch size, the data and the optimizer settings train together, one step of
every run at a time. Each run keeps everything that makes it the run it is alone:

- **parameters** stacked along a new leading run axis (``params[name]`` (P, ...)), the EMA network likewise;
- **optimizer state**: one Adam over the stacked tensors is exactly P Adams (Adam and its weight decay are
  elementwise; every run of a pack has taken the same number of steps, so the bias corrections agree);
- **randomness**: each run's shuffle and generator (:func:`sslbench.train.loop.epoch_randomness`, seeded by its
  own seed and epoch) and the same draws in the same order as :func:`sslbench.train.step.train_step` takes
  them (:func:`draw_run`); the draws of all runs are joined and applied to the batch of all runs at once;
- **pseudo-labeler state**: :class:`sslbench.ssl.packed.PackedPseudoLabeler`; per-run options (variant, tau,
  tau_lb, soft, contextual, top-k) are tensors over the run axis or index sets of runs, not Python branches;
- **train size and epochs**: each run walks its own epochs over the first ``train_size`` attempts of the shared
  split; a run that ends (or diverges) leaves the pack at its epoch's end.

The step itself (:func:`packed_step`) is ``train_step`` with a run axis: the per-sample parts (augmentation,
the matching, the labeled inputs) run on the (P*B) batch of all runs through the same functions, the losses
(:func:`sslbench.train.step.labeled_losses` / ``unlabeled_losses``) and heads run per run under
``torch.func.vmap`` of the model's own methods, and the encoder runs as grouped convolutions (run r's channels
are the r-th group of every convolution and GroupNorm; :func:`grouped_encode`). ``vmap`` of ``ConvSAC.encode``
(``mode="vmap"``) computes the same with the model's own code, but reshapes the maps to and from the grouped
layout around every layer: the encoder's forward+backward took 1.3-1.6x as long on a CPU (packs of 4 and 16 at
32x32), a whole pack step 1.08-1.15x (``sslbench bench``: ``train.packed_vmap_vs_grouped``). The default
``mode="auto"`` takes the grouped form wherever it knows every encoder layer (:func:`grouped_supported`) and
vmap otherwise. Every run's per-epoch work (evaluation, metrics line, checkpoint, result) is the single-run
code (:class:`sslbench.train.loop.Run`) on that run's unstacked networks, so a packed run's directory is the
one a single run writes, resumable by either engine.

Equivalence: a packed run's numbers equal the run alone up to float32 rounding (the batched kernels sum in
another order), which tests/test_train_packed.py bounds for every variant; resuming a pack from its runs'
checkpoints continues exactly as the uninterrupted pack.
"""

from __future__ import annotations

import copy
import math
import time
import warnings
from dataclasses import dataclass, replace
from typing import Any

import torch
import torch.nn.functional as F
from torch import Tensor, nn
from torch.func import functional_call, vmap

from sslbench.errors import UserError
from sslbench.model.convsac import ConvSAC
from sslbench.train import losses
from sslbench.train.config import SSLConfig, TrainConfig
from sslbench.train.step import (
    Batch,
    Learner,
    actor_trains,
    labeled_inputs,
    labeled_losses,
    one_hot_pixels,
    original_to_strong,
    unlabeled_losses,
    update_ema,
    weak_to_original,
)

#: optimizers whose update is elementwise, so that one over stacked tensors is one per run
ELEMENTWISE_OPTIMIZERS = (torch.optim.Adam, torch.optim.AdamW, torch.optim.SGD)
#: config keys a run may differ in from the others of its pack (everything else must be equal)
PER_RUN_KEYS = ("seed", "train_size", "epochs", "threads")
PER_RUN_SSL_KEYS = ("variant", "tau", "tau_lb", "soft", "contextual", "topk", "freematch_momentum",
                    "flexmatch_warmup", "soft_normalization")


def pack_key(cfg: TrainConfig) -> str:
    """What runs of one pack must share: the config without the keys a run may have of its own (its seed,
    train size, epochs, augmentation draws' ranges and pseudo-labeler options). Runs whose train size is not a
    multiple of the batch size end their epochs with a shorter batch: they pack only with runs of the same size."""
    import json

    d = cfg.model_dump(mode="json")
    for key in PER_RUN_KEYS:
        d.pop(key)
    for key in PER_RUN_SSL_KEYS:
        d["ssl"].pop(key)
    if cfg.ssl.variant == "on":  # an ON run uses no SSL setting: it packs with SSL runs of the default ones
        d["ssl"] = {k: v for k, v in SSLConfig().model_dump(mode="json").items() if k not in PER_RUN_SSL_KEYS}
    d.pop("augment")
    d["labeled_view"] = cfg.augment.labeled_view
    d["ragged_train_size"] = cfg.train_size if cfg.train_size and cfg.train_size % cfg.optim.batch_size else None
    return json.dumps(d, sort_keys=True)


# ----------------------------------------------------------------------------------------------- network


class _Call(nn.Module):
    """``forward(fn, *args) = fn(net, *args)``: runs any method of ``net`` through ``functional_call``."""

    def __init__(self, net: ConvSAC):
        super().__init__()
        self.net = net

    def forward(self, fn, *args):
        return fn(self.net, *args)


#: the encoder layers :func:`grouped_encode` has a grouped form of
GROUPED_LAYERS = (nn.Conv2d, nn.GroupNorm, nn.ReLU)


def grouped_supported(template: ConvSAC) -> bool:
    """Whether :func:`grouped_encode` knows every layer of the encoder's blocks (zero-padded convolutions,
    GroupNorm, ReLU) and its structure (down and up blocks of layers, a 1x1 ``out`` convolution)."""
    enc = getattr(template, "encoder", None)
    if enc is None or not all(hasattr(enc, a) for a in ("down", "up", "out", "normalize")):
        return False
    layers = [layer for block in [*enc.down, *enc.up] for layer in block]
    return (all(isinstance(layer, GROUPED_LAYERS) for layer in layers)
            and all(layer.padding_mode == "zeros" for layer in layers if isinstance(layer, nn.Conv2d))
            and isinstance(enc.out, nn.Conv2d) and enc.out.kernel_size == (1, 1))


def _grouped_block(block: nn.Sequential, prefix: str, p: dict[str, Tensor], x: Tensor, runs: int) -> Tensor:
    """A block of the encoder (3x3 convolutions, GroupNorm, ReLU) on (B, P*C, H, W) maps, as grouped ops."""
    for i, layer in enumerate(block):
        name = f"{prefix}{i}"
        if isinstance(layer, nn.Conv2d) and layer.padding_mode == "zeros":
            w, b = p[f"{name}.weight"], p[f"{name}.bias"]
            x = F.conv2d(x, w.flatten(0, 1), b.flatten(), layer.stride, layer.padding, layer.dilation,
                         runs * layer.groups)
        elif isinstance(layer, nn.GroupNorm):
            x = F.group_norm(x, runs * layer.num_groups, p[f"{name}.weight"].flatten(), p[f"{name}.bias"].flatten(),
                             layer.eps)
        elif isinstance(layer, nn.ReLU):
            x = F.relu(x, inplace=layer.inplace)
        else:
            raise NotImplementedError(f"packed encoder: no grouped form of {type(layer).__name__} ({name}); "
                                      "use mode='vmap'")
    return x


def _cat_runs(a: Tensor, b: Tensor, runs: int) -> Tensor:
    """Per run, ``cat([a, b], channels)`` of (B, P*Ca, H, W) and (B, P*Cb, H, W) maps."""
    n, _, h, w = a.shape
    return torch.cat([a.view(n, runs, -1, h, w), b.view(n, runs, -1, h, w)], dim=2).view(n, -1, h, w)


def grouped_encode(template: ConvSAC, p: dict[str, Tensor], states: Tensor) -> Tensor:
    """``ConvSAC.encode`` of P networks (stacked ``p``) on their own states (P, B, 7, H, W) -> (P, B, E, H, W):
    ``PixelEncoder.features`` with every convolution grouped by run (run r's channels are the r-th group), then
    the 1x1 layer to the embedding as one batched product. The embedding is channel-major per run, as
    ``encode``'s (so the heads read their pixel columns without a copy)."""
    enc = template.encoder
    runs, n, c, h, w = states.shape
    x = enc.normalize(states.flatten(0, 1))  # per sample: the module's own normalization
    x = x.view(runs, n, c, h, w).transpose(0, 1).reshape(n, runs * c, h, w)
    skips = []
    for i, block in enumerate(enc.down):
        if i > 0:
            x = F.max_pool2d(x, 2, ceil_mode=True)
        x = _grouped_block(block, f"encoder.down.{i}.", p, x, runs)
        skips.append(x)
    for j, (block, skip) in enumerate(zip(enc.up, reversed(skips[:-1]))):
        x = F.interpolate(x, size=skip.shape[-2:], mode="nearest")
        x = _grouped_block(block, f"encoder.up.{j}.", p, _cat_runs(x, skip, runs), runs)
    ch, hh, ww = x.shape[1] // runs, x.shape[-2], x.shape[-1]
    columns = x.view(n, runs, ch, hh * ww).permute(1, 2, 0, 3).reshape(runs, ch, n * hh * ww)
    emb = torch.bmm(p["encoder.out.weight"].flatten(2), columns).add_(p["encoder.out.bias"][:, :, None])
    if enc.state_skip:  # the pixel's own normalized state beside its embedding, as PixelEncoder.forward
        own = enc.normalize(states.flatten(0, 1)).view(runs, n, c, h * w).permute(0, 2, 1, 3).reshape(runs, c, -1)
        emb = torch.cat([emb, own], dim=1)
    return emb.view(runs, -1, n, hh, ww).transpose(1, 2)


class PackedNet:
    """The P networks of a pack as functions of their stacked parameters: :meth:`encode` (grouped
    convolutions or vmap) and :meth:`call` (any ConvSAC method, per run, under vmap).

    ``mode``: ``"grouped"`` (:func:`grouped_encode`), ``"vmap"`` (``vmap`` of ``ConvSAC.encode`` itself) or
    ``"auto"``: grouped where :func:`grouped_supported`, else vmap (an encoder with a layer the grouped form
    does not know still trains, the slower way)."""

    def __init__(self, template: ConvSAC, mode: str = "auto"):
        if mode not in ("auto", "grouped", "vmap"):
            raise ValueError(f"packed network mode must be 'auto', 'grouped' or 'vmap', not {mode!r}")
        if mode == "auto":
            mode = "grouped" if grouped_supported(template) else "vmap"
        self.template = copy.deepcopy(template).to("meta")
        self.mode = mode
        self._call = _Call(self.template)

    def call(self, fn, p: dict[str, Tensor], buffers: dict[str, Tensor], *args, in_dims=0):
        """``fn(net_r, *args_r)`` for every run r, vmapped: ``args`` carry the run axis first (``in_dims``)."""
        def one(pp, bb, *a):
            return functional_call(self._call, ({f"net.{k}": v for k, v in pp.items()},
                                                {f"net.{k}": v for k, v in bb.items()}), (fn, *a))

        dims = in_dims if isinstance(in_dims, tuple) else (in_dims,) * len(args)
        with warnings.catch_warnings():  # the critic's in-place addmm_ runs per run under vmap (a loop over P)
            warnings.filterwarnings("ignore", message="There is a performance drop because we have not yet")
            return vmap(one, in_dims=(0, 0, *dims))(p, buffers, *args)

    def encode(self, p: dict[str, Tensor], buffers: dict[str, Tensor], states: Tensor) -> Tensor:
        """Pixel embeddings (P, B, E, H, W) of states (P, B, 7, H, W)."""
        if self.mode == "grouped":
            return grouped_encode(self.template, p, states)
        return self.call(lambda net, s: net.encode(s), p, buffers, states)


# ----------------------------------------------------------------------------------------------- learner


class _Tensors:
    """Stacked tensors as a module-like object for :func:`sslbench.train.step.update_ema`."""

    def __init__(self, params: list[Tensor], buffers: list[Tensor]):
        self._params, self._buffers = params, buffers

    def parameters(self) -> list[Tensor]:
        return self._params

    def buffers(self) -> list[Tensor]:
        return self._buffers


def _stack_optimizer_states(states: list[dict]) -> dict:
    """One state dict over stacked parameters from the runs' state dicts (a scalar, Adam's step, must agree)."""
    first = states[0]
    out = {"state": {}, "param_groups": copy.deepcopy(first["param_groups"])}
    for i, entry in first["state"].items():
        out["state"][i] = {}
        for key, value in entry.items():
            values = [s["state"][i][key] for s in states]
            if isinstance(value, Tensor) and value.dim() > 0:
                out["state"][i][key] = torch.stack(values)
            else:
                if any(not torch.equal(torch.as_tensor(v), torch.as_tensor(value)) for v in values):
                    raise ValueError(f"packed optimizer: runs differ in {key!r}; only runs at the same step pack")
                out["state"][i][key] = value
    if any(set(s["state"]) != set(first["state"]) for s in states):
        raise ValueError("packed optimizer: runs at different steps cannot share one optimizer")
    return out


def _run_optimizer_state(stacked: dict, r: int) -> dict:
    """Run ``r``'s optimizer state dict out of the stacked one."""
    state = {i: {k: (v[r].clone() if isinstance(v, Tensor) and v.dim() > 0 else
                     (v.clone() if isinstance(v, Tensor) else v)) for k, v in entry.items()}
             for i, entry in stacked["state"].items()}
    return {"state": state, "param_groups": copy.deepcopy(stacked["param_groups"])}


def _stacked(modules: list[nn.Module], kind: str) -> dict[str, Tensor]:
    """``{name: (P, ...)}`` of the modules' parameters or buffers, stacked (new tensors)."""
    items = [dict(m.named_parameters() if kind == "parameters" else m.named_buffers()) for m in modules]
    return {name: torch.stack([d[name].detach() for d in items]) for name in items[0]}


def _names(net: nn.Module, params: list[nn.Parameter]) -> list[str]:
    by_id = {id(p): name for name, p in net.named_parameters()}
    return [by_id[id(p)] for p in params]


def _stacked_optimizer(template: torch.optim.Optimizer, params: list[Tensor], states: list[dict]):
    if type(template) not in ELEMENTWISE_OPTIMIZERS:
        raise NotImplementedError(f"packed training needs an elementwise optimizer, not {type(template).__name__}")
    opt = type(template)(params, **template.defaults)
    opt.load_state_dict(_stack_optimizer_states(states))
    return opt


class PackedLearner:
    """The :class:`~sslbench.train.step.Learner` of every run of a pack, stacked (module docstring).

    ``learners[r]`` stays run r's own learner: :meth:`sync` copies the run's current state into it (for its
    evaluation and checkpoint); its pseudo-labeler is live (it holds views of the stacked state)."""

    def __init__(self, learners: list[Learner], mode: str = "auto"):
        from sslbench.ssl.packed import PackedPseudoLabeler

        first = learners[0]
        if len({pack_key(lrn.cfg) for lrn in learners}) > 1:
            raise ValueError("packed learner: these runs cannot share a pack (see pack_key)")
        if any(lrn.anchor is not None for lrn in learners):
            raise ValueError("packed learner: no warm-start anchor (optim.anchor_weight) in packed training")
        self.learners = learners
        self.cfg = first.cfg
        self.cfgs = [lrn.cfg for lrn in learners]
        self.num_runs = len(learners)
        self.device = next(first.net.parameters()).device
        self.net = PackedNet(first.net, mode)
        self.names = [n for n, _ in first.net.named_parameters()]
        self.buffer_names = [n for n, _ in first.net.named_buffers()]
        self.actor_names = _names(first.net, first.net.actor_parameters())
        self.critic_names = _names(first.net, first.net.critic_parameters())

        nets, emas = [lrn.net for lrn in learners], [lrn.ema for lrn in learners]
        self.params = {n: t.requires_grad_() for n, t in _stacked(nets, "parameters").items()}
        self.ema = _stacked(emas, "parameters")
        self.buffers = _stacked(nets, "buffers")
        self.ema_buffers = _stacked(emas, "buffers")
        self.critic_opt = _stacked_optimizer(first.critic_opt, [self.params[n] for n in self.critic_names],
                                             [lrn.critic_opt.state_dict() for lrn in learners])
        actor_states = [lrn.actor_opt.state_dict() for lrn in learners]
        if not actor_trains(first.actor_opt):  # never stepped, by either engine: no state to stack (a checkpoint
            actor_states = [{**st, "state": {}} for st in actor_states]  # made before the skip may hold some)
        self.actor_opt = _stacked_optimizer(first.actor_opt, [self.params[n] for n in self.actor_names],
                                            actor_states)
        self.log_alpha = torch.stack([lrn.log_alpha.detach() for lrn in learners]).clone()
        self.alpha_opt = None
        if first.alpha_opt is not None:
            self.log_alpha.requires_grad_()
            self.alpha_opt = _stacked_optimizer(first.alpha_opt, [self.log_alpha],
                                                [lrn.alpha_opt.state_dict() for lrn in learners])
        self.target_entropy = first.target_entropy
        self.ssl_runs = [r for r, lrn in enumerate(learners) if lrn.labeler is not None]
        #: the pack-wide SSL settings (pseudo-label network, unlabeled weight), the SSL runs'
        self.ssl_cfg = learners[self.ssl_runs[0]].cfg.ssl if self.ssl_runs else first.cfg.ssl
        self.all_ssl = len(self.ssl_runs) == self.num_runs
        self.ssl_rows = torch.tensor(self.ssl_runs, dtype=torch.long, device=self.device)
        self.ssl_mask = torch.tensor([lrn.labeler is not None for lrn in learners], device=self.device)
        self.labeler = None
        if self.ssl_runs:
            shape = tuple(learners[self.ssl_runs[0]].labeler.image_shape)
            self.labeler = PackedPseudoLabeler([learners[r].labeler for r in self.ssl_runs], shape, self.device)

    def ssl_part(self, x: Tensor) -> Tensor:
        """The SSL runs' rows of a tensor with the run axis first."""
        return x if self.all_ssl else x[self.ssl_rows]

    def ssl_params(self, which: dict[str, Tensor]) -> dict[str, Tensor]:
        return which if self.all_ssl else {k: v[self.ssl_rows] for k, v in which.items()}

    @torch.no_grad()
    def sync(self, r: int) -> Learner:
        """Copy run r's current networks, optimizer states and temperature into its own learner."""
        lrn = self.learners[r]
        for name, p in lrn.net.named_parameters():
            p.copy_(self.params[name][r])
        for name, p in lrn.ema.named_parameters():
            p.copy_(self.ema[name][r])
        for name, b in lrn.net.named_buffers():
            b.copy_(self.buffers[name][r])
        for name, b in lrn.ema.named_buffers():
            b.copy_(self.ema_buffers[name][r])
        lrn.critic_opt.load_state_dict(_run_optimizer_state(self.critic_opt.state_dict(), r))
        lrn.actor_opt.load_state_dict(_run_optimizer_state(self.actor_opt.state_dict(), r))
        lrn.log_alpha.copy_(self.log_alpha[r])
        if self.alpha_opt is not None:
            lrn.alpha_opt.load_state_dict(_run_optimizer_state(self.alpha_opt.state_dict(), r))
        return lrn

    def without(self, leaving: list[int], mode: str | None = None) -> "PackedLearner | None":
        """The pack of the other runs (their learners synced first), or None when none is left."""
        keep = [r for r in range(self.num_runs) if r not in set(leaving)]
        if not keep:
            return None
        return PackedLearner([self.sync(r) for r in keep], mode or self.net.mode)


# ----------------------------------------------------------------------------------------------- step


@dataclass
class RunDraws:
    """One run's random numbers of one step, in the order ``train_step`` draws them."""

    weak: Any  # augment.WeakDraws | None
    labeled: Tensor  # (B, 3, 1, 1): the labeled actor sample's noise
    strong: Any = None  # augment.StrongDraws | None (SSL runs)
    unlabeled: Tensor | None = None  # (B, 3, H, W): the unlabeled actor sample's noise


def draw_run(cfg: TrainConfig, b: int, shape: tuple[int, int], gen: torch.Generator, ssl: bool,
             device: torch.device) -> RunDraws:
    """Every random number one step of this run takes from its generator ``gen``, in ``train_step``'s order:
    the weak view (when used), the labeled actor sample, then for SSL the strong view and the unlabeled actor
    sample (``ConvSAC.sample``'s standard normal, of the shape it would draw)."""
    from sslbench import augment

    need_weak = ssl or cfg.augment.labeled_view == "weak"
    weak = augment.draw_weak(b, shape, gen, cfg.augment, device) if need_weak else None
    labeled = torch.randn((b, 3, 1, 1), generator=gen, device=device)
    if not ssl:
        return RunDraws(weak, labeled)
    strong = augment.draw_strong(b, shape, gen, cfg.augment, device)
    unlabeled = torch.randn((b, 3, *shape), generator=gen, device=device)
    return RunDraws(weak, labeled, strong, unlabeled)


def _unflat(x: Tensor, runs: int) -> Tensor:
    return x.view(runs, -1, *x.shape[1:])


def packed_step(pk: PackedLearner, batch: Batch, draws: list[RunDraws]) -> dict[str, Tensor]:
    """One joint update of every run of the pack: :func:`sslbench.train.step.train_step` with a run axis.
    ``batch`` holds the runs' batches one after another ((P*B, ...) tensors, ``index`` each run's own rows);
    ``draws[r]`` run r's random numbers (:func:`draw_run`). Returns detached (P,) tensors, no host sync."""
    from sslbench import augment
    from sslbench.ssl import confidence, pseudo_labels

    cfg, net, runs = pk.cfg, pk.net, pk.num_runs
    b = batch.states.shape[0] // runs
    shape = tuple(batch.states.shape[-2:])
    alpha = pk.log_alpha.exp().detach()
    use_ssl = len(pk.ssl_runs) > 0
    view = cfg.augment.labeled_view
    zero = batch.rewards.new_zeros(runs)
    unflat = lambda x: _unflat(x, runs)  # noqa: E731

    # 1. the weak view and the labeled losses (Eq. 1)
    weak = None
    if view == "weak":
        weak = augment.apply_weak(batch.states, batch.pixels, batch.actions,
                                  augment.cat_draws([d.weak for d in draws]))
    lab_states, lab_pixels, lab_actions, lab_weight = labeled_inputs(batch, weak, view)
    emb = net.encode(pk.params, pk.buffers, unflat(lab_states))
    critic_l, actor_l, logp_l = net.call(
        lambda n, e, px, a, rw, w, al, eps: labeled_losses(n, e, px, a, rw, w, al, None, eps),
        pk.params, pk.buffers, emb, unflat(lab_pixels), unflat(lab_actions), unflat(batch.rewards),
        unflat(lab_weight), alpha, torch.stack([d.labeled for d in draws]))

    critic_u = actor_u = fraction = above_lb = zero
    if use_ssl:
        s = pk.ssl_part
        ssl_draws = [draws[r] for r in pk.ssl_runs]
        n_ssl = len(ssl_draws)
        p_ssl, buf_ssl = pk.ssl_params(pk.params), pk.ssl_params(pk.buffers)
        sb = Batch(*(s(unflat(x)).flatten(0, 1) for x in (batch.states, batch.pixels, batch.actions, batch.rewards,
                                                           batch.index)))
        # 2a. pseudo-labels from the weak view, without gradient
        with torch.no_grad():
            weak_tf = augment.cat_draws([d.weak for d in ssl_draws]).tf
            if view == "weak":
                weak_states = s(unflat(weak.states))
            else:
                weak_states = unflat_n(augment.apply_weak(sb.states, sb.pixels, sb.actions,
                                                          augment.cat_draws([d.weak for d in ssl_draws])).states,
                                       n_ssl)
            pl_train = pk.ssl_cfg.pseudo_label_net == "train"
            if pl_train and view == "weak":
                emb_w = s(emb.detach())
                pl_params, pl_buffers = p_ssl, buf_ssl
            else:
                pl_params = p_ssl if pl_train else pk.ssl_params(pk.ema)
                pl_buffers = buf_ssl if pl_train else pk.ssl_params(pk.ema_buffers)
                emb_w = net.encode(pl_params, pl_buffers, weak_states)
            q_w = net.call(lambda n, e: n.critic(e, n.deterministic(e)), pl_params, pl_buffers, emb_w)
            # 2b. weak -> original frame; select (curriculum update + threshold)
            q_o, valid_o = weak_to_original(q_w.flatten(0, 1), weak_tf)
            candidates = valid_o & ~one_hot_pixels(sb.pixels, shape)
            mask_o, above = pk.labeler.select(unflat_n(q_o, n_ssl), unflat_n(candidates, n_ssl),
                                              unflat_n(sb.index, n_ssl))
            cand = unflat_n(candidates, n_ssl)
            frac = (mask_o & cand).sum(dim=(1, 2, 3)) / cand.sum(dim=(1, 2, 3)).clamp_min(1)
        # 2c. original -> strong view; weights lambda
        strong = augment.apply_strong(sb.states, sb.pixels, sb.actions,
                                      augment.cat_draws([d.strong for d in ssl_draws]))
        with torch.no_grad():
            mask_s, q_hat_s, valid_s, labeled_s = original_to_strong(mask_o.flatten(0, 1), q_o, strong)
            lam = pk.labeler.weights(unflat_n(mask_s & valid_s, n_ssl), unflat_n(confidence(q_hat_s), n_ssl),
                                     unflat_n(valid_s & ~labeled_s, n_ssl))
            target_s = unflat_n(pseudo_labels(q_hat_s), n_ssl)
        # 2d. unlabeled losses on the strong view (Eq. 2)
        emb_s = net.encode(p_ssl, buf_ssl, unflat_n(strong.states, n_ssl))
        cu, au, _ = net.call(lambda n, e, lm, t, al, eps: unlabeled_losses(n, e, lm, t, al, None, eps),
                             p_ssl, buf_ssl, emb_s, lam, target_s, s(alpha),
                             torch.stack([d.unlabeled for d in ssl_draws]))
        if pk.all_ssl:
            critic_u, actor_u, fraction, above_lb = cu, au, frac, above
        else:
            critic_u, actor_u, fraction, above_lb = (zero.index_put((pk.ssl_rows,), v.to(zero.dtype))
                                                     for v in (cu, au, frac, above))

    # 3. joint losses and the updates (each run's losses reach only its own slice of the stacked parameters)
    w_u = pk.ssl_cfg.unlabeled_weight
    critic_loss = critic_l + w_u * critic_u
    actor_loss = actor_l + w_u * actor_u
    # at an actor learning rate of 0 Adam would leave the actor as it is: skip its pass, as train_step does
    train_actor = actor_trains(pk.actor_opt)
    pk.critic_opt.zero_grad(set_to_none=True)
    if train_actor:
        pk.actor_opt.zero_grad(set_to_none=True)
        actor_loss.sum().backward(inputs=[pk.params[n] for n in pk.actor_names], retain_graph=use_ssl)
    critic_loss.sum().backward(inputs=[pk.params[n] for n in pk.critic_names])
    pk.critic_opt.step()
    if train_actor:
        pk.actor_opt.step()
    if pk.alpha_opt is not None:
        pk.alpha_opt.zero_grad(set_to_none=True)
        te = pk.target_entropy
        vmap(lambda la, lp, w: losses.alpha_loss(la, lp, te, w))(
            pk.log_alpha, logp_l, unflat(lab_weight)).sum().backward()
        pk.alpha_opt.step()
    update_ema(_Tensors([pk.ema[n] for n in pk.names], [pk.ema_buffers[n] for n in pk.buffer_names]),
               _Tensors([pk.params[n] for n in pk.names], [pk.buffers[n] for n in pk.buffer_names]),
               cfg.optim.ema_momentum)

    finite = torch.isfinite(critic_loss) & torch.isfinite(actor_loss)
    return {
        "critic_loss": critic_l.detach(), "actor_loss": actor_l.detach(),
        "critic_loss_u": critic_u.detach(), "actor_loss_u": actor_u.detach(),
        "pseudo_label_fraction": fraction.detach().to(critic_l.dtype), "alpha": alpha,
        "threshold_above_lb": above_lb.detach().to(critic_l.dtype), "nonfinite": ~finite,
    }


def unflat_n(x: Tensor, runs: int) -> Tensor:
    """(R*B, ...) -> (R, B, ...)."""
    return _unflat(x, runs)


# ----------------------------------------------------------------------------------------------- runs


def split_prefix(split, n: int):
    """The first ``n`` attempts of a loaded split, as ``load_split(..., size=n)`` gives them (views)."""
    if n == len(split):
        return split
    keep = split.neg_image < n
    return replace(split, states=split.states[:n], pixels=split.pixels[:n], actions=split.actions[:n],
                   rewards=split.rewards[:n], indices=split.indices[:n], neg_image=split.neg_image[keep],
                   neg_pixels=split.neg_pixels[keep], neg_actions=split.neg_actions[keep],
                   gt_q=None if split.gt_q is None else split.gt_q[:n],
                   gt_action=None if split.gt_action is None else split.gt_action[:n])


class SplitCache:
    """``load_split`` for the runs of a pack: each (dataset, split) is read once, at the largest size any run
    asks for (``sizes``), and every run gets its prefix, so P runs hold one copy of the data."""

    def __init__(self, sizes: dict[tuple[str, str], int | None]):
        self.sizes = sizes
        self.loaded: dict[tuple[str, str], Any] = {}

    def __call__(self, path: str, name: str, size: int | None = None):
        from sslbench.dataset import load_split

        key = (str(path), name)
        if key not in self.loaded:
            want = self.sizes.get(key, size)
            try:
                self.loaded[key] = (load_split(path, name, size=want), want is None)
            except UserError:  # some run asks for more than the split has: that run's error, not the others'
                self.loaded[key] = (load_split(path, name, size=size), size is None)
        split, whole = self.loaded[key]
        if (size is None and not whole) or (size is not None and size > len(split)):
            split = load_split(path, name, size=size)  # more than was read (raises where the split is smaller)
            self.loaded[key] = (split, size is None)
        return split if size is None else split_prefix(split, size)


def _steps_done(run) -> int:
    return run.state["epoch"] * math.ceil(run.num_samples / run.cfg.optim.batch_size)


def partition(runs: list, pack: int | None = None) -> list[list]:
    """The opened runs in packs: runs pack together when they share :func:`pack_key` and have taken the same
    number of steps (one optimizer over their stacked parameters); at most ``pack`` runs each."""
    groups: dict[tuple, list] = {}
    for run in runs:
        n, bsz = run.num_samples, run.cfg.optim.batch_size
        ragged = n if n % bsz else 0  # a shorter last batch: only with runs of the same size (pack_key's rule)
        groups.setdefault((pack_key(run.cfg), _steps_done(run), str(run.device), ragged), []).append(run)
    out = []
    for members in groups.values():
        size = pack or len(members)
        out += [members[i:i + size] for i in range(0, len(members), size)]
    return out


@dataclass
class _Slot:
    """Where one run of a pack stands."""

    run: Any  # sslbench.train.loop.Run
    epoch: int
    steps: int  # per epoch
    step: int = 0
    perm: Tensor | None = None
    gen: torch.Generator | None = None
    t0: float = 0.0
    share_s: float = 0.0  # this run's share of the pack's time


def train_pack(cfgs: list[TrainConfig], out_dirs: list, progress: bool = False, cache_dir=None,
               mode: str = "auto", pack: int | None = None) -> tuple[list, list[float]]:
    """Train the runs ``cfgs`` into ``out_dirs`` as packs (:func:`partition`), every run's directory exactly as
    :func:`sslbench.train.loop.train` writes it (and resumable by it). Returns, per run, its ``result.json``
    (or the exception that stopped it before training: a bad config, a missing split) and its share of the
    compute time in seconds."""
    from sslbench.train.loop import open_run

    sizes: dict[tuple[str, str], int | None] = {}
    for cfg in cfgs:
        key = (str(cfg.data), cfg.train_split)
        old = sizes.get(key, 0)
        sizes[key] = None if old is None or cfg.train_size is None else max(old, cfg.train_size)
    loader = SplitCache(sizes)
    results: list = [None] * len(cfgs)
    shares = [0.0] * len(cfgs)
    opened, index_of = [], {}
    for i, (cfg, out) in enumerate(zip(cfgs, out_dirs)):
        t0 = time.perf_counter()
        if cfg.optim.anchor_weight > 0:
            results[i] = UserError("optim.anchor_weight: packed training has no warm-start anchor; "
                                   "train it with --engine local")
            continue
        try:
            run = open_run(cfg, out, load_split=loader)
        except KeyboardInterrupt:
            raise
        except Exception as exc:  # noqa: BLE001 - reported per run; the other runs go on
            results[i] = exc
            continue
        shares[i] += time.perf_counter() - t0
        if isinstance(run, dict):
            results[i] = run
        else:
            opened.append(run)
            index_of[id(run)] = i
    for members in partition(opened, pack):
        for run, res, share in zip(members, *_train_one_pack(members, progress, cache_dir, mode)):
            results[index_of[id(run)]] = res
            shares[index_of[id(run)]] += share
    return results, shares


def _train_one_pack(runs: list, progress: bool, cache_dir, mode: str) -> tuple[list[dict], list[float]]:
    """Train runs that :func:`partition` put together, to their ends; their results and time shares."""
    from rich.progress import BarColumn, MofNCompleteColumn, TimeElapsedColumn

    from sslbench.progress import progress as progress_bar

    from sslbench.train.loop import METRIC_KEYS, epoch_randomness

    device = runs[0].device
    largest = max(runs, key=lambda r: r.num_samples).train_split  # every run's split is a prefix of it
    data = [largest.states.to(device), largest.pixels.long().to(device), largest.actions.float().to(device),
            largest.rewards.float().to(device)]
    bsz = runs[0].cfg.optim.batch_size
    shape = tuple(runs[0].image_shape)
    slots = [_Slot(r, r.state["epoch"], math.ceil(r.num_samples / bsz)) for r in runs]
    results: dict[int, dict] = {}
    for i, slot in enumerate(slots):  # runs with nothing left to train (epochs lowered on resume)
        if slot.epoch >= slot.run.cfg.epochs:
            results[i] = _finish(slot.run, ("ok",), cache_dir)
    active = [i for i in range(len(slots)) if i not in results]
    pk = PackedLearner([slots[i].run.learner for i in active], mode) if active else None
    for i in active:
        slots[i].run.learner.net.train()
    sums = torch.zeros(len(active), len(METRIC_KEYS) + 2, device=device)
    nonfinite = torch.zeros(len(active), dtype=torch.bool, device=device)
    total = sum(s.run.cfg.epochs - s.epoch for s in slots)
    columns = ["[bold]train[/] pack of {task.fields[runs]}", BarColumn(), MofNCompleteColumn(),
               TimeElapsedColumn()]
    try:
        with progress_bar(*columns, enabled=progress) as bar:
            task = bar.add_task("pack", total=total, runs=len(slots))
            while active:
                t_step = time.perf_counter()
                for i in active:
                    s = slots[i]
                    if s.step == 0:
                        s.perm, s.gen = epoch_randomness(s.run.cfg.seed, s.epoch, s.run.num_samples, device)
                        s.t0 = t_step
                idx = torch.stack([slots[i].perm[slots[i].step * bsz:(slots[i].step + 1) * bsz] for i in active])
                flat = idx.flatten()
                batch = Batch(data[0][flat], data[1][flat], data[2][flat], data[3][flat], flat)
                draws = [draw_run(slots[i].run.cfg, idx.shape[1], shape, slots[i].gen,
                                  slots[i].run.learner.labeler is not None, device) for i in active]
                stats = packed_step(pk, batch, draws)
                above = stats["threshold_above_lb"]
                sums += torch.stack([*(stats[k] for k in METRIC_KEYS), above, (above > 0).to(above.dtype)], dim=1)
                nonfinite |= stats["nonfinite"]
                for i in active:
                    slots[i].step += 1
                ending = [row for row, i in enumerate(active) if slots[i].step == slots[i].steps]
                leaving = []
                if ending:
                    rows = torch.tensor(ending, device=device)
                    steps = torch.tensor([float(slots[active[r]].steps) for r in ending], device=device)
                    values = (sums[rows] / steps[:, None]).tolist()  # the one sync of these runs' epoch
                    bad = nonfinite[rows].tolist()
                    sums[rows] = 0.0
                    nonfinite[rows] = False
                share = (time.perf_counter() - t_step) / len(active)
                for i in active:
                    slots[i].share_s += share
                for row, vals, nf in zip(ending, values if ending else [], bad if ending else []):
                    t_end = time.perf_counter()
                    s = slots[active[row]]
                    *means, above_pixels, above_steps = vals
                    pk.sync(row)
                    outcome = s.run.end_epoch(s.epoch, means, above_pixels, above_steps, nf, s.t0)
                    s.epoch, s.step = s.epoch + 1, 0
                    if outcome is None and s.epoch >= s.run.cfg.epochs:
                        outcome = ("ok",)
                    if outcome is not None:
                        leaving.append(row)
                        results[active[row]] = _finish(s.run, outcome, cache_dir)
                    s.share_s += time.perf_counter() - t_end
                    bar.update(task, advance=1 if outcome is None else s.run.cfg.epochs - s.epoch + 1)
                if leaving:
                    keep = [r for r in range(len(active)) if r not in leaving]
                    pk = pk.without(leaving)
                    sums, nonfinite = sums[keep], nonfinite[keep]
                    active = [active[r] for r in keep]
    except (KeyboardInterrupt, UserError):
        raise
    except Exception as exc:  # a failed pack step fails every run still in it; their checkpoints stay
        for i in active:
            if i not in results:
                results[i] = slots[i].run.fail(exc)
    return [results[i] for i in range(len(slots))], [s.share_s for s in slots]


def _finish(run, outcome: tuple, cache_dir) -> dict:
    """The end of one run: its final evaluation (on its own EMA network) and result.json, the loop's code."""
    try:
        run.final_evaluation(outcome, cache_dir)
    except (KeyboardInterrupt, UserError):
        raise
    except Exception as exc:
        return run.fail(exc)
    return run.write_result(outcome)
