"""``atpomdp demo``: type what the child did, see the belief and the tutor's next action."""

from __future__ import annotations

import sys
from pathlib import Path

import numpy as np
import typer
from rich.table import Table

from atpomdp.cli.common import (
    MAX_TIME_LIMIT_S,
    SolveProgress,
    console,
    fail,
    positive,
)
from atpomdp.domain import ParamsError, build_model, load_params
from atpomdp.domain.model import StateLayout
from atpomdp.domain.solved import DEFAULT_TIME_LIMIT, solve_cached
from atpomdp.pomdp.belief import ImpossibleObservationError
from atpomdp.pomdp.policy import AlphaVectorPolicy, PolicyFileError
from atpomdp.tutoring import rules


def belief_table(
    belief: np.ndarray, layout: StateLayout, knowledge: list[str], engagement: list[str]
) -> Table:
    """Belief summed over the attempt component, as a knowledge x engagement table."""
    grid = layout.grid(belief).sum(axis=-1)
    table = Table(title="belief", show_edge=False)
    table.add_column("knowledge")
    for e in engagement:
        table.add_column(e, justify="right")
    table.add_column("total", justify="right")
    for k, name in enumerate(knowledge):
        table.add_row(name, *(f"{p:.3f}" for p in grid[k]), f"{grid[k].sum():.3f}")
    return table


def demo(
    params: str = typer.Option(
        "paper", "--params", help="Parameter preset (paper, variant) or JSON file."
    ),
    policy_file: Path = typer.Option(
        None, "--policy", help="A saved policy (.json or .alpha); solved if omitted."
    ),
    time_limit: float = typer.Option(
        DEFAULT_TIME_LIMIT,
        "--time-limit",
        help="Solver time limit when solving.",
        callback=positive(MAX_TIME_LIMIT_S),
    ),
) -> None:
    """Interactive demo: type observations, see the belief and the tutor's next action.

    After each attempt type R-slow, R-med, R-fast, W-slow, W-med or W-fast (or done). Reads
    standard input, so it can be scripted.
    """
    try:
        p = load_params(params)
    except ParamsError as exc:
        raise fail(str(exc)) from None
    model = build_model(p)
    if policy_file is not None:
        try:
            policy = AlphaVectorPolicy.load(policy_file, actions=model.actions, states=model.states)
            policy.check_model(model)
        except (PolicyFileError, ValueError) as exc:
            raise fail(f"{policy_file}: {exc}") from None
    else:
        with SolveProgress(time_limit) as progress:
            policy, cached = solve_cached(model, time_limit=time_limit, progress=progress)
        meta = policy.metadata
        console.print(
            f"policy {'loaded from cache' if cached else 'solved'}: value at b0 in "
            f"[{meta['lower_bound']:.4f}, {meta['upper_bound']:.4f}], {len(policy.alphas)} alpha "
            "vectors"
        )
    layout = StateLayout.of(p)
    belief = np.array(model.b0, dtype=float)
    observations = 0
    problem = 1
    console.print(f"observations: {', '.join(model.observations)}; 'done' to stop")
    while True:
        attempt = int(rules.ATTEMPT_NUMBER_OF_KIND[rules.attempt_kinds(belief[None, :], layout)[0]])
        action = policy.action(belief)
        console.print(belief_table(belief, layout, p.knowledge_states, p.engagement_states))
        console.print(
            f"problem {problem}, attempt {attempt}: tutor action [bold]{model.actions[action]}[/]"
        )
        console.print("observation> ", end="")
        line = sys.stdin.readline()
        if not line:
            console.print()
            break
        text = line.strip()
        if text.lower() in ("done", "quit", "exit"):
            break
        if text not in model.observations:
            console.print(
                f"[yellow]'{text}' is not an observation; type one of "
                f"{', '.join(model.observations)} or done[/]"
            )
            continue
        try:
            o = model.index("observation", text)
            belief = rules.update_beliefs(
                model, belief[None, :], np.array([action]), np.array([o])
            )[0]
        except ImpossibleObservationError as exc:
            console.print(f"[yellow]{exc}[/]")
            continue
        observations += 1
        if rules.problem_done(text.startswith(p.correctness_obs[0]), attempt):
            problem += 1
    console.print(f"{observations} observations; final belief above.")
