"""The point-based solver: compiled kernels against their references, structure detection,
and bounds that hold (lower <= value <= upper) on the AT-POMDP and on small problems."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from atpomdp.domain import build_model, load_params
from atpomdp.pomdp.generate import random_pomdp
from atpomdp.pomdp.problems import load_problem
from atpomdp.pomdp.simulate import discounted_return
from atpomdp.pomdp.solvers import PointBasedSolver, kernels
from atpomdp.pomdp.solvers.bounds import UpperBound
from atpomdp.pomdp.solvers.mdp import blind_lower_bound_vectors, fib_vectors
from atpomdp.pomdp.solvers.point_based import block_policy_vectors
from atpomdp.pomdp.solvers.structure import BlockedModel, observable_blocks, observation_classes


def _simplex(rng: np.random.Generator, n: int, k: int, sparsity: float) -> np.ndarray:
    x = rng.dirichlet(np.ones(n), size=k)
    x[rng.random((k, n)) < sparsity] = 0.0
    x[np.arange(k), rng.integers(0, n, k)] += 0.1  # never all zero
    return x / x.sum(axis=1, keepdims=True)


@settings(max_examples=60, deadline=None)
@given(
    st.integers(0, 10_000), st.integers(1, 9), st.integers(0, 40), st.sampled_from([0.0, 0.3, 0.7])
)
def test_sawtooth_kernel_agrees_with_reference(seed: int, n: int, m: int, sparsity: float) -> None:
    rng = np.random.default_rng(seed)
    corner = rng.normal(0, 10, n)
    ub = UpperBound(corner)
    for p in _simplex(rng, n, m, sparsity):
        ub.add(p, float(p @ corner - rng.exponential(2.0)))
    beliefs = _simplex(rng, n, 7, sparsity)
    expected = kernels.sawtooth_reference(ub.points, ub._delta[: ub.m], ub.corner, beliefs)
    np.testing.assert_allclose(ub.values(beliefs), expected, rtol=1e-12, atol=1e-10)
    # the sawtooth never exceeds the corner interpolation, and is tight at its own points
    assert np.all(ub.values(beliefs) <= beliefs @ ub.corner + 1e-12)
    if ub.m:
        assert np.all(ub.values(ub.points) <= ub.point_values + 1e-9)


@settings(max_examples=40, deadline=None)
@given(
    st.integers(0, 10_000),
    st.integers(1, 8),
    st.integers(1, 8),
    st.integers(1, 6),
    st.integers(1, 30),
)
def test_step_bounds_kernel_agrees_with_reference(
    seed: int, nx: int, ny: int, pairs: int, n_alpha: int
) -> None:
    rng = np.random.default_rng(seed)
    belief = _simplex(rng, nx, 1, 0.3)[0]
    step = rng.random((pairs, nx, ny)) * (rng.random((pairs, nx, ny)) > 0.4)
    alphas = rng.normal(0, 5, (n_alpha, ny))
    corner = rng.normal(0, 5, ny)
    got = kernels.step_bounds(belief, step, alphas, corner)
    want = kernels.step_bounds_reference(belief, step, alphas, corner)
    for g, w in zip(got, want):
        np.testing.assert_allclose(g, w, rtol=1e-12, atol=1e-12)


def test_atpomdp_structure_is_found() -> None:
    model = build_model(load_params("paper"))
    # slow and fast have the same likelihood ratio in both engagement levels: merged
    for groups in observation_classes(model):
        assert sorted(map(sorted, groups)) == [[0, 2], [1], [3, 5], [4]]
    blocks = observable_blocks(model)
    attempt = np.arange(32) % 4
    for b in range(4):
        assert len(set(attempt[blocks == b])) == 1 and (blocks == b).sum() == 8
    assert len(np.unique(blocks)) == 4


def test_dense_random_model_is_one_block() -> None:
    model = random_pomdp(np.random.default_rng(3), 5, 2, 3)
    assert len(np.unique(observable_blocks(model))) == 1
    assert BlockedModel.from_model(model).n_blocks == 1


def test_initial_bounds_are_ordered_and_block_policies_beat_blind_ones() -> None:
    model = build_model(load_params("paper"))
    blind = blind_lower_bound_vectors(model)
    block, choices = block_policy_vectors(model, BlockedModel.from_model(model))
    fib = fib_vectors(model)
    assert (block @ model.b0).max() >= (blind @ model.b0).max()
    assert (block @ model.b0).max() <= (fib @ model.b0).max()
    assert choices.shape == (len(block), 4)
    # the best block policy never helps on a first attempt (the -1000 penalty)
    assert choices[0, 0] == 0 and choices[0, 1] == 0


@pytest.mark.parametrize("name", ["tiger", "onedim", "cheese"])
def test_classic_problems_converge_and_monte_carlo_agrees(name: str) -> None:
    model = load_problem(name)
    solver = PointBasedSolver(target_gap=1e-4, time_limit=20)
    policy = solver.solve(model)
    lower, upper = policy.metadata["lower_bound"], policy.metadata["upper_bound"]
    assert lower <= upper <= lower + 1e-4 + 1e-9
    assert policy.value(model.b0) == pytest.approx(lower, abs=1e-9)
    mean, se = discounted_return(
        model, policy, np.random.default_rng(0), n_episodes=3000, max_steps=200
    )
    assert lower - 4 * se - 1e-3 <= mean <= upper + 4 * se + 1e-3


def test_tiger_matches_the_known_optimum() -> None:
    # Tiger at discount 0.95 from the uniform belief: V* = 19.37 (Cassandra's pomdp-solve).
    policy = PointBasedSolver(target_gap=1e-6, time_limit=30).solve(load_problem("tiger"))
    assert policy.metadata["lower_bound"] == pytest.approx(19.3713, abs=2e-3)
    assert policy.metadata["gap"] <= 1e-6


def test_atpomdp_bounds_hold_and_improve_over_time() -> None:
    model = build_model(load_params("paper"))
    solver = PointBasedSolver(time_limit=4.0)
    policy = solver.solve(model)
    lowers = [h.lower for h in solver.history]
    uppers = [h.upper for h in solver.history]
    assert all(b >= a - 1e-9 for a, b in zip(lowers, lowers[1:]))  # never loosens
    assert all(b <= a + 1e-9 for a, b in zip(uppers, uppers[1:]))
    assert lowers[-1] > lowers[0] and uppers[-1] < uppers[0]
    meta = policy.metadata
    assert meta["lower_bound"] <= meta["upper_bound"]
    assert meta["upper_bound"] - meta["lower_bound"] < 0.5
    mean, se = discounted_return(
        model, policy, np.random.default_rng(1), n_episodes=4000, max_steps=80
    )
    assert meta["lower_bound"] - 4 * se - 0.05 <= mean <= meta["upper_bound"] + 4 * se + 0.05


def test_policy_never_helps_on_a_first_attempt() -> None:
    model = build_model(load_params("paper"))
    policy = PointBasedSolver(time_limit=2.0).solve(model)
    rng = np.random.default_rng(0)
    for _ in range(200):
        k = rng.dirichlet(np.ones(8))
        b = np.zeros(32)
        b[np.arange(8) * 4 + rng.integers(0, 2)] = k
        assert policy.action(b) == 0


def test_bad_settings_are_refused() -> None:
    with pytest.raises(ValueError, match="positive"):
        PointBasedSolver(target_gap=0).solve(load_problem("tiger"))
    for shares in ({"sampled_share": 0.6, "sweep_share": 0.4}, {"sweep_share": -0.1}):
        with pytest.raises(ValueError, match="sampled_share and sweep_share"):
            PointBasedSolver(**shares).solve(load_problem("tiger"))  # type: ignore[arg-type]


@settings(max_examples=50, deadline=None)
@given(
    st.lists(st.floats(0.0, 0.45), min_size=2, max_size=2),
    st.lists(st.floats(1e-4, 1e-2), min_size=200, max_size=200),
)
def test_the_schedule_gives_each_kind_of_work_its_share(
    shares: list[float], durations: list[float]
) -> None:
    """Each step runs the work furthest below its share, so after any number of steps no
    kind's time is more than one step above its share of the total, nor more than one step
    per other kind below it (and a kind without a share, or sweeps before there is anything
    to sweep, never runs)."""
    from atpomdp.pomdp.solvers.point_based import _Schedule

    wanted = {"trial": 1.0 - sum(shares), "sampled": shares[0], "sweep": shares[1]}
    schedule = _Schedule(wanted)
    assert schedule.next(sweep_ready=False) == "trial"
    for duration in durations:
        work = schedule.next(sweep_ready=True)
        assert wanted[work] > 0
        schedule.spent[work] += duration
    total, step = sum(schedule.spent.values()), max(durations)
    for work, spent in schedule.spent.items():
        assert spent - wanted[work] * total <= step + 1e-12
        assert wanted[work] * total - spent <= (len(schedule.spent) - 1) * step + 1e-12


def _run(search, model, trials: int, initial=None) -> list[tuple[float, float, int]]:
    """Bounds at b0 and backups done after each trial and each sweep (every third trial is
    followed by a sweep over the collected beliefs, newest first; every tenth by pruning;
    every fourth is a sampled trial, with draws seeded alike for every search; halfway, the
    corners of ``initial``, if given, are refined to their tolerance)."""
    out = []
    rng = np.random.default_rng(7)
    for k in range(trials):
        if initial is not None and k == trials // 2:
            initial.fib.advance(initial.corner_tolerance, 100_000)
            search.lower_corners(initial.fib.vectors.max(axis=0))
            out.append((*search.bounds(model.b0), initial.fib.iterations))
        lower, upper = search.bounds(model.b0)
        if k % 4 == 3:
            start = int(search.dynamics.start_states(rng.random(1))[0])
            length = search.sampled_trial(start, rng.random(2 * 30), 30)
            out.append((*search.bounds(model.b0), length))
        else:
            search.trial(model.b0, max(1e-4, 0.9 * (upper - lower)), 60, follow_lower=k % 2 == 1)
        search.maintain(model.b0)
        if k % 10 == 9:
            search.prune_lower(model.b0)
        out.append((*search.bounds(model.b0), 0))
        if k % 3 == 2:
            done = search.sweep(np.arange(search.beliefs.n)[::-1])
            out.append((*search.bounds(model.b0), done))
    return out


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_compiled_search_agrees_with_reference(seed: int) -> None:
    """Both searches, from the same loose FIB corners (refined halfway), make the same
    trials, sampled trials, sweeps, prunings and corner refinements, to 1e-9."""
    from atpomdp.pomdp.solvers.point_based import initial_bounds, make_search
    from atpomdp.pomdp.sparse import as_sparse

    model = (
        random_pomdp(np.random.default_rng(seed), 5, 3, 3, discount=0.9, sparsity=0.4)
        if seed
        else build_model(load_params("paper"))
    )
    starts = [initial_bounds(as_sparse(model)) for _ in range(2)]
    assert starts[0].fib.distance_bound > starts[0].corner_tolerance  # loose at first
    reference, compiled = (
        make_search(as_sparse(model), starts[0], "reference"),
        make_search(as_sparse(model), starts[1]),
    )
    ref = _run(reference, model, 40, starts[0])
    comp = _run(compiled, model, 40, starts[1])
    np.testing.assert_allclose(np.array(comp), np.array(ref), rtol=0, atol=1e-9)
    assert sum(done for *_, done in ref) > 0  # the sweeps did back up
    assert compiled.beliefs.n == reference.beliefs.n
    assert compiled.n_vectors == reference.n_vectors and compiled.n_points == reference.n_points
    assert any(compiled.pruned) and any(reference.pruned)
    for _ in range(2):  # the search's vectors, then the policy's (with the pruned ones)
        alphas_r, actions_r = reference.policy_vectors()
        alphas_c, actions_c = compiled.policy_vectors()
        np.testing.assert_allclose(alphas_c, alphas_r, atol=1e-9)
        np.testing.assert_array_equal(actions_c, actions_r)
        reference.finalize(model.b0)
        compiled.finalize(model.b0)


@settings(max_examples=12, deadline=None)
@given(st.integers(0, 100_000), st.integers(2, 3), st.integers(2, 3), st.integers(2, 3))
def test_point_based_bounds_bracket_the_exact_value(
    seed: int, n_s: int, n_a: int, n_o: int
) -> None:
    """lower <= V*(b0) <= upper, with V* from our exact value iteration (itself bracketed)."""
    from atpomdp.pomdp.solvers import ExactValueIteration

    model = random_pomdp(np.random.default_rng(seed), n_s, n_a, n_o, discount=0.8)
    exact = ExactValueIteration(epsilon=1e-6, time_limit=60).solve(model).metadata
    pb = PointBasedSolver(target_gap=1e-4, time_limit=10).solve(model).metadata
    assert pb["lower_bound"] <= exact["upper_bound"] + 1e-7
    assert exact["lower_bound"] <= pb["upper_bound"] + 1e-7
    if exact["upper_bound"] - exact["lower_bound"] < 1e-5 and pb["gap"] <= 1e-4:
        assert abs(pb["lower_bound"] - exact["lower_bound"]) <= 1e-4 + 1e-5


def test_tiger_golden_value_from_exact_vi_agrees_with_point_based() -> None:
    from atpomdp.pomdp.solvers import ExactValueIteration

    tiger = load_problem("tiger")
    exact = ExactValueIteration(epsilon=1e-6).solve(tiger).metadata
    assert exact["lower_bound"] == pytest.approx(19.3713, abs=1e-3)  # the published figure
    pb = PointBasedSolver(target_gap=1e-6, time_limit=30).solve(tiger).metadata
    assert pb["lower_bound"] <= exact["upper_bound"] + 1e-9
    assert exact["lower_bound"] <= pb["upper_bound"] + 1e-9
    assert pb["lower_bound"] == pytest.approx(exact["lower_bound"], abs=2e-6)


@settings(max_examples=60, deadline=None)
@given(st.integers(0, 10_000), st.integers(1, 6), st.integers(1, 40))
def test_sorted_dominance_kernel_keeps_the_same_rows_as_the_reference(
    seed: int, n_states: int, n: int
) -> None:
    from atpomdp.pomdp.solvers.exact import pointwise_undominated

    rng = np.random.default_rng(seed)
    vectors = rng.integers(-3, 3, (n, n_states)).astype(float)  # small integers: ties and copies
    assert kernels.undominated_rows(vectors).tolist() == pointwise_undominated(vectors).tolist()


@settings(max_examples=60, deadline=None)
@given(st.integers(0, 10_000), st.integers(1, 5), st.integers(1, 30), st.integers(0, 12))
def test_pruned_vectors_keep_the_value_at_every_collected_belief(
    seed: int, n_states: int, n: int, k: int
) -> None:
    from atpomdp.pomdp.solvers.bounds import supported

    rng = np.random.default_rng(seed)
    alphas = rng.integers(-3, 3, (n, n_states)).astype(float)  # small integers: ties and copies
    beliefs = rng.dirichlet(np.ones(n_states), size=k)
    (keep,) = supported([alphas], [beliefs], n_fixed=2)
    assert keep[: min(2, n)].all()
    if k:
        np.testing.assert_allclose(
            (beliefs @ alphas[keep].T).max(axis=1), (beliefs @ alphas.T).max(axis=1)
        )
    assert keep.sum() <= min(n, 2 + k)


@settings(max_examples=8, deadline=None)
@given(seed=st.integers(0, 10_000))
def test_compacting_keeps_the_policy_on_the_episodes_it_met(seed: int) -> None:
    model = random_pomdp(np.random.default_rng(seed), 8, 3, 4, discount=0.9, sparsity=0.3)
    outcome = PointBasedSolver(target_gap=1e-6, time_limit=0.3, compact_episodes=0).run(model)
    search = outcome.search
    before = search.simulate(25, 40, seed)
    n_before, at_b0 = search.n_vectors, search.bounds(model.b0)[0]
    assert search.compact(model.b0, 25, 40, seed, seconds=60.0) == 25
    assert search.n_vectors <= n_before
    assert search.bounds(model.b0)[0] == pytest.approx(at_b0, abs=1e-12)
    np.testing.assert_array_equal(search.simulate(25, 40, seed), before)
