"""``sslbench train`` (one ConvSAC / SSL-ConvSAC run) and ``sslbench pretrain`` (offline dense pretraining)."""

from __future__ import annotations

from pathlib import Path
from typing import Any

import typer


def register(app: typer.Typer) -> None:
    app.command("train")(train)
    app.command("pretrain")(pretrain)


def _load_yaml(path: Path | None) -> dict:
    from sslbench.errors import UserError

    if path is None:
        return {}
    import yaml

    try:
        data = yaml.safe_load(Path(path).read_text())
    except UnicodeDecodeError:
        raise UserError(f"--config {path} is not a text file (not UTF-8)") from None
    except OSError as exc:
        raise UserError(f"cannot read --config {path}: {exc.strerror}") from None
    except yaml.YAMLError as exc:
        raise UserError(f"--config {path} is not valid YAML: {str(exc).splitlines()[0]}") from None
    if data is None:
        return {}
    if not isinstance(data, dict):
        raise UserError(f"--config {path} must hold a mapping of TrainConfig keys")
    return data


def _parse_topk(value: str | None) -> int | None | str:
    """'full' -> None (no top-k), a positive integer -> k; anything else is a UserError."""
    from sslbench.errors import UserError

    if value is None:
        return "unset"
    if value.strip().lower() == "full":
        return None
    try:
        k = int(value)
    except ValueError:
        raise UserError(f"--topk {value!r}: give a positive integer (5, 100) or 'full'") from None
    if k < 1:
        raise UserError(f"--topk {value!r}: give a positive integer (5, 100) or 'full'")
    return k


def _set(data: dict, dotted: str, value: Any, overridden: list[str]) -> None:
    """Set a dotted key; remember it when it replaces a value from the YAML file."""
    *parents, last = dotted.split(".")
    node = data
    for p in parents:
        node = node.setdefault(p, {})
        if not isinstance(node, dict):
            from sslbench.errors import UserError

            raise UserError(f"--config: {p!r} must be a mapping")
    if last in node and node[last] != value:
        overridden.append(f"{dotted}={node[last]!r} -> {value!r}")
    node[last] = value


def train(
    data: str = typer.Argument(None, help="Dataset store (with train/eval splits); may come from --config."),
    variant: str = typer.Option(None, "--variant", help="on | fixmatch | flexmatch | freematch"),
    tau: float = typer.Option(None, "--tau", help="Confidence threshold (default 0.95)."),
    tau_lb: float = typer.Option(None, "--tau-lb", help="Lower bound on adaptive thresholds (0.5, 0.7, 0.9)."),
    soft: bool = typer.Option(None, "--soft/--no-soft", help="Soft (softmax) weighting of pseudo-labels."),
    contextual: bool = typer.Option(None, "--contextual/--no-contextual", help="Per-pixel curriculum state."),
    topk: str = typer.Option(None, "--topk", help="Keep the k most confident pseudo-labels per image: 5, 100 or full."),
    epochs: int = typer.Option(None, "--epochs", help="Epochs over the training split."),
    seed: int = typer.Option(None, "--seed", help="Seed of every random draw of the run."),
    out: Path = typer.Option(..., "--out", help="Run directory (rerun the same command to resume)."),
    device: str = typer.Option(None, "--device", help="cpu | cuda | cuda:N"),
    init: Path = typer.Option(None, "--init", help="Checkpoint to start from (sslbench pretrain, or a run's checkpoint.pt)."),
    train_size: int = typer.Option(None, "--train-size", help="Use the first N attempts of the train split."),
    threads: int = typer.Option(None, "--threads", help="Torch intra-op threads."),
    config: Path = typer.Option(None, "--config", help="YAML with TrainConfig keys; command-line flags win (and are listed)."),
    quiet: bool = typer.Option(False, "--quiet", help="No progress bar."),
) -> None:
    """Train ConvSAC (variant on) or SSL-ConvSAC into RUN_DIR: config.json, metrics.jsonl, checkpoint.pt, result.json."""
    from sslbench.config import validate
    from sslbench.errors import UserError
    from sslbench.progress import results
    from sslbench.train import train as run_train
    from sslbench.train.config import TrainConfig

    console = results(stderr=True)
    data_dict = _load_yaml(config)
    overridden: list[str] = []
    k = _parse_topk(topk)
    flags = {
        "data": data, "ssl.variant": variant, "ssl.tau": tau, "ssl.tau_lb": tau_lb, "ssl.soft": soft,
        "ssl.contextual": contextual, "epochs": epochs, "seed": seed, "device": device,
        "init": str(init) if init is not None else None, "train_size": train_size, "threads": threads,
    }
    for key, value in flags.items():
        if value is not None:
            _set(data_dict, key, value, overridden)
    if k != "unset":
        _set(data_dict, "ssl.topk", k, overridden)
    if "data" not in data_dict:
        raise UserError("no dataset: give DATA or 'data:' in --config")
    cfg = validate(TrainConfig, data_dict, "train config")
    if out.exists() and not out.is_dir():
        raise UserError(f"--out {out}: is a file; give a run directory")
    if cfg.init is not None:  # a bad checkpoint is refused before the run directory is touched
        from sslbench.model.checkpoint import build_model, read_checkpoint

        build_model(read_checkpoint(cfg.init))
    if overridden:
        console.print(f"[yellow]note[/yellow]: flags override --config: {'; '.join(overridden)}")
    result = run_train(cfg, out, progress=not quiet)
    _print_result(result, out)
    if result["status"] == "failed":
        raise typer.Exit(1)


def _fmt(v: Any) -> str:
    if isinstance(v, float):
        return f"{v:.6g}"
    return "-" if v is None else str(v)


def _print_result(result: dict, out: Path) -> None:
    from rich.table import Table

    from sslbench.progress import results

    table = Table(title=f"sslbench train: {out}", show_header=True)
    table.add_column("metric")
    table.add_column("value", justify="right")
    for key in ("status", "variant", "epochs", "train_size", "eval_mse", "eval_mse_attempts", "eval_mse_negatives",
                "eval_bce", "constant_predictor_mse", "best_constant_mse", "pseudo_label_fraction_first", "pseudo_label_fraction_last",
                "diverged_epoch", "reason", "wall_time_s", "device"):
        if key in result:
            table.add_row(key, _fmt(result[key]))
    if isinstance(result.get("eval_mse"), float):
        table.add_row("eval_mse x 1e3 (Table I)", f"{result['eval_mse'] * 1e3:.2f}")
    results().print(table)


def pretrain(
    data: str = typer.Argument(..., help="Offline dataset store with gt_q / gt_action."),
    epochs: int = typer.Option(100, "--epochs", min=1, help="Epochs over the data (paper: 100)."),
    out: Path = typer.Option(..., "--out", help="Checkpoint to write (loadable by collect --policy model:PATH and train --init)."),
    split: str = typer.Option(None, "--split", help="Train on this stored split only (default: every attempt)."),
    seed: int = typer.Option(0, "--seed"),
    device: str = typer.Option("cpu", "--device", help="cpu | cuda | cuda:N"),
    threads: int = typer.Option(None, "--threads", help="Torch intra-op threads."),
    lr: float = typer.Option(None, "--lr", help="Adam learning rate (default 1e-4)."),
    config: Path = typer.Option(None, "--config", help="YAML with 'network:' / 'optim:' / 'loss:' / 'augment:' keys of PretrainConfig (augment: flips and RGB order, on by default)."),
    quiet: bool = typer.Option(False, "--quiet", help="No progress bar."),
) -> None:
    """Dense offline pretraining of ConvSAC against ground-truth Q maps and surface-normal actions."""
    from rich.table import Table

    from sslbench.config import validate
    from sslbench.progress import results
    from sslbench.train.pretrain import PretrainConfig
    from sslbench.train.pretrain import pretrain as run_pretrain

    d = _load_yaml(config)
    overridden: list[str] = []
    for key, value in {"data": data, "out": str(out), "epochs": epochs, "seed": seed, "device": device,
                       "split": split, "threads": threads, "optim.lr": lr}.items():
        if value is not None:
            _set(d, key, value, overridden)
    from sslbench.errors import UserError

    if out.is_dir():
        raise UserError(f"--out {out}: is a directory; give the checkpoint file to write")
    if lr is not None and not lr > 0:
        raise UserError(f"--lr {lr}: the learning rate must be positive")
    cfg = validate(PretrainConfig, d, "pretrain config")
    summary = run_pretrain(cfg, progress=not quiet)
    table = Table(title=f"sslbench pretrain: {out}")
    table.add_column("metric")
    table.add_column("value", justify="right")
    for key, value in summary.items():
        table.add_row(key, _fmt(value))
    results().print(table)
