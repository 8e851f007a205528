"""Paired, seed-blocked comparisons of cells: every cell against ON at the same train size, each axis level
against its neighbour, the best cell of a column against the next; Holm-adjusted within each family.

Runs of one seed share their initialisation and data order across configurations, so two cells are compared
on the seeds both have (a paired t-test, ``stats.paired_test``); an MSE-like metric on the log scale.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import pandas as pd

from sslbench.report import stats
from sslbench.report.metrics import Metric
from sslbench.report.render import Cell, Table
from sslbench.report.runs import METHOD_ORDER, CellKey, Run

#: the axes whose neighbouring levels are compared, and the order of their levels (paper order)
AXES = ("method", "tau_lb", "soft", "contextual", "topk")
AXIS_WORDS = {"method": "variant", "tau": "tau", "tau_lb": "tau_lb", "soft": "soft weighting",
              "contextual": "contextual curriculum", "topk": "top-k", "train_size": "train size"}


def level_order(axis: str, v) -> tuple:
    if axis == "method":
        return (METHOD_ORDER.index(v) if v in METHOD_ORDER else len(METHOD_ORDER), str(v))
    if axis == "tau_lb":
        return (0, -(v if v is not None else -1.0))
    if axis == "topk":
        return (v is None, v or 0)
    return (0, v)


def level_text(axis: str, v) -> str:
    from sslbench.report.runs import METHOD_NAME  # noqa: PLC0415

    if axis == "method":
        return METHOD_NAME.get(v, str(v))
    if axis in ("soft", "contextual"):
        return f"{AXIS_WORDS[axis]} {'on' if v else 'off'}"
    if axis == "topk":
        return "top-k Full" if v is None else f"top-{v}"
    if axis == "tau_lb":
        return f"tau_lb {v:g}"
    return f"{axis} {v}"


@dataclass
class Comparison:
    family: str  # "vs ON", "tau_lb", ..., "best vs next"
    a: CellKey
    b: CellKey
    test: stats.Paired | None
    p_holm: float = math.nan

    def significant(self) -> bool:
        return self.test is not None and math.isfinite(self.p_holm) and self.p_holm < stats.ALPHA

    def verdict(self, metric: Metric) -> str:
        """"better" / "worse" (a against b, in the metric's direction), "differs" without one, "" when not
        significant."""
        if not self.significant():
            return ""
        if metric.sign() == 0:
            return "differs"
        return "better" if self.test.diff * metric.sign() > 0 else "worse"


def adjust(comps: list[Comparison]) -> list[Comparison]:
    adj = stats.holm([c.test.p if c.test is not None else math.nan for c in comps])
    for c, p in zip(comps, adj):
        c.p_holm = p
    return comps


def _values(cells: pd.DataFrame, column: str = "values") -> dict[CellKey, dict[int, float]]:
    return {row["key"]: row[column] for _, row in cells.iterrows() if row[column]}


def vs_on(cells: pd.DataFrame, metric: Metric, column: str = "values") -> list[Comparison]:
    """Every non-ON cell against the ON cell of its train size; one Holm family."""
    vals = _values(cells, column)
    on = {k.train_size: k for k in vals if k.method == "on"}
    comps = [Comparison("vs ON", k, on[k.train_size], stats.paired_test(v, vals[on[k.train_size]], metric.log))
             for k, v in vals.items() if k.method != "on" and k.train_size in on]
    return adjust(comps)


def _without(key: CellKey, axis: str) -> tuple:
    drop = {axis, "tau"} if axis == "method" else {axis}  # FlexMatch has tau, FreeMatch none: compare them anyway
    return tuple(getattr(key, f) for f in ("method", "tau", "tau_lb", "soft", "contextual", "topk", "train_size")
                 if f not in drop)


def neighbours(cells: pd.DataFrame, metric: Metric, axes=AXES, column: str = "values") -> dict[str, list[Comparison]]:
    """Per axis: each level against the next level with every other setting equal; one Holm family per axis."""
    vals = _values(cells, column)
    ssl = [k for k in vals if k.method != "on"]
    out = {}
    for axis in axes:
        groups: dict[tuple, list[CellKey]] = {}
        for k in ssl:
            groups.setdefault(_without(k, axis), []).append(k)
        comps = []
        for keys in groups.values():
            keys = sorted(keys, key=lambda k: level_order(axis, getattr(k, axis)))
            for a, b in zip(keys, keys[1:]):
                if getattr(a, axis) != getattr(b, axis):
                    comps.append(Comparison(axis, b, a, stats.paired_test(vals[b], vals[a], metric.log)))
        if comps:
            out[axis] = adjust(comps)
    return out


def best_vs_next(cells: pd.DataFrame, metric: Metric, columns: list, column_of) -> dict:
    """Per column (``column_of(key)``): the best cell by mean and the paired test against the next best.

    Returns column -> Comparison (best as ``a``); Holm across the columns. No direction: no best.
    """
    if metric.sign() == 0:
        return {}
    vals = _values(cells, column="values")
    means = {row["key"]: row["value_mean"] for _, row in cells.iterrows() if row["n_values"] > 0}
    comps = {}
    for col in columns:
        keys = [k for k in means if column_of(k) == col]
        if len(keys) < 2:
            continue
        keys.sort(key=lambda k: -metric.sign() * means[k])
        best, nxt = keys[0], keys[1]
        comps[col] = Comparison("best vs next", best, nxt, stats.paired_test(vals[best], vals[nxt], metric.log))
    adjust(list(comps.values()))
    return comps


# ------------------------------------------------------------------------------------------ degenerate


def identical_classes(cells: pd.DataFrame, runs: list[Run]) -> dict[CellKey, str]:
    """Cells whose runs are bitwise identical to another cell's, seed by seed (final result and every epoch's
    eval MSE): cell -> a class letter (A, B, ...), for cells in a class of two or more."""
    per_cell: dict[CellKey, dict[int, tuple]] = {}
    for r in runs:
        hist = tuple((m.get("epoch"), _hex(m.get("eval_mse"))) for m in r.metrics)
        per_cell.setdefault(r.key, {})[r.seed] = (r.status, _hex(r.result.get("eval_mse")),
                                                  _hex(r.result.get("eval_bce")), hist)
    classes: dict[tuple, list[CellKey]] = {}
    for k, sig in per_cell.items():
        if all(s[1] is None for s in sig.values()):
            continue  # no value: nothing to be identical
        classes.setdefault((k.train_size, tuple(sorted(sig.items()))), []).append(k)
    out, letter = {}, 0
    order = {k: i for i, k in enumerate(cells["key"])}
    for members in sorted((m for m in classes.values() if len(m) > 1), key=lambda m: min(order.get(k, 0) for k in m)):
        name = _letters(letter)
        letter += 1
        for k in members:
            out[k] = name
    return out


def _letters(i: int) -> str:
    s = ""
    i += 1
    while i:
        i, r = divmod(i - 1, 26)
        s = chr(65 + r) + s
    return s


def _hex(v) -> str | None:
    return float(v).hex() if isinstance(v, (int, float)) and not isinstance(v, bool) else None


def threshold_at_lb(runs: list[Run]) -> dict[CellKey, tuple[int, int]]:
    """Cells with runs whose adaptive threshold never rose above tau_lb (``threshold_above_lb_steps`` 0 in every
    epoch of metrics.jsonl; ``..._pixels`` when the steps are not recorded): cell -> (such runs, runs that
    record it). Runs without the keys (older runs; ON, FixMatch) are not counted."""
    out: dict[CellKey, list[int]] = {}
    for r in runs:
        fr = [m.get("threshold_above_lb_steps", m.get("threshold_above_lb_pixels")) for m in r.metrics]
        fr = [v for v in fr if isinstance(v, (int, float)) and not isinstance(v, bool)]
        if not fr:
            continue
        c = out.setdefault(r.key, [0, 0])
        c[1] += 1
        c[0] += all(v == 0 for v in fr)
    return {k: (a, n) for k, (a, n) in out.items() if a}


# ------------------------------------------------------------------------------------------------ table


def _fmt_p(p: float) -> str:
    if not math.isfinite(p):
        return "–"
    return f"{p:.2g}" if p >= 1e-4 else f"{p:.1e}"


def signed(vals, unit: str = "") -> tuple[str, ...]:
    """Signed numbers with one decimal, or two significant digits when the largest is below 0.1."""
    big = max((abs(v) for v in vals if math.isfinite(v)), default=0.0)
    d = 1 if big >= 0.1 or big == 0 else min(6, 1 - math.floor(math.log10(big)))
    return tuple(f"{v:+.{d}f}{unit}" if math.isfinite(v) else "–" for v in vals)


def effect_text(t: stats.Paired, metric: Metric) -> str:
    e, lo, hi = signed(t.effect(metric.factor), "%" if metric.log else "")
    return f"{e} [{lo}, {hi}]"


def comparison_rows(comps: list[Comparison], metric: Metric, describe) -> list[dict]:
    """One dict per comparison, for the CSV and the table."""
    out = []
    for c in comps:
        t = c.test
        row = {"family": c.family, "cell": describe(c.a), "against": describe(c.b), "n": 0 if t is None else t.n,
               "mean": math.nan, "mean_against": math.nan, "effect": math.nan, "effect_low": math.nan,
               "effect_high": math.nan, "effect_unit": "% (geometric mean)" if metric.log else metric.unit,
               "p": math.nan, "p_holm": c.p_holm, "verdict": c.verdict(metric), "seeds": ""}
        if t is not None:
            e, lo, hi = t.effect(metric.factor)
            row.update(mean=t.mean_a * metric.factor, mean_against=t.mean_b * metric.factor, effect=e, effect_low=lo,
                       effect_high=hi, p=t.p, seeds=" ".join(map(str, t.seeds)))
        out.append(row)
    return out


def comparisons_table(on: list[Comparison], near: dict[str, list[Comparison]], metric: Metric, describe,
                      name: str = "comparisons", title: str | None = None) -> tuple[Table | None, pd.DataFrame]:
    """Every cell against ON, and the significant neighbour comparisons (all of them in the CSV)."""
    allc = [*on, *(c for comps in near.values() for c in comps)]
    frame = pd.DataFrame(comparison_rows(allc, metric, describe))
    if frame.empty:
        return None, frame
    rows, breaks = [], set()
    shown = [*on, *(c for comps in near.values() for c in comps if c.significant())]
    prev = None
    for c in shown:
        if prev is not None and c.family != prev:
            breaks.add(len(rows))
        prev = c.family
        t = c.test
        fam = "vs ON" if c.family == "vs ON" else AXIS_WORDS.get(c.family, c.family)
        if t is None:
            rows.append([Cell(fam), Cell(describe(c.a)), Cell(describe(c.b)), Cell("0"), Cell("—"), Cell("–"),
                         Cell("–"), Cell("")])
            continue
        rows.append([Cell(fam), Cell(describe(c.a)), Cell(describe(c.b)), Cell(str(t.n)),
                     Cell(effect_text(t, metric)), Cell(_fmt_p(t.p)), Cell(_fmt_p(c.p_holm)),
                     Cell(c.verdict(metric), bold=c.significant())])
    counts = "; ".join(f"{AXIS_WORDS.get(a, a)}: {sum(c.significant() for c in comps)} of {len(comps)}"
                       for a, comps in near.items())
    what = ("ratio of geometric means (the cell over the one it is compared with) as a percent change"
            if metric.log else f"difference of means in {metric.unit or 'the metric units'}")
    caption = (f"Paired comparisons on {metric.title()} ({metric.better}): each cell against ON at its train size, "
               "and each axis level against the neighbouring level with every other setting equal, over the seeds "
               f"both cells have (paired t-test{' on log values' if metric.log else ''}, scipy.stats.ttest_rel; the "
               "exact sign test where every seed shows the same difference). "
               f"Effect: {what}, with its 95% CI. p (Holm): adjusted within each family (vs ON; one per axis). "
               f"Neighbour comparisons significant after adjustment, per axis: {counts or 'none compared'}; only "
               "those are listed here, all of them are in comparisons.csv.")
    return Table(name, title or f"Paired comparisons ({metric.label})",
                 ["Family", "Cell", "Against", "n", "Effect [95% CI]", "p", "p (Holm)", "Verdict"],
                 rows, caption, "lllrrrrl", breaks, long=True), frame
