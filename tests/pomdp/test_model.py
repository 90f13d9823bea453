"""TabularPOMDP: validation messages, reward broadcasting, immutability, derived arrays."""

from __future__ import annotations

import itertools
import re

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from atpomdp.pomdp.generate import random_pomdp
from atpomdp.pomdp.model import PROBABILITY_TOLERANCE, ModelValidationError, TabularPOMDP

N_ACTIONS, N_STATES, N_OBS = 2, 3, 2


def valid_arrays() -> dict[str, np.ndarray]:
    """A small valid model's arrays: T (2, 3, 3), O (2, 3, 2), R (2, 3, 3, 2), b0 (3,)."""
    T = np.array(
        [
            [[0.5, 0.5, 0.0], [0.25, 0.25, 0.5], [0.0, 0.0, 1.0]],
            [[1.0, 0.0, 0.0], [0.0, 1.0, 0.0], [0.125, 0.375, 0.5]],
        ]
    )
    O = np.array(
        [
            [[0.75, 0.25], [0.5, 0.5], [0.0, 1.0]],
            [[1.0, 0.0], [0.25, 0.75], [0.5, 0.5]],
        ]
    )
    R = np.arange(N_ACTIONS * N_STATES * N_STATES * N_OBS, dtype=float).reshape(
        N_ACTIONS, N_STATES, N_STATES, N_OBS
    )
    b0 = np.array([0.5, 0.25, 0.25])
    return {"T": T, "O": O, "R": R, "b0": b0}


def make(**overrides: object) -> TabularPOMDP:
    arrays: dict[str, object] = dict(valid_arrays())
    arrays.setdefault("discount", 0.9)
    arrays.update(overrides)
    return TabularPOMDP(**arrays)  # type: ignore[arg-type]


@st.composite
def random_models(draw: st.DrawFn) -> TabularPOMDP:
    seed = draw(st.integers(0, 2**32 - 1))
    return random_pomdp(
        np.random.default_rng(seed),
        n_states=draw(st.integers(1, 6)),
        n_actions=draw(st.integers(1, 4)),
        n_observations=draw(st.integers(1, 5)),
        discount=draw(st.floats(0.0, 0.99)),
        sparsity=draw(st.sampled_from([0.0, 0.5, 0.9])),
        reward_shape=draw(st.sampled_from(["as", "ass", "asso"])),
    )


# ------------------------------------------------------------------ valid model
def test_valid_model_keeps_arrays_and_makes_default_labels() -> None:
    arrays = valid_arrays()
    model = make()
    for name, value in arrays.items():
        assert np.array_equal(getattr(model, name), value)
    assert model.discount == 0.9
    assert (model.n_actions, model.n_states, model.n_observations) == (N_ACTIONS, N_STATES, N_OBS)
    assert model.states == ("s0", "s1", "s2")
    assert model.actions == ("a0", "a1")
    assert model.observations == ("o0", "o1")


def test_explicit_labels_are_kept_in_order() -> None:
    model = make(states=["x", "y", "z"], actions=("go", "stay"), observations=("beep", "quiet"))
    assert model.states == ("x", "y", "z")
    assert model.actions == ("go", "stay")
    assert model.observations == ("beep", "quiet")


def test_nested_lists_are_accepted() -> None:
    arrays = valid_arrays()
    model = TabularPOMDP(
        T=arrays["T"].tolist(),
        O=arrays["O"].tolist(),
        R=arrays["R"].tolist(),
        b0=arrays["b0"].tolist(),
        discount=0.5,
    )
    assert np.array_equal(model.T, arrays["T"])
    assert model.R.dtype == np.float64


# ------------------------------------------------------------------ shapes
@pytest.mark.parametrize(
    ("name", "bad_shape"),
    [
        ("T", (N_STATES, N_STATES)),  # missing the action axis
        ("T", (N_ACTIONS, N_STATES, N_STATES + 1)),
        ("T", (N_ACTIONS, N_STATES, N_STATES, 1)),
        ("O", (N_ACTIONS + 1, N_STATES, N_OBS)),
        ("O", (N_ACTIONS, N_STATES + 1, N_OBS)),
        ("O", (N_ACTIONS, N_STATES)),
        ("R", (N_ACTIONS,)),
        ("R", (N_ACTIONS + 1, N_STATES)),
        ("R", (N_ACTIONS, N_STATES + 1)),
        ("R", (N_ACTIONS, N_STATES, N_STATES + 1)),
        ("R", (N_ACTIONS, N_STATES, N_STATES, N_OBS + 1)),
        ("R", (N_ACTIONS, N_STATES, N_STATES, N_OBS, 1)),
        ("b0", (N_STATES + 1,)),
        ("b0", (1, N_STATES)),
    ],
)
def test_wrong_shape_is_rejected_naming_array_and_shape(
    name: str, bad_shape: tuple[int, ...]
) -> None:
    # Uniform rows keep every probability check satisfied, so only the shape can be wrong.
    bad = np.full(bad_shape, 1.0 / bad_shape[-1])
    with pytest.raises(ModelValidationError) as info:
        make(**{name: bad})
    message = str(info.value)
    assert message.startswith(name)
    assert str(bad_shape) in message


def test_empty_state_or_observation_set_is_rejected() -> None:
    with pytest.raises(ModelValidationError, match=r"^T .*\(1, 0, 0\)"):
        TabularPOMDP(
            T=np.zeros((1, 0, 0)),
            O=np.zeros((1, 0, 1)),
            R=np.zeros((1, 0)),
            b0=np.zeros(0),
            discount=0.5,
        )
    arrays = valid_arrays()
    with pytest.raises(ModelValidationError, match=r"^O .*\(2, 3, 0\)"):
        make(O=np.zeros((N_ACTIONS, N_STATES, 0)), R=arrays["R"][..., :0])


@pytest.mark.parametrize("name", ["T", "O", "R", "b0"])
def test_non_numeric_array_is_a_model_error(name: str) -> None:
    with pytest.raises(ModelValidationError, match=rf"^{name} must be a numeric array"):
        make(**{name: [["a", "b"], ["c", "d"]]})


# ------------------------------------------------------------------ entries
@pytest.mark.parametrize("bad_value", [np.nan, np.inf, -np.inf])
@pytest.mark.parametrize(
    ("name", "index"),
    [("T", (1, 2, 0)), ("O", (0, 1, 1)), ("R", (1, 0, 2, 1)), ("b0", (2,))],
)
def test_non_finite_entry_is_named_with_index_and_value(
    name: str, index: tuple[int, ...], bad_value: float
) -> None:
    arrays = valid_arrays()
    arrays[name][index] = bad_value
    with pytest.raises(ModelValidationError) as info:
        make(**{name: arrays[name]})
    message = str(info.value)
    assert f"{name}[{', '.join(map(str, index))}]" in message
    assert repr(float(bad_value)) in message  # 'nan', 'inf' or '-inf'
    assert "finite" in message


def test_non_finite_reward_index_is_given_in_the_shape_that_was_passed() -> None:
    R2 = np.zeros((N_ACTIONS, N_STATES))
    R2[1, 2] = np.nan
    with pytest.raises(ModelValidationError, match=re.escape("R[1, 2] is nan")):
        make(R=R2)


@pytest.mark.parametrize(
    ("name", "row", "values"),
    [("T", (1, 2), [-0.25, 0.75, 0.5]), ("O", (0, 1), [-0.25, 1.25])],
)
def test_negative_probability_is_named_with_index_and_value(
    name: str, row: tuple[int, int], values: list[float]
) -> None:
    arrays = valid_arrays()
    arrays[name][row] = values  # the row still sums to exactly 1
    with pytest.raises(ModelValidationError) as info:
        make(**{name: arrays[name]})
    message = str(info.value)
    assert f"{name}[{row[0]}, {row[1]}, 0] is -0.25" in message
    assert "np.float64" not in message


def test_negative_initial_belief_entry_is_named() -> None:
    with pytest.raises(ModelValidationError, match=re.escape("b0[1] is -0.5")):
        make(b0=np.array([1.0, -0.5, 0.5]))


@pytest.mark.parametrize(("name", "row"), [("T", (1, 2)), ("O", (0, 1))])
def test_row_not_summing_to_one_names_row_and_sum(name: str, row: tuple[int, int]) -> None:
    arrays = valid_arrays()
    arrays[name][row + (0,)] += 0.125
    expected_sum = float(arrays[name][row].sum())
    with pytest.raises(ModelValidationError) as info:
        make(**{name: arrays[name]})
    message = str(info.value)
    assert f"{name}[{row[0]}, {row[1]}, :] sums to {expected_sum!r}" in message


def test_initial_belief_not_summing_to_one_is_rejected() -> None:
    with pytest.raises(ModelValidationError, match=re.escape("b0 sums to 0.75")):
        make(b0=np.array([0.5, 0.25, 0.0]))


def test_row_sum_tolerance_is_1e_9() -> None:
    assert PROBABILITY_TOLERANCE == 1e-9
    arrays = valid_arrays()
    inside = arrays["T"].copy()
    inside[0, 0] = [0.5, 0.5 + 1e-10, 0.0]
    make(T=inside)  # within tolerance: accepted
    outside = arrays["T"].copy()
    outside[0, 0] = [0.5, 0.5 + 1e-8, 0.0]
    with pytest.raises(ModelValidationError, match=re.escape("T[0, 0, :] sums to")):
        make(T=outside)


def test_zero_row_is_rejected() -> None:
    arrays = valid_arrays()
    arrays["T"][1, 1] = 0.0
    with pytest.raises(ModelValidationError, match=re.escape("T[1, 1, :] sums to 0.0")):
        make(T=arrays["T"])


# ------------------------------------------------------------------ discount and labels
@pytest.mark.parametrize("discount", [-0.1, 1.0, 1.5, float("nan"), float("inf"), "often", None])
def test_discount_outside_unit_interval_is_rejected(discount: object) -> None:
    with pytest.raises(ModelValidationError) as info:
        make(discount=discount)
    message = str(info.value)
    assert "discount" in message and "[0, 1)" in message
    assert repr(discount) in message


@pytest.mark.parametrize("discount", [0.0, 0.5, 0.999999])
def test_discount_inside_unit_interval_is_kept(discount: float) -> None:
    assert make(discount=discount).discount == discount


@pytest.mark.parametrize(
    ("kind", "labels", "position"),
    [
        ("states", ("x", "y", "x"), 2),
        ("actions", ("go", "go"), 1),
        ("observations", ("same", "same"), 1),
    ],
)
def test_duplicate_label_is_named(kind: str, labels: tuple[str, ...], position: int) -> None:
    with pytest.raises(
        ModelValidationError, match=re.escape(f"{kind}[{position}] = {labels[position]!r}")
    ):
        make(**{kind: labels})


@pytest.mark.parametrize(
    ("kind", "labels", "expected"),
    [
        ("states", ("x", "y"), 3),
        ("actions", ("go", "stay", "wait"), 2),
        ("observations", ("o",), 2),
    ],
)
def test_wrong_label_count_is_named(kind: str, labels: tuple[str, ...], expected: int) -> None:
    with pytest.raises(
        ModelValidationError,
        match=re.escape(f"{kind} has {len(labels)} labels for {expected} indices"),
    ):
        make(**{kind: labels})


def test_model_validation_error_is_a_value_error() -> None:
    assert issubclass(ModelValidationError, ValueError)


# ------------------------------------------------------------------ rewards
def test_reward_given_per_action_and_state_is_broadcast() -> None:
    R2 = np.arange(N_ACTIONS * N_STATES, dtype=float).reshape(N_ACTIONS, N_STATES) - 2.5
    model = make(R=R2)
    assert model.R.shape == (N_ACTIONS, N_STATES, N_STATES, N_OBS)
    for a, s, s2, o in itertools.product(
        range(N_ACTIONS), range(N_STATES), range(N_STATES), range(N_OBS)
    ):
        assert model.R[a, s, s2, o] == R2[a, s]


def test_reward_given_per_transition_is_broadcast() -> None:
    R3 = (
        np.arange(N_ACTIONS * N_STATES * N_STATES, dtype=float).reshape(
            N_ACTIONS, N_STATES, N_STATES
        )
        * 0.5
    )
    model = make(R=R3)
    assert model.R.shape == (N_ACTIONS, N_STATES, N_STATES, N_OBS)
    for a, s, s2, o in itertools.product(
        range(N_ACTIONS), range(N_STATES), range(N_STATES), range(N_OBS)
    ):
        assert model.R[a, s, s2, o] == R3[a, s, s2]


def test_full_reward_is_kept_and_singleton_axes_broadcast() -> None:
    R4 = valid_arrays()["R"]
    assert np.array_equal(make(R=R4).R, R4)
    per_end_state = R4[:, :, :, :1]  # shape (A, S, S, 1)
    model = make(R=per_end_state)
    for o in range(N_OBS):
        assert np.array_equal(model.R[..., o], per_end_state[..., 0])


def test_expected_reward_matches_brute_force_sum() -> None:
    model = make()
    for a, s in itertools.product(range(N_ACTIONS), range(N_STATES)):
        expected = sum(
            model.T[a, s, s2] * model.O[a, s2, o] * model.R[a, s, s2, o]
            for s2 in range(N_STATES)
            for o in range(N_OBS)
        )
        assert model.R_as[a, s] == pytest.approx(expected, rel=1e-12, abs=1e-12)


@settings(max_examples=40, deadline=None)
@given(random_models())
def test_derived_arrays_match_brute_force_on_random_models(model: TabularPOMDP) -> None:
    A, S, O = model.n_actions, model.n_states, model.n_observations
    for a, s in itertools.product(range(A), range(S)):
        expected_as = sum(
            model.T[a, s, s2] * model.O[a, s2, o] * model.R[a, s, s2, o]
            for s2 in range(S)
            for o in range(O)
        )
        assert model.R_as[a, s] == pytest.approx(expected_as, rel=1e-12, abs=1e-11)
        for s2 in range(S):
            expected_ass = sum(model.O[a, s2, o] * model.R[a, s, s2, o] for o in range(O))
            assert model.R_ass[a, s, s2] == pytest.approx(expected_ass, rel=1e-12, abs=1e-11)
            for o in range(O):
                assert model.TO[a, o, s, s2] == model.T[a, s, s2] * model.O[a, s2, o]


@settings(max_examples=60, deadline=None)
@given(random_models())
def test_random_valid_models_construct_with_stochastic_rows(model: TabularPOMDP) -> None:
    assert np.all(model.T >= 0) and np.all(model.O >= 0) and np.all(model.b0 >= 0)
    assert np.all(np.abs(model.T.sum(axis=2) - 1.0) <= PROBABILITY_TOLERANCE)
    assert np.all(np.abs(model.O.sum(axis=2) - 1.0) <= PROBABILITY_TOLERANCE)
    assert abs(model.b0.sum() - 1.0) <= PROBABILITY_TOLERANCE
    assert model.R.shape == (model.n_actions, model.n_states, model.n_states, model.n_observations)
    # Rebuilding from the validated arrays gives the same model.
    again = TabularPOMDP(model.T, model.O, model.R, model.b0, model.discount)
    assert again.allclose(model, atol=0.0)


# ------------------------------------------------------------------ immutability
@pytest.mark.parametrize("name", ["T", "O", "R", "b0", "R_as", "R_ass", "TO"])
def test_arrays_are_read_only(name: str) -> None:
    array = getattr(make(), name)
    assert not array.flags.writeable
    with pytest.raises(ValueError):
        array.flat[0] = 123.0


@pytest.mark.parametrize("reward_rank", [2, 3, 4])
def test_model_owns_its_arrays(reward_rank: int) -> None:
    arrays = valid_arrays()
    arrays["R"] = arrays["R"][(slice(None),) * reward_rank + (0,) * (4 - reward_rank)].copy()
    model = make(**arrays)
    before = {name: np.array(getattr(model, name)) for name in ("T", "O", "R", "b0")}
    expected_as = np.array(model.R_as)
    for value in arrays.values():
        value[...] = 7.0  # scribble over every array the caller still holds
    for name, value in before.items():
        assert np.array_equal(getattr(model, name), value), name
    assert np.array_equal(model.R_as, expected_as)


def test_fields_cannot_be_reassigned() -> None:
    model = make()
    with pytest.raises(AttributeError):
        model.discount = 0.5  # type: ignore[misc]


# ------------------------------------------------------------------ helpers
def test_index_accepts_labels_and_indices() -> None:
    model = make(states=("x", "y", "z"), actions=("go", "stay"), observations=("beep", "quiet"))
    assert model.index("state", "z") == 2
    assert model.index("state", 1) == 1
    assert model.index("action", np.int64(1)) == 1
    assert model.index("observation", "beep") == 0
    with pytest.raises(KeyError, match="unknown action 'jump'"):
        model.index("action", "jump")
    with pytest.raises(KeyError, match="out of range"):
        model.index("state", 3)
    with pytest.raises(KeyError, match="out of range"):
        model.index("state", -1)


def test_with_initial_belief_changes_only_b0() -> None:
    model = make(states=("x", "y", "z"))
    other = model.with_initial_belief(np.array([0.0, 0.0, 1.0]))
    assert np.array_equal(other.b0, [0.0, 0.0, 1.0])
    assert np.array_equal(model.b0, valid_arrays()["b0"])
    for name in ("T", "O", "R"):
        assert np.array_equal(getattr(other, name), getattr(model, name))
    assert other.states == model.states and other.discount == model.discount
    with pytest.raises(ModelValidationError, match="b0 sums to 2.0"):
        model.with_initial_belief(np.array([1.0, 1.0, 0.0]))


def test_allclose_detects_each_difference() -> None:
    model = make()
    assert model.allclose(make())
    arrays = valid_arrays()
    arrays["R"][1, 2, 0, 1] += 1e-9
    assert not model.allclose(make(R=arrays["R"]))
    assert model.allclose(make(R=arrays["R"]), atol=1e-8)
    assert not model.allclose(make(discount=0.8))
    assert not model.allclose(make(states=("x", "y", "z")))


def test_a_reward_without_end_state_or_observation_axes_is_not_materialised() -> None:
    rng = np.random.default_rng(0)
    T = rng.dirichlet(np.ones(50), size=(2, 50))
    O = rng.dirichlet(np.ones(40), size=(2, 50))
    R = rng.normal(size=(2, 50))
    model = TabularPOMDP(T=T, O=O, R=R, b0=np.full(50, 1 / 50), discount=0.9)
    assert model.R.shape == (2, 50, 50, 40) and model.R.strides[2:] == (0, 0)
    assert np.array_equal(model.R_as, R)
    rebuilt = model.with_initial_belief(np.eye(50)[3])
    assert rebuilt.R.strides[2:] == (0, 0) and np.array_equal(rebuilt.R_as, R)
    np.testing.assert_allclose(rebuilt.R_ass, np.broadcast_to(R[:, :, None], (2, 50, 50)))
