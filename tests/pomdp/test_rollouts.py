"""Monte-Carlo returns with all episodes stepped together agree with the per-episode simulator."""

from __future__ import annotations

import numpy as np
import pytest

from atpomdp.domain import build_model, load_params
from atpomdp.pomdp.problems import load_problem
from atpomdp.pomdp.solvers import PointBasedSolver
from atpomdp.pomdp.solvers.rollouts import simulate_returns


@pytest.mark.parametrize("name", ["tiger", "cheese", "at-pomdp"])
def test_returns_agree_in_distribution_with_the_compiled_simulator(name: str) -> None:
    # the AT-POMDP has four observable blocks, so episodes move between blocks
    model = build_model(load_params("paper")) if name == "at-pomdp" else load_problem(name)
    outcome = PointBasedSolver(target_gap=1e-3, time_limit=2).run(model)
    together = simulate_returns(
        outcome.search, 4000, 120, np.random.default_rng(5), dense_widths=(1, 10**6)
    )
    alone = outcome.simulate(4000, 120, seed=5)
    se = np.hypot(together.std(ddof=1), alone.std(ddof=1)) / np.sqrt(4000)
    assert together.shape == (4000,)
    assert abs(together.mean() - alone.mean()) <= 4 * se + 1e-9
    # the policy achieves its proven lower bound (within noise and the truncation)
    assert together.mean() >= outcome.metadata["lower_bound"] - 4 * se - 1e-3


def test_blocks_outside_the_dense_widths_run_the_search_simulator() -> None:
    outcome = PointBasedSolver(target_gap=1e-2, time_limit=1).run(load_problem("cheese"))
    first = simulate_returns(outcome.search, 300, 40, np.random.default_rng(2), dense_widths=(1, 1))
    seed = int(np.random.default_rng(2).integers(2**31))
    assert np.array_equal(first, outcome.simulate(300, 40, seed))


def test_the_same_seed_gives_the_same_returns() -> None:
    outcome = PointBasedSolver(target_gap=1e-2, time_limit=2).run(load_problem("tiger"))
    every = (1, 10**6)
    first = simulate_returns(outcome.search, 500, 50, 11, every)
    assert np.array_equal(first, simulate_returns(outcome.search, 500, 50, 11, every))
    assert not np.array_equal(first, simulate_returns(outcome.search, 500, 50, 12, every))
