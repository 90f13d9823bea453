"""Sparse storage (the same results as dense), the .pomdpx reader, time limits that are kept
(the solve returns valid bounds), and the compiled Monte-Carlo check of a policy."""

from __future__ import annotations

from importlib import resources

import numpy as np
import pytest
import scipy.sparse as sp

from atpomdp.pomdp.generate import random_pomdp
from atpomdp.pomdp.model import ModelValidationError
from atpomdp.pomdp.pomdpx import PomdpxFormatError, parse_pomdpx
from atpomdp.pomdp.problems import load_problem
from atpomdp.pomdp.simulate import discounted_return
from atpomdp.pomdp.solvers import PointBasedSolver
from atpomdp.pomdp.solvers.mdp import blind_lower_bound_vectors, fib_vectors, qmdp_vectors
from atpomdp.pomdp.solvers.point_based import build_search
from atpomdp.pomdp.solvers.structure import observable_blocks
from atpomdp.pomdp.sparse import SparsePOMDP, as_sparse

#: The tiger problem as a .pomdpx file (shipped beside tiger.pomdp).
TIGER_POMDPX = resources.files("atpomdp.pomdp.problems").joinpath("tiger.pomdpx").read_text()

# Two state variables (a position that moves deterministically, a coin that a flip
# randomises) and two observation variables, to check the flattening order and products.
FACTORED_POMDPX = """<pomdpx>
<Discount>0.9</Discount>
<Variable>
  <StateVar vnamePrev="pos_0" vnameCurr="pos_1"><NumValues>3</NumValues></StateVar>
  <StateVar vnamePrev="coin_0" vnameCurr="coin_1"><ValueEnum>heads tails</ValueEnum></StateVar>
  <ObsVar vname="where"><NumValues>3</NumValues></ObsVar>
  <ObsVar vname="glint"><ValueEnum>yes no</ValueEnum></ObsVar>
  <ActionVar vname="act"><ValueEnum>right flip</ValueEnum></ActionVar>
  <RewardVar vname="r"/>
</Variable>
<InitialStateBelief>
  <CondProb><Var>pos_0</Var><Parent>null</Parent>
    <Parameter><Entry><Instance>-</Instance><ProbTable>1 0 0</ProbTable></Entry></Parameter></CondProb>
  <CondProb><Var>coin_0</Var><Parent>null</Parent>
    <Parameter><Entry><Instance>-</Instance><ProbTable>0.25 0.75</ProbTable></Entry></Parameter></CondProb>
</InitialStateBelief>
<StateTransitionFunction>
  <CondProb><Var>pos_1</Var><Parent>act pos_0</Parent>
    <Parameter type="TBL">
      <Entry><Instance>right - -</Instance><ProbTable>0 1 0  0 0 1  0 0 1</ProbTable></Entry>
      <Entry><Instance>flip - -</Instance><ProbTable>identity</ProbTable></Entry>
    </Parameter></CondProb>
  <CondProb><Var>coin_1</Var><Parent>act coin_0</Parent>
    <Parameter type="TBL">
      <Entry><Instance>* - -</Instance><ProbTable>identity</ProbTable></Entry>
      <Entry><Instance>flip * -</Instance><ProbTable>0.5 0.5</ProbTable></Entry>
    </Parameter></CondProb>
</StateTransitionFunction>
<ObsFunction>
  <CondProb><Var>where</Var><Parent>pos_1</Parent>
    <Parameter type="TBL"><Entry><Instance>- -</Instance><ProbTable>identity</ProbTable></Entry></Parameter></CondProb>
  <CondProb><Var>glint</Var><Parent>act coin_1</Parent>
    <Parameter type="TBL">
      <Entry><Instance>* - -</Instance><ProbTable>0.8 0.2 0.3 0.7</ProbTable></Entry>
    </Parameter></CondProb>
</ObsFunction>
<RewardFunction>
  <Func><Var>r</Var><Parent>act pos_1 coin_1</Parent>
    <Parameter type="TBL">
      <Entry><Instance>* s2 heads</Instance><ValueTable>5</ValueTable></Entry>
    </Parameter></Func>
  <Func><Var>r</Var><Parent>act</Parent>
    <Parameter type="TBL"><Entry><Instance>flip</Instance><ValueTable>-1</ValueTable></Entry></Parameter></Func>
</RewardFunction>
</pomdpx>
"""  # noqa: E501 (one table per line, as such files are written)


# -- sparse storage ----------------------------------------------------------------------
def test_sparse_model_round_trips_and_validates() -> None:
    model = random_pomdp(np.random.default_rng(0), 6, 3, 4, discount=0.9, sparsity=0.5)
    sparse = SparsePOMDP.from_tabular(model)
    assert all(sp.issparse(m) for m in (*sparse.T, *sparse.O))
    back = sparse.to_tabular()
    np.testing.assert_array_equal(back.T, model.T)
    np.testing.assert_array_equal(back.O, model.O)
    np.testing.assert_allclose(back.R_as, model.R_as, rtol=0, atol=1e-12)
    bad = [m.copy() for m in sparse.T]
    bad[1] = sp.csr_matrix(bad[1].toarray() * 0.5)
    with pytest.raises(ModelValidationError, match=r"T\[1\]\[0, :\] sums to"):
        SparsePOMDP(tuple(bad), sparse.O, sparse.R_as, sparse.b0, sparse.discount)


@pytest.mark.parametrize("seed", [1, 2, 3])
def test_dense_and_sparse_models_give_the_same_bounds(seed: int) -> None:
    model = random_pomdp(np.random.default_rng(seed), 7, 3, 3, discount=0.9, sparsity=0.6)
    sparse = SparsePOMDP.from_tabular(model)
    for bound in (qmdp_vectors, fib_vectors, blind_lower_bound_vectors):
        np.testing.assert_allclose(bound(sparse), bound(model), rtol=0, atol=1e-9)
    np.testing.assert_array_equal(observable_blocks(sparse), observable_blocks(model))
    # the search on the dense model and on the sparse one built apart (with explicit zeros
    # stored in its matrices) takes the same steps and proves the same bounds
    explicit = SparsePOMDP(
        T=tuple(_with_explicit_zeros(model.T[a]) for a in range(model.n_actions)),
        O=tuple(_with_explicit_zeros(model.O[a]) for a in range(model.n_actions)),
        R_as=model.R_as,
        b0=model.b0,
        discount=model.discount,
    )
    np.testing.assert_allclose(
        _bounds_after_trials(explicit), _bounds_after_trials(model), rtol=0, atol=1e-9
    )


def _with_explicit_zeros(dense: np.ndarray) -> sp.csr_matrix:
    rows, cols = np.indices(dense.shape)
    return sp.csr_matrix((dense.ravel(), (rows.ravel(), cols.ravel())), shape=dense.shape)


def _bounds_after_trials(model: object, trials: int = 30) -> list[tuple[float, float]]:
    search = build_search(as_sparse(model))  # type: ignore[arg-type]
    b0 = np.asarray(search.model.b0)
    out = []
    for k in range(trials):
        lower, upper = search.bounds(b0)
        search.trial(b0, max(1e-4, 0.9 * (upper - lower)), 60, follow_lower=k % 2 == 1)
        search.maintain(b0)
        out.append(search.bounds(b0))
    return out


# -- the .pomdpx reader ------------------------------------------------------------------
def test_pomdpx_tiger_is_the_shipped_tiger() -> None:
    read = parse_pomdpx(TIGER_POMDPX, origin="tiger.pomdpx").to_tabular()
    tiger = load_problem("tiger")
    assert read.states == tiger.states and read.actions == tiger.actions
    assert read.observations == tiger.observations
    for name in ("T", "O", "b0", "R_as"):
        np.testing.assert_allclose(getattr(read, name), getattr(tiger, name), rtol=0, atol=1e-15)
    assert read.discount == tiger.discount


def test_pomdpx_factored_tables_flatten_into_products() -> None:
    model = parse_pomdpx(FACTORED_POMDPX, origin="f.pomdpx")
    assert model.n_states == 6 and model.n_observations == 6
    assert model.states[:3] == ("s0|heads", "s0|tails", "s1|heads")  # first variable slowest
    assert model.observations[1] == "o0|no"
    np.testing.assert_allclose(model.b0, [0.25, 0.75, 0, 0, 0, 0])
    T = model.to_tabular().T
    right, flip = 0, 1
    assert T[right, 0, 2] == 1.0 and T[right, 4, 4] == 1.0  # s0|heads -> s1|heads; s2 stays
    np.testing.assert_allclose(T[flip, 3], [0, 0, 0.5, 0.5, 0, 0])  # s1|tails: the coin flips
    O = model.to_tabular().O
    np.testing.assert_allclose(O[right, 2], [0, 0, 0.8, 0.2, 0, 0])  # where = 1, glint from heads
    # a reward on the next state is taken in expectation: flipping at s2 lands on heads half the
    # time
    np.testing.assert_allclose(model.R_as[flip], [-1, -1, -1, -1, 1.5, 1.5])
    np.testing.assert_allclose(model.R_as[right], [0, 0, 5, 0, 5, 0])


@pytest.mark.parametrize(
    "old, new, fragment",
    [
        ("<ProbTable>0.5 0.5</ProbTable>", "<ProbTable>0.5</ProbTable>", "needs 2 numbers"),
        (
            "<Instance>listen *</Instance>",
            "<Instance>listen up</Instance>",
            "'up' is not a value of tiger_0",
        ),
        (
            '<Parameter type="TBL"><Entry><Instance>-</Instance>',
            '<Parameter type="DD"><Entry><Instance>-</Instance>',
            "only table parameters",
        ),
        (
            "<ValueTable>-1</ValueTable>",
            "<ValueTable>" + "9" * 5000 + "</ValueTable>",
            "too large for a float",
        ),
        ("<ValueTable>-1</ValueTable>", "<ValueTable>one</ValueTable>", "bad number 'one'"),
        ("</RewardFunction>", "</RewardFunctio>", "not well-formed XML"),
        (
            '<Parent>act tiger_0</Parent>\n    <Parameter type="TBL">\n      '
            "<Entry><Instance>listen - -",
            '<Parent>act tiger_9</Parent>\n    <Parameter type="TBL">\n      '
            "<Entry><Instance>listen - -",
            "unknown or misplaced variable 'tiger_9'",
        ),
    ],
)
def test_pomdpx_errors_name_file_line_and_element(old: str, new: str, fragment: str) -> None:
    assert old in TIGER_POMDPX
    text = TIGER_POMDPX.replace(old, new, 1)
    with pytest.raises(PomdpxFormatError, match="tiger.pomdpx:[0-9]+: ") as info:
        parse_pomdpx(text, origin="tiger.pomdpx")
    assert fragment in str(info.value) and len(str(info.value)) < 400
    line = text[: text.index(new)].count("\n") + 1
    assert info.value.line is not None and abs(info.value.line - line) <= 3


def test_pomdpx_sizes_are_checked_before_allocating() -> None:
    text = FACTORED_POMDPX.replace(
        "<NumValues>3</NumValues></StateVar>", "<NumValues>" + "9" * 30 + "</NumValues></StateVar>"
    )
    with pytest.raises(PomdpxFormatError, match="positive integer"):
        parse_pomdpx(text)
    text = FACTORED_POMDPX.replace(
        "<NumValues>3</NumValues></StateVar>", "<NumValues>100000</NumValues></StateVar>"
    )
    with pytest.raises(PomdpxFormatError, match="more than the reader's limit of 1,000"):
        parse_pomdpx(text, max_entries=1_000)


# -- time limits and the compiled Monte-Carlo check ----------------------------------------
def test_a_tiny_time_limit_returns_valid_bounds_and_a_policy() -> None:
    model = as_sparse(
        random_pomdp(np.random.default_rng(5), 300, 4, 6, discount=0.95, sparsity=0.97)
    )
    outcome = PointBasedSolver(target_gap=1e-6, time_limit=0.01).run(model)
    meta = outcome.metadata
    assert meta["lower_bound"] <= meta["upper_bound"]
    floor = float(model.R_as.min()) / (1 - model.discount)
    ceiling = float(model.R_as.max()) / (1 - model.discount)
    assert floor - 1e-9 <= meta["lower_bound"] and meta["upper_bound"] <= ceiling + 1e-9
    policy = outcome.policy()
    assert policy.value(model.b0) == pytest.approx(meta["lower_bound"], abs=1e-9)
    assert 0 <= policy.action(model.b0) < model.n_actions


@pytest.mark.parametrize("name", ["tiger", "cheese"])
def test_compiled_simulation_agrees_with_the_reference_simulator(name: str) -> None:
    model = load_problem(name)
    outcome = PointBasedSolver(target_gap=1e-3, time_limit=5).run(model)
    compiled = outcome.simulate(4000, 150, seed=3)
    mean, se = discounted_return(model, outcome.policy(), np.random.default_rng(3), 4000, 150)
    compiled_se = compiled.std(ddof=1) / np.sqrt(len(compiled))
    assert abs(compiled.mean() - mean) <= 4 * np.hypot(se, compiled_se) + 1e-9
    assert compiled.mean() >= outcome.metadata["lower_bound"] - 4 * compiled_se - 1e-3
