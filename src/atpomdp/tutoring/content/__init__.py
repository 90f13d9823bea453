"""Long-division content: problems, their exact steps, difficulty levels and problem banks."""

from atpomdp.tutoring.content.answers import NotAnAnswer, ParsedAnswer, check_answer, parse_answer
from atpomdp.tutoring.content.bank import (
    DEFAULT_SEED,
    ProblemBank,
    ProblemFileError,
    ProblemRecord,
    StepShape,
    comparable_problem,
    load_problems,
    step_shape,
)
from atpomdp.tutoring.content.division import (
    Box,
    BoxKind,
    DivisionProblem,
    DivisionStep,
    LongDivisionLayout,
    long_division_layout,
    long_division_steps,
)
from atpomdp.tutoring.content.levels import LEVELS, Level, generate, level_of, matches
from atpomdp.tutoring.content.word_problems import TEMPLATES, WordTemplate, render_word_problem

__all__ = [
    "DEFAULT_SEED",
    "LEVELS",
    "TEMPLATES",
    "Box",
    "BoxKind",
    "DivisionProblem",
    "DivisionStep",
    "Level",
    "LongDivisionLayout",
    "NotAnAnswer",
    "ParsedAnswer",
    "ProblemBank",
    "ProblemFileError",
    "ProblemRecord",
    "StepShape",
    "WordTemplate",
    "check_answer",
    "comparable_problem",
    "generate",
    "level_of",
    "load_problems",
    "long_division_layout",
    "long_division_steps",
    "matches",
    "parse_answer",
    "render_word_problem",
    "step_shape",
]
