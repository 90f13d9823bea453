"""The break: a quick game of tic-tac-toe between the child (X, moves first) and the robot (O).

Cells are numbered 0-8 row by row::

    0 | 1 | 2
    3 | 4 | 5
    6 | 7 | 8

The robot plays sensibly but can be beaten, so the break stays fun:

1. it completes a line of its own when it can (always);
2. otherwise, when the child has two in a line, it blocks, except that with probability
   ``blunder_probability`` (default 0.3) it plays a uniformly random legal move that does *not*
   block (if every legal move blocks, it blocks);
3. otherwise it plays a move that cannot lose against best play, preferring the centre, then a
   corner, then an edge, and choosing at random among equally preferred cells.

Step 3 looks ahead (full game-tree search, tiny for this board) because a plain "centre, then
corners" preference loses to the child taking two opposite corners; with the look-ahead a
robot that never blunders can never be beaten, and every child win comes from a missed block.

After a break the child returns to the same problem; the session engine says so.
"""

from __future__ import annotations

import re
from collections.abc import Sequence
from functools import cache
from typing import Any, Literal

import numpy as np

from atpomdp.tutoring.actions import HelpAction, Utterance
from atpomdp.tutoring.help.base import Feedback, HelpActivity, InvalidHelpInput
from atpomdp.tutoring.script import CELEBRATE, NOD, POINT, THINK

Mark = Literal["X", "O"]
Result = Literal["child", "robot", "draw"]
#: A board: 9 cells, row by row; each "X", "O" or None (empty).
Cells = tuple[Mark | None, ...]

CHILD_MARK: Mark = "X"
ROBOT_MARK: Mark = "O"
DEFAULT_BLUNDER_PROBABILITY = 0.3
#: The 8 winning lines as cell triples: rows, columns, diagonals.
LINES: tuple[tuple[int, int, int], ...] = (
    (0, 1, 2), (3, 4, 5), (6, 7, 8),
    (0, 3, 6), (1, 4, 7), (2, 5, 8),
    (0, 4, 8), (2, 4, 6),
)  # fmt: skip
CENTRE = 4
CORNERS = (0, 2, 6, 8)
#: Lower is preferred: centre 0, corners 1, edges 2.
CELL_PREFERENCE = tuple(0 if c == CENTRE else 1 if c in CORNERS else 2 for c in range(9))

RngOrSeed = np.random.Generator | int | Sequence[int]


class IllegalMove(ValueError):
    """A move that is not allowed on the current board; the board is unchanged."""


def line_winner(cells: Cells) -> Mark | None:
    """The mark holding a full line, or None."""
    for a, b, c in LINES:
        if cells[a] is not None and cells[a] == cells[b] == cells[c]:
            return cells[a]
    return None


def completing_cells(cells: Cells, mark: Mark) -> list[int]:
    """Empty cells that would give ``mark`` a full line (its immediate wins), in cell order."""
    found = {
        empty
        for line in LINES
        for empty in line
        if cells[empty] is None and sum(cells[i] == mark for i in line) == 2
    }
    return sorted(found)


def _other(mark: Mark) -> Mark:
    return ROBOT_MARK if mark == CHILD_MARK else CHILD_MARK


@cache
def game_value(cells: Cells, to_move: Mark) -> int:
    """The game's value under best play by both: +1 the robot wins, 0 a draw, -1 the child wins."""
    winner = line_winner(cells)
    if winner is not None:
        return 1 if winner == ROBOT_MARK else -1
    empties = [i for i in range(9) if cells[i] is None]
    if not empties:
        return 0
    values = [game_value(_placed(cells, i, to_move), _other(to_move)) for i in empties]
    return max(values) if to_move == ROBOT_MARK else min(values)


def _placed(cells: Cells, cell: int, mark: Mark) -> Cells:
    return cells[:cell] + (mark,) + cells[cell + 1 :]


def _rng(rng_or_seed: RngOrSeed) -> np.random.Generator:
    if rng_or_seed is None:
        raise ValueError(
            "The robot's move needs an explicit seed or numpy Generator. Got None instead."
        )
    return np.random.default_rng(rng_or_seed)


def _checked_probability(p: float) -> float:
    if isinstance(p, bool) or not isinstance(p, (int, float)) or not 0.0 <= float(p) <= 1.0:
        raise ValueError(
            f"The 'blunder_probability' of the robot must be a number in [0, 1]. Got {p!r} instead."
        )
    return float(p)


class TicTacToe:
    """A tic-tac-toe board with legal-move checking and the robot's move choice.

    Parameters
    ----------
    cells
        9 cells row by row, each "X", "O" or None; default an empty board. Must be a position
        reachable in a game where X moves first.
    blunder_probability
        Probability that the robot misses a block it should make (see the module docstring).
    """

    def __init__(
        self,
        cells: Sequence[Mark | None] | None = None,
        *,
        blunder_probability: float = DEFAULT_BLUNDER_PROBABILITY,
    ) -> None:
        self.blunder_probability = _checked_probability(blunder_probability)
        self._cells: Cells = (None,) * 9 if cells is None else _checked_cells(cells)

    @property
    def cells(self) -> Cells:
        return self._cells

    def count(self, mark: Mark) -> int:
        return sum(c == mark for c in self._cells)

    def winner(self) -> Mark | None:
        return line_winner(self._cells)

    @property
    def result(self) -> Result | None:
        """``"child"`` or ``"robot"`` for a full line, ``"draw"`` for a full board, else None."""
        winner = self.winner()
        if winner is not None:
            return "child" if winner == CHILD_MARK else "robot"
        return "draw" if None not in self._cells else None

    @property
    def is_over(self) -> bool:
        return self.result is not None

    @property
    def to_move(self) -> Mark | None:
        """Whose mark goes next, or None when the game is over."""
        if self.is_over:
            return None
        return CHILD_MARK if self.count(CHILD_MARK) == self.count(ROBOT_MARK) else ROBOT_MARK

    def legal_moves(self) -> list[int]:
        """Empty cells, in cell order; none once the game is over."""
        return [] if self.is_over else [i for i in range(9) if self._cells[i] is None]

    def play(self, cell: int) -> None:
        """Place the mark of the player to move at ``cell``; raises :class:`IllegalMove`."""
        if self.is_over:
            raise IllegalMove(f"The game is over ({self.result}); no more moves can be played.")
        if isinstance(cell, bool) or not isinstance(cell, int) or not 0 <= cell <= 8:
            raise IllegalMove(
                f"A tic-tac-toe 'cell' must be an integer in 0..8. Got {cell!r} instead."
            )
        if self._cells[cell] is not None:
            raise IllegalMove(f"Cell {cell} is already taken by {self._cells[cell]}.")
        mark = self.to_move
        if mark is None:  # not reached: a game that is not over has a player to move
            raise IllegalMove("The game is over; no more moves can be played.")
        self._cells = _placed(self._cells, cell, mark)

    def choose_robot_move(self, rng_or_seed: RngOrSeed) -> int:
        """The cell the robot would play now (see the module docstring); the board is unchanged."""
        if self.to_move != ROBOT_MARK:
            raise IllegalMove("It is not the robot's turn.")
        rng = _rng(rng_or_seed)
        cells = self._cells
        wins = completing_cells(cells, ROBOT_MARK)
        if wins:
            return min(wins, key=lambda c: CELL_PREFERENCE[c])
        blocks = completing_cells(cells, CHILD_MARK)
        legal = self.legal_moves()
        if blocks:
            if rng.random() < self.blunder_probability:
                misses = [c for c in legal if c not in blocks]
                if misses:
                    return int(misses[rng.integers(len(misses))])
            return self._best_of(blocks, rng)
        return self._best_of(legal, rng)

    def _best_of(self, candidates: list[int], rng: np.random.Generator) -> int:
        """Among ``candidates``: best game value, then cell preference, then at random."""
        values = [game_value(_placed(self._cells, c, ROBOT_MARK), CHILD_MARK) for c in candidates]
        best = [c for c, v in zip(candidates, values, strict=True) if v == max(values)]
        top = min(CELL_PREFERENCE[c] for c in best)
        preferred = [c for c in best if CELL_PREFERENCE[c] == top]
        return int(preferred[rng.integers(len(preferred))]) if len(preferred) > 1 else preferred[0]

    def robot_move(self, rng_or_seed: RngOrSeed) -> int:
        """Choose the robot's move, play it and return its cell."""
        cell = self.choose_robot_move(rng_or_seed)
        self.play(cell)
        return cell

    def copy(self) -> TicTacToe:
        return TicTacToe(self._cells, blunder_probability=self.blunder_probability)


def _checked_cells(cells: Sequence[Mark | None]) -> Cells:
    board = tuple(cells)
    if len(board) != 9:
        raise ValueError(f"A tic-tac-toe board must have 9 cells. Got {len(board)} instead.")
    for i, c in enumerate(board):
        if c not in (None, CHILD_MARK, ROBOT_MARK):
            raise ValueError(
                f"Cell {i} of a tic-tac-toe board must be 'X', 'O' or None. Got {c!r} instead."
            )
    n_x, n_o = board.count(CHILD_MARK), board.count(ROBOT_MARK)
    if n_x - n_o not in (0, 1):
        raise ValueError(
            f"X moves first, so a board has as many X as O or one more. Got {n_x} X and {n_o} O."
        )
    x_line = any(all(board[i] == CHILD_MARK for i in line) for line in LINES)
    o_line = any(all(board[i] == ROBOT_MARK for i in line) for line in LINES)
    if (x_line and o_line) or (x_line and n_x == n_o) or (o_line and n_x != n_o):
        raise ValueError(
            "This board cannot arise in a game: play would have stopped at the first full line."
        )
    return board


_CELL_TEXT = re.compile(r"[+-]?[0-9]+")

OPENING_LINES = (
    Utterance("Let's take a quick break and play a game of tic-tac-toe!", CELEBRATE),
    Utterance("You are X and you go first. Pick a square.", POINT),
)
CHILD_MOVE_LINE = Utterance("Nice move!", NOD)
ROBOT_TURN_LINE = Utterance("My turn...", THINK)
CHILD_TURN_LINE = Utterance("Your turn!", POINT)
RESULT_LINES: dict[Result, tuple[Utterance, ...]] = {
    "child": (
        Utterance("You got three in a row. You win!", CELEBRATE),
        Utterance("Great game!", NOD),
    ),
    "robot": (
        Utterance("I got three in a row. I win this time!", CELEBRATE),
        Utterance("That was fun. Good game!", NOD),
    ),
    "draw": (
        Utterance("It's a draw! Nobody got three in a row.", NOD),
        Utterance("Good game!", NOD),
    ),
}


class TicTacToeBreak(HelpActivity):
    """The break as a help activity: the child sends cell numbers, the robot answers each move.

    The robot's reply played when ``k`` moves are on the board is chosen with
    ``numpy.random.default_rng([seed, k])``, so the state is just the seed, the blunder
    probability and the moves, and a restored game continues exactly as the original would.

    Parameters
    ----------
    seed
        Non-negative integer seed for the robot's choices.
    blunder_probability
        Probability that the robot misses a block (see the module docstring).
    """

    action = HelpAction.BREAK

    def __init__(
        self, seed: int, *, blunder_probability: float = DEFAULT_BLUNDER_PROBABILITY
    ) -> None:
        if isinstance(seed, bool) or not isinstance(seed, int) or seed < 0:
            raise ValueError(
                f"The 'seed' of a tic-tac-toe break must be an integer >= 0. Got {seed!r} instead."
            )
        self.seed = seed
        self.board = TicTacToe(blunder_probability=blunder_probability)
        self._moves: list[int] = []

    @property
    def moves(self) -> tuple[int, ...]:
        """Cells in the order played; the child's moves are at even positions."""
        return tuple(self._moves)

    @property
    def finished(self) -> bool:
        return self.board.is_over

    def opening(self) -> list[Utterance]:
        return list(OPENING_LINES)

    def view(self) -> dict[str, Any]:
        to_move = self.board.to_move
        return {
            "kind": "tictactoe",
            "cells": list(self.board.cells),
            "turn": None if to_move is None else ("child" if to_move == CHILD_MARK else "robot"),
            "legal_moves": self.board.legal_moves(),
            "result": self.board.result,
            "child_mark": CHILD_MARK,
            "robot_mark": ROBOT_MARK,
        }

    def _parse_cell(self, value: str) -> int:
        if self.finished:
            raise InvalidHelpInput("The game is over. Good game!")
        text = value.strip() if isinstance(value, str) else ""
        if not _CELL_TEXT.fullmatch(text):
            raise InvalidHelpInput("Pick an empty square to play.")
        cell = int(text)
        if not 0 <= cell <= 8:
            raise InvalidHelpInput("Pick an empty square to play.")
        if self.board.cells[cell] is not None:
            raise InvalidHelpInput("That square is taken. Pick an empty one.")
        return cell

    def submit(self, value: str) -> Feedback:
        """Play the child's X at the cell ``value`` names, then the robot's reply unless it is over.

        ``data`` is ``{"robot_move": cell or None, "result": None | "child" | "robot" | "draw"}``.
        Raises :class:`InvalidHelpInput` (nothing changes) for a non-integer, out-of-range or
        taken cell, or for any input after the game ended.
        """
        cell = self._parse_cell(value)
        self.board.play(cell)
        self._moves.append(cell)
        robot_cell: int | None = None
        result = self.board.result
        if result is not None:
            utterances = list(RESULT_LINES[result])
        else:
            utterances = [CHILD_MOVE_LINE, ROBOT_TURN_LINE]
            robot_cell = self.board.robot_move([self.seed, len(self._moves)])
            self._moves.append(robot_cell)
            result = self.board.result
            utterances += list(RESULT_LINES[result]) if result is not None else [CHILD_TURN_LINE]
        return Feedback(
            utterances=tuple(utterances),
            accepted=True,
            finished=self.finished,
            data={"robot_move": robot_cell, "result": self.board.result},
        )

    def summary(self) -> dict[str, Any]:
        return {"result": self.board.result, "moves": list(self._moves)}

    def to_state(self) -> dict[str, Any]:
        return {
            "seed": self.seed,
            "blunder_probability": self.board.blunder_probability,
            "moves": list(self._moves),
        }

    @classmethod
    def from_state(cls, state: dict[str, Any]) -> TicTacToeBreak:
        """Rebuild a game by replaying its moves; raises ValueError for a state no game produces."""
        if not isinstance(state, dict):
            raise ValueError(f"A tic-tac-toe break state must be a dict. Got {state!r} instead.")
        for key in ("seed", "blunder_probability", "moves"):
            if key not in state:
                raise ValueError(f"A tic-tac-toe break state needs the field '{key}'.")
        activity = cls(state["seed"], blunder_probability=state["blunder_probability"])
        moves = state["moves"]
        if not isinstance(moves, list):
            raise ValueError(
                "The 'moves' of a tic-tac-toe break state must be a list of cells. "
                f"Got {moves!r} instead."
            )
        for i, cell in enumerate(moves):
            try:
                activity.board.play(cell)
            except IllegalMove as exc:
                raise ValueError(
                    f"moves[{i}] of a tic-tac-toe break state cannot be played: {exc}"
                ) from None
            activity._moves.append(cell)
        if activity.board.to_move == ROBOT_MARK:
            raise ValueError(
                "A tic-tac-toe break state must end with the robot's reply or the end of the game."
            )
        return activity
