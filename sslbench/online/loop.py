"""``run_online(cfg, out_dir)``: online grasp learning in the simulated cell, warm-started from a checkpoint.

One process does everything, in a fixed order, so a seed fixes the run:

- bin ``i`` is episode ``i`` of :func:`sslbench.sim.collect.run_episode` with the run's seed: its scene
  (10-12 objects of the online set) and its exploration draws come from ``(seed, i)``; it ends when the bin
  is clear or after ``max_attempts_per_bin`` (15) attempts; every attempt goes through the GraspLogger
  into ``RUN_DIR/logs/episode_XXXXX.mcap``;
- the agent is :class:`sslbench.online.policy.OnlinePolicy` over the current network (``policy_net``:
  the trained network by default, or its EMA): ``argmax Q`` over the inner bin with the action at that
  pixel, except near the bin's failures since its last success (the failure taboo), and with probability
  ``exploration.epsilon`` a random object pixel with the network's action there;
- after each attempt (the ``on_attempt`` hook of ``run_episode``) the attempt is appended to the replay
  buffer (:mod:`sslbench.online.buffer`) and ``train_steps_per_attempt`` steps of the shared
  :func:`sslbench.train.step.train_step` run, each on a batch drawn uniformly (with replacement) from the
  buffer by a CPU generator seeded with ``(seed, 2)``; augmentation and actor samples draw from a
  generator seeded with ``(seed, 3)``. This is the paper's asynchronous 10:1 ratio, interleaved;
- after each bin: :class:`TrailingMetrics` (SR, BCR over the latest 15 bins) -> one ``metrics.jsonl``
  line, and ``checkpoint.pt`` (networks, optimizers, PseudoLabeler, buffer, metrics, generator states).

Run directory: ``config.json`` (resolved), ``metrics.jsonl``, ``checkpoint.pt`` (resume; also a model
checkpoint for ``load_policy``), ``logs/`` (the episode MCAP logs and their summaries), ``dataset/`` (the
logs ingested when the run ends, with ``dataset: true``; otherwise on demand with ``sslbench ingest
RUN_DIR/logs --out DIR --resolution R``), ``result.json``. A rerun of an interrupted run continues from its last finished
bin and computes exactly the numbers of an uninterrupted one; a rerun with more ``bins`` extends it.
"""

from __future__ import annotations

import json
import math
import time
from pathlib import Path
from typing import Any, Callable

import torch

from sslbench.atomic import write_bytes, write_json, write_text
from sslbench.errors import UserError
from sslbench.online.config import RESUMABLE_CHANGES, OnlineConfig
from sslbench.rundir import finished_result

CHECKPOINT = "checkpoint.pt"
LOSS_KEYS = ("critic_loss", "actor_loss", "critic_loss_u", "actor_loss_u", "pseudo_label_fraction")


def _check_same_run(out: Path, resolved: dict) -> None:
    from sslbench.rundir import check_same_run

    check_same_run(out, resolved, RESUMABLE_CHANGES, run="an online run", fresh="a new run directory")


def resolve(cfg: OnlineConfig) -> tuple[OnlineConfig, dict]:
    """The config with the checkpoint's network filled in (a different one given is an error), and the checkpoint."""
    from sslbench.config import validate
    from sslbench.model.checkpoint import read_checkpoint
    from sslbench.train.config import NetworkConfig

    ckpt = read_checkpoint(cfg.init)
    net_cfg = validate(NetworkConfig, ckpt["network"], f"{cfg.init} network")
    if cfg.network is not None and cfg.network != net_cfg:
        raise UserError(f"network differs from the warm-start checkpoint {cfg.init}'s; leave network out")
    return cfg.model_copy(update={"network": net_cfg}), ckpt


def collect_config(cfg: OnlineConfig, out: Path):
    """The :class:`CollectConfig` whose episodes are this run's bins (logs in ``out/logs``)."""
    from sslbench.sim.collect import CollectConfig

    s = cfg.sim
    return CollectConfig(out=out / "dataset", attempts=cfg.bins * cfg.max_attempts_per_bin, scene_set=s.scene_set,
                         objects=s.objects, policy=f"model:{cfg.init}", epsilon=cfg.exploration.effective_epsilon(),
                         resolution=s.resolution, seed=cfg.seed, logs=out / "logs", noise=s.noise,
                         camera_width=s.camera_width, camera_height=s.camera_height, ground_truth=False,
                         cell_name="sim-online")


def run_bin(ccfg, index: int, cap: int, policy, on_attempt: Callable) -> dict:
    """One bin: episode ``index`` of ``run_episode``, with the per-attempt hook."""
    from sslbench.sim.collect import run_episode

    return run_episode(ccfg, index, cap, policy, on_attempt=on_attempt)


def _seed(seed: int, stream: int) -> int:
    from sslbench.train.loop import epoch_seed

    return epoch_seed(seed, 0, stream)


def run_online(cfg: OnlineConfig, out_dir: str | Path, progress: bool = True) -> dict:
    """Run (or resume, or extend) the online run in ``out_dir``; returns result.json."""
    from sslbench.model.checkpoint import (FORMAT, FORMAT_VERSION, Policy, build_model, read_checkpoint,
                                           state_from_arrays)
    from sslbench.model.convsac import ConvSAC
    from sslbench.online.buffer import ReplayBuffer
    from sslbench.online.metrics import TrailingMetrics
    from sslbench.online.policy import OnlinePolicy
    from sslbench.train.loop import _save_bytes, resolve_device
    from sslbench.train.step import Learner, train_step

    out = Path(out_dir)
    device = resolve_device(cfg.device)
    if cfg.threads is not None:
        torch.set_num_threads(cfg.threads)
    cfg, init_ckpt = resolve(cfg)
    resolved = cfg.model_dump(mode="json")
    _check_same_run(out, resolved)
    done = finished_result(out, CHECKPOINT, "bins", cfg.bins)
    if done is not None:
        return done
    ckpt_path, result_path = out / CHECKPOINT, out / "result.json"
    out.mkdir(parents=True, exist_ok=True)
    write_json(out / "config.json", resolved)

    torch.manual_seed(cfg.seed)  # module initialisation only; the run itself uses explicit generators
    net = ConvSAC(cfg.network).to(device)
    net.load_state_dict(build_model(init_ckpt, "ema").state_dict())
    shape = (cfg.sim.resolution, cfg.sim.resolution)
    learner = Learner.create(cfg.train_config(str(out / "dataset")), net, shape, cfg.replay_capacity)
    buffer = ReplayBuffer(cfg.replay_capacity, shape, device)
    metrics = TrailingMetrics(window=cfg.window)
    sample_gen = torch.Generator().manual_seed(_seed(cfg.seed, 2))
    step_gen = torch.Generator(device=device).manual_seed(_seed(cfg.seed, 3))
    state: dict[str, Any] = {"bins_done": 0, "history": [], "wall_time_s": 0.0, "train_steps": 0,
                             "status": "ok", "reason": None}
    if ckpt_path.exists():
        ck = read_checkpoint(ckpt_path, device)
        learner.load_state_dict(ck)
        buffer.load_state_dict(ck["buffer"])
        metrics = TrailingMetrics.from_state_dict(ck["metrics"])
        sample_gen.set_state(ck["sample_gen"].cpu())
        step_gen.set_state(ck["step_gen"].cpu())
        state = dict(ck["state"])
        state["history"] = list(state["history"])
        if state["bins_done"] > cfg.bins:
            raise UserError(f"{out} already holds {state['bins_done']} bins; bins={cfg.bins} cannot shorten it")

    def payload() -> dict:
        return {"format": FORMAT, "format_version": FORMAT_VERSION, "network": cfg.network.model_dump(mode="json"),
                **learner.state_dict(), "buffer": buffer.state_dict(), "metrics": metrics.state_dict(),
                "sample_gen": sample_gen.get_state(), "step_gen": step_gen.get_state(), "state": state,
                "config": resolved}

    acting = learner.ema if cfg.policy_net == "ema" else learner.net
    policy = OnlinePolicy(Policy(acting, device), cfg.exploration)
    learner.net.train()
    ccfg = collect_config(cfg, out)
    ccfg.log_dir().mkdir(parents=True, exist_ok=True)
    bsz = cfg.optim.batch_size
    per_bin: dict[str, Any] = {}

    def on_attempt(obs, choice, pick) -> None:
        buffer.add(state_from_arrays(obs.color, obs.height, obs.normals)[0], choice.pixel, choice.euler,
                   1.0 if pick.success else 0.0)
        per_bin["explored"] += bool(choice.explored)  # the taboo is updated by the episode loop (record)
        for _ in range(cfg.train_steps_per_attempt):
            stats = train_step(learner, buffer.sample(bsz, sample_gen), step_gen)
            per_bin["sums"] += torch.stack([stats[k] for k in LOSS_KEYS])
            per_bin["nonfinite"] |= stats["nonfinite"]
            per_bin["steps"] += 1

    write_text(out / "metrics.jsonl", "".join(json.dumps(h) + "\n" for h in state["history"]))
    with _Bar(progress, cfg, state) as bar:
        for index in range(state["bins_done"], cfg.bins):
            if state["status"] != "ok":
                break
            t0 = time.perf_counter()
            per_bin.update(sums=torch.zeros(len(LOSS_KEYS), device=device), steps=0, explored=0,
                           nonfinite=torch.zeros((), dtype=torch.bool, device=device))
            summary = run_bin(ccfg, index, cfg.max_attempts_per_bin, policy, on_attempt)
            snap = metrics.add_bin(summary["attempts"], summary["successes"], bool(summary["cleared"]))
            steps = per_bin["steps"]
            means = (per_bin["sums"] / max(steps, 1)).tolist() if steps else [None] * len(LOSS_KEYS)
            state["bins_done"] = index + 1
            state["train_steps"] += steps
            state["wall_time_s"] += time.perf_counter() - t0
            line = {**snap, "bin": index, "bin_attempts": summary["attempts"], "bin_successes": summary["successes"],
                    "bin_cleared": bool(summary["cleared"]), "bin_objects": summary["objects"],
                    "bin_explored": per_bin["explored"], "train_steps": state["train_steps"],
                    **{k: (v if v is None or math.isfinite(v) else None) for k, v in zip(LOSS_KEYS, means)},
                    "wall_time_s": round(state["wall_time_s"], 3)}
            if cfg.ssl.variant == "on":
                line["pseudo_label_fraction"] = None
            state["history"].append(line)
            if bool(per_bin["nonfinite"]) or not all(v is None or math.isfinite(v) for v in means):
                state["status"], state["reason"] = "diverged", f"non-finite loss in bin {index + 1}"
            write_bytes(ckpt_path, _save_bytes(payload()))
            write_text(out / "metrics.jsonl", "".join(json.dumps(h) + "\n" for h in state["history"]))
            bar.update(metrics)

    dataset = None
    if cfg.dataset and state["status"] == "ok":
        dataset = ingest_run(out, cfg.sim.resolution, state["bins_done"])
    res = result(cfg, state, metrics, device, dataset)
    write_json(result_path, res)
    return res


def result(cfg: OnlineConfig, state: dict, metrics, device, dataset: str | None) -> dict:
    from sslbench.online.metrics import TrailingMetrics

    first = TrailingMetrics(window=cfg.window)
    for b in metrics.bins[:cfg.window]:
        first.add_bin(b.attempts, b.successes, b.cleared)
    return {
        "kind": "online", "status": state["status"], "reason": state["reason"],
        "success_rate": metrics.success_rate(), "bin_completion_rate": metrics.bin_completion_rate(),
        "attempts": sum(b.attempts for b in metrics.bins), "successes": sum(b.successes for b in metrics.bins),
        "bins": len(metrics.bins), "bins_cleared": sum(b.cleared for b in metrics.bins), "window": cfg.window,
        "success_rate_first_window": first.success_rate(),
        "bin_completion_rate_first_window": first.bin_completion_rate(),
        "train_steps": state["train_steps"], "variant": cfg.ssl.variant, "seed": cfg.seed,
        "wall_time_s": round(state["wall_time_s"], 3), "device": str(device), "dataset": dataset,
    }


def ingest_run(out: Path, resolution: int, bins: int) -> str:
    """Ingest the run's episode logs (in bin order) into ``out/dataset``; resumable (ingest skips known logs)."""
    from sslbench.ingest import ingest_logs
    from sslbench.sim.collect import log_paths

    paths = [log_paths(out / "logs", i)[0] for i in range(bins)]
    report = ingest_logs(paths, out / "dataset", resolution=resolution)
    if not report.complete:
        reasons = "; ".join(f"{d.episode_id}: {d.reason}" for d in report.dropped)
        raise RuntimeError(f"ingest of {out / 'logs'} dropped data: {reasons}")
    return str(out / "dataset")


class _Bar:
    """A rich progress bar over bins: trailing SR and BCR."""

    def __init__(self, enabled: bool, cfg: OnlineConfig, state: dict):
        self.enabled, self.cfg, self.state = enabled, cfg, state
        self.progress = None

    def __enter__(self) -> "_Bar":
        if self.enabled:
            from rich.progress import BarColumn, MofNCompleteColumn, Progress, TextColumn, TimeElapsedColumn, TimeRemainingColumn

            self.progress = Progress(TextColumn(f"[bold]online[/] {self.cfg.ssl.variant} seed {self.cfg.seed}"),
                                     BarColumn(), MofNCompleteColumn(), TextColumn("{task.description}"),
                                     TimeElapsedColumn(), TimeRemainingColumn())
            self.progress.__enter__()
            self.task = self.progress.add_task("", total=self.cfg.bins, completed=self.state["bins_done"])
        return self

    def update(self, metrics) -> None:
        if self.progress is not None:
            self.progress.update(self.task, completed=len(metrics.bins),
                                 description=f"SR {metrics.success_rate():.0%} BCR {metrics.bin_completion_rate():.0%}")

    def __exit__(self, *exc) -> None:
        if self.progress is not None:
            self.progress.__exit__(*exc)
