"""``write_report``: a runs directory in, Table I / II, the pseudo-label table, the comparison with the paper,
the findings, the figures and the provenance out, in Markdown, LaTeX and CSV.

Everything is built in memory first; only then is each file written atomically, so a user error leaves
nothing half-written.
"""

from __future__ import annotations

import contextlib
import json
import math
import os
import shutil
import subprocess
from collections import Counter
from dataclasses import dataclass, field
from pathlib import Path

import pandas as pd

from sslbench import __version__
from sslbench.atomic import remove_dead_leftovers, temp_path, write_bytes
from sslbench.errors import UserError
from sslbench.report import compare as cmp
from sslbench.report import effects as eff
from sslbench.report import figures as figs
from sslbench.report import findings as fnd
from sslbench.report import metrics as met
from sslbench.report import online as onl
from sslbench.report import paper as pap
from sslbench.report import tables as tab
from sslbench.report.render import Table, latex_document, to_latex, to_markdown
from sslbench.report.runs import RecipeInfo, RunSet, expected_seeds, load_runs, read_recipe, refuse_mixed_settings

FORMATS = ("markdown", "latex", "csv")
FIGURE_NAMES = {
    "contextual": ("fig3_center_contextual", "Table I metric against epoch: contextual curriculum on vs off, one "
                   "panel per SSL family (paper Fig. 3 center)"),
    "soft": ("fig3_right_soft", "Table I metric against epoch: soft vs hard weighting, one panel per SSL family "
             "(paper Fig. 3 right)"),
    "ranks": ("rank_stability", "Rank stability: Spearman correlation of the cells' ranking at each epoch with the "
              "final epoch's"),
    "online": ("fig3_left_online", "Online trailing success rate against grasp attempts, from the first full window "
               "(paper Fig. 3 left)"),
}


@dataclass
class Report:
    runs: RunSet
    recipe: RecipeInfo | None
    provenance: dict
    metric: met.Metric | None = None  # Table I's metric
    cells: pd.DataFrame | None = None
    analyses: dict = field(default_factory=dict)  # "final" / "val" -> cells, marks, comparisons
    matched: pd.DataFrame | None = None
    spearman: float | None = None
    findings: list = field(default_factory=list)
    effects: dict = field(default_factory=dict)
    metrics_frame: pd.DataFrame | None = None
    rank_stability: dict = field(default_factory=dict)
    online: pd.DataFrame | None = None
    online_findings: list = field(default_factory=list)
    online_comparisons: pd.DataFrame | None = None
    tables: list[Table] = field(default_factory=list)
    figures: dict = field(default_factory=dict)  # name -> (matplotlib Figure, caption)
    notes: list[str] = field(default_factory=list)
    warnings: list[str] = field(default_factory=list)
    groups: dict = field(default_factory=dict)  # name -> Report, when the runs mix recipes or datasets

    @property
    def all_findings(self) -> list:
        return [*self.findings, *self.online_findings]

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
        "report_git_commit": _current_commit(),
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
        ("Report made at commit", p.get("report_git_commit") or "unknown (not a git checkout)"),
        ("Device", ", ".join(f"{d} ({n} runs)" for d, n in p["device"].items())),
        ("Runs", found),
        ("Total compute time", p["compute_time"]),
    ]


# ------------------------------------------------------------------------------------------------ build


def group_runs(runs: RunSet) -> dict[str, RunSet]:
    """The runs split by (recipe hash, dataset fingerprint) from run.json (the dataset path from config.json
    for runs without one): runs of different recipes or datasets are never averaged together."""
    groups: dict[tuple, list] = {}
    for r in runs.runs:
        recipe = r.run_info.get("recipe_hash") or None
        data = r.run_info.get("dataset_fingerprint") or (None if r.run_info else r.config.get("data"))
        groups.setdefault((recipe, data), []).append(r)
    out = {}
    for (recipe, data), rs in sorted(groups.items(), key=lambda kv: (str(kv[0][0]), str(kv[0][1]))):
        name = _safe(f"recipe-{recipe or 'none'}_data-{str(data or 'unknown')[:16]}")
        while name in out:
            name += "_"
        out[name] = RunSet(runs.runs_dir, rs, [] if out else runs.incomplete, [] if out else runs.unreadable)
    return out


def _safe(name: str) -> str:
    return "".join(ch if ch.isalnum() or ch in "-_." else "-" for ch in name)


def build_report(runs_dir, recipe_path=None, figures: bool = True, metric: str = "eval_mse") -> Report:
    """Read the runs (and the recipe) and build every table, finding and figure in memory.

    A runs directory that mixes recipes or datasets gives one sub-report per group (``Report.groups``) and a
    warning, never one average over all of them.
    """
    runs = load_runs(runs_dir)
    recipe = read_recipe(recipe_path) if recipe_path else None
    groups = group_runs(runs)
    for group in groups.values():
        refuse_mixed_settings(group.runs, runs.runs_dir)
    if len(groups) == 1:
        return _build(runs, recipe, figures, metric)
    parts = {name: _build(rs, recipe, figures, metric, strict_metric=False) for name, rs in groups.items()}
    if metric != "eval_mse" and not any(p.metric is not None and p.metric.name == metric for p in parts.values()):
        raise UserError(f"metric {metric!r} is not recorded by the offline runs of any group")
    n_exp = sum(p.provenance["runs_expected"] for p in parts.values())
    how = "; ".join(f"{name}: {p.provenance['expected_from']}" for name, p in parts.items())
    rep = Report(runs, recipe, provenance(runs, recipe, n_exp, how))
    rep.groups = parts
    rep.warnings.append(
        f"warning: {runs.runs_dir} mixes {len(groups)} recipes/datasets; each is reported on its own "
        f"(never averaged together): {', '.join(f'{n} ({len(g.runs)} runs)' for n, g in groups.items())}")
    return rep


def _build(runs: RunSet, recipe: RecipeInfo | None, figures: bool, metric_name: str, strict_metric: bool = True) -> Report:
    exp_off, how = expected_seeds(runs.offline, recipe) if runs.offline else ({}, "")
    exp_on, how_on = expected_seeds(runs.online, recipe, online=True) if runs.online else ({}, "")
    n_expected = sum(exp_off.values()) + sum(exp_on.values())
    report = Report(runs, recipe, provenance(runs, recipe, n_expected, how or how_on))
    if runs.offline:
        _build_offline(report, runs.offline, exp_off, metric_name, strict_metric, figures)
    elif strict_metric and metric_name != "eval_mse":
        raise UserError(f"metric {metric_name!r}: there are no offline (Table I) runs")
    if runs.online:
        _build_online(report, runs.online, exp_on, figures)
    return report


def _describe(cells: pd.DataFrame):
    from sslbench.report.tables import Labeller, topk_label  # noqa: PLC0415

    label = Labeller(list(cells["key"]))

    def words(k) -> str:
        if k.method in ("on", "control"):
            return label(k)
        return f"{label(k)} S={'Y' if k.soft else 'N'} C={'Y' if k.contextual else 'N'} {topk_label(k.topk)}"

    return words


def _analysis(runs, expected, metric, pick, name: str, when: str, title: str) -> dict:
    """Table I for one way of reading a run's value: cells, marks, the comparisons and their tables."""
    cells = tab.aggregate(runs, expected, metric, pick)
    on = cmp.vs_on(cells, metric)
    near = cmp.neighbours(cells, metric)
    _, columns = tab.layout(cells)
    best = cmp.best_vs_next(cells, metric, columns, tab.column_of)
    marks = tab.Marks({c.a: c for c in on}, best, cmp.identical_classes(cells, runs), cmp.threshold_at_lb(runs))
    table = tab.table1(cells, metric, marks, name=name, title=title, when=when)
    comp_table, frame = cmp.comparisons_table(on, near, metric, _describe(cells),
                                              name="comparisons" if name == "table1" else f"comparisons_{name}",
                                              title=None if name == "table1" else f"Paired comparisons ({when})")
    return {"cells": cells, "marks": marks, "table": table, "comparisons": comp_table, "comparisons_frame": frame,
            "vs_on": on, "neighbours": near, "best": best}


def _build_offline(report: Report, runs, expected, metric_name: str, strict: bool, figures: bool) -> None:
    try:
        metric = met.resolve(metric_name, runs)
    except UserError:
        if strict:
            raise
        metric = met.METRICS["eval_mse"]
        report.warnings.append(f"warning: metric {metric_name!r} is not recorded by these runs; eval_mse shown")
    report.metric = metric
    final = _analysis(runs, expected, metric, None, "table1", "at the final epoch", f"Table I: {metric.title()}")
    report.cells = final["cells"]
    report.analyses["final"] = final
    report.tables.append(final["table"])
    degenerate = tab.degenerate_table(final["cells"], final["marks"].identical, final["marks"].at_lb)
    if degenerate is not None:
        report.tables.append(degenerate)
    has_val = any(met.val_epoch(r) is not None for r in runs)
    if has_val and metric.per_epoch:
        val = _analysis(runs, expected, metric, met.at_val_epoch(metric), "table1_val",
                        "at the epoch of lowest validation MSE (per run)",
                        f"Table I at the validation-selected epoch: {metric.title()}")
        report.analyses["val"] = val
        report.tables.append(val["table"])
    elif not has_val:
        report.notes.append("Epoch budget: the runs record no val_mse (no validation split), so Table I is shown "
                            "at the final epoch only.")
    effects, summary = eff.main_effects_table(runs, metric, lambda r: met.value(r, metric))
    report.effects = summary
    if effects is not None:
        report.tables.append(effects)
    if final["comparisons"] is not None:
        report.tables.append(final["comparisons"])
    report.findings = fnd.findings(report.cells)
    report.matched = pap.match(report.cells)
    if not report.matched.empty:
        report.spearman = pap.spearman(report.matched["paper_mse_e3_mean"], report.matched["mse_e3_mean"])
    comp = pap.comparison_table(report.matched, report.spearman)
    if comp is not None:
        report.tables.append(comp)
    pl = tab.pseudo_label_table(report.cells)
    if pl is not None:
        report.tables.append(pl)
    names = [n for n in met.recorded(runs) if met.get(n).kind == "offline" and n not in met.NOT_SUMMARY]
    report.metrics_frame, summary_table = tab.metrics_summary(runs, expected, names)
    if summary_table is not None:
        report.tables.append(summary_table)
    epochs, rhos, n_cells = figs.rank_stability(runs, metric)
    report.rank_stability = {"epochs": epochs, "spearman_vs_final": rhos, "cells": n_cells}
    if figures:
        curves = figs.epoch_curves(runs, metric)
        for factor in ("contextual", "soft"):
            fig = figs.mse_figure(curves, factor, list(report.cells["key"]), metric)
            if fig is not None:
                report.figures[FIGURE_NAMES[factor][0]] = (fig, FIGURE_NAMES[factor][1])
        fig = figs.rank_stability_figure(epochs, rhos, n_cells, metric)
        if fig is not None:
            report.figures[FIGURE_NAMES["ranks"][0]] = (fig, FIGURE_NAMES["ranks"][1])


def _build_online(report: Report, runs, expected, figures: bool) -> None:
    report.online = onl.aggregate_online(runs, expected)
    comps = onl.online_comparisons(report.online)
    report.tables.append(onl.table2(report.online, comps))
    windows = onl.windows_table(report.online, runs)
    if windows is not None:
        report.tables.append(windows)
    report.online_findings = fnd.online_findings(report.online)
    frames = []
    for name, c in comps.items():
        rows = cmp.comparison_rows([*c["vs_on"].values(), *c["vs_control"].values()], c["metric"],
                                   _describe(report.online))
        if rows:
            frames.append(pd.DataFrame(rows).assign(metric=name))
    report.online_comparisons = pd.concat(frames, ignore_index=True) if frames else None
    if figures:
        fig = figs.online_figure(onl.online_curves(runs))
        if fig is not None:
            report.figures[FIGURE_NAMES["online"][0]] = (fig, FIGURE_NAMES["online"][1])


def _runs_csv(runs: RunSet) -> str:
    rows = []
    for r in runs.runs:
        k = r.key
        row = {"run_dir": str(r.path), "run_id": r.run_id, "kind": r.kind, "method": k.method, "tau": k.tau,
               "tau_lb": k.tau_lb, "soft": k.soft, "contextual": k.contextual,
               "topk": "full" if k.topk is None else k.topk, "train_size": k.train_size, "seed": r.seed,
               "status": r.status, "val_epoch": met.val_epoch(r)}
        for name in met.recorded(runs.runs):
            row[name] = met.value(r, met.get(name))
        row.update(compute_time_s=r.compute_time_s, device=r.device)
        rows.append(row)
    return pd.DataFrame(rows).to_csv(index=False, float_format="%.8g")


DROP = ["key", "values", "mse_values", "sr_values", "bcr_values"]


def _frame_csv(df: pd.DataFrame) -> str:
    return df.drop(columns=[c for c in DROP if c in df]).to_csv(index=False, float_format="%.8g")


def _markdown_report(rep: Report, with_figures: bool) -> str:
    parts = ["# sslbench report", ""]
    parts += [f"> **{w}**" for w in rep.warnings] + ([""] if rep.warnings else [])
    parts += ["| Provenance | |", "| :--- | :--- |"]
    parts += [f"| {k} | {v.replace('|', '/')} |" for k, v in provenance_lines(rep.provenance)]
    parts.append("")
    if rep.groups:
        parts += ["### Groups", ""]
        parts += [f"- [{name}]({name}/report.md): {len(g.runs.runs)} runs, recipe hash "
                  f"{', '.join(g.provenance['recipe_hash_in_runs']) or 'none'}, dataset "
                  f"{', '.join(g.provenance['dataset_fingerprint']) or 'unknown'}" for name, g in rep.groups.items()]
        return "\n".join(parts).rstrip() + "\n"
    for n in rep.notes:
        parts += [f"*{n}*", ""]
    first = {"table1", "degenerate", "table1_val", "main_effects"}
    for t in rep.tables:
        if t.name in first:
            parts.append(to_markdown(t))
    if rep.findings:
        parts.append(fnd.findings_markdown(rep.findings))
    for t in rep.tables:
        if t.name not in first:
            parts.append(to_markdown(t))
    if rep.online_findings:
        parts.append(fnd.findings_markdown(rep.online_findings, "The paper's Table II findings on this data"))
    if with_figures and rep.figures:
        parts += ["### Figures", ""]
        for stem, (_, caption) in rep.figures.items():
            parts += [f"![{caption}](figures/{stem}.png)", "", f"*{caption}; mean and 95% CI over seeds where a band "
                      f"is drawn ([PDF](figures/{stem}.pdf)).*", ""]
    return "\n".join(parts).rstrip() + "\n"


def _latex_report(rep: Report) -> str:
    intro = [*rep.warnings, *[f"{k}: {v}" for k, v in provenance_lines(rep.provenance)], *rep.notes]
    inputs = [t.name for t in rep.tables]
    if rep.findings:
        inputs.insert(next((i for i, n in enumerate(inputs) if n not in ("table1", "degenerate", "table1_val",
                                                                          "main_effects")), len(inputs)), "findings")
    if rep.online_findings:
        inputs.append("findings_online")
    return latex_document("sslbench report", intro, inputs)


def _summary(rep: Report) -> dict:
    out = {"provenance": rep.provenance, "warnings": rep.warnings, "notes": rep.notes,
           "metric": rep.metric.name if rep.metric else None,
           "findings": [f.as_dict() for f in rep.all_findings], "spearman": rep.spearman,
           "matched_cells": 0 if rep.matched is None else int(rep.matched["mse_e3_mean"].notna().sum()),
           "main_effects": rep.effects, "rank_stability": rep.rank_stability}
    if rep.groups:
        out["groups"] = {name: _summary(g) for name, g in rep.groups.items()}
    return out


def report_files(rep: Report, formats=FORMATS, figures: bool = True) -> dict[str, bytes]:
    """Every output file (relative path -> bytes) for the chosen formats."""
    formats = parse_formats(formats)
    files: dict[str, str | bytes] = {}
    if rep.groups:
        for name, g in rep.groups.items():
            files.update({f"{name}/{k}": v for k, v in report_files(g, formats, figures).items()})
        if "markdown" in formats:
            files["report.md"] = _markdown_report(rep, figures)
        files["report.json"] = json.dumps(_summary(rep), indent=2, sort_keys=True, default=_json_default) + "\n"
        return {k: v.encode("utf-8") if isinstance(v, str) else v for k, v in files.items()}
    if "markdown" in formats:
        files["report.md"] = _markdown_report(rep, figures)
        for t in rep.tables:
            files[f"{t.name}.md"] = to_markdown(t)
    if "latex" in formats:
        for t in rep.tables:
            files[f"{t.name}.tex"] = to_latex(t)
        if rep.findings:
            files["findings.tex"] = fnd.findings_latex(rep.findings)
        if rep.online_findings:
            files["findings_online.tex"] = fnd.findings_latex(rep.online_findings,
                                                              "The paper's Table II findings on this data")
        files["report.tex"] = _latex_report(rep)
    if "csv" in formats:
        files["runs.csv"] = _runs_csv(rep.runs)
        if rep.cells is not None:
            files["table1.csv"] = tab.cells_csv(rep.cells)
        if "val" in rep.analyses:
            files["table1_val.csv"] = tab.cells_csv(rep.analyses["val"]["cells"])
        for key, stem in (("final", "comparisons"), ("val", "comparisons_table1_val")):
            frame = rep.analyses.get(key, {}).get("comparisons_frame")
            if frame is not None and not frame.empty:
                files[f"{stem}.csv"] = frame.to_csv(index=False, float_format="%.8g")
        if rep.metrics_frame is not None and not rep.metrics_frame.empty:
            files["metrics_summary.csv"] = rep.metrics_frame.to_csv(index=False, float_format="%.8g")
        if rep.effects.get("effects"):
            files["main_effects.csv"] = _effects_csv(rep.effects)
        if rep.matched is not None and not rep.matched.empty:
            files["paper_comparison.csv"] = _frame_csv(rep.matched)
        if rep.online is not None:
            files["table2.csv"] = _frame_csv(rep.online)
        if rep.online_comparisons is not None and not rep.online_comparisons.empty:
            files["table2_comparisons.csv"] = rep.online_comparisons.to_csv(index=False, float_format="%.8g")
    files["report.json"] = json.dumps(_summary(rep), indent=2, sort_keys=True, default=_json_default) + "\n"
    if figures:
        for stem, (fig, _) in rep.figures.items():
            for ext, data in figs.figure_bytes(fig).items():
                files[f"figures/{stem}.{ext}"] = data
    return {k: v.encode("utf-8") if isinstance(v, str) else v for k, v in files.items()}


def _effects_csv(summary: dict) -> str:
    rows = []
    for e in summary["effects"]:
        base = {"metric": summary["metric"], "factor": e["factor"], "F": e["F"], "df_num": e["df"][0],
                "df_den": e["df"][1], "p": e["p"]}
        if not e["levels"]:
            rows.append({**base, "level": "", "estimate": math.nan, "ci_low": math.nan, "ci_high": math.nan,
                         "runs": math.nan})
        for lv, est, lo, hi, n in e["levels"]:
            rows.append({**base, "level": lv, "estimate": est, "ci_low": lo, "ci_high": hi, "runs": n})
    return pd.DataFrame(rows).to_csv(index=False, float_format="%.8g")


def _json_default(x):
    if isinstance(x, float) and math.isnan(x):
        return None
    if hasattr(x, "item"):
        return x.item()
    return str(x)


def save_report(rep: Report, out_dir, formats=FORMATS, figures: bool = True) -> list[Path]:
    out = Path(out_dir)
    if out.exists() and not out.is_dir():
        raise UserError(f"output {str(out)!r} exists and is not a directory")
    files = report_files(rep, formats, figures)  # everything rendered before the first write
    _refuse_blocked(out, files)
    created = not out.exists()
    try:
        out.mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        raise UserError(f"cannot create output directory {str(out)!r}: {exc.strerror}") from None
    # all or nothing: every file is written into a staging folder in ``out``, and moved into place only once all
    # of them are there (a failed write leaves ``out`` as it was)
    remove_dead_leftovers(out / STAGING)
    staging = temp_path(out / STAGING, kind="staging")
    try:
        for rel, data in sorted(files.items()):
            write_bytes(staging / rel, data)
        for rel in sorted(files):
            (out / rel).parent.mkdir(parents=True, exist_ok=True)
            os.replace(staging / rel, out / rel)
    except BaseException:
        shutil.rmtree(staging, ignore_errors=True)
        if created:
            with contextlib.suppress(OSError):
                out.rmdir()  # only when still empty
        raise
    shutil.rmtree(staging, ignore_errors=True)  # its emptied folders
    _remove_stale(out, set(files))
    return [out / rel for rel in sorted(files)]


STAGING = "report"  # the staging folder of a report being written: OUT/.report.<pid>-<random>.staging.tmp


def _refuse_blocked(out: Path, files: dict[str, bytes]) -> None:
    """A one-line error, before anything is written, when a folder in ``out`` stands where the report writes a
    file, or a file where it needs a folder."""
    for rel in sorted(files):
        target = out / rel
        if target.is_dir():
            raise UserError(f"output {str(out)!r}: {rel} is a directory where the report writes a file; "
                            "move it away (nothing was written)")
        for parent in target.parents:
            if parent == out:
                break
            if parent.exists() and not parent.is_dir():
                raise UserError(f"output {str(out)!r}: {parent.relative_to(out)} is a file where the report writes "
                                "a folder; move it away (nothing was written)")


MANIFEST = ".report-files"  # what the last report written here wrote, one relative path a line


def _remove_stale(out: Path, files: set[str]) -> None:
    """Remove what the previous report in ``out`` wrote and this one did not (a figure of a cell now gone, a
    table of runs no longer there), then record this report's files. Only a report's own files go: other
    reports in subfolders (``metric-*``) and files a person put there stay."""
    manifest = out / MANIFEST
    before = set(manifest.read_text().splitlines()) if manifest.is_file() else set()
    for rel in sorted(before - files):
        path = out / rel
        if rel and not Path(rel).is_absolute() and ".." not in Path(rel).parts and path.is_file():
            path.unlink()
            for parent in path.parents:  # a folder the old report made and nothing else uses
                if parent == out or any(parent.iterdir()):
                    break
                parent.rmdir()
    write_bytes(manifest, "".join(f"{rel}\n" for rel in sorted(files)).encode())


def write_report(runs_dir, out_dir, recipe_path=None, formats=FORMATS, figures: bool = True,
                 metric: str = "eval_mse") -> dict:
    """Build the report of ``runs_dir`` and write it to ``out_dir``; returns a JSON-able summary."""
    formats = parse_formats(formats)
    rep = build_report(runs_dir, recipe_path, figures, metric)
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
        "findings": [f.as_dict() for f in rep.all_findings],
        "warnings": rep.warnings,
        "groups": list(rep.groups),
        "provenance": p,
    }


__all__ = ["Report", "build_report", "group_runs", "report_files", "save_report", "write_report"]
