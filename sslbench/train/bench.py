"""Training speed figures for ``sslbench bench`` (issue 5): ON step time at 128x128, batch 4, on CPU, and
the cost of the input pipeline (batch gather from the in-memory split + augmentation) relative to a step
on tensors prepared in advance."""

from __future__ import annotations

import tempfile
import time
from pathlib import Path

import torch

from sslbench.benchmarks import Figure


def _min_times(fns: list, repeats: int, warmup: bool = True) -> list[float]:
    """Best-of-``repeats`` seconds of each function, interleaved so that load from other processes hits all
    of them alike (the minimum is the least disturbed measurement on a shared machine)."""
    for fn in fns if warmup else fns[:1]:
        fn()  # warm-up (the steps share their kernels, so one warm-up serves all in quick mode)
    best = [float("inf")] * len(fns)
    for _ in range(repeats):
        for i, fn in enumerate(fns):
            t0 = time.perf_counter()
            fn()
            best[i] = min(best[i], time.perf_counter() - t0)
    return best


def run(quick: bool) -> list[Figure]:
    from sslbench import augment
    from sslbench.dataset import load_split, make_synthetic_dataset, make_split
    from sslbench.model import ConvSAC
    from sslbench.train.config import TrainConfig
    from sslbench.train.step import Batch, Learner, labeled_losses, train_step

    res, bsz = 128, 4
    repeats = 1 if quick else 5
    with tempfile.TemporaryDirectory() as tmp:
        path = Path(tmp) / "bench.zarr"
        make_synthetic_dataset(path, episodes=2 if quick else 8, attempts_per_episode=4, resolution=res, seed=0)
        make_split(path, train=4 if quick else 24, eval=4 if quick else 8, seed=0, negatives_per_image=4)
        split = load_split(path, "train")
    cfg = TrainConfig(data=str(path))  # default (paper-scale) network, batch 4
    torch.manual_seed(0)
    net = ConvSAC(cfg.network)
    learner = Learner.create(cfg, net, (res, res), len(split))
    gen = torch.Generator().manual_seed(0)
    n = len(split)
    perm_gen = torch.Generator().manual_seed(1)

    def gather() -> Batch:
        idx = torch.randint(0, n, (bsz,), generator=perm_gen)
        return Batch(split.states[idx], split.pixels[idx], split.actions[idx], split.rewards[idx], idx)

    # the real pipeline: gather + weak augmentation + model step
    def real_step() -> None:
        train_step(learner, gather(), gen)

    # the same model work on a view prepared in advance (no gather, no augmentation)
    b = gather()
    view = augment.weak(b.states, b.pixels, b.actions, gen, cfg.augment)
    alpha = learner.log_alpha.exp().detach()
    weight = view.inside.float()

    def prepared_step() -> None:
        emb = net.encode(view.states)
        c, a, _ = labeled_losses(net, emb, view.pixels, view.actions, b.rewards, weight, alpha, gen)
        learner.critic_opt.zero_grad(set_to_none=True)
        learner.actor_opt.zero_grad(set_to_none=True)
        a.backward(inputs=net.actor_parameters())
        c.backward(inputs=net.critic_parameters())
        learner.critic_opt.step()
        learner.actor_opt.step()
        from sslbench.train.step import update_ema

        update_ema(learner.ema, net, cfg.optim.ema_momentum)

    def pipeline_only() -> None:
        bb = gather()
        augment.weak(bb.states, bb.pixels, bb.actions, gen, cfg.augment)

    step_s, prepared_s = _min_times([real_step, prepared_step], repeats, warmup=not quick)
    pipe_s = _min_times([pipeline_only], 10)[0]
    # The real step is the pipeline followed by exactly the prepared step's work, so the overhead is the
    # pipeline's own time over the prepared step's; the difference of two ~1 s step timings on a shared
    # CPU is noisier than the quantity itself and is reported beside it.
    overhead = pipe_s / prepared_s
    diff = (step_s - prepared_s) / prepared_s
    threads = torch.get_num_threads()
    detail = f"128x128, batch 4, widths {cfg.network.widths}, CPU, {threads} thread(s), {repeats} steps"
    return [
        Figure("train.on_step_ms", step_s * 1e3, "ms", "reported", None, detail),
        Figure("train.pipeline_overhead", overhead, "fraction", "<= 0.10", overhead <= 0.10,
               f"gather + weak augmentation {pipe_s * 1e3:.1f} ms (best of 10) vs prepared step "
               f"{prepared_s * 1e3:.0f} ms; whole step {step_s * 1e3:.0f} ms (difference {diff:+.3f}, "
               f"best of {repeats}, timing noise included)"),
    ]
