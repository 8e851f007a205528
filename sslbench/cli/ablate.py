"""``sslbench ablate``: run a recipe's grid of training runs, resumably and in parallel."""

from __future__ import annotations

import sys
from pathlib import Path

import typer

ONLY_HELP = ("Run only matching runs: 'variant=flexmatch,topk=full' (comma = and), 'variant=on|fixmatch' "
             "(any of), 'tau_lb>=0.7', 'soft!=yes', 'a=1;b=2' (semicolon = or). "
             "Axes: variant tau tau_lb soft contextual topk train_size seed.")


def register(app: typer.Typer) -> None:
    app.command("ablate")(ablate)


def _fmt_s(s: float) -> str:
    s = int(round(s))
    return f"{s // 3600}h{s % 3600 // 60:02d}m" if s >= 3600 else f"{s // 60}m{s % 60:02d}s"


def check_device(name: str, where: str, here: bool = True) -> None:
    """Refuse a device the runs cannot train on (one line naming where it was set), before anything runs. With
    ``here`` false (the runs go to other machines: ray, slurm) CUDA need not be here, only the name is checked."""
    import torch

    from sslbench.errors import UserError
    from sslbench.train.loop import resolve_device

    try:
        if here or not name.startswith("cuda"):
            resolve_device(name)
        else:
            torch.device(name)
    except RuntimeError:  # torch.device: not a device name
        raise UserError(f"{where}: unknown device {name!r}; use cpu or cuda[:N]") from None
    except UserError as exc:
        raise UserError(f"{where}: {exc}") from None


def check_run_devices(runs, device: str | None, recipe, recipe_path: Path, section: str, here: bool) -> None:
    """:func:`check_device` of every planned run's device: ``--device``, or the recipe's ``section`` (or a grid
    block's own train settings)."""
    from sslbench.runner.recipe import block_train

    for name, block in {r.config["device"]: r.block for r in runs}.items():
        if device:
            where = "--device"
        elif "device" in block_train(recipe, block):
            where = f"recipe {recipe_path} grid block {block!r} train.device"
        else:
            where = f"recipe {recipe_path} {section}.device"
        check_device(name, where, here)


def check_report_dir(path: Path | None) -> None:
    """Refuse a ``--report`` folder that cannot be written before the runs, not after them."""
    import os

    from sslbench.errors import UserError

    if path is None:
        return
    if path.exists() and not path.is_dir():
        raise UserError(f"--report {str(path)!r} exists and is not a directory")
    existing = next(p for p in [path, *path.absolute().parents] if p.exists())
    if not existing.is_dir():
        raise UserError(f"--report {str(path)!r}: {existing} is a file, not a folder")
    if not os.access(existing, os.W_OK | os.X_OK):
        raise UserError(f"--report {str(path)!r}: {existing} is not writable")


def ablate(
    grid: Path = typer.Option(..., "--grid", help="Recipe YAML (recipes/quick.yaml, recipes/paper.yaml, ...)."),
    runs_dir: Path = typer.Option(Path("runs"), "--runs-dir", help="Results store: one directory per run."),
    workers: int = typer.Option(None, "--workers", min=1,
                                help="Runs at a time (default: cores / threads; 1 on CUDA; slurm: 64 array tasks)."),
    threads: int = typer.Option(1, "--threads-per-run", min=1, help="Torch/OMP/MKL threads inside each run."),
    engine: str = typer.Option("local", "--engine", help="local (a fresh process per run), packed (a "
                               "process per pack of runs trained as one batched model), ray or slurm (submitit)."),
    pack: int = typer.Option(None, "--pack", min=1, help="packed (default 16), ray, slurm: train up to N runs of the "
                             "same network shape and data together, one task per pack."),
    runs_per_job: int = typer.Option(1, "--runs-per-job", min=1, help="slurm, without --pack: runs one after "
                                     "another in one job."),
    worker_output: bool = typer.Option(False, "--worker-output", help="ray: show the workers' output here."),
    device: str = typer.Option(None, "--device", help="Override the recipe's train.device (cpu, cuda, cuda:1)."),
    dry_run: bool = typer.Option(False, "--dry-run", help="Print the plan (runs, done, estimated time) and stop."),
    only: str = typer.Option(None, "--only", help=ONLY_HELP),
    report: Path = typer.Option(None, "--report", help="Write the report (sslbench report) here after the grid."),
    address: str = typer.Option(None, "--address", help="ray: cluster address, e.g. 'auto'; default starts a local Ray."),
    cpus_per_run: float = typer.Option(None, "--cpus-per-run", help="ray/slurm: CPUs per run (default: threads)."),
    gpus_per_run: float = typer.Option(None, "--gpus-per-run", help="ray: GPU fraction per task (0.25 = 4 runs per "
                                       "GPU); slurm: whole GPUs per job (to share a GPU, --pack). A task is a run, "
                                       "or a pack with --pack."),
    partition: str = typer.Option(None, "--partition", help="slurm: partition."),
    time_min: int = typer.Option(60, "--time-min", help="slurm: time limit per job, minutes (requeued runs resume)."),
) -> None:
    """Run a recipe's grid: collect its dataset if missing, skip DONE runs, resume partial ones, record failures."""
    import importlib.util
    import time

    from rich.console import Group
    from rich.live import Live
    from rich.table import Table

    from sslbench.errors import UserError
    from sslbench.progress import results
    from sslbench.runner.ablate import (
        dataset_ready,
        default_workers,
        estimate_seconds,
        execute,
        plan_grid,
        prepare_dataset,
    )
    from sslbench.runner.engines import DEFAULT_PACK, ENGINES, EngineOptions
    from sslbench.runner.recipe import base_config, load_recipe

    console = results()
    recipe = load_recipe(grid)
    check_report_dir(report)
    if engine not in ENGINES:
        raise UserError(f"--engine {engine!r}: choose {', '.join(ENGINES)}")
    if pack and engine == "local":
        raise UserError("--pack needs --engine packed (or ray, slurm); local trains one run per process")
    if runs_per_job > 1 and (engine != "slurm" or pack):
        raise UserError("--runs-per-job is for --engine slurm without --pack")
    if gpus_per_run is not None and engine == "slurm" and gpus_per_run != int(gpus_per_run):
        raise UserError(f"--gpus-per-run {gpus_per_run:g}: Slurm gives a job whole GPUs; to share one GPU between "
                        "runs, pack them (--pack N: N runs in one job on --gpus-per-run 1)")
    extra = {"ray": ("ray", "ray"), "slurm": ("submitit", "slurm")}.get(engine)
    if extra and importlib.util.find_spec(extra[0]) is None:
        raise UserError(f"--engine {engine} needs {extra[0]}: pip install 'sslbench[{extra[1]}]'")
    base = base_config(recipe)
    dev = device or base.device
    workers = workers or (64 if engine == "slurm" else default_workers(threads, dev))
    if gpus_per_run is None:
        gpus_per_run = 1.0 if dev.startswith("cuda") and engine not in ("local", "packed") else 0.0
    opts = EngineOptions(engine=engine, workers=workers, threads=threads, address=address,
                         cpus_per_run=cpus_per_run, gpus_per_run=gpus_per_run, partition=partition, time_min=time_min,
                         pack=pack, runs_per_job=runs_per_job, worker_output=worker_output)

    # the plan first (validates --only and every grid point), then the data
    probe = plan_grid(recipe, grid, runs_dir, None, only=only, device=device)
    if not probe.runs:
        raise UserError(f"--only {only!r} matches none of the grid's {probe.total} runs")
    # a bad device before the data is collected or a run made (ray and slurm runs find CUDA on their machines)
    check_run_devices(probe.runs, device, recipe, grid, "train", here=engine in ("local", "packed"))
    dataset = Path(recipe.dataset.path)
    ready = dataset_ready(recipe)
    if dry_run and not ready:
        fingerprint = None
    else:
        if not ready:
            console.print(f"[bold]dataset[/bold] {dataset}: collecting and splitting (train {probe.train_size}, "
                          f"eval {recipe.dataset.eval_size})")
        fingerprint = prepare_dataset(recipe, probe.train_size, progress=True)
    plan = plan_grid(recipe, grid, runs_dir, fingerprint, only=only, device=device)
    done = sum(r.done for r in plan.runs)
    resolution = (recipe.dataset.collect or {}).get("resolution", 32)
    eta, basis = estimate_seconds(plan, runs_dir, workers, resolution=int(resolution or 32))

    if dry_run:
        table = Table(title=f"plan: {grid}")
        for col in ("block", "runs", "done"):
            table.add_column(col)
        for block, n in plan.blocks.items():
            table.add_row(block, str(n), str(sum(r.done for r in plan.runs if r.block == block)))
        console.print(table)
        partial = sum(1 for r in plan.runs if not r.done and (Path(r.run_dir) / "checkpoint.pt").exists())
        if partial:
            console.print(f"{partial} partial run(s) will resume from their checkpoint")
        console.print(f"{len(plan.runs)} runs (of {plan.total} in the grid), {done} already done, "
                      f"{len(plan.runs) - done} to run on {workers} worker(s) x {threads} thread(s): "
                      f"about {_fmt_s(eta)} ({basis})")
        if fingerprint is None:
            what = "split" if dataset.exists() else "collected and split"
            console.print(f"dataset {dataset} will be {what} first (not timed above); run ids are provisional")
        for r in plan.runs[:10]:
            console.print(f"  {'[green]done[/green]' if r.done else 'todo'}  {r.name}")
        if len(plan.runs) > 10:
            console.print(f"  ... and {len(plan.runs) - 10} more")
        return

    def render(state: dict):
        elapsed = time.monotonic() - state["start"]
        fin, total_todo = state["finished"], state["finished"] + state["left"]
        eta_s = elapsed / fin * state["left"] if fin else eta
        head = (f"[bold]{state['done_before'] + fin}/{state['total']}[/bold] done  "
                f"running {state['running']}  left {state['left']}  "
                f"[{'red' if state['failed'] else 'green'}]failed {state['failed']}[/]  "
                f"elapsed {_fmt_s(elapsed)}  ETA {_fmt_s(eta_s) if total_todo else '-'}")
        table = Table(title="latest results", title_justify="left")
        for col in ("run", "status", "eval MSE x1e3", "epochs", "time"):
            table.add_column(col)
        for o in state["latest"]:
            mse = o.get("eval_mse")
            status = o["status"]
            colour = {"ok": "green", "diverged": "yellow", "failed": "red"}.get(status, "dim")
            table.add_row(o["name"], f"[{colour}]{status}[/]" + (f" {o['reason']}" if status == "failed" and o.get("reason") else ""),
                          "-" if mse is None else f"{mse * 1e3:.3f}", str(o.get("epochs") or "-"),
                          "-" if not o.get("compute_time_s") else f"{o['compute_time_s']:.1f}s")
        return Group(head, table)

    packs = opts.pack or (DEFAULT_PACK if engine == "packed" else None)
    layout = f"{engine}, {workers} x {threads} threads" + (f", packs of up to {packs} runs" if packs else "")
    console.print(f"[bold]ablate[/bold] {grid}: {len(plan.runs)} runs, {done} done, {len(plan.runs) - done} to run "
                  f"({layout}), about {_fmt_s(eta)} ({basis}); runs in {runs_dir}")
    if done == len(plan.runs):
        summary = execute(plan, opts, runs_dir)  # nothing to run: no live display
    else:
        with Live(console=results(stderr=True), refresh_per_second=2, transient=False) as live:
            summary = execute(plan, opts, runs_dir, on_update=lambda s: live.update(render(s)))
    locked = summary.count("locked")
    console.print(f"finished in {_fmt_s(summary.elapsed_s)}: {summary.count('ok')} ok, {summary.count('diverged')} "
                  f"diverged, {summary.failed} failed, {summary.skipped_done + summary.count('done')} already done"
                  + (f", {locked} left to another ablate process (locked)" if locked else ""))
    for o in summary.outcomes:
        if o["status"] == "failed":
            console.print(f"[red]failed[/red] {o['name']}: {o.get('reason')} (retried by the next ablate)")
    if report is not None:
        from sslbench.report import write_report

        write_report(runs_dir, report, recipe_path=grid)
        console.print(f"report written to {report}")
    if not summary.ok:
        sys.exit(1)
