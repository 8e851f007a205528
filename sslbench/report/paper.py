"""The paper's published Table I beside the measured one: matching and rank correlation.

The paper's findings, each judged by a test, are in ``sslbench.report.findings``."""

from __future__ import annotations

import io
from importlib import resources

import pandas as pd

from sslbench.report.render import Cell, Table, mean_std_text
from sslbench.report.runs import CellKey, sort_key
from sslbench.report.tables import Labeller, topk_label, yn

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
            "n_values": m["n_mse"], "n_expected": m["n_expected"], "n_runs": m["n_runs"],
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
    """Spearman's rank correlation (scipy.stats.spearmanr, average ranks for ties); None with fewer than 3
    pairs or a constant side."""
    from scipy import stats  # noqa: PLC0415

    df = pd.DataFrame({"a": list(a), "b": list(b)}, dtype=float).dropna()
    if len(df) < 3 or df["a"].nunique() < 2 or df["b"].nunique() < 2:
        return None
    return float(stats.spearmanr(df["a"], df["b"]).statistic)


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
    caption = (f"The paper's Table I (x 1e-3, a physical setup) beside this grid's (eval MSE at the final epoch), "
               "both as mean ± sample std over seeds, cell by cell; ranks are ascending "
               f"MSE among the {n} matched cells with a value (1 = best). Spearman rank correlation: {rho_text}. "
               "The absolute values are not comparable across setups; the ranks are.")
    return Table("paper_comparison", "Side by side with the paper (Table I)",
                 ["Cell", "S", "C", "top-k", "Paper", "Measured", "Rank paper / measured"],
                 rows, caption, "lcccrrc", breaks, long=True)
