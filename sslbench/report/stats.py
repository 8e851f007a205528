"""The statistics of the report, each a thin layer over scipy.stats or statsmodels.

- ``mean_ci``: a mean with a 95% confidence interval over seeds: Student's t-interval for n < 5 (a bootstrap of
  three values can only reshuffle them), a BCa bootstrap (scipy.stats.bootstrap, fixed seed) for n >= 5.
- ``paired_test``: a paired t-test (scipy.stats.ttest_rel) of two cells over the seeds both have, on the
  log scale for MSE-like metrics (a ratio: runs of one seed are correlated across cells, so pairing removes
  the seed's share of the spread) or the raw scale for rates. The same difference on every seed leaves a
  t-test no spread: its p is then the exact sign test's (scipy.stats.binomtest), 2 / 2**n, not 0.
- ``holm``: Holm's step-down adjustment (as statsmodels.stats.multitest.multipletests computes it).
- ``seeds_for_power``: seeds a paired t-test needs for 80% power at the observed standardised effect
  (statsmodels.stats.power.TTestPower: a paired test is a one-sample test of the differences).
- ``main_effects``: an additive OLS model (statsmodels) with seed as a block factor; a Wald F-test per factor
  (equal to the type II ANOVA F of the additive model) and estimated marginal means per level with CIs.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np
import pandas as pd

ALPHA = 0.05
LEVEL = 0.95
POWER = 0.8
BOOTSTRAP_MIN_N = 5  # below this, the t-interval
BOOTSTRAP_RESAMPLES = 9999
BOOTSTRAP_SEED = 0  # the bootstrap's own seed: the same runs give the same report
MAX_SEEDS = 10_000  # "more than this" for a power answer
IDENTICAL_TOL = 1e-12  # paired differences this small (relative) are rounding, not an effect


def _finite(values) -> np.ndarray:
    a = np.asarray([v for v in values if v is not None], dtype=float)
    return a[np.isfinite(a)]


# ----------------------------------------------------------------------------------------- mean and CI


@dataclass(frozen=True)
class Interval:
    mean: float
    low: float
    high: float
    n: int
    method: str  # "t" | "bootstrap" | "n=1" | "none"


def mean_ci(values, level: float = LEVEL, clip: tuple[float, float] | None = None) -> Interval:
    """Mean and confidence interval of ``values`` (non-finite ones dropped); ``clip`` bounds the interval to the
    values the quantity can take (an MSE is never negative)."""
    x = _finite(values)
    n = len(x)
    if n == 0:
        return Interval(math.nan, math.nan, math.nan, 0, "none")
    m = float(np.mean(x))
    if n == 1:
        return Interval(m, math.nan, math.nan, 1, "n=1")
    method = "t" if n < BOOTSTRAP_MIN_N else "bootstrap"
    if np.all(x == x[0]):
        lo = hi = m
    elif method == "t":
        from scipy import stats  # noqa: PLC0415

        lo, hi = stats.t.interval(level, df=n - 1, loc=m, scale=stats.sem(x))
    else:
        lo, hi = _bootstrap(x, level)
    if clip is not None:
        lo, hi = max(lo, clip[0]), min(hi, clip[1])
    return Interval(m, float(lo), float(hi), n, method)


def _bootstrap(x: np.ndarray, level: float) -> tuple[float, float]:
    from scipy import stats  # noqa: PLC0415

    for method in ("BCa", "percentile"):  # BCa is undefined for some tied samples: percentile then
        res = stats.bootstrap((x,), np.mean, confidence_level=level, n_resamples=BOOTSTRAP_RESAMPLES,
                              method=method, rng=np.random.default_rng(BOOTSTRAP_SEED))
        lo, hi = res.confidence_interval
        if math.isfinite(lo) and math.isfinite(hi):
            return float(lo), float(hi)
    return math.nan, math.nan


def ci_method_text(methods) -> str:
    """The caption's words for the interval methods used."""
    used = {m for m in methods if m in ("t", "bootstrap")}
    parts = []
    if "t" in used:
        parts.append(f"Student's t-interval (n < {BOOTSTRAP_MIN_N})")
    if "bootstrap" in used:
        parts.append(f"BCa bootstrap over seeds (n >= {BOOTSTRAP_MIN_N}, {BOOTSTRAP_RESAMPLES} resamples, seed "
                     f"{BOOTSTRAP_SEED})")
    return " and ".join(parts) if parts else "no interval (single seeds)"


# -------------------------------------------------------------------------------------------- paired


@dataclass
class Paired:
    """A paired comparison of cell ``a`` with cell ``b`` over their common seeds.

    On the log scale ``diff``/``low``/``high`` are mean log ratios (a - b); ``effect`` gives them in the
    metric's words: a percent change of the geometric mean for log, a difference in display units else.
    """

    n: int
    seeds: list[int]
    log: bool
    diff: float
    low: float
    high: float
    p: float
    t: float
    sd: float
    mean_a: float
    mean_b: float
    p_holm: float = math.nan
    family: str = ""
    extra: dict = field(default_factory=dict)

    @property
    def dz(self) -> float:
        """The standardised paired effect (mean difference / sd of differences)."""
        if self.sd > 0:
            return self.diff / self.sd
        return 0.0 if self.diff == 0 else math.inf

    def effect(self, factor: float = 1.0) -> tuple[float, float, float]:
        if self.log:
            return tuple(100 * (math.exp(v) - 1) if math.isfinite(v) else math.nan
                         for v in (self.diff, self.low, self.high))
        return self.diff * factor, self.low * factor, self.high * factor


def paired_test(a: dict[int, float], b: dict[int, float], log: bool, level: float = LEVEL) -> Paired | None:
    """Paired t-test of ``a`` against ``b`` (seed -> value); None with fewer than two common seeds."""
    from scipy import stats  # noqa: PLC0415

    seeds = sorted(s for s in set(a) & set(b) if _usable(a[s], log) and _usable(b[s], log))
    if len(seeds) < 2:
        return None
    xa = np.array([a[s] for s in seeds], dtype=float)
    xb = np.array([b[s] for s in seeds], dtype=float)
    if log:
        xa, xb = np.log(xa), np.log(xb)
    d = xa - xb
    mean_a, mean_b = float(np.mean([a[s] for s in seeds])), float(np.mean([b[s] for s in seeds]))
    scale = max(1.0, float(np.max(np.abs(np.concatenate([xa, xb])))))
    if np.max(np.abs(d)) <= IDENTICAL_TOL * scale:  # equal up to rounding: no evidence of a difference
        return Paired(len(seeds), seeds, log, 0.0, 0.0, 0.0, 1.0, 0.0, 0.0, mean_a, mean_b)
    sd = float(np.std(d, ddof=1))
    if sd <= IDENTICAL_TOL * scale:  # the same difference on every seed: no spread for a t-test
        diff = float(np.mean(d))
        return Paired(len(seeds), seeds, log, diff, math.nan, math.nan, _sign_test_p(len(seeds)),
                      math.copysign(math.inf, diff), 0.0, mean_a, mean_b)  # no t-interval without spread
    res = stats.ttest_rel(xa, xb)
    ci = res.confidence_interval(confidence_level=level)
    return Paired(len(seeds), seeds, log, float(np.mean(d)), float(ci.low), float(ci.high), float(res.pvalue),
                  float(res.statistic), sd, mean_a, mean_b)


def _sign_test_p(n: int) -> float:
    """Two-sided p of ``n`` paired differences that all have one sign and one size (a t-test has no spread).

    The exact sign test (scipy.stats.binomtest): 2 / 2**n, so 0.5 at two seeds and 0.0625 at five; a
    difference seen on every seed is evidence only as far as the seeds' count allows, never p = 0.
    """
    from scipy import stats  # noqa: PLC0415

    return float(stats.binomtest(n, n, 0.5).pvalue)


def _usable(v, log: bool) -> bool:
    return v is not None and math.isfinite(v) and (v > 0 or not log)


def one_sample_test(d, level: float = LEVEL) -> Paired | None:
    """A t-test that the mean of the paired differences ``d`` is zero (the differences already taken)."""
    from scipy import stats  # noqa: PLC0415

    d = _finite(d)
    if len(d) < 2:
        return None
    sd = float(np.std(d, ddof=1))
    scale = max(1.0, float(np.max(np.abs(d))))
    if sd <= IDENTICAL_TOL * scale:
        diff = float(np.mean(d))
        p = 1.0 if abs(diff) <= IDENTICAL_TOL * scale else _sign_test_p(len(d))
        ci = (diff, diff) if p == 1.0 else (math.nan, math.nan)
        return Paired(len(d), [], True, diff, *ci, p, 0.0, 0.0, math.nan, math.nan)
    res = stats.ttest_1samp(d, 0.0)
    ci = res.confidence_interval(confidence_level=level)
    return Paired(len(d), [], True, float(np.mean(d)), float(ci.low), float(ci.high), float(res.pvalue),
                  float(res.statistic), sd, math.nan, math.nan)


def holm(pvalues) -> list[float]:
    """Holm-adjusted p-values; NaN stays NaN and does not count as a test.

    Holm's step-down rule in numpy: sorted ascending, p_(i) x (m - i), running maximum, capped at 1. The same
    numbers as statsmodels' ``multipletests(method="holm")`` (the tests compare them), which is not called here
    because it runs a full ``gc.collect()`` on every call (half a second each beside torch).
    """
    p = np.asarray(pvalues, dtype=float)
    out = np.full(p.shape, np.nan)
    ok = np.flatnonzero(np.isfinite(p))
    if ok.size:
        order = ok[np.argsort(p[ok], kind="stable")]
        m = order.size
        adj = np.maximum.accumulate(p[order] * (m - np.arange(m)))
        out[order] = np.minimum(adj, 1.0)
    return [float(v) for v in out]


def seeds_for_power(dz: float, alpha: float = ALPHA, power: float = POWER) -> int | None:
    """Seeds (pairs) a two-sided paired t-test needs for ``power`` at standardised effect ``dz``: the smallest n
    whose power (statsmodels TTestPower, the noncentral t) reaches it.

    None when there is no effect to detect (dz = 0) or the answer is above MAX_SEEDS.
    """
    from statsmodels.stats.power import TTestPower  # noqa: PLC0415

    dz = abs(dz)
    if not math.isfinite(dz):  # no spread: the sign test decides, and needs 2 / 2**n < alpha
        return next(n for n in range(2, 64) if _sign_test_p(n) < alpha)
    if dz == 0:
        return None
    n = np.arange(2, MAX_SEEDS + 1)
    with np.errstate(all="ignore"):
        p = np.asarray(TTestPower().power(effect_size=dz, nobs=n, alpha=alpha, alternative="two-sided"), dtype=float)
    bad = ~np.isfinite(p)
    if bad.any():  # scipy's noncentral t gives NaN for a very large noncentrality: a normal approximation there
        from scipy import stats  # noqa: PLC0415

        df = n[bad] - 1.0
        crit = stats.t.ppf(1 - alpha / 2, df)
        p[bad] = stats.norm.sf((crit - dz * np.sqrt(n[bad])) / np.sqrt(1 + crit**2 / (2 * df)))
    reached = p >= power
    return int(n[np.argmax(reached)]) if reached.any() else None


# -------------------------------------------------------------------------------------------- main effects


@dataclass
class Effect:
    factor: str
    f: float
    df_num: int
    df_den: int
    p: float
    levels: list[tuple[str, float, float, float, int]]  # (level, estimate, low, high, runs)


def _design(data: pd.DataFrame, factors: list[str]) -> tuple[pd.DataFrame, dict[str, list[str]], dict[str, list]]:
    """Treatment-coded design matrix: an intercept, then each factor's dummies (first level dropped)."""
    cols = {"Intercept": np.ones(len(data))}
    columns_of, levels_of = {}, {}
    for f in factors:
        levels = sorted(data[f].unique(), key=_level_order)
        levels_of[f] = levels
        columns_of[f] = []
        for lv in levels[1:]:
            name = f"{f}[{lv}]"
            cols[name] = (data[f] == lv).to_numpy(dtype=float)
            columns_of[f].append(name)
    return pd.DataFrame(cols, index=data.index), columns_of, levels_of


def _level_order(v):
    try:
        return (0, float(v), "")
    except (TypeError, ValueError):
        return (1, 0.0, str(v))


def main_effects(data: pd.DataFrame, factors: list[str], value: str = "y", block: str = "seed",
                 level: float = LEVEL) -> tuple[list[Effect], dict]:
    """Fit ``value ~ factors + block`` (additive, treatment-coded OLS) and test each term.

    ``data`` has one row per run; the factor and block columns are categorical (any hashable values).
    Returns one Effect per factor and for the block (F, p, and for the factors the estimated marginal mean of
    ``value`` per level over a balanced reference grid, with its CI from the model), and the fit's summary.
    """
    import statsmodels.api as sm  # noqa: PLC0415

    terms = [*factors, block]
    data = data.dropna(subset=[value, *terms]).copy()
    for t in terms:
        data[t] = data[t].astype(str)
    if data[value].nunique() < 2:
        raise ValueError("the values do not vary")
    X, columns_of, levels_of = _design(data, terms)
    if np.linalg.matrix_rank(X.to_numpy()) < X.shape[1]:
        raise ValueError("the factors are confounded in these runs (the design matrix is rank deficient)")
    res = sm.OLS(data[value].to_numpy(dtype=float), X).fit()
    if res.df_resid < 1:
        raise ValueError("no residual degrees of freedom (one run per combination at most)")
    if res.ssr <= 1e-12 * res.centered_tss:  # F would be infinite and every p 0
        raise ValueError("the model fits these runs exactly (no residual spread): F and p are undefined")
    names = list(X.columns)
    effects = []
    for t in terms:
        cols = columns_of[t]
        if not cols:
            continue
        R = np.zeros((len(cols), len(names)))
        for i, c in enumerate(cols):
            R[i, names.index(c)] = 1.0
        ft = res.f_test(R)
        levels = []
        if t != block:
            for lv in levels_of[t]:
                L = np.zeros(len(names))
                L[0] = 1.0
                for other in terms:  # the balanced grid: every other term's levels weighted equally
                    k = len(levels_of[other])
                    for c in columns_of[other]:
                        L[names.index(c)] = (1.0 if c == f"{t}[{lv}]" else 0.0) if other == t else 1.0 / k
                tt = res.t_test(L)
                lo, hi = np.asarray(tt.conf_int(alpha=1 - level)).ravel()[:2]
                levels.append((str(lv), float(np.asarray(tt.effect).ravel()[0]), float(lo), float(hi),
                               int((data[t] == lv).sum())))
        effects.append(Effect(t, float(np.asarray(ft.fvalue).ravel()[0]), int(ft.df_num), int(ft.df_denom),
                              float(np.asarray(ft.pvalue).ravel()[0]), levels))
    fit = {"runs": len(data), "df_resid": int(res.df_resid), "residual_sd": float(np.sqrt(res.scale)),
           "r_squared": float(res.rsquared)}
    return effects, fit


def band(stack: np.ndarray, level: float = LEVEL) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Per column of ``stack`` (seeds x points): mean and the ``mean_ci`` interval (NaN where one seed)."""
    stack = np.asarray(stack, dtype=float)
    n = stack.shape[0]
    mean = stack.mean(axis=0)
    if n < 2:
        return mean, np.full_like(mean, np.nan), np.full_like(mean, np.nan)
    if n < BOOTSTRAP_MIN_N:
        from scipy import stats  # noqa: PLC0415

        half = stats.t.ppf(0.5 + level / 2, df=n - 1) * stack.std(axis=0, ddof=1) / math.sqrt(n)
        return mean, mean - half, mean + half
    cis = [mean_ci(stack[:, j], level) for j in range(stack.shape[1])]
    return mean, np.array([c.low for c in cis]), np.array([c.high for c in cis])
