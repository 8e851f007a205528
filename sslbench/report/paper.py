"""The paper's published Table I beside the measured one: matching, rank correlation, the three findings."""

from __future__ import annotations

import io
import math
from dataclasses import dataclass
from importlib import resources

import numpy as np
import pandas as pd

from sslbench.report.render import Cell, Table, mean_std_text
from sslbench.report.runs import CellKey, sort_key
from sslbench.report.tables import Labeller, topk_label, yn

DIVERGE_FACTOR = 10.0  # a tau_lb 0.5 cell "diverges" when a seed diverged or its mean is this far above 0.7/0.9


def _read_data(name: str) -> pd.DataFrame:
    text = resources.files("sslbench").joinpath("data", name).read_text(encoding="utf-8")
    return pd.read_csv(io.StringIO(text), comment="#")


def _opt_float(x) -> float | None:
    return None if pd.isna(x) else round(float(x), 6)


def paper_table1() -> pd.DataFrame:
    """The package's copy of the paper's Table I, with a CellKey per row (train size 500 / 3000 as published)."""
    df = _read_data("paper_table1_eval_mse.csv")
    keys = []
    for _, r in df.iterrows():
        method = r["method"]
        topk = None if pd.isna(r["topk"]) or str(r["topk"]) == "full" else int(r["topk"])
        if method == "on":
            keys.append(CellKey("on", None, None, False, False, None, int(r["train_size"])))
            continue
        keys.append(CellKey(method, None if method == "freematch" else _opt_float(r["tau"]),
                            None if method == "fixmatch" else _opt_float(r["tau_lb"]),
                            r["soft_weighting"] == "yes", r["contextual"] == "yes", topk, int(r["train_size"])))
    df["key"] = keys
    return df


def paper_table2() -> pd.DataFrame:
    df = _read_data("paper_table2_robot.csv")
    df["key"] = [
        CellKey(r["method"], None if r["method"] in ("on",) else _opt_float(r["tau"]),
                None if r["method"] in ("on", "fixmatch") else _opt_float(r["tau_lb"]),
                r["soft_weighting"] == "yes", r["contextual"] == "yes", None, None)
        for _, r in df.iterrows()
    ]
    return df


def _without_size(k: CellKey) -> CellKey:
    return CellKey(k.method, k.tau, k.tau_lb, k.soft, k.contextual, k.topk, None)


def on_sizes(cells: pd.DataFrame) -> tuple[int | None, int | None]:
    """The measured ON train sizes that stand for the paper's ON 500 and ON 3000.

    ON 500 is the ON run with the SSL runs' train size (the paper's SSL runs use 500), else the smallest;
    ON 3000 is the largest ON size above it.
    """
    on = sorted({k.train_size for k in cells["key"] if k.method == "on" and k.train_size is not None})
    if not on:
        return None, None
    ssl = [k.train_size for k in cells["key"] if k.method != "on" and k.train_size is not None]
    common = pd.Series(ssl).mode().iloc[0] if ssl else None
    small = int(common) if common in on else on[0]
    large = on[-1] if on[-1] > small else None
    return small, large


def match(cells: pd.DataFrame) -> pd.DataFrame:
    """Measured cells next to the paper's, one row per paper cell that the measured grid has."""
    paper = paper_table1()
    small, large = on_sizes(cells)
    measured = {}
    for _, row in cells.iterrows():
        k = row["key"]
        if k.method == "on":
            if k.train_size == small:
                measured[CellKey("on", None, None, False, False, None, 500)] = row
            elif k.train_size == large:
                measured[CellKey("on", None, None, False, False, None, 3000)] = row
        else:
            measured.setdefault(_without_size(k), row)  # the first (paper order) train size of this variant
    label = Labeller(list(cells["key"]))
    out = []
    for _, p in paper.iterrows():
        k = p["key"]
        m = measured.get(k if k.method == "on" else _without_size(k))
        if m is None:
            continue
        out.append({
            "cell": label(m["key"]), "method": k.method, "tau": k.tau, "tau_lb": k.tau_lb, "soft": k.soft,
            "contextual": k.contextual, "topk": topk_label(k.topk),
            "paper_train_size": k.train_size, "measured_train_size": m["key"].train_size,
            "paper_mse_e3_mean": p["mse_e3_mean"], "paper_mse_e3_std": p["mse_e3_std"],
            "mse_e3_mean": m["mse_e3_mean"], "mse_e3_std": m["mse_e3_std"],
            "n_values": m["n_values"], "n_expected": m["n_expected"], "n_runs": m["n_runs"],
            "n_diverged": m["n_diverged"],
            "key": m["key"],
        })
    df = pd.DataFrame(out)
    if df.empty:
        return df
    ok = df["mse_e3_mean"].notna()
    df["paper_rank"] = df["paper_mse_e3_mean"].where(ok).rank(method="average")
    df["measured_rank"] = df["mse_e3_mean"].where(ok).rank(method="average")
    return df


def spearman(a, b) -> float | None:
    """Spearman's rank correlation (average ranks for ties); None with fewer than 3 pairs or a constant side."""
    df = pd.DataFrame({"a": list(a), "b": list(b)}).dropna()
    if len(df) < 3:
        return None
    ra, rb = df["a"].rank(method="average").to_numpy(), df["b"].rank(method="average").to_numpy()
    if ra.std() == 0 or rb.std() == 0:
        return None
    return float(np.corrcoef(ra, rb)[0, 1])


def comparison_table(matched: pd.DataFrame, rho: float | None) -> Table | None:
    if matched.empty:
        return None
    rows, breaks, prev = [], set(), None
    for i, (_, r) in enumerate(matched.sort_values("key", key=lambda s: s.map(sort_key)).iterrows()):
        k = r["key"]
        if prev is not None and k.method != prev:
            breaks.add(i)
        prev = k.method
        measured = Cell(mean_std_text(r["mse_e3_mean"], r["mse_e3_std"]) if r["n_values"] else "—")
        if r["n_values"] < r["n_expected"]:
            measured.n_note = f"n={r['n_values']}"
        if r["n_diverged"]:
            measured.diverged = f"{r['n_diverged']}/{r['n_runs']}"
        rank = "" if pd.isna(r["measured_rank"]) else f"{r['paper_rank']:g} / {r['measured_rank']:g}"
        rows.append([Cell(r["cell"]), Cell(yn(k, "soft")), Cell(yn(k, "contextual")), Cell(r["topk"]),
                     Cell(f"{r['paper_mse_e3_mean']:g} ± {r['paper_mse_e3_std']:g}"), measured, Cell(rank)])
    n = int(matched["mse_e3_mean"].notna().sum())
    rho_text = "n/a (fewer than 3 matched cells or no spread)" if rho is None else f"{rho:.2f}"
    caption = (f"The paper's Table I (x 1e-3, a physical setup) beside this grid's, cell by cell; ranks are ascending "
               f"MSE among the {n} matched cells with a value (1 = best). Spearman rank correlation: {rho_text}. "
               "The absolute values are not comparable across setups; the ranks are.")
    return Table("paper_comparison", "Side by side with the paper (Table I)",
                 ["Cell", "S", "C", "top-k", "Paper", "Measured", "Rank paper / measured"],
                 rows, caption, "lcccrrc", breaks, long=True)


# ---------------------------------------------------------------------------------------------- findings


@dataclass
class Finding:
    number: int
    claim: str
    status: str  # "reproduced" | "not reproduced" | "not checked"
    detail: str

    def as_dict(self) -> dict:
        return {"number": self.number, "claim": self.claim, "status": self.status, "detail": self.detail}


def _where(df: pd.DataFrame, pred) -> pd.DataFrame:
    """The rows whose cell key satisfies ``pred`` (an empty frame keeps its columns)."""
    return df[np.array([bool(pred(k)) for k in df["key"]], dtype=bool)]


def _valued(cells: pd.DataFrame) -> pd.DataFrame:
    return cells[cells["n_values"] > 0]


def _fmt(x: float) -> str:
    return mean_std_text(x, None)


def describe(label: Labeller, k: CellKey, topk: bool = True) -> str:
    """A cell in words: FL L0.9 S=Y C=Y top-k Full (ON 500 alone for ON)."""
    if k.method == "on":
        return label(k)
    return f"{label(k)} S={yn(k, 'soft')} C={yn(k, 'contextual')}" + (f" top-k {topk_label(k.topk)}" if topk else "")


def _gap(better: pd.Series, worse: pd.Series) -> str:
    """How far apart two cells are, and whether that is within the spread over seeds."""
    a, b = better["mse_e3_mean"], worse["mse_e3_mean"]
    pct = 100 * (b - a) / b if b else math.nan
    stds = [x for x in (better["mse_e3_std"], worse["mse_e3_std"]) if isinstance(x, float) and math.isfinite(x)]
    if not stds:
        noise = "single seeds: no spread to judge the gap against"
    elif abs(b - a) < max(stds):
        noise = "within one std over seeds"
    else:
        noise = "more than one std over seeds"
    shown = f"{pct:.1f}" if abs(pct) >= 0.1 or pct == 0 else f"{pct:.2g}"
    return f"{shown}% lower, {noise}"


def finding_best_ssl_beats_on(cells: pd.DataFrame) -> Finding:
    claim = "The best SSL variant beats ON trained on the smaller train size."
    label = Labeller(list(cells["key"]))
    v = _valued(cells)
    on = _where(v, lambda k: k.method == "on")
    ssl = _where(v, lambda k: k.method != "on")
    if on.empty or ssl.empty:
        return Finding(1, claim, "not checked", f"needs ON and SSL results (ON cells: {len(on)}, SSL cells: {len(ssl)})")
    on_row = on.loc[on["key"].map(lambda k: k.train_size or 0).idxmin()]
    best = ssl.loc[ssl["mse_e3_mean"].idxmin()]
    won = best["mse_e3_mean"] < on_row["mse_e3_mean"]
    gap = _gap(best, on_row) if won else _gap(on_row, best).replace("lower", "lower for ON")
    detail = (f"best SSL {describe(label, best['key'])}: {_fmt(best['mse_e3_mean'])} vs {label(on_row['key'])}: "
              f"{_fmt(on_row['mse_e3_mean'])} (x 1e-3; {gap})")
    return Finding(1, claim, "reproduced" if won else "not reproduced", detail)


def finding_lower_bound(cells: pd.DataFrame) -> Finding:
    claim = ("With full pseudo-labels, tau_lb 0.5 diverges while tau_lb 0.7 and 0.9 stay stable "
             f"(diverged: a seed with status 'diverged' or a mean over {DIVERGE_FACTOR:g}x the worst stable 0.7/0.9 cell).")
    full = _where(cells, lambda k: k.method in ("flexmatch", "freematch") and k.topk is None)
    low = _where(full, lambda k: k.tau_lb == 0.5)
    high = _where(full, lambda k: k.tau_lb in (0.7, 0.9))
    low, high = low[low["n_runs"] > 0], high[high["n_runs"] > 0]
    if low.empty or high.empty:
        return Finding(2, claim, "not checked",
                       f"needs Full-column FlexMatch/FreeMatch cells with tau_lb 0.5 ({len(low)}) and 0.7/0.9 ({len(high)})")
    stable = high[(high["n_diverged"] == 0) & (high["n_failed"] == 0) & (high["n_values"] > 0)]
    ref = stable["mse_e3_mean"].max() if not stable.empty else math.nan
    far = low["mse_e3_mean"] > DIVERGE_FACTOR * ref if math.isfinite(ref) else low["mse_e3_mean"].isna()
    diverged = (low["n_diverged"] > 0) | far.fillna(False) | (low["n_values"] == 0)
    n_div, n_stable = int(diverged.sum()), len(stable)
    low_mean = low["mse_e3_mean"].median()
    detail = (f"tau_lb 0.5: {n_div} of {len(low)} cells diverged ({int((low['n_diverged'] > 0).sum())} with a diverged "
              f"seed; median mean {_fmt(low_mean) if math.isfinite(low_mean) else 'n/a'}); tau_lb 0.7/0.9: "
              f"{n_stable} of {len(high)} cells stable (worst mean {_fmt(ref) if math.isfinite(ref) else 'n/a'}), x 1e-3")
    ok = n_div == len(low) and n_stable == len(high)
    if not ok:  # name the cells that go against the claim
        label = Labeller(list(cells["key"]))
        calm = [describe(label, k, False) for k, d in zip(low["key"], diverged) if not d]
        unstable = [describe(label, k, False) for k in high["key"] if k not in set(stable["key"])]
        if calm:
            detail += f"; did not diverge: {', '.join(calm[:4])}{' ...' if len(calm) > 4 else ''}"
        if unstable:
            detail += f"; not stable: {', '.join(unstable[:4])}{' ...' if len(unstable) > 4 else ''}"
    return Finding(2, claim, "reproduced" if ok else "not reproduced", detail)


def finding_soft_contextual_best(cells: pd.DataFrame) -> Finding:
    claim = "Contextual curriculum with soft weighting gives the best Full-column result."
    label = Labeller(list(cells["key"]))
    v = _valued(cells)
    full = _where(v, lambda k: k.topk is None)
    sc = _where(full, lambda k: k.soft and k.contextual)
    other = _where(full, lambda k: not (k.soft and k.contextual))
    if sc.empty or other.empty:
        return Finding(3, claim, "not checked",
                       f"needs Full-column cells with soft+contextual ({len(sc)}) and without ({len(other)})")
    b_sc, b_o = sc.loc[sc["mse_e3_mean"].idxmin()], other.loc[other["mse_e3_mean"].idxmin()]
    won = b_sc["mse_e3_mean"] <= b_o["mse_e3_mean"]
    detail = (f"best soft + contextual: {describe(label, b_sc['key'], False)} {_fmt(b_sc['mse_e3_mean'])}; best other: "
              f"{describe(label, b_o['key'], False)} {_fmt(b_o['mse_e3_mean'])} (x 1e-3; "
              f"{_gap(b_sc, b_o) if won else _gap(b_o, b_sc).replace('lower', 'lower for the other')})")
    return Finding(3, claim, "reproduced" if won else "not reproduced", detail)


def findings(cells: pd.DataFrame) -> list[Finding]:
    offline = cells[cells["n_runs"] > 0] if "n_runs" in cells else cells
    return [finding_best_ssl_beats_on(offline), finding_lower_bound(offline), finding_soft_contextual_best(offline)]


def findings_markdown(fs: list[Finding]) -> str:
    mark = {"reproduced": "✅ reproduced", "not reproduced": "❌ not reproduced", "not checked": "➖ not checked"}
    lines = ["### The paper's findings on this data", ""]
    for f in fs:
        lines.append(f"{f.number}. **{mark[f.status]}**: {f.claim} {f.detail}.")
    return "\n".join(lines) + "\n"


def findings_latex(fs: list[Finding]) -> str:
    from sslbench.report.render import tex_escape  # noqa: PLC0415

    items = [rf"\item \textbf{{{tex_escape(f.status)}}}: {tex_escape(f.claim)} {tex_escape(f.detail)}." for f in fs]
    return "\n".join([r"\subsection*{The paper's findings on this data}", r"\begin{enumerate}", *items,
                      r"\end{enumerate}", ""])
