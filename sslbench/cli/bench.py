"""``sslbench bench``: measure the speed and size figures against their targets."""

from __future__ import annotations

import json
import sys

import typer


def register(app: typer.Typer) -> None:
    app.command("bench")(bench)


def bench(
    quick: bool = typer.Option(False, "--quick", help="Small sizes: about a minute in all."),
    as_json: bool = typer.Option(False, "--json", help="Print a JSON object keyed by figure name."),
    only: str = typer.Option(None, "--only", help="Run one stage only (dataset, ingest, sim, train, ssl, runner)."),
    device: str = typer.Option(None, "--device", help="Device of the training and SSL figures (cpu, cuda); cuda adds "
                               "the GPU figures (packed steps/s, the paper grid's projected time). Default: cuda "
                               "when available for the SSL figures, cpu for the rest."),
) -> None:
    """Measure every figure an issue sets a target for: value, unit, target, and whether it is met."""
    from rich.table import Table

    from sslbench.benchmarks import available_modules, run_all
    from sslbench.errors import UserError
    from sslbench.progress import results

    stages = [m.split(".")[1] for m in available_modules()]
    if only and only not in stages:
        raise UserError(f"--only {only!r} is not a benchmark stage; choose one of {', '.join(stages)}")
    err = results(stderr=True)
    if device is not None:
        from sslbench.train.loop import resolve_device

        device = str(resolve_device(device))  # a bad or missing device is a one-line error
    figures = run_all(quick, only, on_module=lambda s: err.print(f"[dim]bench: {s}...[/dim]"), device=device)
    if as_json:
        print(json.dumps({f.name: f.to_dict() for f in figures}, indent=2))
    else:
        table = Table(title="sslbench bench" + (" --quick" if quick else ""))
        for col in ("figure", "value", "unit", "target", "ok", "detail"):
            table.add_column(col, overflow="fold")
        for f in figures:
            ok = "-" if f.ok is None else ("[green]yes[/green]" if f.ok else "[red]no[/red]")
            table.add_row(f.name, f"{f.value:.4g}", f.unit, f.target, ok, f.detail)
        results().print(table)
    if any(f.ok is False for f in figures):
        sys.exit(1)
