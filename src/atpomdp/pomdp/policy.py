"""Alpha-vector policies, saved as JSON or in pomdp-solve's ``.alpha`` format."""

from __future__ import annotations

import json
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Protocol

import numpy as np

from atpomdp.pomdp.model import TabularPOMDP
from atpomdp.readers import parse_json, read_text

JSON_FORMAT = "atpomdp-alpha-policy"


class Policy(Protocol):
    """What every solver returns: a map from beliefs to actions with a value estimate."""

    def action(self, belief: np.ndarray) -> int: ...

    def value(self, belief: np.ndarray) -> float: ...

    def action_values(self, belief: np.ndarray) -> np.ndarray:
        """A value for each action at ``belief``, shape (A,), that explains the choice."""
        ...


#: The most actions a policy may have when its actions are not named (they get labels a0, a1...).
MAX_UNLABELLED_ACTIONS = 100_000


class PolicyFileError(ValueError):
    """A policy file cannot be read; the message names the file and line."""


@dataclass(frozen=True, eq=False)
class AlphaVectorPolicy:
    """A piecewise-linear convex value function: V(b) = max_i alphas[i] · b.

    Attributes
    ----------
    alphas : ndarray, shape (N, S)
        One alpha vector per row.
    alpha_actions : ndarray of int, shape (N,)
        The action at the root of each vector's conditional plan.
    actions : tuple of str
        Action labels (length A); ``alpha_actions`` index into it.
    states : tuple of str
        State labels (length S), kept so a policy cannot be used with the wrong model.
    metadata : dict
        Free-form solver facts (bounds, time, solver name), saved with the policy.
    """

    alphas: np.ndarray
    alpha_actions: np.ndarray
    actions: tuple[str, ...] = ()
    states: tuple[str, ...] = ()
    metadata: dict[str, Any] = field(default_factory=dict)

    def __post_init__(self) -> None:
        alphas = np.array(self.alphas, dtype=float, ndmin=2)
        if alphas.ndim != 2 or alphas.shape[1] == 0:
            raise ValueError(
                f"alpha vectors must form an (N, S) array with S >= 1; got shape {alphas.shape}"
            )
        raw_actions = np.asarray(self.alpha_actions)
        if raw_actions.size and (
            raw_actions.dtype.kind not in "iuf"
            or (raw_actions.dtype.kind == "f" and not np.all(raw_actions == np.round(raw_actions)))
        ):
            raise ValueError(f"alpha actions must be integers; got {raw_actions.tolist()!r}")
        acts = np.array(raw_actions, dtype=np.int64).reshape(-1)
        if alphas.shape[0] == 0 or alphas.shape[0] != acts.shape[0]:
            raise ValueError(
                f"need one action per alpha vector; got {alphas.shape[0]} vectors, "
                f"{acts.shape[0]} actions"
            )
        if not np.isfinite(alphas).all():
            raise ValueError("alpha vectors must be finite")
        n_actions = len(self.actions) if self.actions else int(acts.max()) + 1
        if (
            not self.actions and n_actions > MAX_UNLABELLED_ACTIONS
        ):  # each would get a label a0, a1...
            raise ValueError(
                f"alpha action {n_actions - 1} without action labels; at most "
                f"{MAX_UNLABELLED_ACTIONS - 1} "
                "unless the actions are named"
            )
        if acts.min() < 0 or acts.max() >= n_actions:
            raise ValueError(f"alpha actions must lie in 0..{n_actions - 1}")
        if self.states and len(self.states) != alphas.shape[1]:
            raise ValueError(
                f"{len(self.states)} state labels for vectors of length {alphas.shape[1]}"
            )
        alphas.setflags(write=False)
        acts.setflags(write=False)
        object.__setattr__(self, "alphas", alphas)
        object.__setattr__(self, "alpha_actions", acts)
        object.__setattr__(
            self, "actions", tuple(self.actions) or tuple(f"a{i}" for i in range(n_actions))
        )
        object.__setattr__(self, "states", tuple(self.states))

    @property
    def n_actions(self) -> int:
        return len(self.actions)

    def value(self, belief: np.ndarray) -> float:
        return float(np.max(self.alphas @ belief))

    def action(self, belief: np.ndarray) -> int:
        return int(self.alpha_actions[int(np.argmax(self.alphas @ belief))])

    def action_values(self, belief: np.ndarray) -> np.ndarray:
        """For each action, the best value of a vector rooted at it (``-inf`` if none), shape (A,).

        Each entry is the value of a conditional plan that starts with that action, so it is a
        lower bound on that action's optimal Q-value at ``belief``.
        """
        values = self.alphas @ belief
        out = np.full(self.n_actions, -np.inf)
        np.maximum.at(out, self.alpha_actions, values)
        return out

    def lookahead_values(self, model: TabularPOMDP, belief: np.ndarray) -> np.ndarray:
        """One-step lookahead Q(b, a) = R(b, a) + γ Σ_o max_i alphas[i] · (T O b)_{a,o}, shape (A,).

        Defined for every action, so it explains why the policy did not choose the others.
        Only the states the successors can reach enter the products, which keeps this cheap
        for the sparse beliefs of structured models.
        """
        reach = np.tensordot(belief, model.T, axes=([0], [1]))  # (A, S')
        unnormalised = reach[:, None, :] * model.O.transpose(0, 2, 1)  # (A, O, S')
        support = np.flatnonzero(reach.any(axis=0))
        flat = unnormalised.reshape(-1, model.n_states)[:, support]
        best = (flat @ self.alphas[:, support].T).max(axis=1)
        future = best.reshape(model.n_actions, model.n_observations).sum(axis=1)
        values: np.ndarray = model.R_as @ belief + model.discount * future
        return values

    def check_model(self, model: TabularPOMDP) -> None:
        """Raise if the policy was made for a model with other states or actions."""
        if self.alphas.shape[1] != model.n_states:
            raise ValueError(
                f"policy has vectors over {self.alphas.shape[1]} states; model has {model.n_states}"
            )
        if self.states and self.states != model.states:
            raise ValueError("policy state labels differ from the model's")
        if len(self.actions) != model.n_actions:
            raise ValueError(f"policy has {len(self.actions)} actions; model has {model.n_actions}")

    # ----------------------------------------------------------------- files
    def save(self, path: str | Path) -> None:
        """Save as ``.json`` (labels and metadata included) or ``.alpha`` (pomdp-solve)."""
        path = Path(path)
        if path.suffix == ".alpha":
            path.write_text(self.to_alpha_text())
        else:
            path.write_text(json.dumps(self.to_dict(), indent=1))

    @classmethod
    def load(
        cls, path: str | Path, actions: Sequence[str] = (), states: Sequence[str] = ()
    ) -> AlphaVectorPolicy:
        path = Path(path)
        text = read_text(path, PolicyFileError, "policy file")
        if path.suffix == ".alpha":
            return cls.from_alpha_text(text, actions=actions, states=states, origin=str(path))
        return cls.from_dict(parse_json(text, str(path), PolicyFileError), origin=str(path))

    def to_dict(self) -> dict[str, Any]:
        return {
            "format": JSON_FORMAT,
            "version": 1,
            "states": list(self.states),
            "actions": list(self.actions),
            "alpha_actions": [int(a) for a in self.alpha_actions],
            "alphas": [[float(x) for x in row] for row in self.alphas],
            "metadata": self.metadata,
        }

    @classmethod
    def from_dict(cls, data: dict[str, Any], origin: str = "<dict>") -> AlphaVectorPolicy:
        if not isinstance(data, dict) or data.get("format") != JSON_FORMAT:
            raise PolicyFileError(f"{origin}: not an {JSON_FORMAT} file (field 'format')")
        for key in ("actions", "alpha_actions", "alphas"):
            if key not in data:
                raise PolicyFileError(f"{origin}: missing field '{key}'")
        _check_json_field(origin, "alpha_actions", data["alpha_actions"], _is_int_list)
        _check_json_field(origin, "alphas", data["alphas"], _is_matrix)
        _check_json_field(origin, "actions", data["actions"], _is_str_list)
        _check_json_field(origin, "states", data.get("states", []), _is_str_list)
        _check_json_field(
            origin, "metadata", data.get("metadata", {}), lambda v: isinstance(v, dict)
        )
        try:
            return cls(
                alphas=np.array(data["alphas"], dtype=float),
                alpha_actions=np.array(data["alpha_actions"], dtype=np.int64),
                actions=tuple(data["actions"]),
                states=tuple(data.get("states", ())),
                metadata=dict(data.get("metadata", {})),
            )
        except (
            TypeError,
            ValueError,
            OverflowError,
        ) as exc:  # OverflowError: an index beyond int64
            raise PolicyFileError(f"{origin}: {exc}") from None

    def to_alpha_text(self) -> str:
        """pomdp-solve's format: for each vector an action line, a line of values, a blank line.

        Values are written with ``repr`` so that reading the text back is bit-exact.
        """
        return "".join(
            f"{int(a)}\n{' '.join(repr(float(x)) for x in row)}\n\n"
            for a, row in zip(self.alpha_actions, self.alphas)
        )

    @classmethod
    def from_alpha_text(
        cls,
        text: str,
        actions: Sequence[str] = (),
        states: Sequence[str] = (),
        origin: str = "<alpha>",
    ) -> AlphaVectorPolicy:
        """Read pomdp-solve's format: non-empty lines alternate between an action index and the
        vector's values; blank lines are ignored. Errors name ``origin`` and the line."""
        lines = [(i + 1, line.strip()) for i, line in enumerate(text.splitlines())]
        lines = [(n, line) for n, line in lines if line]
        if not lines:
            raise PolicyFileError(f"{origin}: no alpha vectors (the file has no non-empty line)")
        if len(lines) % 2:
            n_last, line_last = lines[-1]
            raise PolicyFileError(
                f"{origin}:{n_last}: action line {line_last!r} has no vector line after it"
            )
        n_actions = len(actions)
        width = len(states) if states else None
        acts: list[int] = []
        rows: list[list[float]] = []
        for (n_a, line_a), (n_v, line_v) in zip(lines[::2], lines[1::2]):
            try:
                action = int(line_a)
            except ValueError:
                raise PolicyFileError(
                    f"{origin}:{n_a}: expected an action index, got {line_a!r}"
                ) from None
            if action < 0 or (n_actions and action >= n_actions):
                allowed = f"0..{n_actions - 1}" if n_actions else ">= 0"
                raise PolicyFileError(f"{origin}:{n_a}: action index {action} is not in {allowed}")
            try:
                row = [float(x) for x in line_v.split()]
            except ValueError as exc:
                raise PolicyFileError(f"{origin}:{n_v}: bad vector value ({exc})") from None
            if not all(np.isfinite(row)):
                raise PolicyFileError(
                    f"{origin}:{n_v}: vector values must be finite, got {line_v!r}"
                )
            if width is None:
                width = len(row)
            if len(row) != width:
                expected = f"{len(states)} states" if states else f"the first vector had {width}"
                raise PolicyFileError(f"{origin}:{n_v}: vector has {len(row)} values; {expected}")
            acts.append(action)
            rows.append(row)
        try:
            return cls(np.array(rows), np.array(acts), actions=tuple(actions), states=tuple(states))
        except ValueError as exc:
            raise PolicyFileError(f"{origin}: {exc}") from None


@dataclass(frozen=True, eq=False)
class LookaheadPolicy:
    """The greedy one-step lookahead on a value function: ``action_values(b)`` is
    ``value_function.lookahead_values(model, b)`` and ``action(b)`` its first maximum.

    A :class:`Policy` that explains every action, including those it did not choose.
    """

    model: TabularPOMDP
    value_function: AlphaVectorPolicy

    def __post_init__(self) -> None:
        self.value_function.check_model(self.model)

    def action_values(self, belief: np.ndarray) -> np.ndarray:
        return self.value_function.lookahead_values(self.model, belief)

    def action(self, belief: np.ndarray) -> int:
        return int(np.argmax(self.action_values(belief)))

    def value(self, belief: np.ndarray) -> float:
        return float(np.max(self.action_values(belief)))


def _is_number(value: object) -> bool:
    return isinstance(value, (int, float)) and not isinstance(value, bool)


def _is_int_list(value: object) -> bool:
    return isinstance(value, list) and all(
        isinstance(v, int) and not isinstance(v, bool) for v in value
    )


def _is_matrix(value: object) -> bool:
    return isinstance(value, list) and all(
        isinstance(row, list) and all(_is_number(x) for x in row) for row in value
    )


def _is_str_list(value: object) -> bool:
    return isinstance(value, list) and all(isinstance(v, str) for v in value)


def _check_json_field(
    origin: str, name: str, value: object, valid: Callable[[object], bool]
) -> None:
    if not valid(value):
        kinds = {
            "alpha_actions": "a list of integers",
            "alphas": "a list of lists of numbers",
            "actions": "a list of strings",
            "states": "a list of strings",
            "metadata": "an object",
        }
        shown = repr(value)
        if len(shown) > 80:
            shown = shown[:77] + "..."
        raise PolicyFileError(
            f"{origin}: field '{name}' must be {kinds[name]}. Got {shown} instead."
        )
