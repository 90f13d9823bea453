"""Event logs into (action, observation) steps with the deployed rules."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from atpomdp.domain import load_params
from atpomdp.fitting.sequences import ATTEMPT, NEW_SESSION, FitDataError, sequences_from_events
from atpomdp.study.design import StudyConfig
from atpomdp.study.simulate import run_study
from atpomdp.tutoring.events import EventType


@pytest.fixture(scope="module")
def engine_events(paper_policy):
    """A small study through the real TutorSession (reference engine), as it logs."""
    config = StudyConfig(per_arm=3, sessions=2, minutes=6, engine="reference", workers=1, seed=4)
    return run_study(config, policy=paper_policy).events


def test_a_tutor_log_is_rebuilt_as_the_tutor_observed_it(engine_events, paper_params) -> None:
    # sequences_from_events checks every rebuilt observation and action against the tutor's
    # own observation events and raises on the first difference.
    seqs = sequences_from_events(engine_events, paper_params)
    attempts = [
        e for e in engine_events if e.type in (EventType.ATTEMPT_RIGHT, EventType.ATTEMPT_WRONG)
    ]
    assert seqs.n_attempts == len(attempts)
    assert len(seqs) == 6
    assert ((seqs.step == NEW_SESSION).sum(axis=1) == 1).all()  # two sessions: one carry-over
    first_ten = [np.flatnonzero(row == ATTEMPT)[:10] for row in seqs.step]
    assert all(not seqs.speed_known[i, cols].any() for i, cols in enumerate(first_ten))
    helped = seqs.action[seqs.step == ATTEMPT]
    assert (helped > 0).any() and (helped == 0).any()


def test_a_log_made_with_another_speed_rule_is_refused(engine_events, paper_params) -> None:
    index = next(
        i for i, e in enumerate(engine_events) if e.type is EventType.OBSERVATION and i > 200
    )
    event = engine_events[index]
    flipped = "R-slow" if event.data["observation"] != "R-slow" else "R-fast"
    tampered = list(engine_events)
    tampered[index] = dataclasses.replace(event, data={**event.data, "observation": flipped})
    with pytest.raises(
        FitDataError, match=rf"Child '{event.student_id}', attempt \d+ \(session \d\)"
    ):
        sequences_from_events(tampered, paper_params)


def test_a_child_without_a_pretest_level_is_refused(engine_events, paper_params) -> None:
    child = engine_events[0].student_id
    stripped = [
        dataclasses.replace(e, data={})
        if e.student_id == child and e.type in (EventType.SESSION_START, EventType.PRETEST)
        else e
        for e in engine_events
        if not (e.student_id == child and e.type is EventType.PRETEST)
    ]
    with pytest.raises(FitDataError, match=rf"Child '{child}' has neither a 'pretest_level'"):
        sequences_from_events(stripped, paper_params)


def test_an_empty_log_is_refused() -> None:
    with pytest.raises(FitDataError, match="empty"):
        sequences_from_events([], load_params("paper"))
