"""One solve in its own process, for the solver benchmark: prints one JSON line.

``python -m benchmarks.solve_one MODEL TIME_LIMIT EPISODES`` where MODEL is a ``.pomdp`` or
``.pomdpx`` path or ``preset:NAME`` (an AT-POMDP parameter preset). It reports the proven
bounds at b0, the solver's own clock, the process's peak memory, the seconds from the start
of this process to the end of the solve (imports, reading, compiling, solving) and, with
EPISODES > 0, a Monte-Carlo estimate of the returned policy's value (all episodes stepped
together, :mod:`atpomdp.pomdp.solvers.rollouts`).

The same script runs the baseline (an older checkout of the package on ``PYTHONPATH``), so it
only uses what every version has, and says ``"unsupported"`` for what that version lacks.
"""

from __future__ import annotations

import time

STARTED = time.perf_counter()

import json
import math
import resource
import sys
import warnings
from typing import Any


def load(spec: str) -> Any:
    if spec.startswith("preset:"):
        from atpomdp.domain import build_model, load_params

        return build_model(load_params(spec.split(":", 1)[1]))
    if spec.endswith(".pomdpx"):
        try:
            from atpomdp.pomdp.pomdpx import read_pomdpx
        except ImportError:
            return None
        return read_pomdpx(spec)
    from atpomdp.pomdp.cassandra import read_pomdp

    return read_pomdp(spec)


def horizon(discount: float, reward_scale: float, tolerance: float = 0.01) -> int:
    """Steps after which the discounted rest of an episode is below ``tolerance``."""
    if reward_scale <= 0 or discount == 0:
        return 1
    steps = math.log(tolerance * (1 - discount) / reward_scale) / math.log(discount)
    return max(1, min(2000, math.ceil(steps)))


def main() -> None:
    spec, limit, episodes = sys.argv[1], float(sys.argv[2]), int(sys.argv[3])
    warnings.simplefilter("ignore")
    from atpomdp.pomdp.solvers import PointBasedSolver

    model = load(spec)
    if model is None:
        print(json.dumps({"unsupported": True}))
        return
    solver = PointBasedSolver(target_gap=1e-9, time_limit=limit)
    read_done = time.perf_counter()
    outcome = solver.run(model) if hasattr(solver, "run") else None
    meta = outcome.metadata if outcome is not None else solver.solve(model).metadata
    solved = time.perf_counter()
    out: dict[str, Any] = {
        "lower": meta["lower_bound"],
        "upper": meta["upper_bound"],
        "solver_seconds": meta["seconds"],
        "compile_seconds": meta.get("compile_seconds", 0.0),
        "setup_seconds": meta.get("setup_seconds"),
        "to_solved_seconds": solved - STARTED,
        "solve_wall_seconds": solved - read_done,
        "peak_mb": resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024.0,
        "n_states": int(model.n_states),
    }
    if outcome is not None:
        out["vectors"] = outcome.search.n_vectors
    if episodes > 0 and outcome is not None:
        reward_scale = float(abs(outcome.model.R_as).max()) / (1 - model.discount)
        steps = horizon(model.discount, reward_scale)
        from atpomdp.pomdp.solvers.rollouts import simulate_returns

        start = time.perf_counter()
        returns = simulate_returns(outcome.search, episodes, steps, 2019)
        out |= {
            "mc_mean": float(returns.mean()),
            "mc_se": float(returns.std(ddof=1) / math.sqrt(len(returns))),
            "mc_episodes": episodes,
            "mc_horizon": steps,
            "mc_seconds": time.perf_counter() - start,
        }
    print(json.dumps(out))


if __name__ == "__main__":
    main()
