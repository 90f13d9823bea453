"""Assemble a running tutor: database, migrations, the solved policy and the engine.

Used by the terminal tutor and the web server alike, so both run the same engine the same way.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path

from atpomdp.domain import ATPOMDPParams, build_model, load_params
from atpomdp.domain.solved import DEFAULT_TIME_LIMIT, policy_digest, solve_cached
from atpomdp.pomdp.model import TabularPOMDP
from atpomdp.pomdp.policy import AlphaVectorPolicy, LookaheadPolicy
from atpomdp.pomdp.solvers import BoundsSnapshot
from atpomdp.storage import SqlStore, default_sqlite_url, make_engine, upgrade
from atpomdp.tutoring.content.bank import ProblemBank
from atpomdp.tutoring.params_fit import check_tutor_params
from atpomdp.tutoring.session import Clock, SessionSettings, TutorEngine

DEFAULT_DB = "atpomdp.db"


@dataclass(frozen=True)
class Runtime:
    """Everything a running tutor needs. ``params``, ``model`` and ``policy`` are the ones it
    started with; the engine's current policy may be another one a researcher switched to
    (:class:`~atpomdp.service.policies.PolicyService`)."""

    params: ATPOMDPParams
    model: TabularPOMDP
    policy: AlphaVectorPolicy
    store: SqlStore
    engine: TutorEngine


def database_url(db: str | None) -> str:
    """A URL as given (``sqlite:///...``, ``postgresql+psycopg://...``) or a SQLite file path."""
    if not db:
        return default_sqlite_url(DEFAULT_DB)
    return db if "://" in db else default_sqlite_url(db)


def load_policy(
    model: TabularPOMDP,
    policy_file: Path | None,
    time_limit: float = DEFAULT_TIME_LIMIT,
    progress: Callable[[BoundsSnapshot], None] | None = None,
    cache_dir: Path | None = None,
) -> AlphaVectorPolicy:
    """The policy from a file, or solved (and cached in ``cache_dir``, by default the
    domain's cache directory) for the model."""
    if policy_file is not None:
        policy = AlphaVectorPolicy.load(policy_file, actions=model.actions, states=model.states)
        policy.check_model(model)
        return policy
    return solve_cached(model, time_limit=time_limit, progress=progress, directory=cache_dir)[0]


def build_runtime(
    *,
    db: str | None = None,
    params: str | Path = "paper",
    policy_file: Path | None = None,
    bank_file: Path | None = None,
    settings: SessionSettings | None = None,
    clock: Clock | None = None,
    time_limit: float = DEFAULT_TIME_LIMIT,
    progress: Callable[[BoundsSnapshot], None] | None = None,
    cache_dir: Path | None = None,
) -> Runtime:
    """Migrate the database, load or solve the policy, and build the engine."""
    p = load_params(params)
    check_tutor_params(p, str(params))
    model = build_model(p)
    policy = load_policy(model, policy_file, time_limit, progress, cache_dir)
    sql = make_engine(database_url(db))
    upgrade(sql)
    store = SqlStore(sql)
    bank = ProblemBank.from_file(bank_file) if bank_file else ProblemBank.default()
    engine = TutorEngine(
        params=p,
        model=model,
        policy=LookaheadPolicy(model, policy),
        store=store,
        bank=bank,
        settings=settings,
        clock=clock,
        policy_id=policy_digest(model, policy),
    )
    return Runtime(p, model, policy, store, engine)
