"""Table II (online learning: grasp success rate and bin completion rate per variant) beside the paper's."""

from __future__ import annotations

import math

import numpy as np
import pandas as pd

from sslbench.report.render import Cell, Table
from sslbench.report.runs import CellKey, Run
from sslbench.report.tables import Labeller, group_by_cell, sample_std, yn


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
    """One row per online variant: SR and BCR in % (mean and sample std over seeds), attempts and bins."""
    rows = []
    for key, rs in group_by_cell(runs, expected):
        sr = [100 * v for v in (_num(r.result.get("success_rate")) for r in rs) if v is not None]
        bcr = [100 * v for v in (_num(r.result.get("bin_completion_rate")) for r in rs) if v is not None]
        rows.append({
            "method": key.method, "tau": key.tau, "tau_lb": key.tau_lb, "soft": key.soft,
            "contextual": key.contextual, "topk": "full" if key.topk is None else key.topk,
            "n_expected": expected.get(key, len(rs)), "n_runs": len(rs),
            "n_failed": sum(r.status == "failed" for r in rs),
            "n_diverged": sum(r.status == "diverged" for r in rs),
            "sr_pct_mean": float(np.mean(sr)) if sr else math.nan, "sr_pct_std": _nan(sample_std(sr)),
            "bcr_pct_mean": float(np.mean(bcr)) if bcr else math.nan, "bcr_pct_std": _nan(sample_std(bcr)),
            "n_sr": len(sr), "n_bcr": len(bcr),
            "attempts": sum(int(_num(r.result.get("attempts")) or 0) for r in rs),
            "bins": sum(int(_num(r.result.get("bins")) or 0) for r in rs),
            "seeds": " ".join(str(r.seed) for r in rs), "run_dirs": " ".join(r.path.name for r in rs),
            "key": key,
        })
    return pd.DataFrame(rows)


def _nan(x: float | None) -> float:
    return math.nan if x is None else x


def _pct_cell(mean: float, std: float, n: int, n_expected: int) -> Cell:
    if not math.isfinite(mean):
        return Cell("—", n_note=f"n={n}" if n < n_expected else None)
    text = f"{mean:.1f}" if not math.isfinite(std) else f"{mean:.1f} ± {std:.1f}"
    return Cell(text, n_note=f"n={n}" if n < n_expected else None)


def table2(online: pd.DataFrame) -> Table:
    """Measured SR and BCR per variant, with the paper's values for the variants it reports."""
    from sslbench.report.paper import paper_table2  # noqa: PLC0415

    paper = {_table2_key(k): r for k, (_, r) in zip(paper_table2()["key"], paper_table2().iterrows())}
    label = Labeller(list(online["key"]))
    rows, best_sr, best_bcr = [], online["sr_pct_mean"].max(), online["bcr_pct_mean"].max()
    for _, r in online.iterrows():
        k = r["key"]
        p = paper.get(_table2_key(k))
        sr = _pct_cell(r["sr_pct_mean"], r["sr_pct_std"], r["n_sr"], r["n_expected"])
        bcr = _pct_cell(r["bcr_pct_mean"], r["bcr_pct_std"], r["n_bcr"], r["n_expected"])
        sr.bold = math.isfinite(r["sr_pct_mean"]) and round(r["sr_pct_mean"], 1) == round(best_sr, 1)
        bcr.bold = math.isfinite(r["bcr_pct_mean"]) and round(r["bcr_pct_mean"], 1) == round(best_bcr, 1)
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
               f"15 bins, in %, mean ± sample standard deviation (ddof=1) over {seeds} seeds; bold: best measured. "
               "Paper columns: the paper's Table II (physical Franka robot, 2 seeds), for the variants it reports. "
               "Attempts and bins: totals over seeds. † d/n: d of n seeds diverged; ‡ f: f seeds failed.")
    return Table("table2", "Table II: online learning (SR, BCR %)",
                 ["Method", "S", "C", "SR (%)", "BCR (%)", "Paper SR", "Paper BCR", "Attempts", "Bins"],
                 rows, caption, "lccrrrrrr")


def online_curves(runs: list[Run], points: int = 200) -> dict[CellKey, tuple[np.ndarray, np.ndarray, np.ndarray, int]]:
    """Trailing success rate (%) against grasp steps per variant: mean and std over seeds on a shared step grid.

    Seeds log at their own steps, so each is interpolated onto the steps that all of them cover.
    """
    by_key: dict[CellKey, list[tuple[np.ndarray, np.ndarray]]] = {}
    for r in runs:
        pts = sorted((float(m["step"]), float(m["trailing_success_rate"])) for m in r.metrics
                     if _num(m.get("step")) is not None and _num(m.get("trailing_success_rate")) is not None)
        if len(pts) >= 1:
            xs, ys = np.array([p[0] for p in pts]), 100 * np.array([p[1] for p in pts])
            by_key.setdefault(r.key, []).append((xs, ys))
    out = {}
    for key, series in by_key.items():
        lo, hi = max(s[0][0] for s in series), min(s[0][-1] for s in series)
        if len(series) == 1 or hi <= lo:
            xs, ys = series[0]
            out[key] = (xs, ys, np.zeros_like(ys), 1)
            continue
        grid = np.unique(np.concatenate([s[0][(s[0] >= lo) & (s[0] <= hi)] for s in series]))
        if len(grid) > points:
            grid = np.linspace(lo, hi, points)
        stack = np.stack([np.interp(grid, xs, ys) for xs, ys in series])
        out[key] = (grid, stack.mean(axis=0), stack.std(axis=0, ddof=1), len(series))
    return out
