"""``write_report``: a runs directory in, Table I / II, the pseudo-label table, the comparison with the paper,
the findings, the figures and the provenance out, in Markdown, LaTeX and CSV.

Everything is built in memory first; only then is each file written atomically, so a user error leaves
nothing half-written.
"""

from __future__ import annotations

import json
import math
import os
import subprocess
from collections import Counter
from dataclasses import dataclass, field
from pathlib import Path

import pandas as pd

from sslbench import __version__
from sslbench.atomic import write_bytes
from sslbench.errors import UserError
from sslbench.report import figures as figs
from sslbench.report import online as onl
from sslbench.report import paper as pap
from sslbench.report import tables as tab
from sslbench.report.render import Table, latex_document, to_latex, to_markdown
from sslbench.report.runs import RecipeInfo, RunSet, expected_seeds, load_runs, read_recipe

FORMATS = ("markdown", "latex", "csv")
FIGURE_NAMES = {
    "contextual": ("fig3_center_contextual", "Eval MSE against epoch: contextual vs non-contextual (paper Fig. 3 center)"),
    "soft": ("fig3_right_soft", "Eval MSE against epoch: soft vs hard weighting (paper Fig. 3 right)"),
    "online": ("fig3_left_online", "Online trailing success rate against grasp attempts (paper Fig. 3 left)"),
}


@dataclass
class Report:
    runs: RunSet
    recipe: RecipeInfo | None
    provenance: dict
    cells: pd.DataFrame | None = None
    matched: pd.DataFrame | None = None
    spearman: float | None = None
    findings: list = field(default_factory=list)
    online: pd.DataFrame | None = None
    tables: list[Table] = field(default_factory=list)
    figures: dict = field(default_factory=dict)  # name -> (matplotlib Figure, caption)

    def table(self, name: str) -> Table | None:
        return next((t for t in self.tables if t.name == name), None)


def parse_formats(formats) -> tuple[str, ...]:
    if isinstance(formats, str):
        formats = [formats]
    out = []
    for f in formats:
        for part in str(f).split(","):
            part = part.strip().lower()
            if part == "all":
                out += FORMATS
            elif part in FORMATS:
                out.append(part)
            elif part == "md":
                out.append("markdown")
            elif part in ("tex",):
                out.append("latex")
            else:
                raise UserError(f"unknown report format {part!r}; use markdown, latex, csv or all")
    if not out:
        raise UserError("no report format given; use markdown, latex, csv or all")
    return tuple(dict.fromkeys(out))


# -------------------------------------------------------------------------------------------- provenance


def _distinct(values) -> list:
    return sorted({str(v) for v in values if v not in (None, "")})


def _current_commit() -> str | None:
    try:
        out = subprocess.run(["git", "rev-parse", "HEAD"], cwd=Path(__file__).resolve().parent, capture_output=True,
                             text=True, timeout=5, check=False)
    except (OSError, subprocess.SubprocessError):
        return None
    return out.stdout.strip() or None if out.returncode == 0 else None


def _dataset_fingerprints(runs: RunSet) -> list[str]:
    found = _distinct(r.run_info.get("dataset_fingerprint") for r in runs.runs)
    if found:
        return found
    paths = _distinct(r.config.get("data") for r in runs.runs)
    out = []
    for p in paths:
        try:
            from sslbench.dataset import DatasetStore  # noqa: PLC0415

            out.append(f"{DatasetStore.open(p).fingerprint()} (computed now from {p})")
        except Exception:  # noqa: BLE001 - the store may be gone or the stage absent; say so instead
            out.append(f"unknown (the runs have no run.json; dataset {p})")
    return out


def _duration(seconds: float) -> str:
    s = int(round(seconds))
    h, rem = divmod(s, 3600)
    m, s = divmod(rem, 60)
    return f"{h} h {m:02d} min {s:02d} s" if h else f"{m} min {s:02d} s"


def provenance(runs: RunSet, recipe: RecipeInfo | None, n_expected: int, expected_how: str) -> dict:
    versions = _distinct(r.run_info.get("sslbench_version") for r in runs.runs)
    commits = _distinct(r.run_info.get("git_commit") for r in runs.runs)
    times = [r.compute_time_s for r in runs.runs if r.compute_time_s is not None]
    devices = Counter(r.device or "unknown" for r in runs.runs)
    return {
        "runs_dir": str(runs.runs_dir),
        "recipe": recipe.path if recipe else None,
        "recipe_sha256": recipe.sha256 if recipe else None,
        "recipe_hash": recipe.runner_hash if recipe else None,
        "recipe_hash_in_runs": _distinct(r.run_info.get("recipe_hash") for r in runs.runs),
        "recipe_read_as": recipe.source if recipe else None,
        "dataset_fingerprint": _dataset_fingerprints(runs),
        "sslbench_version": versions or [f"{__version__} (current; the runs do not record it)"],
        "git_commit": commits or [f"{_current_commit() or 'unknown'} (current; the runs do not record it)"],
        "report_sslbench_version": __version__,
        "device": dict(sorted(devices.items())),
        "runs_found": len(runs.runs),
        "runs_found_offline": len(runs.offline),
        "runs_found_online": len(runs.online),
        "runs_expected": n_expected,
        "expected_from": expected_how,
        "runs_incomplete": len(runs.incomplete),
        "runs_unreadable": runs.unreadable,
        "runs_diverged": sum(r.status == "diverged" for r in runs.runs),
        "runs_failed": sum(r.status == "failed" for r in runs.runs),
        "compute_time_s": round(sum(times), 3),
        "compute_time": _duration(sum(times)) + (f" ({len(runs.runs) - len(times)} runs without a time)"
                                                 if len(times) < len(runs.runs) else ""),
    }


def provenance_lines(p: dict) -> list[tuple[str, str]]:
    recipe = "none given" if not p["recipe"] else f"{p['recipe']} (file sha256 {p['recipe_sha256'][:16]}"
    if p["recipe"]:
        recipe += f", recipe hash {p['recipe_hash']})" if p.get("recipe_hash") else ")"
    if p["recipe_hash_in_runs"]:
        recipe += f"; recipe hash recorded by the runs: {', '.join(p['recipe_hash_in_runs'])}"
    found = (f"{p['runs_found']} of {p['runs_expected']} expected ({p['expected_from']}); "
             f"{p['runs_incomplete']} incomplete (ignored), {p['runs_diverged']} diverged, {p['runs_failed']} failed")
    if p["runs_unreadable"]:
        found += f", {len(p['runs_unreadable'])} unreadable"
    return [
        ("Runs directory", p["runs_dir"]),
        ("Recipe", recipe),
        ("Dataset fingerprint", ", ".join(p["dataset_fingerprint"]) or "unknown"),
        ("sslbench version", ", ".join(p["sslbench_version"])),
        ("Git commit", ", ".join(p["git_commit"])),
        ("Device", ", ".join(f"{d} ({n} runs)" for d, n in p["device"].items())),
        ("Runs", found),
        ("Total compute time", p["compute_time"]),
    ]


# ------------------------------------------------------------------------------------------------ build


def build_report(runs_dir, recipe_path=None, figures: bool = True) -> Report:
    """Read the runs (and the recipe) and build every table, finding and figure in memory."""
    runs = load_runs(runs_dir)
    recipe = read_recipe(recipe_path) if recipe_path else None
    exp_off, how = expected_seeds(runs.offline, recipe) if runs.offline else ({}, "")
    exp_on, how_on = expected_seeds(runs.online, recipe, online=True) if runs.online else ({}, "")
    n_expected = sum(exp_off.values()) + sum(exp_on.values())
    report = Report(runs, recipe, provenance(runs, recipe, n_expected, how or how_on))
    if runs.offline:
        report.cells = tab.aggregate(runs.offline, exp_off)
        report.tables.append(tab.table1(report.cells))
        report.findings = pap.findings(report.cells)
        report.matched = pap.match(report.cells)
        if not report.matched.empty:
            report.spearman = pap.spearman(report.matched["paper_mse_e3_mean"], report.matched["mse_e3_mean"])
        comp = pap.comparison_table(report.matched, report.spearman)
        if comp is not None:
            report.tables.append(comp)
        pl = tab.pseudo_label_table(report.cells)
        if pl is not None:
            report.tables.append(pl)
    if runs.online:
        report.online = onl.aggregate_online(runs.online, exp_on)
        report.tables.append(onl.table2(report.online))
    if figures:
        if runs.offline:
            curves = figs.epoch_curves(runs.offline)
            for factor in ("contextual", "soft"):
                fig = figs.mse_figure(curves, factor, list(report.cells["key"]))
                if fig is not None:
                    report.figures[FIGURE_NAMES[factor][0]] = (fig, FIGURE_NAMES[factor][1])
        if runs.online:
            fig = figs.online_figure(onl.online_curves(runs.online))
            if fig is not None:
                report.figures[FIGURE_NAMES["online"][0]] = (fig, FIGURE_NAMES["online"][1])
    return report


def _runs_csv(runs: RunSet) -> str:
    rows = []
    for r in runs.runs:
        k = r.key
        rows.append({"run_dir": str(r.path), "run_id": r.run_id, "kind": r.kind, "method": k.method, "tau": k.tau,
                     "tau_lb": k.tau_lb, "soft": k.soft, "contextual": k.contextual,
                     "topk": "full" if k.topk is None else k.topk, "train_size": k.train_size, "seed": r.seed,
                     "status": r.status, "eval_mse": r.eval_mse, "success_rate": r.result.get("success_rate"),
                     "bin_completion_rate": r.result.get("bin_completion_rate"),
                     "compute_time_s": r.compute_time_s, "device": r.device})
    return pd.DataFrame(rows).to_csv(index=False, float_format="%.8g")


def _frame_csv(df: pd.DataFrame) -> str:
    return df.drop(columns=["key"]).to_csv(index=False, float_format="%.8g")


def _markdown_report(rep: Report, with_figures: bool) -> str:
    parts = ["# sslbench report", "", "| Provenance | |", "| :--- | :--- |"]
    parts += [f"| {k} | {v.replace('|', '/')} |" for k, v in provenance_lines(rep.provenance)]
    parts.append("")
    t1 = rep.table("table1")
    if t1 is not None:
        parts.append(to_markdown(t1))
    if rep.findings:
        parts.append(pap.findings_markdown(rep.findings))
    for name in ("paper_comparison", "pseudo_labels", "table2"):
        t = rep.table(name)
        if t is not None:
            parts.append(to_markdown(t))
    if with_figures and rep.figures:
        parts += ["### Figures", ""]
        for stem, (_, caption) in rep.figures.items():
            parts += [f"![{caption}](figures/{stem}.png)", "", f"*{caption}; mean ± 1 sample std over seeds "
                      f"([PDF](figures/{stem}.pdf)).*", ""]
    return "\n".join(parts).rstrip() + "\n"


def _latex_report(rep: Report) -> str:
    intro = [f"{k}: {v}" for k, v in provenance_lines(rep.provenance)]
    inputs = [t.name for t in rep.tables]
    doc = latex_document("sslbench report", intro, inputs)
    if rep.findings:
        doc = doc.replace(r"\end{document}", r"\input{findings}" + "\n" + r"\end{document}")
    return doc


def report_files(rep: Report, formats=FORMATS, figures: bool = True) -> dict[str, bytes]:
    """Every output file (relative path -> bytes) for the chosen formats."""
    formats = parse_formats(formats)
    files: dict[str, str | bytes] = {}
    if "markdown" in formats:
        files["report.md"] = _markdown_report(rep, figures)
        for t in rep.tables:
            files[f"{t.name}.md"] = to_markdown(t)
    if "latex" in formats:
        for t in rep.tables:
            files[f"{t.name}.tex"] = to_latex(t)
        if rep.findings:
            files["findings.tex"] = pap.findings_latex(rep.findings)
        files["report.tex"] = _latex_report(rep)
    if "csv" in formats:
        files["runs.csv"] = _runs_csv(rep.runs)
        if rep.cells is not None:
            files["table1.csv"] = tab.cells_csv(rep.cells)
        if rep.matched is not None and not rep.matched.empty:
            files["paper_comparison.csv"] = _frame_csv(rep.matched)
        if rep.online is not None:
            files["table2.csv"] = _frame_csv(rep.online)
    summary = {"provenance": rep.provenance, "findings": [f.as_dict() for f in rep.findings],
               "spearman": rep.spearman,
               "matched_cells": 0 if rep.matched is None else int(rep.matched["mse_e3_mean"].notna().sum())}
    files["report.json"] = json.dumps(summary, indent=2, sort_keys=True, default=_json_default) + "\n"
    if figures:
        for stem, (fig, _) in rep.figures.items():
            for ext, data in figs.figure_bytes(fig).items():
                files[f"figures/{stem}.{ext}"] = data
    return {k: v.encode("utf-8") if isinstance(v, str) else v for k, v in files.items()}


def _json_default(x):
    if isinstance(x, float) and math.isnan(x):
        return None
    return str(x)


def save_report(rep: Report, out_dir, formats=FORMATS, figures: bool = True) -> list[Path]:
    out = Path(out_dir)
    if out.exists() and not out.is_dir():
        raise UserError(f"output {str(out)!r} exists and is not a directory")
    files = report_files(rep, formats, figures)  # everything rendered before the first write
    try:
        out.mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        raise UserError(f"cannot create output directory {str(out)!r}: {exc.strerror}") from None
    written = []
    for rel, data in sorted(files.items()):
        write_bytes(out / rel, data)
        written.append(out / rel)
    return written


def write_report(runs_dir, out_dir, recipe_path=None, formats=FORMATS, figures: bool = True) -> dict:
    """Build the report of ``runs_dir`` and write it to ``out_dir``; returns a JSON-able summary."""
    formats = parse_formats(formats)
    rep = build_report(runs_dir, recipe_path, figures)
    written = save_report(rep, out_dir, formats, figures)
    p = rep.provenance
    return {
        "out_dir": str(out_dir),
        "files": [os.fspath(w) for w in written],
        "runs_found": p["runs_found"],
        "runs_expected": p["runs_expected"],
        "runs_incomplete": p["runs_incomplete"],
        "cells": 0 if rep.cells is None else int((rep.cells["n_runs"] > 0).sum()),
        "online_variants": 0 if rep.online is None else len(rep.online),
        "spearman": rep.spearman,
        "findings": [f.as_dict() for f in rep.findings],
        "provenance": p,
    }


__all__ = ["Report", "build_report", "report_files", "save_report", "write_report"]
