"""Alpha-vector policies: decisions, lookahead, and exact JSON / pomdp-solve ``.alpha`` files."""

from __future__ import annotations

import json
import re
from pathlib import Path

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from atpomdp.pomdp.generate import random_pomdp
from atpomdp.pomdp.model import TabularPOMDP
from atpomdp.pomdp.policy import (
    JSON_FORMAT,
    AlphaVectorPolicy,
    LookaheadPolicy,
    Policy,
    PolicyFileError,
)

finite_floats = st.floats(allow_nan=False, allow_infinity=False)


@st.composite
def random_policies(
    draw: st.DrawFn, values: st.SearchStrategy[float] = finite_floats
) -> AlphaVectorPolicy:
    """By default any finite floats at all (subnormals, -0.0, huge values), so round-trips are
    tested hard; decision tests pass a bounded range so that dot products cannot overflow."""
    n_states = draw(st.integers(1, 5))
    n_actions = draw(st.integers(1, 4))
    n_vectors = draw(st.integers(1, 6))
    rows = draw(
        st.lists(
            st.lists(values, min_size=n_states, max_size=n_states),
            min_size=n_vectors,
            max_size=n_vectors,
        )
    )
    acts = draw(st.lists(st.integers(0, n_actions - 1), min_size=n_vectors, max_size=n_vectors))
    return AlphaVectorPolicy(
        np.array(rows),
        np.array(acts),
        actions=tuple(f"act{i}" for i in range(n_actions)),
        states=tuple(f"st{i}" for i in range(n_states)),
    )


def simplex_points(n: int) -> st.SearchStrategy[np.ndarray]:
    weights = st.lists(st.floats(0.0, 1.0), min_size=n, max_size=n).filter(lambda w: sum(w) > 1e-3)
    return weights.map(lambda w: np.array(w) / sum(w))


def assert_same_policy(a: AlphaVectorPolicy, b: AlphaVectorPolicy) -> None:
    assert np.array_equal(a.alphas, b.alphas)
    # array_equal treats -0.0 == 0.0; the bit patterns must match too.
    assert a.alphas.tobytes() == b.alphas.tobytes()
    assert np.array_equal(a.alpha_actions, b.alpha_actions)
    assert a.alpha_actions.dtype == b.alpha_actions.dtype == np.int64


def two_vector_policy() -> AlphaVectorPolicy:
    return AlphaVectorPolicy(
        np.array([[1.5, -2.0], [0.25, 3.0]]),
        np.array([0, 2]),
        actions=("a", "b", "c"),
        states=("x", "y"),
    )


# ------------------------------------------------------------------ construction
def test_constructor_makes_read_only_arrays_and_default_labels() -> None:
    policy = AlphaVectorPolicy([[1.0, 2.0], [3.0, 4.0]], [1, 0])
    assert policy.actions == ("a0", "a1")
    assert policy.states == ()
    assert not policy.alphas.flags.writeable and not policy.alpha_actions.flags.writeable
    with pytest.raises(ValueError):
        policy.alphas[0, 0] = 9.0


@pytest.mark.parametrize(
    ("alphas", "acts", "kwargs", "match"),
    [
        ([[1.0, 2.0]], [0, 1], {}, "one action per alpha vector"),
        (np.zeros((0, 2)), [], {}, "one action per alpha vector"),
        ([[1.0, np.nan]], [0], {}, "finite"),
        ([[1.0, np.inf]], [0], {}, "finite"),
        ([[1.0, 2.0]], [-1], {}, "must lie in"),
        ([[1.0, 2.0]], [3], {"actions": ("a", "b")}, r"must lie in 0\.\.1"),
        ([[1.0, 2.0]], [0.5], {}, "must be integers"),
        ([[1.0, 2.0]], ["0"], {}, "must be integers"),
        (np.zeros((2, 2, 2)), [0, 0], {}, r"\(N, S\)"),
        ([[1.0, 2.0]], [0], {"states": ("x", "y", "z")}, "3 state labels for vectors of length 2"),
    ],
)
def test_constructor_rejects_bad_policies(
    alphas: object, acts: object, kwargs: dict, match: str
) -> None:
    with pytest.raises(ValueError, match=match):
        AlphaVectorPolicy(alphas, acts, **kwargs)  # type: ignore[arg-type]


def test_whole_float_actions_are_accepted_as_integers() -> None:
    policy = AlphaVectorPolicy([[1.0]], np.array([2.0]))
    assert policy.alpha_actions.tolist() == [2] and policy.alpha_actions.dtype == np.int64


# ------------------------------------------------------------------ decisions
def test_action_and_value_on_a_hand_made_policy() -> None:
    policy = two_vector_policy()
    # At (1, 0): vector 0 gives 1.5, vector 1 gives 0.25.
    assert policy.value(np.array([1.0, 0.0])) == 1.5
    assert policy.action(np.array([1.0, 0.0])) == 0
    # At (0.5, 0.5): -0.25 vs 1.625.
    assert policy.value(np.array([0.5, 0.5])) == 1.625
    assert policy.action(np.array([0.5, 0.5])) == 2
    values = policy.action_values(np.array([0.5, 0.5]))
    assert values[0] == -0.25 and values[2] == 1.625
    assert values[1] == -np.inf  # no vector is rooted at action 'b'


@settings(max_examples=80, deadline=None)
@given(st.data())
def test_value_action_and_action_values_agree(data: st.DataObject) -> None:
    policy = data.draw(random_policies(st.floats(-1e6, 1e6)))
    n_states = policy.alphas.shape[1]
    belief = data.draw(simplex_points(n_states))
    values = policy.action_values(belief)
    assert values.shape == (policy.n_actions,)
    assert policy.value(belief) == values.max()
    chosen = policy.action(belief)
    assert 0 <= chosen < policy.n_actions
    assert values[chosen] == policy.value(belief)
    for a in range(policy.n_actions):
        rooted = policy.alphas[policy.alpha_actions == a] @ belief
        if rooted.size:
            assert values[a] == pytest.approx(rooted.max(), rel=1e-12, abs=1e-9)
        else:
            assert values[a] == -np.inf


@settings(max_examples=50, deadline=None)
@given(
    st.integers(0, 2**32 - 1),
    st.integers(1, 5),
    st.integers(1, 4),
    st.integers(1, 4),
    st.integers(1, 6),
)
def test_lookahead_equals_brute_force_one_step_lookahead(
    seed: int, n_states: int, n_actions: int, n_obs: int, n_vectors: int
) -> None:
    rng = np.random.default_rng(seed)
    model = random_pomdp(rng, n_states, n_actions, n_obs, discount=0.8, sparsity=0.3)
    policy = AlphaVectorPolicy(
        rng.normal(size=(n_vectors, n_states)) * 10,
        rng.integers(n_actions, size=n_vectors),
        actions=model.actions,
    )
    belief = rng.dirichlet(np.ones(n_states))
    q = policy.lookahead_values(model, belief)
    assert q.shape == (n_actions,)
    for a in range(n_actions):
        reward = sum(
            belief[s] * model.T[a, s, s2] * model.O[a, s2, o] * model.R[a, s, s2, o]
            for s in range(n_states)
            for s2 in range(n_states)
            for o in range(n_obs)
        )
        future = 0.0
        for o in range(n_obs):
            pr_o = sum(
                belief[s] * model.T[a, s, s2] * model.O[a, s2, o]
                for s in range(n_states)
                for s2 in range(n_states)
            )
            if pr_o == 0.0:
                continue
            next_belief = (
                np.array(
                    [
                        sum(belief[s] * model.T[a, s, s2] for s in range(n_states))
                        * model.O[a, s2, o]
                        for s2 in range(n_states)
                    ]
                )
                / pr_o
            )
            future += pr_o * max(float(alpha @ next_belief) for alpha in policy.alphas)
        assert q[a] == pytest.approx(reward + model.discount * future, rel=1e-10, abs=1e-9)


def test_check_model_accepts_a_matching_model_and_rejects_mismatches() -> None:
    model = random_pomdp(np.random.default_rng(3), n_states=2, n_actions=3, n_observations=2)
    model = TabularPOMDP(
        model.T,
        model.O,
        model.R,
        model.b0,
        model.discount,
        states=("x", "y"),
        actions=("a", "b", "c"),
    )
    two_vector_policy().check_model(model)  # does not raise
    AlphaVectorPolicy([[0.0, 0.0]], [0], actions=("a", "b", "c")).check_model(
        model
    )  # no state labels: sizes only
    with pytest.raises(ValueError, match="vectors over 3 states; model has 2"):
        AlphaVectorPolicy([[0.0, 0.0, 0.0]], [0], actions=("a", "b", "c")).check_model(model)
    with pytest.raises(ValueError, match="state labels differ"):
        AlphaVectorPolicy(
            [[0.0, 0.0]], [0], actions=("a", "b", "c"), states=("y", "x")
        ).check_model(model)
    with pytest.raises(ValueError, match="policy has 2 actions; model has 3"):
        AlphaVectorPolicy([[0.0, 0.0]], [1], actions=("a", "b")).check_model(model)


# ------------------------------------------------------------------ JSON files
@settings(max_examples=80, deadline=None)
@given(random_policies())
def test_json_round_trip_is_bit_exact(policy: AlphaVectorPolicy) -> None:
    text = json.dumps(policy.to_dict(), indent=1)
    back = AlphaVectorPolicy.from_dict(json.loads(text))
    assert_same_policy(policy, back)
    assert back.actions == policy.actions and back.states == policy.states


def test_json_file_round_trip_keeps_labels_and_metadata(tmp_path: Path) -> None:
    policy = AlphaVectorPolicy(
        np.array([[0.1, -0.0, 5e-324], [1.7976931348623157e308, -1 / 3, 2.0**-1074]]),
        np.array([1, 0]),
        actions=("left", "right"),
        states=("x", "y", "z"),
        metadata={"solver": "hand", "bound_gap": 0.01},
    )
    path = tmp_path / "policy.json"
    policy.save(path)
    data = json.loads(path.read_text())
    assert data["format"] == JSON_FORMAT and data["version"] == 1
    back = AlphaVectorPolicy.load(path)
    assert_same_policy(policy, back)
    assert back.actions == ("left", "right") and back.states == ("x", "y", "z")
    assert back.metadata == {"solver": "hand", "bound_gap": 0.01}


def write_json(tmp_path: Path, text: str) -> Path:
    path = tmp_path / "broken.json"
    path.write_text(text)
    return path


def valid_policy_dict() -> dict:
    return two_vector_policy().to_dict()


def test_json_syntax_error_names_file_and_line(tmp_path: Path) -> None:
    text = json.dumps(valid_policy_dict(), indent=1).splitlines()
    text[3] = text[3] + " oops"
    path = write_json(tmp_path, "\n".join(text))
    with pytest.raises(
        PolicyFileError, match="^" + re.escape(f"{path}, line 4, column ") + ".*not valid JSON"
    ):
        AlphaVectorPolicy.load(path)


@pytest.mark.parametrize(
    ("change", "field"),
    [
        ({"format": "something-else"}, "format"),
        ({"alpha_actions": [0.5, 1]}, "alpha_actions"),
        ({"alpha_actions": [True, 0]}, "alpha_actions"),
        ({"alpha_actions": "0 1"}, "alpha_actions"),
        ({"alphas": [["1.5", -2.0], [0.25, 3.0]]}, "alphas"),
        ({"alphas": [1.5, -2.0]}, "alphas"),
        ({"actions": [1, 2, 3]}, "actions"),
        ({"states": "xy"}, "states"),
        ({"metadata": [1]}, "metadata"),
    ],
)
def test_json_field_of_wrong_type_names_file_and_field(
    tmp_path: Path, change: dict, field: str
) -> None:
    path = write_json(tmp_path, json.dumps({**valid_policy_dict(), **change}))
    with pytest.raises(PolicyFileError) as info:
        AlphaVectorPolicy.load(path)
    assert str(info.value).startswith(f"{path}:")
    assert f"'{field}'" in str(info.value)


@pytest.mark.parametrize("field", ["actions", "alpha_actions", "alphas"])
def test_json_missing_field_names_file_and_field(tmp_path: Path, field: str) -> None:
    data = valid_policy_dict()
    del data[field]
    path = write_json(tmp_path, json.dumps(data))
    with pytest.raises(PolicyFileError, match="^" + re.escape(f"{path}: missing field '{field}'")):
        AlphaVectorPolicy.load(path)


@pytest.mark.parametrize(
    ("change", "match"),
    [
        ({"alphas": [[1.5, -2.0], [0.25]]}, "inhomogeneous|sequence"),
        ({"alpha_actions": [0]}, "one action per alpha vector"),
        ({"alpha_actions": [0, 5]}, "must lie in"),
        ({"states": ["x", "y", "z"]}, "3 state labels"),
    ],
)
def test_json_inconsistent_policy_names_file(tmp_path: Path, change: dict, match: str) -> None:
    path = write_json(tmp_path, json.dumps({**valid_policy_dict(), **change}))
    with pytest.raises(PolicyFileError, match="^" + re.escape(f"{path}: ") + f".*({match})"):
        AlphaVectorPolicy.load(path)


def test_json_non_finite_value_is_rejected(tmp_path: Path) -> None:
    path = write_json(tmp_path, json.dumps(valid_policy_dict()).replace("3.0", "NaN"))
    with pytest.raises(
        PolicyFileError, match="^" + re.escape(f"{path}: alpha vectors must be finite")
    ):
        AlphaVectorPolicy.load(path)


def test_missing_file_is_a_policy_file_error(tmp_path: Path) -> None:
    path = tmp_path / "nowhere.json"
    with pytest.raises(PolicyFileError, match="^" + re.escape(f"{path}: cannot read policy file")):
        AlphaVectorPolicy.load(path)


# ------------------------------------------------------------------ .alpha files
def test_alpha_text_has_pomdp_solve_layout() -> None:
    # pomdp-solve writes, per vector: the action index, the values, then an empty line.
    assert two_vector_policy().to_alpha_text() == "0\n1.5 -2.0\n\n2\n0.25 3.0\n\n"


@settings(max_examples=80, deadline=None)
@given(random_policies())
def test_alpha_layout_is_action_line_vector_line_blank_line(policy: AlphaVectorPolicy) -> None:
    lines = policy.to_alpha_text().split("\n")
    assert lines[-1] == ""  # the text ends with a newline
    lines = lines[:-1]
    assert len(lines) == 3 * len(policy.alphas)
    for i, (a, alpha) in enumerate(zip(policy.alpha_actions, policy.alphas)):
        assert lines[3 * i] == str(int(a))
        assert [float(x) for x in lines[3 * i + 1].split(" ")] == alpha.tolist()
        assert lines[3 * i + 2] == ""


@settings(max_examples=80, deadline=None)
@given(random_policies())
def test_alpha_round_trip_is_bit_exact(policy: AlphaVectorPolicy) -> None:
    back = AlphaVectorPolicy.from_alpha_text(
        policy.to_alpha_text(), actions=policy.actions, states=policy.states
    )
    assert_same_policy(policy, back)


def test_alpha_file_round_trip(tmp_path: Path) -> None:
    policy = two_vector_policy()
    path = tmp_path / "tiger.alpha"
    policy.save(path)
    assert path.read_text() == policy.to_alpha_text()
    back = AlphaVectorPolicy.load(path, actions=policy.actions, states=policy.states)
    assert_same_policy(policy, back)
    assert back.actions == policy.actions and back.states == policy.states


def test_reads_pomdp_solve_output_with_trailing_spaces() -> None:
    # pomdp-solve prints every value followed by a space and each vector followed by "\n\n".
    text = "0\n-81.5975 3.01448 \n\n2\n28.4207 28.4207 \n\n1\n3.01448 -81.5975 \n\n"
    policy = AlphaVectorPolicy.from_alpha_text(text, actions=("listen", "open-left", "open-right"))
    assert policy.alpha_actions.tolist() == [0, 2, 1]
    assert policy.alphas.tolist() == [[-81.5975, 3.01448], [28.4207, 28.4207], [3.01448, -81.5975]]


@pytest.mark.parametrize(
    ("text", "line", "match", "kwargs"),
    [
        ("0\n1.0 2.0\n\n1\n", 4, "action line '1' has no vector line", {}),
        ("0\n1.0 2.0\n\n1.5\n3.0 4.0\n", 4, "expected an action index, got '1.5'", {}),
        ("zero\n1.0 2.0\n", 1, "expected an action index", {}),
        ("0\n1.0 2.0\n\n1\n3.0 four\n", 5, "bad vector value", {}),
        ("0\n1.0 2.0\n\n1\n3.0\n", 5, "vector has 1 values; the first vector had 2", {}),
        ("0\n1.0 nan\n", 2, "vector values must be finite", {}),
        ("0\n1.0 2.0\n\n-1\n3.0 4.0\n", 4, "action index -1 is not in >= 0", {}),
        (
            "0\n1.0 2.0\n\n2\n3.0 4.0\n",
            4,
            r"action index 2 is not in 0\.\.1",
            {"actions": ("a", "b")},
        ),
        ("0\n1.0 2.0\n", 2, "vector has 2 values; 3 states", {"states": ("x", "y", "z")}),
    ],
)
def test_malformed_alpha_file_names_file_and_line(
    tmp_path: Path, text: str, line: int, match: str, kwargs: dict
) -> None:
    path = tmp_path / "bad.alpha"
    path.write_text(text)
    with pytest.raises(PolicyFileError, match="^" + re.escape(f"{path}:{line}: ") + match):
        AlphaVectorPolicy.load(path, **kwargs)


@pytest.mark.parametrize("text", ["", "\n\n  \n"])
def test_empty_alpha_file_is_rejected(tmp_path: Path, text: str) -> None:
    path = tmp_path / "empty.alpha"
    path.write_text(text)
    with pytest.raises(PolicyFileError, match="^" + re.escape(f"{path}: no alpha vectors")):
        AlphaVectorPolicy.load(path)


def test_policy_file_error_is_a_value_error() -> None:
    assert issubclass(PolicyFileError, ValueError)


@settings(max_examples=30, deadline=None)
@given(st.integers(0, 10_000))
def test_lookahead_policy_acts_greedily_on_its_action_values(seed: int) -> None:
    rng = np.random.default_rng(seed)
    model = random_pomdp(rng, 5, 3, 2, discount=0.8, sparsity=0.3)
    vectors = AlphaVectorPolicy(
        rng.normal(size=(4, 5)), rng.integers(3, size=4), actions=model.actions
    )
    policy: Policy = LookaheadPolicy(model, vectors)
    belief = rng.dirichlet(np.ones(5))
    values = policy.action_values(belief)
    np.testing.assert_array_equal(values, vectors.lookahead_values(model, belief))
    assert policy.action(belief) == int(np.argmax(values))
    assert policy.value(belief) == float(values.max())
