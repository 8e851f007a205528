"""Speed figures of SSL-ConvSAC (issues 6, 19): what Eq. 2 costs on top of the ON step, and the cost of the
contextual curriculum, soft weighting and top-k.

``ssl.eq2_added`` and ``ssl.step_ratio`` time whole training steps (``sslbench.train.step.train_step``),
FixMatch against ON, at batch 4 and 128 x 128 (quick: 64 x 64): one warm-up step each, then N repetitions
with the steps interleaved (ON, SSL, encoder pass, ON, ...) so that load drifts on a shared machine
hit all alike. The ratio is that of the medians. ``ssl.eq2_added`` is the method's own cost (docs/method.md):
the SSL step minus two forward-backward passes (the ON step plus one more encoder forward+backward),
in ON steps; the target is 0.5. ``ssl.step_ratio`` is reported beside it. On a CPU the steps run on one torch thread,
as the runner runs them (one run per core, one thread each: ``runner.2w1t_vs_1w2t``), and the step
time is the process's CPU time (the step's own work: a step that other processes keep off the core
is not counted as slower); on CUDA it is wall-clock time (synchronized). The detail gives medians
and minima of both clocks, and splits the SSL step: the issue's floor of "two forward-backward
passes" is measured as the ON step plus one more encoder forward+backward (no heads, no
augmentation); the rest of the SSL step is what Eq. 2 adds on top, the actor and critic heads at
every pixel of both views, the strong augmentation and the matching. The three overheads differ from their base only inside the
PseudoLabeler, so they are measured there, where the difference is not drowned in the step's timing
noise: (time of select + weights with the option - without it) / time of one SSL step.
"""

from __future__ import annotations

import contextlib
import statistics
import time
from typing import Callable, Iterator

import torch

from sslbench.benchmarks import Figure
from sslbench.ssl.labeler import PseudoLabeler
from sslbench.ssl.thresholds import confidence
from sslbench.train.config import SSLConfig, TrainConfig

BATCH = 4


def _sync(device: torch.device) -> None:
    if device.type == "cuda":
        torch.cuda.synchronize(device)


def _best_times(fns: dict[str, Callable[[], object]], reps: int, device: torch.device,
                clock: str = "wall") -> dict[str, float]:
    """Best-of-``reps`` seconds per function, the functions interleaved so load drifts hit all alike."""
    times = _interleaved_times(fns, reps, device)
    return {name: min(t[clock]) for name, t in times.items()}


def _interleaved_times(fns: dict[str, Callable[[], object]], reps: int,
                       device: torch.device) -> dict[str, dict[str, list[float]]]:
    """Per function, ``{"wall": [...], "cpu": [...]}`` seconds of ``reps`` calls after one warm-up call,
    the functions interleaved in each repetition."""
    for fn in fns.values():  # warm-up
        fn()
    out = {name: {"wall": [], "cpu": []} for name in fns}
    for _ in range(reps):
        for name, fn in fns.items():
            _sync(device)
            w0, c0 = time.perf_counter(), time.process_time()
            fn()
            _sync(device)
            out[name]["wall"].append(time.perf_counter() - w0)
            out[name]["cpu"].append(time.process_time() - c0)
    return out


def _step_fns(res: int, device: torch.device, variants: dict[str, dict]) -> dict[str, Callable[[], object]]:
    from sslbench.model.convsac import ConvSAC
    from sslbench.train.step import Batch, Learner, train_step

    gen = torch.Generator(device=device).manual_seed(0)
    cpu = torch.Generator().manual_seed(0)
    batch = Batch(states=torch.rand(BATCH, 7, res, res, generator=cpu).to(device),
                  pixels=torch.randint(0, res, (BATCH, 2), generator=cpu).to(device),
                  actions=(torch.rand(BATCH, 3, generator=cpu) - 0.5).to(device),
                  rewards=torch.randint(0, 2, (BATCH,), generator=cpu).float().to(device),
                  index=torch.arange(BATCH, device=device))
    fns = {}
    for name, ssl in variants.items():
        cfg = TrainConfig(data="(bench)", device=str(device), ssl=ssl)
        torch.manual_seed(0)
        learner = Learner.create(cfg, ConvSAC(cfg.network).to(device), (res, res), 64)
        fns[name] = lambda learner=learner: train_step(learner, batch, gen)
    return fns


def _encoder_pass_fn(res: int, device: torch.device) -> Callable[[], object]:
    """One encoder forward+backward of a batch, without heads: the second pass of the issue's floor."""
    from sslbench.model.convsac import ConvSAC

    torch.manual_seed(0)
    net = ConvSAC(TrainConfig(data="(bench)").network).to(device)
    states = torch.rand(BATCH, 7, res, res, generator=torch.Generator().manual_seed(2)).to(device)

    def encoder_pass() -> None:
        net.zero_grad(set_to_none=True)
        net.encode(states).mean().backward()

    return encoder_pass


@contextlib.contextmanager
def _one_thread(device: torch.device) -> Iterator[None]:
    """On a CPU, run the block on one torch thread (the runner's layout) and restore the count after."""
    before = torch.get_num_threads()
    if device.type == "cpu":
        torch.set_num_threads(1)
    try:
        yield
    finally:
        torch.set_num_threads(before)


def _labeler_fns(res: int, device: torch.device, variants: dict[str, dict],
                 num_samples: int) -> dict[str, Callable[[], object]]:
    cpu = torch.Generator().manual_seed(1)
    q = torch.rand(BATCH, res, res, generator=cpu).to(device)
    valid = (torch.rand(BATCH, res, res, generator=cpu) < 0.9).to(device)
    conf = confidence(q)
    index = torch.arange(BATCH, device=device)
    fns = {}
    for name, ssl in variants.items():
        pl = PseudoLabeler(SSLConfig(**ssl), (res, res), num_samples, device)
        fns[name] = lambda pl=pl: pl.weights(pl.select(q, valid, index), conf, valid)
    return fns


def run(quick: bool, device: str | None = None) -> list[Figure]:
    device = torch.device(device or ("cuda" if torch.cuda.is_available() else "cpu"))
    res = 64 if quick else 128
    step_reps, lab_reps = (3, 10) if quick else (7, 30)
    where = f"batch {BATCH}, {res}x{res}, {device.type}"

    with _one_thread(device):
        return _measure(device, res, step_reps, lab_reps, where, quick)


def _measure(device: torch.device, res: int, step_reps: int, lab_reps: int, where: str,
             quick: bool) -> list[Figure]:
    """The figures of :func:`run`, measured on the current thread count."""
    fns = _step_fns(res, device, {"on": {"variant": "on"}, "fixmatch": {"variant": "fixmatch"}})
    fns["encoder"] = _encoder_pass_fn(res, device)
    times = _interleaved_times(fns, step_reps, device)
    threads = torch.get_num_threads()
    clock = "cpu" if device.type == "cpu" else "wall"
    med = {name: {c: statistics.median(v) for c, v in t.items()} for name, t in times.items()}
    low = {name: {c: min(v) for c, v in t.items()} for name, t in times.items()}
    on, ssl = med["on"][clock], med["fixmatch"][clock]
    ratio = ssl / on
    floor = (on + med["encoder"][clock]) / on

    def clock_detail(c: str) -> str:
        return (f"{c} median FixMatch {med['fixmatch'][c] * 1e3:.0f} ms / ON {med['on'][c] * 1e3:.0f} ms "
                f"= {med['fixmatch'][c] / med['on'][c]:.2f}, min {low['fixmatch'][c] * 1e3:.0f} / "
                f"{low['on'][c] * 1e3:.0f} ms = {low['fixmatch'][c] / low['on'][c]:.2f}")

    added = ratio - floor
    split = (f"two forward-backward passes (ON step + one encoder pass of {med['encoder'][clock] * 1e3:.0f} ms) "
             f"= {floor:.2f}x, what Eq. 2 adds (heads at every pixel of both views, strong augmentation, "
             f"matching) = {added:.2f}x")
    figures = [
        Figure("ssl.eq2_added", added, "x ON step", "<= 0.5", added <= 0.5,
               f"SSL step {ratio:.2f}x ON step = {split}; {where}, {threads} thread(s), {step_reps} interleaved "
               f"repetitions after a warm-up, {clock} medians"),
        Figure("ssl.step_ratio", ratio, "x", "reported", None,
               f"{clock_detail(clock)}; {clock_detail('wall' if clock == 'cpu' else 'cpu')}; split: {split}; {where}, "
               f"{threads} thread(s), {step_reps} interleaved repetitions after a warm-up, figure = {clock} medians"),
    ]

    variants = {
        "flex": {"variant": "flexmatch"}, "flex_ctx": {"variant": "flexmatch", "contextual": True},
        "free": {"variant": "freematch"}, "free_ctx": {"variant": "freematch", "contextual": True},
        "fix": {"variant": "fixmatch"}, "fix_soft": {"variant": "fixmatch", "soft": True},
        "fix_top100": {"variant": "fixmatch", "topk": 100},
    }
    lab = _best_times(_labeler_fns(res, device, variants, num_samples=256 if quick else 1024), lab_reps, device,
                     clock)
    ssl_step = low["fixmatch"][clock]  # best of, like the labeler times (the smaller, stricter denominator)

    def overhead(name: str, option: str, base: str, what: str) -> Figure:
        value = max(0.0, lab[option] - lab[base]) / ssl_step
        return Figure(name, value, "fraction", "<= 0.05", value <= 0.05,
                      f"{what}: select+weights {lab[option] * 1e3:.2f} ms vs {lab[base] * 1e3:.2f} ms, "
                      f"over an SSL step of {ssl_step * 1e3:.1f} ms; {where}")

    ctx = max(("flex", "free"), key=lambda b: lab[f"{b}_ctx"] - lab[b])
    figures += [
        overhead("ssl.contextual_overhead", f"{ctx}_ctx", ctx,
                 f"{'FlexMatch' if ctx == 'flex' else 'FreeMatch'} contextual vs global (the larger of the two)"),
        overhead("ssl.soft_overhead", "fix_soft", "fix", "soft vs hard weighting"),
        overhead("ssl.topk_overhead", "fix_top100", "fix", "top-100 vs full"),
    ]
    return figures
