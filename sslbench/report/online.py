"""Table II (online learning: grasp success rate and bin completion rate per variant) beside the paper's."""

from __future__ import annotations

import math

import numpy as np
import pandas as pd

from sslbench.report import stats
from sslbench.report.compare import Comparison, adjust
from sslbench.report.metrics import METRICS
from sslbench.report.render import Cell, Table, ci_text
from sslbench.report.runs import CONTROL, CellKey, Run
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
        sim_v = _per_seed(usable, lambda r: _num(r.result.get("sim_success_rate")))
        sr, bcr, sim = ([100 * v for v in vs.values()] for vs in (sr_v, bcr_v, sim_v))
        sr_ci, bcr_ci, sim_ci = (mean_ci(v, clip=(0.0, 100.0)) for v in (sr, bcr, sim))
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
            "sim_pct_mean": sim_ci.mean, "sim_pct_ci_low": sim_ci.low, "sim_pct_ci_high": sim_ci.high,
            "sim_attempts": sum(int(_num(r.result.get("sim_attempts")) or 0) for r in usable),
            "n_sr": len(sr), "n_bcr": len(bcr), "n_sim": len(sim),
            "attempts": sum(int(_num(r.result.get("attempts")) or 0) for r in rs),
            "bins": sum(int(_num(r.result.get("bins")) or 0) for r in rs),
            "seeds": " ".join(str(r.seed) for r in rs), "run_dirs": " ".join(r.path.name for r in rs),
            "key": key, "sr_values": sr_v, "bcr_values": bcr_v, "sim_values": sim_v,
        })
    return pd.DataFrame(rows)


def _nan(x: float | None) -> float:
    return math.nan if x is None else x


#: the figures Table II compares: the windows' SR and BCR, and the final policy's greedy held-out success
COMPARED = (("success_rate", "sr_values"), ("bin_completion_rate", "bcr_values"), ("sim_success_rate", "sim_values"))


def online_comparisons(online: pd.DataFrame) -> dict[str, dict]:
    """Per figure (SR, BCR, greedy held-out success), each a Holm family of paired-by-seed tests: every variant
    against ON (``vs_on``), every variant against the control (``vs_control``: the warm start acting without
    training on the same bins, where the runs have one) and the best variant against the next (``best``)."""
    out = {}
    for name, column in COMPARED:
        metric = METRICS[name]
        vals = {row["key"]: row[column] for _, row in online.iterrows() if row[column]}
        control = next((k for k in vals if k.method == CONTROL), None)
        variants = {k: v for k, v in vals.items() if k.method != CONTROL}
        on = next((k for k in variants if k.method == "on"), None)
        comps = [] if on is None else [Comparison("vs ON", k, on, stats.paired_test(v, vals[on], metric.log))
                                       for k, v in variants.items() if k != on]
        adjust(comps)
        learned = [] if control is None else [
            Comparison("vs control", k, control, stats.paired_test(v, vals[control], metric.log))
            for k, v in variants.items()]
        adjust(learned)
        means = {k: float(np.mean(list(v.values()))) for k, v in variants.items()}
        best = None
        if len(means) >= 2:
            a, b = sorted(means, key=lambda k: -means[k])[:2]
            best = Comparison("best vs next", a, b, stats.paired_test(vals[a], vals[b], metric.log))
            adjust([best])
        out[name] = {"metric": metric, "vs_on": {c.a: c for c in comps}, "best": best,
                     "vs_control": {c.a: c for c in learned}}
    return out


def _pct_cell(mean: float, low: float, high: float, n: int, n_expected: int) -> Cell:
    if not math.isfinite(mean):
        return Cell("—", n_note=f"n={n}" if n < n_expected else None)
    return Cell(ci_text(mean, low, high), n_note=f"n={n}" if n < n_expected else None)


def _signed_ci(t) -> str:
    """``+10.8 [+3.2, +18.4]`` (percentage points) of a paired test on fractions."""
    from sslbench.report.compare import signed  # noqa: PLC0415

    e, lo, hi = signed(t.effect(100.0))
    return f"{e} [{lo}, {hi}]"


def table2(online: pd.DataFrame, comps: dict | None = None) -> Table:
    """Measured SR and BCR per variant (mean [95% CI]), marks against ON, the paper's values beside them.

    Where the runs have a control (the warm start acting without training on the same bins) its row comes
    first and two columns show what learning did: each variant's SR minus the control's, paired by seed
    (mean [95% CI]; + / − where significant, Holm over the variants), and, where the runs measured it
    (``evaluation.sim``), the final policy's greedy success on held-out bins (the control's: the warm
    start's), marked + / − against the control's."""
    from sslbench.report.paper import paper_table2  # noqa: PLC0415

    comps = comps if comps is not None else online_comparisons(online)
    paper = {_table2_key(k): r for k, (_, r) in zip(paper_table2()["key"], paper_table2().iterrows())}
    label = Labeller(list(online["key"]))
    has_control = any(k.method == CONTROL for k in online["key"])
    has_sim = bool(len(online)) and int(online["n_sim"].max()) > 0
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
        extra = []
        if has_control:
            c = comps.get("success_rate", {})
            vs = c.get("vs_control", {}).get(k)
            gain = Cell("—" if vs is None or vs.test is None else _signed_ci(vs.test))
            if vs is not None:
                gain.marks = {"better": "+", "worse": "−"}.get(vs.verdict(c["metric"]), "")
            extra.append(gain)
        if has_sim:
            sim = _pct_cell(r["sim_pct_mean"], r["sim_pct_ci_low"], r["sim_pct_ci_high"], r["n_sim"], r["n_expected"])
            c = comps.get("sim_success_rate", {})
            vs = c.get("vs_control", {}).get(k)
            if vs is not None:
                sim.marks = {"better": "+", "worse": "−"}.get(vs.verdict(c["metric"]), "")
            extra.append(sim)
        if r["n_failed"]:
            sr.failed = bcr.failed = str(r["n_failed"])
        if r["n_diverged"]:
            sr.diverged = bcr.diverged = f"{r['n_diverged']}/{r['n_runs']}"
        name = label(k)
        if k.topk is not None:
            name += f" top-{k.topk}"
        rows.append([Cell(name), Cell(yn(k, "soft")), Cell(yn(k, "contextual")), sr, bcr, *extra,
                     Cell("" if p is None else f"{p['grasp_success_rate_pct']:g}"),
                     Cell("" if p is None else f"{p['bin_completion_rate_pct']:g}"),
                     Cell(str(r["attempts"])), Cell(str(r["bins"]))])
    seeds = int(online["n_expected"].max()) if len(online) else 0
    caption = ("Online learning in simulation: grasp success rate (SR) and bin completion rate (BCR) over the latest "
               f"15 bins, in %, higher is better: mean [95% CI] over n = {seeds} seeds per variant; CI: "
               f"{ci_method_text(online['ci_method'])}, clipped to [0, 100]. + / −: better / worse than ON (paired by "
               f"seed, Holm-adjusted p < {ALPHA:g}). Bold: the best variant, only where a paired test shows it better "
               "than the next best.")
    header = ["Method", "S", "C", "SR (%)", "BCR (%)"]
    if has_control:
        header.append("SR − WS (pp)")
        caption += (" Warm start (no training), WS: the control, the warm start acting on the same bins and seeds "
                    "without training steps; SR − WS: a variant's SR minus the control's, paired by seed, mean [95% "
                    "CI] in percentage points, + / − where significant (Holm over the variants): what online "
                    "learning added.")
    if has_sim:
        header.append("Greedy held-out (%)")
        attempts = sorted({int(a / max(n, 1)) for a, n in zip(online["sim_attempts"], online["n_sim"]) if n})
        caption += (" Greedy held-out: the final policy's closed-loop success on held-out bins "
                    f"({'/'.join(map(str, attempts))} attempts a run; argmax Q with the failure taboo, no exploration: "
                    "sslbench evaluate RUN --sim), mean [95% CI] over seeds; the control's is the warm start's; + / − "
                    "against the control's (paired by seed, Holm over the variants).")
    caption += (" Paper columns: the paper's Table II (physical Franka robot, 2 seeds), for the variants it reports. "
                "Attempts and bins: totals over seeds. † d/n: d of n seeds diverged; ‡ f: f seeds failed.")
    header += ["Paper SR", "Paper BCR", "Attempts", "Bins"]
    align = "lcc" + "r" * (len(header) - 3)
    return Table("table2", "Table II: online learning (SR, BCR %)", header, rows, caption, align)


#: issue 16's "never below the warm start after the first 100 attempts": windows ending after this many attempts
WINDOWS_AFTER = 100


def trailing_windows(run: Run) -> list[float]:
    """A run's trailing success (%) over its latest ``window`` bins (fewer before that many), one per bin whose
    window ends after the first ``WINDOWS_AFTER`` attempts, from metrics.jsonl's per-bin counts."""
    window = int(_num(run.result.get("window")) or _num(run.config.get("window")) or 15)
    bins = [(m, _num(m.get("bin_successes")), _num(m.get("bin_attempts"))) for m in run.metrics]
    bins = [(int(_num(m.get("step")) or 0), s, a) for m, s, a in bins if s is not None and a]
    out = []
    for n, (step, _, _) in enumerate(bins, start=1):
        if step > WINDOWS_AFTER:
            last = bins[max(0, n - window):n]
            out.append(100 * sum(s for _, s, _ in last) / sum(a for _, _, a in last))
    return out


def windows_table(online: pd.DataFrame, runs: list[Run]) -> Table | None:
    """Each variant's trailing windows after the first 100 attempts against the warm start, per seed: how many
    fall below the warm start's greedy held-out success (the control's ``evaluation.sim`` figure), the lowest,
    how many fall below the control's window on the same bins, and the largest deficit against it. None
    without a control whose final policy was evaluated."""
    controls = {r.seed: r for r in runs if r.key.method == CONTROL and r.status != "failed"}
    ws = {s: _num(r.result.get("sim_success_rate")) for s, r in controls.items()}
    ws = {s: 100 * v for s, v in ws.items() if v is not None}
    if not ws:
        return None
    base = {s: trailing_windows(controls[s]) for s in ws}
    label = Labeller(list(online["key"]))
    rows = []
    for key in online["key"]:
        per_seed = sorted((r.seed, trailing_windows(r)) for r in runs
                          if r.key == key and r.status != "failed" and r.seed in ws)
        per_seed = [(s, w[:len(base[s])]) for s, w in per_seed if w and base[s]]
        if not per_seed:
            continue

        def each(f) -> str:
            return " / ".join(f(s, w) for s, w in per_seed)

        control = key.method == CONTROL
        gaps = {s: [a - b for a, b in zip(w, base[s])] for s, w in per_seed}
        rows.append([
            Cell(label(key)), Cell(yn(key, "soft")), Cell(yn(key, "contextual")),
            Cell(each(lambda s, w: f"{ws[s]:.1f}")),
            Cell(each(lambda s, w: f"{sum(v < ws[s] for v in w)} of {len(w)}")),
            Cell(each(lambda s, w: f"{min(w):.1f}")),
            Cell("—" if control else each(lambda s, w: f"{sum(g < 0 for g in gaps[s])} of {len(w)}")),
            Cell("—" if control else each(lambda s, w: f"{min(gaps[s]):+.1f}"))])
    if not rows:
        return None
    seeds = " / ".join(str(s) for s in sorted(ws))
    caption = (f"Never below the warm start after the first 100 attempts? Per seed ({seeds}): "
               "the trailing windows (SR over the latest 15 bins, fewer before bin 15) that end after "
               f"the first {WINDOWS_AFTER} attempts. WS: the warm start's greedy success on the held-out bins (the "
               "control's Greedy held-out figure of Table II); below WS: windows under it, and the lowest window. "
               "The control's own row shows how much of that the bins decide: the warm start acting on the same "
               "bins without training. Below control: windows under the control's window on the same bins and "
               "seed; lowest − control: the variant's window minus the control's where that is lowest, in "
               "percentage points (positive: never below the control).")
    header = ["Method", "S", "C", "WS (%)", "Below WS", "Lowest (%)", "Below control", "Lowest − control (pp)"]
    return Table("table2_windows", "Table II: trailing windows against the warm start", header, rows, caption,
                 "lcc" + "r" * (len(header) - 3))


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
