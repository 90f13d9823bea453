"""Help actions and robot utterances: plain data any robot or screen can render."""

from __future__ import annotations

from dataclasses import dataclass, replace
from enum import IntEnum
from typing import Literal


class HelpAction(IntEnum):
    """The tutor's help actions, numbered in the AT-POMDP parameter file's order."""

    NO_ACTION = 0
    INTERACTIVE_TUTORIAL = 1
    WORKED_EXAMPLE = 2
    HINT = 3
    THINK_ALOUD = 4
    BREAK = 5

    @property
    def label(self) -> str:
        """The parameter file's name for this action (``worked-example``)."""
        return self.name.lower().replace("_", "-")

    @classmethod
    def from_label(cls, label: str) -> HelpAction:
        try:
            return cls[label.upper().replace("-", "_")]
        except KeyError:
            raise ValueError(
                f"unknown help action {label!r}; known: {', '.join(a.label for a in cls)}"
            ) from None


#: What an utterance is part of, for a robot that says them differently: the greeting, a
#: question, feedback on an answer, help (hint, think-aloud, worked example, tutorial), the
#: tic-tac-toe game, the goodbye; ``None`` when not said (a test's lines, a resume).
UtteranceKind = Literal["greeting", "question", "feedback", "help", "game", "goodbye"]


@dataclass(frozen=True)
class Utterance:
    """One thing the robot says, with an optional gesture name (``nod``, ``point``, ``wave``...)
    and its :data:`UtteranceKind`."""

    text: str
    gesture: str | None = None
    kind: UtteranceKind | None = None

    def to_dict(self) -> dict[str, str | None]:
        return {"text": self.text, "gesture": self.gesture, "kind": self.kind}


def as_kind(kind: UtteranceKind, utterances: list[Utterance]) -> list[Utterance]:
    """The utterances marked as being of ``kind``."""
    return [replace(u, kind=kind) for u in utterances]
