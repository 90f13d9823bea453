"""Tests for exact value iteration by incremental pruning and its certified bounds."""

from __future__ import annotations

import dataclasses
import itertools
import warnings

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from atpomdp.pomdp.generate import random_pomdp
from atpomdp.pomdp.model import TabularPOMDP
from atpomdp.pomdp.problems import load_problem
from atpomdp.pomdp.solvers.exact import (
    ExactValueIteration,
    TimeLimitReached,
    dominance_check,
    exact_backup,
    max_improvement,
    pointwise_undominated,
    prune,
    simplex_grid,
)
from atpomdp.pomdp.solvers.mdp import fib_vectors

LISTEN, OPEN_LEFT, OPEN_RIGHT = range(3)


def tiger(discount: float) -> TabularPOMDP:
    """Tiger as shipped (its definition is checked in test_problems), at another discount."""
    return dataclasses.replace(load_problem("tiger"), discount=discount)


def expectimax_value(model: TabularPOMDP, belief: np.ndarray, horizon: int) -> float:
    """Finite-horizon optimal value by full search of the belief tree (no alpha vectors)."""
    if horizon == 0:
        return 0.0
    best = -np.inf
    for a in range(model.n_actions):
        q = float(model.R_as[a] @ belief)
        predicted = belief @ model.T[a]
        for o in range(model.n_observations):
            joint = predicted * model.O[a, :, o]
            p = joint.sum()
            if p > 0:
                q += model.discount * p * expectimax_value(model, joint / p, horizon - 1)
        best = max(best, q)
    return best


def unpruned_backup(model: TabularPOMDP, alphas: np.ndarray) -> np.ndarray:
    """Every vector of H V: one per action and choice of next vector for each observation."""
    rows = []
    for a in range(model.n_actions):
        for choice in itertools.product(range(len(alphas)), repeat=model.n_observations):
            future = sum(model.T[a] @ (model.O[a, :, o] * alphas[i]) for o, i in enumerate(choice))
            rows.append(model.R_as[a] + model.discount * future)
    return np.array(rows)


def random_beliefs(rng: np.random.Generator, n_states: int, n: int) -> np.ndarray:
    return np.vstack([rng.dirichlet(np.ones(n_states), size=n), np.eye(n_states)])


def solve_quietly(model: TabularPOMDP, **kwargs: object):
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", RuntimeWarning)
        return ExactValueIteration(**kwargs).solve(model)  # type: ignore[arg-type]


def tiger_controller_value(discount: float) -> float:
    """Value at the uniform belief of "listen until the growls lean two ways to one side, then
    open the other door", solved exactly as a linear system over (controller node, state)."""
    # Nodes: net growl count -1, 0, +1 (listen), then open-right (count +2), open-left (-2).
    nodes = {-1: 0, 0: 1, 1: 2, "open-right": 3, "open-left": 4}
    n = 2 * len(nodes)
    A = np.eye(n)
    b = np.zeros(n)

    def idx(node: object, s: int) -> int:
        return 2 * nodes[node] + s

    hear_left = {0: 0.85, 1: 0.15}  # P(hear the tiger on the left | tiger-left, tiger-right)
    for count in (-1, 0, 1):
        for s in (0, 1):
            b[idx(count, s)] = -1.0
            for step, p in ((1, hear_left[s]), (-1, 1 - hear_left[s])):
                nxt = count + step
                target = "open-right" if nxt == 2 else "open-left" if nxt == -2 else nxt
                A[idx(count, s), idx(target, s)] -= discount * p
    for node, door_reward in (("open-right", (10.0, -100.0)), ("open-left", (-100.0, 10.0))):
        for s in (0, 1):
            b[idx(node, s)] = door_reward[s]
            for s2 in (0, 1):
                A[idx(node, s), idx(0, s2)] -= discount * 0.5
    values = np.linalg.solve(A, b)
    return 0.5 * (values[idx(0, 0)] + values[idx(0, 1)])


# Tiger, γ = 0.95, horizon 15 from V_0 = 0: the exact value function pinned by AI-Toolbox's
# IncrementalPruningTests.cpp (which agrees with Cassandra's pomdp-solve). Mirror images
# (swap the two states) complete the 47 vectors.
TIGER_95_HORIZON_15_HALF = np.array(
    [
        [-91.2960462266272685383228236, 18.7039537733727385671045340],
        [-18.6647017255443259386993304, 15.6400519533182436049401076],
        [-9.2894374007652391611600251, 15.2372532254717185651315958],
        [-9.1073394270104568448687132, 15.2281474451412623949408953],
        [-9.0719322042323611299252661, 15.2255070494616866483283957],
        [-9.0672250658686337487779383, 15.2249840340879405431451232],
        [-8.3962682348594448455969541, 15.1437884651934897561886828],
        [-6.7962580607883573691196943, 14.9335465202520900618310407],
        [-6.7682403332796141626204189, 14.9297173844606003711987796],
        [-6.7671170519224235206934281, 14.9295586137774591861671070],
        [-6.6978832295572425792329341, 14.9185440901028592008970008],
        [-6.6354675954011774763330322, 14.9063263567442980672694830],
        [3.5978798439707659895248071, 12.6727487351471701515492896],
        [3.5992293947774589568666670, 12.6724513959643871885418775],
        [3.6317770490051213272408859, 12.6650349386826608366618530],
        [6.0145190916743329623272984, 12.1003254654811005508463495],
        [6.7813661312330246744295437, 11.9029852210666327039234602],
        [6.7861614182552472129827947, 11.9016412132853162120227353],
        [6.8103730465170482233361327, 11.8915302737326413762275479],
        [6.8937259587727552911928797, 11.8396199916215500991256704],
        [9.1762520832364025125116314, 10.1851615813664171383834400],
        [9.3272070958679975660743366, 10.0684107617843388027267792],
        [9.3329596904102434251626619, 10.0635752364107489142952545],
    ]
)
TIGER_95_HORIZON_15_MIDDLE = np.array([[9.7284247446776745960050903, 9.7284247446776745960050903]])


def lexsorted(vectors: np.ndarray) -> np.ndarray:
    return vectors[np.lexsort(vectors.T[::-1])]


# --------------------------------------------------------------------------- golden values
def test_tiger_075_infinite_horizon_matches_pomdp_solve() -> None:
    # R package pomdp (Hahsler), documentation of solve_POMDP(Tiger) with discount 0.75:
    # "Total expected reward: 1.933439", value function rows (tiger-left, tiger-right)
    # (-98.549921, 11.450079), (-10.854299, 6.516937), (1.933439, 1.933439) and mirrors,
    # at belief points 0.003349418, 0.15, 0.5, 0.85, 0.996650582 on tiger-left.
    policy = ExactValueIteration(epsilon=1e-7).solve(tiger(0.75))
    meta = policy.metadata
    assert meta["converged"] and meta["max_gap"] <= 1e-7
    assert meta["lower_bound"] <= 1.933439 + 5e-7 and 1.933439 - 5e-7 <= meta["upper_bound"]
    published = np.array(
        [
            [-98.549921, 11.450079],
            [-10.854299, 6.516937],
            [1.933439, 1.933439],
            [6.516937, -10.854299],
            [11.450079, -98.549921],
        ]
    )
    for p in (0.003349418, 0.15, 0.5, 0.85, 0.996650582):
        b = np.array([p, 1 - p])
        assert policy.value(b) == pytest.approx((published @ b).max(), abs=2e-6)
    # The published grid solution is a lower bound on V*, so it never exceeds our upper bound.
    grid = simplex_grid(2, 2001)
    assert (
        (grid @ published.T).max(axis=1)
        <= (grid @ policy.alphas.T).max(axis=1) + meta["max_gap"] + 1e-6
    ).all()


def test_tiger_095_infinite_horizon_is_the_two_growl_controller_value() -> None:
    # The two-growl controller is a policy, so its value is a lower bound on V*; the solver's
    # certified interval must contain it and be within epsilon of it. The literature figure
    # for V*(uniform) is 19.3713.
    policy = ExactValueIteration(epsilon=1e-6).solve(tiger(0.95))
    meta = policy.metadata
    controller = tiger_controller_value(0.95)
    assert controller == pytest.approx(19.3713, abs=1e-4)
    assert meta["converged"] and meta["upper_bound"] - meta["lower_bound"] <= 1e-6
    assert meta["lower_bound"] - 1e-9 <= controller <= meta["upper_bound"] + 1e-9
    assert policy.action(np.array([0.5, 0.5])) == LISTEN
    assert policy.action(np.array([0.85, 0.15])) == LISTEN
    assert policy.action(np.array([0.97, 0.03])) == OPEN_RIGHT
    assert policy.action(np.array([0.03, 0.97])) == OPEN_LEFT


def test_tiger_095_horizon_15_value_function_matches_ai_toolbox() -> None:
    model = tiger(0.95)
    alphas, actions = np.zeros((1, 2)), np.zeros(1, dtype=np.int64)
    for _ in range(15):
        backup = exact_backup(model, alphas, actions)
        alphas, actions = backup.alphas, backup.alpha_actions
    truth = np.vstack(
        [TIGER_95_HORIZON_15_HALF, TIGER_95_HORIZON_15_HALF[:, ::-1], TIGER_95_HORIZON_15_MIDDLE]
    )
    assert len(alphas) == len(truth) == 47
    np.testing.assert_allclose(lexsorted(alphas), lexsorted(truth), rtol=0, atol=1e-9)
    opening = {tuple(np.round(v, 6)): int(a) for v, a in zip(alphas, actions) if a != LISTEN}
    assert opening == {(-91.296046, 18.703954): OPEN_LEFT, (18.703954, -91.296046): OPEN_RIGHT}


def test_tiger_075_horizon_10_matches_pomdp_solve_enumeration() -> None:
    # R package pomdp documentation: solve_POMDP(Tiger, method = "enum", horizon = 10) with
    # discount 0.75 reports "Total expected reward: 1.661560".
    model = tiger(0.75)
    alphas, actions = np.zeros((1, 2)), np.zeros(1, dtype=np.int64)
    for _ in range(10):
        backup = exact_backup(model, alphas, actions)
        alphas, actions = backup.alphas, backup.alpha_actions
    assert (alphas @ model.b0).max() == pytest.approx(1.661560, abs=5e-7)


# --------------------------------------------------------------------------- brute force
@pytest.mark.parametrize("horizon", [1, 2, 3, 4])
def test_tiger_finite_horizon_matches_belief_tree_search(horizon: int) -> None:
    model = tiger(0.95)
    alphas, actions = np.zeros((1, 2)), np.zeros(1, dtype=np.int64)
    for _ in range(horizon):
        backup = exact_backup(model, alphas, actions)
        alphas, actions = backup.alphas, backup.alpha_actions
    for p in (0.0, 0.1, 0.3, 0.5, 0.62, 0.9, 0.97, 1.0):
        b = np.array([p, 1 - p])
        assert (alphas @ b).max() == pytest.approx(expectimax_value(model, b, horizon), abs=1e-9)


@settings(max_examples=15, deadline=None)
@given(
    seed=st.integers(0, 2**32 - 1),
    n_states=st.integers(2, 3),
    n_actions=st.integers(1, 2),
    n_observations=st.integers(1, 2),
    horizon=st.integers(1, 3),
)
def test_finite_horizon_backups_match_belief_tree_search_on_random_models(
    seed: int, n_states: int, n_actions: int, n_observations: int, horizon: int
) -> None:
    rng = np.random.default_rng(seed)
    model = random_pomdp(rng, n_states, n_actions, n_observations, discount=0.9, sparsity=0.3)
    alphas, actions = np.zeros((1, n_states)), np.zeros(1, dtype=np.int64)
    for _ in range(horizon):
        backup = exact_backup(model, alphas, actions)
        alphas, actions = backup.alphas, backup.alpha_actions
    for b in random_beliefs(rng, n_states, 5):
        assert (alphas @ b).max() == pytest.approx(expectimax_value(model, b, horizon), abs=1e-7)


@settings(max_examples=25, deadline=None)
@given(
    seed=st.integers(0, 2**32 - 1),
    n_states=st.integers(2, 3),
    n_actions=st.integers(1, 3),
    n_observations=st.integers(1, 3),
    n_vectors=st.integers(1, 4),
)
def test_pruned_backup_has_the_unpruned_value_function(
    seed: int, n_states: int, n_actions: int, n_observations: int, n_vectors: int
) -> None:
    rng = np.random.default_rng(seed)
    model = random_pomdp(rng, n_states, n_actions, n_observations, discount=0.9)
    alphas = rng.uniform(-10, 10, size=(n_vectors, n_states))
    full = unpruned_backup(model, alphas)
    backup = exact_backup(model, alphas, np.zeros(n_vectors, dtype=np.int64))
    assert len(backup.alphas) <= len(full)
    beliefs = random_beliefs(rng, n_states, 300)
    pruned_values = (beliefs @ backup.alphas.T).max(axis=1)
    full_values = (beliefs @ full.T).max(axis=1)
    assert (pruned_values <= full_values + 1e-9).all()
    assert (pruned_values >= full_values - backup.error_bound - 1e-9).all()
    # Every kept vector is one of the unpruned ones (summed in another order).
    distance = np.abs(backup.alphas[:, None, :] - full[None, :, :]).max(axis=2).min(axis=1)
    assert (distance <= 1e-9).all()
    # ... and each one's root action builds it: R_a is its share of immediate reward.
    for vector, a in zip(backup.alphas, backup.alpha_actions):
        block = full[a * n_vectors**n_observations : (a + 1) * n_vectors**n_observations]
        assert np.abs(block - vector).max(axis=1).min() <= 1e-9


# --------------------------------------------------------------------------- pruning
def test_prune_drops_vectors_under_a_mixture_and_keeps_those_above() -> None:
    # [0.4, 0.4] is below max(b1, b2) >= 0.5 everywhere though no single vector dominates it.
    kept, error = prune(np.array([[1.0, 0.0], [0.0, 1.0], [0.4, 0.4]]), 1e-9)
    assert sorted(kept.tolist()) == [0, 1]
    assert error == 0.0
    # [0.6, 0.6] beats both near the uniform belief; the repeated first vector goes.
    kept, _ = prune(np.array([[1.0, 0.0], [0.0, 1.0], [0.6, 0.6], [1.0, 0.0]]), 1e-9)
    assert sorted(kept.tolist()) == [0, 1, 2]
    # Within tolerance of the envelope counts as dominated, and the loss is reported.
    kept, error = prune(np.array([[1.0, 0.0], [0.0, 1.0], [0.5 + 1e-7, 0.5 + 1e-7]]), 1e-6)
    assert sorted(kept.tolist()) == [0, 1]
    assert error == pytest.approx(1e-7, rel=1e-3)


def test_pointwise_pass_keeps_one_of_identical_vectors_and_drops_dominated() -> None:
    vectors = np.array([[1.0, 2.0], [1.0, 2.0], [0.5, 2.0], [3.0, -1.0]])
    assert pointwise_undominated(vectors).tolist() == [0, 3]


@settings(max_examples=50, deadline=None)
@given(seed=st.integers(0, 2**32 - 1), n=st.integers(1, 40), n_states=st.integers(1, 4))
def test_prune_keeps_the_upper_envelope(seed: int, n: int, n_states: int) -> None:
    rng = np.random.default_rng(seed)
    vectors = rng.normal(size=(n, n_states))
    kept, error = prune(vectors, 1e-9)
    assert 0.0 <= error <= 1e-9
    assert len(set(kept.tolist())) == len(kept) >= 1
    beliefs = random_beliefs(rng, n_states, 400)
    full = (beliefs @ vectors.T).max(axis=1)
    pruned = (beliefs @ vectors[kept].T).max(axis=1)
    assert (pruned <= full + 1e-12).all() and (pruned >= full - 1e-9).all()
    # Each kept vector is needed: some belief sees it strictly above all the other kept ones.
    for i in range(len(kept)):
        others = np.delete(vectors[kept], i, axis=0)
        if len(others):
            assert dominance_check(vectors[kept[i]], others).advantage > 0


@settings(max_examples=50, deadline=None)
@given(seed=st.integers(0, 2**32 - 1), n=st.integers(1, 20), n_states=st.integers(1, 4))
def test_dominance_certificate_bounds_the_gap_at_every_belief(
    seed: int, n: int, n_states: int
) -> None:
    rng = np.random.default_rng(seed)
    others = rng.normal(size=(n, n_states))
    w = rng.normal(size=n_states)
    check = dominance_check(w, others)
    assert check.advantage <= check.certificate + 1e-12
    assert check.certificate - check.advantage <= 1e-7  # both sides of the LP optimum
    beliefs = random_beliefs(rng, n_states, 500)
    gaps = beliefs @ w - (beliefs @ others.T).max(axis=1)
    assert (gaps <= check.certificate + 1e-12).all()
    # The combination is under the envelope: at most the best vector at every belief.
    assert (beliefs @ check.combination <= (beliefs @ others.T).max(axis=1) + 1e-12).all()


@settings(max_examples=30, deadline=None)
@given(seed=st.integers(0, 2**32 - 1), n_states=st.integers(1, 4))
def test_max_improvement_bounds_the_rise_of_one_envelope_over_another(
    seed: int, n_states: int
) -> None:
    rng = np.random.default_rng(seed)
    old = rng.normal(size=(rng.integers(1, 8), n_states))
    new = rng.normal(size=(rng.integers(1, 8), n_states))
    bound = max_improvement(new, old)
    beliefs = np.vstack([random_beliefs(rng, n_states, 500), simplex_grid(n_states, 200)])
    rise = (beliefs @ new.T).max(axis=1) - (beliefs @ old.T).max(axis=1)
    assert bound >= max(rise.max(), 0.0) - 1e-12
    assert bound <= max(rise.max(), 0.0) + 0.5  # a bound, not a blanket: the grid sees near the max
    assert max_improvement(old, old) == pytest.approx(0.0, abs=1e-12)


# --------------------------------------------------------------------------- solver bounds
@settings(max_examples=15, deadline=None)
@given(
    seed=st.integers(0, 2**32 - 1),
    n_states=st.integers(2, 3),
    discount=st.sampled_from([0.5, 0.7]),
    sparsity=st.sampled_from([0.0, 0.3]),
)
def test_exact_vi_bounds_are_within_epsilon_and_consistent_across_precisions(
    seed: int, n_states: int, discount: float, sparsity: float
) -> None:
    model = random_pomdp(np.random.default_rng(seed), n_states, 2, 2, discount, sparsity)
    # The time limit only guards against a pathological draw; the bounds hold either way.
    coarse = solve_quietly(model, epsilon=1e-1, time_limit=20)
    fine = solve_quietly(model, epsilon=1e-3, time_limit=20)
    for policy, epsilon in ((coarse, 1e-1), (fine, 1e-3)):
        meta = policy.metadata
        assert meta["lower_bound"] <= meta["upper_bound"]
        assert meta["lower_bound"] == pytest.approx(policy.value(model.b0), abs=1e-12)
        if meta["converged"]:
            assert meta["upper_bound"] - meta["lower_bound"] <= epsilon
    # Both intervals contain V*(b0), so they overlap; and V* never exceeds the FIB bound.
    assert fine.metadata["lower_bound"] <= coarse.metadata["upper_bound"] + 1e-9
    assert coarse.metadata["lower_bound"] <= fine.metadata["upper_bound"] + 1e-9
    assert fine.metadata["lower_bound"] <= float((fib_vectors(model) @ model.b0).max()) + 1e-9
    # Everywhere, not only at b0: the fine lower bound stays under the coarse upper bound.
    beliefs = random_beliefs(np.random.default_rng(seed), n_states, 100)
    fine_lower = (beliefs @ fine.alphas.T).max(axis=1)
    coarse_upper = (beliefs @ coarse.alphas.T).max(axis=1) + coarse.metadata["max_gap"]
    assert (fine_lower <= coarse_upper + 1e-9).all()


def test_cold_start_agrees_with_the_warm_start() -> None:
    model = random_pomdp(np.random.default_rng(8), 2, 2, 2, discount=0.6)
    warm = ExactValueIteration(epsilon=1e-6).solve(model)
    cold = ExactValueIteration(epsilon=1e-6, warm_start_beliefs=0).solve(model)
    assert cold.metadata["iterations"] > warm.metadata["iterations"]
    assert cold.metadata["lower_bound"] <= warm.metadata["upper_bound"] + 1e-12
    assert warm.metadata["lower_bound"] <= cold.metadata["upper_bound"] + 1e-12
    beliefs = random_beliefs(np.random.default_rng(0), 2, 200)
    gap = (beliefs @ warm.alphas.T).max(axis=1) - (beliefs @ cold.alphas.T).max(axis=1)
    assert np.abs(gap).max() <= 2e-6


def test_running_out_of_time_warns_and_returns_valid_bounds() -> None:
    model = tiger(0.95)
    with pytest.warns(RuntimeWarning, match="ExactValueIteration stopped after 0 backups"):
        hurried = ExactValueIteration(time_limit=1e-9).solve(model)
    meta = hurried.metadata
    assert meta["converged"] is False and meta["iterations"] == 0 and meta["max_gap"] == np.inf
    # Without a finished backup the upper bound falls back to the FIB value at b0.
    assert meta["upper_bound"] == pytest.approx(float((fib_vectors(model) @ model.b0).max()))
    controller = tiger_controller_value(0.95)  # a policy's value, hence <= V*
    assert meta["lower_bound"] <= controller + 1e-6 <= meta["upper_bound"] + 1e-6


def test_a_passed_deadline_interrupts_a_backup() -> None:
    model = tiger(0.95)
    with pytest.raises(TimeLimitReached):
        exact_backup(
            model,
            np.array([[0.0, 0.0], [1.0, -1.0], [-1.0, 1.0]]),
            np.zeros(3, dtype=np.int64),
            deadline=0.0,
        )


def test_metadata_names_the_solver_and_counts() -> None:
    policy = ExactValueIteration().solve(tiger(0.75))
    meta = policy.metadata
    assert meta["solver"] == "exact-vi"
    assert (
        meta["n_vectors"] == len(policy.alphas) and meta["iterations"] >= 1 and meta["seconds"] >= 0
    )
    assert policy.states == ("tiger-left", "tiger-right") and policy.actions[0] == "listen"


@pytest.mark.parametrize(
    ("kwargs", "message"),
    [
        (
            {"epsilon": 0.0},
            "'epsilon' parameter of ExactValueIteration must be a positive float. Got 0.0",
        ),
        (
            {"prune_tolerance": -1e-9},
            "'prune_tolerance' parameter of ExactValueIteration must be a positive float or None",
        ),
        ({"max_iterations": 0}, "'max_iterations' parameter"),
        ({"time_limit": -1.0}, "'time_limit' parameter"),
        ({"warm_start_beliefs": -5}, "'warm_start_beliefs' parameter"),
    ],
)
def test_invalid_hyper_parameters_are_refused(kwargs: dict, message: str) -> None:
    with pytest.raises(ValueError) as excinfo:
        ExactValueIteration(**kwargs)
    assert message in str(excinfo.value)


def test_simplex_grid_is_a_regular_grid_of_beliefs() -> None:
    grid = simplex_grid(3, 10)
    assert grid.shape == (10, 3)  # resolution 3: C(5, 2) points
    np.testing.assert_allclose(grid.sum(axis=1), 1.0)
    assert np.allclose(grid * 3, np.round(grid * 3))
    assert len({tuple(row) for row in grid}) == 10
    assert simplex_grid(1, 50).tolist() == [[1.0]]
    assert simplex_grid(40, 5).shape == (40, 40)  # only the corners fit: they are kept anyway
