"""Closing the loop: fit the model to the study's own log, solve a policy from the fit, and
switch the study to it between sessions.

- **Fit.** The study's events (demo students left out) are fitted with
  :class:`~atpomdp.fitting.ATPOMDPEstimator`, starting from the parameters of the policy the
  study runs on now; the fitted parameter file and its report are kept (``fits``).
- **Solve.** A policy is solved from a kept fit's parameter file and kept (``policies``,
  named by its content digest).
- **Switch.** A researcher makes a kept policy the one sessions start on from then on; a
  session in progress finishes on the policy it started with (the engine keeps its id in the
  session's state), each session logs the policy it ran on (``policy`` of its start event and
  the ``sessions.policy_id`` column), and the switch is logged (``policy_switches``: who,
  when, from which policy to which).

Fitting and solving take from seconds to minutes, so each runs in a process of its own (the
server's threads, and so the tutoring sessions, never wait on it, nor on its hold of the
interpreter); a thread of the server reads its progress and keeps its result. One job runs at
a time. A job's progress lives in memory only: a job cut off by a restart is simply gone.
"""

from __future__ import annotations

import math
import multiprocessing
import threading
from collections.abc import Callable
from dataclasses import dataclass, field
from datetime import UTC, datetime
from multiprocessing.queues import Queue
from queue import Empty
from typing import Any, Literal

from atpomdp.domain import ATPOMDPParams, build_model
from atpomdp.domain.solved import DEFAULT_GAP, policy_digest
from atpomdp.pomdp.policy import AlphaVectorPolicy, LookaheadPolicy
from atpomdp.storage import SqlStore
from atpomdp.storage.repository import FitRecord, PolicyRecord, PolicySwitchRecord
from atpomdp.tutoring.events import Event
from atpomdp.tutoring.session import SessionPolicy, TutorEngine

JobKind = Literal["fit", "solve"]
#: The change of an entry, on the interval scale (logit or log), above which the table marks
#: it as moved even when its interval is not given.
MOVED = 0.5
#: An interval wider than this on the interval scale (a factor of e**10 in the odds or the
#: multiplier) is shown as uninformative: the data barely constrain the entry.
UNINFORMATIVE = 10.0


class PolicyRuleError(ValueError):
    """The request cannot be carried out now; the message says why, for the researcher."""


@dataclass
class JobStatus:
    """A fit or solve in the background (or the last one, once finished)."""

    kind: JobKind
    started_by: str
    started_at: datetime
    message: str
    fraction: float | None = None  # of the solver's time limit, for a solve
    finished_at: datetime | None = None
    error: str | None = None
    result: str | None = None  # what it made: "fit 3", "policy 1a2b3c4d5e6f"

    @property
    def running(self) -> bool:
        return self.finished_at is None


@dataclass(frozen=True)
class FieldComparison:
    """One entry of the parameter file: the value the study's policy was solved with, the one
    fitted to the study's log with its interval, and whether it changed.

    ``informative``: the interval is given and narrower than :data:`UNINFORMATIVE` on the
    interval scale (a wider one says the data hardly constrain the entry). ``changed``: an
    informative interval leaves out the solved value; without any interval (intervals off,
    or the fit did not settle), the entry moved by more than :data:`MOVED`.
    """

    name: str
    solved: float
    fitted: float
    low: float | None
    high: float | None
    moved: float  # fitted - solved on the interval scale (logit, or log for multipliers)
    informative: bool
    changed: bool


@dataclass(frozen=True)
class LoopState:
    """What the dashboard shows of the loop."""

    current: PolicyRecord
    fit: FitRecord | None
    comparison: list[FieldComparison]
    fit_policy: PolicyRecord | None  # solved from the latest fit
    job: JobStatus | None
    switches: list[PolicySwitchRecord]
    labels: dict[str, str] = field(default_factory=dict)
    open_sessions: dict[str, int] = field(default_factory=dict)  # in progress, per policy


class PolicyService:
    """The study's policies: which one sessions start on, fits and solves in the background,
    and switching between them.

    ``study_events`` gives the study's event log (demo students left out);
    ``solver_time_limit`` bounds each solve. On creation the engine's policy (``policy``,
    solved for ``params``; named by its content digest when the engine has no name for it) is
    kept in the store, and the study's policy is restored: the last one a researcher switched
    to (the study keeps its policy across restarts), and every policy that a session in
    progress runs on is given to the engine.
    """

    def __init__(
        self,
        store: SqlStore,
        engine: TutorEngine,
        *,
        params: ATPOMDPParams,
        policy: AlphaVectorPolicy,
        label: str,
        study_events: Callable[[], list[Event]],
        solver_time_limit: float,
    ) -> None:
        self.store = store
        self.engine = engine
        self.study_events = study_events
        self.solver_time_limit = solver_time_limit
        self._lock = threading.Lock()
        self._job: JobStatus | None = None
        self._worker: threading.Thread | None = None
        running = engine.current_policy
        started = running.policy_id or policy_digest(running.model, policy)
        if running.policy_id is None:  # an unnamed policy is named by its content
            engine.use_policy(SessionPolicy(started, running.model, running.policy))
        self.store.add_policy(
            policy_id=started, label=label, params=params.to_json(), policy=policy.to_dict()
        )
        switches = self.store.policy_switches()
        if switches and switches[-1].to_policy_id != started:
            self.engine.use_policy(self._session_policy(switches[-1].to_policy_id))
        for policy_id in self.store.open_session_policies():  # they finish on their own
            self.engine.add_policy(self._session_policy(policy_id))

    # --- reading ---------------------------------------------------------------------------

    @property
    def current_policy_id(self) -> str:
        policy_id = self.engine.current_policy.policy_id
        assert policy_id is not None  # checked on creation; every policy used is kept
        return policy_id

    def job(self) -> JobStatus | None:
        """The job running, or the last one (``None``: none since the server started)."""
        with self._lock:
            return None if self._job is None else JobStatus(**vars(self._job))

    def state(self) -> LoopState:
        current = self._policy(self.current_policy_id)
        fit = self.store.latest_fit()
        return LoopState(
            current=current,
            fit=fit,
            comparison=[] if fit is None else comparison(fit.report),
            fit_policy=None if fit is None else self.store.latest_policy_of_fit(fit.id),
            job=self.job(),
            switches=self.store.policy_switches(),
            labels=self.store.policy_labels(),
            open_sessions=self.store.open_session_policies(),
        )

    # --- the jobs --------------------------------------------------------------------------

    def start_fit(self, researcher: str) -> JobStatus:
        """Fit the model to the study's log in the background, from the current policy's
        parameters."""
        events = self.study_events()
        if not events:
            raise PolicyRuleError("The study has no data yet: there is nothing to fit.")
        start = self._policy(self.current_policy_id)
        return self._start(
            "fit",
            researcher,
            f"fitting {len({e.student_id for e in events})} children's log",
            _fit_job,
            (events, start.params, start.label),
            lambda payload: self._keep_fit(researcher, start.id, payload),
        )

    def start_solve(self, researcher: str, fit_id: int) -> JobStatus:
        """Solve a policy from a kept fit's parameters in the background."""
        fit = self.store.get_fit(fit_id)
        if fit is None:
            raise PolicyRuleError(f"There is no fit {fit_id} to solve a policy from.")
        return self._start(
            "solve",
            researcher,
            f"solving a policy from fit {fit_id}",
            _solve_job,
            (fit.params, self.solver_time_limit),
            lambda payload: self._keep_policy(fit, payload),
        )

    def wait(self, timeout: float | None = None) -> JobStatus | None:
        """Wait for the job in the background to finish (tests, shutdown); the job's status."""
        worker = self._worker
        if worker is not None:
            worker.join(timeout)
        return self.job()

    def _start(
        self,
        kind: JobKind,
        researcher: str,
        message: str,
        target: Callable[..., None],
        args: tuple[Any, ...],
        keep: Callable[[dict[str, Any]], str],
    ) -> JobStatus:
        with self._lock:
            if self._job is not None and self._job.running:
                raise PolicyRuleError(
                    f"A {self._job.kind} is already running (started by {self._job.started_by}); "
                    "wait for it to finish."
                )
            self._job = JobStatus(kind, researcher, _now(), message)
            context = multiprocessing.get_context("spawn")
            queue: Queue[tuple[str, Any]] = context.Queue()
            process = context.Process(target=target, args=(*args, queue), daemon=True)
            process.start()
            self._worker = threading.Thread(
                target=self._follow,
                args=(process, queue, keep),
                name=f"policy-{kind}",
                daemon=True,
            )
            self._worker.start()
            return JobStatus(**vars(self._job))

    def _follow(
        self,
        process: Any,
        queue: Queue[tuple[str, Any]],
        keep: Callable[[dict[str, Any]], str],
    ) -> None:
        """Read the job's messages until it ends; keep its result."""
        error: str | None = None
        result: str | None = None
        while True:
            try:
                kind, value = queue.get(timeout=1.0)
            except Empty:  # the process may have died without a word
                if not process.is_alive():
                    error = f"the job stopped unexpectedly (exit code {process.exitcode})"
                    break
                continue
            if kind == "progress":
                with self._lock:
                    assert self._job is not None
                    self._job.message, self._job.fraction = value
            elif kind == "error":
                error = str(value)
                break
            else:
                try:
                    result = keep(value)
                except Exception as exc:  # a result the store refuses is the job's error
                    error = f"the result could not be kept: {exc}"
                break
        process.join(timeout=10)
        with self._lock:
            assert self._job is not None
            self._job.finished_at, self._job.error, self._job.result = _now(), error, result
            if error is None:
                self._job.message, self._job.fraction = f"finished: {result} kept", 1.0

    def _keep_fit(self, researcher: str, start_policy_id: str, payload: dict[str, Any]) -> str:
        fit = self.store.add_fit(
            requested_by=researcher,
            start_policy_id=start_policy_id,
            params=payload["params"],
            report=payload["report"],
        )
        return f"fit {fit.id}"

    def _keep_policy(self, fit: FitRecord, payload: dict[str, Any]) -> str:
        record = self.store.add_policy(
            policy_id=payload["policy_id"],
            label=f"solved from fit {fit.id}",
            params=fit.params,
            policy=payload["policy"],
            fit_id=fit.id,
        )
        return f"policy {record.id}"

    # --- switching -------------------------------------------------------------------------

    def switch(self, researcher: str, policy_id: str) -> PolicySwitchRecord:
        """Make ``policy_id`` the policy that sessions start on from now on, and log it.

        Sessions in progress finish on the policy they started with."""
        with self._lock:
            current = self.current_policy_id
            if policy_id == current:
                raise PolicyRuleError("The study already runs on this policy.")
            chosen = self._session_policy(policy_id)
            record = self.store.add_policy_switch(
                researcher=researcher, from_policy_id=current, to_policy_id=policy_id
            )
            self.engine.use_policy(chosen)
            return record

    def _policy(self, policy_id: str) -> PolicyRecord:
        record = self.store.get_policy(policy_id)
        if record is None:
            raise PolicyRuleError(f"There is no policy {policy_id!r}.")
        return record

    def _session_policy(self, policy_id: str) -> SessionPolicy:
        """A kept policy as the engine runs it: its model from its parameter file."""
        record = self._policy(policy_id)
        params = ATPOMDPParams.model_validate_json(record.params)
        model = build_model(params)
        policy = AlphaVectorPolicy.from_dict(record.policy, origin=f"policy {policy_id}")
        policy.check_model(model)
        return SessionPolicy(policy_id, model, LookaheadPolicy(model, policy))


def comparison(report: dict[str, Any]) -> list[FieldComparison]:
    """The fit report's entries as the solved-versus-fitted table."""
    out = []
    for e in report["estimates"]:
        scale = "log" if e["field"].startswith("action_") else "logit"
        moved = _on_scale(e["fitted"], scale) - _on_scale(e["start"], scale)
        low, high = e["low"], e["high"]
        given = low is not None and high is not None
        informative = given and _on_scale(high, scale) - _on_scale(low, scale) < UNINFORMATIVE
        if informative:
            changed = not low <= e["start"] <= high
        else:
            changed = not given and abs(moved) > MOVED
        out.append(
            FieldComparison(
                e["name"], e["start"], e["fitted"], low, high, moved, informative, changed
            )
        )
    return out


def _on_scale(value: float, scale: str) -> float:
    if scale == "log":
        return math.log(max(value, 1e-12))
    value = min(max(value, 1e-12), 1 - 1e-12)
    return math.log(value / (1 - value))


def _now() -> datetime:
    return datetime.now(UTC)


# --- the jobs' processes (top-level functions: started with "spawn") ---------------------------


def _fit_job(
    events: list[Event], params_json: str, label: str, queue: Queue[tuple[str, Any]]
) -> None:
    """Fit the study's log from ``params_json``; sends ``("done", {"params", "report"})``."""
    try:
        from atpomdp.fitting import ATPOMDPEstimator
        from atpomdp.fitting.report import FitReport

        start = ATPOMDPParams.model_validate_json(params_json)
        estimator = ATPOMDPEstimator(start)
        queue.put(("progress", ("reading the log", None)))
        seqs = estimator.sequences(events)
        queue.put(
            ("progress", (f"fitting {len(seqs)} children ({seqs.n_attempts} attempts)", None))
        )
        estimator.fit(seqs)
        report = FitReport.from_estimator(estimator, label).to_dict()
        queue.put(("done", {"params": estimator.params_.to_json(), "report": report}))
    except Exception as exc:
        queue.put(("error", f"the fit failed: {exc}"))


def _solve_job(params_json: str, time_limit: float, queue: Queue[tuple[str, Any]]) -> None:
    """Solve the model of ``params_json``; sends ``("done", {"policy_id", "policy"})``."""
    try:
        from atpomdp.pomdp.solvers import BoundsSnapshot, PointBasedSolver

        model = build_model(ATPOMDPParams.model_validate_json(params_json))

        def progress(snapshot: BoundsSnapshot) -> None:
            queue.put(
                (
                    "progress",
                    (
                        f"solving: bound gap {snapshot.gap:.4g} after {snapshot.seconds:.0f} s "
                        f"({snapshot.n_alpha} vectors)",
                        min(snapshot.seconds / time_limit, 1.0),
                    ),
                )
            )

        policy = PointBasedSolver(
            target_gap=DEFAULT_GAP, time_limit=time_limit, progress=progress
        ).solve(model)
        queue.put(("done", {"policy_id": policy_digest(model, policy), "policy": policy.to_dict()}))
    except Exception as exc:
        queue.put(("error", f"the solve failed: {exc}"))
