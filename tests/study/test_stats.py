"""Study statistics against scipy computed independently on the same data."""

from __future__ import annotations

import math

import numpy as np
import pytest
import scipy.special
import scipy.stats
from hypothesis import assume, given, settings
from hypothesis import strategies as st

from atpomdp.study.stats import (
    MAX_N_PER_ARM,
    StatsError,
    chi_square_independence,
    describe,
    format_dof,
    format_p,
    format_unit,
    hedges_correction,
    independent_ttest,
    n_per_arm_for_power,
    paired_ttest,
    two_sample_power,
)

PRE = [0.25, 0.5, 0.125, 0.0, 0.375, 0.625, 0.25]
POST = [0.5, 0.5625, 0.375, 0.125, 0.375, 0.875, 0.6875]
FIXED_NLG = [0.1, -0.2, 0.35, 0.0, 0.4, -0.05]
POMDP_NLG = [0.5, 0.3, 0.65, 0.2, 0.45, 0.8, 0.25, 0.6]

samples = st.lists(
    st.floats(min_value=-5, max_value=5, allow_nan=False, allow_infinity=False),
    min_size=2,
    max_size=25,
)


def pooled_sd(a, b) -> float:
    a, b = np.asarray(a), np.asarray(b)
    return math.sqrt(
        ((a.size - 1) * a.var(ddof=1) + (b.size - 1) * b.var(ddof=1)) / (a.size + b.size - 2)
    )


def spread_enough(x) -> bool:
    return np.std(x) > 1e-3


# --------------------------------------------------------------------------- paired


def test_paired_ttest_matches_scipy():
    result = paired_ttest(PRE, POST)
    ref = scipy.stats.ttest_rel(PRE, POST)  # scipy.stats.ttest_rel(a, b)
    ci = ref.confidence_interval(0.95)
    assert result.test == "paired"
    assert result.statistic == pytest.approx(ref.statistic, rel=1e-12)
    assert result.p_value == pytest.approx(ref.pvalue, rel=1e-10)
    assert result.dof == ref.df == len(PRE) - 1
    assert (result.ci_low, result.ci_high) == (pytest.approx(ci.low), pytest.approx(ci.high))
    diff = np.subtract(PRE, POST)
    assert result.mean_difference == pytest.approx(diff.mean())
    assert result.cohen_d == pytest.approx(diff.mean() / diff.std(ddof=1))  # d_z
    assert (result.mean_a, result.sd_a) == (
        pytest.approx(np.mean(PRE)),
        pytest.approx(np.std(PRE, ddof=1)),
    )
    assert (result.mean_b, result.sd_b) == (
        pytest.approx(np.mean(POST)),
        pytest.approx(np.std(POST, ddof=1)),
    )
    assert result.n_a == result.n_b == len(PRE)


def test_paired_ttest_is_the_one_sample_test_of_differences():
    result = paired_ttest(PRE, POST)
    ref = scipy.stats.ttest_1samp(np.subtract(PRE, POST), 0.0)  # scipy.stats.ttest_1samp(a - b, 0)
    assert result.statistic == pytest.approx(ref.statistic)
    assert result.p_value == pytest.approx(ref.pvalue)


@settings(max_examples=40, deadline=None)
@given(st.lists(st.tuples(st.floats(0, 1), st.floats(0, 1)), min_size=3, max_size=20))
def test_paired_ttest_property_matches_scipy(pairs):
    a = [p for p, _ in pairs]
    b = [q for _, q in pairs]
    assume(spread_enough(np.subtract(a, b)))
    result = paired_ttest(a, b)
    ref = scipy.stats.ttest_rel(a, b)
    assert result.statistic == pytest.approx(ref.statistic, rel=1e-7, abs=1e-9)
    assert result.p_value == pytest.approx(ref.pvalue, rel=1e-6, abs=1e-12)


# --------------------------------------------------------------------------- independent


@pytest.mark.parametrize("equal_var", [True, False])
def test_independent_ttest_matches_scipy(equal_var):
    result = independent_ttest(FIXED_NLG, POMDP_NLG, equal_var=equal_var)
    # scipy.stats.ttest_ind(a, b, equal_var=True) / scipy.stats.ttest_ind(a, b, equal_var=False)
    ref = scipy.stats.ttest_ind(FIXED_NLG, POMDP_NLG, equal_var=equal_var)
    ci = ref.confidence_interval(0.95)
    assert result.test == ("student" if equal_var else "welch")
    assert result.statistic == pytest.approx(ref.statistic, rel=1e-12)
    assert result.p_value == pytest.approx(ref.pvalue, rel=1e-10)
    assert result.dof == pytest.approx(ref.df, rel=1e-12)
    assert (result.ci_low, result.ci_high) == (pytest.approx(ci.low), pytest.approx(ci.high))
    assert (result.n_a, result.n_b) == (len(FIXED_NLG), len(POMDP_NLG))
    # Cohen's d uses the pooled SD for both variants.
    d = (np.mean(FIXED_NLG) - np.mean(POMDP_NLG)) / pooled_sd(FIXED_NLG, POMDP_NLG)
    assert result.cohen_d == pytest.approx(d)


def test_student_and_welch_differ_on_unequal_variances_and_sizes():
    student = independent_ttest(FIXED_NLG, POMDP_NLG, equal_var=True)
    welch = independent_ttest(FIXED_NLG, POMDP_NLG, equal_var=False)
    assert student.dof == len(FIXED_NLG) + len(POMDP_NLG) - 2
    assert welch.dof != pytest.approx(student.dof)
    assert welch.cohen_d == student.cohen_d


@settings(max_examples=40, deadline=None)
@given(samples, samples, st.booleans())
def test_independent_ttest_property_matches_scipy_and_is_antisymmetric(a, b, equal_var):
    assume(spread_enough(a) and spread_enough(b))
    result = independent_ttest(a, b, equal_var=equal_var)
    ref = scipy.stats.ttest_ind(a, b, equal_var=equal_var)
    assert result.statistic == pytest.approx(ref.statistic, rel=1e-7, abs=1e-9)
    assert result.p_value == pytest.approx(ref.pvalue, rel=1e-6, abs=1e-12)
    assert result.dof == pytest.approx(ref.df, rel=1e-9)
    swapped = independent_ttest(b, a, equal_var=equal_var)
    assert swapped.statistic == pytest.approx(-result.statistic)
    assert swapped.cohen_d == pytest.approx(-result.cohen_d)
    assert swapped.d_ci_low == pytest.approx(-result.d_ci_high, abs=1e-6)
    assert result.d_ci_low <= result.cohen_d <= result.d_ci_high
    assert result.ci_low <= result.mean_difference <= result.ci_high


def exact_sample(mean: float, sd: float, n: int, seed: int) -> np.ndarray:
    z = np.random.default_rng(seed).normal(size=n)
    z = (z - z.mean()) / z.std(ddof=1)
    return mean + sd * z


def test_paper_nlg_comparison_from_its_summary_statistics():
    # The paper: fixed M = .08 (SD .43), AT-POMDP M = .41 (SD .30), 14 each, t(26) = -2.326
    # (from unrounded data). Samples with exactly the rounded moments give scipy's value.
    fixed, pomdp = exact_sample(0.08, 0.43, 14, 1), exact_sample(0.41, 0.30, 14, 2)
    result = independent_ttest(fixed, pomdp, equal_var=True)
    # scipy.stats.ttest_ind_from_stats(.08, .43, 14, .41, .30, 14, equal_var=True)
    ref = scipy.stats.ttest_ind_from_stats(0.08, 0.43, 14, 0.41, 0.30, 14, equal_var=True)
    assert result.statistic == pytest.approx(ref.statistic, rel=1e-9)
    assert result.p_value == pytest.approx(ref.pvalue, rel=1e-9)
    assert result.apa().startswith("t(26) = -2.3")
    assert result.statistic == pytest.approx(-2.326, abs=0.05)


# --------------------------------------------------------------------------- effect sizes


def test_hedges_correction_is_the_exact_gamma_ratio_and_near_the_usual_approximation():
    for df in (2, 5, 26, 200):
        exact = scipy.special.gamma(df / 2) / (
            math.sqrt(df / 2) * scipy.special.gamma((df - 1) / 2)
        )
        assert hedges_correction(df) == pytest.approx(exact, rel=1e-12)
    for df in (5, 26, 200):
        assert hedges_correction(df) == pytest.approx(1 - 3 / (4 * df - 1), rel=2e-3)
    with pytest.raises(StatsError, match="at least 2 degrees of freedom"):
        hedges_correction(1)


def test_hedges_g_applies_the_correction_to_d():
    result = independent_ttest(FIXED_NLG, POMDP_NLG, equal_var=True)
    df = len(FIXED_NLG) + len(POMDP_NLG) - 2
    assert result.hedges_g == pytest.approx(result.cohen_d * hedges_correction(df))
    assert abs(result.hedges_g) < abs(result.cohen_d)


def test_cohen_d_interval_inverts_the_noncentral_t():
    result = independent_ttest(FIXED_NLG, POMDP_NLG, equal_var=True)
    n_a, n_b = len(FIXED_NLG), len(POMDP_NLG)
    scale = math.sqrt(n_a * n_b / (n_a + n_b))
    t, df = result.statistic, n_a + n_b - 2
    assert result.d_ci_method == "noncentral t"
    # scipy.stats.nct.cdf(t, df, d * sqrt(n_a n_b / (n_a + n_b))) is .975 at the low end, .025 at
    # the high end
    assert scipy.stats.nct.cdf(t, df, result.d_ci_low * scale) == pytest.approx(0.975, abs=1e-7)
    assert scipy.stats.nct.cdf(t, df, result.d_ci_high * scale) == pytest.approx(0.025, abs=1e-7)


def test_cohen_d_interval_is_close_to_the_normal_approximation_for_large_samples():
    rng = np.random.default_rng(7)
    a, b = rng.normal(0.0, 1.0, 400), rng.normal(0.3, 1.0, 500)
    result = independent_ttest(a, b, equal_var=True)
    d = result.cohen_d
    se = math.sqrt((400 + 500) / (400 * 500) + d**2 / (2 * 900))  # Hedges and Olkin
    assert result.d_ci_low == pytest.approx(d - 1.959964 * se, abs=0.005)
    assert result.d_ci_high == pytest.approx(d + 1.959964 * se, abs=0.005)


def test_paired_d_interval_inverts_the_noncentral_t():
    result = paired_ttest(PRE, POST)
    n = len(PRE)
    assert scipy.stats.nct.cdf(
        result.statistic, n - 1, result.d_ci_low * math.sqrt(n)
    ) == pytest.approx(0.975, abs=1e-7)
    assert scipy.stats.nct.cdf(
        result.statistic, n - 1, result.d_ci_high * math.sqrt(n)
    ) == pytest.approx(0.025, abs=1e-7)


# --------------------------------------------------------------------------- edge cases


def test_a_sample_of_one_is_refused_with_a_clear_message():
    with pytest.raises(
        StatsError, match="first sample of the Student t-test needs at least 2 values. Got 1"
    ):
        independent_ttest([0.3], [0.1, 0.2], equal_var=True)
    with pytest.raises(
        StatsError, match="second sample of the Welch t-test needs at least 2 values. Got 1"
    ):
        independent_ttest([0.3, 0.5], [0.1], equal_var=False)
    with pytest.raises(StatsError, match="at least 2 values. Got 1"):
        paired_ttest([0.3], [0.4])


def test_constant_samples_are_refused():
    with pytest.raises(StatsError, match="every difference is the same .*all -0.25"):
        paired_ttest([0.25, 0.5, 0.75], [0.5, 0.75, 1.0])
    with pytest.raises(StatsError, match="both samples are constant"):
        independent_ttest([0.5, 0.5], [0.2, 0.2, 0.2], equal_var=True)
    # Differences equal up to floating-point noise count as constant too.
    with pytest.raises(StatsError, match="every difference is the same"):
        paired_ttest([0.3, 0.5, 0.7], [0.1, 0.3, 0.5])


@pytest.mark.filterwarnings("ignore:Precision loss occurred")
def test_welch_with_one_constant_arm_still_matches_scipy():
    a, b = [0.5, 0.5, 0.5], [0.1, 0.4, 0.2, 0.3]
    result = independent_ttest(a, b, equal_var=False)
    ref = scipy.stats.ttest_ind(
        a, b, equal_var=False
    )  # scipy.stats.ttest_ind(a, b, equal_var=False)
    assert result.statistic == pytest.approx(ref.statistic)
    assert result.dof == pytest.approx(ref.df) == pytest.approx(len(b) - 1)


def test_bad_inputs_are_named():
    with pytest.raises(StatsError, match="finite numbers. Got nan at position 1"):
        independent_ttest([0.1, float("nan")], [0.2, 0.3], equal_var=True)
    with pytest.raises(StatsError, match="one value per pair in each sample. Got 3 and 2"):
        paired_ttest([0.1, 0.2, 0.3], [0.2, 0.3])
    with pytest.raises(StatsError, match="'confidence' level must be in"):
        paired_ttest(PRE, POST, confidence=1.5)


def test_two_pairs_have_no_hedges_g():
    result = paired_ttest([0.1, 0.4], [0.3, 0.5])
    assert result.dof == 1 and result.hedges_g is None
    assert result.statistic == pytest.approx(
        scipy.stats.ttest_rel([0.1, 0.4], [0.3, 0.5]).statistic
    )


def test_describe():
    d = describe([1.0, 2.0, 4.0])
    assert (d.n, d.mean) == (3, pytest.approx(7 / 3))
    assert d.sd == pytest.approx(np.std([1, 2, 4], ddof=1))
    assert d.sem == pytest.approx(scipy.stats.sem([1, 2, 4]))
    one = describe([0.5])
    assert (one.n, one.mean, one.sd, one.sem) == (1, 0.5, None, None)
    with pytest.raises(StatsError, match="at least 1 values. Got 0"):
        describe([])


# --------------------------------------------------------------------------- chi-square

TABLE = [[40, 35, 30, 60, 80, 14], [95, 40, 20, 10, 5, 4]]
LABELS = ("no-action", "interactive-tutorial", "worked-example", "hint", "think-aloud", "break")


def test_chi_square_matches_scipy():
    result = chi_square_independence(
        TABLE, row_labels=("fixed", "pomdp"), column_labels=LABELS, n_reported=28
    )
    ref = scipy.stats.chi2_contingency(
        TABLE, correction=False
    )  # scipy.stats.chi2_contingency(table, correction=False)
    assert result.statistic == pytest.approx(ref.statistic, rel=1e-12)
    assert result.p_value == pytest.approx(ref.pvalue, rel=1e-9, abs=1e-300)
    assert result.dof == ref.dof == 5
    np.testing.assert_allclose(result.expected, ref.expected_freq)
    assert result.n_observations == sum(map(sum, TABLE))
    assert result.n_reported == 28
    # scipy.stats.contingency.association(table, method="cramer")
    assert result.cramers_v == pytest.approx(
        scipy.stats.contingency.association(TABLE, method="cramer")
    )
    assert result.apa() == f"χ²(5, N = 28) = {ref.statistic:.2f}, p < .001"


def test_chi_square_drops_actions_never_given_and_reduces_dof():
    table = [[5, 0, 7, 3], [2, 0, 9, 8]]
    result = chi_square_independence(
        table, row_labels=("a", "b"), column_labels=("w", "x", "y", "z")
    )
    reduced = [[5, 7, 3], [2, 9, 8]]
    ref = scipy.stats.chi2_contingency(reduced, correction=False)
    assert result.dropped_columns == ("x",)
    assert result.column_labels == ("w", "y", "z")
    assert result.dof == ref.dof == 2
    assert result.statistic == pytest.approx(ref.statistic)
    assert result.n_reported == result.n_observations == 34


def test_chi_square_two_by_two_has_no_continuity_correction():
    table = [[12, 5], [4, 11]]
    result = chi_square_independence(table, row_labels=("a", "b"), column_labels=("x", "y"))
    assert result.statistic == pytest.approx(
        scipy.stats.chi2_contingency(table, correction=False).statistic
    )
    assert result.statistic != pytest.approx(scipy.stats.chi2_contingency(table).statistic)


def test_chi_square_refuses_tables_it_cannot_test():
    with pytest.raises(StatsError, match="Rows \\['b'\\] are all 0"):
        chi_square_independence([[1, 2], [0, 0]], row_labels=("a", "b"), column_labels=("x", "y"))
    with pytest.raises(StatsError, match="at least 2 rows and 2 non-empty columns"):
        chi_square_independence([[3, 0], [4, 0]], row_labels=("a", "b"), column_labels=("x", "y"))
    with pytest.raises(StatsError, match="must have shape \\(2, 3\\)"):
        chi_square_independence(
            [[1, 2], [3, 4]], row_labels=("a", "b"), column_labels=("x", "y", "z")
        )
    with pytest.raises(StatsError, match="counts"):
        chi_square_independence([[1, -2], [3, 4]], row_labels=("a", "b"), column_labels=("x", "y"))


# --------------------------------------------------------------------------- power


@pytest.mark.parametrize(("d", "n"), [(0.5, 64), (0.8, 26), (0.2, 394), (1.0, 17)])
def test_children_per_arm_match_the_standard_tables(d, n):
    # Cohen (1988) / G*Power, two-sided two-sample t-test, alpha .05, power .80.
    result = n_per_arm_for_power(d)
    assert result.n_per_arm == n
    assert result.achieved_power >= 0.8
    assert two_sample_power(d, n - 1) < 0.8
    assert n_per_arm_for_power(-d).n_per_arm == n


def test_power_is_the_noncentral_t_tail_mass():
    n, d = 30, 0.6
    df, critical = 2 * n - 2, scipy.stats.t.ppf(0.975, 2 * n - 2)
    nc = d * math.sqrt(n / 2)
    # scipy.stats.nct.sf(c, df, nc) + scipy.stats.nct.cdf(-c, df, nc)
    assert two_sample_power(d, n) == pytest.approx(
        scipy.stats.nct.sf(critical, df, nc) + scipy.stats.nct.cdf(-critical, df, nc)
    )


@settings(max_examples=25, deadline=None)
@given(st.floats(min_value=0.05, max_value=3.0))
def test_power_grows_with_n_and_the_answer_is_minimal(d):
    result = n_per_arm_for_power(d)
    assert two_sample_power(d, result.n_per_arm) >= 0.8
    if result.n_per_arm > 2:
        assert two_sample_power(d, result.n_per_arm - 1) < 0.8
    assert two_sample_power(d, result.n_per_arm + 5) >= two_sample_power(d, result.n_per_arm)


def test_power_refuses_zero_and_hopeless_effects():
    with pytest.raises(StatsError, match="finite, non-zero Cohen's d"):
        n_per_arm_for_power(0.0)
    with pytest.raises(StatsError, match=f"more than {MAX_N_PER_ARM:,} children per arm"):
        n_per_arm_for_power(1e-5)


# --------------------------------------------------------------------------- formatting


def test_numbers_are_written_like_the_paper():
    assert format_p(0.028) == "p = .028"
    assert format_p(0.0527) == "p = .053"
    assert format_p(0.0004) == "p < .001"
    assert format_p(1.0) == "p = 1.000"
    assert format_dof(26.0) == "26"
    assert format_dof(25.4712) == "25.47"
    assert format_unit(0.41) == ".41"
    assert format_unit(-0.08) == "-.08"
    assert format_unit(1.0) == "1.00"
