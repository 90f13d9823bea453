import math

import numpy as np
import pytest
import scipy.stats
from hypothesis import assume, given
from hypothesis import strategies as st

from atpomdp.tutoring.speed import (
    MAX_ATTEMPT_SECONDS,
    Speed,
    SpeedClassifier,
    SpeedSettings,
    classify_time,
    z_score,
)

times_strategy = st.lists(
    st.floats(min_value=0.5, max_value=600.0, allow_nan=False, allow_infinity=False),
    min_size=0,
    max_size=60,
)


def kept_times(earlier: np.ndarray) -> np.ndarray:
    """The times the rule's mean and std are over, by scipy: trimmed 10% a side past ten."""
    earlier = np.asarray(earlier, dtype=float)
    return np.sort(scipy.stats.trimboth(earlier, 0.1) if earlier.shape[0] > 10 else earlier)


def reference_z(earlier: list[float], t: float) -> float:
    """Independent computation of the deployed rule's z (no warm-up handling)."""
    a = np.asarray(earlier, dtype=float)
    if len(a) > 10:
        mean = scipy.stats.trim_mean(a, 0.1)
        std = np.std(scipy.stats.trimboth(a, 0.1))
    else:
        mean, std = np.mean(a), np.std(a)
    return (t - mean) / std


def test_speed_labels_match_the_model_observation_names():
    assert [s.label for s in Speed] == ["slow", "med", "fast"]
    assert [s.index for s in Speed] == [0, 1, 2]
    assert Speed.from_label("med") is Speed.MEDIUM
    with pytest.raises(ValueError, match="medium"):
        Speed.from_label("medium")


def test_first_ten_attempts_are_medium_whatever_their_time():
    speeds = SpeedClassifier()
    results = [speeds.record(t) for t in [1.0, 1000.0, 0.01, 5.0, 500.0, 2.0, 3.0, 900.0, 0.5, 4.0]]
    assert results == [Speed.MEDIUM] * 10
    assert not speeds.in_warmup
    assert speeds.z_score(3.0) is not None


def test_eleventh_attempt_uses_untrimmed_mean_and_population_std():
    earlier = [10.0, 12.0, 14.0, 16.0, 18.0, 20.0, 22.0, 24.0, 26.0, 28.0]
    speeds = SpeedClassifier(earlier)
    # np.mean(earlier) = 19.0, np.std(earlier) (ddof=0) = sqrt(33)
    assert speeds.z_score(40.0) == pytest.approx((40.0 - 19.0) / math.sqrt(33.0))
    assert speeds.z_score(40.0) == pytest.approx(reference_z(earlier, 40.0))


def test_trimming_matches_scipy_trim_mean_and_trimboth():
    rng = np.random.default_rng(7)
    for n in [11, 19, 20, 21, 37, 100]:
        earlier = rng.lognormal(3.0, 0.5, size=n)
        # scipy.stats.trimboth(earlier, 0.1): the times the rule's mean and std are taken over
        kept = np.sort(scipy.stats.trimboth(earlier, 0.1))
        assert kept.shape == (n - 2 * (n // 10),)
        for t in [5.0, 20.0, 60.0]:
            assert z_score(earlier, t) == pytest.approx((t - kept.mean()) / kept.std())
            assert z_score(earlier, t) == pytest.approx(reference_z(list(earlier), t))


def test_outliers_are_trimmed_away_once_there_are_more_than_ten():
    # 20 earlier times: int(0.1 * 20) = 2 cut from each end, so the two huge ones go.
    earlier = [20.0, 22.0] * 9 + [5000.0, 6000.0]
    # Without trimming, 40 s would look ordinary next to the 5000 s outliers.
    assert (
        classify_time(np.asarray(earlier), 40.0, SpeedSettings(trim_fraction=0.0)) is Speed.MEDIUM
    )
    # Trimmed, the two smallest (20 s) go as well: [20]*7 + [22]*9 remain, and 40 s is slow.
    assert classify_time(np.asarray(earlier), 40.0) is Speed.SLOW
    assert reference_z(earlier, 40.0) > 2.0


def test_thresholds_are_strict():
    # Earlier times with mean 10 and population std 1, both exact in floating point.
    earlier = [9.0, 11.0] * 5
    assert np.std(earlier) == 1.0 and np.mean(earlier) == 10.0
    speeds = SpeedClassifier(earlier)
    assert speeds.classify(12.0) is Speed.MEDIUM  # z == 2.0 is not > 2.0
    assert speeds.classify(12.5) is Speed.SLOW
    assert speeds.classify(9.0) is Speed.MEDIUM  # z == -1.0 is not < -1.0
    assert speeds.classify(8.5) is Speed.FAST


def test_zero_spread_is_decided_by_comparison_with_the_common_time():
    speeds = SpeedClassifier([0.1] * 15)
    assert speeds.classify(0.1) is Speed.MEDIUM
    assert speeds.classify(0.2) is Speed.SLOW
    assert speeds.classify(0.05) is Speed.FAST
    assert speeds.z_score(0.1) == 0.0
    assert speeds.z_score(0.2) == math.inf


def test_record_classifies_against_earlier_times_only():
    speeds = SpeedClassifier([9.0, 11.0] * 5)
    # Against the earlier times 100 s is slow; recording it must not soften its own z.
    assert speeds.classify(100.0) is Speed.SLOW
    assert speeds.record(100.0) is Speed.SLOW
    assert speeds.times[-1] == 100.0 and len(speeds.times) == 11


def test_state_round_trip_keeps_times_across_sessions():
    speeds = SpeedClassifier()
    for t in [3.0, 4.5, 6.0, 2.5, 8.0, 7.0, 5.5, 4.0, 3.5, 6.5, 5.0, 20.0]:
        speeds.record(t)
    restored = SpeedClassifier.from_state(speeds.to_state())
    assert restored.times == speeds.times
    for t in [1.0, 5.0, 30.0]:
        assert restored.classify(t) is speeds.classify(t)


@pytest.mark.parametrize("bad", [-1.0, math.nan, math.inf, "5", None, True])
def test_bad_times_are_rejected_with_the_value_named(bad):
    speeds = SpeedClassifier()
    with pytest.raises(ValueError, match="seconds"):
        speeds.record(bad)
    assert speeds.times == ()
    with pytest.raises(ValueError, match=r"times\[1\]"):
        SpeedClassifier([1.0, bad])


def test_bad_state_and_settings_are_rejected():
    with pytest.raises(ValueError, match="'times'"):
        SpeedClassifier.from_state({"times": 3})
    with pytest.raises(ValueError, match="'trim_fraction'"):
        SpeedSettings(trim_fraction=0.5)
    with pytest.raises(ValueError, match="'warmup_attempts'"):
        SpeedSettings(warmup_attempts=0)
    with pytest.raises(ValueError, match="fast_z"):
        SpeedSettings(slow_z=-2.0, fast_z=-1.0)


@given(earlier=times_strategy, t=st.floats(min_value=0.5, max_value=600.0), k=st.integers(-6, 6))
def test_classification_is_invariant_to_power_of_two_scaling(earlier, t, k):
    # Multiplying by 2**k is exact in floating point, so the z-score must be bit-identical.
    c = 2.0**k
    scaled = [c * x for x in earlier]
    assert classify_time(np.asarray(scaled), c * t) is classify_time(np.asarray(earlier), t)


@given(
    earlier=times_strategy,
    t=st.floats(min_value=0.5, max_value=600.0),
    c=st.floats(min_value=0.01, max_value=100.0),
)
def test_classification_is_invariant_to_any_positive_scaling_away_from_thresholds(earlier, t, c):
    z = z_score(np.asarray(earlier), t)
    if z is not None:
        ref = kept_times(np.asarray(earlier))
        # Scaling may merge two neighbouring floats; keep spreads well above rounding.
        assume(ref[0] == ref[-1] or ref[-1] - ref[0] > 1e-6 * ref[-1])
    if z is not None and math.isfinite(z):
        assume(min(abs(z - 2.0), abs(z + 1.0)) > 1e-6)
    if z is not None and not math.isfinite(z):
        assume(abs(t - kept_times(np.asarray(earlier))[0]) > 1e-6 * t)
    scaled = [c * x for x in earlier]
    assert classify_time(np.asarray(scaled), c * t) is classify_time(np.asarray(earlier), t)


@given(earlier=st.lists(st.floats(min_value=0.5, max_value=600.0), min_size=10, max_size=60))
def test_a_time_far_above_all_others_is_slow_after_warmup(earlier):
    # Values inside [lo, hi] have mean <= hi and population std <= (hi - lo) / 2, so
    # t = hi + 3 * (hi - lo) + 1 gives z > 6 (or an infinite z for a zero spread).
    lo, hi = min(earlier), max(earlier)
    t = hi + 3.0 * (hi - lo) + 1.0
    assert SpeedClassifier(earlier).classify(t) is Speed.SLOW


@given(
    earlier=st.lists(st.floats(min_value=0.5, max_value=600.0), max_size=9), t=st.floats(0.0, 1e6)
)
def test_anything_during_warmup_is_medium(earlier, t):
    assert SpeedClassifier(earlier).classify(t) is Speed.MEDIUM


@given(
    earlier=st.lists(st.floats(min_value=0.5, max_value=600.0), min_size=10, max_size=60),
    t=st.floats(0.5, 600.0),
)
def test_classification_agrees_with_the_scipy_reference(earlier, t):
    a = np.asarray(earlier)
    ref = kept_times(a)
    assume(ref[0] != ref[-1])
    z = reference_z(earlier, t)
    assume(min(abs(z - 2.0), abs(z + 1.0)) > 1e-9)
    expected = Speed.SLOW if z > 2.0 else Speed.FAST if z < -1.0 else Speed.MEDIUM
    assert classify_time(a, t) is expected


@pytest.mark.parametrize("seconds", [1e29, MAX_ATTEMPT_SECONDS + 0.001, float("inf"), -1.0])
def test_an_attempt_time_out_of_bounds_never_enters_the_childs_times(seconds: float) -> None:
    speeds = SpeedClassifier([10.0] * 12)
    with pytest.raises(ValueError, match="The 'seconds' of an attempt must be"):
        speeds.record(seconds)
    assert speeds.times == (10.0,) * 12
    assert speeds.record(MAX_ATTEMPT_SECONDS) is not None  # the bound itself is a time
