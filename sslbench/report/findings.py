"""The paper's findings, each judged by a paired, seed-blocked test on this data.

A finding is ``reproduced`` (significant at alpha 0.05 in the paper's direction), ``contradicted`` (significant
the other way), ``inconclusive`` (neither) or ``not checked`` (the grid lacks the cells). Each carries its test,
p-value, a 95% CI of the effect and the seeds a paired t-test would need for 80% power at the observed spread.

Offline (Table I, eval MSE at the final epoch, compared on the log scale so an effect is a ratio):

1. The best SSL variant beats ON at the SSL train size: every SSL cell against ON, Holm-adjusted; reproduced
   when some cell is significantly lower after the adjustment. Contradicted when even the best SSL cell (by
   mean, a choice that favours SSL) is significantly worse than ON.
2. With Full pseudo-labels tau_lb 0.5 gives a higher error than tau_lb 0.7/0.9: per seed, the mean log ratio of
   each 0.5 cell over the 0.7/0.9 cells with the same variant, S and C; a one-sample t-test over seeds.
3. Soft + contextual gives the best Full-column result: the best S+C cell (by mean) against every other Full
   cell of its train size. Reproduced when it is significantly lower than each (an intersection-union test:
   p = the largest p, no adjustment needed); contradicted when some other cell is significantly lower
   (Holm-adjusted).

Online (Table II): the paper's ordering ON < FixMatch < FlexMatch < FlexMatch + soft + contextual, per metric
(SR, BCR): each neighbour pair paired by seed; reproduced when all three steps are significant upwards
(intersection-union), contradicted when one is significantly downwards (Holm over the three).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
import pandas as pd

from sslbench.report import stats
from sslbench.report.compare import Comparison, adjust, signed
from sslbench.report.metrics import METRICS, Metric
from sslbench.report.runs import CellKey
from sslbench.report.tables import Labeller, topk_label, yn

STATUSES = ("reproduced", "contradicted", "inconclusive", "not checked")


@dataclass
class Finding:
    number: int | str
    claim: str
    status: str  # one of STATUSES
    detail: str
    test: str = ""
    p: float | None = None
    ci: str = ""
    seeds_needed: int | None = None
    seeds_needed_note: str = ""

    def as_dict(self) -> dict:
        return {"number": self.number, "claim": self.claim, "status": self.status, "detail": self.detail,
                "test": self.test, "p": self.p, "ci": self.ci, "seeds_needed": self.seeds_needed,
                "seeds_needed_note": self.seeds_needed_note}

    def sentence(self) -> str:
        """The detail, the test, p, CI and power in one line of text."""
        parts = [self.detail]
        if self.test:
            parts.append(f"Test: {self.test}")
        if self.p is not None and math.isfinite(self.p):
            parts.append(f"p = {fmt_p(self.p)}")
        if self.ci:
            parts.append(f"95% CI {self.ci}")
        if self.test:
            parts.append(power_text(self.seeds_needed, self.seeds_needed_note))
        return "; ".join(p for p in parts if p)


def fmt_p(p: float) -> str:
    if not math.isfinite(p):
        return "n/a"
    return f"{p:.2g}" if p >= 1e-4 else "< 1e-4"


def power_text(n: int | None, note: str) -> str:
    if n is None:
        return f"seeds for 80% power: not estimable ({note or 'no observed effect'})"
    return f"seeds a paired test needs for 80% power at the observed spread: {n}" + (f" ({note})" if note else "")


def pct_ci(t: stats.Paired) -> str:
    """A log-ratio effect as a percent change with its CI: ``-37% [-60%, -2%]``."""
    e, lo, hi = signed(t.effect(), "%")
    return f"{e} [{lo}, {hi}]"


def diff_ci(t: stats.Paired, factor: float, unit: str) -> str:
    e, lo, hi = signed(t.effect(factor))
    return f"{e} [{lo}, {hi}] {unit}"


def _where(df: pd.DataFrame, pred) -> pd.DataFrame:
    return df[np.array([bool(pred(k)) for k in df["key"]], dtype=bool)] if len(df) else df


def describe(label: Labeller, k: CellKey, topk: bool = True) -> str:
    """A cell in words: ``FL L0.9, soft on, contextual on, top-k Full`` (``ON 500`` for ON)."""
    if k.method == "on":
        return label(k)
    words = [label(k), f"soft {'on' if k.soft else 'off'}", f"contextual {'on' if k.contextual else 'off'}"]
    if topk:
        words.append(f"top-k {topk_label(k.topk)}")
    return ", ".join(words)


def _mse(cells: pd.DataFrame) -> dict[CellKey, dict[int, float]]:
    return {row["key"]: row["mse_values"] for _, row in cells.iterrows() if row["mse_values"]}


def _ssl_size(cells: pd.DataFrame) -> int | None:
    sizes = [k.train_size for k in cells["key"] if k.method != "on" and k.train_size is not None]
    return int(pd.Series(sizes).mode().iloc[0]) if sizes else None


# -------------------------------------------------------------------------------------------- finding 1


def finding_best_ssl_beats_on(cells: pd.DataFrame) -> Finding:
    claim = "The best SSL variant beats ON at the SSL runs' train size (eval MSE)."
    label = Labeller(list(cells["key"]))
    vals = _mse(cells)
    size = _ssl_size(cells)
    on = next((k for k in vals if k.method == "on" and k.train_size == size), None)
    ssl = [k for k in vals if k.method != "on" and k.train_size == size]
    if on is None or not ssl:
        return Finding(1, claim, "not checked", f"needs ON and SSL results at one train size (ON: {on is not None}, "
                       f"SSL cells: {len(ssl)})")
    comps = [Comparison("vs ON", k, on, stats.paired_test(vals[k], vals[on], log=True)) for k in ssl]
    adjust(comps)
    tested = [c for c in comps if c.test is not None]
    if not tested:
        return Finding(1, claim, "not checked", "no SSL cell shares two seeds with ON")
    m = len(tested)
    mean = {k: float(np.mean([math.log(v) for v in vals[k].values()])) for k in ssl}
    best = min((c for c in tested), key=lambda c: mean[c.a])
    wins = sorted((c for c in tested if c.significant() and c.test.diff < 0), key=lambda c: (mean[c.a], c.p_holm))
    test = (f"paired t-test on log eval MSE (seed-blocked) of each of the {m} SSL cells against "
            f"{label(on)}, Holm-adjusted")
    if wins:
        c = wins[0]
        status, shown, p = "reproduced", c, c.p_holm
        detail = (f"{len(wins)} of {m} SSL cells are significantly lower than {label(on)}; the best of them: "
                  f"{describe(label, c.a)}, geometric mean {pct_ci_words(c.test)} against ON")
    elif best.test.diff > 0 and best.test.p < stats.ALPHA:
        status, shown, p = "contradicted", best, best.test.p
        test += "; the best SSL cell by mean alone (unadjusted: picking it favours SSL)"
        detail = f"even the best SSL cell by mean, {describe(label, best.a)}, is significantly higher than {label(on)}"
    else:
        status, shown, p = "inconclusive", best, best.p_holm
        detail = (f"no SSL cell differs significantly from {label(on)} after the adjustment; the best by mean, "
                  f"{describe(label, best.a)}: {pct_ci_words(best.test)} (unadjusted p = {fmt_p(best.test.p)})")
    alpha = stats.ALPHA / m if status != "contradicted" else stats.ALPHA
    return Finding(1, claim, status, detail, test, p, pct_ci(shown.test) + " (SSL vs ON, geometric mean)",
                   stats.seeds_for_power(shown.test.dz, alpha=alpha),
                   f"alpha {alpha:.2g}" + (f" = 0.05/{m}, Holm's first step" if status != "contradicted" else ""))


def pct_ci_words(t: stats.Paired) -> str:
    e, lo, hi = signed(t.effect(), "%")
    return f"{e} (95% CI {lo} to {hi}, n = {t.n} seeds)"


# -------------------------------------------------------------------------------------------- finding 2


def finding_lower_bound(cells: pd.DataFrame) -> Finding:
    claim = ("With Full pseudo-labels, tau_lb 0.5 gives a higher eval MSE (diverges) than tau_lb 0.7 and 0.9, "
             "which stay stable.")
    full = _where(cells[cells["n_runs"] > 0], lambda k: k.method in ("flexmatch", "freematch") and k.topk is None)
    low = _where(full, lambda k: k.tau_lb == 0.5)
    high = _where(full, lambda k: k.tau_lb in (0.7, 0.9))
    if low.empty or high.empty:
        return Finding(2, claim, "not checked",
                       f"needs Full-column FlexMatch/FreeMatch cells with tau_lb 0.5 ({len(low)}) and 0.7/0.9 ({len(high)})")
    vals = _mse(full)
    group = lambda k: (k.method, k.tau, k.soft, k.contextual, k.train_size)  # noqa: E731
    per_seed: dict[int, list[float]] = {}
    pairs = 0
    for k in low["key"]:
        ref = [h for h in high["key"] if group(h) == group(k) and h in vals]
        if k not in vals or not ref:
            continue
        pairs += 1
        for seed, v in vals[k].items():
            others = [math.log(vals[h][seed]) for h in ref if seed in vals[h] and vals[h][seed] > 0]
            if others and v > 0:
                per_seed.setdefault(seed, []).append(math.log(v) - float(np.mean(others)))
    d = {s: float(np.mean(v)) for s, v in per_seed.items()}
    diverged_low = int(low["n_diverged"].sum())
    diverged_high = int(high["n_diverged"].sum())
    counts = (f"diverged runs: {diverged_low} of {int(low['n_runs'].sum())} at tau_lb 0.5, {diverged_high} of "
              f"{int(high['n_runs'].sum())} at 0.7/0.9")
    t = stats.one_sample_test(list(d.values()))
    test = (f"one-sample t-test over {len(d)} seeds of the mean log ratio (tau_lb 0.5 over the 0.7/0.9 cells with the "
            f"same variant, S and C; {pairs} such groups)")
    if t is None:
        return Finding(2, claim, "not checked", f"fewer than two seeds with tau_lb 0.5 and 0.7/0.9 values; {counts}")
    if t.p < stats.ALPHA:
        status = "reproduced" if t.diff > 0 else "contradicted"
    else:
        status = "inconclusive"
    detail = f"tau_lb 0.5 against 0.7/0.9: geometric mean {pct_ci_words(t)}; {counts}"
    return Finding(2, claim, status, detail, test, t.p, pct_ci(t) + " (0.5 vs 0.7/0.9)",
                   stats.seeds_for_power(t.dz), "alpha 0.05")


# -------------------------------------------------------------------------------------------- finding 3


def finding_soft_contextual_best(cells: pd.DataFrame) -> Finding:
    claim = "Contextual curriculum with soft weighting gives the best Full-column result (at the SSL train size)."
    label = Labeller(list(cells["key"]))
    vals = _mse(cells)
    size = _ssl_size(cells)
    full = [k for k in vals if k.train_size == size and (k.method == "on" or k.topk is None)]
    sc = [k for k in full if k.method != "on" and k.soft and k.contextual]
    other = [k for k in full if not (k.method != "on" and k.soft and k.contextual)]
    if not sc or not other:
        return Finding(3, claim, "not checked",
                       f"needs Full-column cells with soft + contextual ({len(sc)}) and without ({len(other)})")
    mean = {k: float(np.mean([math.log(v) for v in vals[k].values()])) for k in full}
    best = min(sc, key=lambda k: mean[k])
    comps = [Comparison("S+C best vs other", best, k, stats.paired_test(vals[best], vals[k], log=True)) for k in other]
    tested = adjust([c for c in comps if c.test is not None])
    if not tested:
        return Finding(3, claim, "not checked", "the best soft + contextual cell shares two seeds with no other cell")
    closest = min(tested, key=lambda c: mean[c.b])  # the strongest competitor by mean
    losses = sorted((c for c in tested if c.significant() and c.test.diff > 0), key=lambda c: c.p_holm)
    iut_p = max(c.test.p for c in tested)
    all_lower = all(c.test.diff < 0 for c in tested)
    test = (f"paired t-tests on log eval MSE of {describe(label, best, False)} (best soft + contextual by mean) "
            f"against each of the {len(tested)} other Full cells")
    if all_lower and iut_p < stats.ALPHA:
        status, shown, p = "reproduced", closest, iut_p
        test += " (intersection-union: p is the largest)"
        detail = (f"{describe(label, best, False)} is significantly lower than every other Full cell; against the "
                  f"closest, {describe(label, closest.b, False)}: {pct_ci_words(closest.test)}")
    elif losses:
        status, shown, p = "contradicted", losses[0], losses[0].p_holm
        test += ", Holm-adjusted"
        detail = (f"{len(losses)} other Full cell(s) are significantly lower; the strongest: "
                  f"{describe(label, losses[0].b, False)}: S+C {pct_ci_words(losses[0].test)} against it")
    else:
        status, shown, p = "inconclusive", closest, iut_p
        test += " (intersection-union: p is the largest)"
        detail = (f"against the closest competitor by mean, {describe(label, closest.b, False)}: "
                  f"{pct_ci_words(closest.test)} (p = {fmt_p(closest.test.p)}); no other cell is significantly lower")
    return Finding(3, claim, status, detail, test, p, pct_ci(shown.test) + " (S+C vs the compared cell)",
                   stats.seeds_for_power(shown.test.dz), "alpha 0.05, against " + describe(label, shown.b, False))


def findings(cells: pd.DataFrame) -> list[Finding]:
    offline = cells[cells["n_runs"] > 0] if "n_runs" in cells else cells
    return [finding_best_ssl_beats_on(offline), finding_lower_bound(offline), finding_soft_contextual_best(offline)]


# ------------------------------------------------------------------------------------------------ online


def _paper_chain(keys: list[CellKey]) -> list[tuple[str, CellKey]] | None:
    """ON, FixMatch, FlexMatch (hard, global), FlexMatch + soft + contextual: the paper's Table II variants."""
    def pick(pred, prefer):
        found = [k for k in keys if pred(k)]
        if not found:
            return None
        return next((k for k in found if prefer(k)), sorted(found)[0])

    paper = lambda k: (k.tau in (0.95, None)) and k.tau_lb in (0.9, None) and k.topk is None  # noqa: E731
    chain = [
        ("ON", pick(lambda k: k.method == "on", paper)),
        ("FixMatch", pick(lambda k: k.method == "fixmatch", paper)),
        ("FlexMatch", pick(lambda k: k.method == "flexmatch" and not k.soft and not k.contextual, paper)),
        ("FlexMatch + soft + contextual", pick(lambda k: k.method == "flexmatch" and k.soft and k.contextual, paper)),
    ]
    return chain if all(k is not None for _, k in chain) else None


def finding_online_order(online: pd.DataFrame, metric: Metric, column: str, number: str) -> Finding:
    claim = f"Online {metric.label}: ON < FixMatch < FlexMatch < FlexMatch + soft + contextual (paper Table II)."
    vals = {row["key"]: row[column] for _, row in online.iterrows() if row[column]}
    chain = _paper_chain(list(vals))
    if chain is None:
        return Finding(number, claim, "not checked", "needs online runs of ON, FixMatch, FlexMatch and FlexMatch + "
                       f"soft + contextual ({len(vals)} variants with a value)")
    comps = [Comparison("order", b, a, stats.paired_test(vals[b], vals[a], metric.log))
             for (_, a), (_, b) in zip(chain, chain[1:])]
    names = [n for n, _ in chain]
    adjust(comps)
    test = f"paired t-tests (by seed) of each step of the order on {metric.label}"
    if any(c.test is None for c in comps):
        return Finding(number, claim, "not checked", "a step of the order has fewer than two common seeds", test)
    steps = "; ".join(f"{names[i + 1]} vs {names[i]}: {diff_ci(c.test, metric.factor, 'pp')} (p = {fmt_p(c.test.p)})"
                      for i, c in enumerate(comps))
    weakest = max(comps, key=lambda c: c.test.p if c.test.diff > 0 else math.inf)
    down = sorted((c for c in comps if c.significant() and c.test.diff < 0), key=lambda c: c.p_holm)
    iut_p = max(c.test.p for c in comps)
    if all(c.test.diff > 0 for c in comps) and iut_p < stats.ALPHA:
        status, shown, p = "reproduced", weakest, iut_p
        test += " (intersection-union: p is the largest)"
    elif down:
        status, shown, p = "contradicted", down[0], down[0].p_holm
        test += ", Holm-adjusted over the three steps"
    else:
        status, shown, p = "inconclusive", weakest, iut_p
        test += " (intersection-union: p is the largest)"
    i = comps.index(shown)
    return Finding(number, claim, status, steps, test, p,
                   f"{diff_ci(shown.test, metric.factor, 'pp')} ({names[i + 1]} vs {names[i]})",
                   stats.seeds_for_power(shown.test.dz), f"alpha 0.05, {names[i + 1]} vs {names[i]}")


def finding_online_learning(online: pd.DataFrame, metric: Metric, column: str, number: str, claim: str) -> Finding:
    """ON against the control (the warm start acting without training on the same bins), paired by seed."""
    vals = {row["key"]: row[column] for _, row in online.iterrows() if row[column]}
    on = next((k for k in vals if k.method == "on"), None)
    control = next((k for k in vals if k.method == "control"), None)
    if on is None or control is None:
        return Finding(number, claim, "not checked", "needs ON runs and control runs (train_steps_per_attempt: 0) "
                       "with this figure")
    t = stats.paired_test(vals[on], vals[control], metric.log)
    test = f"paired t-test (by seed) of ON against the control on {metric.label}"
    if t is None:
        return Finding(number, claim, "not checked", "ON and the control have fewer than two common seeds", test)
    if t.p < stats.ALPHA:
        status = "reproduced" if t.diff > 0 else "contradicted"
    else:
        status = "inconclusive"
    detail = (f"ON {100 * t.mean_a:.1f}% against the warm start's {100 * t.mean_b:.1f}% "
              f"({diff_ci(t, metric.factor, 'pp')}, n = {t.n} seeds)")
    return Finding(number, claim, status, detail, test, t.p, diff_ci(t, metric.factor, "pp"),
                   stats.seeds_for_power(t.dz), "alpha 0.05, ON vs the control")


def online_findings(online: pd.DataFrame) -> list[Finding]:
    """The paper's order of the variants (SR, BCR); with control runs in the grid also whether ON learned:
    its windows above the warm start's on the same bins, and (where the runs measured it) its final policy
    above the warm start on held-out bins."""
    out = [finding_online_order(online, METRICS["success_rate"], "sr_values", "T2-SR"),
           finding_online_order(online, METRICS["bin_completion_rate"], "bcr_values", "T2-BCR")]
    if not any(k.method == "control" for k in online["key"]):
        return out
    out.append(finding_online_learning(
        online, METRICS["success_rate"], "sr_values", "T2-learn",
        "Online learning improves on the pretrained policy: ON's SR over the latest 15 bins is above the warm "
        "start's on the same bins (paper Table II: ON 82.5% from a 64% pretrained policy)."))
    if int(online["n_sim"].max()) > 0:
        out.append(finding_online_learning(
            online, METRICS["sim_success_rate"], "sim_values", "T2-final",
            "ON's final policy grasps better than the warm start: greedy success on held-out bins above the "
            "warm start's."))
    return out


# ------------------------------------------------------------------------------------------------ render

MARK = {"reproduced": "✅ reproduced", "contradicted": "❌ contradicted", "inconclusive": "➖ inconclusive",
        "not checked": "➖ not checked"}


def findings_markdown(fs: list[Finding], title: str = "The paper's findings on this data") -> str:
    lines = [f"### {title}", "",
             "Each finding is judged by a test at alpha 0.05: reproduced (significant in the paper's direction), "
             "contradicted (significant the other way) or inconclusive.", ""]
    for f in fs:
        lines.append(f"{f.number}. **{MARK[f.status]}**: {f.claim} {f.sentence()}.")
    return "\n".join(lines) + "\n"


def findings_latex(fs: list[Finding], title: str = "The paper's findings on this data") -> str:
    from sslbench.report.render import tex_escape  # noqa: PLC0415

    items = [rf"\item[{tex_escape(str(f.number))}.] \textbf{{{tex_escape(f.status)}}}: {tex_escape(f.claim)} "
             rf"{tex_escape(f.sentence())}." for f in fs]
    return "\n".join([rf"\subsection*{{{tex_escape(title)}}}", r"\begin{itemize}", *items, r"\end{itemize}", ""])


__all__ = ["Finding", "findings", "online_findings", "findings_markdown", "findings_latex", "yn"]
