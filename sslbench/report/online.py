"""Table II (online learning: grasp success rate and bin completion rate per variant) beside the paper's."""

from __future__ import annotations

import math

import numpy as np
import pandas as pd

from sslbench.report import stats
from sslbench.report.compare import Comparison, adjust
from sslbench.report.metrics import METRICS
from sslbench.report.render import Cell, Table, ci_text
from sslbench.report.runs import CellKey, Run
from sslbench.report.stats import ALPHA, ci_method_text, mean_ci
from sslbench.report.tables import Labeller, _per_seed, group_by_cell, sample_std, yn


def _num(x) -> float | None:
    try:
        v = float(x)
    except (TypeError, ValueError):
        return None
    return v if math.isfinite(v) else None


def _table2_key(k: CellKey) -> CellKey:
    """Table II does not vary top-k or the train size."""
    return CellKey(k.method, k.tau, k.tau_lb, k.soft, k.contextual, None, None)


def aggregate_online(runs: list[Run], expected: dict[CellKey, int]) -> pd.DataFrame:
    """One row per online variant: SR and BCR in % (mean, 95% CI and sample std over seeds; the raw value per
    seed for the paired tests), attempts and bins."""
    rows = []
    for key, rs in group_by_cell(runs, expected):
        usable = [r for r in rs if r.status != "failed"]
        sr_v = _per_seed(usable, lambda r: _num(r.result.get("success_rate")))
        bcr_v = _per_seed(usable, lambda r: _num(r.result.get("bin_completion_rate")))
        sr, bcr = [100 * v for v in sr_v.values()], [100 * v for v in bcr_v.values()]
        sr_ci, bcr_ci = mean_ci(sr, clip=(0.0, 100.0)), mean_ci(bcr, clip=(0.0, 100.0))
        rows.append({
            "method": key.method, "tau": key.tau, "tau_lb": key.tau_lb, "soft": key.soft,
            "contextual": key.contextual, "topk": "full" if key.topk is None else key.topk,
            "n_expected": expected.get(key, len(rs)), "n_runs": len(rs),
            "n_failed": sum(r.status == "failed" for r in rs),
            "n_diverged": sum(r.status == "diverged" for r in rs),
            "sr_pct_mean": sr_ci.mean, "sr_pct_ci_low": sr_ci.low, "sr_pct_ci_high": sr_ci.high,
            "sr_pct_std": _nan(sample_std(sr)),
            "bcr_pct_mean": bcr_ci.mean, "bcr_pct_ci_low": bcr_ci.low, "bcr_pct_ci_high": bcr_ci.high,
            "bcr_pct_std": _nan(sample_std(bcr)), "ci_method": sr_ci.method,
            "n_sr": len(sr), "n_bcr": len(bcr),
            "attempts": sum(int(_num(r.result.get("attempts")) or 0) for r in rs),
            "bins": sum(int(_num(r.result.get("bins")) or 0) for r in rs),
            "seeds": " ".join(str(r.seed) for r in rs), "run_dirs": " ".join(r.path.name for r in rs),
            "key": key, "sr_values": sr_v, "bcr_values": bcr_v,
        })
    return pd.DataFrame(rows)


def _nan(x: float | None) -> float:
    return math.nan if x is None else x


def online_comparisons(online: pd.DataFrame) -> dict[str, dict]:
    """Per metric (SR, BCR): every variant against ON (one Holm family) and the best against the next."""
    out = {}
    for metric, column in ((METRICS["success_rate"], "sr_values"), (METRICS["bin_completion_rate"], "bcr_values")):
        vals = {row["key"]: row[column] for _, row in online.iterrows() if row[column]}
        on = next((k for k in vals if k.method == "on"), None)
        comps = [] if on is None else [Comparison("vs ON", k, on, stats.paired_test(v, vals[on], metric.log))
                                       for k, v in vals.items() if k != on]
        adjust(comps)
        means = {k: float(np.mean(list(v.values()))) for k, v in vals.items()}
        best = None
        if len(means) >= 2:
            a, b = sorted(means, key=lambda k: -means[k])[:2]
            best = Comparison("best vs next", a, b, stats.paired_test(vals[a], vals[b], metric.log))
            adjust([best])
        out[metric.name] = {"metric": metric, "vs_on": {c.a: c for c in comps}, "best": best}
    return out


def _pct_cell(mean: float, low: float, high: float, n: int, n_expected: int) -> Cell:
    if not math.isfinite(mean):
        return Cell("—", n_note=f"n={n}" if n < n_expected else None)
    return Cell(ci_text(mean, low, high), n_note=f"n={n}" if n < n_expected else None)


def table2(online: pd.DataFrame, comps: dict | None = None) -> Table:
    """Measured SR and BCR per variant (mean [95% CI]), marks against ON, the paper's values beside them."""
    from sslbench.report.paper import paper_table2  # noqa: PLC0415

    comps = comps if comps is not None else online_comparisons(online)
    paper = {_table2_key(k): r for k, (_, r) in zip(paper_table2()["key"], paper_table2().iterrows())}
    label = Labeller(list(online["key"]))
    rows = []
    for _, r in online.iterrows():
        k = r["key"]
        p = paper.get(_table2_key(k))
        sr = _pct_cell(r["sr_pct_mean"], r["sr_pct_ci_low"], r["sr_pct_ci_high"], r["n_sr"], r["n_expected"])
        bcr = _pct_cell(r["bcr_pct_mean"], r["bcr_pct_ci_low"], r["bcr_pct_ci_high"], r["n_bcr"], r["n_expected"])
        for cell, name in ((sr, "success_rate"), (bcr, "bin_completion_rate")):
            c = comps.get(name, {})
            m = c.get("metric")
            on_c = c.get("vs_on", {}).get(k)
            if on_c is not None:
                cell.marks = {"better": "+", "worse": "−"}.get(on_c.verdict(m), "")
            best = c.get("best")
            cell.bold = best is not None and best.a == k and best.verdict(m) == "better"
        if r["n_failed"]:
            sr.failed = bcr.failed = str(r["n_failed"])
        if r["n_diverged"]:
            sr.diverged = bcr.diverged = f"{r['n_diverged']}/{r['n_runs']}"
        name = label(k)
        if k.topk is not None:
            name += f" top-{k.topk}"
        rows.append([Cell(name), Cell(yn(k, "soft")), Cell(yn(k, "contextual")), sr, bcr,
                     Cell("" if p is None else f"{p['grasp_success_rate_pct']:g}"),
                     Cell("" if p is None else f"{p['bin_completion_rate_pct']:g}"),
                     Cell(str(r["attempts"])), Cell(str(r["bins"]))])
    seeds = int(online["n_expected"].max()) if len(online) else 0
    caption = ("Online learning in simulation: grasp success rate (SR) and bin completion rate (BCR) over the latest "
               f"15 bins, in %, higher is better: mean [95% CI] over n = {seeds} seeds per variant; CI: "
               f"{ci_method_text(online['ci_method'])}, clipped to [0, 100]. + / −: better / worse than ON (paired by "
               f"seed, Holm-adjusted p < {ALPHA:g}). Bold: the best variant, only where a paired test shows it better "
               "than the next best. Paper columns: the paper's Table II (physical Franka robot, 2 seeds), for the "
               "variants it reports. Attempts and bins: totals over seeds. † d/n: d of n seeds diverged; ‡ f: f seeds "
               "failed.")
    return Table("table2", "Table II: online learning (SR, BCR %)",
                 ["Method", "S", "C", "SR (%)", "BCR (%)", "Paper SR", "Paper BCR", "Attempts", "Bins"],
                 rows, caption, "lccrrrrrr")


def online_curves(runs: list[Run], points: int = 200) -> dict[CellKey, tuple]:
    """Trailing success rate (%) against grasp steps per variant: mean and 95% CI over seeds on a shared step
    grid, from the first step at which the trailing window is full (``bins_done`` >= the run's window).

    Seeds log at their own steps, so each is interpolated onto the steps that all of them cover.
    Returns key -> (steps, mean, low, high, n seeds, window).
    """
    by_key: dict[CellKey, list[tuple[np.ndarray, np.ndarray]]] = {}
    windows: dict[CellKey, int] = {}
    for r in runs:
        window = int(_num(r.result.get("window")) or _num(r.config.get("window")) or 15)
        pts = sorted((float(m["step"]), float(m["trailing_success_rate"])) for m in r.metrics
                     if _num(m.get("step")) is not None and _num(m.get("trailing_success_rate")) is not None
                     and (_num(m.get("bins_done")) is None or m["bins_done"] >= window))
        if len(pts) >= 1:
            xs, ys = np.array([p[0] for p in pts]), 100 * np.array([p[1] for p in pts])
            by_key.setdefault(r.key, []).append((xs, ys))
            windows[r.key] = window
    out = {}
    for key, series in by_key.items():
        lo, hi = max(s[0][0] for s in series), min(s[0][-1] for s in series)
        if len(series) == 1 or hi <= lo:
            xs, ys = series[0]
            out[key] = (xs, ys, np.full_like(ys, np.nan), np.full_like(ys, np.nan), 1, windows[key])
            continue
        grid = np.unique(np.concatenate([s[0][(s[0] >= lo) & (s[0] <= hi)] for s in series]))
        if len(grid) > points:
            grid = np.linspace(lo, hi, points)
        stack = np.stack([np.interp(grid, xs, ys) for xs, ys in series])
        mean, low, high = stats.band(stack)
        out[key] = (grid, mean, low, high, len(series), windows[key])
    return out
