"""Aggregate runs into cells (mean and 95% CI over seeds) and lay them out as the paper's Table I."""

from __future__ import annotations

import math
from collections import Counter

import numpy as np
import pandas as pd

from collections.abc import Callable
from dataclasses import dataclass, field

from sslbench.report.metrics import METRICS, Metric
from sslbench.report.metrics import value as metric_value
from sslbench.report.render import Cell, Table, ci_text, sig_decimals
from sslbench.report.runs import METHOD_SHORT, CellKey, Run, sort_key
from sslbench.report.stats import ALPHA, ci_method_text, mean_ci

KEY_COLUMNS = ["method", "tau", "tau_lb", "soft", "contextual", "topk", "train_size"]


def sample_std(values: list[float]) -> float | None:
    """Standard deviation with ddof=1 (None for fewer than two values)."""
    return float(np.std(values, ddof=1)) if len(values) >= 2 else None


def group_by_cell(runs: list[Run], expected: dict[CellKey, int]) -> list[tuple[CellKey, list[Run]]]:
    """Each cell key found or expected, in table order, with its runs sorted by seed."""
    by_key: dict[CellKey, list[Run]] = {}
    for r in runs:
        by_key.setdefault(r.key, []).append(r)
    return [(key, sorted(by_key.get(key, []), key=lambda r: r.seed))
            for key in sorted(set(by_key) | set(expected), key=sort_key)]


def aggregate(runs: list[Run], expected: dict[CellKey, int], metric: Metric | None = None,
              pick: Callable[[Run], float | None] | None = None) -> pd.DataFrame:
    """One row per cell (found or expected): seed and status counts, the table metric's mean with its 95% CI in
    display units (and the raw value per seed, for the paired tests), and eval MSE x 1e3 (for the paper).

    ``pick`` reads a run's value (default: the metric's result.json value; the epoch budget passes one that
    reads the validation-selected epoch). A failed run has no value.
    """
    metric = metric or METRICS["eval_mse"]
    pick = pick or (lambda r: metric_value(r, metric))
    mse = METRICS["eval_mse"]
    rows = []
    for key, rs in group_by_cell(runs, expected):
        usable = [r for r in rs if r.status != "failed"]
        values = _per_seed(usable, pick)
        mse_values = _per_seed(usable, lambda r: metric_value(r, mse))
        ci = mean_ci([v * metric.factor for v in values.values()], clip=metric.clip)
        mci = mean_ci([v * 1e3 for v in mse_values.values()], clip=mse.clip)
        pl_first = [float(r.result["pseudo_label_fraction_first"]) for r in rs
                    if _is_num(r.result.get("pseudo_label_fraction_first"))]
        pl_last = [float(r.result["pseudo_label_fraction_last"]) for r in rs
                   if _is_num(r.result.get("pseudo_label_fraction_last"))]
        rows.append({
            **{c: getattr(key, c) for c in KEY_COLUMNS},
            "n_expected": expected.get(key, len(rs)),
            "n_runs": len(rs),
            "n_values": ci.n,
            "n_ok": sum(r.status == "ok" for r in rs),
            "n_diverged": sum(r.status == "diverged" for r in rs),
            "n_failed": sum(r.status == "failed" for r in rs),
            "metric": metric.name,
            "value_mean": ci.mean,
            "value_ci_low": ci.low,
            "value_ci_high": ci.high,
            "value_std": _nan(sample_std([v * metric.factor for v in values.values()])),
            "ci_method": ci.method,
            "n_mse": mci.n,
            "mse_e3_mean": mci.mean,
            "mse_e3_std": _nan(sample_std([v * 1e3 for v in mse_values.values()])),
            "mse_e3_ci_low": mci.low,
            "mse_e3_ci_high": mci.high,
            "mse_e3_min": min(v * 1e3 for v in mse_values.values()) if mse_values else math.nan,
            "mse_e3_max": max(v * 1e3 for v in mse_values.values()) if mse_values else math.nan,
            "pl_first_mean": float(np.mean(pl_first)) if pl_first else math.nan,
            "pl_first_std": _nan(sample_std(pl_first)),
            "pl_last_mean": float(np.mean(pl_last)) if pl_last else math.nan,
            "pl_last_std": _nan(sample_std(pl_last)),
            "seeds": " ".join(str(r.seed) for r in rs),
            "statuses": " ".join(r.status for r in rs),
            "run_dirs": " ".join(r.path.name for r in rs),
            "key": key,
            "values": values,
            "mse_values": mse_values,
        })
    return pd.DataFrame(rows)


def _per_seed(runs: list[Run], pick) -> dict[int, float]:
    """seed -> raw value (the mean when a seed ran twice in one cell)."""
    found: dict[int, list[float]] = {}
    for r in runs:
        v = pick(r)
        if v is not None and math.isfinite(v):
            found.setdefault(r.seed, []).append(float(v))
    return {s: float(np.mean(v)) for s, v in sorted(found.items())}


def _is_num(x) -> bool:
    return isinstance(x, (int, float)) and not isinstance(x, bool) and math.isfinite(x)


def _nan(x: float | None) -> float:
    return math.nan if x is None else x


def cells_csv(cells: pd.DataFrame) -> str:
    out = cells.drop(columns=["key", "values", "mse_values"]).copy()
    out["topk"] = out["topk"].map(lambda k: "full" if k is None or (isinstance(k, float) and math.isnan(k)) else int(k))
    return out.to_csv(index=False, float_format="%.8g")


# ----------------------------------------------------------------------------------------------- labels


class Labeller:
    """Row labels in the paper's style (ON 500, FI C0.95, FL L0.9), made unambiguous for this grid."""

    def __init__(self, keys: list[CellKey]):
        ssl = [k for k in keys if k.method not in ("on", "control")]
        self.ssl_sizes = sorted({k.train_size for k in ssl if k.train_size is not None})
        taus: dict[str, set] = {}
        for k in ssl:
            taus.setdefault(k.method, set()).add(k.tau)
        self.many_taus = {m for m, t in taus.items() if len(t) > 1}

    def __call__(self, key: CellKey) -> str:
        if key.method == "control":
            return "Warm start (no training)"
        if key.method == "on":
            return f"ON {key.train_size}" if key.train_size is not None else "ON"
        parts = [METHOD_SHORT.get(key.method, key.method)]
        if key.tau is not None and (key.method == "fixmatch" or key.method in self.many_taus):
            parts.append(f"C{key.tau:g}")
        if key.tau_lb is not None:
            parts.append(f"L{key.tau_lb:g}")
        if len(self.ssl_sizes) > 1 and key.train_size is not None:
            parts.append(f"N{key.train_size}")
        return " ".join(parts)


def topk_label(k) -> str:
    return "Full" if k is None or (isinstance(k, float) and math.isnan(k)) else str(int(k))


def yn(key: CellKey, attr: str) -> str:
    return "" if key.method in ("on", "control") else ("Y" if getattr(key, attr) else "N")


def layout(cells: pd.DataFrame) -> tuple[list[CellKey], list]:
    """Rows (variants, paper order) and columns (top-k values ascending, then Full)."""
    variants = sorted({k.variant for k in cells["key"]}, key=sort_key)
    topks = sorted({k.topk for k in cells["key"] if k.topk is not None})
    return variants, [*topks, None]


def group_breaks(variants: list[CellKey]) -> set[int]:
    """A rule where the method changes (ON, FixMatch, FreeMatch, FlexMatch), as in the paper."""
    return {i for i in range(1, len(variants)) if variants[i].method != variants[i - 1].method}


def _row_of(cells: pd.DataFrame) -> dict[CellKey, pd.Series]:
    return {row["key"]: row for _, row in cells.iterrows()}


def value_cell(row: pd.Series | None) -> Cell:
    """A cell's mean and 95% CI (display units), with its n, diverged and failed notes."""
    if row is None:
        return Cell("")
    c = Cell()
    if row["n_values"] > 0:
        c.text = ci_text(row["value_mean"], row["value_ci_low"], row["value_ci_high"])
    else:
        c.text = "diverged" if row["n_diverged"] else "—"
    if row["n_values"] < row["n_expected"]:
        c.n_note = f"n={row['n_values']}"
    if row["n_diverged"]:
        c.diverged = f"{row['n_diverged']}/{row['n_runs']}"
    if row["n_failed"]:
        c.failed = str(row["n_failed"])
    return c


def column_of(key: CellKey):
    """The Table I column of a cell: its top-k (ON sits in the Full column)."""
    return None if key.method == "on" else key.topk


@dataclass
class Marks:
    """What Table I marks beside a cell's value."""

    vs_on: dict = field(default_factory=dict)  # CellKey -> Comparison against ON
    best: dict = field(default_factory=dict)  # column -> Comparison of the column's best with the next
    identical: dict = field(default_factory=dict)  # CellKey -> class letter
    at_lb: dict = field(default_factory=dict)  # CellKey -> (runs at tau_lb throughout, runs recording it)

    def of(self, key: CellKey, metric: Metric) -> str:
        out = []
        comp = self.vs_on.get(key)
        verdict = comp.verdict(metric) if comp is not None else ""
        out.append({"better": "+", "worse": "−", "differs": "≠"}.get(verdict, ""))
        if key in self.identical:
            out.append(f"≡{self.identical[key]}")
        if key in self.at_lb:
            out.append("lb")
        return " ".join(o for o in out if o)

    def bold(self, key: CellKey, metric: Metric) -> bool:
        comp = self.best.get(column_of(key))
        return comp is not None and comp.a == key and comp.verdict(metric) == "better"


def table1(cells: pd.DataFrame, metric: Metric | None = None, marks: Marks | None = None, name: str = "table1",
           title: str | None = None, when: str = "at the final epoch") -> Table:
    metric = metric or METRICS["eval_mse"]
    marks = marks or Marks()
    variants, columns = layout(cells)
    label = Labeller(list(cells["key"]))
    by_key = _row_of(cells)
    rows = []
    for v in variants:
        row = [Cell(label(v)), Cell(yn(v, "soft")), Cell(yn(v, "contextual"))]
        for col in columns:
            key = CellKey(v.method, v.tau, v.tau_lb, v.soft, v.contextual, col, v.train_size)
            if v.method == "on":  # ON has no pseudo-labels: its one value goes in the Full column
                key = v if col is None else None
            c = value_cell(by_key.get(key))
            if key is not None and key in by_key:
                c.bold = marks.bold(key, metric)
                c.marks = marks.of(key, metric)
            row.append(c)
        rows.append(row)
    sizes = sorted({v.train_size for v in variants if v.method != "on" and v.train_size is not None})
    seeds = Counter(int(n) for n in cells["n_expected"]).most_common(1)
    n_seeds = seeds[0][0] if seeds else 0
    method = ci_method_text(cells["ci_method"])
    legend = []
    if marks.vs_on:
        legend.append(f"+ / −: {'better / worse' if metric.sign() else 'different'} than ON at the same train size "
                      f"(paired by seed{', on log ' + metric.label if metric.log else ''}, Holm-adjusted "
                      f"p < {ALPHA:g} over the {len(marks.vs_on)} comparisons).")
    if metric.sign():
        legend.append("Bold: the best cell of a column, only where a paired test shows it better than the next best "
                      "(Holm-adjusted over the columns); no bold: no column's best is significantly better.")
    else:
        legend.append(f"No bold: {metric.name} has no better side.")
    if marks.identical:
        legend.append("≡A: bitwise identical results (every seed, every epoch) to the other cells marked ≡A.")
    if marks.at_lb:
        legend.append("lb: the adaptive threshold never rose above tau_lb in any epoch of these runs.")
    caption = (
        f"{metric.title()} on the evaluation set {when}, {metric.better}: mean [95% CI] over n = {n_seeds} "
        f"seed{'' if n_seeds == 1 else 's'} per cell; CI: {method}. S: soft weighting; C: contextual curriculum; "
        "5, 100, Full: top-k pseudo-labels per image; prefix L: tau_lb, C: tau. "
        + (f"SSL runs train on {', '.join(map(str, sizes))} attempts; ON rows are labelled by theirs. " if sizes else "")
        + " ".join(legend)
        + " (n=k): only k seeds have a value. † d/n: d of n seeds diverged (their last finite value is included). "
        "‡ f: f seeds failed (not included)."
    )
    head = title or f"Table I: {metric.title()}"
    return Table(name, head, ["Method", "S", "C", *map(topk_label, columns)],
                 rows, caption, "lcc" + "r" * len(columns), group_breaks(variants))


def _pct(x: float) -> str:
    if not math.isfinite(x):
        return "–"
    p = 100 * x
    return f"{p:.1f}%" if p >= 0.1 or p == 0 else f"{p:.2g}%"


def pseudo_label_table(cells: pd.DataFrame) -> Table | None:
    """Fraction of unlabeled pixels that passed the threshold, first and last epoch, mean over seeds."""
    ssl = cells[np.array([k.method != "on" for k in cells["key"]], dtype=bool)]
    if ssl.empty:
        return None
    variants, columns = layout(ssl)
    label = Labeller(list(cells["key"]))
    by_key = _row_of(ssl)
    rows = []
    for v in variants:
        row = [Cell(label(v)), Cell(yn(v, "soft")), Cell(yn(v, "contextual"))]
        for col in columns:
            r = by_key.get(CellKey(v.method, v.tau, v.tau_lb, v.soft, v.contextual, col, v.train_size))
            if r is None or not (math.isfinite(r["pl_first_mean"]) or math.isfinite(r["pl_last_mean"])):
                row.append(Cell("" if r is None else "–"))
            else:
                row.append(Cell(f"{_pct(r['pl_first_mean'])} → {_pct(r['pl_last_mean'])}"))
        rows.append(row)
    caption = ("Pseudo-labels used: the fraction of unlabeled pixels that passed the threshold in the first → last "
               "epoch (result.json pseudo_label_fraction_first/last), mean over seeds.")
    return Table("pseudo_labels", "Pseudo-label fraction (first → last epoch)",
                 ["Method", "S", "C", *map(topk_label, columns)], rows, caption,
                 "lcc" + "r" * len(columns), group_breaks(variants))


def degenerate_table(cells: pd.DataFrame, identical: dict, at_lb: dict) -> Table | None:
    """The cells flagged in Table I: classes of bitwise identical cells, and runs at tau_lb throughout."""
    if not identical and not at_lb:
        return None
    label = Labeller(list(cells["key"]))
    by_key = _row_of(cells)
    words = lambda k: (f"{label(k)}, soft {'on' if k.soft else 'off'}, contextual {'on' if k.contextual else 'off'}, "  # noqa: E731
                       f"top-k {topk_label(k.topk)}") if k.method != "on" else label(k)
    rows, breaks = [], set()
    classes: dict[str, list[CellKey]] = {}
    for k, c in identical.items():
        classes.setdefault(c, []).append(k)
    for c, keys in sorted(classes.items(), key=lambda kv: (len(kv[0]), kv[0])):
        keys = sorted(keys, key=sort_key)
        row = by_key.get(keys[0])
        value = "" if row is None else ci_text(row["value_mean"], row["value_ci_low"], row["value_ci_high"])
        rows.append([Cell(f"≡{c}"), Cell("; ".join(words(k) for k in keys)), Cell(value)])
    if at_lb:
        breaks.add(len(rows))
        for k in sorted(at_lb, key=sort_key):
            a, n = at_lb[k]
            rows.append([Cell("lb"), Cell(words(k)), Cell(f"{a} of {n} runs at tau_lb throughout")])
    caption = ("Degenerate cells. ≡X: cells whose runs are bitwise identical seed by seed (final result and every "
               "epoch's eval MSE): they are one configuration in effect, and their differences are not evidence. "
               "lb: runs whose adaptive threshold never exceeded tau_lb (metrics.jsonl threshold_above_lb_steps 0 in "
               "every epoch), so the curriculum never acted.")
    return Table("degenerate", "Degenerate cells", ["Mark", "Cells", "Value"], rows, caption, "llr", breaks)


def metrics_summary(runs: list[Run], expected: dict[CellKey, int], names: list[str]) -> tuple[pd.DataFrame, Table | None]:
    """Every recorded metric side by side: one row per cell, mean (display units) per metric; the CSV frame
    also has each metric's 95% CI and n."""
    from sslbench.report.metrics import get  # noqa: PLC0415

    metrics = [get(n) for n in names]
    rows, trows, variants = [], [], []
    keys = []
    for key, rs in group_by_cell(runs, expected):
        usable = [r for r in rs if r.status != "failed"]
        row = {c: getattr(key, c) for c in KEY_COLUMNS}
        row["topk"] = topk_label(key.topk)
        for m in metrics:
            ci = mean_ci([v * m.factor for v in _per_seed(usable, lambda r, m=m: metric_value(r, m)).values()],
                         clip=m.clip)
            row.update({f"{m.name}_mean": ci.mean, f"{m.name}_ci_low": ci.low, f"{m.name}_ci_high": ci.high,
                        f"{m.name}_n": ci.n})
        rows.append(row)
        keys.append(key)
    frame = pd.DataFrame(rows)
    if frame.empty or not metrics:
        return frame, None
    label = Labeller(keys)
    for key, row in zip(keys, rows):
        trows.append([Cell(label(key)), Cell(yn(key, "soft")), Cell(yn(key, "contextual")),
                      Cell("" if key.method == "on" else topk_label(key.topk)),
                      *[Cell(_short(row[f"{m.name}_mean"])) for m in metrics]])
        variants.append(key)
    header = ["Cell", "S", "C", "top-k", *[m.name for m in metrics]]
    legend = "; ".join(f"{m.name}: {m.title()}, {m.better}" for m in metrics)
    caption = ("Every metric the runs record, side by side: mean over seeds at the final epoch (result.json); "
               f"95% CIs and n per metric are in metrics_summary.csv. {legend}.")
    return frame, Table("metrics_summary", "All recorded metrics (means)", header, trows, caption,
                        "lccc" + "r" * len(metrics), group_breaks(variants), long=True, wide=True)


def _short(v: float) -> str:
    if not math.isfinite(v):
        return "–"
    return f"{v:.{sig_decimals(v)}f}"
