"""``sslbench report``: turn a runs directory into Table I / II, the comparison with the paper and figures."""

from __future__ import annotations

from pathlib import Path

import typer


def register(app: typer.Typer) -> None:
    @app.command("report")
    def report(
        runs_dir: Path = typer.Argument(..., help="directory holding the run directories (searched recursively)"),
        recipe: Path = typer.Option(None, "--recipe", help="recipe YAML: its hash and the seeds it expects per cell"),
        fmt: str = typer.Option("all", "--format", help="markdown, latex, csv or all (comma-separated allowed)"),
        out: Path = typer.Option(Path("reports/latest"), "--out", help="output directory"),
        figures: bool = typer.Option(True, "--figures/--no-figures", help="render the PNG/PDF figures"),
        metric: str = typer.Option("eval_mse", "--metric", help="Table I's value: any numeric result.json key "
                                   "(eval_mse, eval_mse_attempts, eval_mse_negatives, dense_gt_mse, "
                                   "sim_success_rate, ...; the report's metrics_summary lists what the runs record)"),
    ) -> None:
        """Regenerate the paper's Table I (and Table II for online runs) with 95% CIs, paired tests, main effects,
        the paper's findings judged by tests, figures and provenance from runs."""
        from rich.text import Text  # noqa: PLC0415

        from sslbench.progress import results  # noqa: PLC0415
        from sslbench.report.core import build_report, parse_formats, provenance_lines, save_report  # noqa: PLC0415
        from sslbench.report.render import to_rich  # noqa: PLC0415

        formats = parse_formats(fmt)
        if recipe is not None:
            _check_recipe(recipe)
        rep = build_report(runs_dir, recipe, figures, metric)
        written = save_report(rep, out, formats, figures)
        console = results()
        for w in rep.warnings:
            console.print(Text(w, style="bold yellow"))
        style = {"reproduced": "green", "contradicted": "red", "inconclusive": "yellow", "not checked": "yellow"}
        for name, part in (rep.groups or {"": rep}).items():
            if name:
                console.print(Text(f"\n{name}: {len(part.runs.runs)} runs (report in {out / name})", style="bold"))
            for t in ("table1", "table2"):
                table = part.table(t)
                if table is not None:
                    console.print(to_rich(table))
                    console.print(Text(table.caption, style="dim"))
            for f in part.all_findings:
                console.print(Text.assemble(f"Finding {f.number}: ", (f.status, f"bold {style[f.status]}"),
                                            f": {f.claim} {f.sentence()}"))
            if part.spearman is not None:
                console.print(f"Spearman rank correlation with the paper's Table I: {part.spearman:.2f}")
        for k, v in provenance_lines(rep.provenance):
            console.print(Text.assemble((f"{k}: ", "dim"), v))
        console.print(f"Wrote {len(written)} files to {out}")


def _check_recipe(path: Path) -> None:
    """Validate ``--recipe`` as ``ablate`` / ``online`` would: a typo'd key is the same one-line error."""
    from sslbench.config import read_yaml_mapping  # noqa: PLC0415

    data = read_yaml_mapping(path, "recipe", "a mapping of recipe keys")
    if "online" in data:  # a Table I recipe may have a pretrain: warm start too
        from sslbench.online.recipe import load_online_recipe  # noqa: PLC0415

        load_online_recipe(path)
    else:
        from sslbench.runner.recipe import load_recipe  # noqa: PLC0415

        load_recipe(path)
