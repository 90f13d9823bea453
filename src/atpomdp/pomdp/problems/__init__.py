"""Classic small POMDPs, shipped as ``.pomdp`` files and read with the Cassandra reader.

Each file's header says where the problem comes from and how the file was made.

- ``tiger``: Kaelbling, Littman & Cassandra's tiger problem (2 states, 3 actions, 2 observations).
- ``onedim``: Cassandra's four-state one-dimensional maze (4 states, 2 actions, 2 observations).
- ``cheese``: McCallum's cheese maze (11 states, 4 actions, 7 observations).
- ``four-by-three``: Russell & Norvig's 4x3 grid world with wall-detector observations
  (11 states, 4 actions, 6 observations).

``tiger.pomdpx`` is the tiger problem again in the ``.pomdpx`` format, for that reader.

Examples
--------
>>> from atpomdp.pomdp.problems import load_problem
>>> tiger = load_problem("tiger")
>>> tiger.n_states, tiger.n_actions, tiger.n_observations
(2, 3, 2)
"""

from __future__ import annotations

from importlib import resources
from importlib.resources.abc import Traversable
from pathlib import Path

from atpomdp.pomdp.cassandra import parse_pomdp
from atpomdp.pomdp.model import TabularPOMDP

#: Names of the shipped problems; ``<name>.pomdp`` is the file in this package.
PROBLEMS: tuple[str, ...] = ("tiger", "onedim", "cheese", "four-by-three")


def _resource(name: str) -> Traversable:
    if name not in PROBLEMS:
        choices = ", ".join(PROBLEMS)
        raise ValueError(
            f"The 'name' of a shipped problem must be one of {choices}. Got {name!r} instead."
        )
    return resources.files(__name__).joinpath(f"{name}.pomdp")


def problem_path(name: str) -> Path:
    """Path of the shipped ``.pomdp`` file for ``name`` (the package must be installed as files)."""
    return Path(str(_resource(name)))


def load_problem(name: str) -> TabularPOMDP:
    """The shipped problem ``name``, read and validated; errors name ``<name>.pomdp``."""
    return parse_pomdp(_resource(name).read_text(encoding="utf-8"), origin=f"{name}.pomdp")


__all__ = ["PROBLEMS", "load_problem", "problem_path"]
