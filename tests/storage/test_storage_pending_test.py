"""Pending tests (a pretest or posttest set for a child to take on the tablet) on SQLite and
PostgreSQL: set, saved progress, optimistic versions, removal, and migration 0002."""

from __future__ import annotations

import threading
from datetime import UTC, datetime, timedelta

import pytest
from sqlalchemy import Engine, insert, inspect
from sqlalchemy.exc import IntegrityError

from atpomdp.storage import SqlStore, current_revision, downgrade, make_engine, upgrade
from atpomdp.storage.repository import PendingTestRecord, StalePendingTestError
from atpomdp.storage.tables import PendingTestRow
from atpomdp.tutoring.events import Event, EventType
from atpomdp.tutoring.store import StudentRecord, UnknownStudentError

T0 = datetime(2026, 12, 20, 9, 0, tzinfo=UTC)
#: A state as the engine's test run makes them, with a float that must come back bit for bit.
STATE = {"format": 1, "kind": "pretest", "boxes": {"q0": "8"}, "responses": [], "x": 0.1 + 0.2}


class SteppingClock:
    """A wall clock that moves one minute per reading."""

    def __init__(self) -> None:
        self.now = T0

    def __call__(self) -> datetime:
        self.now += timedelta(minutes=1)
        return self.now


@pytest.fixture
def store(engine: Engine) -> SqlStore:
    store = SqlStore(engine, clock=SteppingClock())
    for student_id in ("a", "b"):
        store.add_student(StudentRecord(student_id))
    return store


def test_a_student_has_no_pending_test_until_one_is_set(store: SqlStore) -> None:
    assert store.get_pending_test("a") is None
    assert store.put_pending_test("a", kind="pretest", state=STATE) == 1
    record = store.get_pending_test("a")
    assert record == PendingTestRecord(
        "a", "pretest", STATE, 1, record.created_at, record.created_at
    )  # type: ignore[union-attr]
    assert record is not None and record.state["x"] == 0.1 + 0.2
    assert record.created_at.tzinfo is not None and record.created_at > T0
    assert store.get_pending_test("b") is None


def test_saving_progress_bumps_the_version_and_keeps_the_set_time(store: SqlStore) -> None:
    store.put_pending_test("a", kind="posttest", state={"step": 0}, expected_version=0)
    first = store.get_pending_test("a")
    assert store.put_pending_test("a", kind="posttest", state={"step": 1}, expected_version=1) == 2
    second = store.get_pending_test("a")
    assert first is not None and second is not None
    assert (second.state, second.version, second.created_at) == ({"step": 1}, 2, first.created_at)
    assert second.updated_at > first.updated_at
    assert store.put_pending_test("a", kind="posttest", state={"step": 2}) == 3  # no expectation


@pytest.mark.parametrize(
    ("kind", "expected_version", "stored"),
    [("pretest", 0, 1), ("pretest", 2, 1), ("posttest", 1, 1)],
)
def test_a_write_expecting_another_version_or_kind_is_refused_and_writes_nothing(
    store: SqlStore, kind: str, expected_version: int, stored: int
) -> None:
    store.put_pending_test("a", kind="pretest", state=STATE)
    before = store.get_pending_test("a")
    with pytest.raises(StalePendingTestError, match="pending test of student 'a'") as refused:
        store.put_pending_test(
            "a", kind=kind, state={"other": 1}, expected_version=expected_version
        )
    assert (refused.value.expected_version, refused.value.stored_version) == (
        expected_version,
        stored,
    )
    assert store.get_pending_test("a") == before


def test_progress_is_never_saved_into_a_test_that_was_withdrawn(store: SqlStore) -> None:
    store.put_pending_test("a", kind="pretest", state=STATE)
    assert store.clear_pending_test("a") is True
    with pytest.raises(StalePendingTestError, match="version 0"):
        store.put_pending_test("a", kind="pretest", state=STATE, expected_version=1)
    assert store.get_pending_test("a") is None
    assert store.clear_pending_test("a") is False


def test_clearing_with_an_expected_version_removes_only_that_version(store: SqlStore) -> None:
    store.put_pending_test("a", kind="pretest", state=STATE)
    store.put_pending_test("a", kind="pretest", state=STATE)
    with pytest.raises(StalePendingTestError):
        store.clear_pending_test("a", expected_version=1)
    assert store.get_pending_test("a") is not None
    assert store.clear_pending_test("a", expected_version=2) is True
    assert store.get_pending_test("a") is None


def test_pending_tests_leave_the_engine_snapshot_and_the_events_alone(store: SqlStore) -> None:
    event = Event("a", "pomdp", 0, 1_000, EventType.PRETEST, None, {"score": 0.5})
    store.commit("a", {"engine": "snapshot"}, [event])
    before = (store.load_state("a"), store.state_version("a"), store.events())
    store.put_pending_test("a", kind="posttest", state=STATE)
    store.put_pending_test("a", kind="posttest", state={"more": True})
    store.clear_pending_test("a")
    assert (store.load_state("a"), store.state_version("a"), store.events()) == before


@pytest.mark.parametrize(
    ("call", "error", "message"),
    [
        (
            lambda s: s.put_pending_test("nobody", kind="pretest", state={}),
            UnknownStudentError,
            "nobody",
        ),
        (lambda s: s.put_pending_test("a", kind="quiz", state={}), ValueError, "'kind'"),
        (lambda s: s.put_pending_test("a", kind="pretest", state=[1]), TypeError, "'state'"),
        (
            lambda s: s.put_pending_test("a", kind="pretest", state={"x": object()}),
            TypeError,
            "JSON",
        ),
        (
            lambda s: s.put_pending_test("a", kind="pretest", state={"x": float("nan")}),
            TypeError,
            "JSON",
        ),
        (
            lambda s: s.put_pending_test("a", kind="pretest", state={}, expected_version=-1),
            ValueError,
            "expected_version",
        ),
        (lambda s: s.clear_pending_test("a", expected_version=0), ValueError, "expected_version"),
    ],
)
def test_bad_calls_are_refused_and_write_nothing(
    store: SqlStore, call, error: type, message: str
) -> None:
    with pytest.raises(error, match=message):
        call(store)
    assert store.get_pending_test("a") is None and store.get_pending_test("nobody") is None


def test_the_database_itself_refuses_an_unknown_kind(store: SqlStore, engine: Engine) -> None:
    row = {
        "student_id": "a",
        "kind": "quiz",
        "state": "{}",
        "version": 1,
        "created_at": T0,
        "updated_at": T0,
    }
    with pytest.raises(IntegrityError), engine.begin() as connection:
        connection.execute(insert(PendingTestRow), [row])
    assert store.get_pending_test("a") is None


def test_of_two_tablets_setting_a_first_test_at_once_exactly_one_wins(store: SqlStore) -> None:
    results: list[object] = []
    barrier = threading.Barrier(4)

    def set_test(index: int) -> None:
        barrier.wait()
        try:
            results.append(
                store.put_pending_test("b", kind="pretest", state={"by": index}, expected_version=0)
            )
        except StalePendingTestError as exc:
            results.append(exc)

    workers = [threading.Thread(target=set_test, args=(i,)) for i in range(4)]
    for worker in workers:
        worker.start()
    for worker in workers:
        worker.join()
    assert results.count(1) == 1 and sum(isinstance(r, StalePendingTestError) for r in results) == 3
    record = store.get_pending_test("b")
    assert record is not None and record.version == 1


# --- migration 0002 -----------------------------------------------------------------------


def test_migration_0002_adds_the_table_to_a_database_at_0001_and_undoes_it(
    database_url: str,
) -> None:
    engine = make_engine(database_url)
    upgrade(engine, "0001")
    SqlStore(engine).add_student(StudentRecord("kept", pretest_score=0.5, pretest_level=2))
    assert "pending_tests" not in inspect(engine).get_table_names()
    upgrade(engine, "0002")
    assert current_revision(engine) == "0002"
    assert "pending_tests" in inspect(engine).get_table_names()
    store = SqlStore(engine)
    store.put_pending_test("kept", kind="posttest", state={"ok": 1})
    assert store.get_pending_test("kept") is not None
    downgrade(engine, "0001")
    assert "pending_tests" not in inspect(engine).get_table_names()
    assert current_revision(engine) == "0001"
    assert SqlStore(engine).get_student("kept") == StudentRecord(
        "kept", pretest_score=0.5, pretest_level=2
    )
    engine.dispose()
