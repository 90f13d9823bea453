"""The fixed condition's rules and the POMDP policy's choices, against REFERENCE.md."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given
from hypothesis import strategies as st

from atpomdp.domain.model import A0R, A0W, A1, A2, LAYOUT
from atpomdp.pomdp.policy import LookaheadPolicy
from atpomdp.tutoring.actions import HelpAction
from atpomdp.tutoring.policies import DecisionContext, FixedPolicy, POMDPTutorPolicy
from atpomdp.tutoring.rules import FIXED_PROGRESSION, attempt_kinds, carry_over_beliefs


def carry_over_belief(b: np.ndarray) -> np.ndarray:
    return carry_over_beliefs(b[None, :], LAYOUT)[0]


def attempt_kind(b: np.ndarray) -> int:
    return int(attempt_kinds(b[None, :], LAYOUT)[0])


SESSION = 15 * 60_000


def wrong(policy: FixedPolicy, attempt: int = 2, elapsed: int = 0) -> HelpAction:
    action = policy.choose(DecisionContext(attempt, elapsed, SESSION))
    policy.commit(action)
    policy.observe(False)
    return action


def test_fixed_progression_then_last_repeats() -> None:
    policy = FixedPolicy()
    got = [wrong(policy) for _ in range(6)]
    assert got == [
        HelpAction.THINK_ALOUD,
        HelpAction.HINT,
        HelpAction.WORKED_EXAMPLE,
        HelpAction.INTERACTIVE_TUTORIAL,
        HelpAction.INTERACTIVE_TUTORIAL,
        HelpAction.INTERACTIVE_TUTORIAL,
    ]


def test_right_answer_resets_to_think_aloud() -> None:
    policy = FixedPolicy()
    wrong(policy), wrong(policy)
    policy.observe(True)
    assert wrong(policy) is HelpAction.THINK_ALOUD


def test_first_attempt_gets_no_help() -> None:
    policy = FixedPolicy(next_help=2)
    assert policy.choose(DecisionContext(1, SESSION, SESSION)) is HelpAction.NO_ACTION


def test_one_break_at_first_wrong_after_halfway_per_session() -> None:
    policy = FixedPolicy()
    assert wrong(policy, elapsed=SESSION // 2 - 1) is HelpAction.THINK_ALOUD
    assert wrong(policy, elapsed=SESSION // 2) is HelpAction.BREAK
    # the break does not advance the progression, and comes once
    assert wrong(policy, elapsed=SESSION // 2 + 10) is HelpAction.HINT
    assert wrong(policy, elapsed=SESSION - 1) is HelpAction.WORKED_EXAMPLE
    policy.start_session()
    assert wrong(policy, elapsed=SESSION // 2) is HelpAction.BREAK


def test_fixed_state_round_trip() -> None:
    policy = FixedPolicy(next_help=3, break_given=True)
    assert FixedPolicy.from_state(policy.to_state()) == policy


@given(
    st.lists(st.floats(0, 1, allow_nan=False), min_size=32, max_size=32).filter(
        lambda x: sum(x) > 0
    )
)
def test_carry_over_moves_unfinished_attempts_to_a0w(weights: list[float]) -> None:
    b = np.array(weights) / sum(weights)
    out = carry_over_belief(b).reshape(-1, 4)
    before = b.reshape(-1, 4)
    assert out.sum() == pytest.approx(1.0)
    assert np.all(out[:, [A1, A2]] == 0.0)
    np.testing.assert_allclose(out[:, A0R], before[:, A0R])
    np.testing.assert_allclose(out[:, A0W], before[:, A0W] + before[:, A1] + before[:, A2])
    # knowledge and engagement marginals are untouched
    np.testing.assert_allclose(out.sum(axis=1), before.sum(axis=1))


def test_attempt_kind_is_known_and_raises_when_spread() -> None:
    b = np.zeros(32)
    b[[2, 10]] = 0.5
    assert attempt_kind(b) == A1
    b[3] = 0.5
    with pytest.raises(ValueError, match="spread"):
        attempt_kind(b / b.sum())


def test_pomdp_policy_takes_the_best_lookahead_action(paper_model, paper_policy) -> None:
    tutor = POMDPTutorPolicy(paper_model, LookaheadPolicy(paper_model, paper_policy))
    tutor.observe(HelpAction.NO_ACTION, "W-fast")  # now on a second attempt
    action, values = tutor.choose(DecisionContext(2, 0, SESSION))
    assert values.shape == (6,)
    assert action == HelpAction(int(np.argmax(values)))
    # each value is a one-step lookahead computed independently here
    b = tutor.belief
    for a in range(6):
        expected = paper_model.R_as[a] @ b
        for o in range(6):
            g = (b @ paper_model.T[a]) * paper_model.O[a, :, o]
            expected += paper_model.discount * np.max(paper_policy.alphas @ g)
        assert values[a] == pytest.approx(expected, rel=1e-12, abs=1e-9)
    first, _ = tutor.choose(DecisionContext(1, 0, SESSION))
    assert first is HelpAction.NO_ACTION


def test_fixed_progression_matches_reference_order() -> None:
    assert [a.label for a in FIXED_PROGRESSION] == [
        "think-aloud",
        "hint",
        "worked-example",
        "interactive-tutorial",
    ]
