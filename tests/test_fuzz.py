"""A bounded fuzz campaign per parser: every input is a valid result or the parser's own error,
within its time and memory budget (the longer campaign is ``python -m benchmarks fuzz``)."""

from __future__ import annotations

import pytest

from benchmarks.fuzzing import Target, campaign, targets

#: Inputs per parser in the suite: about 60 s for all of them on a 2-core machine.
SUITE_INPUTS = 400


@pytest.mark.parametrize("target", targets(), ids=lambda t: t.name)
def test_every_input_is_a_result_or_the_parsers_own_error(target: Target) -> None:
    result = campaign(target, SUITE_INPUTS, seed=20191)
    assert result.inputs == SUITE_INPUTS
    assert result.valid > 0 and result.own_error > 0  # the campaign reached both outcomes
    assert (result.other_exception, result.over_budget) == (0, 0), result.failures
