"""A bounded fuzz campaign per parser, driven by hypothesis: every input is a valid result or
the parser's own error, within its memory budget and (generously) its time budget. Hypothesis draws
the seed and the
random choices of the mutations (so a failure shrinks to few, small edits), and also raw bytes.
The longer campaign, with the table, is ``python -m benchmarks fuzz``."""

from __future__ import annotations

import random

import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from benchmarks.fuzzing import CampaignResult, Target, mutate, run_one, targets

#: Inputs per parser in the suite: under a minute for all of them on a 2-core machine.
SUITE_INPUTS = 300
#: The suite is not a timing: on a busy shared machine it looks only for inputs that run away
#: (quadratic patterns, huge allocations), so its time budget is five times the benchmark's.
TIME_SCALE = 5.0

TARGETS = targets()


def _mutants(target: Target) -> st.SearchStrategy[bytes]:
    def edited(seed: bytes, rng: random.Random) -> bytes:
        return mutate(seed, rng, target.tokens, target.seeds)

    return st.one_of(
        st.builds(edited, st.sampled_from(target.seeds), st.randoms(use_true_random=False)),
        st.binary(max_size=256),
        st.sampled_from(target.seeds),
    )


@pytest.mark.parametrize("target", TARGETS, ids=lambda t: t.name)
def test_every_input_is_a_result_or_the_parsers_own_error(target: Target) -> None:
    result = CampaignResult(target.name)

    @settings(
        max_examples=SUITE_INPUTS,
        deadline=None,
        database=None,
        derandomize=True,
        suppress_health_check=[HealthCheck.too_slow, HealthCheck.data_too_large],
    )
    @given(_mutants(target))
    def one_input(data: bytes) -> None:
        before = (result.other_exception, result.over_budget)
        run_one(target, data, result, time_scale=TIME_SCALE)
        assert (result.other_exception, result.over_budget) == before, result.failures[-1]

    one_input()
    assert result.inputs >= SUITE_INPUTS  # hypothesis ran the whole campaign
    assert result.valid > 0 and result.own_error > 0  # and it reached both outcomes
