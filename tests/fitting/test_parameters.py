"""The free fields as an unconstrained vector: every vector is a valid parameter file."""

from __future__ import annotations

import numpy as np
from hypothesis import given, settings
from hypothesis import strategies as st
from hypothesis.extra.numpy import arrays

from atpomdp.domain import load_params
from atpomdp.fitting.parameters import FITTABLE_FIELDS, ParameterSpace

PAPER = load_params("paper")
SPACE = ParameterSpace(PAPER)


def test_the_start_vector_gives_the_start_file() -> None:
    fitted = SPACE.params(SPACE.theta0)
    for name in FITTABLE_FIELDS:
        assert np.allclose(getattr(fitted, name), getattr(PAPER, name), atol=1e-9), name
    assert fitted.action_rewards == PAPER.action_rewards and fitted.discount == PAPER.discount


@settings(max_examples=40, deadline=None)
@given(arrays(np.float64, SPACE.size, elements=st.floats(-12, 12)))
def test_any_vector_is_a_valid_parameter_file(theta: np.ndarray) -> None:
    params = SPACE.params(theta)  # validated: every base x multiplier product stays <= 1
    gains = np.outer(params.prob_knowledge_gain, params.action_prob_knowledge_gain_mult)
    assert gains.max() <= 1.0
    assert np.isclose(sum(params.prob_speeds_for_low_engagement), 1.0)
    initial = SPACE.initial_distribution(theta)
    assert np.allclose(initial.sum(axis=1), 1.0) and (initial >= 0).all()


@settings(max_examples=25, deadline=None)
@given(arrays(np.float64, SPACE.size, elements=st.floats(-6, 6)))
def test_a_file_read_back_has_the_entries_of_its_vector(theta: np.ndarray) -> None:
    # A truth or another start is compared with a fit on the fit's own scale.
    assert np.allclose(SPACE.natural_of(SPACE.params(theta)), SPACE.natural(theta), atol=1e-6)


def test_held_fields_and_anchors_are_not_in_the_vector() -> None:
    space = ParameterSpace(
        PAPER, free=["prob_correct_answer", "action_prob_knowledge_gain_mult"], initial="deployed"
    )
    assert space.size == 4 + 5  # four probabilities, five multipliers (no-action anchors)
    names = [name for name, _ in space.entry_names()]
    assert (
        "action_prob_knowledge_gain_mult[0]" not in names
        and "action_prob_knowledge_gain_mult[5]" in names
    )
    assert len(names) == space.n_file_parameters == 9


def test_the_differentiable_build_is_build_models() -> None:
    import autograd.numpy as anp

    from atpomdp.domain import build_model
    from atpomdp.domain.model import probability_arrays, transition_and_observation

    model = build_model(PAPER)
    T, O = transition_and_observation(probability_arrays(PAPER), anp)
    assert np.allclose(T, model.T, rtol=1e-14, atol=0) and np.array_equal(O, model.O)
