"""Read and write POMDPs in Cassandra's ``.pomdp`` file format (the pomdp-solve format).

The format is token based: line breaks only matter for ending ``#`` comments, so numbers may
wrap across lines freely. A file is a preamble (``discount:``, ``values:``, ``states:``,
``actions:``, ``observations:`` in any order), an optional ``start`` line, then ``T:``, ``O:``
and ``R:`` entries in any order; a later entry overwrites what an earlier one set, and
whatever no entry sets is zero.

Entry forms (``*`` is allowed in every position; states, actions and observations are given by
name or by 0-based index):

- ``T: a : s : s' p`` / ``T: a : s`` then S numbers, ``uniform`` or ``reset`` /
  ``T: a`` then S x S numbers, ``uniform`` or ``identity``;
- ``O: a : s' : o p`` / ``O: a : s'`` then O numbers or ``uniform`` /
  ``O: a`` then S x O numbers or ``uniform``;
- ``R: a : s : s' : o v`` / ``R: a : s : s'`` then O numbers / ``R: a : s`` then S x O numbers.

``reset`` sets a transition row to the start belief. ``values: cost`` negates every value into
a reward. The reader accepts probability rows that sum to 1 within the format's own tolerance
(1e-5, as pomdp-solve does); a row that is off by more than this package's tolerance (1e-9) but
within 1e-5 is rescaled to sum to 1 and a :class:`PomdpPrecisionWarning` says which rows
changed. Every other departure from the format is a :class:`PomdpFormatError` that names the
file, the line and the offending token.

The sizes a file declares are checked before any array is built: the largest array the reader
would fill (T with A x S x S entries, O with A x S x O, R with as many axes as the file's
``R:`` entries need: (A, S), (A, S, S') or (A, S, S', O)) may have at most ``max_entries``
entries (:data:`DEFAULT_MAX_ENTRIES` unless the caller passes another limit), so a short file
cannot ask for gigabytes. Larger sparse models belong in the factored ``.pomdpx`` format.

The writer produces standard syntax only, with names for states, actions and observations and
every number written by ``repr(float)``, so that ``parse_pomdp(format_pomdp(m))`` reproduces
``m`` bit for bit.
"""

from __future__ import annotations

import re
import warnings
from collections import Counter
from collections.abc import Sequence
from dataclasses import dataclass
from os import PathLike
from pathlib import Path

import numpy as np

from atpomdp.pomdp.model import PROBABILITY_TOLERANCE, ModelValidationError, TabularPOMDP

__all__ = [
    "DEFAULT_MAX_ENTRIES",
    "PomdpFormatError",
    "PomdpPrecisionWarning",
    "format_pomdp",
    "parse_pomdp",
    "read_pomdp",
    "write_pomdp",
]

#: Words the format reserves; none of them can name a state, action or observation.
RESERVED_WORDS = frozenset(
    [
        "discount",
        "values",
        "states",
        "actions",
        "observations",
        "T",
        "O",
        "R",
        "uniform",
        "identity",
        "reward",
        "cost",
        "start",
        "include",
        "exclude",
        "reset",
    ]
)
#: How far a probability row may be from summing to 1 in a file (pomdp-solve's own tolerance).
FORMAT_TOLERANCE = 1e-5
#: Most entries any one array the reader fills may have (80 MB of floats); see the module notes.
DEFAULT_MAX_ENTRIES = 10_000_000
#: Longest count or index, in digits, the reader converts to an int (far above any real size,
#: far below Python's 4,300-digit conversion limit).
_MAX_DIGITS = 18

_PREAMBLE_KEYS = ("discount", "values", "states", "actions", "observations")
_NAME = re.compile(r"[A-Za-z][A-Za-z0-9_\-]*\Z")
_INT = re.compile(r"\d+\Z")
_UNSIGNED = re.compile(r"\d+(?:\.\d*)?(?:[eE][+-]?\d+)?\Z")
_NUMBERISH = re.compile(r"[+\-]?[\d.]")
_SCAN = re.compile(r"(#[^\n]*)|(\n)|([ \t\r\f\v]+)|(:)|(\*)|([^\s:#*]+)")
_WRAP_WIDTH = 100


class PomdpFormatError(ValueError):
    """A ``.pomdp`` text cannot be read.

    Attributes
    ----------
    origin : str
        The file name (or ``"<string>"``) the text came from.
    line : int or None
        1-based line of the offending token; None when the problem is not tied to one line.
    token : str or None
        The offending token as written in the file (``"end of file"`` at the end).
    reason : str
        The message without the ``origin:line:`` prefix.
    """

    def __init__(self, reason: str, origin: str, line: int | None = None, token: str | None = None):
        self.reason = reason
        self.origin = origin
        self.line = line
        self.token = token
        where = origin if line is None else f"{origin}:{line}"
        super().__init__(f"{where}: {reason}")


class PomdpPrecisionWarning(UserWarning):
    """Probability rows summed to 1 only within the format's tolerance and were rescaled."""


@dataclass(frozen=True, slots=True)
class _Token:
    text: str
    line: int
    kind: str  # "word", "colon", "star" or "eof"

    @property
    def shown(self) -> str:
        if self.kind == "eof":
            return "end of file"
        if len(self.text) > 40:
            return f"{self.text[:20]!r}... ({len(self.text)} characters)"
        return repr(self.text)


def _tokenize(text: str) -> list[_Token]:
    tokens: list[_Token] = []
    line = 1
    for match in _SCAN.finditer(text):
        kind = match.lastindex
        if kind == 2:
            line += 1
        elif kind == 4:
            tokens.append(_Token(":", line, "colon"))
        elif kind == 5:
            tokens.append(_Token("*", line, "star"))
        elif kind == 6:
            tokens.append(_Token(match.group(6), line, "word"))
    # The end of the file is reported on the line of the last token, the one it cut short.
    tokens.append(_Token("", tokens[-1].line if tokens else line, "eof"))
    return tokens


def _is_word(token: _Token, word: str) -> bool:
    return token.kind == "word" and token.text == word


def _is_number(token: _Token) -> bool:
    """Whether the token is meant as a number (a lone sign counts: '- 1.0' is a number)."""
    return token.kind == "word" and (token.text in ("+", "-") or bool(_NUMBERISH.match(token.text)))


class _Parser:
    """One pass over the token stream, filling dense arrays as the entries come."""

    def __init__(self, text: str, origin: str, max_entries: int = DEFAULT_MAX_ENTRIES):
        self.origin = origin
        self.max_entries = max_entries
        self.tokens = _tokenize(text)
        self.pos = 0
        self.preamble: dict[str, object] = {}
        self.preamble_tokens: dict[str, _Token] = {}
        self.labels: dict[str, tuple[str, ...]] = {}
        self.sizes: dict[str, int] = {}
        self.b0: np.ndarray | None = None
        self.R = np.zeros((0, 0, 1, 1))  # (A, S, 1 or S, 1 or O): allocated with the others

    # -- token helpers -------------------------------------------------------------------

    def peek(self) -> _Token:
        return self.tokens[self.pos]

    def advance(self) -> _Token:
        token = self.tokens[self.pos]
        if token.kind != "eof":
            self.pos += 1
        return token

    def fail(self, reason: str, token: _Token | None = None) -> PomdpFormatError:
        if token is None:
            return PomdpFormatError(reason, self.origin)
        return PomdpFormatError(
            reason, self.origin, token.line, "end of file" if token.kind == "eof" else token.text
        )

    def expect_colon(self, after: str) -> None:
        token = self.advance()
        if token.kind != "colon":
            raise self.fail(f"expected ':' after {after}; found {token.shown}", token)

    def accept_colon(self) -> bool:
        if self.peek().kind == "colon":
            self.advance()
            return True
        return False

    # -- numbers -------------------------------------------------------------------------

    def _float(self, token: _Token, text: str, what: str) -> float:
        if not _UNSIGNED.match(text):
            raise self.fail(f"bad number {token.shown} in {what}", token)
        value = float(text)
        if not np.isfinite(value):
            raise self.fail(f"number {token.shown} in {what} is too large for a float", token)
        return value

    def number(self, what: str) -> tuple[float, int]:
        """A signed number (a reward or the discount) and the index of its last token."""
        token = self.advance()
        if not _is_number(token):
            raise self.fail(f"expected a number in {what}; found {token.shown}", token)
        text, sign = token.text, 1.0
        if text in ("+", "-"):
            sign = -1.0 if text == "-" else 1.0
            token = self.advance()
            if not _is_number(token) or token.text[0] in "+-":
                raise self.fail(
                    f"expected a number after the sign in {what}; found {token.shown}", token
                )
            text = token.text
        elif text[0] in "+-":
            sign, text = (-1.0 if text[0] == "-" else 1.0), text[1:]
        return sign * self._float(token, text, what) + 0.0, self.pos - 1

    def probability(self, what: str) -> tuple[float, int]:
        """An unsigned number in [0, 1] and the index of its token."""
        token = self.advance()
        if not _is_number(token):
            raise self.fail(f"expected a probability in {what}; found {token.shown}", token)
        if token.text[0] in "+-":
            raise self.fail(
                f"probability {token.shown} in {what} must be an unsigned number in [0, 1]", token
            )
        value = self._float(token, token.text, what)
        if value > 1.0:
            raise self.fail(f"probability {token.shown} in {what} is greater than 1", token)
        return value, self.pos - 1

    def numbers(self, count: int, what: str, signed: bool) -> tuple[np.ndarray, np.ndarray]:
        """Exactly ``count`` numbers: their values and the index of each one's last token."""
        values = np.empty(count)
        where = np.empty(count, dtype=np.intp)
        for i in range(count):
            token = self.peek()
            if not _is_number(token):
                raise self.fail(
                    f"{what} needs {count} numbers; found {i} before {token.shown}", token
                )
            values[i], where[i] = self.number(what) if signed else self.probability(what)
        extra = self.peek()
        if _is_number(extra):
            raise self.fail(
                f"too many numbers: {what} takes {count}; {extra.shown} is one more", extra
            )
        return values, where

    # -- names and indices ---------------------------------------------------------------

    def reference(self, kind: str, entry: str) -> int | slice:
        """A state / action / observation given by name, index or ``*`` (all of them)."""
        token = self.advance()
        n = self.sizes[kind]
        if token.kind == "star":
            return slice(None)
        if token.kind == "word" and _INT.match(token.text):
            index = n if len(token.text) > _MAX_DIGITS else int(token.text)
            if index >= n:
                raise self.fail(
                    f"{kind} index {token.shown} is out of range 0..{n - 1} in {entry} entry", token
                )
            return index
        if token.kind == "word" and token.text not in RESERVED_WORDS and _NAME.match(token.text):
            labels = self.labels.get(kind, ())
            if token.text not in labels:
                hint = (
                    ""
                    if labels
                    else f" (the {kind}s are given by count, so refer to them by index)"
                )
                raise self.fail(f"unknown {kind} {token.shown} in {entry} entry{hint}", token)
            return labels.index(token.text)
        raise self.fail(
            f"expected {kind} (a name, an index or '*') in {entry} entry; found {token.shown}",
            token,
        )

    def label(self, kind: str, index: int) -> str:
        labels = self.labels.get(kind)
        return repr(labels[index]) if labels else str(index)

    def shown(self, kind: str, index: int | slice) -> str:
        return "'*'" if isinstance(index, slice) else self.label(kind, index)

    # -- preamble and start --------------------------------------------------------------

    def parse_preamble_item(self, key_token: _Token) -> None:
        key = key_token.text
        if key in self.preamble:
            first = self.preamble_tokens[key]
            raise self.fail(f"'{key}:' is given twice (first on line {first.line})", key_token)
        self.expect_colon(f"'{key}'")
        if key == "discount":
            value_token = self.peek()
            discount, _ = self.number("discount:")
            if not 0.0 <= discount < 1.0:
                raise self.fail(
                    f"discount {value_token.shown} must be in [0, 1) "
                    "(an undiscounted model cannot be used here)",
                    value_token,
                )
            self.preamble[key] = discount
        elif key == "values":
            token = self.advance()
            if not (_is_word(token, "reward") or _is_word(token, "cost")):
                raise self.fail(f"'values:' must be 'reward' or 'cost'; found {token.shown}", token)
            self.preamble[key] = token.text
        else:
            kind = key[:-1]
            token = self.peek()
            if token.kind == "word" and _INT.match(token.text):
                self.advance()
                if len(token.text) > _MAX_DIGITS:
                    raise self.fail(f"'{key}:' count {token.shown} is too large", token)
                count = int(token.text)
                if count < 1:
                    raise self.fail(
                        f"'{key}:' needs at least one {kind}; found {token.shown}", token
                    )
                self.sizes[kind] = count
            else:
                names: list[str] = []
                while token.kind == "word" and token.text not in RESERVED_WORDS:
                    if not _NAME.match(token.text):
                        raise self.fail(
                            f"bad {kind} name {token.shown}: a name starts with a letter and "
                            "has only letters, digits, '-' and '_'",
                            token,
                        )
                    if token.text in names:
                        raise self.fail(f"{kind} name {token.shown} is listed twice", token)
                    names.append(token.text)
                    self.advance()
                    token = self.peek()
                if not names:
                    raise self.fail(
                        f"'{key}:' needs a count or a list of names; found {token.shown}", token
                    )
                self.labels[kind] = tuple(names)
                self.sizes[kind] = len(names)
            self.preamble[key] = self.sizes[kind]
        self.preamble_tokens[key] = key_token

    def check_preamble(self, before: _Token) -> None:
        missing = [key for key in _PREAMBLE_KEYS if key not in self.preamble]
        if missing:
            listed = ", ".join(f"'{key}:'" for key in missing)
            raise self.fail(
                f"the preamble has no {listed} line; the preamble (discount:, values:, states:, "
                f"actions:, observations:) must come before {before.shown}",
                before,
            )

    def parse_start(self) -> None:
        n = self.sizes["state"]
        if self.accept_colon():
            token = self.peek()
            if _is_word(token, "uniform"):
                self.advance()
                self.b0 = np.full(n, 1.0 / n)
            elif (
                token.kind == "word" and not _is_number(token) and token.text not in RESERVED_WORDS
            ):
                self.b0 = np.zeros(n)
                self.b0[self.reference("state", "start:")] = 1.0
            elif _is_number(token):
                self.b0, where = self.numbers(n, "the start: belief", signed=False)
                self.b0 = self.checked_rows("start", self.b0[None, :], where[-1:])[0]
            else:
                raise self.fail(
                    "'start:' needs S probabilities, 'uniform' or a state name; "
                    f"found {token.shown}",
                    token,
                )
            return
        mode_token = self.advance()
        if not (_is_word(mode_token, "include") or _is_word(mode_token, "exclude")):
            raise self.fail(
                f"expected ':', 'include' or 'exclude' after 'start'; found {mode_token.shown}",
                mode_token,
            )
        mode = mode_token.text
        self.expect_colon(f"'start {mode}'")
        marked = np.zeros(n, dtype=bool)
        entry = f"start {mode}:"
        token = self.peek()
        while token.kind == "star" or (token.kind == "word" and token.text not in RESERVED_WORDS):
            if token.kind == "star":
                raise self.fail(f"'*' cannot be used in {entry}; list the states", token)
            marked[self.reference("state", entry)] = True
            token = self.peek()
        if not marked.any():
            raise self.fail(f"'{entry}' needs at least one state; found {token.shown}", token)
        chosen = marked if mode == "include" else ~marked
        if not chosen.any():
            raise self.fail(f"'{entry}' excludes every state", mode_token)
        belief = chosen.astype(float)
        self.b0 = belief / belief.sum()

    # -- entries -------------------------------------------------------------------------

    def parse_transition(self) -> None:
        n = self.sizes["state"]
        a = self.reference("action", "T:")
        if not self.accept_colon():
            what = f"the T: matrix for action {self.shown('action', a)}"
            token = self.peek()
            if _is_word(token, "identity") or _is_word(token, "uniform"):
                self.advance()
                self.T[a] = np.eye(n) if token.text == "identity" else np.full((n, n), 1.0 / n)
                self.T_set[a] = self.pos - 1
            else:
                self.reject_keyword(token, what)
                values, where = self.numbers(n * n, what, signed=False)
                self.T[a] = values.reshape(n, n)
                self.T_set[a] = where.reshape(n, n)[:, -1]
            return
        s = self.reference("state", "T:")
        if not self.accept_colon():
            what = (
                f"the T: row for action {self.shown('action', a)}, state {self.shown('state', s)}"
            )
            token = self.peek()
            if _is_word(token, "uniform") or _is_word(token, "reset"):
                self.advance()
                self.T[a, s, :] = np.full(n, 1.0 / n) if token.text == "uniform" else self.b0
                self.T_set[a, s] = self.pos - 1
            else:
                self.reject_keyword(token, what)
                values, where = self.numbers(n, what, signed=False)
                self.T[a, s, :] = values
                self.T_set[a, s] = where[-1]
            return
        s2 = self.reference("state", "T:")
        self.T[a, s, s2], self.T_set[a, s] = self.probability("T: entry")

    def parse_observation(self) -> None:
        n, n_obs = self.sizes["state"], self.sizes["observation"]
        a = self.reference("action", "O:")
        if not self.accept_colon():
            what = f"the O: matrix for action {self.shown('action', a)}"
            if _is_word(self.peek(), "uniform"):
                self.advance()
                self.O[a] = np.full((n, n_obs), 1.0 / n_obs)
                self.O_set[a] = self.pos - 1
            else:
                self.reject_keyword(self.peek(), what)
                values, where = self.numbers(n * n_obs, what, signed=False)
                self.O[a] = values.reshape(n, n_obs)
                self.O_set[a] = where.reshape(n, n_obs)[:, -1]
            return
        s2 = self.reference("state", "O:")
        if not self.accept_colon():
            what = (
                f"the O: row for action {self.shown('action', a)}, state {self.shown('state', s2)}"
            )
            if _is_word(self.peek(), "uniform"):
                self.advance()
                self.O[a, s2, :] = np.full(n_obs, 1.0 / n_obs)
                self.O_set[a, s2] = self.pos - 1
            else:
                self.reject_keyword(self.peek(), what)
                values, where = self.numbers(n_obs, what, signed=False)
                self.O[a, s2, :] = values
                self.O_set[a, s2] = where[-1]
            return
        o = self.reference("observation", "O:")
        self.O[a, s2, o], self.O_set[a, s2] = self.probability("O: entry")

    def parse_reward(self) -> None:
        n, n_obs = self.sizes["state"], self.sizes["observation"]
        a = self.reference("action", "R:")
        if not self.accept_colon():
            raise self.fail(
                "'R: <action>' followed by a matrix is the MDP form; a POMDP needs "
                "'R: <action> : <start-state>' or a longer entry",
                self.peek(),
            )
        s = self.reference("state", "R:")
        if not self.accept_colon():
            what = (
                f"the R: matrix for action {self.shown('action', a)}, "
                f"state {self.shown('state', s)}"
            )
            self.reject_keyword(self.peek(), what)
            self.need_reward_axes(end_state=True, observation=True)
            values, _ = self.numbers(n * n_obs, what, signed=True)
            self.R[a, s, :, :] = values.reshape(n, n_obs)
            return
        s2 = self.reference("state", "R:")
        if not self.accept_colon():
            what = (
                f"the R: row for action {self.shown('action', a)}, state {self.shown('state', s)}, "
                f"end state {self.shown('state', s2)}"
            )
            self.reject_keyword(self.peek(), what)
            self.need_reward_axes(end_state=not isinstance(s2, slice), observation=True)
            values, _ = self.numbers(n_obs, what, signed=True)
            self.R[a, s, s2, :] = values
            return
        o = self.reference("observation", "R:")
        self.need_reward_axes(
            end_state=not isinstance(s2, slice), observation=not isinstance(o, slice)
        )
        self.R[a, s, s2, o], _ = self.number("R: entry")

    def need_reward_axes(self, end_state: bool, observation: bool) -> None:
        """Give R the end-state and/or observation axis (kept at size 1 until an entry
        depends on it), refusing an R larger than the reader's limit."""
        n, n_obs = self.sizes["state"], self.sizes["observation"]
        shape = (
            self.R.shape[0],
            self.R.shape[1],
            n if end_state else self.R.shape[2],
            n_obs if observation else self.R.shape[3],
        )
        if shape != self.R.shape:
            self.check_size("R", shape, self.tokens[self.pos - 1])
            self.R = np.array(np.broadcast_to(self.R, shape))

    def reject_keyword(self, token: _Token, what: str) -> None:
        """Name the keywords the format allows only elsewhere, rather than a generic miss."""
        if _is_word(token, "identity"):
            raise self.fail(
                "'identity' is only allowed for a whole T: matrix ('T: <action> identity'), "
                f"not {what}",
                token,
            )
        if _is_word(token, "reset"):
            raise self.fail(
                f"'reset' is only allowed for a T: row ('T: <action> : <state> reset'), not {what}",
                token,
            )
        if _is_word(token, "uniform"):
            raise self.fail(f"'uniform' is not allowed for {what}", token)

    # -- checks --------------------------------------------------------------------------

    def checked_rows(self, name: str, rows: np.ndarray, set_by: np.ndarray) -> np.ndarray:
        """``rows`` (..., n) with every row summing to 1, rescaling the nearly right ones.

        ``set_by`` has the shape of ``rows`` without the last axis and holds, per row, the
        index of the token that last wrote to it (-1 when no entry did).
        """
        sums = rows.sum(axis=-1)
        off = np.abs(sums - 1.0) > PROBABILITY_TOLERANCE
        if not off.any():
            return rows
        rescaled: list[str] = []
        for idx in map(tuple, np.argwhere(off)):
            where = self.row_description(name, idx)
            total = float(sums[idx])
            if abs(total - 1.0) <= FORMAT_TOLERANCE:
                rows[idx] = rows[idx] / total
                rescaled.append(f"{where} (summed to {total!r})")
                continue
            token_index = int(set_by[idx])
            if token_index < 0:
                raise self.fail(f"no entry sets {where}, so its probabilities sum to 0, not 1")
            token = self.tokens[token_index]
            raise self.fail(
                f"{where} sums to {total!r}, not 1 (it was last set here, by {token.shown})", token
            )
        shown = "; ".join(rescaled[:5]) + ("; ..." if len(rescaled) > 5 else "")
        warnings.warn(
            f"{self.origin}: rescaled {len(rescaled)} probability row(s) that summed to 1 "
            f"only within {FORMAT_TOLERANCE}: {shown}",
            PomdpPrecisionWarning,
            stacklevel=5,
        )
        return rows

    def row_description(self, name: str, idx: tuple[int, ...]) -> str:
        if name == "T":
            action, state = self.label("action", idx[0]), self.label("state", idx[1])
            return f"the T: row for action {action}, state {state}"
        if name == "O":
            action, state = self.label("action", idx[0]), self.label("state", idx[1])
            return f"the O: row for action {action}, end state {state}"
        return "the start: belief"

    # -- whole file ----------------------------------------------------------------------

    def parse(self) -> TabularPOMDP:
        phase = "preamble"
        while True:
            token = self.peek()
            if token.kind == "eof":
                if phase == "preamble":
                    self.check_preamble(token)
                    self.allocate()
                break
            if token.kind == "word" and token.text in _PREAMBLE_KEYS:
                if phase != "preamble":
                    raise self.fail(
                        f"'{token.text}:' must come before the start line and every T:, O: "
                        "and R: entry",
                        token,
                    )
                self.parse_preamble_item(self.advance())
                continue
            if phase == "preamble":
                self.check_preamble(token)
                self.allocate()
                phase = "start"
            if _is_word(token, "start"):
                if phase != "start":
                    raise self.fail(
                        "'start' must come right after the preamble, before every T:, O: "
                        "and R: entry",
                        token,
                    )
                self.advance()
                self.parse_start()
                phase = "entries"
                continue
            phase = "entries"
            if token.kind == "word" and token.text in ("T", "O", "R"):
                self.advance()
                self.expect_colon(f"'{token.text}'")
                {"T": self.parse_transition, "O": self.parse_observation, "R": self.parse_reward}[
                    token.text
                ]()
                continue
            raise self.fail(f"unexpected {token.shown}; expected a T:, O: or R: entry", token)
        return self.build()

    def check_size(self, name: str, shape: tuple[int, ...], token: _Token | None = None) -> None:
        entries = int(np.prod(shape, dtype=object))
        if entries > self.max_entries:
            dims = " x ".join(str(d) for d in shape)
            raise self.fail(
                f"the sizes this file declares need a {name} array of {dims} = {entries:,} "
                f"entries, more than the reader's limit of {self.max_entries:,} "
                "(pass a larger max_entries to read it anyway, or use the .pomdpx format, "
                "which is stored sparsely)",
                token,
            )

    def allocate(self) -> None:
        n, n_a, n_obs = self.sizes["state"], self.sizes["action"], self.sizes["observation"]
        states_token = self.preamble_tokens["states"]
        self.check_size("T", (n_a, n, n), states_token)
        self.check_size("O", (n_a, n, n_obs), states_token)
        self.T = np.zeros((n_a, n, n))
        self.O = np.zeros((n_a, n, n_obs))
        self.R = np.zeros((n_a, n, 1, 1))
        self.T_set = np.full((n_a, n), -1, dtype=np.intp)
        self.O_set = np.full((n_a, n), -1, dtype=np.intp)
        self.b0 = np.full(n, 1.0 / n)

    def build(self) -> TabularPOMDP:
        T = self.checked_rows("T", self.T, self.T_set)
        O = self.checked_rows("O", self.O, self.O_set)
        R = self.R
        if self.preamble["values"] == "cost":
            R = -R + 0.0  # + 0.0 turns the -0.0 of negated zeros back into 0.0
        try:
            return TabularPOMDP(
                T=T,
                O=O,
                R=R,
                b0=np.asarray(self.b0),
                discount=float(self.preamble["discount"]),  # type: ignore[arg-type]  # checked
                states=self.labels.get("state", ()),
                actions=self.labels.get("action", ()),
                observations=self.labels.get("observation", ()),
            )
        except ModelValidationError as error:
            raise self.fail(f"the file does not describe a valid POMDP: {error}") from error


def parse_pomdp(
    text: str, origin: str = "<string>", max_entries: int = DEFAULT_MAX_ENTRIES
) -> TabularPOMDP:
    """The POMDP that a ``.pomdp`` text describes.

    Parameters
    ----------
    text : str
        The whole file.
    origin : str
        What to call the text in error messages (usually its file name).
    max_entries : int
        Largest array the file may ask for (see the module notes), checked before allocating.

    Raises
    ------
    PomdpFormatError
        The text is not a valid ``.pomdp`` file; the message names ``origin``, the line and the
        offending token.
    """
    return _Parser(text, origin, max_entries).parse()


def read_pomdp(path: str | PathLike[str], max_entries: int = DEFAULT_MAX_ENTRIES) -> TabularPOMDP:
    """The POMDP in the ``.pomdp`` file at ``path``; errors name the path as given."""
    data = Path(path).read_bytes()
    return parse_pomdp(
        data.decode("utf-8", errors="replace"), origin=str(path), max_entries=max_entries
    )


def write_pomdp(model: TabularPOMDP, path: str | PathLike[str]) -> None:
    """Write ``model`` to ``path`` as a ``.pomdp`` file (see :func:`format_pomdp`)."""
    Path(path).write_text(format_pomdp(model), encoding="utf-8")


# -- writer ------------------------------------------------------------------------------


def _num(value: float) -> str:
    """``repr`` of the float, always with a decimal point (the format asks for one)."""
    text = repr(float(value) + 0.0)
    mantissa, e, exponent = text.partition("e")
    if e and "." not in mantissa:
        text = f"{mantissa}.0e{exponent}"
    return text


def is_name(label: str) -> bool:
    """Whether ``label`` can name a state, action or observation in a .pomdp file."""
    return bool(_NAME.match(label)) and label not in RESERVED_WORDS


def _check_names(kind: str, labels: Sequence[str]) -> None:
    for i, label in enumerate(labels):
        if not is_name(label):
            raise ValueError(
                f"The {kind} label {label!r} (index {i}) cannot be written to a .pomdp file: a "
                "name must start with a letter, contain only letters, digits, '-' and '_', and "
                f"not be one of the format's words ({', '.join(sorted(RESERVED_WORDS))})."
            )


def _wrapped(words: Sequence[str], first: str = "") -> list[str]:
    """``words`` joined by spaces, broken into lines of about ``_WRAP_WIDTH`` characters."""
    lines: list[str] = []
    current = first
    for word in words:
        if current and len(current) + 1 + len(word) > _WRAP_WIDTH and current != first:
            lines.append(current)
            current = word
        else:
            current = f"{current} {word}" if current else word
    lines.append(current)
    return lines


def _row(values: np.ndarray) -> str:
    return " ".join(_num(v) for v in values)


def _constant_along(array: np.ndarray, axis: int) -> bool:
    first = np.take(array, [0], axis=axis)
    return bool(np.array_equal(array, np.broadcast_to(first, array.shape)))


def _start_lines(model: TabularPOMDP) -> list[str]:
    b0, n = model.b0, model.n_states
    if np.all(b0 == 1.0 / n):
        return ["start: uniform"]
    support = b0 > 0
    k = int(support.sum())
    if np.all(b0[support] == 1.0 / k):
        if k == 1:
            return [f"start: {model.states[int(np.argmax(support))]}"]
        if k <= n - k:
            return _wrapped([model.states[i] for i in np.flatnonzero(support)], "start include:")
        return _wrapped([model.states[i] for i in np.flatnonzero(~support)], "start exclude:")
    return ["start:", *_wrapped([_num(v) for v in b0])]


def _probability_block(
    key: str, action: str, matrix: np.ndarray, allow_identity: bool
) -> list[str]:
    """``T:`` or ``O:`` lines for one action's (n, m) matrix, in the shortest standard form."""
    n_cols = matrix.shape[1]
    if allow_identity and np.array_equal(matrix, np.eye(n_cols)):
        return [f"{key}: {action} identity"]
    if np.all(matrix == 1.0 / n_cols):
        return [f"{key}: {action} uniform"]
    if _constant_along(matrix, 0):
        return [f"{key}: {action} : *", _row(matrix[0])]
    return [f"{key}: {action}", *(_row(r) for r in matrix)]


def _probability_lines(key: str, array: np.ndarray, actions: Sequence[str]) -> list[str]:
    if _constant_along(array, 0):
        return _probability_block(key, "*", array[0], key == "T")
    lines: list[str] = []
    for a, action in enumerate(actions):
        lines += _probability_block(key, action, array[a], key == "T")
    return lines


def _observation_reward_lines(
    model: TabularPOMDP, action: str, start: str, block: np.ndarray, by_end_state: bool
) -> list[str]:
    """``R:`` lines for one (action, start state) whose reward depends on the observation.

    ``block`` is ``R[a, s]``, shape (S', O). Nonzero cells are written one per line when that
    takes fewer lines than the row (``R: a : s : *``) or matrix (``R: a : s``) form.
    """
    if not by_end_state:
        row = block[0]
        nonzero = np.flatnonzero(row)
        if len(nonzero) == 1:
            o = int(nonzero[0])
            return [f"R: {action} : {start} : * : {model.observations[o]} {_num(row[o])}"]
        return [f"R: {action} : {start} : *", _row(row)] if len(nonzero) else []
    cells = np.argwhere(block != 0)
    if len(cells) > model.n_states:
        return [f"R: {action} : {start}", *(_row(r) for r in block)]
    return [
        f"R: {action} : {start} : {model.states[s2]} : {model.observations[o]} {_num(block[s2, o])}"
        for s2, o in cells
    ]


def _reward_lines(model: TabularPOMDP) -> list[str]:
    """``R:`` lines: ``*`` on every axis the reward does not depend on, zeros left out."""
    R = model.R
    varies = [not _constant_along(R, axis) for axis in range(4)]

    def items(axis: int, labels: Sequence[str]) -> list[tuple[str, int]]:
        return list(zip(labels, range(len(labels)))) if varies[axis] else [("*", 0)]

    actions, starts, ends = items(0, model.actions), items(1, model.states), items(2, model.states)
    lines: list[str] = []
    for action, a in actions:
        if varies[3]:
            for start, s in starts:
                lines += _observation_reward_lines(model, action, start, R[a, s], varies[2])
            continue
        # No dependence on the observation: single entries, after one wildcard line for the
        # action's most common value when that value is not zero.
        values = {(start, end): R[a, s, s2, 0] for start, s in starts for end, s2 in ends}
        common, count = Counter(float(v) for v in values.values()).most_common(1)[0]
        default = 0.0
        if common != 0.0 and count > 1:
            default = common
            lines.append(f"R: {action} : * : * : * {_num(common)}")
        lines += [
            f"R: {action} : {start} : {end} : * {_num(v)}"
            for (start, end), v in values.items()
            if v != default
        ]
    return lines


def format_pomdp(model: TabularPOMDP) -> str:
    """``model`` as ``.pomdp`` text that pomdp-solve and other readers of the format accept.

    States, actions and observations are written by name, values as rewards, numbers by
    ``repr`` so they read back bit for bit. ``T:`` and ``O:`` use the ``identity`` / ``uniform``
    keywords or the row and matrix forms; ``R:`` uses ``*`` on every axis the reward does not
    depend on and leaves zero rewards out.

    Raises
    ------
    ValueError
        A label is not a name the format can carry (see :data:`RESERVED_WORDS`).
    """
    _check_names("state", model.states)
    _check_names("action", model.actions)
    _check_names("observation", model.observations)
    lines = [
        "# A POMDP in Cassandra's .pomdp format.",
        f"# {model.n_states} states, {model.n_actions} actions, "
        f"{model.n_observations} observations.",
        "",
        f"discount: {_num(model.discount)}",
        "values: reward",
        *_wrapped(model.states, "states:"),
        *_wrapped(model.actions, "actions:"),
        *_wrapped(model.observations, "observations:"),
        "",
        *_start_lines(model),
        "",
        *_probability_lines("T", model.T, model.actions),
        "",
        *_probability_lines("O", model.O, model.actions),
        "",
        *_reward_lines(model),
    ]
    return "\n".join(lines) + "\n"
