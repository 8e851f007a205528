"""Aggregate runs into cells (mean and sample std over seeds) and lay them out as the paper's Table I."""

from __future__ import annotations

import math
from collections import Counter

import numpy as np
import pandas as pd

from sslbench.report.render import Cell, Table, decimals_for, fmt_value, mean_std_text
from sslbench.report.runs import METHOD_SHORT, CellKey, Run, sort_key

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


def aggregate(runs: list[Run], expected: dict[CellKey, int]) -> pd.DataFrame:
    """One row per cell (found or expected): seed counts, status counts, eval MSE x 1e3 mean and std."""
    rows = []
    for key, rs in group_by_cell(runs, expected):
        usable = [r for r in rs if r.status != "failed" and r.eval_mse is not None]
        vals = [r.eval_mse * 1e3 for r in usable]
        pl_first = [float(r.result["pseudo_label_fraction_first"]) for r in rs
                    if _is_num(r.result.get("pseudo_label_fraction_first"))]
        pl_last = [float(r.result["pseudo_label_fraction_last"]) for r in rs
                   if _is_num(r.result.get("pseudo_label_fraction_last"))]
        rows.append({
            **{c: getattr(key, c) for c in KEY_COLUMNS},
            "n_expected": expected.get(key, len(rs)),
            "n_runs": len(rs),
            "n_values": len(vals),
            "n_ok": sum(r.status == "ok" for r in rs),
            "n_diverged": sum(r.status == "diverged" for r in rs),
            "n_failed": sum(r.status == "failed" for r in rs),
            "mse_e3_mean": float(np.mean(vals)) if vals else math.nan,
            "mse_e3_std": _nan(sample_std(vals)),
            "mse_e3_min": min(vals) if vals else math.nan,
            "mse_e3_max": max(vals) if vals else math.nan,
            "pl_first_mean": float(np.mean(pl_first)) if pl_first else math.nan,
            "pl_first_std": _nan(sample_std(pl_first)),
            "pl_last_mean": float(np.mean(pl_last)) if pl_last else math.nan,
            "pl_last_std": _nan(sample_std(pl_last)),
            "seeds": " ".join(str(r.seed) for r in rs),
            "statuses": " ".join(r.status for r in rs),
            "run_dirs": " ".join(r.path.name for r in rs),
            "key": key,
        })
    return pd.DataFrame(rows)


def _is_num(x) -> bool:
    return isinstance(x, (int, float)) and not isinstance(x, bool) and math.isfinite(x)


def _nan(x: float | None) -> float:
    return math.nan if x is None else x


def cells_csv(cells: pd.DataFrame) -> str:
    out = cells.drop(columns=["key"]).copy()
    out["topk"] = out["topk"].map(lambda k: "full" if k is None or (isinstance(k, float) and math.isnan(k)) else int(k))
    return out.to_csv(index=False, float_format="%.8g")


# ----------------------------------------------------------------------------------------------- labels


class Labeller:
    """Row labels in the paper's style (ON 500, FI C0.95, FL L0.9), made unambiguous for this grid."""

    def __init__(self, keys: list[CellKey]):
        ssl = [k for k in keys if k.method != "on"]
        self.ssl_sizes = sorted({k.train_size for k in ssl if k.train_size is not None})
        taus: dict[str, set] = {}
        for k in ssl:
            taus.setdefault(k.method, set()).add(k.tau)
        self.many_taus = {m for m, t in taus.items() if len(t) > 1}

    def __call__(self, key: CellKey) -> str:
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
    return "" if key.method == "on" else ("Y" if getattr(key, attr) else "N")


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


def mse_cell(row: pd.Series | None) -> Cell:
    if row is None:
        return Cell("")
    c = Cell()
    if row["n_values"] > 0:
        c.text = mean_std_text(row["mse_e3_mean"], row["mse_e3_std"])
    else:
        c.text = "diverged" if row["n_diverged"] else "—"
    if row["n_values"] < row["n_expected"]:
        c.n_note = f"n={row['n_values']}"
    if row["n_diverged"]:
        c.diverged = f"{row['n_diverged']}/{row['n_runs']}"
    if row["n_failed"]:
        c.failed = str(row["n_failed"])
    return c


def best_keys(cells: pd.DataFrame, columns: list) -> set[CellKey]:
    """Per column, the cells whose mean (as displayed) equals the lowest mean of the column."""
    best = set()
    for col in columns:
        sub = cells[np.array([k.topk == col for k in cells["key"]]) & cells["n_values"].gt(0).to_numpy()]
        if sub.empty:
            continue
        m = sub["mse_e3_mean"].min()
        shown = fmt_value(m, decimals_for(m))
        best |= {row["key"] for _, row in sub.iterrows()
                 if fmt_value(row["mse_e3_mean"], decimals_for(row["mse_e3_mean"])) == shown}
    return best


def table1(cells: pd.DataFrame) -> Table:
    variants, columns = layout(cells)
    label = Labeller(list(cells["key"]))
    by_key = _row_of(cells)
    best = best_keys(cells, columns)
    rows = []
    for v in variants:
        row = [Cell(label(v)), Cell(yn(v, "soft")), Cell(yn(v, "contextual"))]
        for col in columns:
            key = CellKey(v.method, v.tau, v.tau_lb, v.soft, v.contextual, col, v.train_size)
            if v.method == "on":  # ON has no pseudo-labels: its one value goes in the Full column
                key = v if col is None else None
            c = mse_cell(by_key.get(key))
            c.bold = key in best
            row.append(c)
        rows.append(row)
    sizes = sorted({v.train_size for v in variants if v.method != "on" and v.train_size is not None})
    seeds = Counter(int(n) for n in cells["n_expected"]).most_common(1)
    caption = (
        "Eval MSE (x 1e-3) on the evaluation set: mean ± sample standard deviation (ddof=1) over "
        f"{seeds[0][0] if seeds else 0} seed{'' if seeds and seeds[0][0] == 1 else 's'} per cell. S: soft weighting; C: contextual curriculum; 5, 100, Full: "
        "top-k pseudo-labels per image; prefix L: tau_lb, C: tau. "
        + (f"SSL runs train on {', '.join(map(str, sizes))} attempts; ON rows are labelled by theirs. " if sizes else "")
        + "Bold: the best cell of each column. (n=k): only k seeds have a result. "
        "† d/n: d of n seeds diverged (their final MSE is included when finite). ‡ f: f seeds failed (not included)."
    )
    return Table("table1", "Table I: eval MSE (x 1e-3)", ["Method", "S", "C", *map(topk_label, columns)],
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
