"""sslbench.report.stats against published worked examples and library references.

- paired t-test: Student's sleep data (Cushny & Peebles 1905), R ``t.test(extra ~ group, sleep, paired=TRUE)``:
  t = -4.0621, df = 9, p = 0.002833, mean difference -1.58, 95% CI [-2.4598858, -0.7001142].
- t-interval: sleep group 1, R ``t.test(sleep$extra[1:10])``: 95% CI [-0.5297804, 2.0297804].
- randomized complete block ANOVA: Montgomery, Design and Analysis of Experiments, Example 4.1 (vascular
  graft, 4 extrusion pressures x 6 batches): F = 8.11 on (3, 15) df, p = 0.0019; blocks SS 192.25.
- Holm: R ``p.adjust(c(0.01, 0.04, 0.03, 0.005), "holm")`` = 0.03 0.06 0.06 0.02.
- power: a paired t-test with dz = 0.5 needs n = 34 (33.37) for 80% power at alpha 0.05 two-sided, dz = 0.8
  needs 15 (14.30) (Cohen 1988; G*Power gives the same).
"""

from __future__ import annotations

import math

import numpy as np
import pandas as pd
import pytest

from sslbench.report import stats

SLEEP_1 = [0.7, -1.6, -0.2, -1.2, -0.1, 3.4, 3.7, 0.8, 0.0, 2.0]
SLEEP_2 = [1.9, 0.8, 1.1, 0.1, -0.1, 4.4, 5.5, 1.6, 4.6, 3.4]
GRAFT = {8500: [90.3, 89.2, 98.2, 93.9, 87.4, 97.9], 8700: [92.5, 89.5, 90.6, 94.7, 87.0, 95.8],
         8900: [85.5, 90.8, 89.6, 86.2, 88.0, 93.4], 9100: [82.5, 89.5, 85.6, 87.4, 78.9, 90.7]}


def test_paired_t_test_sleep_data():
    t = stats.paired_test(dict(enumerate(SLEEP_1)), dict(enumerate(SLEEP_2)), log=False)
    assert t.n == 10 and t.t == pytest.approx(-4.0621, abs=1e-4) and t.p == pytest.approx(0.002833, abs=1e-6)
    assert t.diff == pytest.approx(-1.58) and (t.low, t.high) == pytest.approx((-2.4598858, -0.7001142), abs=1e-6)
    assert t.effect(10.0) == pytest.approx((-15.8, -24.598858, -7.001142), abs=1e-5)  # display units


def test_paired_test_pairs_by_seed_only():
    a = {0: 1.0, 1: 2.0, 2: 3.0, 7: 100.0}
    b = {0: 0.5, 1: 1.0, 2: 1.5, 9: 0.1}  # seeds 7 and 9 have no partner
    t = stats.paired_test(a, b, log=True)
    assert t.seeds == [0, 1, 2] and t.diff == pytest.approx(math.log(2))  # ratio 2 on every seed
    assert t.p == pytest.approx(0.25)  # no spread for a t-test: the exact sign test of 3 seeds, 2 / 2**3
    two = stats.paired_test({0: 0.2, 1: 0.3}, {0: 0.1, 1: 0.2}, log=False)  # +0.1 on both seeds (a BCR, say)
    assert two.diff == pytest.approx(0.1) and two.p == pytest.approx(0.5)  # not p = 0: two seeds cannot decide
    assert stats.one_sample_test([0.1, 0.1, 0.1, 0.1, 0.1]).p == pytest.approx(0.0625)
    assert math.isnan(two.low) and math.isnan(two.high)  # no t-interval without spread
    assert stats.seeds_for_power(two.dz) == 6  # the sign test needs 2 / 2**n < 0.05
    near = stats.paired_test({0: 0.3, 1: 0.4}, {0: 0.3 * (1 + 1e-15), 1: 0.4 * (1 + 2e-15)}, log=True)
    assert near.p == 1.0  # rounding-level differences are not an effect
    assert t.effect()[0] == pytest.approx(100.0)  # +100 %: twice the geometric mean
    assert stats.paired_test({0: 1.0}, {0: 2.0}, log=True) is None  # one pair: no test
    same = stats.paired_test({0: 0.3, 1: 0.4}, {0: 0.3, 1: 0.4}, log=True)
    assert same.p == 1.0 and same.diff == 0.0  # bitwise identical cells: no evidence of a difference


def test_t_interval_sleep_group_1():
    ci = stats.mean_ci(SLEEP_1[:4])
    assert ci.method == "t" and ci.n == 4
    ref = stats.mean_ci(SLEEP_1)  # n = 10: the bootstrap; the t-interval is checked through scipy directly below
    assert ref.method == "bootstrap"
    from scipy import stats as ss

    lo, hi = ss.t.interval(0.95, df=9, loc=np.mean(SLEEP_1), scale=ss.sem(SLEEP_1))
    assert (lo, hi) == pytest.approx((-0.5297804, 2.0297804), abs=1e-6)
    # the t branch gives R's interval for a sample of fewer than 5
    three = [0.7, -1.6, -0.2]
    got = stats.mean_ci(three)
    m, s = np.mean(three), np.std(three, ddof=1)
    half = ss.t.ppf(0.975, 2) * s / math.sqrt(3)
    assert (got.low, got.high) == pytest.approx((m - half, m + half))
    assert ss.t.ppf(0.975, 2) == pytest.approx(4.302653, abs=1e-6)  # the textbook t table


def test_bootstrap_interval_is_seeded_and_close_to_t_for_a_large_normal_sample():
    x = np.random.default_rng(1).normal(10.0, 2.0, size=40)
    a, b = stats.mean_ci(x), stats.mean_ci(x)
    assert a.method == "bootstrap" and (a.low, a.high) == (b.low, b.high)  # same data, same interval
    from scipy import stats as ss

    lo, hi = ss.t.interval(0.95, df=39, loc=x.mean(), scale=ss.sem(x))
    assert a.low == pytest.approx(lo, abs=0.15 * (hi - lo)) and a.high == pytest.approx(hi, abs=0.15 * (hi - lo))
    assert a.low < x.mean() < a.high


def test_mean_ci_edge_cases():
    assert stats.mean_ci([]).method == "none" and math.isnan(stats.mean_ci([]).mean)
    one = stats.mean_ci([0.2, float("nan"), None])
    assert one.n == 1 and one.mean == 0.2 and math.isnan(one.low)
    flat = stats.mean_ci([0.5] * 6)
    assert (flat.low, flat.high) == (0.5, 0.5)
    clipped = stats.mean_ci([0.01, 0.02, 0.5], clip=(0.0, math.inf))
    assert clipped.low == 0.0 and clipped.high > 0.5  # an MSE interval does not go below zero
    assert "t-interval" in stats.ci_method_text(["t"]) and "bootstrap" in stats.ci_method_text(["t", "bootstrap"])


def test_holm_matches_r_p_adjust():
    assert stats.holm([0.01, 0.04, 0.03, 0.005]) == pytest.approx([0.03, 0.06, 0.06, 0.02])
    from statsmodels.stats.multitest import multipletests

    for seed in range(5):
        p = np.random.default_rng(seed).uniform(0, 0.2, size=17) ** 2
        assert stats.holm(p) == pytest.approx(list(multipletests(p, method="holm")[1]))
    assert stats.holm([0.5, 0.6, 0.7]) == [1.0, 1.0, 1.0]  # running maximum, capped at 1
    assert stats.holm([0.4, 0.4]) == pytest.approx([0.8, 0.8])  # ties
    out = stats.holm([0.01, float("nan"), 0.04])  # NaN is no test: two tests, not three
    assert out[0] == pytest.approx(0.02) and math.isnan(out[1]) and out[2] == pytest.approx(0.04)


def test_seeds_for_power_matches_cohen():
    assert stats.seeds_for_power(0.5) == 34 and stats.seeds_for_power(-0.8) == 15
    assert stats.seeds_for_power(0.0) is None and stats.seeds_for_power(1e-4) is None  # over MAX_SEEDS
    assert stats.seeds_for_power(2.0) >= 2
    # a huge effect: scipy's noncentral t returns NaN for some n (version-dependent); the answer stays 3
    # (n = 2 has power 0.70 at alpha 0.025: one degree of freedom)
    assert stats.seeds_for_power(18.7, alpha=0.025) == 3


def _graft() -> pd.DataFrame:
    return pd.DataFrame([{"pressure": p, "seed": b, "y": v} for p, vs in GRAFT.items() for b, v in enumerate(vs)])


def test_main_effects_montgomery_example_4_1():
    effects, fit = stats.main_effects(_graft(), ["pressure"])
    treat, block = effects
    assert treat.factor == "pressure" and (treat.df_num, treat.df_den) == (3, 15)
    assert treat.f == pytest.approx(8.11, abs=0.005) and treat.p == pytest.approx(0.0019, abs=5e-5)
    assert block.factor == "seed" and block.f == pytest.approx((192.25 / 5) / (109.89 / 15), abs=0.01)
    assert fit["residual_sd"] ** 2 == pytest.approx(109.89 / 15, abs=0.01)
    # a balanced design: the marginal means are the treatment means; CI = mean +- t(15) sqrt(MSE / 6)
    means = {lv: est for lv, est, *_ in treat.levels}
    assert means["8500"] == pytest.approx(np.mean(GRAFT[8500])) and means["9100"] == pytest.approx(85.7667, abs=1e-4)
    lv, est, lo, hi, n = treat.levels[0]
    from scipy import stats as ss

    assert n == 6 and hi - est == pytest.approx(ss.t.ppf(0.975, 15) * math.sqrt(109.88625 / 15 / 6), abs=1e-6)


def test_main_effects_equals_statsmodels_anova_type_2_when_unbalanced():
    import statsmodels.formula.api as smf
    from statsmodels.stats.anova import anova_lm

    rng = np.random.default_rng(3)
    rows = [{"a": a, "b": b, "seed": s, "y": 0.3 * a - 0.2 * (b == "x") + 0.5 * s + rng.normal(0, 0.3)}
            for a in (0, 1, 2) for b in ("x", "y") for s in range(4)]
    df = pd.DataFrame(rows).drop(index=[0, 5, 11])  # missing runs: no longer balanced
    effects, _ = stats.main_effects(df, ["a", "b"])
    ref = anova_lm(smf.ols("y ~ C(a) + C(b) + C(seed)", df).fit(), typ=2)
    for e, name in zip(effects, ["C(a)", "C(b)", "C(seed)"]):
        assert e.f == pytest.approx(ref.loc[name, "F"]) and e.p == pytest.approx(ref.loc[name, "PR(>F)"])


def test_main_effects_refuses_confounded_factors():
    df = pd.DataFrame({"a": [0, 0, 1, 1] * 2, "b": [0, 0, 1, 1] * 2, "seed": [0, 1] * 4, "y": range(8)})
    with pytest.raises(ValueError, match="confounded"):
        stats.main_effects(df, ["a", "b"])


def test_main_effects_refuses_an_exact_fit():
    rows = [{"a": a, "seed": s, "y": 0.3 * a + 0.5 * s} for a in (0, 1, 2) for s in range(3)]
    with pytest.raises(ValueError, match="fits these runs exactly"):
        stats.main_effects(pd.DataFrame(rows), ["a"])


def test_one_sample_test_and_band():
    t = stats.one_sample_test([0.1, 0.2, 0.3])
    from scipy import stats as ss

    ref = ss.ttest_1samp([0.1, 0.2, 0.3], 0.0)
    assert t.p == pytest.approx(ref.pvalue) and t.diff == pytest.approx(0.2)
    mean, lo, hi = stats.band(np.array([[1.0, 2.0], [3.0, 4.0]]))
    assert list(mean) == [2.0, 3.0] and hi[0] - mean[0] == pytest.approx(ss.t.ppf(0.975, 1) * math.sqrt(2) / math.sqrt(2))
