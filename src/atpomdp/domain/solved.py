"""Solved AT-POMDP policies, cached on disk by model content and solver settings.

Solving takes seconds; a tutor starting up, a demo or a study should not pay that every time.
The cache key is a hash of the model's arrays and the solver settings, so a changed parameter
file never reuses a stale policy.
"""

from __future__ import annotations

import hashlib
import os
from collections.abc import Callable
from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np

from atpomdp.pomdp.model import TabularPOMDP
from atpomdp.pomdp.policy import AlphaVectorPolicy, PolicyFileError

if TYPE_CHECKING:
    from atpomdp.pomdp.solvers import BoundsSnapshot

#: Default solver settings for the tutor: enough for a gap well under SARSOP's after 60 s.
DEFAULT_TIME_LIMIT = 20.0
DEFAULT_GAP = 1e-3


def cache_dir() -> Path:
    """``$ATPOMDP_CACHE_DIR``, else ``$XDG_CACHE_HOME/atpomdp``, else ``~/.cache/atpomdp``."""
    if env := os.environ.get("ATPOMDP_CACHE_DIR"):
        return Path(env)
    base = os.environ.get("XDG_CACHE_HOME") or str(Path.home() / ".cache")
    return Path(base) / "atpomdp"


def model_digest(model: TabularPOMDP) -> str:
    h = hashlib.sha256()
    for array in (model.T, model.O, model.R, model.b0):
        h.update(np.ascontiguousarray(array).tobytes())
    h.update(repr((model.discount, model.states, model.actions, model.observations)).encode())
    return h.hexdigest()[:16]


def policy_digest(model: TabularPOMDP, policy: AlphaVectorPolicy) -> str:
    """A short name for a solved policy and the model it is for, from their content: the same
    policy gets the same name across restarts, a different one another name."""
    h = hashlib.sha256(model_digest(model).encode())
    for array in (policy.alphas, policy.alpha_actions):
        h.update(np.ascontiguousarray(array).tobytes())
    return h.hexdigest()[:12]


def cached_policy_path(
    model: TabularPOMDP,
    *,
    time_limit: float = DEFAULT_TIME_LIMIT,
    gap: float = DEFAULT_GAP,
    directory: Path | None = None,
) -> Path:
    """Where :func:`solve_cached` keeps the policy for ``model`` solved with these settings."""
    directory = cache_dir() if directory is None else directory
    return directory / f"policy-{model_digest(model)}-gap{gap:g}-t{time_limit:g}.json"


def solve_cached(
    model: TabularPOMDP,
    *,
    time_limit: float = DEFAULT_TIME_LIMIT,
    gap: float = DEFAULT_GAP,
    directory: Path | None = None,
    progress: Callable[[BoundsSnapshot], None] | None = None,
) -> tuple[AlphaVectorPolicy, bool]:
    """The point-based policy for ``model``; returns (policy, whether it came from the cache)."""
    path = cached_policy_path(model, time_limit=time_limit, gap=gap, directory=directory)
    directory = path.parent
    if path.is_file():
        try:
            policy = AlphaVectorPolicy.load(path)
            policy.check_model(model)
            return policy, True
        except (PolicyFileError, ValueError):
            path.unlink(missing_ok=True)
    # The solver (and scipy) only when there is something to solve: loading a cached policy,
    # as a study or a tutor starting up usually does, needs neither.
    from atpomdp.pomdp.solvers import PointBasedSolver

    policy = PointBasedSolver(target_gap=gap, time_limit=time_limit, progress=progress).solve(model)
    directory.mkdir(parents=True, exist_ok=True)
    tmp = path.with_suffix(".tmp")
    policy.save(tmp)
    tmp.replace(path)
    return policy, False
