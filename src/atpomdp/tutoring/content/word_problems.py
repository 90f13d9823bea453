"""Word-problem templates: a division told as a short everyday story ending in a question.

When the division has a remainder the question also asks what is left over, so the expected
answer (``16 R 1``) makes sense in the story.
"""

from __future__ import annotations

from dataclasses import dataclass

#: First names the stories use, picked by the variant.
NAMES = ("Maya", "Leo", "Aisha", "Sam", "Noor", "Ben", "Priya", "Tom")


@dataclass(frozen=True)
class WordTemplate:
    """One story; ``{dividend}``, ``{divisor}`` and ``{name}`` are filled in.

    ``max_dividend`` keeps stories sensible (nobody shares 48000 sweets); ``None`` means any
    size fits the story.
    """

    context: str
    story: str
    question: str
    leftover_question: str
    max_dividend: int | None = 999

    def render(self, dividend: int, divisor: int, name: str) -> str:
        question = self.leftover_question if dividend % divisor else self.question
        fields = {"dividend": dividend, "divisor": divisor, "name": name}
        return f"{self.story.format(**fields)} {question.format(**fields)}"


TEMPLATES: tuple[WordTemplate, ...] = (
    WordTemplate(
        "sharing sweets",
        "{name} has {dividend} sweets to share equally between {divisor} friends.",
        "How many sweets does each friend get?",
        "How many sweets does each friend get, and how many are left over?",
    ),
    WordTemplate(
        "packing boxes",
        "A baker has baked {dividend} cupcakes and packs them in boxes of {divisor}.",
        "How many boxes does the baker fill?",
        "How many boxes can the baker fill, and how many cupcakes are left over?",
    ),
    WordTemplate(
        "teams",
        "On sports day, {dividend} children are split into {divisor} teams of the same size.",
        "How many children are in each team?",
        "How many children are in each team, and how many children are left over?",
    ),
    WordTemplate(
        "sticker album",
        "{name} is putting {dividend} stickers into an album, {divisor} stickers on each page.",
        "How many pages does {name} fill?",
        "How many pages can {name} fill, and how many stickers are left over?",
    ),
    WordTemplate(
        "marbles in bags",
        "{name} puts {dividend} marbles into {divisor} bags, the same number in each bag.",
        "How many marbles go in each bag?",
        "How many marbles go in each bag, and how many are left over?",
    ),
    WordTemplate(
        "stadium seats",
        "A stadium has {dividend} seats arranged in rows of {divisor}.",
        "How many rows of seats are there?",
        "How many full rows are there, and how many seats are left over?",
        max_dividend=None,
    ),
    WordTemplate(
        "bottle caps",
        "A school collected {dividend} bottle caps and shares them equally between {divisor} "
        "classes.",
        "How many bottle caps does each class get?",
        "How many bottle caps does each class get, and how many are left over?",
        max_dividend=None,
    ),
    WordTemplate(
        "egg cartons",
        "A farm collected {dividend} eggs and packs them in cartons of {divisor}.",
        "How many cartons does the farm fill?",
        "How many cartons can the farm fill, and how many eggs are left over?",
        max_dividend=None,
    ),
)


def templates_for(dividend: int) -> tuple[WordTemplate, ...]:
    """The templates whose story suits a dividend of this size."""
    return tuple(t for t in TEMPLATES if t.max_dividend is None or dividend <= t.max_dividend)


def render_word_problem(dividend: int, divisor: int, variant: int = 0) -> str:
    """The division as a story with a question; ``variant`` picks the story and the name."""
    if isinstance(dividend, bool) or not isinstance(dividend, int) or dividend < 1:
        raise ValueError(
            f"The 'dividend' of a word problem must be a positive integer. Got {dividend!r} "
            "instead."
        )
    if isinstance(divisor, bool) or not isinstance(divisor, int) or divisor < 2:
        raise ValueError(
            f"The 'divisor' of a word problem must be an integer of at least 2. Got {divisor!r} "
            "instead."
        )
    if isinstance(variant, bool) or not isinstance(variant, int) or variant < 0:
        raise ValueError(
            f"The 'variant' of a word problem must be a non-negative integer. Got {variant!r} "
            "instead."
        )
    suitable = templates_for(dividend)
    template = suitable[variant % len(suitable)]
    name = NAMES[(variant // len(suitable)) % len(NAMES)]
    return template.render(dividend, divisor, name)
