"""Children who follow the AT-POMDP exactly, logged as the tutor logs: for parameter recovery.

The study simulator's children (:mod:`atpomdp.study.student`) take their attempt times from a
classroom timing model, so their speed observations do not follow the model's O, and there
is no true value of the speed parameters to recover. These children do: each attempt's
hidden state moves by ``T[a]`` and its observation is drawn from ``O[a]``; the attempt's
seconds are then chosen so that the deployed speed rule classifies them as that speed
(during the rule's warm-up every time is medium, whatever was drawn, as for a real child).

Help: none before a first attempt (:func:`~atpomdp.tutoring.rules.needs_help`), a help action drawn
uniformly from the others
before a second or third one (a policy that shows every action, which identifiability
needs). Sessions have a fixed number of attempts; a session may end mid-problem, and the
next starts with the carry-over rule (:func:`~atpomdp.tutoring.rules.carry_over_attempts`).
Knowledge starts at the pretest level with probability
``pretest_accuracy``, else at another level at random; engagement starts high with
probability ``initial_engagement``.
"""

from __future__ import annotations

import numpy as np

from atpomdp.domain.model import A0R, StateLayout, build_model
from atpomdp.domain.params import ATPOMDPParams
from atpomdp.tutoring import rules
from atpomdp.tutoring.actions import HelpAction
from atpomdp.tutoring.events import Event, EventType

#: Median attempt time in seconds while the speed rule has no reference yet.
TYPICAL_SECONDS = 30.0
#: z-scores (before a little noise) at which the seconds of a slow, medium and fast attempt are
#: placed.
_SPEED_Z = np.array([3.0, 0.0, -1.5])  # in speed index order: slow, med, fast


def simulate_model_children(
    params: ATPOMDPParams,
    n_children: int,
    rng: np.random.Generator,
    *,
    sessions: int = 5,
    attempts_per_session: int = 20,
    pretest_accuracy: float = 0.7,
    initial_engagement: float = 0.8,
    speed: rules.SpeedSettings = rules.SpeedSettings(),
) -> list[Event]:
    """The event log of ``n_children`` children drawn from ``params``'s own T and O."""
    model = build_model(params)
    layout = StateLayout.of(params)
    n_k, n_sp = layout.n_knowledge, len(params.speed_obs)
    level = rng.integers(n_k, size=n_children)
    other = (level + rng.integers(1, n_k, size=n_children)) % n_k
    knowledge = np.where(rng.random(n_children) < pretest_accuracy, level, other)
    engaged = (rng.random(n_children) < initial_engagement).astype(np.int64)
    state = layout.index(knowledge, engaged, A0R)
    helps = np.arange(1, len(params.actions))
    width = sessions * attempts_per_session + 1
    history = np.full((n_children, width), np.inf)
    counts = np.zeros(n_children, dtype=np.int64)
    ids = [f"M{i:05d}" for i in range(n_children)]
    names = [f"{c}-{s}" for c in params.correctness_obs for s in params.speed_obs]
    events: list[list[Event]] = [[] for _ in range(n_children)]
    clock = 0
    for session in range(1, sessions + 1):
        if session > 1:
            k, e, attempt = layout.parts(state)
            state = layout.index(k, e, rules.carry_over_attempts(attempt))
        for i in range(n_children):
            data = {"pretest_level": int(level[i])} if session == 1 else {}
            events[i].append(
                Event(ids[i], "model", session, clock, EventType.SESSION_START, data=data)
            )
        for _ in range(attempts_per_session):
            clock += 1000
            attempt = layout.parts(state)[2]
            number = rules.ATTEMPT_NUMBER_OF_KIND[attempt]
            action = np.where(
                rules.needs_help(number), helps[rng.integers(len(helps), size=n_children)], 0
            )
            state = _draw(rng, model.T[action, state])
            drawn = _draw(rng, model.O[action, state])
            seconds = _seconds_for(history, counts, drawn % n_sp, rng, speed)
            recorded = rules.classify_speeds(history, counts, seconds, speed)
            history = rules.insert_times(history, seconds)
            counts += 1
            right = drawn < n_sp
            observed = rules.observation_indices(right, recorded, n_sp)
            for i in range(n_children):
                label = HelpAction(int(action[i])).label
                if action[i] != 0:
                    events[i].append(
                        Event(
                            ids[i],
                            "model",
                            session,
                            clock,
                            EventType.HELP_STARTED,
                            data={"action": label},
                        )
                    )
                kind = EventType.ATTEMPT_RIGHT if right[i] else EventType.ATTEMPT_WRONG
                events[i].append(
                    Event(
                        ids[i], "model", session, clock, kind, data={"seconds": float(seconds[i])}
                    )
                )
                events[i].append(
                    Event(
                        ids[i],
                        "model",
                        session,
                        clock,
                        EventType.OBSERVATION,
                        data={"observation": names[observed[i]], "action": label},
                    )
                )
    return [event for child in events for event in child]


def _draw(rng: np.random.Generator, rows: np.ndarray) -> np.ndarray:
    """One index per row of ``rows`` (N, K), each row a distribution."""
    cumulative = np.cumsum(rows, axis=1)
    u = rng.random(rows.shape[0]) * cumulative[:, -1]
    return np.minimum((u[:, None] >= cumulative).sum(axis=1), rows.shape[1] - 1)


def _seconds_for(
    history: np.ndarray,
    counts: np.ndarray,
    speeds: np.ndarray,
    rng: np.random.Generator,
    speed: rules.SpeedSettings,
) -> np.ndarray:
    """Attempt times (n,) the deployed rule classifies as ``speeds`` (any time in its warm-up).

    The rule's z-score is affine in the time, so its reference mean and spread are read off
    the z-scores of 0 s and 1 s, and the time placed at the wanted z.
    """
    n = counts.shape[0]
    z0 = rules.speed_z_scores(history, counts, np.zeros(n), speed)
    z1 = rules.speed_z_scores(history, counts, np.ones(n), speed)
    spread = 1.0 / (z1 - z0)
    mean = -z0 * spread
    target = _SPEED_Z[speeds] + rng.uniform(-0.3, 0.3, size=n)
    placed = np.maximum(mean + target * spread, 0.0)
    warmup = np.isnan(z0)
    return np.where(warmup, TYPICAL_SECONDS * rng.lognormal(0.0, 0.3, size=n), placed)


def random_truth(base: ATPOMDPParams, rng: np.random.Generator) -> ATPOMDPParams:
    """A random truth for parameter recovery: ``base`` with every probability moved on the logit
    scale (sd 0.3) and every free multiplier scaled (lognormal sd 0.2), redrawn until the
    parameter file's validation accepts it. The speed distributions and held fields stay."""
    while True:
        data = base.model_dump()
        for name in (
            "prob_engagement_loss",
            "prob_correct_answer",
            "prob_correct_answer_after_1_attempt",
            "prob_engagement_gain",
            "prob_knowledge_gain",
        ):
            p = np.asarray(data[name])
            data[name] = [
                float(x)
                for x in 1 / (1 + np.exp(-(np.log(p / (1 - p)) + rng.normal(0, 0.3, p.shape))))
            ]
        p = data["prob_drop_for_low_engagement"]
        data["prob_drop_for_low_engagement"] = float(
            1 / (1 + np.exp(-(np.log(p / (1 - p)) + rng.normal(0, 0.3))))
        )
        for name in ("action_prob_knowledge_gain_mult", "action_prob_engagement_gain_mult"):
            m = np.asarray(data[name])
            data[name] = [float(m[0])] + [
                float(x) for x in m[1:] * rng.lognormal(0, 0.2, len(m) - 1)
            ]
        try:
            return ATPOMDPParams.model_validate(data)
        except ValueError:
            continue
