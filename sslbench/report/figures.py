"""Training curves (paper Fig. 3): eval MSE against epoch, and the online trailing success rate against steps.

Every figure is rendered with matplotlib's Agg backend into PNG and PDF bytes; the caller writes them.
"""

from __future__ import annotations

import io
import math
from collections import Counter

import numpy as np

from sslbench.report.runs import METHOD_NAME, CellKey, Run, sort_key
from sslbench.report.tables import Labeller, topk_label

METHOD_COLOR = {"flexmatch": "tab:blue", "freematch": "tab:orange", "fixmatch": "tab:green", "on": "0.35"}
ON_STYLES = [":", "-.", (0, (1, 3)), (0, (5, 2, 1, 2))]


def epoch_curves(runs: list[Run]) -> dict[CellKey, tuple[np.ndarray, np.ndarray, np.ndarray, int]]:
    """Per cell: epochs, mean and sample std (ddof=1; 0 for one seed) of eval MSE x 1e3 over seeds."""
    per_key: dict[CellKey, list[dict[int, float]]] = {}
    for r in runs:
        pts = {}
        for m in r.metrics:
            e, v = m.get("epoch"), m.get("eval_mse")
            if isinstance(e, (int, float)) and isinstance(v, (int, float)) and math.isfinite(v):
                pts[int(e)] = 1e3 * float(v)
        if pts:
            per_key.setdefault(r.key, []).append(pts)
    out = {}
    for key, series in per_key.items():
        epochs = sorted(set().union(*series))
        means, stds, keep = [], [], []
        for e in epochs:
            vals = [s[e] for s in series if e in s]
            keep.append(e)
            means.append(float(np.mean(vals)))
            stds.append(float(np.std(vals, ddof=1)) if len(vals) > 1 else 0.0)
        out[key] = (np.array(keep), np.array(means), np.array(stds), len(series))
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
    what = (f"top-k {topk_label(topk)}, tau_lb {tau_lb:g}, {other} {'on' if other_value else 'off'}"
            if tau_lb is not None else f"top-k {topk_label(topk)}, {other} {'on' if other_value else 'off'}")
    return chosen, what


def _band(ax, x, mean, std, **kw):
    line, = ax.plot(x, mean, **kw)
    if np.any(std > 0):
        lower = np.maximum(mean - std, mean * 1e-3) if ax.get_yscale() == "log" else mean - std
        ax.fill_between(x, lower, mean + std, color=line.get_color(), alpha=0.18, linewidth=0)
    return line


def _log_if_wide(ax, arrays: list[np.ndarray]) -> None:
    vals = np.concatenate([a[np.isfinite(a) & (a > 0)] for a in arrays]) if arrays else np.array([])
    if vals.size and vals.max() / vals.min() > 20:
        ax.set_yscale("log")


def _new_figure():
    from matplotlib.figure import Figure  # noqa: PLC0415 - no pyplot: no global figure state, Agg renders

    fig = Figure(figsize=(6.4, 4.4), layout="constrained")
    return fig, fig.add_subplot(1, 1, 1)


def mse_figure(curves: dict, factor: str, all_keys: list[CellKey]):
    """Fig. 3 center (factor='contextual') or right (factor='soft'), with the ON baselines; None without data."""
    sel = comparison_selection([k for k in curves], factor)
    if sel is None:
        return None
    chosen, what = sel
    label = Labeller(all_keys)
    ons = sorted((k for k in curves if k.method == "on"), key=sort_key)
    fig, ax = _new_figure()
    _log_if_wide(ax, [curves[k][1] for k in [*chosen, *ons]])
    name = "contextual" if factor == "contextual" else "soft weighting"
    for k in chosen:
        x, m, s, n = curves[k]
        on = getattr(k, factor)
        _band(ax, x, m, s, color=METHOD_COLOR.get(k.method), linestyle="-" if on else "--", linewidth=1.8,
              label=f"{METHOD_NAME.get(k.method, k.method)} L{k.tau_lb:g}, {name} {'on' if on else 'off'} (n={n})"
              if k.tau_lb is not None else f"{METHOD_NAME.get(k.method, k.method)}, {name} {'on' if on else 'off'} (n={n})")
    for i, k in enumerate(ons):
        x, m, s, n = curves[k]
        _band(ax, x, m, s, color=METHOD_COLOR["on"], linestyle=ON_STYLES[i % len(ON_STYLES)], linewidth=1.6,
              label=f"{label(k)} (n={n})")
    from matplotlib.ticker import MaxNLocator  # noqa: PLC0415

    ax.xaxis.set_major_locator(MaxNLocator(integer=True))
    ax.set_xlabel("epoch")
    ax.set_ylabel("eval MSE (x 1e-3)")
    title = "Contextual vs non-contextual" if factor == "contextual" else "Soft vs hard weighting"
    ax.set_title(f"{title} ({what})", fontsize=10)
    ax.grid(True, alpha=0.3, which="both")
    ax.legend(fontsize=8, title="mean ± 1 std over seeds", title_fontsize=8)
    return fig


def online_figure(curves: dict):
    """Fig. 3 left: trailing grasp success rate over the latest 15 bins against grasp attempts."""
    if not curves:
        return None
    label = Labeller(list(curves))
    fig, ax = _new_figure()
    styles = ["-", "--", "-.", ":"]
    for i, k in enumerate(sorted(curves, key=sort_key)):
        x, m, s, n = curves[k]
        extra = "" if k.method == "on" else f" S={'Y' if k.soft else 'N'} C={'Y' if k.contextual else 'N'}"
        _band(ax, x, m, s, color=METHOD_COLOR.get(k.method), linestyle=styles[i % len(styles)], linewidth=1.8,
              label=f"{label(k)}{extra} (n={n})")
    ax.set_xlabel("grasp attempts (online steps)")
    ax.set_ylabel("trailing success rate, latest 15 bins (%)")
    ax.set_title("Online learning: trailing grasp success rate", fontsize=10)
    ax.grid(True, alpha=0.3)
    ax.legend(fontsize=8, title="mean ± 1 std over seeds", title_fontsize=8)
    return fig


def figure_bytes(fig) -> dict[str, bytes]:
    """PNG (150 dpi) and PDF bytes, without timestamps so the same data gives the same files."""
    out = {}
    for fmt, meta in (("png", {"Software": None}), ("pdf", {"CreationDate": None, "Producer": None})):
        buf = io.BytesIO()
        fig.savefig(buf, format=fmt, dpi=150, metadata=meta)
        out[fmt] = buf.getvalue()
    return out
