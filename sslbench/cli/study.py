"""``sslbench study``: run a learning study's settings and write its one-row-per-setting report."""

from __future__ import annotations

from pathlib import Path

import typer


def register(app: typer.Typer) -> None:
    app.command("study")(study)


def study(
    recipe: Path = typer.Argument(..., help="Study recipe (datasets, evaluation, settings), e.g. recipes/learning.yaml."),
    runs_dir: Path = typer.Option(Path("runs/learning"), "--runs-dir", help="Where each setting's runs go (resumable)."),
    out: Path = typer.Option(Path("reports/learning"), "--out", help="Report folder: report.json, report.md, report.csv."),
    only: str = typer.Option(None, "--only", help="Run this setting alone (the report still covers every setting done)."),
    report_only: bool = typer.Option(False, "--report-only", help="Write the report from the runs done; run nothing."),
    workers: int = typer.Option(1, "--workers", min=1, help="Settings run at a time (one process and one thread each)."),
) -> None:
    """Collect the study's datasets, run every setting x seed not done yet, evaluate each, and report them."""
    from sslbench.errors import UserError
    from sslbench.progress import results
    from sslbench.study import load_study, run_study, rows_markdown, study_rows, write_study_report

    s = load_study(recipe)
    if only is not None and only not in {x.name for x in s.settings}:
        raise UserError(f"--only {only!r} is not a setting of {recipe}")
    console = results()
    if not report_only:
        run_study(s, runs_dir, only=only, workers=workers, progress=True, log=lambda m: console.print(f"[bold]study[/bold] {m}"))
    written = write_study_report(s, runs_dir, out, recipe)
    console.print(rows_markdown(study_rows(s, runs_dir)))
    console.print(f"Wrote {', '.join(str(p) for p in written)}")
