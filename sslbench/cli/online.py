"""``sslbench online``: online grasp learning in simulation for a recipe's variants x seeds (Table II, Fig. 3 left)."""

from __future__ import annotations

import sys
from pathlib import Path

import typer

from sslbench.cli.ablate import _fmt_s, check_report_dir, check_run_devices

ONLY_HELP = ("Run only matching runs: 'variant=flexmatch,soft=yes' (comma = and), 'variant=on|fixmatch' "
             "(any of), 'seed=0', 'a=1;b=2' (semicolon = or). Axes: variant tau tau_lb soft contextual topk seed.")
#: rough seconds per grasp attempt at 32x32 on one core when no run is done yet: simulation, and per training step
ROUGH_S_SIM, ROUGH_S_STEP_ON, ROUGH_S_STEP_SSL = 0.2, 0.02, 0.06


def register(app: typer.Typer) -> None:
    app.command("online")(online)


def _pct(x) -> str:
    return "-" if x is None else f"{100 * x:.1f}"


def estimate_seconds(runs, specs, workers: int) -> float:
    """A rough wall time of the runs not done (about 13 attempts per bin)."""
    total = 0.0
    for r in runs:
        if r.done:
            continue
        c = specs[r.run_id]
        step = ROUGH_S_STEP_ON if c.ssl.variant == "on" else ROUGH_S_STEP_SSL
        scale = (c.sim.resolution / 32) ** 2
        total += c.bins * 13 * (ROUGH_S_SIM + c.train_steps_per_attempt * step * scale)
    return total / max(1, workers)


def online(
    recipe_path: Path = typer.Option(..., "--recipe", help="Online recipe YAML (recipes/online.yaml, recipes/online_paper.yaml)."),
    runs_dir: Path = typer.Option(Path("runs/online"), "--runs-dir", help="Results store: one directory per run."),
    workers: int = typer.Option(None, "--workers", min=1, help="Runs at a time (default: cores / threads; 1 on CUDA)."),
    threads: int = typer.Option(1, "--threads-per-run", min=1, help="Torch/OMP/MKL threads inside each run."),
    engine: str = typer.Option("local", "--engine", help="local (a fresh process per run), ray or slurm (submitit)."),
    device: str = typer.Option(None, "--device", help="Override the recipe's online.device (cpu, cuda, cuda:1)."),
    dry_run: bool = typer.Option(False, "--dry-run", help="Print the plan (runs, done, estimated time) and stop."),
    only: str = typer.Option(None, "--only", help=ONLY_HELP),
    report: Path = typer.Option(None, "--report", help="Write the report (sslbench report) here afterwards."),
    address: str = typer.Option(None, "--address", help="ray: cluster address, e.g. 'auto'; default starts a local Ray."),
    partition: str = typer.Option(None, "--partition", help="slurm: partition."),
    time_min: int = typer.Option(120, "--time-min", help="slurm: time limit per run, minutes (requeued runs resume)."),
) -> None:
    """Online learning in the simulated cell: make the warm start if missing, run variants x seeds, skip DONE runs, resume partial ones."""
    import json
    import time

    from rich.console import Group
    from rich.live import Live
    from rich.table import Table

    from sslbench.errors import UserError
    from sslbench.online.recipe import (
        TRAIN_FN,
        base_config,
        checkpoint_path,
        checkpoint_fingerprint,
        load_online_recipe,
        plan_online,
        prepare_checkpoint,
    )
    from sslbench.progress import results
    from sslbench.runner.ablate import Plan, default_workers, execute
    from sslbench.runner.engines import EngineOptions
    from sslbench.runner.store import read_json

    console = results()
    recipe = load_online_recipe(recipe_path)
    check_report_dir(report)
    if engine not in ("local", "ray", "slurm"):
        raise UserError(f"--engine {engine!r}: choose local, ray or slurm")
    dev = device or base_config(recipe).device
    workers = workers or default_workers(threads, dev)
    opts = EngineOptions(engine=engine, workers=workers, threads=threads, address=address,
                         gpus_per_run=1.0 if dev.startswith("cuda") and engine != "local" else 0.0,
                         partition=partition, time_min=time_min)
    probe, _, total = plan_online(recipe, recipe_path, runs_dir, None, only=only, device=device)
    if not probe:
        raise UserError(f"--only {only!r} matches none of the recipe's {total} runs")
    # a bad device before the warm start is made or a run (ray and slurm runs find CUDA on their machines)
    check_run_devices(probe, device, recipe, recipe_path, "online", here=engine == "local")
    ckpt = checkpoint_path(recipe)
    if dry_run:
        fingerprint = checkpoint_fingerprint(ckpt) if ckpt.exists() else None
    else:
        fingerprint = prepare_checkpoint(recipe, progress=True, log=console.print)
    runs, specs, total = plan_online(recipe, recipe_path, runs_dir, fingerprint, only=only, device=device)
    done = sum(r.done for r in runs)
    eta = estimate_seconds(runs, specs, workers)

    def run_table(title: str) -> Table:
        table = Table(title=title, title_justify="left")
        for col in ("run", "status", "bins", "SR %", "BCR %", "attempts", "time"):
            table.add_column(col)
        for r in runs:
            res = read_json(Path(r.run_dir) / "result.json") or {}
            lines = (Path(r.run_dir) / "metrics.jsonl")
            last = {}
            if not res and lines.exists():
                text = lines.read_text().strip().splitlines()
                last = json.loads(text[-1]) if text else {}
            status = res.get("status") or ("running" if last else "todo")
            colour = {"ok": "green", "diverged": "yellow", "failed": "red", "running": "cyan"}.get(status, "dim")
            sr = res.get("success_rate", last.get("trailing_success_rate"))
            bcr = res.get("bin_completion_rate", last.get("trailing_bin_completion_rate"))
            bins = res.get("bins", last.get("bins_done", 0))
            table.add_row(r.name, f"[{colour}]{status}[/]", f"{bins}/{specs[r.run_id].bins}", _pct(sr), _pct(bcr),
                          str(res.get("attempts", last.get("step", "-"))),
                          "-" if not res.get("wall_time_s") else _fmt_s(res["wall_time_s"]))
        return table

    if dry_run:
        console.print(run_table(f"plan: {recipe_path}"))
        console.print(f"{len(runs)} runs (of {total} in the recipe), {done} already done, {len(runs) - done} to run on "
                      f"{workers} worker(s) x {threads} thread(s): roughly {_fmt_s(eta)} (rough default)")
        if fingerprint is None:
            console.print(f"the warm-start checkpoint {ckpt} will be made first (not timed above); run ids are provisional")
        return

    plan = Plan(runs=runs, total=total, dataset_fingerprint=fingerprint, recipe_hash=runs[0].meta["recipe_hash"],
                train_size=0)
    console.print(f"[bold]online[/bold] {recipe_path}: {len(runs)} runs, {done} done, {len(runs) - done} to run "
                  f"({engine}, {workers} x {threads} threads), roughly {_fmt_s(eta)}; runs in {runs_dir}")
    last_render = [0.0]

    def render(state: dict):
        elapsed = time.monotonic() - state["start"]
        head = (f"[bold]{state['done_before'] + state['finished']}/{state['total']}[/bold] done  "
                f"running {state['running']}  left {state['left']}  "
                f"[{'red' if state['failed'] else 'green'}]failed {state['failed']}[/]  elapsed {_fmt_s(elapsed)}")
        return Group(head, run_table("runs (SR, BCR: latest 15 bins)"))

    with Live(console=results(stderr=True), refresh_per_second=1, transient=True) as live:
        def update(state: dict) -> None:
            if time.monotonic() - last_render[0] >= 2.0 or state["left"] == 0:
                last_render[0] = time.monotonic()
                live.update(render(state))

        summary = execute(plan, opts, runs_dir, train_fn=TRAIN_FN, on_update=update)
    console.print(run_table(f"online: {recipe_path}"))
    locked = summary.count("locked")
    console.print(f"finished in {_fmt_s(summary.elapsed_s)}: {summary.count('ok')} ok, {summary.count('diverged')} "
                  f"diverged, {summary.failed} failed, {summary.skipped_done + summary.count('done')} already done"
                  + (f", {locked} left to another process (locked)" if locked else ""))
    for o in summary.outcomes:
        if o["status"] == "failed":
            console.print(f"[red]failed[/red] {o['name']}: {o.get('reason')} (retried by the next sslbench online)")
    if report is not None:
        from sslbench.report import write_report

        write_report(runs_dir, report, recipe_path=recipe_path)
        console.print(f"report written to {report}")
    if not summary.ok:
        sys.exit(1)
