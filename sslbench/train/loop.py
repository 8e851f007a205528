"""``train(cfg, out_dir)``: epochs of the training step over the train split, evaluation, checkpoints, resume.

Run directory (docs/architecture.md): ``config.json`` (resolved), ``metrics.jsonl`` (one line per epoch),
``checkpoint.pt`` (after every epoch, atomic), ``result.json``.

Randomness: epoch ``e`` draws its shuffle from a CPU generator seeded with ``(seed, e, 0)`` and its
augmentation and actor samples from a generator on the training device seeded with ``(seed, e, 1)``.
With the networks, optimizers, temperature and PseudoLabeler state restored from the checkpoint, a
resumed run therefore computes exactly the numbers of an uninterrupted one, on the same device and
thread count.

Resuming accepts a changed ``epochs`` (continue a run) and, in ``RESUMABLE_CHANGES``, a changed
``device`` or ``threads`` (moving a run to a GPU is legitimate), but those two can change the numbers:
another device, or another CPU thread count, reduces floating-point sums in another order (and a CUDA
generator draws other random numbers than a CPU one). Such a resume is therefore recorded: the
checkpoint and ``result.json`` carry ``resumed_with_changes``, a list of ``{"epoch": e, "key": k,
"from": old, "to": new}`` (``e`` = the epochs done before the resume), empty for a run that never changed.
"""

from __future__ import annotations

import json
import math
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import torch

from sslbench.atomic import TMP_SUFFIX, write_bytes, write_json, write_text
from sslbench.rundir import finished_result
from sslbench.errors import UserError
from sslbench.train.config import TrainConfig

CHECKPOINT = "checkpoint.pt"
METRIC_KEYS = ("critic_loss", "actor_loss", "critic_loss_u", "actor_loss_u", "pseudo_label_fraction")
# config keys that may change when a run directory is resumed
RESUMABLE_CHANGES = ("epochs", "device", "threads", "tracking")
# of those, the ones that can change the numbers: recorded in ``resumed_with_changes`` (module docstring)
NUMERIC_CHANGES = ("device", "threads")


def epoch_seed(seed: int, epoch: int, stream: int) -> int:
    """A distinct 63-bit seed per (run seed, epoch, stream)."""
    return (seed * 1_000_003 + epoch * 7_919 + stream * 104_729 + 0x5EED) % (2**63 - 1)


def resolve_device(name: str) -> torch.device:
    try:
        device = torch.device(name)
    except RuntimeError:
        raise UserError(f"unknown device {name!r}; use cpu or cuda[:N]") from None
    if device.type == "cuda" and not torch.cuda.is_available():
        raise UserError(f"device {name!r} requested but CUDA is not available here")
    if device.type == "cuda" and device.index is not None and device.index >= torch.cuda.device_count():
        count = torch.cuda.device_count()
        raise UserError(f"device {name!r} requested but this machine has {count} GPU{'s' if count != 1 else ''} "
                        f"(cuda:0 to cuda:{count - 1})")
    if device.type not in ("cpu", "cuda"):
        raise UserError(f"unsupported device {name!r}; use cpu or cuda[:N]")
    if device.type == "cpu":
        flush_denormals()
    return device


def flush_denormals() -> None:
    """Flush denormal floats (magnitude below 1.2e-38) to zero in CPU arithmetic (``torch.set_flush_denormal``,
    the CPU's FTZ/DAZ mode; a no-op where the CPU lacks it). Every training path calls it through
    :func:`resolve_device`.

    Why: denormals make CPU floating point 10-100x slower, and long runs make them. Weights of channels that
    no longer get a gradient shrink towards 0 under weight decay, and Adam's first moment of a zero gradient
    shrinks by beta1 = 0.9 a step. After ~1,300 online steps at 64x64 the conv weights and Adam moments held
    thousands of denormals and an online attempt (10 steps) took 7 s instead of 0.65 s, growing with every
    bin. Flushing changes only values below 1.2e-38; a seed still gives the same numbers."""
    torch.set_flush_denormal(True)


def _finite_or_none(x: float | None) -> float | None:
    return x if x is not None and math.isfinite(x) else None


def _save_bytes(obj: Any) -> bytes:
    import io

    buf = io.BytesIO()
    torch.save(obj, buf)
    return buf.getvalue()


def _check_out_dir(out: Path) -> None:
    """Refuse an ``out`` that is a file, or a non-empty directory that is no run directory (a run's
    ``config.json``, or the ``run.json`` the runner writes before training; a dataset store is named)."""
    if out.exists() and not out.is_dir():
        raise UserError(f"--out {out}: is a file; give a run directory")
    if not out.is_dir() or (out / "config.json").exists() or (out / "run.json").exists():
        return
    if (out / "zarr.json").exists():
        raise UserError(f"--out {out}: is a dataset store (it has zarr.json), not a run directory; "
                        "give a new --out directory")
    if any(not _atomic_leftover(p.name) for p in out.iterdir()):
        raise UserError(f"--out {out}: holds other files but no run (no config.json); "
                        "give a new or empty --out directory")


def _atomic_leftover(name: str) -> bool:
    """Whether ``name`` is the temporary file of an interrupted atomic write (:func:`sslbench.atomic.temp_path`)."""
    return name.startswith(".") and name.endswith(TMP_SUFFIX)


def _check_same_run(out: Path, resolved: dict) -> None:
    from sslbench.rundir import check_same_run

    check_same_run(out, resolved, RESUMABLE_CHANGES, run="a run", fresh="a new --out directory",
                   fresh_differ="a new --out directory to start another run")


def _numeric_changes(ckpt: dict, resolved: dict, epoch: int) -> list[dict]:
    """The ``NUMERIC_CHANGES`` keys whose value differs from the config the checkpoint was written under."""
    old = ckpt.get("config") or {}
    return [{"epoch": int(epoch), "key": k, "from": old.get(k), "to": resolved.get(k)}
            for k in NUMERIC_CHANGES if k in old and old.get(k) != resolved.get(k)]


def train(cfg: TrainConfig, out_dir: str | Path, progress: bool = True, cache_dir: str | Path | None = None) -> dict:
    """Train, evaluate each epoch, checkpoint; resume when ``out_dir`` holds a checkpoint. Returns result.json.

    At the end of an ``ok`` run the final EMA network gets the dense ground-truth figures (where the eval
    split has ``gt_q``) and, with ``evaluation.sim``, its closed-loop success in the simulator (the
    baselines' rates cached in ``cache_dir`` when given: every run of a grid plays the same bins)."""
    run = open_run(cfg, out_dir)
    if isinstance(run, dict):
        return run
    try:
        outcome = _epochs(run, progress)
        run.final_evaluation(outcome, cache_dir)
    except (KeyboardInterrupt, UserError):
        raise
    except Exception as exc:  # the run failed: record why, keep the last checkpoint for a retry
        return run.fail(exc)
    return run.write_result(outcome)


def open_run(cfg: TrainConfig, out_dir: str | Path, load_split=None) -> "Run | dict":
    """Everything :func:`train` does before the first epoch: check what a user can get wrong (before anything
    is written), load the splits (``load_split(path, name, size=None)``, default
    :func:`sslbench.dataset.load_split`), write ``config.json`` and ``metrics.jsonl``, build the learner and
    restore it from ``out_dir``'s checkpoint. Returns the :class:`Run`, or the ``result.json`` of a run that
    needs no more work. The packed engine (``sslbench.train.packed``) opens each of its runs with it."""
    if load_split is None:
        from sslbench.dataset import load_split
    from sslbench.model.checkpoint import build_model, read_checkpoint
    from sslbench.model.convsac import ConvSAC
    from sslbench.train.step import Learner

    out = Path(out_dir)
    _check_out_dir(out)
    device = resolve_device(cfg.device)
    if cfg.threads is not None:
        torch.set_num_threads(cfg.threads)

    # everything a user can get wrong is checked before anything is written
    init_ckpt = read_checkpoint(cfg.init) if cfg.init else None
    if init_ckpt is not None:
        from sslbench.config import validate
        from sslbench.train.config import NetworkConfig

        init_net = validate(NetworkConfig, init_ckpt["network"], f"{cfg.init} network")
        if cfg.network != NetworkConfig() and cfg.network != init_net:
            raise UserError(f"network config differs from the --init checkpoint's ({cfg.init}); drop 'network:' "
                            "to take the checkpoint's")
        cfg = cfg.model_copy(update={"network": init_net})
    train_split = load_split(cfg.data, cfg.train_split, size=cfg.train_size)
    eval_split = load_split(cfg.data, cfg.eval_split)
    val_split = load_split(cfg.data, cfg.evaluation.val_split) if cfg.evaluation.val_split else None
    n = int(train_split.states.shape[0])
    if n == 0:
        raise UserError(f"{cfg.data}: split {cfg.train_split!r} is empty")
    if int(eval_split.states.shape[0]) == 0:  # a run scores itself on it every epoch
        raise UserError(f"{cfg.data}: eval split {cfg.eval_split!r} is empty; a run is scored on it each epoch "
                        "(give it attempts with `sslbench dataset split --eval N`, or name another split as eval_split)")
    resolved = cfg.model_dump(mode="json")
    _check_same_run(out, resolved)

    done = finished_result(out, CHECKPOINT, "epochs", cfg.epochs)
    if done is not None:
        return done

    torch.manual_seed(cfg.seed)  # module initialisation only; the run itself uses explicit generators
    net = ConvSAC(cfg.network).to(device)
    if init_ckpt is not None:
        net.load_state_dict(build_model(init_ckpt, "ema").state_dict())
    image_shape = tuple(int(v) for v in train_split.states.shape[-2:])
    learner = Learner.create(cfg, net, image_shape, n)
    out.mkdir(parents=True, exist_ok=True)  # only now: a run that cannot start leaves nothing behind
    write_json(out / "config.json", resolved)

    state: dict[str, Any] = {"epoch": 0, "history": [], "wall_time_s": 0.0, "resumed_with_changes": [], "final": {}}
    ckpt_path = out / CHECKPOINT
    if ckpt_path.exists():
        ckpt = read_checkpoint(ckpt_path, device)
        learner.load_state_dict(ckpt)
        state = {k: ckpt.get(k, default) for k, default in state.items()}
        state["history"] = list(state["history"])
        # a device or thread count other than the checkpoint's (its own config, so a resume that was killed
        # before its first checkpoint cannot hide a change): the numbers may differ from here on
        state["resumed_with_changes"] = [*state["resumed_with_changes"],
                                         *_numeric_changes(ckpt, resolved, state["epoch"])]
    from sslbench.train.evaluate import constant_mse, constant_predictor_mse

    baseline, best_constant = constant_predictor_mse(train_split.rewards, eval_split)
    constants = constant_mse(float(train_split.rewards.float().mean()), eval_split)
    run = Run(cfg, out, device, resolved, train_split, eval_split, val_split, image_shape, learner, state,
              baseline, best_constant, constants)
    write_text(out / "metrics.jsonl", "".join(json.dumps(h) + "\n" for h in state["history"]))
    return run


@dataclass
class Run:
    """One opened run (:func:`open_run`): its splits, learner and progress ``state`` (epoch, history, wall time,
    resume record, final figures), and the writes of its run directory."""

    cfg: TrainConfig
    out: Path
    device: torch.device
    resolved: dict
    train_split: Any
    eval_split: Any
    val_split: Any
    image_shape: tuple[int, int]
    learner: Any  # sslbench.train.step.Learner
    state: dict
    baseline: float
    best_constant: float
    constants: dict
    tracker: Any = None  # sslbench.tracking.Tracker, opened at the first epoch's end

    def track(self, line: dict, step: int) -> None:
        """Send a metrics line to the run's tracker (``cfg.tracking``)."""
        if self.tracker is None:
            from sslbench.tracking import open_tracker

            self.tracker = open_tracker(self.cfg.tracking, self.out)
        self.tracker.log_metrics(line, step)

    def close_tracker(self) -> None:
        if self.tracker is not None:
            self.tracker.close()
            self.tracker = None

    @property
    def num_samples(self) -> int:
        return int(self.train_split.states.shape[0])

    @property
    def metric_keys(self) -> tuple[str, ...]:
        """The per-step losses an epoch's line averages: :data:`METRIC_KEYS`, and ``anchor_loss`` (L^a before
        its weight) for a run with the warm-start anchor."""
        return METRIC_KEYS + (("anchor_loss",) if self.learner.anchor is not None else ())

    @property
    def has_lower_bound(self) -> bool:
        """Whether the threshold-above-tau_lb figures apply (``PseudoLabeler.above_lower_bound``'s rule)."""
        return self.cfg.ssl.variant in ("flexmatch", "freematch") and self.cfg.ssl.tau_lb is not None

    def payload(self) -> dict:
        """The checkpoint: the model format, the learner's state, the progress state and the config."""
        from sslbench.model.checkpoint import FORMAT, FORMAT_VERSION

        return {"format": FORMAT, "format_version": FORMAT_VERSION,
                "network": self.cfg.network.model_dump(mode="json"), "resolution": list(self.image_shape),
                **self.learner.state_dict(), **self.state, "config": self.resolved}

    def end_epoch(self, epoch: int, means: list[float], above_pixels: float, above_steps: float, nonfinite: bool,
                  t0: float) -> tuple | None:
        """After the steps of ``epoch`` (0-based; ``means`` of :attr:`metric_keys` over its steps, the
        threshold-above-tau_lb means, whether a loss was non-finite, the epoch's start ``t0``): the divergence
        checks, evaluation, the metrics line, checkpoint and ``metrics.jsonl``. Returns the outcome
        ``("diverged", epoch, reason)``, or None to go on."""
        from sslbench.train.evaluate import evaluate

        cfg, state, learner = self.cfg, self.state, self.learner
        if nonfinite or not all(math.isfinite(v) for v in means):
            return ("diverged", epoch + 1, f"non-finite loss in epoch {epoch + 1}")
        ev = evaluate(learner.ema, self.eval_split, self.device)
        if not math.isfinite(ev["eval_mse"]):
            return ("diverged", epoch + 1, f"non-finite evaluation in epoch {epoch + 1}")
        val = evaluate(learner.ema, self.val_split, self.device) if self.val_split is not None else {}
        state["wall_time_s"] = state["wall_time_s"] + time.perf_counter() - t0
        has_lb = self.has_lower_bound
        line = {"epoch": epoch + 1, **dict(zip(self.metric_keys, means)), **ev,
                "val_mse": val.get("eval_mse"), "val_mse_attempts": val.get("eval_mse_attempts"),
                "threshold_above_lb_steps": above_steps if has_lb else None,
                "threshold_above_lb_pixels": above_pixels if has_lb else None,
                "wall_time_s": state["wall_time_s"]}
        if cfg.ssl.variant == "on":
            line["pseudo_label_fraction"] = None
        line = {k: (_finite_or_none(v) if isinstance(v, float) else v) for k, v in line.items()}
        state["history"].append(line)
        state["epoch"] = epoch + 1
        state["final"] = {}  # figures of an earlier network (a finished run continued with more epochs)
        write_bytes(self.out / CHECKPOINT, _save_bytes(self.payload()))
        write_text(self.out / "metrics.jsonl", "".join(json.dumps(h) + "\n" for h in state["history"]))
        self.track(line, epoch + 1)
        return None

    def final_evaluation(self, outcome: tuple, cache_dir: str | Path | None = None) -> None:
        """For an ``ok`` outcome, :func:`final_evaluation` of the EMA network once (kept in the checkpoint)."""
        if outcome[0] == "ok" and not self.state["final"]:
            self.state["final"] = final_evaluation(self.cfg, self.learner.ema, self.eval_split, self.device,
                                                   self.image_shape, cache_dir)
            write_bytes(self.out / CHECKPOINT, _save_bytes(self.payload()))

    def result(self, status: str, diverged_epoch: int | None = None, reason: str | None = None) -> dict:
        """The ``result.json`` of the run as it stands."""
        cfg, state = self.cfg, self.state
        last = state["history"][-1] if state["history"] else {}
        ssl = cfg.ssl.variant != "on"
        fr = [h["pseudo_label_fraction"] for h in state["history"]]
        return {
            "eval_mse": last.get("eval_mse"), "eval_mse_attempts": last.get("eval_mse_attempts"),
            "eval_mse_negatives": last.get("eval_mse_negatives"), "eval_bce": last.get("eval_bce"),
            "epochs": state["epoch"], "status": status, "diverged_epoch": diverged_epoch, "reason": reason,
            "pseudo_label_fraction_first": fr[0] if ssl and fr else None,
            "pseudo_label_fraction_last": fr[-1] if ssl and fr else None,
            "train_size": self.num_samples, "wall_time_s": state["wall_time_s"], "device": str(self.device),
            "constant_predictor_mse": self.baseline, "best_constant_mse": self.best_constant, "variant": cfg.ssl.variant,
            "constant_mse_attempts": self.constants["constant_mse_attempts"],
            "constant_mse_negatives": self.constants["constant_mse_negatives"],
            "val_mse": last.get("val_mse"),
            "resumed_with_changes": list(state["resumed_with_changes"]),
            **state["final"],
        }

    def write_result(self, outcome: tuple) -> dict:
        """Write and return ``result.json`` for the outcome ``("ok",)`` or ``("diverged", epoch, reason)``."""
        res = self.result(*outcome)
        write_json(self.out / "result.json", res)
        if self.tracker is not None and outcome[0] == "ok":
            self.track({k: v for k, v in res.items() if k in FINAL_KEYS}, self.state["epoch"])
        self.close_tracker()
        return res

    def fail(self, exc: BaseException) -> dict:
        """Record an exception as a ``failed`` result (the last checkpoint stays for a retry)."""
        res = self.result("failed", reason=f"{type(exc).__name__}: {str(exc).splitlines()[0] if str(exc) else ''}"[:500])
        write_json(self.out / "result.json", res)
        self.close_tracker()
        return res


FINAL_KEYS = ("dense_gt_mse", "dense_gt_constant_mse", "dense_gt_mse_policy", "dense_gt_constant_mse_policy",
              "actor_angle_deg_median", "actor_outside_cone", "argmax_graspable", "sim_success_rate",
              "sim_heuristic_success_rate", "sim_random_success_rate", "sim_attempts", "sim_bins_cleared")


def final_evaluation(cfg: TrainConfig, net, eval_split, device, image_shape, cache_dir) -> dict:
    """The figures measured once, on the final EMA network: dense ground truth (None where the eval split
    has no ``gt_q``) and closed-loop success (None without ``evaluation.sim``); keys :data:`FINAL_KEYS`."""
    from sslbench.train.evaluate import dense_gt_metrics

    out: dict[str, Any] = dict.fromkeys(FINAL_KEYS)
    if cfg.evaluation.dense:
        dense = dense_gt_metrics(net, eval_split, device)
        if dense is not None:
            out.update({k: v for k, v in dense.items() if k in out})
    sim_cfg = cfg.evaluation.sim
    if sim_cfg is not None:
        from sslbench.model.checkpoint import Policy
        from sslbench.sim.evaluate import evaluate_model

        if sim_cfg.resolution is None:
            sim_cfg = sim_cfg.model_copy(update={"resolution": int(image_shape[0])})
        sim = evaluate_model(Policy(net, device), sim_cfg, cache_dir=cache_dir)
        out.update(sim_success_rate=sim["success_rate"], sim_heuristic_success_rate=sim["heuristic_success_rate"],
                   sim_random_success_rate=sim["random_success_rate"], sim_attempts=sim["attempts"],
                   sim_bins_cleared=sim["bins_cleared"], sim=sim)
    return out


def epoch_randomness(seed: int, epoch: int, n: int, device: torch.device) -> tuple[torch.Tensor, torch.Generator]:
    """Epoch ``epoch``'s shuffle of the ``n`` training samples (on ``device``) and the generator of its
    augmentation and actor samples (module docstring)."""
    perm = torch.randperm(n, generator=torch.Generator().manual_seed(epoch_seed(seed, epoch, 0)))
    gen = torch.Generator(device=device).manual_seed(epoch_seed(seed, epoch, 1))
    return perm.to(device), gen


def _epochs(run: Run, progress: bool) -> tuple:
    from rich.progress import BarColumn, MofNCompleteColumn, TimeElapsedColumn, TimeRemainingColumn

    from sslbench.progress import progress as progress_bar

    from sslbench.train.step import Batch, train_step

    cfg, learner, device, state = run.cfg, run.learner, run.device, run.state
    states = run.train_split.states.to(device)
    pixels = run.train_split.pixels.long().to(device)
    actions = run.train_split.actions.float().to(device)
    rewards = run.train_split.rewards.float().to(device)
    n, bsz = states.shape[0], cfg.optim.batch_size
    steps = math.ceil(n / bsz)
    learner.net.train()
    columns = ["[bold]train[/] {task.description}", BarColumn(), MofNCompleteColumn(),
               TimeElapsedColumn(), TimeRemainingColumn()]
    with progress_bar(*columns, enabled=progress) as bar:
        task = bar.add_task(cfg.ssl.variant, total=cfg.epochs, completed=state["epoch"])
        for epoch in range(state["epoch"], cfg.epochs):
            t0 = time.perf_counter()
            perm, gen = epoch_randomness(cfg.seed, epoch, n, device)
            keys = run.metric_keys
            sums = torch.zeros(len(keys) + 2, device=device)
            nonfinite = torch.zeros((), dtype=torch.bool, device=device)
            for i in range(steps):
                idx = perm[i * bsz:(i + 1) * bsz]
                stats = train_step(learner, Batch(states[idx], pixels[idx], actions[idx], rewards[idx], idx), gen)
                above = stats.get("threshold_above_lb", sums.new_zeros(()))
                sums += torch.stack([*(stats[k] for k in keys), above, (above > 0).to(above.dtype)])
                nonfinite |= stats["nonfinite"]
            *means, above_pixels, above_steps = (sums / steps).tolist()  # the one sync of the epoch
            outcome = run.end_epoch(epoch, means, above_pixels, above_steps, bool(nonfinite), t0)
            if outcome is not None:
                return outcome
            bar.update(task, advance=1, description=f"{cfg.ssl.variant} mse {state['history'][-1]['eval_mse']:.4f}")
    return ("ok",)
