"""The study's statistics: t-tests, effect sizes, chi-square and power, as one-row results.

Each test returns a frozen dataclass with documented fields (statistic, degrees of freedom,
p-value, confidence interval, effect size), so that the report and the tests read the same
object. Inputs are validated once: a sample too small for the test, a constant sample or a
non-finite value raise :class:`StatsError` with a message that says what is wrong, instead of
returning NaN.

Sign convention: every two-sample result is about ``a - b``. The study analysis passes the
fixed arm as ``a`` and the POMDP arm as ``b``, and the pretest as ``a`` and the posttest as
``b``, which gives the paper's signs (``t(26) = -2.326`` when the POMDP arm gains more).

The distributions are scipy.special's functions (``stdtr``/``stdtrit`` for Student's t,
``ndtri``, ``nctdtr``, ``chdtrc``), the same ones ``scipy.stats`` evaluates underneath, so the
analysis does not import ``scipy.stats``, which takes longer than the analysis of a small log.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import asdict, dataclass
from typing import Any, Literal

import numpy as np
from scipy import optimize, special

TTestKind = Literal["paired", "student", "welch"]

#: The most children per arm :func:`n_per_arm_for_power` searches before giving up.
MAX_N_PER_ARM = 100_000_000


class StatsError(ValueError):
    """A statistic cannot be computed on the data given (the message says why)."""


@dataclass(frozen=True)
class NotComputed:
    """A statistic the analysis could not compute, and why (shown in the report as such)."""

    test: str
    reason: str


# --------------------------------------------------------------------------- formatting


def format_p(p: float) -> str:
    """A p-value as the paper writes it: ``p = .028``, ``p < .001``."""
    if p < 0.001:
        return "p < .001"
    text = f"{p:.3f}"
    return f"p = {text.removeprefix('0')}"


def format_dof(dof: float) -> str:
    """Whole degrees of freedom without decimals (``26``), Welch's with two (``25.47``)."""
    return str(round(dof)) if abs(dof - round(dof)) < 1e-9 else f"{dof:.2f}"


def format_unit(x: float, digits: int = 2) -> str:
    """A value in [-1, 1] (a score, an nlg, a share) without its leading zero: ``.41``, ``-.08``."""
    text = f"{x:.{digits}f}"
    if text.startswith("0."):
        return text[1:]
    if text.startswith("-0."):
        return "-" + text[2:]
    return text


# --------------------------------------------------------------------------- descriptives


@dataclass(frozen=True)
class Descriptives:
    """Summary of one sample.

    n: number of values; mean; sd: sample standard deviation (ddof = 1), ``None`` below two
    values; sem: standard error of the mean (sd / sqrt(n)), ``None`` below two values.
    """

    n: int
    mean: float
    sd: float | None
    sem: float | None


def describe(values: Sequence[float] | np.ndarray, what: str = "sample") -> Descriptives:
    """Mean, SD and SEM of a sample of at least one finite value."""
    x = _finite_sample(values, what, minimum=1)
    if x.size < 2:
        return Descriptives(int(x.size), float(x.mean()), None, None)
    sd = float(x.std(ddof=1))
    return Descriptives(int(x.size), float(x.mean()), sd, sd / math.sqrt(x.size))


# --------------------------------------------------------------------------- t-tests


@dataclass(frozen=True)
class TTestResult:
    """One t-test, two-sided.

    Fields:
        test: ``paired`` (``ttest_rel``), ``student`` (independent, pooled variance) or
            ``welch`` (independent, unequal variances).
        statistic: t.
        dof: degrees of freedom (fractional for Welch).
        p_value: two-sided p-value.
        mean_a, mean_b: the two sample means (for a paired test, of the two measures).
        sd_a, sd_b: the two sample standard deviations (ddof = 1).
        mean_difference: mean(a) - mean(b).
        ci_low, ci_high: confidence interval of ``mean_difference`` at ``confidence``.
        confidence: level of both intervals (0.95).
        cohen_d: standardised difference. Independent: (mean_a - mean_b) / pooled SD (the
            same value for the Student and Welch rows). Paired: d_z = mean(a - b) / SD(a - b).
        hedges_g: ``cohen_d`` times the small-sample correction
            J = Gamma(df/2) / (sqrt(df/2) Gamma((df - 1)/2)), df = n_a + n_b - 2 (paired: n - 1);
            ``None`` when df < 2, where J is undefined (a paired test of 2 pairs).
        d_ci_low, d_ci_high: confidence interval of ``cohen_d``, by inverting the noncentral
            t distribution (Steiger and Fouladi), or by the normal approximation of Hedges and
            Olkin if the inversion fails numerically (``d_ci_method`` says which).
        n_a, n_b: sample sizes (equal for a paired test: the number of pairs).
    """

    test: TTestKind
    statistic: float
    dof: float
    p_value: float
    mean_a: float
    mean_b: float
    sd_a: float
    sd_b: float
    mean_difference: float
    ci_low: float
    ci_high: float
    confidence: float
    cohen_d: float
    hedges_g: float | None
    d_ci_low: float
    d_ci_high: float
    d_ci_method: str
    n_a: int
    n_b: int

    def apa(self) -> str:
        """The test as the paper writes it: ``t(26) = -2.326, p = .028``."""
        return f"t({format_dof(self.dof)}) = {self.statistic:.3f}, {format_p(self.p_value)}"

    def as_row(self) -> dict[str, Any]:
        return asdict(self)


def paired_ttest(
    a: Sequence[float] | np.ndarray, b: Sequence[float] | np.ndarray, *, confidence: float = 0.95
) -> TTestResult:
    """Paired t-test of ``a`` against ``b`` (one pair per student, in the same order)."""
    _check_confidence(confidence)
    x = _finite_sample(a, "first sample of the paired t-test", minimum=2)
    y = _finite_sample(b, "second sample of the paired t-test", minimum=2)
    if x.size != y.size:
        raise StatsError(
            "The paired t-test needs one value per pair in each sample. "
            f"Got {x.size} and {y.size} values instead."
        )
    diff = x - y
    if _is_constant(diff, scale=max(float(np.abs(x).max()), float(np.abs(y).max()))):
        raise StatsError(
            "The paired t-test is undefined when every difference is the same "
            f"(here all {float(diff[0]):g}): the SD of the differences is 0."
        )
    sd = float(diff.std(ddof=1))
    n = int(diff.size)
    df = n - 1
    mean_diff = float(diff.mean())
    se = sd / math.sqrt(n)
    t = mean_diff / se
    half = float(special.stdtrit(df, 0.5 + confidence / 2)) * se
    d = mean_diff / sd
    d_low, d_high, method = _d_interval(t, df, math.sqrt(n), d, n, n, confidence, paired=True)
    return TTestResult(
        test="paired",
        statistic=t,
        dof=float(df),
        p_value=_two_sided_p(t, df),
        mean_a=float(x.mean()),
        mean_b=float(y.mean()),
        sd_a=float(x.std(ddof=1)),
        sd_b=float(y.std(ddof=1)),
        mean_difference=mean_diff,
        ci_low=mean_diff - half,
        ci_high=mean_diff + half,
        confidence=confidence,
        cohen_d=d,
        hedges_g=d * hedges_correction(df) if df >= 2 else None,
        d_ci_low=d_low,
        d_ci_high=d_high,
        d_ci_method=method,
        n_a=n,
        n_b=n,
    )


def independent_ttest(
    a: Sequence[float] | np.ndarray,
    b: Sequence[float] | np.ndarray,
    *,
    equal_var: bool,
    confidence: float = 0.95,
) -> TTestResult:
    """Independent two-sample t-test: Student's (``equal_var=True``) or Welch's (``False``)."""
    _check_confidence(confidence)
    name = "Student" if equal_var else "Welch"
    x = _finite_sample(a, f"first sample of the {name} t-test", minimum=2)
    y = _finite_sample(b, f"second sample of the {name} t-test", minimum=2)
    n_a, n_b = int(x.size), int(y.size)
    var_a, var_b = float(x.var(ddof=1)), float(y.var(ddof=1))
    if _is_constant(x) and _is_constant(y):
        raise StatsError(
            f"The {name} t-test is undefined when both samples are constant "
            f"(here {float(x[0]):g} and {float(y[0]):g}): the SD is 0."
        )
    mean_diff = float(x.mean() - y.mean())
    pooled_df = n_a + n_b - 2
    pooled_sd = math.sqrt(((n_a - 1) * var_a + (n_b - 1) * var_b) / pooled_df)
    if equal_var:
        se = pooled_sd * math.sqrt(1 / n_a + 1 / n_b)
        df = float(pooled_df)
    else:
        va, vb = var_a / n_a, var_b / n_b
        se = math.sqrt(va + vb)
        df = (va + vb) ** 2 / (va**2 / (n_a - 1) + vb**2 / (n_b - 1))
    t = mean_diff / se
    half = float(special.stdtrit(df, 0.5 + confidence / 2)) * se
    d = mean_diff / pooled_sd
    scale = math.sqrt(1 / n_a + 1 / n_b)
    t_pooled = d / scale
    d_low, d_high, method = _d_interval(
        t_pooled, pooled_df, 1 / scale, d, n_a, n_b, confidence, paired=False
    )
    return TTestResult(
        test="student" if equal_var else "welch",
        statistic=t,
        dof=df,
        p_value=_two_sided_p(t, df),
        mean_a=float(x.mean()),
        mean_b=float(y.mean()),
        sd_a=float(x.std(ddof=1)),
        sd_b=float(y.std(ddof=1)),
        mean_difference=mean_diff,
        ci_low=mean_diff - half,
        ci_high=mean_diff + half,
        confidence=confidence,
        cohen_d=d,
        hedges_g=d * hedges_correction(pooled_df),
        d_ci_low=d_low,
        d_ci_high=d_high,
        d_ci_method=method,
        n_a=n_a,
        n_b=n_b,
    )


def hedges_correction(df: int) -> float:
    """Hedges' exact small-sample bias correction J(df) for a standardised mean difference."""
    if df < 2:
        raise StatsError(
            f"Hedges' correction needs at least 2 degrees of freedom. Got {df} instead."
        )
    return math.exp(special.gammaln(df / 2) - special.gammaln((df - 1) / 2)) / math.sqrt(df / 2)


def _two_sided_p(t: float, df: float) -> float:
    return float(2 * special.stdtr(df, -abs(t)))


def _d_interval(
    t: float,
    df: int,
    ncp_per_d: float,
    d: float,
    n_a: int,
    n_b: int,
    confidence: float,
    *,
    paired: bool,
) -> tuple[float, float, str]:
    """Confidence interval of d: the noncentrality parameters whose t distributions put the
    observed t at the upper and lower tail quantiles, divided by ``ncp_per_d``."""
    tail = (1 - confidence) / 2
    try:
        low = _noncentrality_for_cdf(t, df, 1 - tail)
        high = _noncentrality_for_cdf(t, df, tail)
        return low / ncp_per_d, high / ncp_per_d, "noncentral t"
    except (StatsError, ValueError, RuntimeError):
        if paired:
            se = math.sqrt(1 / n_a + d**2 / (2 * n_a))
        else:
            se = math.sqrt((n_a + n_b) / (n_a * n_b) + d**2 / (2 * (n_a + n_b)))
        z = float(special.ndtri(1 - tail))
        return d - z * se, d + z * se, "normal approximation"


def _noncentrality_for_cdf(t: float, df: int, target: float) -> float:
    """The noncentrality nc with P(T <= t | df, nc) = target (the cdf falls as nc grows)."""

    def gap(nc: float) -> float:
        return float(special.nctdtr(df, nc, t)) - target

    width = 2.0 + abs(t)
    for _ in range(60):
        low, high = t - width, t + width
        g_low, g_high = gap(low), gap(high)
        if not (math.isfinite(g_low) and math.isfinite(g_high)):
            break
        if g_low > 0 > g_high:
            return float(optimize.brentq(gap, low, high, xtol=1e-10))
        width *= 2
    raise StatsError(f"Could not invert the noncentral t distribution at t = {t:g}, df = {df}.")


# --------------------------------------------------------------------------- chi-square


@dataclass(frozen=True)
class ChiSquareResult:
    """Pearson's chi-square test of independence on a contingency table (no continuity
    correction, as ``scipy.stats.chi2_contingency(table, correction=False)``).

    Fields:
        statistic: chi-square.
        dof: (rows - 1) * (columns - 1), after dropping all-zero columns.
        p_value: upper-tail p-value.
        n_observations: the table's total count (here: help actions).
        n_reported: the N written in the report, ``chi2(dof, N = n_reported)``; the paper
            gives the number of students, not of actions.
        cramers_v: effect size sqrt(chi2 / (n_observations * (min(rows, columns) - 1))).
        row_labels, column_labels: the table's labels (kept columns only).
        observed, expected: counts, ``[row][column]``.
        dropped_columns: labels of columns that were zero in every row (they carry no
            information and would make an expected count 0).
        min_expected: the smallest expected count (the test is rough below 5).
    """

    statistic: float
    dof: int
    p_value: float
    n_observations: int
    n_reported: int
    cramers_v: float
    row_labels: tuple[str, ...]
    column_labels: tuple[str, ...]
    observed: tuple[tuple[int, ...], ...]
    expected: tuple[tuple[float, ...], ...]
    dropped_columns: tuple[str, ...]
    min_expected: float

    def apa(self) -> str:
        """As the paper writes it: ``chi2(5, N = 28) = 168.78, p < .001``."""
        return (
            f"χ²({self.dof}, N = {self.n_reported}) = {self.statistic:.2f}, "
            f"{format_p(self.p_value)}"
        )

    def as_row(self) -> dict[str, Any]:
        return {
            "statistic": self.statistic,
            "dof": self.dof,
            "p_value": self.p_value,
            "n_observations": self.n_observations,
            "n_reported": self.n_reported,
            "cramers_v": self.cramers_v,
            "min_expected": self.min_expected,
            "dropped_columns": ";".join(self.dropped_columns),
        }


def chi_square_independence(
    observed: Sequence[Sequence[int]] | np.ndarray,
    *,
    row_labels: Sequence[str],
    column_labels: Sequence[str],
    n_reported: int | None = None,
) -> ChiSquareResult:
    """Pearson's chi-square test of independence of a ``[row][column]`` table of counts."""
    table = np.asarray(observed, dtype=float)
    if table.ndim != 2 or table.shape != (len(row_labels), len(column_labels)):
        raise StatsError(
            f"The contingency table must have shape ({len(row_labels)}, {len(column_labels)}) "
            f"(rows x columns as labelled). Got shape {table.shape} instead."
        )
    if not np.all(np.isfinite(table)) or np.any(table < 0) or np.any(table != np.round(table)):
        raise StatsError(
            f"A contingency table holds counts (whole numbers >= 0). Got {table.tolist()} instead."
        )
    empty_rows = [label for label, row in zip(row_labels, table) if row.sum() == 0]
    if empty_rows:
        raise StatsError(
            f"Every row of the contingency table needs a count. Rows {empty_rows} are all 0."
        )
    keep = table.sum(axis=0) > 0
    kept = table[:, keep]
    if kept.shape[0] < 2 or kept.shape[1] < 2:
        raise StatsError(
            "The chi-square test needs at least 2 rows and 2 non-empty columns. "
            f"Got {kept.shape[0]} rows and {kept.shape[1]} non-empty columns instead."
        )
    row_sums = kept.sum(axis=1, keepdims=True)
    col_sums = kept.sum(axis=0, keepdims=True)
    total = float(kept.sum())
    expected = row_sums * col_sums / total
    statistic = float(((kept - expected) ** 2 / expected).sum())
    dof = (kept.shape[0] - 1) * (kept.shape[1] - 1)
    columns = [label for label, k in zip(column_labels, keep) if k]
    return ChiSquareResult(
        statistic=statistic,
        dof=dof,
        p_value=float(special.chdtrc(dof, statistic)),
        n_observations=int(total),
        n_reported=int(total) if n_reported is None else int(n_reported),
        cramers_v=math.sqrt(statistic / (total * (min(kept.shape) - 1))),
        row_labels=tuple(row_labels),
        column_labels=tuple(columns),
        observed=tuple(tuple(int(v) for v in row) for row in kept),
        expected=tuple(tuple(float(v) for v in row) for row in expected),
        dropped_columns=tuple(label for label, k in zip(column_labels, keep) if not k),
        min_expected=float(expected.min()),
    )


# --------------------------------------------------------------------------- power


@dataclass(frozen=True)
class PowerResult:
    """Sample size for a two-sided two-sample t-test with equal arms.

    Fields:
        effect_size: |Cohen's d| to detect.
        alpha: significance level.
        power: the power asked for.
        n_per_arm: the smallest number per arm whose power reaches ``power``.
        achieved_power: the power at ``n_per_arm`` (noncentral t, df = 2n - 2,
            noncentrality d * sqrt(n / 2)).
    """

    effect_size: float
    alpha: float
    power: float
    n_per_arm: int
    achieved_power: float

    def as_row(self) -> dict[str, Any]:
        return asdict(self)


def two_sample_power(effect_size: float, n_per_arm: int, *, alpha: float = 0.05) -> float:
    """Power of the two-sided Student t-test with ``n_per_arm`` in each arm at effect ``d``."""
    if n_per_arm < 2:
        raise StatsError(
            f"The power of a two-sample t-test needs at least 2 per arm. Got {n_per_arm} instead."
        )
    _check_probability("alpha", alpha)
    df = 2 * n_per_arm - 2
    critical = float(special.stdtrit(df, 1 - alpha / 2))
    noncentrality = abs(effect_size) * math.sqrt(n_per_arm / 2)
    return float(
        1.0
        - special.nctdtr(df, noncentrality, critical)
        + special.nctdtr(df, noncentrality, -critical)
    )


def n_per_arm_for_power(
    effect_size: float, *, alpha: float = 0.05, power: float = 0.8
) -> PowerResult:
    """The fewest children per arm for a two-sided two-sample t-test to detect ``effect_size``
    (Cohen's d) at ``alpha`` with at least ``power``: d = 0.5 needs 64 per arm."""
    _check_probability("alpha", alpha)
    _check_probability("power", power)
    d = abs(float(effect_size))
    if not math.isfinite(d) or d == 0.0:
        raise StatsError(
            f"The effect size to detect must be a finite, non-zero Cohen's d. Got {effect_size!r} "
            "instead."
        )
    # Start from the normal approximation, then step to the exact smallest n.
    z = float(special.ndtri(1 - alpha / 2) + special.ndtri(power))
    n = max(2, math.ceil(2 * (z / d) ** 2))
    if n > MAX_N_PER_ARM:
        raise StatsError(
            f"Detecting d = {d:.4g} would need more than {MAX_N_PER_ARM:,} children per arm "
            f"(about {n:,} by the normal approximation)."
        )
    while two_sample_power(d, n, alpha=alpha) < power:
        n += 1
    while n > 2 and two_sample_power(d, n - 1, alpha=alpha) >= power:
        n -= 1
    return PowerResult(
        effect_size=d,
        alpha=alpha,
        power=power,
        n_per_arm=n,
        achieved_power=two_sample_power(d, n, alpha=alpha),
    )


# --------------------------------------------------------------------------- validation


def _finite_sample(values: Sequence[float] | np.ndarray, what: str, *, minimum: int) -> np.ndarray:
    x = np.asarray(values, dtype=float)
    if x.ndim != 1:
        raise StatsError(
            f"The {what} must be a flat list of numbers. Got an array of shape {x.shape} instead."
        )
    if x.size < minimum:
        raise StatsError(f"The {what} needs at least {minimum} values. Got {x.size} instead.")
    bad = np.flatnonzero(~np.isfinite(x))
    if bad.size:
        raise StatsError(
            f"The {what} must hold finite numbers. Got {x[bad[0]]} at position {int(bad[0])} "
            "instead."
        )
    return x


def _is_constant(x: np.ndarray, scale: float | None = None) -> bool:
    """All values equal up to rounding (relative to the data's magnitude), where an SD of
    ~1e-17 from floating-point noise would otherwise give an absurd t."""
    magnitude = float(np.abs(x).max()) if scale is None else scale
    return float(np.ptp(x)) <= 1e-12 * magnitude


def _check_confidence(confidence: float) -> None:
    if not 0.0 < confidence < 1.0:
        raise StatsError(f"The 'confidence' level must be in (0, 1). Got {confidence!r} instead.")


def _check_probability(name: str, value: float) -> None:
    if not 0.0 < value < 1.0:
        raise StatsError(f"The '{name}' must be in (0, 1). Got {value!r} instead.")
