"""Training curves (paper Fig. 3) and the rank stability of Table I across epochs.

Every curve is a mean over seeds with a 95% CI band (``stats.band``: t-interval below 5 seeds, bootstrap
from 5); a family (FlexMatch, FreeMatch) gets its own panel so lines do not overlap; labels are words.
Every figure is rendered with matplotlib's Agg backend into PNG and PDF bytes; the caller writes them.
"""

from __future__ import annotations

import io
import math
from collections import Counter

import numpy as np

from sslbench.report import stats
from sslbench.report.metrics import METRICS, Metric
from sslbench.report.runs import METHOD_NAME, CellKey, Run, sort_key
from sslbench.report.tables import Labeller, topk_label

METHOD_COLOR = {"flexmatch": "tab:blue", "freematch": "tab:orange", "fixmatch": "tab:green", "on": "0.35",
                "control": "black"}
ON_STYLES = [":", "-.", (0, (1, 3)), (0, (5, 2, 1, 2))]
FACTOR_WORDS = {"contextual": "contextual curriculum", "soft": "soft weighting"}


def epoch_values(runs: list[Run], metric: Metric) -> dict[CellKey, list[dict[int, float]]]:
    """Per cell, per seed: epoch -> display value of ``metric`` (from metrics.jsonl)."""
    per_key: dict[CellKey, list[dict[int, float]]] = {}
    key = metric.per_epoch or metric.name
    for r in runs:
        pts = {}
        for m in r.metrics:
            e, v = m.get("epoch"), m.get(key)
            if isinstance(e, (int, float)) and isinstance(v, (int, float)) and math.isfinite(v):
                pts[int(e)] = metric.factor * float(v)
        if pts:
            per_key.setdefault(r.key, []).append(pts)
    return per_key


def epoch_curves(runs: list[Run], metric: Metric | None = None) -> dict[CellKey, tuple]:
    """Per cell: epochs, mean, CI low, CI high (NaN for one seed), n seeds; epochs that every seed reached."""
    metric = metric or METRICS["eval_mse"]
    out = {}
    for key, series in epoch_values(runs, metric).items():
        epochs = sorted(set.intersection(*(set(s) for s in series)))
        if not epochs:
            continue
        stack = np.array([[s[e] for e in epochs] for s in series])
        mean, low, high = stats.band(stack)
        out[key] = (np.array(epochs), mean, low, high, len(series))
    return out


def _pick(values: list, preferred) -> object:
    if preferred in values:
        return preferred
    return Counter(values).most_common(1)[0][0] if values else None


def comparison_selection(keys: list[CellKey], factor: str) -> tuple[list[CellKey], str] | None:
    """The SSL cells that vary ``factor`` (``contextual`` or ``soft``) with everything else fixed.

    Fixed: top-k Full, tau_lb 0.9 and the other factor on (the paper's proposed setting) where the grid has
    them, else the grid's most common value; the SSL runs' most common train size.
    """
    other = "soft" if factor == "contextual" else "contextual"
    ssl = [k for k in keys if k.method in ("flexmatch", "freematch")]
    if not ssl:
        return None
    topk = _pick([k.topk for k in ssl], None)
    tau_lb = _pick([k.tau_lb for k in ssl if k.topk == topk], 0.9)
    size = _pick([k.train_size for k in ssl], None)
    pool = [k for k in ssl if k.topk == topk and k.tau_lb == tau_lb and k.train_size == size]
    other_value = _pick([getattr(k, other) for k in pool], True)
    chosen = sorted({k for k in pool if getattr(k, other) == other_value}, key=sort_key)
    if len({getattr(k, factor) for k in chosen}) < 2:
        return None
    what = (f"top-k {topk_label(topk)}, tau_lb {tau_lb:g}, {FACTOR_WORDS[other]} {'on' if other_value else 'off'}"
            if tau_lb is not None else f"top-k {topk_label(topk)}, {FACTOR_WORDS[other]} {'on' if other_value else 'off'}")
    return chosen, what


def _band(ax, x, mean, low, high, **kw):
    line, = ax.plot(x, mean, **kw)
    ok = np.isfinite(low) & np.isfinite(high)
    if ok.any():
        lo = np.where(ok, low, mean)
        if ax.get_yscale() == "log":
            lo = np.maximum(lo, np.min(mean[mean > 0]) * 1e-2 if np.any(mean > 0) else 1e-12)
        hi = np.where(ok, high, mean)
        ax.fill_between(x, lo, hi, color=line.get_color(), alpha=0.12, linewidth=0)
        for edge in (lo, hi):  # thin edges in the line's colour: overlapping bands stay apart
            ax.plot(x, edge, color=line.get_color(), linewidth=0.6, alpha=0.7, linestyle=line.get_linestyle())
    return line


def _log_if_wide(axes, arrays: list[np.ndarray]) -> None:
    vals = np.concatenate([a[np.isfinite(a) & (a > 0)] for a in arrays]) if arrays else np.array([])
    if vals.size and vals.max() / vals.min() > 20:
        for ax in axes:
            ax.set_yscale("log")


def _new_figure(panels: int = 1, width: float = 6.4):
    from matplotlib.figure import Figure  # noqa: PLC0415 - no pyplot: no global figure state, Agg renders

    fig = Figure(figsize=(width if panels == 1 else 4.6 * panels, 4.4), layout="constrained")
    axes = fig.subplots(1, panels, sharey=True, squeeze=False)[0]
    return fig, list(axes)


def _integer_epochs(ax) -> None:
    from matplotlib.ticker import MaxNLocator  # noqa: PLC0415

    ax.xaxis.set_major_locator(MaxNLocator(integer=True))


def mse_figure(curves: dict, factor: str, all_keys: list[CellKey], metric: Metric | None = None):
    """Fig. 3 center (factor='contextual') or right (factor='soft'): one panel per SSL family, each with the
    factor on and off and the ON baselines; None without data."""
    metric = metric or METRICS["eval_mse"]
    sel = comparison_selection(list(curves), factor)
    if sel is None:
        return None
    chosen, what = sel
    families = sorted({k.method for k in chosen}, key=lambda m: sort_key(next(k for k in chosen if k.method == m)))
    ons = sorted((k for k in curves if k.method == "on"), key=sort_key)
    fig, axes = _new_figure(len(families))
    _log_if_wide(axes, [curves[k][1] for k in [*chosen, *ons]])
    words = FACTOR_WORDS[factor]
    for ax, fam in zip(axes, families):
        for k in (k for k in chosen if k.method == fam):
            x, m, lo, hi, n = curves[k]
            on = getattr(k, factor)
            _band(ax, x, m, lo, hi, color="tab:blue" if on else "tab:red", linestyle="-" if on else "--",
                  linewidth=1.8, label=f"{words} {'on' if on else 'off'} (n={n})")
        for i, k in enumerate(ons):
            x, m, lo, hi, n = curves[k]
            _band(ax, x, m, lo, hi, color=METHOD_COLOR["on"], linestyle=ON_STYLES[i % len(ON_STYLES)], linewidth=1.4,
                  label=f"no SSL, {k.train_size} attempts (n={n})" if k.train_size else f"no SSL (n={n})")
        _integer_epochs(ax)
        ax.set_xlabel("epoch")
        ax.set_title(METHOD_NAME.get(fam, fam), fontsize=10)
        ax.grid(True, alpha=0.3, which="both")
        ax.legend(fontsize=8, title="mean and 95% CI over seeds", title_fontsize=8)
    axes[0].set_ylabel(metric.title())
    title = "Contextual curriculum on vs off" if factor == "contextual" else "Soft vs hard weighting"
    fig.suptitle(f"{title} ({what})", fontsize=10)
    return fig


def online_figure(curves: dict):
    """Fig. 3 left: trailing grasp success rate against grasp attempts, from the step the window is full."""
    if not curves:
        return None
    fig, (ax,) = _new_figure()
    styles = ["-", "--", "-.", ":"]
    windows = sorted({c[5] for c in curves.values()})
    variants = [k for k in sorted(curves, key=sort_key) if k.method != "control"]
    for i, k in enumerate(variants):
        x, m, lo, hi, n, _ = curves[k]
        _band(ax, x, m, lo, hi, color=METHOD_COLOR.get(k.method), linestyle=styles[i % len(styles)], linewidth=1.8,
              label=f"{variant_words(k)} (n={n})")
    for k in (k for k in curves if k.method == "control"):  # the same bins without learning, for reference
        x, m, lo, hi, n, _ = curves[k]
        _band(ax, x, m, lo, hi, color=METHOD_COLOR["control"], linestyle=":", linewidth=1.6,
              label=f"{variant_words(k)} (n={n})")
    ax.set_xlabel("grasp attempts (online steps)")
    ax.set_ylabel(f"trailing success rate over the latest {'/'.join(map(str, windows))} bins (%)")
    ax.set_title("Online learning: trailing grasp success rate (from a full window)", fontsize=10)
    ax.grid(True, alpha=0.3)
    ax.legend(fontsize=8, title="mean and 95% CI over seeds", title_fontsize=8)
    return fig


def variant_words(k: CellKey) -> str:
    """``FlexMatch (tau_lb 0.9), soft weighting on, contextual curriculum off`` ; ``no SSL`` for ON."""
    if k.method == "on":
        return "ON (no SSL)"
    if k.method == "control":
        return "the warm start, no training (control)"
    name = METHOD_NAME.get(k.method, k.method)
    if k.method == "fixmatch":
        return f"{name} (tau {k.tau:g})" if k.tau is not None else name
    head = f"{name} (tau_lb {k.tau_lb:g})" if k.tau_lb is not None else name
    out = f"{head}, soft weighting {'on' if k.soft else 'off'}, contextual curriculum {'on' if k.contextual else 'off'}"
    if k.topk is not None:
        out += f", top-{k.topk}"
    return out


def rank_stability(runs: list[Run], metric: Metric) -> tuple[list[int], list[float | None], int]:
    """Spearman correlation of the cells' mean ``metric`` at each epoch with their means at the final epoch
    (cells whose seeds all reached that epoch); returns epochs, rho per epoch and the number of cells."""
    from sslbench.report.paper import spearman  # noqa: PLC0415

    means: dict[CellKey, dict[int, float]] = {}
    for key, series in epoch_values(runs, metric).items():
        epochs = set.intersection(*(set(s) for s in series))
        means[key] = {e: float(np.mean([s[e] for s in series])) for e in epochs}
    if len(means) < 3:
        return [], [], len(means)
    final = {k: v[max(v)] for k, v in means.items() if v}
    last = Counter(max(v) for v in means.values() if v).most_common(1)[0][0]
    epochs = sorted({e for v in means.values() for e in v if e <= last})
    rhos = []
    for e in epochs:
        keys = [k for k in means if e in means[k] and k in final]
        rhos.append(spearman([means[k][e] for k in keys], [final[k] for k in keys]) if len(keys) >= 3 else None)
    return epochs, rhos, len(final)


def rank_stability_figure(epochs: list[int], rhos: list[float | None], n_cells: int, metric: Metric):
    if not epochs or all(r is None for r in rhos):
        return None
    fig, (ax,) = _new_figure()
    x = [e for e, r in zip(epochs, rhos) if r is not None]
    y = [r for r in rhos if r is not None]
    ax.plot(x, y, marker="o", markersize=3, linewidth=1.6, color="tab:blue")
    ax.axhline(1.0, color="0.5", linewidth=0.8, linestyle=":")
    _integer_epochs(ax)
    ax.set_ylim(min(-0.05, min(y) - 0.05), 1.05)
    ax.set_xlabel("epoch")
    ax.set_ylabel("Spearman rho with the final epoch's ranking")
    ax.set_title(f"Rank stability of Table I: {n_cells} cells ranked by mean {metric.label}", fontsize=10)
    ax.grid(True, alpha=0.3)
    return fig


def figure_bytes(fig) -> dict[str, bytes]:
    """PNG (150 dpi) and PDF bytes, without timestamps so the same data gives the same files."""
    out = {}
    for fmt, meta in (("png", {"Software": None}), ("pdf", {"CreationDate": None, "Producer": None})):
        buf = io.BytesIO()
        fig.savefig(buf, format=fmt, dpi=150, metadata=meta)
        out[fmt] = buf.getvalue()
    return out
