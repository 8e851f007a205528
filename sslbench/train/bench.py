"""Training speed figures for ``sslbench bench``: ON step time at 128x128, batch 4, on CPU, and the cost of
the input pipeline (batch gather from the in-memory split + augmentation) relative to a step on tensors
prepared in advance (issue 5); the packed engine against one run per process, grouped convolutions against
vmap, and on CUDA the steps per second of packs and the paper grid's projected time (issue 19)."""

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


def run(quick: bool, device: str | None = None) -> list[Figure]:
    """The ON step and input-pipeline figures (CPU), then the packed engine's (:func:`packed_figures`, on
    ``device``: cpu by default; cuda adds the GPU figures)."""
    return _step_figures(quick) + packed_figures(quick, device or "cpu")


def _step_figures(quick: bool) -> list[Figure]:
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


# ----------------------------------------------------------------------------------------------- packed engine
# Issue 19: many runs in one process. Runs per hour of the same grid of short runs, one run per process (the
# local engine, one worker) against packs (the packed engine, one worker), on one device; the step time of a
# pack with the grouped-convolution encoder against vmap; on CUDA, steps per second of packs of 1 to 75 at
# 128 x 128 and what that makes of the paper grid.

#: the runs of the runs-per-hour figures: Table I's kinds (the first 4 in quick mode)
PACKED_GRID = [
    {"variant": ["fixmatch"]},
    {"variant": ["flexmatch"], "tau_lb": [0.9], "topk": [5]},
    {"variant": ["freematch"], "tau_lb": [0.7], "soft": [True], "contextual": [True], "topk": [100]},
    {"variant": ["flexmatch"], "tau_lb": [0.7], "soft": [True], "contextual": [True], "topk": [100]},
    {"variant": ["flexmatch"], "tau_lb": [0.5], "contextual": [True]},
    {"variant": ["freematch"], "tau_lb": [0.9], "topk": [5]},
    {"variant": ["freematch"], "tau_lb": [0.5], "soft": [True]},
]
PACK_VARIANTS = [{"variant": "fixmatch"}, {"variant": "flexmatch", "tau_lb": 0.7},
                 {"variant": "freematch", "tau_lb": 0.5, "soft": True, "topk": 5},
                 {"variant": "flexmatch", "tau_lb": 0.9, "contextual": True, "topk": 100}]


def _packed_recipe(root: Path, res: int, widths: list[int], runs: int, epochs: int, device: str) -> Path:
    """The quick recipe's kind of run (batch 4, 60 training attempts, lr 1e-3, shifts scaled to the size) at
    ``res`` with ``widths``: per seed ON (the grid block) and up to 7 SSL runs of Table I's kinds; ``runs`` a
    multiple of 8 above 8."""
    import yaml

    per_seed = min(runs, len(PACKED_GRID) + 1)
    if runs % per_seed:
        raise ValueError(f"packed bench: {runs} runs are not seeds x {per_seed}")
    scale = res / 128
    data = {
        "dataset": {"path": str(root / "ds"), "train_size": 60, "eval_size": 20, "negatives_per_image": 4},
        "train": {"epochs": epochs, "device": device,
                  "network": {"widths": widths, "embed_dim": 16, "head_hidden": 16},
                  "optim": {"batch_size": 4, "lr": 1e-3, "weight_decay": 1e-2},
                  "augment": {"weak_shift_px": 10 * scale, "strong_shift_px": 30 * scale}},
        "grid": {"axes": {"seed": list(range(runs // per_seed)), "train_size": [60]},
                 "include": PACKED_GRID[:per_seed - 1]},
    }
    path = root / "recipe.yaml"
    path.write_text(yaml.safe_dump(data))
    return path


def _grid_wall(recipe_path: Path, runs_dir: Path, opts) -> tuple[float, int]:
    from sslbench.runner.ablate import execute, plan_grid, prepare_dataset
    from sslbench.runner.recipe import load_recipe

    recipe = load_recipe(recipe_path)
    plan = plan_grid(recipe, recipe_path, runs_dir, prepare_dataset(recipe, 60, progress=False))
    t0 = time.perf_counter()
    summary = execute(plan, opts, runs_dir)
    wall = time.perf_counter() - t0
    if not summary.ok:
        raise RuntimeError(f"packed bench: a run failed: {summary.outcomes}")
    return wall, len(plan.runs)


def packed_runs_per_hour(res: int, widths: list[int], runs: int, epochs: int, reps: int,
                         device: str = "cpu") -> tuple[float, float, int]:
    """(packed, one run per process) runs per hour of the same grid, one worker and one thread each, the two
    engines alternated ``reps`` times (best wall time kept), and the number of runs."""
    import sys

    from sslbench.dataset import make_synthetic_dataset
    from sslbench.runner.engines import EngineOptions, start_context

    if sys.platform.startswith("linux"):
        start_context("forkserver")  # once per ablate process, not a per-run cost
    walls: dict[str, list[float]] = {"local": [], "packed": []}
    with tempfile.TemporaryDirectory(prefix="sslbench-packed-bench-") as tmp:
        root = Path(tmp)
        make_synthetic_dataset(root / "ds", episodes=20, attempts_per_episode=4, resolution=res, seed=0)
        recipe = _packed_recipe(root, res, widths, runs, epochs, device)
        for rep in range(reps):
            for engine in walls:
                opts = EngineOptions(engine=engine, workers=1, threads=1, pack=runs if engine == "packed" else None)
                wall, n = _grid_wall(recipe, root / f"{engine}-{rep}", opts)
                walls[engine].append(wall)
    return n / min(walls["packed"]) * 3600, n / min(walls["local"]) * 3600, n


def _pack_learners(res: int, network: dict, pack: int, device: torch.device):
    from sslbench.model import ConvSAC
    from sslbench.train.config import TrainConfig
    from sslbench.train.step import Learner

    scale = res / 128
    out = []
    for r in range(pack):
        cfg = TrainConfig(data="(bench)", seed=r, device=str(device), network=network,
                          ssl=PACK_VARIANTS[r % len(PACK_VARIANTS)],
                          augment={"weak_shift_px": 10 * scale, "strong_shift_px": 30 * scale})
        torch.manual_seed(r)
        out.append(Learner.create(cfg, ConvSAC(cfg.network).to(device), (res, res), 64))
    return out


def pack_step_seconds(res: int, network: dict, pack: int, device: str | torch.device = "cpu", mode: str = "grouped",
                      reps: int = 3) -> float:
    """Best-of-``reps`` seconds of one packed step of ``pack`` SSL runs (a mix of Table I's kinds), batch 4."""
    from sslbench.train.packed import PackedLearner, draw_run, packed_step
    from sslbench.train.step import Batch

    device = torch.device(device)
    pk = PackedLearner(_pack_learners(res, network, pack, device), mode)
    cpu = torch.Generator().manual_seed(0)
    n, b = 64, 4
    states = torch.rand(n, 7, res, res, generator=cpu).to(device)
    pixels = torch.randint(0, res, (n, 2), generator=cpu).to(device)
    actions = (torch.rand(n, 3, generator=cpu) - 0.5).to(device)
    rewards = torch.randint(0, 2, (n,), generator=cpu).float().to(device)
    gens = [torch.Generator(device=device).manual_seed(r) for r in range(pack)]
    idx = torch.stack([torch.randperm(n, generator=cpu)[:b] for _ in range(pack)]).flatten().to(device)

    def step() -> None:
        draws = [draw_run(lrn.cfg, b, (res, res), gens[r], True, device) for r, lrn in enumerate(pk.learners)]
        packed_step(pk, Batch(states[idx], pixels[idx], actions[idx], rewards[idx], idx), draws)

    sync = (lambda: torch.cuda.synchronize(device)) if device.type == "cuda" else (lambda: None)  # noqa: E731
    step()
    best = float("inf")
    for _ in range(reps):
        sync()
        t0 = time.perf_counter()
        step()
        sync()
        best = min(best, time.perf_counter() - t0)
    return best


def _paper_grid() -> tuple[int, int, int] | None:
    """(runs, run-steps, run-epochs) of recipes/paper.yaml, when this is a source checkout."""
    import math

    from sslbench.runner.recipe import apply_point, base_config, expand, load_recipe

    path = Path(__file__).resolve().parents[2] / "recipes" / "paper.yaml"
    if not path.exists():
        return None
    recipe = load_recipe(path)
    base = base_config(recipe)
    configs = [apply_point(base, p.values) for p in expand(recipe)]
    steps = sum(c.epochs * math.ceil(c.train_size / c.optim.batch_size) for c in configs)
    return len(configs), steps, sum(c.epochs for c in configs)


def _eval_seconds(res: int, device: torch.device, attempts: int = 400, negatives: int = 4) -> float:
    """One evaluation (sslbench.train.evaluate.evaluate) of the default network on an eval split of the paper's
    size (400 attempts, 4 background negatives each) at ``res``."""
    from sslbench.dataset.reader import SplitTensors
    from sslbench.model import ConvSAC
    from sslbench.train.config import NetworkConfig
    from sslbench.train.evaluate import evaluate

    cpu = torch.Generator().manual_seed(0)
    m = attempts * negatives
    split = SplitTensors(torch.rand(attempts, 7, res, res, generator=cpu), torch.randint(0, res, (attempts, 2)),
                         torch.rand(attempts, 3) - 0.5, torch.randint(0, 2, (attempts,)).float(),
                         torch.arange(attempts), torch.randint(0, attempts, (m,)), torch.randint(0, res, (m, 2)),
                         torch.rand(m, 3) - 0.5)
    net = ConvSAC(NetworkConfig()).to(device)
    evaluate(net, split, device)
    t0 = time.perf_counter()
    evaluate(net, split, device)
    return time.perf_counter() - t0


def gpu_figures(device: str | torch.device, res: int = 128, packs: tuple[int, ...] = (1, 8, 32, 75),
                network: dict | None = None, reps: int = 5) -> list[Figure]:
    """Steps per second of packs of ``packs`` SSL runs at ``res`` (default network, batch 4) and the paper grid's
    projected time from the largest pack that fits: its run-steps at that rate (the SSL rate for every run:
    ON steps cost less) plus one evaluation per run and epoch, one after another. Meant for CUDA."""
    import math

    device = torch.device(device)
    network = network or {}
    figures, rates = [], {}
    for pack in packs:
        try:
            seconds = pack_step_seconds(res, network, pack, device, reps=reps)
        except torch.cuda.OutOfMemoryError:
            torch.cuda.empty_cache()
            figures.append(Figure(f"train.packed_steps_per_s_p{pack}", 0.0, "run-steps/s", "reported", None,
                                  f"a pack of {pack} at {res}x{res} did not fit in the device's memory"))
            continue
        rates[pack] = pack / seconds
        figures.append(Figure(f"train.packed_steps_per_s_p{pack}", rates[pack], "run-steps/s", "reported", None,
                              f"pack of {pack} SSL runs (FixMatch, FlexMatch, FreeMatch mix), {res}x{res}, batch 4, "
                              f"{device.type}: {seconds * 1e3:.1f} ms a pack step, best of {reps}"))
    grid = _paper_grid()
    if rates and grid is not None:
        runs, steps, epochs = grid
        pack = max(rates)
        eval_s = _eval_seconds(res, device)
        hours = (steps / rates[pack] + epochs * eval_s) / 3600
        figures.append(Figure("train.paper_grid_hours", hours, "h", "<= 1", hours <= 1.0,
                              f"recipes/paper.yaml: {runs} runs, {steps / 1e6:.1f}M run-steps in packs of {pack} at "
                              f"{rates[pack]:.0f} run-steps/s ({steps / rates[pack] / 3600:.2f} h) + {epochs} "
                              f"evaluations of {eval_s * 1e3:.0f} ms ({epochs * eval_s / 3600:.2f} h), "
                              f"{math.ceil(runs / pack)} packs one after another"))
    return figures


def packed_figures(quick: bool, device: str = "cpu") -> list[Figure]:
    """The packed engine's figures on ``device`` (module comment above)."""
    # (runs, epochs, repetitions) at each size: the 64x64 runs cost ~3x as much a step
    sizes = {32: (8, 2, 1), 64: (4, 1, 1)} if quick else {32: (16, 4, 2), 64: (8, 2, 1)}
    figures = []
    for res, widths, target in ((32, [8, 16], 1.5), (64, [16, 32], None)):
        runs, epochs, reps = sizes[res]
        packed, single, n = packed_runs_per_hour(res, widths, runs, epochs, reps, device)
        ratio = packed / single
        figures.append(Figure(
            f"train.packed_speedup_{res}px", ratio, "x", f">= {target}" if target else "reported",
            ratio >= target if target else None,
            f"runs/hour packed {packed:.0f} vs one run per process {single:.0f}: {n} runs (ON, FixMatch, FlexMatch, "
            f"FreeMatch kinds) of {epochs} epochs x 15 steps, {res}x{res}, widths {widths}, batch 4, one pack of {n} "
            f"against the local engine, 1 worker x 1 thread each, {device}, best of {reps}"))
    net = {"widths": [8, 16], "embed_dim": 16, "head_hidden": 16}
    step_reps = 3 if quick else 7
    grouped = pack_step_seconds(32, net, 8, device, "grouped", step_reps)
    vmapped = pack_step_seconds(32, net, 8, device, "vmap", step_reps)
    figures.append(Figure("train.packed_vmap_vs_grouped", vmapped / grouped, "x", "reported", None,
                          f"a pack step of 8 SSL runs at 32x32, widths [8, 16]: vmap of the encoder {vmapped * 1e3:.0f} "
                          f"ms, grouped convolutions {grouped * 1e3:.0f} ms (the packed engine's default), {device}, "
                          f"best of {step_reps}"))
    if torch.device(device).type == "cuda":
        figures += gpu_figures(device, reps=3 if quick else 5)
    return figures
