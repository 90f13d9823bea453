"""The two help-selection policies of the study, and the pair the engine runs together.

Both conditions track the AT-POMDP belief and the fixed policy's progression at every
decision, so each decision records what the *other* condition would have chosen (the paper's
"85.4% of actions differed" measure) and researchers see the belief in both arms.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any

import numpy as np

from atpomdp.pomdp.model import TabularPOMDP
from atpomdp.pomdp.policy import Policy
from atpomdp.tutoring import rules
from atpomdp.tutoring.actions import HelpAction


@dataclass(frozen=True)
class DecisionContext:
    """What a policy may know when it chooses help before an attempt."""

    attempt: int  # 1, 2 or 3: the attempt about to be made
    elapsed_ms: int  # time since the session started
    session_ms: int  # the session's length


@dataclass(frozen=True)
class Decision:
    """The help chosen before one attempt, with what explains it."""

    action: HelpAction
    alternative_action: HelpAction  # what the other condition's policy would have chosen
    belief: list[float]  # the AT-POMDP belief over the 32 states at decision time
    action_values: list[float]  # one-step lookahead value of each action at that belief

    def to_dict(self) -> dict[str, Any]:
        return {
            "action": self.action.label,
            "alternative_action": self.alternative_action.label,
            "belief": self.belief,
            "action_values": self.action_values,
        }


@dataclass
class FixedPolicy:
    """The paper's fixed condition for one child: its state, with the rules of
    :func:`~atpomdp.tutoring.rules.fixed_choices` applied to a batch of one.

    After each wrong attempt the next help in :data:`~atpomdp.tutoring.rules.FIXED_PROGRESSION`
    (the last repeats); a right answer resets the progression; one break per session, given at
    the first wrong attempt after the session's halfway point (the break takes that attempt's
    turn and does not advance the progression). First attempts get no help.
    """

    halfway_fraction: float = 0.5
    next_help: int = 0
    break_given: bool = False

    def choose(self, context: DecisionContext) -> HelpAction:
        """The action for this context, without changing the policy's state."""
        if not rules.needs_help(context.attempt):
            return HelpAction.NO_ACTION
        actions, _ = rules.fixed_choices(
            np.array([self.next_help]),
            np.array([self.break_given]),
            np.array([context.elapsed_ms]),
            context.session_ms,
            self.halfway_fraction,
        )
        return HelpAction(int(actions[0]))

    def commit(self, action: HelpAction) -> None:
        """Advance the state as if ``action`` (the fixed policy's own choice) was given."""
        next_help, break_given = rules.fixed_after_help(
            np.array([self.next_help]), np.array([self.break_given]), np.array([int(action)])
        )
        self.next_help, self.break_given = int(next_help[0]), bool(break_given[0])

    def observe(self, correct: bool) -> None:
        self.next_help = int(
            rules.fixed_after_attempt(np.array([self.next_help]), np.array([correct]))[0]
        )

    def start_session(self) -> None:
        self.break_given = False

    def to_state(self) -> dict[str, Any]:
        return {"next_help": self.next_help, "break_given": self.break_given}

    @classmethod
    def from_state(cls, state: dict[str, Any], halfway_fraction: float = 0.5) -> FixedPolicy:
        return cls(halfway_fraction, int(state["next_help"]), bool(state["break_given"]))


@dataclass
class POMDPTutorPolicy:
    """A policy of the AT-POMDP (the toolkit's :class:`~atpomdp.pomdp.policy.Policy`; the tutor
    runs a :class:`~atpomdp.pomdp.policy.LookaheadPolicy` on the solver's proven lower bound)
    and one child's belief it acts on.

    Chooses the action with the highest of the policy's action values
    (:func:`~atpomdp.tutoring.rules.greedy_actions`), records every action's value so a
    researcher can see why, and updates the belief by
    :func:`~atpomdp.tutoring.rules.update_beliefs` (both with a batch of one).
    """

    model: TabularPOMDP
    policy: Policy
    belief: np.ndarray = field(init=False)

    def __post_init__(self) -> None:
        self.belief = np.array(self.model.b0, dtype=float)

    def reset(self, belief: np.ndarray) -> None:
        """Act on ``belief`` from now on; it must be a distribution over the model's states."""
        b = np.array(belief, dtype=float)
        if (
            b.shape != (self.model.n_states,)
            or not np.isfinite(b).all()
            or (b < 0).any()
            or abs(b.sum() - 1.0) > 1e-9
        ):
            raise ValueError(
                f"belief must be a distribution over {self.model.n_states} states; got {b}"
            )
        self.belief = b

    def values(self) -> np.ndarray:
        return self.policy.action_values(self.belief)

    def choose(self, context: DecisionContext) -> tuple[HelpAction, np.ndarray]:
        values = self.values()
        if not rules.needs_help(context.attempt):
            return HelpAction.NO_ACTION, values
        return HelpAction(int(rules.greedy_actions(values[None, :])[0])), values

    def observe(self, action: HelpAction, observation: str) -> np.ndarray:
        o = self.model.index("observation", observation)
        updated: np.ndarray = rules.update_beliefs(
            self.model, self.belief[None, :], np.array([int(action)]), np.array([o])
        )[0]
        self.belief = updated
        return updated


__all__ = [
    "Decision",
    "DecisionContext",
    "FixedPolicy",
    "POMDPTutorPolicy",
]
