"""Simulated students: the child's model, per-child variation, answers, times, tests and help
inputs."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from atpomdp.domain import build_model, load_params
from atpomdp.domain.model import A0R, A0W, A1, A2, NEXT_ATTEMPT_AFTER_WRONG
from atpomdp.study.student import (
    TEST_ACCURACY,
    TEST_STRATEGY,
    SimulatedStudent,
    StudentPopulation,
    draw_initial_states,
    draw_test_points,
    draw_traits,
    next_state_probabilities,
    plausible_wrong_answer,
    sample_next_states,
)
from atpomdp.study.timing import (
    TimingSettings,
    draw_attempt_seconds,
    draw_help_seconds,
    engaged_median,
)
from atpomdp.tutoring import rules
from atpomdp.tutoring.actions import HelpAction
from atpomdp.tutoring.assessment import knowledge_level_for_score
from atpomdp.tutoring.content.answers import check_answer, parse_answer
from atpomdp.tutoring.content.division import DivisionProblem
from atpomdp.tutoring.help.tictactoe import TicTacToeBreak
from atpomdp.tutoring.help.tutorial import InteractiveTutorial
from atpomdp.tutoring.speed import Speed, SpeedClassifier

VARIANT = load_params("variant")
PAPER = load_params("paper")
PROBLEM = DivisionProblem("p", 529, 4, 4)  # 132 R 1


def factored_row(traits, i: int, a: int, s: int) -> np.ndarray:
    """T[a, s, :] put together from the three factors (an independent assembly, by hand)."""
    k, rest = divmod(s, 8)
    e, att = divmod(rest, 4)
    p_k, p_e, p_r = next_state_probabilities(traits.subset(i), [k], [e], [att], [a])
    row = np.zeros(32)
    for k2 in range(4):
        for e2 in range(2):
            weight = p_k[0, k2] * (p_e[0] if e2 == 1 else 1.0 - p_e[0])
            row[k2 * 8 + e2 * 4 + A0R] += weight * p_r[0]
            row[k2 * 8 + e2 * 4 + NEXT_ATTEMPT_AFTER_WRONG[att]] += weight * (1.0 - p_r[0])
    return row


@settings(max_examples=10, deadline=None)
@given(
    seed=st.integers(0, 2**32 - 1),
    variation=st.floats(0.0, 0.9),
    preset=st.sampled_from(["paper", "variant"]),
)
def test_factored_transition_is_the_childs_build_model_transition(
    seed: int, variation: float, preset: str
) -> None:
    population = StudentPopulation.from_preset(preset, variation=variation)
    traits = draw_traits(population, np.random.default_rng(seed), 2)
    for i in range(2):
        model = build_model(traits.params_of(i, population.params))  # validates the child's rows
        for a in range(6):
            for s in range(32):
                np.testing.assert_allclose(
                    factored_row(traits, i, a, s), model.T[a, s], rtol=0, atol=1e-12
                )


def test_no_variation_gives_every_child_the_preset() -> None:
    population = StudentPopulation(VARIANT, variation=0.0)
    traits = draw_traits(population, np.random.default_rng(0), 3)
    for i in range(3):
        child = traits.params_of(i, VARIANT)
        assert child == VARIANT
    assert build_model(traits.params_of(0, VARIANT)).allclose(build_model(VARIANT), atol=0.0)


def test_child_probabilities_are_drawn_around_the_preset_with_the_documented_spread() -> None:
    variation = 0.2
    n = 40_000
    traits = draw_traits(StudentPopulation(PAPER, variation=variation), np.random.default_rng(1), n)
    cases = [
        (traits.correct_first[:, 2], PAPER.prob_correct_answer[2], 1.0),
        (traits.engagement_loss[:, 0], PAPER.prob_engagement_loss[0], 1.0),
        (traits.drop_low, PAPER.prob_drop_for_low_engagement, 1.0),
        (
            traits.knowledge_gain[:, 1],
            PAPER.prob_knowledge_gain[1],
            1.0 / max(PAPER.action_prob_knowledge_gain_mult),
        ),
        (
            traits.engagement_gain[:, 3],
            PAPER.prob_engagement_gain[3],
            1.0 / max(PAPER.action_prob_engagement_gain_mult),
        ),
    ]
    for draws, p, cap in cases:
        q = p / cap
        variance = variation**2 * q * (1 - q) * cap**2  # the module's documented variance
        assert abs(draws.mean() - p) < 5 * np.sqrt(variance / n)
        assert draws.var() == pytest.approx(variance, rel=0.05)
        assert draws.min() >= 0.0 and draws.max() <= cap
    # every gain times every multiplier stays a probability
    assert (traits.knowledge_gain.max() * max(PAPER.action_prob_knowledge_gain_mult)) <= 1.0
    assert (traits.engagement_gain.max() * max(PAPER.action_prob_engagement_gain_mult)) <= 1.0
    # the action multipliers are the preset's for every child
    np.testing.assert_array_equal(traits.knowledge_gain_mult, PAPER.action_prob_knowledge_gain_mult)


def test_initial_states_follow_the_population() -> None:
    population = StudentPopulation(
        VARIANT, initial_knowledge=(0.1, 0.2, 0.3, 0.4), initial_engagement=0.25
    )
    knowledge, engagement = draw_initial_states(population, np.random.default_rng(2), 20_000)
    shares = np.bincount(knowledge, minlength=4) / knowledge.size
    np.testing.assert_allclose(shares, [0.1, 0.2, 0.3, 0.4], atol=0.015)
    assert engagement.mean() == pytest.approx(0.25, abs=0.015)


def test_sampled_next_states_follow_the_model_row() -> None:
    population = StudentPopulation(PAPER, variation=0.0)
    n = 40_000
    traits = draw_traits(population, np.random.default_rng(3), n)
    rng = np.random.default_rng(4)
    k, e, att = np.full(n, 1), np.full(n, 0), np.full(n, A1)
    k2, e2, att2 = sample_next_states(rng, traits, k, e, att, np.full(n, int(HelpAction.BREAK)))
    states = (k2 * 2 + e2) * 4 + att2
    expected = build_model(PAPER).T[int(HelpAction.BREAK), (1 * 2 + 0) * 4 + A1]
    observed = np.bincount(states, minlength=32) / n
    np.testing.assert_allclose(observed, expected, atol=4 * np.sqrt(0.25 / n))


@settings(max_examples=200, deadline=None)
@given(dividend=st.integers(1, 99_999), divisor=st.integers(1, 12), seed=st.integers(0, 2**32 - 1))
def test_wrong_answers_are_plausible_readable_and_wrong(
    dividend: int, divisor: int, seed: int
) -> None:
    problem = DivisionProblem("x", dividend, divisor, 3)
    text, kind = plausible_wrong_answer(problem, np.random.default_rng(seed))
    answer = parse_answer(text)
    assert not check_answer(problem, text)
    if kind == "quotient-digit":
        assert answer.remainder == problem.remainder
        difference = abs(answer.quotient - problem.quotient)
        assert difference in {10**p for p in range(len(str(problem.quotient)))}
    elif kind == "remainder":
        assert answer.quotient == problem.quotient and 0 <= answer.remainder < divisor
    elif kind == "forgot-remainder":
        assert problem.remainder > 0 and answer == parse_answer(str(problem.quotient))
    else:
        assert kind == "quotient" and abs(answer.quotient - problem.quotient) == 1


def test_wrong_answer_kinds_all_occur() -> None:
    rng = np.random.default_rng(5)
    kinds = {plausible_wrong_answer(PROBLEM, rng)[1] for _ in range(200)}
    assert kinds == {"quotient-digit", "remainder", "forgot-remainder", "quotient"}


def test_a_student_needs_a_seed_and_is_deterministic_for_one() -> None:
    population = StudentPopulation(VARIANT)
    with pytest.raises(ValueError, match="seed"):
        SimulatedStudent(population).reset()

    def trajectory(seed: int) -> list:
        child = SimulatedStudent(population, seed=seed)
        observation, info = child.reset()
        steps = [
            child.step(HelpAction.NO_ACTION if i % 3 == 0 else HelpAction.HINT, PROBLEM)
            for i in range(30)
        ]
        return [
            observation["pretest"],
            info["state"],
            [(a, s, i["state"]) for a, s, i in steps],
            child.help_seconds(HelpAction.HINT),
        ]

    assert trajectory(11) == trajectory(11)
    assert trajectory(11) != trajectory(12)


def test_step_answers_right_with_the_models_probability() -> None:
    # variant's prob_correct_answer[2] = 0.8 (first attempt, engaged); after a first attempt 0.6.
    child = SimulatedStudent(StudentPopulation(VARIANT, variation=0.0), seed=6)
    child.reset()
    rights = {A0R: [], A1: []}
    for _ in range(3000):
        for attempt in (A0R, A1):
            child.knowledge, child.engagement, child.attempt = 2, 1, attempt
            answer, seconds, info = child.step(HelpAction.NO_ACTION, PROBLEM)
            rights[attempt].append(info["correct"])
            assert info["correct"] == (answer == PROBLEM.answer_text) == (info["attempt"] == A0R)
            assert info["correct"] or info["attempt"] == NEXT_ATTEMPT_AFTER_WRONG[attempt]
    for attempt, p in (
        (A0R, VARIANT.prob_correct_answer[2]),
        (A1, VARIANT.prob_correct_answer_after_1_attempt[2]),
    ):
        assert np.mean(rights[attempt]) == pytest.approx(p, abs=4 * np.sqrt(p * (1 - p) / 3000))


def test_disengagement_cuts_accuracy_by_the_drop_factor() -> None:
    child = SimulatedStudent(StudentPopulation(VARIANT, variation=0.0), seed=7)
    child.reset()
    rights = []
    for _ in range(4000):
        child.knowledge, child.engagement, child.attempt = 3, 0, A0W
        rights.append(child.step(HelpAction.NO_ACTION, PROBLEM)[2]["correct"])
    p = VARIANT.prob_correct_answer[3] * VARIANT.prob_drop_for_low_engagement  # 0.95 * 0.2
    assert np.mean(rights) == pytest.approx(p, abs=4 * np.sqrt(p * (1 - p) / 4000))


def test_a_new_session_starts_a_new_problem() -> None:
    np.testing.assert_array_equal(
        rules.carry_over_attempts(np.array([A0R, A0W, A1, A2])), [A0R, A0W, A0W, A0W]
    )
    child = SimulatedStudent(StudentPopulation(VARIANT), seed=8)
    child.reset()
    child.attempt = A2
    child.begin_session()
    assert child.attempt == A0W


def test_engaged_times_centre_on_the_childs_level_time_and_help_takes_its_time() -> None:
    timing = TimingSettings()
    rng = np.random.default_rng(9)
    n = 20_000
    pace = np.full(n, 1.3)
    engaged = draw_attempt_seconds(
        rng, pace, np.full(n, 4), np.zeros(n, bool), np.ones(n, bool), timing
    )
    assert np.median(engaged) == pytest.approx(timing.level_seconds[3] * 1.3, rel=0.03)
    assert np.log(engaged).std() == pytest.approx(timing.attempt_sigma, rel=0.05)
    retry = draw_attempt_seconds(
        rng, pace, np.full(n, 4), np.ones(n, bool), np.ones(n, bool), timing
    )
    assert np.median(retry) == pytest.approx(
        timing.level_seconds[3] * 1.3 * timing.retry_factor, rel=0.03
    )
    disengaged = draw_attempt_seconds(
        rng, pace, np.full(n, 4), np.zeros(n, bool), np.zeros(n, bool), timing
    )
    median = float(engaged_median(1.3, 4, False, timing))
    rapid = disengaged < median / 3
    off_task = disengaged > median * 1.5
    assert rapid.mean() == pytest.approx(timing.rapid_guess_share, abs=0.02)
    assert off_task.mean() == pytest.approx(1 - timing.rapid_guess_share, abs=0.03)
    for action in HelpAction:
        seconds = draw_help_seconds(rng, np.full(n, int(action)), timing)
        assert np.median(seconds) == pytest.approx(
            max(timing.help_seconds[action], timing.minimum_seconds), rel=0.03
        )
    assert (
        timing.help_seconds[HelpAction.INTERACTIVE_TUTORIAL]
        > 4 * timing.help_seconds[HelpAction.HINT]
    )


def test_the_engines_speed_rule_sees_disengaged_children_as_fast_or_slow() -> None:
    child = SimulatedStudent(StudentPopulation(VARIANT), seed=10)
    child.reset()
    problem = DivisionProblem("q", 84, 4, 2)
    history: list[float] = []
    while len(history) < 40:  # the classifier learns the child's engaged times
        child.knowledge, child.engagement, child.attempt = 2, 1, A0R
        _, seconds, info = child.step(HelpAction.NO_ACTION, problem)
        if info["engagement"] == 1:
            history.append(seconds)
    classifier = SpeedClassifier(history)
    speeds: dict[int, list[Speed]] = {0: [], 1: []}
    for engagement in (0, 1) * 400:
        child.knowledge, child.engagement, child.attempt = 2, engagement, A0R
        _, seconds, info = child.step(HelpAction.NO_ACTION, problem)
        speeds[info["engagement"]].append(
            classifier.classify(seconds)
        )  # time follows the new engagement
    off_medium = {e: np.mean([s is not Speed.MEDIUM for s in v]) for e, v in speeds.items()}
    assert off_medium[0] > 0.6 and off_medium[1] < 0.3
    assert {Speed.FAST, Speed.SLOW} <= set(speeds[0])


def test_test_points_by_knowledge_follow_the_documented_probabilities() -> None:
    population = StudentPopulation(VARIANT)
    n = 5000
    rng = np.random.default_rng(11)
    for k in range(4):
        accuracy, strategy = draw_test_points(rng, np.full(n, k), population)
        assert accuracy.shape == strategy.shape == (n, 8)
        assert accuracy.mean() == pytest.approx(TEST_ACCURACY[k], abs=0.015)
        assert strategy.mean() == pytest.approx(TEST_STRATEGY[k], abs=0.015)
        scores = (accuracy.sum(axis=1) + strategy.sum(axis=1)) / 16
        levels = np.array([knowledge_level_for_score(s) for s in scores])
        assert (levels == k).mean() > 0.5  # the pretest level is right more often than not


def test_tutorial_entries_are_right_at_the_step_accuracy() -> None:
    child = SimulatedStudent(StudentPopulation(VARIANT, variation=0.0), seed=12)
    child.reset()
    child.knowledge = 1
    tutorial = InteractiveTutorial(PROBLEM, DivisionProblem("e", 612, 6, 4))
    view = tutorial.view()
    expected = tutorial.current_box.value
    entries = [child.tutorial_entry(view) for _ in range(4000)]
    right = np.mean([e == str(expected) for e in entries])
    assert right == pytest.approx(child.population.tutorial_step_accuracy[1], abs=0.03)
    assert all(int(e) >= 0 for e in entries)
    # a child drives a whole tutorial to its end through the activity's own checks
    while not tutorial.finished:
        tutorial.submit(child.tutorial_entry(tutorial.view()))
    assert tutorial.summary()["boxes_done"] == tutorial.n_boxes


def test_tictactoe_moves_are_legal_and_a_skilled_child_takes_a_win() -> None:
    child = SimulatedStudent(StudentPopulation(VARIANT, tictactoe_skill=1.0), seed=13)
    child.reset()
    view = {
        "cells": ["X", "X", None, "O", "O", None, None, None, None],
        "legal_moves": [2, 5, 6, 7, 8],
    }
    assert child.tictactoe_move(view) == "2"
    for game in range(20):
        activity = TicTacToeBreak(game)
        while not activity.finished:
            move = child.tictactoe_move(activity.view())
            assert int(move) in activity.view()["legal_moves"]
            activity.submit(move)
        assert activity.summary()["result"] in ("child", "robot", "draw")


@pytest.mark.parametrize(
    ("settings", "field"),
    [
        ({"variation": 1.0}, "variation"),
        ({"initial_knowledge": (0.5, 0.5, 0.5, 0.5)}, "initial_knowledge"),
        ({"initial_knowledge": (1.0,)}, "initial_knowledge"),
        ({"test_accuracy": (0.1, 0.2, 1.2, 0.3)}, "test_accuracy"),
        ({"initial_engagement": -0.1}, "initial_engagement"),
    ],
)
def test_population_settings_are_validated_with_the_field_named(settings: dict, field: str) -> None:
    with pytest.raises(ValueError, match=f"'{field}'"):
        StudentPopulation(VARIANT, **settings)


def test_timing_settings_are_validated_with_the_field_named() -> None:
    with pytest.raises(ValueError, match="'help_seconds"):
        TimingSettings(help_seconds=(1.0, 2.0))
    with pytest.raises(ValueError, match="'retry_factor'"):
        TimingSettings(retry_factor=0.0)
    with pytest.raises(ValueError, match="'rapid_guess_share'"):
        TimingSettings(rapid_guess_share=1.5)
