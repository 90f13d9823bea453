"""Read POMDPs in the factored ``.pomdpx`` XML format (the format of SARSOP and APPL).

A ``.pomdpx`` file names state variables (each with a previous- and a current-step name),
observation variables, one action variable and reward variables, and gives the initial
belief, the transition, observation and reward functions as conditional probability tables
(``<CondProb>``) and value tables (``<Func>``) over those variables. This reader supports the
table form (``<Parameter type="TBL">``) that the published example files use, with every
instance token form: a value name, ``*`` (every value, same numbers) and ``-`` (every value,
the numbers listed in order), and the ``uniform`` and ``identity`` table keywords; later
entries overwrite earlier ones. Decision-diagram parameters (``type="DD"``) are refused.

The model is flattened into a :class:`~atpomdp.pomdp.sparse.SparsePOMDP`: a joint state is one
value per state variable (the first variable varies slowest), a joint observation one value
per observation variable. Transitions are the product of the variables' tables, built as
sparse matrices, so memory grows with the number of nonzero joint transitions, not with S^2.
Every table, and every flattened matrix, is checked against ``max_entries`` before it is
built. Errors are :class:`PomdpxFormatError`, naming the file, the line and the element.
"""

from __future__ import annotations

import math
import re
from collections.abc import Iterator, Sequence
from dataclasses import dataclass, field
from os import PathLike
from pathlib import Path
from typing import Any
from xml.parsers import expat

import numpy as np
import scipy.sparse as sp

from atpomdp.pomdp.cassandra import DEFAULT_MAX_ENTRIES, PomdpFormatError
from atpomdp.pomdp.model import ModelValidationError
from atpomdp.pomdp.sparse import SparsePOMDP

__all__ = ["PomdpxFormatError", "parse_pomdpx", "read_pomdpx"]

_MAX_DIGITS = 18
_NUMBER = re.compile(
    r"[+-]?(?:\d+(?:\.\d*)?|\.\d+)(?:[eE][+-]?\d+)?\Z"
)  # no overlapping repeats: linear


class PomdpxFormatError(PomdpFormatError):
    """A ``.pomdpx`` file cannot be read; the message names file, line and element."""


@dataclass
class _Element:
    """One XML element with the line it starts on."""

    tag: str
    attrib: dict[str, str]
    line: int
    text: str = ""
    children: list[_Element] = field(default_factory=list)

    def find(self, tag: str) -> _Element | None:
        return next((c for c in self.children if c.tag == tag), None)

    def all(self, tag: str) -> list[_Element]:
        return [c for c in self.children if c.tag == tag]


def _parse_xml(data: bytes, origin: str) -> _Element:
    parser = expat.ParserCreate()
    stack: list[_Element] = []
    texts: list[list[str]] = []  # the text pieces of each open element (joined once: linear)
    root: list[_Element] = []

    def start(tag: str, attrib: dict[str, str]) -> None:
        element = _Element(tag, dict(attrib), parser.CurrentLineNumber)
        (stack[-1].children if stack else root).append(element)
        stack.append(element)
        texts.append([])

    def end(tag: str) -> None:
        stack.pop().text = "".join(texts.pop())

    def text(chars: str) -> None:
        if texts:
            texts[-1].append(chars)

    parser.StartElementHandler = start
    parser.EndElementHandler = end
    parser.CharacterDataHandler = text
    try:
        parser.Parse(data, True)
    except expat.ExpatError as error:
        raise PomdpxFormatError(
            f"not well-formed XML: {expat.ErrorString(error.code)}", origin, error.lineno
        ) from None
    except LookupError as error:  # the XML declaration names an encoding Python does not know
        raise PomdpxFormatError(f"unknown encoding: {str(error)[:80]}", origin, 1) from None
    if not root or root[0].tag != "pomdpx":
        raise PomdpxFormatError(
            "the root element must be <pomdpx>", origin, root[0].line if root else None
        )
    return root[0]


@dataclass(frozen=True)
class _Variable:
    name: str  # the name tables use (for state variables: either step's name maps here)
    values: tuple[str, ...]

    @property
    def size(self) -> int:
        return len(self.values)


class _Reader:
    def __init__(self, root: _Element, origin: str, max_entries: int) -> None:
        self.root = root
        self.origin = origin
        self.max_entries = max_entries

    def fail(self, reason: str, element: _Element | None) -> PomdpxFormatError:
        return PomdpxFormatError(
            reason,
            self.origin,
            None if element is None else element.line,
            None if element is None else f"<{element.tag}>",
        )

    def need(self, parent: _Element, tag: str) -> _Element:
        found = parent.find(tag)
        if found is None:
            raise self.fail(f"<{parent.tag}> needs a <{tag}> element", parent)
        return found

    def check_size(self, what: str, entries: int, element: _Element) -> None:
        if entries > self.max_entries:
            raise self.fail(
                f"{what} needs {entries:,} entries, more than the reader's limit of "
                f"{self.max_entries:,} (pass a larger max_entries to read it anyway)",
                element,
            )

    # -- variables ---------------------------------------------------------------------
    def values_of(self, element: _Element, prefix: str) -> tuple[str, ...]:
        enum, count = element.find("ValueEnum"), element.find("NumValues")
        if enum is not None:
            names = tuple(enum.text.split())
            if not names or len(set(names)) != len(names):
                raise self.fail("<ValueEnum> needs distinct value names", enum)
            return names
        if count is not None:
            text = count.text.strip()
            if not text.isdigit() or len(text) > _MAX_DIGITS or int(text) < 1:
                raise self.fail(
                    f"<NumValues> must be a positive integer; found {text[:40]!r}", count
                )
            self.check_size("<NumValues>", int(text), count)
            return tuple(f"{prefix}{i}" for i in range(int(text)))
        raise self.fail(f"<{element.tag}> needs <ValueEnum> or <NumValues>", element)

    def read_variables(self) -> None:
        block = self.need(self.root, "Variable")
        self.state_vars: list[_Variable] = []
        self.prev: dict[str, int] = {}
        self.curr: dict[str, int] = {}
        for element in block.all("StateVar"):
            prev, curr = element.attrib.get("vnamePrev"), element.attrib.get("vnameCurr")
            if not prev or not curr:
                raise self.fail("<StateVar> needs vnamePrev and vnameCurr attributes", element)
            self.prev[prev] = self.curr[curr] = len(self.state_vars)
            self.state_vars.append(_Variable(prev, self.values_of(element, "s")))
        self.obs_vars = [
            _Variable(self.attribute(e, "vname"), self.values_of(e, "o"))
            for e in block.all("ObsVar")
        ]
        actions = block.all("ActionVar")
        if len(actions) != 1:
            raise self.fail(f"exactly one <ActionVar> is supported; found {len(actions)}", block)
        self.action_var = _Variable(
            self.attribute(actions[0], "vname"), self.values_of(actions[0], "a")
        )
        self.reward_vars = {self.attribute(e, "vname") for e in block.all("RewardVar")}
        if not self.state_vars or not self.obs_vars:
            raise self.fail("the model needs at least one <StateVar> and one <ObsVar>", block)
        self.n_states = math.prod(v.size for v in self.state_vars)
        self.n_obs = math.prod(v.size for v in self.obs_vars)
        self.check_size("the joint state space", self.n_states * self.action_var.size, block)
        # value of each state variable in each joint state, shape (variables, S)
        self.state_values = np.array(
            np.unravel_index(np.arange(self.n_states), [v.size for v in self.state_vars])
        ).reshape(len(self.state_vars), self.n_states)

    def attribute(self, element: _Element, name: str) -> str:
        value = element.attrib.get(name)
        if not value:
            raise self.fail(f"<{element.tag}> needs a {name} attribute", element)
        return value

    # -- tables ------------------------------------------------------------------------
    def variable(self, name: str, allowed: dict[str, _Variable], element: _Element) -> _Variable:
        if name not in allowed:
            raise self.fail(
                f"unknown or misplaced variable {name[:40]!r} (allowed here: {', '.join(allowed)})",
                element,
            )
        return allowed[name]

    def table(
        self, cond: _Element, allowed: dict[str, _Variable], value_tag: str
    ) -> tuple[list[str], np.ndarray]:
        """(names of the table's axes, the dense table) of one <CondProb> or <Func>."""
        var_name = self.need(cond, "Var").text.strip()
        parent_text = self.need(cond, "Parent").text.split()
        parents = [] if parent_text == ["null"] else parent_text
        names = [*parents, var_name] if value_tag == "ProbTable" else parents
        axes = [self.variable(n, allowed, cond) for n in names]
        if value_tag == "ValueTable" and var_name not in self.reward_vars:
            raise self.fail(f"<Func> variable {var_name[:40]!r} is not a <RewardVar>", cond)
        shape = tuple(v.size for v in axes)
        self.check_size("the table", math.prod(shape), cond)
        out = np.zeros(shape)
        parameter = self.need(cond, "Parameter")
        if parameter.attrib.get("type", "TBL").strip() != "TBL":
            raise self.fail('only table parameters (type="TBL") are supported', parameter)
        for entry in parameter.all("Entry"):
            self.fill(out, axes, entry, value_tag)
        return names, out

    def fill(
        self, out: np.ndarray, axes: Sequence[_Variable], entry: _Element, value_tag: str
    ) -> None:
        instance = self.need(entry, "Instance")
        tokens = instance.text.split()
        if len(tokens) != len(axes) and not (not axes and tokens == ["-"]):
            raise self.fail(
                f"<Instance> needs {len(axes)} tokens (one per variable); found {len(tokens)}",
                instance,
            )
        index: list[int | slice] = []
        listed: list[int] = []  # sizes of the '-' axes, in order
        shape: list[int] = []
        for token, var in zip(tokens, axes):
            if token in ("*", "-"):
                index.append(slice(None))
                shape.append(var.size if token == "-" else 1)
                if token == "-":
                    listed.append(var.size)
            elif token in var.values:
                index.append(var.values.index(token))
            else:
                raise self.fail(f"{token[:40]!r} is not a value of {var.name}", instance)
        table = self.need(entry, value_tag)
        words = table.text.split()
        if words == ["uniform"] and value_tag == "ProbTable":
            if tokens[-1] != "-":
                raise self.fail("'uniform' needs '-' for the variable itself", table)
            values = np.full(shape, 1.0 / axes[-1].size)
        elif words == ["identity"] and value_tag == "ProbTable":
            if len(listed) != 2 or listed[0] != listed[1]:
                raise self.fail(
                    "'identity' needs two '-' tokens over variables of the same size", table
                )
            values = np.eye(listed[0]).reshape(shape)
        else:
            count = math.prod(listed)
            if len(words) != count:
                raise self.fail(
                    f"<{value_tag}> needs {count} numbers for this instance; found {len(words)}",
                    table,
                )
            values = np.array([self.number(w, table) for w in words]).reshape(shape)
        out[tuple(index)] = values

    def number(self, word: str, element: _Element) -> float:
        if not _NUMBER.match(word):
            raise self.fail(f"bad number {word[:40]!r}", element)
        value = float(word)
        if not math.isfinite(value):
            raise self.fail(f"number {word[:40]!r} is too large for a float", element)
        return value

    def conditionals(self, section: str) -> Iterator[_Element]:
        yield from self.need(self.root, section).all("CondProb")

    # -- flattening --------------------------------------------------------------------
    def per_state(
        self, names: list[str], table: np.ndarray, roles: dict[str, int], a: int
    ) -> np.ndarray:
        """The table at action ``a`` for each joint state: (S, trailing axes...)."""
        index: list[Any] = []
        for name in names:
            if name == self.action_var.name:
                index.append(a)
            elif name in roles:
                index.append(self.state_values[roles[name]])
            else:
                break
        out: np.ndarray = table[tuple(index)]
        if not any(isinstance(i, np.ndarray) for i in index):  # no state variable among them
            out = np.broadcast_to(out, (self.n_states, *np.shape(out)))
        return out

    def initial_belief(self) -> np.ndarray:
        b0 = np.ones(self.n_states)
        seen: set[int] = set()
        allowed = {n: self.state_vars[i] for n, i in self.prev.items()}
        for cond in self.conditionals("InitialStateBelief"):
            names, table = self.table(cond, allowed, "ProbTable")
            if len(names) != 1:
                raise self.fail("initial beliefs with parents are not supported", cond)
            i = self.prev[names[0]]
            seen.add(i)
            b0 *= table[self.state_values[i]]
        if len(seen) != len(self.state_vars):
            raise self.fail(
                "<InitialStateBelief> needs one <CondProb> per state variable",
                self.need(self.root, "InitialStateBelief"),
            )
        return b0

    def transitions(self) -> list[sp.csr_matrix]:
        allowed = {self.action_var.name: self.action_var}
        allowed |= {n: self.state_vars[i] for n, i in self.prev.items()}
        allowed |= {n: self.state_vars[i] for n, i in self.curr.items()}
        tables: dict[int, tuple[list[str], np.ndarray, _Element]] = {}
        for cond in self.conditionals("StateTransitionFunction"):
            names, table = self.table(cond, allowed, "ProbTable")
            if names[-1] not in self.curr or any(n in self.curr for n in names[:-1]):
                raise self.fail(
                    "a transition table must be over one current-step variable given action and "
                    "previous-step variables",
                    cond,
                )
            tables[self.curr[names[-1]]] = (names, table, cond)
        if len(tables) != len(self.state_vars):
            raise self.fail(
                "<StateTransitionFunction> needs one <CondProb> per state variable",
                self.need(self.root, "StateTransitionFunction"),
            )
        out = []
        for a in range(self.action_var.size):
            factors = [
                self.per_state(tables[i][0], tables[i][1], self.prev, a)
                for i in range(len(self.state_vars))
            ]
            out.append(self.face_product(factors, tables[0][2]))
        return out

    def observations(self) -> list[sp.csr_matrix]:
        allowed = {self.action_var.name: self.action_var}
        allowed |= {n: self.state_vars[i] for n, i in self.curr.items()}
        allowed |= {v.name: v for v in self.obs_vars}
        tables: dict[str, tuple[list[str], np.ndarray, _Element]] = {}
        for cond in self.conditionals("ObsFunction"):
            names, table = self.table(cond, allowed, "ProbTable")
            if names[-1] not in {v.name for v in self.obs_vars} or any(
                n not in self.curr and n != self.action_var.name for n in names[:-1]
            ):
                raise self.fail(
                    "an observation table must be over one observation variable given action and "
                    "current-step variables",
                    cond,
                )
            tables[names[-1]] = (names, table, cond)
        if len(tables) != len(self.obs_vars):
            raise self.fail(
                "<ObsFunction> needs one <CondProb> per observation variable",
                self.need(self.root, "ObsFunction"),
            )
        out = []
        for a in range(self.action_var.size):
            factors = [self.per_state(*tables[v.name][:2], self.curr, a) for v in self.obs_vars]
            out.append(self.face_product(factors, tables[self.obs_vars[0].name][2]))
        return out

    def rewards(self, T: list[sp.csr_matrix]) -> np.ndarray:
        allowed = {self.action_var.name: self.action_var}
        allowed |= {n: self.state_vars[i] for n, i in self.prev.items()}
        allowed |= {n: self.state_vars[i] for n, i in self.curr.items()}
        R = np.zeros((self.action_var.size, self.n_states))
        for func in self.need(self.root, "RewardFunction").all("Func"):
            names, table = self.table(func, allowed, "ValueTable")
            uses_next = any(n in self.curr for n in names)
            for a in range(self.action_var.size):
                if not uses_next:
                    R[a] += np.broadcast_to(
                        self.per_state(names, table, self.prev, a), (self.n_states,)
                    )
                    continue
                # a reward on the next state too: its expectation under T, entry by entry
                coo = T[a].tocoo()
                index: list[Any] = []
                for name in names:
                    if name == self.action_var.name:
                        index.append(a)
                    elif name in self.prev:
                        index.append(self.state_values[self.prev[name]][coo.row])
                    else:
                        index.append(self.state_values[self.curr[name]][coo.col])
                np.add.at(R[a], coo.row, coo.data * table[tuple(index)])
        return R

    def face_product(self, factors: list[np.ndarray], element: _Element) -> sp.csr_matrix:
        """Row-wise Kronecker product of per-state distributions (S, k_i) -> (S, prod k_i)."""
        rows = np.arange(self.n_states)
        cols = np.zeros(self.n_states, dtype=np.int64)
        vals = np.ones(self.n_states)
        width = 1
        for factor in factors:
            f = sp.csr_matrix(np.asarray(factor, dtype=float).reshape(self.n_states, -1))
            counts = np.diff(f.indptr)[rows]
            self.check_size("the flattened matrix", int(counts.sum()), element)
            take = np.repeat(np.arange(len(rows)), counts)
            starts = f.indptr[rows][take]
            within = np.arange(len(take)) - np.repeat(np.cumsum(counts) - counts, counts)
            pos = starts + within
            rows, cols, vals = (
                rows[take],
                cols[take] * f.shape[1] + f.indices[pos],
                vals[take] * f.data[pos],
            )
            width *= f.shape[1]
        return sp.csr_matrix((vals, (rows, cols)), shape=(self.n_states, width))

    def read(self) -> SparsePOMDP:
        discount_element = self.need(self.root, "Discount")
        discount = self.number(discount_element.text.strip(), discount_element)
        self.read_variables()
        b0 = self.initial_belief()
        T = self.transitions()
        O = self.observations()
        R = self.rewards(T)
        labels = [
            "|".join(v.values[i] for v, i in zip(self.state_vars, column))
            for column in self.state_values.T
        ]
        obs_values = np.array(
            np.unravel_index(np.arange(self.n_obs), [v.size for v in self.obs_vars])
        ).reshape(len(self.obs_vars), -1)
        obs_labels = [
            "|".join(v.values[i] for v, i in zip(self.obs_vars, column)) for column in obs_values.T
        ]
        try:
            return SparsePOMDP(
                T=tuple(T),
                O=tuple(O),
                R_as=R,
                b0=b0,
                discount=discount,
                states=tuple(labels),
                actions=self.action_var.values,
                observations=tuple(obs_labels),
            )
        except ModelValidationError as error:
            raise PomdpxFormatError(
                f"the file does not describe a valid POMDP: {error}", self.origin
            ) from error


def parse_pomdpx(
    data: bytes | str, origin: str = "<string>", max_entries: int = DEFAULT_MAX_ENTRIES
) -> SparsePOMDP:
    """The POMDP a ``.pomdpx`` text describes, flattened (see the module notes).

    Raises
    ------
    PomdpxFormatError
        The text is not a ``.pomdpx`` model this reader supports; the message says where.
    """
    raw = data.encode("utf-8") if isinstance(data, str) else data
    return _Reader(_parse_xml(raw, origin), origin, max_entries).read()


def read_pomdpx(path: str | PathLike[str], max_entries: int = DEFAULT_MAX_ENTRIES) -> SparsePOMDP:
    """The POMDP in the ``.pomdpx`` file at ``path``; errors name the path as given."""
    return parse_pomdpx(Path(path).read_bytes(), origin=str(path), max_entries=max_entries)
