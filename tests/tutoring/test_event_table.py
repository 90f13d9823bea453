"""The event log as columns: lossless to and from events, Parquet files other tools open."""

from __future__ import annotations

from pathlib import Path

import duckdb
import pyarrow as pa
import pyarrow.parquet as pq
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from atpomdp.tutoring.event_table import (
    DATA_FIELDS,
    EXTRA,
    SCHEMA,
    EventLogWriter,
    EventTableError,
    ParquetEventWriter,
    conform,
    default_log_format,
    events_to_table,
    read_log,
    read_parquet,
    table_to_events,
)
from atpomdp.tutoring.events import CSV_COLUMNS, Event, EventType, read_events

json_values = st.recursive(
    st.none()
    | st.booleans()
    | st.integers(-(2**63), 2**63 - 1)
    | st.floats(allow_nan=False, allow_infinity=False)
    | st.text(max_size=10),
    lambda children: (
        st.lists(children, max_size=3) | st.dictionaries(st.text(max_size=6), children, max_size=3)
    ),
    max_leaves=8,
)
events = st.builds(
    Event,
    student_id=st.text(min_size=1, max_size=8),
    condition=st.sampled_from(["pomdp", "fixed"]),
    session_number=st.integers(0, 20),
    timestamp_ms=st.integers(0, 2**53),
    type=st.sampled_from(list(EventType)),
    problem_id=st.none() | st.text(min_size=1, max_size=8),
    data=st.just({}),
)
# Values for the typed keys, of their type and of others (which must survive through ``extra``).
typed_data = st.dictionaries(
    st.sampled_from(sorted(DATA_FIELDS)),
    json_values | st.lists(st.floats(allow_nan=False, allow_infinity=False), max_size=4),
    max_size=6,
)
mixed_events = st.builds(
    lambda event, typed, other: Event(
        event.student_id,
        event.condition,
        event.session_number,
        event.timestamp_ms,
        event.type,
        event.problem_id,
        {**other, **typed},
    ),
    events,
    typed_data,
    st.dictionaries(st.text(max_size=8), json_values, max_size=3),
)


@settings(max_examples=60, deadline=None)
@given(st.lists(mixed_events, max_size=8))
def test_events_to_a_table_and_back_are_the_same_events(log: list[Event]) -> None:
    table = events_to_table(log)
    assert table.schema.equals(SCHEMA) and tuple(table.column_names) == CSV_COLUMNS
    assert list(table_to_events(table)) == log


def test_typed_keys_are_columns_and_the_rest_is_json() -> None:
    event = Event(
        "p1",
        "pomdp",
        1,
        5,
        EventType.ATTEMPT_WRONG,
        "L1-0001",
        {"seconds": 3, "speed": "med", "answer": 7, "view": {"boxes": [1, 2]}, "reason": None},
    )
    info = events_to_table([event]).column("other_info").combine_chunks()
    assert info.field("seconds").to_pylist() == [3.0] and info.field("speed").to_pylist() == ["med"]
    # an int answer (the field holds text), a nested view and a null all go to the JSON text
    assert info.field("answer").to_pylist() == [None]
    assert info.field(EXTRA).to_pylist() == ['{"answer":7,"reason":null,"view":{"boxes":[1,2]}}']
    assert next(table_to_events(events_to_table([event]))) == event


def test_a_parquet_log_is_written_in_pieces_and_opens_in_duckdb(tmp_path: Path) -> None:
    log = [
        Event(
            f"S{i % 3}",
            "pomdp" if i % 2 else "fixed",
            1,
            i,
            EventType.ATTEMPT_RIGHT,
            "L1-0001",
            {"seconds": float(i), "attempt": 1, "speed": "med"},
        )
        for i in range(30)
    ]
    path = tmp_path / "events.parquet"
    with ParquetEventWriter(path) as writer:
        writer.write(events_to_table(log[:10]))
        writer.write(events_to_table(log[10:]))  # another dictionary of ids: fine
    assert pq.ParquetFile(path).metadata.num_row_groups == 2
    assert list(table_to_events(read_parquet(path))) == log
    rows = duckdb.sql(
        f"SELECT participant_id, sum(other_info.seconds) FROM '{path}' GROUP BY 1 ORDER BY 1"
    ).fetchall()
    assert rows == [(f"S{k}", float(sum(i for i in range(30) if i % 3 == k))) for k in range(3)]
    # a log another tool wrote (plain strings, 64-bit session, some fields only) reads the same
    other = tmp_path / "other.parquet"
    duckdb.sql(
        f"COPY (SELECT participant_id::VARCHAR AS participant_id, condition::VARCHAR AS condition, "
        "session::BIGINT AS session, timestamp, question_id::VARCHAR AS question_id, "
        "type::VARCHAR AS type, "
        "{'seconds': other_info.seconds, 'attempt': other_info.attempt, 'speed': "
        "other_info.speed} AS other_info "
        f"FROM '{path}') TO '{other}' (FORMAT parquet)"
    )
    assert list(table_to_events(read_parquet(other))) == log


def test_bad_tables_are_refused_with_the_column_named(tmp_path: Path) -> None:
    table = events_to_table([Event("p1", "pomdp", 1, 5, EventType.OBSERVATION, None, {})])
    with pytest.raises(EventTableError, match="x.parquet: the event log has no column 'type'"):
        conform(table.drop_columns(["type"]), "x.parquet")
    renamed = table.set_column(5, "type", pa.array(["nap"]))
    with pytest.raises(EventTableError, match=r"unknown event types \['nap'\]"):
        conform(renamed, "x.parquet")
    (tmp_path / "junk.parquet").write_text("not parquet")
    with pytest.raises(EventTableError, match="junk.parquet: not a readable Parquet event log"):
        read_parquet(tmp_path / "junk.parquet")


@pytest.mark.parametrize("log_format", ["parquet", "csv", "jsonl"])
def test_one_writer_for_every_format(tmp_path: Path, log_format: str) -> None:
    log = [
        Event(
            "p1", "pomdp", 1, i, EventType.DECISION, "Q", {"action": "hint", "belief": [0.5, 0.5]}
        )
        for i in range(4)
    ]
    path = tmp_path / f"events.{log_format}"
    with EventLogWriter(path, log_format) as writer:
        writer.write(log[:1])
        writer.write(events_to_table(log[1:]))
    assert writer.rows == 4
    assert list(table_to_events(read_log(path))) == log
    if log_format != "parquet":
        assert read_events(path) == log
    with pytest.raises(
        ValueError, match="'log_format' of an event log must be one of parquet, csv, jsonl"
    ):
        EventLogWriter(tmp_path / "x", "xml")


def test_the_default_format_follows_the_size_of_the_study() -> None:
    assert default_log_format(28) == "csv" and default_log_format(20_000) == "parquet"
