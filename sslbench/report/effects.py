"""Main effects of the grid's axes: one additive model with seed as a block (``stats.main_effects``) over the
SSL runs at the SSL train size, on log values for MSE-like metrics; a table of F, p and the level means."""

from __future__ import annotations

import math

import pandas as pd

from sslbench.report import stats
from sslbench.report.compare import AXIS_WORDS, level_order, level_text
from sslbench.report.metrics import Metric
from sslbench.report.render import Cell, Table, ci_text
from sslbench.report.runs import Run

FACTORS = ("method", "tau", "tau_lb", "soft", "contextual", "topk")


def effect_data(runs: list[Run], metric: Metric, pick) -> tuple[pd.DataFrame, list[str], str]:
    """One row per usable SSL run at the most common SSL train size; the factors that vary; a note of what was
    left out (methods that lack a varying axis, e.g. FixMatch has no tau_lb)."""
    ssl = [r for r in runs if r.key.method != "on" and r.status != "failed"]
    sizes = pd.Series([r.key.train_size for r in ssl], dtype=object).dropna()
    size = sizes.mode().iloc[0] if len(sizes) else None
    rows = []
    for r in ssl:
        v = pick(r)
        if r.key.train_size != size or v is None or not math.isfinite(v) or (metric.log and v <= 0):
            continue
        row = {f: getattr(r.key, f) for f in FACTORS}
        row["topk"] = "full" if r.key.topk is None else r.key.topk
        row.update(seed=r.seed, y=math.log(v) if metric.log else v * metric.factor, method_name=r.key.method)
        rows.append(row)
    data = pd.DataFrame(rows)
    if data.empty:
        return data, [], ""
    varying = [f for f in FACTORS if data[f].dropna().nunique() > 1]
    has_all = data[varying].notna().all(axis=1) if varying else pd.Series(True, index=data.index)
    left = sorted(set(data.loc[~has_all, "method_name"]))
    data = data[has_all]
    factors = [f for f in varying if data[f].nunique() > 1]
    note = f"left out: {', '.join(left)} (it lacks a varying axis)" if left else ""
    return data, factors, note


def main_effects_table(runs: list[Run], metric: Metric, pick, name: str = "main_effects") -> tuple[Table | None, dict]:
    data, factors, note = effect_data(runs, metric, pick)
    summary: dict = {"metric": metric.name, "factors": factors, "note": note}
    if data.empty or not factors or data["seed"].nunique() < 2:
        summary["skipped"] = "needs SSL runs of two or more seeds and an axis with two or more levels"
        return None, summary
    try:
        effects, fit = stats.main_effects(data, factors)
    except ValueError as exc:
        summary["skipped"] = str(exc)
        return None, summary
    summary.update(fit=fit, effects=[{"factor": e.factor, "F": e.f, "df": [e.df_num, e.df_den], "p": e.p,
                                      "levels": e.levels} for e in effects])
    rows = []
    breaks = set()
    for e in effects:
        if rows:
            breaks.add(len(rows))
        fcell, pcell = Cell(f"{e.f:.2f} ({e.df_num}, {e.df_den})"), Cell(_p(e.p))
        if e.factor == "seed":
            rows.append([Cell("seed (block)"), Cell(""), Cell(""), Cell(str(data['seed'].nunique())), fcell, pcell])
            continue
        levels = sorted(e.levels, key=lambda lv: level_order(e.factor, _level_value(e.factor, lv[0])))
        for i, (lv, est, lo, hi, n) in enumerate(levels):
            if metric.log:
                shown = ci_text(math.exp(est) * metric.factor, math.exp(lo) * metric.factor, math.exp(hi) * metric.factor)
            else:
                shown = ci_text(est, lo, hi)
            rows.append([Cell(AXIS_WORDS.get(e.factor, e.factor) if i == 0 else ""),
                         Cell(level_text(e.factor, _level_value(e.factor, lv))), Cell(shown), Cell(str(n)),
                         fcell if i == 0 else Cell(""), pcell if i == 0 else Cell("")])
    scale = f"log {metric.label}" if metric.log else metric.title()
    mean_words = ("geometric mean (x 1e-3)" if metric.unit == "x 1e-3" else "geometric mean") if metric.log else "mean"
    caption = (f"Main effects on {scale}: one additive OLS model (statsmodels) of every axis that varies "
               f"({', '.join(AXIS_WORDS.get(f, f) for f in factors)}) with seed as a block factor, over {fit['runs']} "
               f"SSL runs at the SSL train size{'; ' + note if note else ''}. F (df): the Wald F-test that the axis has "
               "no effect given the others (the type II ANOVA F of the additive model), p its p-value. Level: the "
               f"estimated marginal {mean_words} over a balanced grid of the other axes and seeds, with its 95% CI from "
               f"the model (residual sd {fit['residual_sd']:.3g} on that scale, {fit['df_resid']} df), so the CIs "
               "show how well levels are told apart, not the spread of one run.")
    return Table(name, f"Main effects ({metric.label})", ["Axis", "Level", "Mean [95% CI]", "Runs", "F (df)", "p"],
                 rows, caption, "llrrrr", breaks), summary


def _p(p: float) -> str:
    if not math.isfinite(p):
        return "–"
    return f"{p:.2g}" if p >= 1e-4 else f"{p:.1e}"


def _level_value(factor: str, text: str):
    """The level's value back from its string (the model's levels are strings)."""
    if factor == "topk":
        return None if text == "full" else int(float(text))
    if factor in ("soft", "contextual"):
        return text == "True"
    if factor in ("tau", "tau_lb"):
        return float(text)
    return text
